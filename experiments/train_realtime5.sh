#!/usr/bin/env bash
# The fifth real-time round (docs/performance.md, "Real time"): rt3's weights (checkpoints/lef_rt3 in git
# history, commit 0851fae; experiments/train_realtime3.sh) trained 10,000 steps more at rt3's own peak
# rate, 5e-4, with a moving average of the weights (--ema 0.999), one thread: about 2 h 50 min of one core,
# over two sessions (it resumes from runs/rt5/lef/last.pt). A copy of the average is shipped every 500 steps
# (runs/rt5/curve/) for a learning curve. At the end the average is shipped at 1,024 seeds / 4,096 cells and
# scored with the model card's command; that shipped average is what ships (model_src/lef_model/weights/lef.pt; it was
# checkpoints/lef_rt5/shipped.pt until then)
# (the run is done: its resumable state is gone from the repository, in git history at b0ca6af).
set -euo pipefail
R=runs/rt5/lef
mkdir -p $R runs/rt5/curve
if [ ! -f $R/last.pt ]; then  # its state at step 1,850, the repository's checkpoint until it was done
  for f in last.pt train_config.json; do git show b0ca6af:checkpoints/lef_rt5/$f > $R/$f; done
fi
INIT=checkpoints/lef_rt3/last.pt  # a resumed run ignores it, but lef train wants a file that exists
if [ ! -f $INIT ]; then git show 0851fae:$INIT > runs/rt5/rt3_last.pt; INIT=runs/rt5/rt3_last.pt; fi
S=sim64,sim64,sim64,av2_2x_vlp32c,hdl64e,hdl32e
lef train -o $R --init $INIT --seed 19 --steps 10000 --lr 5e-4 --ema 0.999 --rotate-share 0.5 --sensors $S \
  --parked-rows 0.3 --threads 1 --diffusion-sparse --stage-blocks 0,1,1,1 --fusion-history-sets &
TRAIN=$!
. experiments/curve_copies.sh
curve_copies $R runs/rt5/curve 500 $TRAIN
wait $TRAIN
lef ship --checkpoint $R/last.pt -o $R/shipped.pt --diffusion-seeds 1024 --diffusion-capacity 4096
lef export --checkpoint $R/shipped.pt -o $R/model.onnx
lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 --model $R/model.onnx -o $R/eval.json
lef eval-real --data ../shared/data/real --threads 1 --model $R/model.onnx -o $R/eval_real.json
