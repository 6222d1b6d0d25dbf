#!/usr/bin/env bash
# Ship, export and score fine-tuned runs as the real-sweeps studies do (docs/real_sweeps.md): each
# runs/NAME/last.pt is shipped and exported, then scored on the labelled real frames (one thread) and on the
# model card's seeds 0-3 x 40 of the validation world (THREADS threads), into runs/NAME/eval_real.json and
# runs/NAME/eval.json, which experiments/summarise_runs.py reads.
#     bash experiments/score_runs.sh THREADS NAME...
set -euo pipefail
threads=$1
shift
for name in "$@"; do
  lef ship --checkpoint runs/$name/last.pt -o runs/$name/shipped.pt
  lef export --checkpoint runs/$name/shipped.pt -o runs/$name/model.onnx
  lef eval-real --data ../shared/data/real --threads 1 --model runs/$name/model.onnx -o runs/$name/eval_real.json
  lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads "$threads" --model runs/$name/model.onnx \
    -o runs/$name/eval.json
done
