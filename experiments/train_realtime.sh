#!/usr/bin/env bash
# The real-time issue's candidate in training (docs/performance.md, "Smaller diffusions, timed and trained"):
# the LEF with the 9 x 9 lattice diffusion (--diffusion-sparse) and one stride-2 attention block, from the
# shipped weights, 2,500 steps at 5e-4 on new sequences (--seed 14): about 30 minutes here, run over two
# sessions. The next candidates start from its last state (train_realtime2.sh, train_realtime3.sh); it is
# not kept (the repository's one resumable checkpoint is a later run's), so a fresh clone trains this one
# again from the shipped weights.
set -euo pipefail
mkdir -p runs/lef_sparse
# it starts from the release before the real-time pair (commit d4fbd5b), which git history keeps
git show d4fbd5b:model_src/lef_model/weights/lef.pt > runs/lef_sparse/release_lef.pt
S=sim64,sim64,sim64,av2_2x_vlp32c,hdl64e,hdl32e
lef train -o runs/lef_sparse --init runs/lef_sparse/release_lef.pt --seed 14 --steps 2500 --lr 5e-4 \
  --rotate-share 0.5 --sensors $S --parked-rows 0.3 --threads 2 --diffusion-sparse --stage-blocks 0,1,1,1
# shipped at the timed constants, then scored as the model card scores:
lef ship --checkpoint runs/lef_sparse/last.pt -o runs/lef_sparse/shipped.pt --diffusion-seeds 1024 \
  --diffusion-capacity 4096
lef export --checkpoint runs/lef_sparse/shipped.pt -o runs/lef_sparse/model.onnx
lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 --model runs/lef_sparse/model.onnx \
  -o runs/lef_sparse/eval.json
lef eval-real --data ../shared/data/real --model runs/lef_sparse/model.onnx -o runs/lef_sparse/eval_real.json
