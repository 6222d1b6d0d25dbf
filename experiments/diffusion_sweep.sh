#!/usr/bin/env bash
# The voxel diffusion's speed lever (docs/performance.md): the same weights shipped with fewer seeds or
# a smaller new-cell capacity, each exported, evaluated on the model card's held-out seeds 0-3 and benched.
#   bash experiments/diffusion_sweep.sh WEIGHTS OUT_DIR "SEEDS:CAPACITY ..."
# e.g. bash experiments/diffusion_sweep.sh model_src/lef_model/weights/lef.pt /tmp/sweep \
#        "1024:4096 512:4096 512:2048 1024:2048"
set -euo pipefail
weights=$1 out=$2 variants=$3
mkdir -p "$out"
for v in $variants; do
  seeds=${v%%:*} capacity=${v##*:}
  name=s${seeds}_c${capacity}
  lef ship --checkpoint "$weights" -o "$out/$name.pt" --diffusion-seeds "$seeds" --diffusion-capacity "$capacity"
  lef export --checkpoint "$out/$name.pt" -o "$out/$name.onnx" --parity-frames 1
  lef eval --model "$out/$name.onnx" --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 \
    -o "$out/eval_$name.json"
  rm "$out/$name.pt"
done
# The bench last, alternating the variants twice, so that they share the host's spells.
for round in 1 2; do
  for v in $variants; do
    name=s${v%%:*}_c${v##*:}
    lef bench --model "$out/$name.onnx" --frames 20 --warmup 3 --json > "$out/bench_${name}_$round.json"
  done
done
# The table: LEVEL_1 3D AP per class (long vehicles too), mean overflow, step p50 of each round.
python - "$out" $variants <<'PY' | tee "$out/table.md"
import json, sys
from pathlib import Path
out = Path(sys.argv[1])
print("| seeds : capacity | vehicle | > 7 m | pedestrian | cyclist | overflow frames | step p50 ms (rounds) |")
print("|---|---|---|---|---|---|---|")
for v in sys.argv[2:]:
    name = "s{}_c{}".format(*v.split(":"))
    e = json.loads((out / f"eval_{name}.json").read_text())
    ap = {k: 100 * m["LEVEL_1"]["ap_3d"] for k, m in e["results"]["classes"].items()}
    long = 100 * e["results"]["breakdowns"]["size"]["vehicle"]["large"]["LEVEL_1"]["ap_3d"]
    over = sum(s["diffusion_overflow_frames"] for s in e["sequences"])
    frames = sum(s["frames"] for s in e["sequences"])
    steps = [json.loads(p.read_text())["detector"]["latency_ms"]["total"]["p50"]
             for p in sorted(out.glob(f"bench_{name}_*.json"))]
    print(f"| {v} | {ap['vehicle']:.1f} | {long:.1f} | {ap['pedestrian']:.1f} | {ap['cyclist']:.1f} | "
          f"{over} of {frames} | {' / '.join(f'{s:.1f}' for s in steps)} |")
PY
