#!/usr/bin/env bash
# Builds ltnet's kernels with AddressSanitizer + UndefinedBehaviorSanitizer (CMake option
# LTNET_SANITIZE=ON: -fsanitize=address,undefined -fno-omit-frame-pointer -O1) in a virtual
# environment and build folder of their own, then runs the operator tests under it with the
# sanitizer runtime preloaded into Python. Fails on a test failure or on any sanitizer report.
#
#   tools/asan.sh                      # tests/ops/test_*.py
#   tools/asan.sh tests/ops/test_properties.py -k warp      # any pytest arguments
#
# Environment: ASAN_VENV (default build/asan-venv), ASAN_BUILD_DIR (default build/asan),
# PYTHON (python3, to create the venv), TORCH_VERSION (2.13.0), CXX (c++; GCC: the runtime
# libraries are found with $CXX -print-file-name). HYPOTHESIS_PROFILE passes through (default ci).
# The main install (.venv or any other) is not touched: the sanitizer build lives in
# $ASAN_BUILD_DIR and is installed, editable, only into $ASAN_VENV.
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
VENV=${ASAN_VENV:-build/asan-venv}
BUILD_DIR=${ASAN_BUILD_DIR:-build/asan}
TORCH_VERSION=${TORCH_VERSION:-2.13.0}
CXX=${CXX:-c++}
REPORTS="$PWD/$BUILD_DIR/reports"

# 1. The environment and the sanitizer build (rebuilt when a build input is newer than the stamp).
stamp="$VENV/.ltnet-asan-installed"
test -x "$VENV/bin/python" || "$PYTHON" -m venv "$VENV"
if [ ! -f "$stamp" ] || [ -n "$(find pyproject.toml CMakeLists.txt csrc build_support -newer "$stamp" -print -quit)" ]; then
  "$VENV/bin/pip" install --quiet "torch==$TORCH_VERSION" numpy pytest hypothesis expecttest \
    "scikit-build-core>=1.2" cmake ninja
  "$VENV/bin/pip" install --quiet --no-build-isolation --editable . \
    -C cmake.define.LTNET_SANITIZE=ON -C "build-dir=$BUILD_DIR"
  touch "$stamp"
fi
grep -q 'SANITIZE = "ON"' "$BUILD_DIR/_build_info.py" || { echo "asan.sh: $BUILD_DIR is not a sanitizer build" >&2; exit 1; }

# 2. The runtime. Python is not linked against libasan, so it must come first (LD_PRELOAD);
# libstdc++ too, or ASan's __cxa_throw interceptor finds no real __cxa_throw and every C++
# exception (torch's argument errors) aborts with "CHECK failed: asan_interceptors.cpp".
LIBASAN=$("$CXX" -print-file-name=libasan.so)
LIBSTDCXX=$("$CXX" -print-file-name=libstdc++.so)
for lib in "$LIBASAN" "$LIBSTDCXX"; do
  [ -e "$lib" ] || { echo "asan.sh: $CXX does not know $lib (GCC needed)" >&2; exit 1; }
done

# Reports go to files (pytest captures stderr, and a process that halts loses what it captured);
# subprocesses the tests start inherit all of this.
rm -rf "$REPORTS" && mkdir -p "$REPORTS"
[ $# -gt 0 ] || set -- tests/ops/test_*.py
status=0
env LD_PRELOAD="$LIBASAN $LIBSTDCXX" \
  ASAN_OPTIONS="detect_leaks=0:halt_on_error=1:log_path=$REPORTS/asan" \
  UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1:log_path=$REPORTS/ubsan" \
  HYPOTHESIS_PROFILE="${HYPOTHESIS_PROFILE:-ci}" \
  "$VENV/bin/pytest" -p no:cacheprovider -q "$@" || status=$?
if [ -n "$(ls -A "$REPORTS")" ]; then
  echo "asan.sh: sanitizer reports in $REPORTS:" >&2
  cat "$REPORTS"/* >&2
  status=1
fi
exit $status
