"""Variants of the shipped LEF timed before training, against the bundled graph on the same inputs.

Each variant is the shipped config with some fields changed, warm-started from the shipped weights
(`initialise_from`: every shared weight, the centre offsets of a smaller diffusion kernel), exported and
timed alternating frame by frame with the bundled graph (`lef_tools.compare`): on the simulated bench
frames and on the dense KITTI object frames. Untrained parts: only the times count.
    python experiments/variant_timing.py OUT.json NAME:FIELD=VALUE,FIELD=VALUE ...
VALUE is a Python literal (9, (0, 1, 1, 1) written 0/1/1/1, "concat"). Prints a table and writes OUT.json.
"""

from __future__ import annotations

import ast
import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import torch
from lef_export.onnx_export import export_model
from lef_model.checkpoint import load_checkpoint
from lef_model.model import LEF
from lef_model.train import initialise_from
from lef_runtime.detector import BUNDLED_MODEL
from lef_tools.bench import BENCH_SEED, machine_info, matmul_rate, standard_frames
from lef_tools.compare import compare_graphs, recording_frames

CHECKPOINT = "model_src/lef_model/weights/lef.pt"
KITTI = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "kitti_object" / "velodyne"
THREADS = 2


def parse(variant: str) -> tuple[str, dict]:
    name, _, fields = variant.partition(":")
    changes = {}
    for item in filter(None, fields.split(",")):
        key, value = item.split("=", 1)
        changes[key] = tuple(int(v) for v in value.split("/")) if "/" in value else ast.literal_eval(value)
    return name, changes


def build(changes: dict, folder: Path, name: str) -> Path:
    base, _ = load_checkpoint(CHECKPOINT)
    torch.manual_seed(0)
    model = LEF(dataclasses.replace(base.cfg, **changes)).eval()
    initialise_from(model, CHECKPOINT)
    path = folder / f"{name}.onnx"
    export_model(model, path, parity_count=1)
    return path


def main(out: Path, variants: list[str]) -> None:
    sim = standard_frames(23, BENCH_SEED)
    kitti = recording_frames(KITTI, 6) if KITTI.is_dir() else []
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for variant in variants:
            name, changes = parse(variant)
            path = build(changes, Path(tmp), name)
            listed = {k: list(v) if isinstance(v, tuple) else v for k, v in changes.items()}
            row = {"name": name, "changes": listed,
                   "simulated": compare_graphs(path, BUNDLED_MODEL, sim, 3, 3, THREADS, "against")}
            if kitti:
                row["kitti"] = compare_graphs(path, BUNDLED_MODEL, kitti, 0, 4, THREADS, "against")
            rows.append(row)
            print(f"{name}: " + ", ".join(
                f"{k} {r['p50_ms']['model']:.1f} / {r['p50_ms']['against']:.1f} ms = {r['ratio']:.3f}"
                for k, r in row.items() if isinstance(r, dict) and "ratio" in r), flush=True)
    report = {"machine": machine_info(THREADS), "matmul": matmul_rate(THREADS), "against": str(BUNDLED_MODEL),
              "checkpoint": CHECKPOINT, "variants": rows}
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main(Path(sys.argv[1]), sys.argv[2:])
