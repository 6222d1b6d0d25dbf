#!/usr/bin/env bash
# The training of the shipped weights, as it ran: `bash experiments/train_shipped.sh` from the repository
# root. On this project's 2-core CPU, one thread a run: step 1 took about 2.2 hours, step 2 about 110
# minutes (LEF; the single-frame run beside it about 70), step 3 STEP3_TIME. results/model_card.md tells
# the story.
set -euo pipefail
T="--threads 1"

# 1. The single-frame model: 3,800 steps without the corner loss, on the three cosine schedules it ran on,
#    with the targets of then (--targets round: boxes whose centre the crop holds, round heatmaps).
lef train -o runs/single --fusion none --steps 2400 --stop-step 2000 --corner-weight 0 --targets round $T
lef train -o runs/single --fusion none --steps 4400 --stop-step 2450 --corner-weight 0 --targets round $T
lef train -o runs/single --fusion none --steps 3800 --corner-weight 0 --targets round $T

# 2. Both shipped models start from it and train 3,000 steps more on new sequences (--seed 1), with the
#    corner loss: the single-frame model as it is, LEF with its fusion stage (which starts as the
#    identity). The same samples and steps for both.
lef train -o runs/single_ft --fusion none --init runs/single/last.pt --seed 1 --steps 3000 --targets round $T &
lef train -o runs/lef_ft --init runs/single/last.pt --seed 1 --steps 3000 --targets round $T
wait

# 3. Both resume at step 3,000 on a 5,400-step schedule (the learning rate back up to 9e-4, then down to
#    1e-4), with the long-vehicle targets (--targets long: a crop keeps the boxes it cuts, heatmaps
#    stretched along buses and trucks). The same samples and steps for both again.
lef train -o runs/single_ft --fusion none --seed 1 --steps 5400 $T &
lef train -o runs/lef_ft --seed 1 --steps 5400 $T
wait

# 4. Ship, export (parity-gated), regenerate the golden fixtures.
lef ship --checkpoint runs/lef_ft/last.pt -o model_src/lef_model/weights/lef.pt --alphas 0,0,0
lef ship --checkpoint runs/single_ft/last.pt -o model_src/lef_model/weights/lef_single.pt --alphas 0,0,0
lef export --checkpoint model_src/lef_model/weights/lef.pt -o runtime/lef_runtime/models/lef.onnx
python golden/make_golden.py
