#!/usr/bin/env bash
# The training of the shipped weights, as it ran: `bash experiments/train_shipped.sh` from the repository
# root. On this project's 2-core CPU, one thread a run: step 1 took about 2.2 hours, step 2 about 110
# minutes (LEF; the single-frame run beside it about 70), step 3 about 96 minutes (LEF; the
# single-frame run 64; the time budget stopped LEF at 2,565 steps, and the same command resumed it). results/model_card.md tells
# the story.
set -euo pipefail
T="--threads 1 --rotate 0"  # these runs predate the crop rotation (lef train --rotate, default 180)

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

# 3. Both fine-tune from step 2 with attention geometry (every window attention layer also tells a token
#    where the keys it attends to lie; the new layers start at zero) and the long-vehicle targets
#    (--targets long, the default: a crop keeps the boxes it cuts, heatmaps stretched along buses and
#    trucks), on new sequences (--seed 2), 2,600 steps at a peak learning rate of 1e-3. The same samples
#    and steps for both again.
lef train -o runs/single_geo --fusion none --init runs/single_ft/last.pt --seed 2 --steps 2600 --lr 1e-3 $T &
lef train -o runs/lef_geo --init runs/lef_ft/last.pt --seed 2 --steps 2600 --lr 1e-3 $T
wait

# 4. Ship with the box refinement on (it has no weights; added after training), export (parity-gated),
#    regenerate the golden fixtures.
lef ship --checkpoint runs/lef_geo/last.pt -o model_src/lef_model/weights/lef.pt --alphas 0,0,0 --refine
lef ship --checkpoint runs/single_geo/last.pt -o model_src/lef_model/weights/lef_single.pt --alphas 0,0,0 --refine
lef export --checkpoint model_src/lef_model/weights/lef.pt -o runtime/lef_runtime/models/lef.onnx
python golden/make_golden.py
