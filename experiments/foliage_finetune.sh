#!/usr/bin/env bash
# Does see-through foliage in training take the real frames' phantom pedestrians away (docs/real_sweeps.md,
# "See-through foliage")? The intensity study's 1,500-step fine-tune of the shipped LEF (the same samples,
# --seed 13; its control is runs/lef_gamma1 from experiments/intensity_finetune.sh), with half and with
# all of the training sequences drawn in the "foliage" world (--world foliage --world-share 0.5, 1). One
# thread each, side by side; then each is shipped, exported and scored on the real frames and on the model
# card's seeds 0-3 x 40 of the validation world, and summarised into results/clutter/foliage.json.
set -euo pipefail
S=sim64,sim64,sim64,av2_2x_vlp32c,hdl64e,hdl32e
W=model_src/lef_model/weights
C="--seed 13 --steps 1500 --lr 5e-4 --ema 0.999 --rotate-share 0.5 --sensors $S --parked-rows 0.3 --threads 1 \
  --diffusion-sparse --stage-blocks 0,1,1,1"
LEF="--init $W/lef.pt --fusion-history-sets $C --world foliage"
lef train -o runs/lef_foliage50 $LEF --world-share 0.5 &
lef train -o runs/lef_foliage100 $LEF --world-share 1
wait
for name in lef_foliage50 lef_foliage100; do
  lef ship --checkpoint runs/$name/last.pt -o runs/$name/shipped.pt
  lef export --checkpoint runs/$name/shipped.pt -o runs/$name/model.onnx
  lef eval-real --data ../shared/data/real --threads 1 --model runs/$name/model.onnx -o runs/$name/eval_real.json
  lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 2 --model runs/$name/model.onnx \
    -o runs/$name/eval.json
done
python experiments/summarise_runs.py results/clutter/foliage.json shipped=results control=runs/lef_gamma1 \
  foliage50=runs/lef_foliage50 foliage100=runs/lef_foliage100
