#!/usr/bin/env bash
# One machine stands in for the others: runs the tests whose result depends on the instruction set
# under each level this CPU can emulate, capping oneDNN (ONEDNN_MAX_CPU_ISA) and ATen's vectorised
# kernels (ATEN_CPU_CAPABILITY) together. Writes build/isa/report.txt, one line per level,
# "LEVEL: N passed, M failed, K skipped", and build/isa/details.txt (each level's settings, the ISA
# oneDNN reported running, ATen's capability, what precision "auto" picked); fails if any failed.
#
#   tools/test_isa.sh                          # make test-isa
#   ISA_LEVELS="avx2 native" tools/test_isa.sh # some levels only
#   ISA_NATIVE=0 tools/test_isa.sh             # all but native (CI: `make test` just ran the suite natively)
#   tools/test_isa.sh --list                   # the levels it would run
#
# The levels, each where /proc/cpuinfo has its flags (a level above the CPU is never set: ATen
# trusts ATEN_CPU_CAPABILITY and would run instructions the CPU lacks):
#   default           ATen default (scalar / SSE),  oneDNN SSE41              (sse4_1)
#   avx2              ATen avx2,   oneDNN AVX2                                 (avx2 fma)
#   avx512_core       ATen avx512, oneDNN AVX512_CORE: bf16 emulated          (avx512f/bw/vl/dq)
#   avx512_core_bf16  ATen avx512, oneDNN AVX512_CORE_BF16: bf16 native       (+ avx512_vnni avx512_bf16)
#   avx512_core_amx   ATen avx512, oneDNN AVX512_CORE_AMX: AMX tiles          (+ amx_tile amx_bf16)
#   native            neither variable set: what a user gets
# ltnet's own kernels are compiled for the build machine (-march=native) and are not capped.
#
# The tests: the operator tests (ATen's kernels are their reference), the precision decisions,
# the optimised inference path (and its docstring example), the shipped weights' recorded scores
# and bf16 bound (not their scale-1.25 cases: slow, and the same kernels as the recorded-score
# test), and every test marked bf16_inference or bf16_training (conftest.py skips them where the
# level cannot run them).
#
# Environment: BUILD_VENV (.venv, as `make install` leaves it), ISA_LEVELS (default: every level
# the CPU has, lowest first), ISA_NATIVE (0: leave native out of the default), LTNET_SHARED as for
# the tests. On a 2-core AVX2 EPYC (Zen 3) under load: default 192 s, avx2 105 s, native 102 s.
set -uo pipefail
cd "$(dirname "$0")/.."

BUILD_VENV=${BUILD_VENV:-.venv}
PY="$BUILD_VENV/bin/python"
OUT=build/isa
mkdir -p "$OUT"
REPORT="$OUT/report.txt"
DETAILS="$OUT/details.txt"

# Whole files, and files of which only the marked tests run.
FILES=(tests/ops tests/test_precision.py tests/model/test_optimize.py ltnet/model/optimize.py tests/model/test_default_weights.py)
DESELECT=(--deselect tests/model/test_default_weights.py::test_scale_1_25_lowers_epe_on_the_indoor_pairs)
MARKED=(tests/test_inference.py tests/test_confidence.py tests/train/test_train.py tests/test_adapt.py tests/train/test_adapt_folder.py)

flags=" $(grep -m1 -E '^(flags|Features)' /proc/cpuinfo 2>/dev/null | cut -d: -f2) "
has() { for f in "$@"; do [[ "$flags" == *" $f "* ]] || return 1; done; }

available=()
has sse4_1 && available+=(default)
has avx2 fma && available+=(avx2)
if has avx512f avx512bw avx512vl avx512dq; then
  available+=(avx512_core)
  has avx512_vnni avx512_bf16 && available+=(avx512_core_bf16)
  has avx512_vnni avx512_bf16 amx_tile amx_bf16 && available+=(avx512_core_amx)
fi
available+=(native)
if [ -n "${ISA_LEVELS:-}" ]; then
  levels=($ISA_LEVELS)
elif [ "${ISA_NATIVE:-1}" = 0 ]; then
  levels=("${available[@]:0:${#available[@]}-1}")
else
  levels=("${available[@]}")
fi
if [ "${1:-}" = "--list" ]; then  # the levels a run would test, nothing run
  echo "${levels[@]}"
  exit 0
fi

