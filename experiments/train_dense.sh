#!/usr/bin/env bash
# Tried, not shipped (docs/performance.md, "Where the step stands (2026-12-24)"): both models with the
# stride-2 dense head in place of the voxel diffusion and one stride-2 attention block instead of two,
# warm-started from the shipped files (experiments/train_ax3.sh step 15): every weight whose name and
# shape fit, the dense blocks starting as the identity, the box offsets halved for the coarser cells
# (lef_model.train.initialise_from). The same samples and steps for both: 5,000 steps on new sequences
# (--seed 12) in the world of train_ax3.sh's last runs, at one thread each, side by side: about 35
# minutes for the single-frame model on 2026-12-24 (a fast day of the host, 180-220 GMAC/s). The LEF
# run was stopped at step 1,750, once the single-frame model showed where the head fails (pedestrians
# and cyclists placed too loosely); `python experiments/dense_head_accuracy.py` scores the runs.
set -euo pipefail
S=sim64,sim64,sim64,av2_2x_vlp32c,hdl64e,hdl32e
DENSE="--head-stride 2 --dense-blocks 2 --stage-blocks 0,1,1,1 --seed 12 --steps 5000 --lr 5e-4 \
  --rotate-share 0.5 --sensors $S --parked-rows 0.3 --threads 1"
lef train -o runs/single_dense --fusion none --init model_src/lef_model/weights/lef_single.pt $DENSE &
lef train -o runs/lef_dense --init model_src/lef_model/weights/lef.pt $DENSE
wait
# The same single-frame run with each stride-2 cell joining its four children side by side.
lef train -o runs/single_concat --fusion none --init model_src/lef_model/weights/lef_single.pt $DENSE \
  --dense-pool concat
