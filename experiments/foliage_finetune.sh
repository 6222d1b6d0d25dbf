#!/usr/bin/env bash
# Does see-through foliage in training take the real frames' phantoms away (docs/real_sweeps.md,
# "See-through foliage")? The intensity study's 1,500-step fine-tune of the shipped LEF (the same samples,
# --seed 13; its control is runs/lef_gamma1 from experiments/intensity_finetune.sh), with half and with
# all of the training sequences drawn in the "foliage" world (--world-share 0.5, 1; one thread each, side
# by side, about 30 minutes here on 2026-12-25), half of them for 3,000 steps (two threads, 47 minutes),
# and all of them in the foliage world without its shrubs (two threads, about 25 minutes). Then each is
# shipped, exported and scored on the real frames and on the model card's seeds 0-3 x 40 of the validation
# world, and summarised into results/clutter/foliage.json.
set -euo pipefail
S=sim64,sim64,sim64,av2_2x_vlp32c,hdl64e,hdl32e
W=model_src/lef_model/weights
C="--seed 13 --lr 5e-4 --ema 0.999 --rotate-share 0.5 --sensors $S --parked-rows 0.3 --diffusion-sparse \
  --stage-blocks 0,1,1,1"
LEF="--init $W/lef.pt --fusion-history-sets $C"
lef train -o runs/lef_foliage50 $LEF --steps 1500 --threads 1 --world foliage --world-share 0.5 &
lef train -o runs/lef_foliage100 $LEF --steps 1500 --threads 1 --world foliage --world-share 1
wait
lef train -o runs/lef_foliage50_3k $LEF --steps 3000 --threads 2 --world foliage --world-share 0.5
python experiments/train_world.py canopies@foliage shrubs_per_100m=0 -o runs/lef_canopies100 $LEF --steps 1500 \
  --threads 2 --world-share 1
bash experiments/score_runs.sh 2 lef_foliage50 lef_foliage100 lef_foliage50_3k lef_canopies100
python experiments/summarise_runs.py results/clutter/foliage.json shipped=results control=runs/lef_gamma1 \
  foliage50=runs/lef_foliage50 foliage100=runs/lef_foliage100 foliage50_3k=runs/lef_foliage50_3k \
  canopies100=runs/lef_canopies100
