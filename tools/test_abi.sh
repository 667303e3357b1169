#!/usr/bin/env bash
# One build, several torch releases: builds ONE ltnet wheel against the torch of the build venv
# (the Makefile's .venv, torch 2.13.0), then for each release in TORCH_VERSIONS installs that torch
# and the same wheel into a venv of its own (build/abi/venv-<version>) and runs the operator tests
# (tests/ops/test_*.py) there, from a copy of the tests outside the source tree, so that the
# installed ltnet (and its _C library) is the one imported, not ./ltnet. Writes build/abi/report.txt
# (torch versions, the wheel's name and sha256, the pytest summaries) and prints it; fails if any
# release fails.
#
#   tools/test_abi.sh                              # make test-abi
#   TORCH_VERSIONS="2.13.0 2.14.1" tools/test_abi.sh
#
# Environment: BUILD_VENV (.venv: torch, scikit-build-core, cmake and ninja installed, as
# `make install` leaves it), TORCH_VERSIONS (default "2.10.0 2.13.0 2.14.1"), PYTHON (python3, to
# create the venvs). On this machine torch 2.13.0 (CPU) and 2.14.1 (CUDA build) lie on disk, and
# 2.10.0 comes from PyPI (a CUDA build: about 3 GB with its nvidia-* wheels); the CUDA builds run
# on the CPU. Venvs are kept between runs (a release already installed is not installed again);
# the wheel is always rebuilt and reinstalled. LTNET_NATIVE_ARCH stays at its default (ON).
set -euo pipefail
cd "$(dirname "$0")/.."

PYTHON=${PYTHON:-python3}
BUILD_VENV=${BUILD_VENV:-.venv}
TORCH_VERSIONS=${TORCH_VERSIONS:-"2.10.0 2.13.0 2.14.1"}
OUT=build/abi
RUNTIME_DEPS=(numpy opencv-python-headless tqdm pytest hypothesis expecttest)

mkdir -p "$OUT"
REPORT="$OUT/report.txt"

# 1. The wheel, built once (its own CMake build folder, so the editable install's is not touched).
rm -rf "$OUT/wheel"
"$BUILD_VENV/bin/pip" wheel --quiet --no-build-isolation --no-deps -w "$OUT/wheel" -C build-dir="$OUT/cmake" .
wheels=("$OUT"/wheel/ltnet-*.whl)
[ ${#wheels[@]} -eq 1 ] || { echo "test_abi.sh: expected one wheel in $OUT/wheel, got ${wheels[*]}" >&2; exit 1; }
WHEEL=$(realpath "${wheels[0]}")
built_with=$("$BUILD_VENV/bin/python" -c "import torch; print(torch.__version__)")
{
  echo "ltnet test-abi report ($(date -u '+%Y-%m-%d %H:%M UTC'), commit $(git rev-parse --short HEAD)$(git diff --quiet HEAD -- . || echo ', uncommitted changes'))"
  echo "wheel: $(basename "$WHEEL")"
  echo "sha256: $(sha256sum "$WHEEL" | cut -d' ' -f1)"
  echo "built with: torch $built_with ($BUILD_VENV), $(unzip -p "$WHEEL" ltnet/_build_info.py | grep TORCH_MINIMUM)"
  echo "requires: $(unzip -p "$WHEEL" 'ltnet-*.dist-info/METADATA' | grep '^Requires-Dist: torch' | cut -d' ' -f2-)"
} > "$REPORT"

# 2. Per release: venv, torch, the wheel (no deps: torch stays as installed), the operator tests.
status=0
for version in $TORCH_VERSIONS; do
  venv="$PWD/$OUT/venv-$version"  # absolute: the tests run from another folder
  echo "== torch $version ($OUT/venv-$version)"
  test -x "$venv/bin/python" || "$PYTHON" -m venv "$venv"
  installed=$("$venv/bin/python" -c "import importlib.metadata as m; print(m.version('torch'))" 2>/dev/null || true)
  if [ "${installed%%+*}" != "$version" ]; then
    "$venv/bin/pip" install --quiet "torch==$version"
  fi
  "$venv/bin/pip" install --quiet "${RUNTIME_DEPS[@]}"
  "$venv/bin/pip" install --quiet --no-deps --force-reinstall "$WHEEL"

  # The tests run from a copy outside the source tree: nothing there is called ltnet, so the
  # installed package is imported. The check below fails the run if it is not.
  tests=$(mktemp -d "${TMPDIR:-/tmp}/ltnet-abi-tests.XXXXXX")
  cp tests/conftest.py tests/cpu_support.py tests/op_cases.py "$tests/"
  cp -r tests/ops "$tests/ops"
  site=$(realpath "$("$venv/bin/python" -c "import sysconfig; print(sysconfig.get_paths()['purelib'])")")
  loaded=$(cd "$tests" && "$venv/bin/python" -c "import torch, ltnet.ops, ltnet._C as c; print(torch.__version__, c.__file__)")
  so=${loaded#* }
  case "$(realpath "$so")" in
    "$site"/ltnet/*) ;;
    *) echo "test_abi.sh: torch $version loaded $so, not the wheel's copy under $site" >&2; exit 1 ;;
  esac
  log="$OUT/pytest-$version.log"
  (cd "$tests" && "$venv/bin/python" -m pytest -q -p no:cacheprovider -rfEs ops) > "$log" 2>&1 || status=1
  rm -rf "$tests"
  {
    echo
    echo "torch ${loaded%% *} (venv $OUT/venv-$version)"
    echo "  loaded: $so (sha256 $(sha256sum "$so" | cut -d' ' -f1 | head -c 16)...)"
    # pytest's summary: the "short test summary info" lines (failures, errors, skips), then the total
    if grep -q "short test summary info" "$log"; then
      sed -n '/short test summary info/,$p' "$log" | sed '1d; s/^/  /'
    else
      tail -n 1 "$log" | sed 's/^/  /'
    fi
  } >> "$REPORT"
done

echo
cat "$REPORT"
exit $status
