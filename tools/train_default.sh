#!/usr/bin/env bash
# The training recipe behind the shipped default weights (ltnet/weights/ltnet_default.pt), resumable.
# Synthetic data only (no stereo set can be downloaded here): the ray-cast scenes of generator v2
# (docs/synthetic_v2.md) with disparities over the network's whole range, batch 2 of 192x384 crops,
# Adam with cosine warm restarts, an exponential moving average of the weights (the EMA snapshots
# ema_step_<N>.pt are what bench.checkpoints scores and what ships), the forward pass under bf16
# autocast where the hardware runs bf16 natively (--precision auto; fp32 elsewhere, where emulated
# bf16 is many times slower), the channels-last fast path. docs/default_weights.md records the runs.
#   tools/train_default.sh [OUT_DIR] [STEPS] [extra ltnet train options...]
# With no --init-weights among the extra options it continues from the shipped weights. On a
# machine with CUDA the same command trains on the GPU (the operators use their plain-torch
# references there).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-runs/default}
steps=${2:-3000}
shift $(( $# > 2 ? 2 : $# ))
init=()
[[ " $* " != *" --init-weights "* ]] && init=(--init-weights ltnet/weights/ltnet_default.pt)
# Passive OpenMP waiting: on a shared 2-core machine spinning threads made steps 2-6x slower.
export OMP_WAIT_POLICY=${OMP_WAIT_POLICY:-PASSIVE}
exec "${LTNET_BIN:-.venv/bin}/ltnet" train --dataset synthetic --dataset-arg scene=v2 --dataset-arg max_disp=192 \
  --steps "$steps" --batch-size 2 --crop 192 384 --max-disp 192 \
  --schedule cosine --lr 3e-4 --min-lr 3e-5 --cycle-steps 600 --warmup-steps 20 --ema-decay 0.998 \
  --precision auto --no-jitter "${init[@]}" --workers 1 --checkpoint-every 50 --snapshot-every 200 \
  --keep-snapshots 0 --log-every 10 --out "$out" --resume --no-progress "$@"
