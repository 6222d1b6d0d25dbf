#!/usr/bin/env bash
# Ship a real-time pair: `bash experiments/ship_realtime.sh LEF_SHIPPED.pt SINGLE_SHIPPED.pt` (each the
# output of `lef ship` at config.SHIP_DEFAULTS). Copies the weights into the package, exports the bundled
# graph (parity-gated), regenerates the golden fixtures and the accuracy guard's record, and reruns every
# file the model card is made from (about 40 minutes on this 2-core host, two lanes side by side). Then
# `lef card -o results/model_card.md`.
set -euo pipefail
W=model_src/lef_model/weights
cp "$1" $W/lef.pt
cp "$2" $W/lef_single.pt
mkdir -p /tmp/ship
lef export --checkpoint $W/lef.pt -o runtime/lef_runtime/models/lef.onnx &
lef export --checkpoint $W/lef_single.pt -o /tmp/ship/single.onnx --parity-frames 1
wait
python golden/make_golden.py &
lef eval --checkpoint $W/lef_single.pt --seeds 0-1 --frames 20 --threads 1 --score-threshold 0.05 \
  -o results/guard/single.json
wait
lef eval --seeds 0-1 --frames 20 --threads 1 --score-threshold 0.05 -o results/guard/lef.json &
lef eval --checkpoint $W/lef_single.pt --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 \
  -o results/eval_single.json
wait
lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 -o results/eval_lef.json &
rm -rf results/real_bev
lef eval-real --data ../shared/data/real --threads 1 -o results/eval_real_lef.json --png-dir results/real_bev
lef eval-real --data ../shared/data/real --threads 1 --model /tmp/ship/single.onnx \
  -o results/eval_real_single.json
wait
lef bench --frames 20 --warmup 3 --json > results/bench.json
lef bench --frames 20 --warmup 3 --variants --variants-ap --variants-dir /tmp/bench/variants --json \
  > results/bench_variants.json
