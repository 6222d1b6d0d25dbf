#!/usr/bin/env bash
# Choosing among the long run's copies (experiments/train_realtime5.sh) without looking at the figures we
# report: each scored copy (runs/rt5/curve/step_N/model.onnx, from experiments/realtime5_curve.sh) is also
# scored on validation seeds 4-7 x 40 frames, which neither the model card nor the real frames use; the
# choice is made there, and the model card's seeds 0-3 and the real frames are only reported. Summary:
# results/speed/realtime5_select.json.
set -euo pipefail
names=()
for out in $(ls -d runs/rt5/curve/step_* | grep -v '\.pt$' | sort -t_ -k2 -n); do
  [ -f $out/model.onnx ] || continue
  [ -f $out/select.json ] || lef eval --seeds 4-7 --frames 40 --score-threshold 0.05 --threads 1 \
    --model $out/model.onnx -o $out/select.json > /dev/null
  names+=("$(basename $out)=$out")
done
python experiments/summarise_runs.py results/speed/realtime5_select.json --sim select.json "${names[@]}"
