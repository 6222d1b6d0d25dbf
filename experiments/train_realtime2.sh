#!/usr/bin/env bash
# The real-time candidate after the lattice (docs/performance.md, "Real time"): the 9 x 9 lattice diffusion,
# one stride-2 block, no stride-8 block, no window attention in the fusion stage (0.570 / 0.534 of the
# bundled graph's time untrained). Both models, the same budget from their shipped weights: the LEF goes
# on 2,500 steps from the lattice run (experiments/train_realtime.sh: 5,000 in all), the single-frame model
# 5,000 steps from lef_single.pt; the same recipe otherwise, one thread each, side by side.
# A session that stops them commits the LEF's state to checkpoints/ (the one resumable checkpoint).
set -euo pipefail
[ -f runs/lef_sparse/last.pt ] || bash experiments/train_realtime.sh  # the lattice it starts from
S=sim64,sim64,sim64,av2_2x_vlp32c,hdl64e,hdl32e
COMMON="--seed 15 --lr 5e-4 --rotate-share 0.5 --sensors $S --parked-rows 0.3 --threads 1 --diffusion-sparse \
  --stage-blocks 0,1,1,0"
lef train -o runs/lef_rt2 --init runs/lef_sparse/last.pt --steps 2500 --no-window-fusion $COMMON &
lef train -o runs/single_rt2 --fusion none --init model_src/lef_model/weights/lef_single.pt --steps 5000 $COMMON
wait
for run in lef_rt2 single_rt2; do
  lef ship --checkpoint runs/$run/last.pt -o runs/$run/shipped.pt --diffusion-seeds 1024 --diffusion-capacity 4096
  lef export --checkpoint runs/$run/shipped.pt -o runs/$run/model.onnx
  lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 --model runs/$run/model.onnx \
    -o runs/$run/eval.json
  lef eval-real --data ../shared/data/real --threads 1 --model runs/$run/model.onnx -o runs/$run/eval_real.json
done
