#!/usr/bin/env bash
# Buses' and trucks' heatmaps stretched to a third of their length's sigma (lef train --length-sigma-divisor
# 4, from 12; docs/performance.md, "Where the long vehicles are lost"): the shipped LEF fine-tuned 2,500
# steps more, one thread, seed 23, a peak rate of 2e-4 and a moving average (--ema 0.999), the recipe
# of the long-weight trial it is compared with (results/speed/long_weight.json). About 40 minutes of one
# core beside another run. Shipped and scored on seeds 0-3 (the model card's command), 4-7 and the real frames.
set -euo pipefail
S=sim64,sim64,sim64,av2_2x_vlp32c,hdl64e,hdl32e
R=runs/length_sigma
lef train -o $R --init model_src/lef_model/weights/lef.pt --fusion-history-sets --length-sigma-divisor 4 \
  --seed 23 --steps 2500 --lr 2e-4 --ema 0.999 --rotate-share 0.5 --sensors $S --parked-rows 0.3 --threads 1 \
  --diffusion-sparse --stage-blocks 0,1,1,1
lef ship --checkpoint $R/last.pt -o $R/shipped.pt
lef export --checkpoint $R/shipped.pt -o $R/model.onnx --parity-frames 1
lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 --model $R/model.onnx -o $R/eval.json
lef eval --seeds 4-7 --frames 40 --score-threshold 0.05 --threads 1 --model $R/model.onnx -o $R/eval47.json
lef eval-real --data ../shared/data/real --threads 1 --model $R/model.onnx -o $R/eval_real.json
