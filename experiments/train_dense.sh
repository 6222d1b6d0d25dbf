#!/usr/bin/env bash
# This release (#35): both models with the stride-2 dense head in place of the voxel diffusion, one
# stride-2 attention block instead of two, warm-started from the previous release's files
# (experiments/train_ax3.sh step 15): every weight whose name and shape fit, the dense blocks starting as
# the identity, the box offsets halved for the coarser cells (lef_model.train.initialise_from). The same
# samples and steps for both: 5,000 steps on new sequences (--seed 12) in the world of train_ax3.sh's
# last runs. About 60 minutes for LEF and 35 for the single-frame model, side by side at one thread
# each, on this project's 2-core CPU on 2026-12-24 (a fast day of the host: 220 GMAC/s).
set -euo pipefail
S=sim64,sim64,sim64,av2_2x_vlp32c,hdl64e,hdl32e
DENSE="--head-stride 2 --dense-blocks 2 --stage-blocks 0,1,1,1"
lef train -o runs/single_dense --fusion none --init model_src/lef_model/weights/lef_single.pt $DENSE \
  --seed 12 --steps 5000 --lr 5e-4 --rotate-share 0.5 --sensors $S --parked-rows 0.3 --threads 1 &
lef train -o runs/lef_dense --init model_src/lef_model/weights/lef.pt $DENSE \
  --seed 12 --steps 5000 --lr 5e-4 --rotate-share 0.5 --sensors $S --parked-rows 0.3 --threads 1
wait
# The shipped files: the IoU alpha of the previous release, the box refinement, and capacities that cut
# nothing on the labelled real frames (experiments/capacity_cuts.py): P = 16,384 pillars and 8,192 /
# 4,096 / 2,048 tokens at strides 2 / 4 / 8.
CAP="--alphas 0.25,0.25,0.25 --refine --max-pillars 16384 --coarse-capacity 8192,4096,2048"
lef ship --checkpoint runs/lef_dense/last.pt -o model_src/lef_model/weights/lef.pt $CAP
lef ship --checkpoint runs/single_dense/last.pt -o model_src/lef_model/weights/lef_single.pt $CAP
lef export --checkpoint model_src/lef_model/weights/lef.pt -o runtime/lef_runtime/models/lef.onnx
