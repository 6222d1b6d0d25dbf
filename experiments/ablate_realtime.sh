#!/usr/bin/env bash
# The paper's ablations on the shipped real-time architecture (#38): `bash experiments/ablate_realtime.sh`
# trains and scores experiments/ablations_rt.json into runs/ablations_rt/ (about 9 hours of one core, over
# several sessions; lef ablate resumes), then copies its tables to results/ablations/. Started a second time
# beside the first (one a core), it trains the next run the first is not training; the call that ends last
# copies the whole tables.
# `bash experiments/ablate_realtime.sh save` keeps the plan's state in the repository between sessions:
# results.json (the scored runs), latency.json (the latency column) and the folder of the run under way,
# in checkpoints/ablation/ (< 10 MB);
# a call on a fresh clone starts from it.
set -euo pipefail
OUT=runs/ablations_rt
STATE=checkpoints/ablation
PLAN=experiments/ablations_rt.json
if [ "${1:-}" = save ]; then
  rm -rf $STATE && mkdir -p $STATE/runs
  [ -f $OUT/results.json ] && cp $OUT/results.json $STATE/
  [ -f $OUT/latency.json ] && cp $OUT/latency.json $STATE/
  for run in $OUT/runs/*/; do
    name=$(basename $run)
    if ! python - "$OUT/results.json" "$name" <<'PY'
import json, sys
from pathlib import Path
path, folder = Path(sys.argv[1]), sys.argv[2]
runs = json.loads(path.read_text())["runs"] if path.is_file() else {}
name, seed = folder.rsplit("-seed", 1)
sys.exit(0 if seed in runs.get(name, {}).get("seeds", {}) else 1)
PY
    then  # not scored yet: the run under way
      mkdir -p $STATE/runs/$name
      cp $run/last.pt $run/train_config.json $STATE/runs/$name/ 2>/dev/null || true
      [ -f $run/curve.json ] && cp $run/curve.json $STATE/runs/$name/
    fi
  done
  du -sh $STATE
  exit 0
fi
mkdir -p $OUT
if [ -d $STATE ] && [ ! -f $OUT/results.json ]; then cp -r $STATE/. $OUT/; fi
[ -f $OUT/latency.json ] || lef ablate $PLAN -o $OUT --latency  # the latency column: every run in one pass
lef ablate $PLAN -o $OUT
cp $OUT/results.json $OUT/RESULTS.md $OUT/latency.json results/ablations/
