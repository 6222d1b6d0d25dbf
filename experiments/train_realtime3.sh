#!/usr/bin/env bash
# The third real-time candidate (docs/performance.md, "Real time"): the lattice LEF (experiments/
# train_realtime.sh) with its fusion window attention on the history's attention sets alone
# (--fusion-history-sets; 0.608 / 0.546 of the bundled graph's time untrained), 2,500 steps more from the
# lattice's weights, the same recipe, one thread; then shipped at 1,024 / 4,096 and scored. Its last state
# (step 2,500 of 2,500) was the repository's resumable checkpoint, checkpoints/lef_rt3/ (5.6 MB, commit
# 0851fae): this script takes it back from git history, so that it only ships and scores it.
set -euo pipefail
mkdir -p runs/lef_rt3
if [ ! -f runs/lef_rt3/last.pt ]; then  # its last state, in git history since checkpoints/lef_rt5 replaced it
  for f in last.pt train_config.json; do git show 0851fae:checkpoints/lef_rt3/$f > runs/lef_rt3/$f; done
fi
[ -f runs/lef_sparse/last.pt ] || [ -f runs/lef_rt3/last.pt ] || bash experiments/train_realtime.sh
S=sim64,sim64,sim64,av2_2x_vlp32c,hdl64e,hdl32e
R=runs/lef_rt3
lef train -o $R --init runs/lef_sparse/last.pt --seed 16 --steps 2500 --lr 5e-4 --rotate-share 0.5 --sensors $S \
  --parked-rows 0.3 --threads 1 --diffusion-sparse --stage-blocks 0,1,1,1 --fusion-history-sets
lef ship --checkpoint $R/last.pt -o $R/shipped.pt --diffusion-seeds 1024 --diffusion-capacity 4096
lef export --checkpoint $R/shipped.pt -o $R/model.onnx
lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 --model $R/model.onnx -o $R/eval.json
lef eval-real --data ../shared/data/real --threads 1 --model $R/model.onnx -o $R/eval_real.json
