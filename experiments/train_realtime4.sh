#!/usr/bin/env bash
# The fourth real-time round (docs/performance.md, "Real time"): the third candidate (the lattice LEF with
# its fusion attention on the history's attention sets, experiments/train_realtime3.sh: 5,000 steps in
# all), now with the cold start (a frame without any history token runs the fusion layer on every set),
# 2,500 steps more at a lower peak rate (3e-4), side by side with the same run without the stride-8
# block; the same samples (seed 17), one thread each. Then each shipped at 1,024 seeds / 4,096 cells and
# at 2,048 / 8,192, and scored with the model card's command and lef eval-real.
set -euo pipefail
mkdir -p runs/rt4
INIT=checkpoints/lef_rt3/last.pt  # rt3's last state, in git history since checkpoints/lef_rt5 replaced it
if [ ! -f $INIT ]; then git show 0851fae:$INIT > runs/rt4/rt3_last.pt; INIT=runs/rt4/rt3_last.pt; fi
S=sim64,sim64,sim64,av2_2x_vlp32c,hdl64e,hdl32e
COMMON="--init $INIT --seed 17 --steps 2500 --lr 3e-4 --rotate-share 0.5 --sensors $S \
  --parked-rows 0.3 --threads 1 --diffusion-sparse --fusion-history-sets"
lef train -o runs/rt4/lef --stage-blocks 0,1,1,1 $COMMON &
lef train -o runs/rt4/lef_nos8 --stage-blocks 0,1,1,0 $COMMON
wait
for run in lef lef_nos8; do
  R=runs/rt4/$run
  for cut in 1024,4096 2048,8192; do
    seeds=${cut%,*} cells=${cut#*,} out=$R/s$seeds
    mkdir -p $out
    lef ship --checkpoint $R/last.pt -o $out/shipped.pt --diffusion-seeds $seeds --diffusion-capacity $cells
    lef export --checkpoint $out/shipped.pt -o $out/model.onnx
    lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 --model $out/model.onnx -o $out/eval.json
    lef eval-real --data ../shared/data/real --threads 1 --model $out/model.onnx -o $out/eval_real.json
  done
done
