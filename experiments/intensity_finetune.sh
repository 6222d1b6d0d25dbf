#!/usr/bin/env bash
# What a sensor-independent intensity does (docs/real_sweeps.md, "Intensity"): the same 1,500-step fine-tune
# from each shipped model's weights, the same samples (--seed 13), with each training sequence's intensity
# response (SimConfig.intensity_gamma) drawn log-uniform in [1/2, 2] and in [1/3, 3] (--intensity-gamma 2,
# 3), and for the LEF without it (the control). One thread each, two or three side by side (about 25-35
# minutes a run here, 2026-12-25). Then each is shipped, exported and scored on the real frames and on the
# model card's seeds 0-3 x 40 (the validation world, gamma 1), and summarised into
# results/clutter/intensity.json.
set -euo pipefail
S=sim64,sim64,sim64,av2_2x_vlp32c,hdl64e,hdl32e
W=model_src/lef_model/weights
C="--seed 13 --steps 1500 --lr 5e-4 --ema 0.999 --rotate-share 0.5 --sensors $S --parked-rows 0.3 --threads 1 \
  --diffusion-sparse --stage-blocks 0,1,1,1"
LEF="--init $W/lef.pt --fusion-history-sets $C"
SINGLE="--init $W/lef_single.pt --fusion none $C"
lef train -o runs/lef_gamma1 $LEF &
lef train -o runs/lef_gamma3 $LEF --intensity-gamma 3
wait
lef train -o runs/lef_gamma2 $LEF --intensity-gamma 2 &
lef train -o runs/single_gamma3 $SINGLE --intensity-gamma 3 &
lef train -o runs/single_gamma2 $SINGLE --intensity-gamma 2
wait
bash experiments/score_runs.sh 1 lef_gamma1 lef_gamma2 lef_gamma3 single_gamma2 single_gamma3
mkdir -p runs/shipped_single
cp results/eval_single.json runs/shipped_single/eval.json
cp results/eval_real_single.json runs/shipped_single/eval_real.json
python experiments/summarise_runs.py results/clutter/intensity.json shipped=results control=runs/lef_gamma1 \
  gamma2=runs/lef_gamma2 gamma3=runs/lef_gamma3 shipped_single=runs/shipped_single \
  single_gamma2=runs/single_gamma2 single_gamma3=runs/single_gamma3
