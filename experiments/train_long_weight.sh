#!/usr/bin/env bash
# Buses and trucks weighted 3x (lef train --long-weight 3; docs/performance.md, "Long vehicles weighted"):
# both real-time models fine-tune 2,500 steps more from their 15,000-step averages, side by side, one
# thread each, the same samples (--seed 23), a peak rate of 2e-4 and a moving average (--ema 0.999):
# the LEF from checkpoints/lef_rt5/shipped.pt (experiments/train_realtime5.sh), the single-frame model
# from runs/single_rt5/shipped.pt (experiments/train_single_rt5.sh). About 45 minutes of both cores.
# Each is shipped at 1,024 seeds / 4,096 cells and scored on seeds 0-3 (the model card's command), on
# seeds 4-7, and on the real frames.
set -euo pipefail
S=sim64,sim64,sim64,av2_2x_vlp32c,hdl64e,hdl32e
COMMON="--seed 23 --steps 2500 --lr 2e-4 --ema 0.999 --rotate-share 0.5 --sensors $S --parked-rows 0.3 \
  --threads 1 --diffusion-sparse --stage-blocks 0,1,1,1 --long-weight 3"
lef train -o runs/long/lef --init checkpoints/lef_rt5/shipped.pt --fusion-history-sets $COMMON &
LEF=$!
lef train -o runs/long/single --fusion none --init runs/single_rt5/shipped.pt $COMMON &
SINGLE=$!
wait $LEF $SINGLE
score() {
  local R=$1
  lef ship --checkpoint $R/last.pt -o $R/shipped.pt --diffusion-seeds 1024 --diffusion-capacity 4096
  lef export --checkpoint $R/shipped.pt -o $R/model.onnx --parity-frames 1
  lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 --model $R/model.onnx -o $R/eval.json
  lef eval --seeds 4-7 --frames 40 --score-threshold 0.05 --threads 1 --model $R/model.onnx -o $R/eval47.json
  lef eval-real --data ../shared/data/real --threads 1 --model $R/model.onnx -o $R/eval_real.json
}
score runs/long/lef &
score runs/long/single
wait
