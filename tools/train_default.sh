#!/usr/bin/env bash
# The training recipe behind the shipped default weights (ltnet/weights/ltnet_default.pt), resumable.
# Synthetic data only (no stereo set can be downloaded here), batch 2 of 192x384 crops, disparities
# up to 96 px, Adam with a cosine schedule, the forward pass under bf16 autocast. docs/default_weights.md
# records the runs that made the shipped file and how each snapshot scored.
#   tools/train_default.sh [OUT_DIR] [STEPS] [extra ltnet train options...]
# With no --init-weights among the extra options it starts from the ImageNet MobileNetV2 file when
# that is at ../shared/weights (or $LTNET_IMAGENET_WEIGHTS). On a machine with CUDA the same command
# trains on the GPU (the operators fall back to their plain-torch references there).
set -euo pipefail
cd "$(dirname "$0")/.."
out=${1:-runs/default}
steps=${2:-3600}
shift $(( $# > 2 ? 2 : $# ))
imagenet=${LTNET_IMAGENET_WEIGHTS:-../shared/weights/mobilenet_v2-b0353104.pth}
init=()
[[ -f "$imagenet" && " $* " != *" --init-weights "* ]] && init=(--init-imagenet "$imagenet")
# Passive OpenMP waiting: on a shared 2-core machine spinning threads made steps 2-6x slower.
export OMP_WAIT_POLICY=${OMP_WAIT_POLICY:-PASSIVE}
exec "${LTNET_BIN:-.venv/bin}/ltnet" train --dataset synthetic --steps "$steps" --batch-size 2 --crop 192 384 \
  --max-disp 192 --dataset-arg max_disp=96 --schedule cosine --lr 1e-3 --min-lr 5e-5 --warmup-steps 50 \
  --precision bf16 --no-jitter "${init[@]}" --workers 1 --checkpoint-every 50 --snapshot-every 300 \
  --keep-snapshots 0 --log-every 5 --out "$out" --resume --no-progress "$@"
