#!/usr/bin/env bash
# The capacities that ship (#35 item 4, config.SHIP_DEFAULTS): the LEF weights of the real-time pair shipped
# at the capacities they trained with (12,288 pillars; 4,096 / 2,048 / 1,024 tokens at strides 2 / 4 / 8;
# 4,096 diffusion cells), with one of them raised (16,384 pillars; 6,144 at stride 2; 6,144 cells), and with
# all three raised (what ships), each exported and scored as the model card scores (seeds 0-3 x 40); the
# last also on the real frames, with what its capacities cut there (experiments/capacity_cuts.py), and the
# single-frame model at the same capacities. Summary written to results/speed/capacity_headroom.json. About 25
# minutes of one core: `bash experiments/capacity_headroom.sh [OUT]` (default runs/capacity_headroom).
# The timing (docs/performance.md) is `lef bench --against`, two threads, nothing else running.
set -euo pipefail
R=${1:-runs/capacity_headroom}
W=model_src/lef_model/weights
mkdir -p $R
OLD="--max-pillars 12288 --coarse-capacity 4096,2048,1024 --diffusion-capacity 4096"
variant() {  # NAME WEIGHTS, then lef ship options
  name=$1 weights=$2; shift 2
  lef ship --checkpoint $weights -o $R/$name.pt "$@"
  lef export --checkpoint $R/$name.pt -o $R/$name.onnx --parity-frames 1
  lef eval --seeds 0-3 --frames 40 --score-threshold 0.05 --threads 1 --model $R/$name.onnx -o $R/$name.eval.json
}
variant trained $W/lef.pt $OLD
variant pillars $W/lef.pt $OLD --max-pillars 16384
variant stride2 $W/lef.pt $OLD --coarse-capacity 6144,2048,1024
variant diffusion $W/lef.pt $OLD --diffusion-capacity 6144
variant shipped $W/lef.pt
variant shipped_single $W/lef_single.pt
python experiments/capacity_cuts.py ../shared/data/real $R/shipped.pt $R/capacity_cuts.json
lef eval-real --data ../shared/data/real --threads 1 --model $R/shipped.onnx -o $R/shipped.eval_real.json
python - "$R" <<'PY'
import json, sys
from pathlib import Path
run = Path(sys.argv[1])
summary = {"command": "bash experiments/capacity_headroom.sh", "variants": {}}
for path in sorted(run.glob("*.eval.json")):
    res = json.loads(path.read_text())["results"]
    row = {c: {"ap_3d_level_1": v["LEVEL_1"]["ap_3d"], "recall": v["LEVEL_1"]["recall"],
               "objects": v["LEVEL_1"]["num_gt"]} for c, v in res["classes"].items()}
    row["vehicle_over_7m"] = {k: res["breakdowns"]["size"]["vehicle"]["large"]["LEVEL_1"][k]
                              for k in ("ap_3d", "num_gt")}
    summary["variants"][path.name.removesuffix(".eval.json")] = row
real = json.loads((run / "shipped.eval_real.json").read_text())
summary["shipped_real"] = {"all": real["all"], "phantoms": real["phantoms"]["all"]}
summary["shipped_capacity_cuts"] = json.loads((run / "capacity_cuts.json").read_text())["frames"]
Path("results/speed/capacity_headroom.json").write_text(json.dumps(summary, indent=1) + "\n")
PY
