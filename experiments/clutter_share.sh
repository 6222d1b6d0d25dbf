#!/usr/bin/env bash
# Does a dose of the clutter world cost the real-time LEF less than the whole of it did (docs/real_sweeps.md)?
# From the moving average of experiments/train_realtime5.sh at step 4,000 (runs/rt5/curve/step_4000.pt),
# 1,200 steps with 30 % of the training sequences drawn in the clutter world (--world-share 0.3), the rt5
# recipe otherwise, one thread; then shipped at 1,024 seeds / 4,096 cells and scored with the model card's
# command and on the real frames, beside the long run's own curve (which goes on without clutter).
set -euo pipefail
R=runs/clutter_share
S=sim64,sim64,sim64,av2_2x_vlp32c,hdl64e,hdl32e
lef train -o $R --init runs/rt5/curve/step_4000.pt --seed 21 --steps 1200 --lr 5e-4 --ema 0.999 --rotate-share 0.5 \
  --sensors $S --parked-rows 0.3 --threads 1 --diffusion-sparse --stage-blocks 0,1,1,1 --fusion-history-sets \
  --world clutter --world-share 0.3
lef ship --checkpoint $R/last.pt -o $R/shipped.pt --diffusion-seeds 1024 --diffusion-capacity 4096
lef export --checkpoint $R/shipped.pt -o $R/model.onnx --parity-frames 1
lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 --model $R/model.onnx -o $R/eval.json
lef eval-real --data ../shared/data/real --threads 1 --model $R/model.onnx -o $R/eval_real.json
