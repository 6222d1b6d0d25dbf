#!/usr/bin/env bash
# Sourced by the long trainings: `curve_copies RUN CURVE EVERY PID` ships a copy of RUN's moving average
# (RUN/last.pt) into CURVE/step_N.pt once the run is past each multiple N of EVERY steps, from the first
# multiple after the step it resumed at, for as long as the training PID runs.
curve_copies() {
  local run=$1 curve=$2 every=$3 pid=$4 s m
  step() { tail -1 $run/log.jsonl 2>/dev/null | python -c "import json,sys; print(json.loads(sys.stdin.read())['step'])" \
           2>/dev/null || echo 0; }
  local start=0  # the step the run resumed from (its checkpoint's, which its log may have passed)
  [ -f $run/last.pt ] && start=$(python -c "import sys, torch; print(torch.load(sys.argv[1], weights_only=True, \
      map_location='cpu')['step'])" $run/last.pt)
  m=$(( (start / every + 1) * every ))
  while kill -0 $pid 2>/dev/null; do
    s=$(step)
    while [ "$s" -ge $m ]; do
      [ -f $curve/step_$m.pt ] || lef ship --checkpoint $run/last.pt -o $curve/step_$m.pt > /dev/null
      m=$((m + every))
    done
    sleep 15
  done
}
