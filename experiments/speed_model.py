"""What a smaller graph would buy in step time (docs/performance.md, "Where the step stands").

Each variant is the shipped LEF config with some sizes changed (width, MLP ratio, blocks, diffusion),
exported to ONNX and timed on the bench frame against the shipped config, in alternating rounds. The
variants are untrained: each takes the shipped weights whose names and shapes still fit and keeps the
rest as initialised, and the foreground head's last bias is set to +4 in every variant, the shipped one
included, so that every token is foreground and the data-dependent stages (the diffusion's seeds and
cells, the next state) run at their capacities alike. So only the times count, as ratios to the forced
shipped config; the bundled graph (trained, not forced) is timed beside them to show how far the
forcing moves the step.
    python experiments/speed_model.py [OUT] [ROUNDS]   (OUT defaults to results/speed_model/run.json,
                                                       ROUNDS to 4)
Writes the report to OUT and prints a table; the exported variants go to a temporary folder.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
import time
from pathlib import Path

import numpy as np
import onnxruntime as ort
import torch
from lef_export.onnx_export import export_model
from lef_model.checkpoint import load_checkpoint
from lef_model.model import LEF
from lef_runtime import contract as c
from lef_runtime.backend import session_options
from lef_tools.bench import (
    BENCH_SEED,
    BUNDLED_MODEL,
    detector_loop,
    machine_info,
    matmul_rate,
    standard_frames,
)

CHECKPOINT = "model_src/lef_model/weights/lef.pt"
VARIANTS = {  # name -> ModelConfig overrides of the shipped config
    "shipped": {},
    "d_model 48": {"d_model": 48},
    "d_model 32": {"d_model": 32},
    "ffn_ratio 1": {"ffn_ratio": 1},
    "one stride-2 block": {"stage_blocks": (0, 1, 1, 1)},
    "d_model 48, ffn_ratio 1, one stride-2 block": {"d_model": 48, "ffn_ratio": 1,
                                                    "stage_blocks": (0, 1, 1, 1)},
    "diffusion 1024 : 4096": {"diffusion_seeds": 1024, "diffusion_capacity": 4096},
    "no diffusion": {"diffusion_kernel": 0},
    "d_model 32, ffn_ratio 1, one stride-2 block": {"d_model": 32, "ffn_ratio": 1,
                                                    "stage_blocks": (0, 1, 1, 1)},
    "d_model 48, ffn_ratio 1, one stride-2 block, diffusion 1024 : 4096": {
        "d_model": 48, "ffn_ratio": 1,
        "stage_blocks": (0, 1, 1, 1), "diffusion_seeds": 1024, "diffusion_capacity": 4096},
}
FOREGROUND_BIAS = 4.0  # sigmoid 0.98: every token passes the 0.3 foreground threshold
THREADS = 2
RUNS_PER_ROUND = 5


def variant(base: LEF, overrides: dict) -> LEF:
    d = overrides.get("d_model", base.cfg.d_model)
    cfg = dataclasses.replace(base.cfg, grid=dataclasses.replace(base.cfg.grid, history_dim=d), **overrides)
    torch.manual_seed(0)
    model = LEF(cfg).eval()
    own, shipped = model.state_dict(), base.state_dict()
    own.update({k: v for k, v in shipped.items() if k in own and own[k].shape == v.shape})
    model.load_state_dict(own)
    with torch.no_grad():
        model.heads.seg[-1].bias.fill_(FOREGROUND_BIAS)
    return model


def inputs_for(session: ort.InferenceSession, frame: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
    """The bench frame's inputs, the history features cut to the graph's width (only the time counts)."""
    width = next(i.shape[1] for i in session.get_inputs() if i.name == c.HISTORY_FEATURES)
    return {**frame, c.HISTORY_FEATURES: np.ascontiguousarray(frame[c.HISTORY_FEATURES][:, :width])}


def bench_frame() -> dict[str, np.ndarray]:
    """The graph inputs of the bench frame: sequence BENCH_SEED, frame 11, after the Detector loop has fed
    it 11 frames of state."""
    return detector_loop(None, standard_frames(12, BENCH_SEED), 3, 9, THREADS, (), True)["graph_inputs"]


def alternate(sessions: dict[str, ort.InferenceSession], feeds: dict[str, dict[str, np.ndarray]],
              rounds: int) -> dict[str, list[float]]:
    """Seconds per run of each session on its feed: one warm-up run each, then `rounds` rounds in which
    every session runs RUNS_PER_ROUND times in turn, so a drift in the host's speed falls on all alike."""
    times: dict[str, list[float]] = {name: [] for name in sessions}
    for name, session in sessions.items():
        session.run(None, feeds[name])
    for _ in range(rounds):
        for name, session in sessions.items():
            for _ in range(RUNS_PER_ROUND):
                start = time.perf_counter()
                session.run(None, feeds[name])
                times[name].append(time.perf_counter() - start)
    return times


def main(out: Path, rounds: int) -> None:
    base, _ = load_checkpoint(CHECKPOINT)
    frame = bench_frame()
    sessions = {}
    with tempfile.TemporaryDirectory() as tmp:
        for name, overrides in VARIANTS.items():
            start = time.time()
            path = Path(tmp) / f"{len(sessions)}.onnx"
            export_model(variant(base, overrides), path, parity_count=1)
            print(f"exported {name} in {time.time() - start:.0f} s", flush=True)
            sessions[name] = ort.InferenceSession(str(path), session_options(THREADS),
                                                  providers=["CPUExecutionProvider"])
    sessions["bundled graph (trained, not forced)"] = ort.InferenceSession(
        str(BUNDLED_MODEL), session_options(THREADS), providers=["CPUExecutionProvider"])
    times = alternate(sessions, {name: inputs_for(s, frame) for name, s in sessions.items()}, rounds)
    shipped = float(np.median(times["shipped"]))
    rows = [{"variant": name, "overrides": {k: list(v) if isinstance(v, tuple) else v
                                            for k, v in VARIANTS.get(name, {}).items()},
             "graph_p50_ms": 1000 * float(np.median(t)), "ratio": float(np.median(t)) / shipped}
            for name, t in times.items()]
    report = {"machine": machine_info(THREADS), "matmul": matmul_rate(THREADS), "rounds": rounds,
              "runs_per_round": RUNS_PER_ROUND, "bench_frame": {"seed": BENCH_SEED, "frame": 11,
              "pillars": int((frame[c.NUM_POINTS] > 0).sum()), "history": int(frame[c.HISTORY_VALID].sum())},
              "foreground_bias": FOREGROUND_BIAS, "variants": rows}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")
    print(f"matmul {report['matmul']['macs_per_s'] / 1e9:.0f} GMAC/s; {rounds} rounds of {RUNS_PER_ROUND}")
    for row in rows:
        print(f"{row['graph_p50_ms']:7.1f} ms  {row['ratio']:.2f}  {row['variant']}")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "results/speed_model/run.json"),
         int(sys.argv[2]) if len(sys.argv) > 2 else 4)
