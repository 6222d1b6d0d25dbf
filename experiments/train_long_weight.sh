#!/usr/bin/env bash
# Buses and trucks weighted 3x (lef train --long-weight 3; docs/performance.md, "Long vehicles weighted"):
# `bash experiments/train_long_weight.sh lef|single|plain` fine-tunes one real-time model 2,500 steps
# more from its 15,000-step average, one thread, the same samples for all (--seed 23), a peak rate of 2e-4
# and a moving average (--ema 0.999): lef from checkpoints/lef_rt5/shipped.pt (experiments/
# train_realtime5.sh), single from runs/single_rt5/shipped.pt (experiments/train_single_rt5.sh), and plain,
# the control: the LEF the same way without the weight. About 20 minutes of one core alone, 40 beside
# another. Each is shipped at 1,024 seeds / 4,096 cells and scored on seeds 0-3 (the model card's
# command), on seeds 4-7 and on the real frames.
set -euo pipefail
S=sim64,sim64,sim64,av2_2x_vlp32c,hdl64e,hdl32e
COMMON="--seed 23 --steps 2500 --lr 2e-4 --ema 0.999 --rotate-share 0.5 --sensors $S --parked-rows 0.3 \
  --threads 1 --diffusion-sparse --stage-blocks 0,1,1,1"
R=runs/long/$1
case $1 in
  lef) lef train -o $R --init checkpoints/lef_rt5/shipped.pt --fusion-history-sets --long-weight 3 $COMMON ;;
  plain) lef train -o $R --init checkpoints/lef_rt5/shipped.pt --fusion-history-sets $COMMON ;;
  single) lef train -o $R --init runs/single_rt5/shipped.pt --fusion none --long-weight 3 $COMMON ;;
  *) echo "usage: $0 lef|single|plain" >&2; exit 2 ;;
esac
lef ship --checkpoint $R/last.pt -o $R/shipped.pt --diffusion-seeds 1024 --diffusion-capacity 4096
lef export --checkpoint $R/shipped.pt -o $R/model.onnx --parity-frames 1
lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 --model $R/model.onnx -o $R/eval.json
lef eval --seeds 4-7 --frames 40 --score-threshold 0.05 --threads 1 --model $R/model.onnx -o $R/eval47.json
lef eval-real --data ../shared/data/real --threads 1 --model $R/model.onnx -o $R/eval_real.json
