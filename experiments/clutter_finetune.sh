#!/usr/bin/env bash
# What the clutter world does to the shipped LEF (docs/real_sweeps.md): the same 1,200-step fine-tune from
# the shipped weights, the same samples (--seed 13), in three worlds: validation (the control), clutter,
# and clutter without its parked bicycles and motorcycles (experiments/train_world.py). One thread each,
# side by side: about 27 minutes for two, 35 for three, on 2026-12-24. Then each is shipped, exported and
# scored on the real frames and on the model card's seeds 0-3 x 40 (the shipped model's figures are
# results/eval_lef.json and results/eval_real_lef.json), and summarised into results/clutter/finetunes.json.
set -euo pipefail
S=sim64,sim64,sim64,av2_2x_vlp32c,hdl64e,hdl32e
C="--init model_src/lef_model/weights/lef.pt --seed 13 --steps 1200 --lr 5e-4 --rotate-share 0.5 --sensors $S \
  --parked-rows 0.3 --threads 1"
lef train -o runs/lef_plain $C --world validation &
lef train -o runs/lef_clutter $C --world clutter &
python experiments/train_world.py nobikes bicycle_racks_per_100m=0,motorcycles_per_100m=0 -o runs/lef_nobikes $C
wait
for name in lef_plain lef_clutter lef_nobikes; do
  lef ship --checkpoint runs/$name/last.pt -o runs/$name/shipped.pt
  lef export --checkpoint runs/$name/shipped.pt -o runs/$name/model.onnx
  lef eval-real --data ../shared/data/real --model runs/$name/model.onnx -o runs/$name/eval_real.json
  lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 --model runs/$name/model.onnx \
    -o runs/$name/eval.json
done
python experiments/summarise_runs.py results/clutter/finetunes.json shipped=results \
  plain=runs/lef_plain clutter=runs/lef_clutter nobikes=runs/lef_nobikes