settings() {  # level -> "ATEN_CPU_CAPABILITY=... ONEDNN_MAX_CPU_ISA=..." (empty for native)
  case "$1" in
    default) echo "ATEN_CPU_CAPABILITY=default ONEDNN_MAX_CPU_ISA=SSE41" ;;
    avx2) echo "ATEN_CPU_CAPABILITY=avx2 ONEDNN_MAX_CPU_ISA=AVX2" ;;
    avx512_core) echo "ATEN_CPU_CAPABILITY=avx512 ONEDNN_MAX_CPU_ISA=AVX512_CORE" ;;
    avx512_core_bf16) echo "ATEN_CPU_CAPABILITY=avx512 ONEDNN_MAX_CPU_ISA=AVX512_CORE_BF16" ;;
    avx512_core_amx) echo "ATEN_CPU_CAPABILITY=avx512 ONEDNN_MAX_CPU_ISA=AVX512_CORE_AMX" ;;
    native) echo "" ;;
    *) return 1 ;;
  esac
}

# What runs under a level: oneDNN's own report of its ISA (one verbose convolution), ATen's.
probe='
import torch
from ltnet.precision import onednn_isa_cap, resolve_precision
with torch.no_grad():
    torch.nn.Conv2d(16, 16, 3)(torch.rand(2, 16, 32, 32))
print("aten", torch.backends.cpu.get_cpu_capability(), "| ltnet reads cap", onednn_isa_cap(),
      "| auto:", *resolve_precision("auto"))
'

# Sums the junit files given: "passed failed skipped" (errors count as failed).
count='
import sys, xml.etree.ElementTree as ET
p = f = s = 0
for path in sys.argv[1:]:
    for suite in ET.parse(path).getroot().iter("testsuite"):
        t, fl, e, sk = (int(suite.get(k, 0)) for k in ("tests", "failures", "errors", "skipped"))
        p += t - fl - e - sk; f += fl + e; s += sk
print(p, f, s)
'

for level in "${levels[@]}"; do
  settings "$level" > /dev/null || { echo "test_isa.sh: unknown level $level (this CPU's: ${available[*]})" >&2; exit 2; }
  if [[ " ${available[*]} " != *" $level "* ]]; then
    echo "test_isa.sh: this CPU cannot run level $level (its levels: ${available[*]})" >&2
    exit 2
  fi
done

model=$(grep -m1 -E '^model name' /proc/cpuinfo 2>/dev/null | cut -d: -f2- | sed 's/^ //')
{
  echo "ltnet test-isa ($(date -u '+%Y-%m-%d %H:%M UTC'), commit $(git rev-parse --short HEAD 2>/dev/null)$(git diff --quiet HEAD -- . 2>/dev/null || echo ', uncommitted changes'))"
  echo "cpu: ${model:-unknown}; levels it has: ${available[*]}"
} > "$DETAILS"
: > "$REPORT"
status=0
for level in "${levels[@]}"; do
  env_vars=$(settings "$level")
  echo "== $level ${env_vars:-(no cap)}"
  start=$(date +%s)
  runs=("$OUT/$level-files.xml" "$OUT/$level-marked.xml")
  rm -f "${runs[@]}"
  # pytest's exit status is not used: the counts come from its junit files (5, nothing collected, is fine).
  env $env_vars "$BUILD_VENV/bin/pytest" -q -p no:cacheprovider -rfEs "${FILES[@]}" "${DESELECT[@]}" \
    --junitxml="${runs[0]}" > "$OUT/$level-files.log" 2>&1
  env $env_vars "$BUILD_VENV/bin/pytest" -q -p no:cacheprovider -rfEs -m "bf16_inference or bf16_training" \
    "${MARKED[@]}" --junitxml="${runs[1]}" > "$OUT/$level-marked.log" 2>&1
  present=()
  for run in "${runs[@]}"; do [ -f "$run" ] && present+=("$run"); done
  if [ ${#present[@]} -ne 2 ]; then
    echo "test_isa.sh: pytest wrote no results for $level (see $OUT/$level-*.log)" >&2
    read -r passed failed skipped <<< "0 1 0"
  else
    read -r passed failed skipped <<< "$("$PY" -c "$count" "${present[@]}")"
  fi
  line="$level: $passed passed, $failed failed, $skipped skipped"
  echo "$line" | tee -a "$REPORT"
  [ "$failed" -eq 0 ] || status=1
  probed=$(env $env_vars ONEDNN_VERBOSE=1 "$PY" -c "$probe" 2>&1)
  seen=$(grep -o 'isa:[^,]*' <<< "$probed" | head -1)
  summary=$(grep '^aten ' <<< "$probed" | tail -1)
  {
    echo
    echo "$line  ($(($(date +%s) - start)) s)"
    echo "  set: ${env_vars:-nothing}"
    echo "  oneDNN ran: ${seen:-isa:(not reported)}; $summary" | sed 's/ran: isa:/ran: /' 
    grep -hE '^(FAILED|ERROR) ' "$OUT/$level-files.log" "$OUT/$level-marked.log" | sed 's/^/  /'
  } >> "$DETAILS"
done
echo
cat "$REPORT"
echo "(details: $DETAILS)"
exit $status
