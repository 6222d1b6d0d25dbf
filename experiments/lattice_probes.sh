#!/usr/bin/env bash
# The trained lattice LEF (runs/lef_sparse, experiments/train_realtime.sh) with graph constants cut further,
# no retraining: the box refinement off (it has no weights), and 512 seeds / 3,072 cells. Each is shipped,
# exported and scored as the model card scores (seeds 0-3 x 40) and on the real frames.
#   bash experiments/lattice_probes.sh      (about 10 minutes a probe here)
set -euo pipefail
R=runs/lef_sparse
probe() {  # NAME, then lef ship options
  local name=$1; shift
  lef ship --checkpoint $R/last.pt -o $R/$name.pt "$@"
  lef export --checkpoint $R/$name.pt -o $R/$name.onnx
  mkdir -p $R/$name
  lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 --model $R/$name.onnx -o $R/$name/eval.json
  lef eval-real --data ../shared/data/real --threads 1 --model $R/$name.onnx -o $R/$name/eval_real.json
}
probe no_refine --diffusion-seeds 1024 --diffusion-capacity 4096 --no-refine
probe seeds512 --diffusion-seeds 512 --diffusion-capacity 3072
