#!/usr/bin/env bash
# The single-frame model of the real-time LEF's graph (experiments/train_realtime5.sh; docs/performance.md,
# "Real time"), at the LEF's budget: the LEF is 15,000 steps from the shipped weights (2,500 lattice +
# 2,500 rt3 + 10,000 rt5), so this is one 15,000-step run from lef_single.pt at the same peak rate (5e-4),
# the same graph (the 9 x 9 lattice diffusion, one stride-2 block; the fusion options do not apply), the same
# sensors and world, a moving average (--ema 0.999), one thread. A copy of the average is shipped every
# 2,500 steps (runs/single_rt5/curve/). Resumable: a second call goes on from runs/single_rt5/last.pt, or
# from its state at step 7,750 in git history (b247eea:checkpoints/single_rt5/). At the end it ships at 1,024 seeds /
# 4,096 cells and scores with the model card's command.
set -euo pipefail
R=runs/single_rt5
mkdir -p $R $R/curve
if [ ! -f $R/last.pt ]; then  # the run's state at step 7,750, the repository's checkpoint until it shipped
  for f in last.pt train_config.json; do git show b247eea:checkpoints/single_rt5/$f > $R/$f; done
fi
# it starts from the release before the real-time pair (commit d4fbd5b), which git history keeps
git show d4fbd5b:model_src/lef_model/weights/lef_single.pt > $R/release_single.pt
S=sim64,sim64,sim64,av2_2x_vlp32c,hdl64e,hdl32e
lef train -o $R --fusion none --init $R/release_single.pt --seed 20 --steps 15000 --lr 5e-4 \
  --ema 0.999 --rotate-share 0.5 --sensors $S --parked-rows 0.3 --threads 1 --diffusion-sparse \
  --stage-blocks 0,1,1,1 &
TRAIN=$!
. experiments/curve_copies.sh
curve_copies $R $R/curve 2500 $TRAIN
wait $TRAIN
lef ship --checkpoint $R/last.pt -o $R/shipped.pt --diffusion-seeds 1024 --diffusion-capacity 4096
lef export --checkpoint $R/shipped.pt -o $R/model.onnx
lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 --model $R/model.onnx -o $R/eval.json
lef eval-real --data ../shared/data/real --threads 1 --model $R/model.onnx -o $R/eval_real.json
