#!/usr/bin/env bash
# The learning curve of experiments/train_realtime5.sh: each shipped copy of its moving average
# (runs/rt5/curve/step_N.pt) at 1,024 seeds / 4,096 cells, scored with the model card's command, once;
# then one summary, results/speed/realtime5_curve.json.
set -euo pipefail
names=()
for ckpt in $(ls runs/rt5/curve/step_*.pt | sort -t_ -k2 -n); do
  out=${ckpt%.pt}
  mkdir -p $out
  if [ ! -f $out/eval_real.json ]; then
    lef ship --checkpoint $ckpt -o $out/shipped.pt --diffusion-seeds 1024 --diffusion-capacity 4096 > /dev/null
    lef export --checkpoint $out/shipped.pt -o $out/model.onnx --parity-frames 1 > /dev/null 2>&1
    lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 --model $out/model.onnx \
      -o $out/eval.json > /dev/null
    lef eval-real --data ../shared/data/real --threads 1 --model $out/model.onnx -o $out/eval_real.json > /dev/null
  fi
  names+=("$(basename $out)=$out")
done
python experiments/summarise_runs.py results/speed/realtime5_curve.json "${names[@]}"
