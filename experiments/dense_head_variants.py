"""The stride-2 dense head (dense_head.py) in place of the voxel diffusion, timed before training.

Each variant is the shipped LEF with `head_stride=2` and `dense_blocks` B, warm-started from the shipped
weights (`initialise_from`: every shared weight; the dense blocks start as the identity), exported and
timed against the bundled graph on the same inputs, alternating (`lef_tools.compare`): the simulated
bench frames and the dense KITTI object frames. Untrained heads: only the times count. The inputs are
those the bundled model's loop builds, so the history state is a trained model's foreground, as it
will be once the variant is trained.
    python experiments/dense_head_variants.py [OUT_DIR] [VARIANT ...]
VARIANT is the dense blocks B, or B:N,N,N,N with the attention blocks at strides 1, 2, 4, 8 (default
results/speed, and 1 2 3 2:0,1,1,1; the shipped stages are 0,2,1,1).
Writes OUT_DIR/dense_head_variants.json and prints a table.
"""

from __future__ import annotations

import dataclasses
import json
import sys
import tempfile
from pathlib import Path

import torch
from lef_export.onnx_export import export_model
from lef_model.checkpoint import load_checkpoint, save_checkpoint
from lef_model.model import LEF
from lef_model.train import initialise_from
from lef_runtime.detector import BUNDLED_MODEL
from lef_tools.bench import BENCH_SEED, machine_info, matmul_rate, standard_frames
from lef_tools.compare import compare_graphs, recording_frames

CHECKPOINT = "model_src/lef_model/weights/lef.pt"
KITTI = Path(__file__).resolve().parents[2] / "shared" / "data" / "real" / "kitti_object" / "velodyne"
THREADS = 2


def dense_variant(blocks: int, folder: Path, stage_blocks: tuple[int, ...] | None = None) -> Path:
    base, _ = load_checkpoint(CHECKPOINT)
    cfg = dataclasses.replace(base.cfg, diffusion_kernel=0, head_stride=2, dense_blocks=blocks,
                              stage_blocks=stage_blocks or base.cfg.stage_blocks)
    torch.manual_seed(0)
    model = LEF(cfg).eval()
    source = folder / "shipped.pt"
    save_checkpoint(source, base)
    initialise_from(model, source)
    path = folder / f"dense{blocks}_{''.join(map(str, cfg.stage_blocks))}.onnx"
    export_model(model, path, parity_count=1)
    return path


def parse(variant: str) -> tuple[int, tuple[int, ...] | None]:
    blocks, _, stages = variant.partition(":")
    return int(blocks), tuple(int(n) for n in stages.split(",")) if stages else None


def main(out_dir: Path, variants: list[str]) -> None:
    sim = standard_frames(23, BENCH_SEED)
    kitti = recording_frames(KITTI, 6) if KITTI.is_dir() else []
    rows = []
    with tempfile.TemporaryDirectory() as tmp:
        for variant in variants:
            b, stages = parse(variant)
            path = dense_variant(b, Path(tmp), stages)
            row = {"dense_blocks": b, "stage_blocks": list(stages) if stages else None,
                   "simulated": compare_graphs(path, BUNDLED_MODEL, sim, 3, 3, THREADS, "against")}
            if kitti:
                row["kitti"] = compare_graphs(path, BUNDLED_MODEL, kitti, 0, 4, THREADS, "against")
            rows.append(row)
            print(f"dense blocks {variant}: " + ", ".join(
                f"{k} {r['p50_ms']['model']:.1f} / {r['p50_ms']['against']:.1f} ms = {r['ratio']:.3f}"
                for k, r in row.items() if isinstance(r, dict)), flush=True)
    report = {"machine": machine_info(THREADS), "matmul": matmul_rate(THREADS), "against": str(BUNDLED_MODEL),
              "variants": rows}
    out_dir.mkdir(parents=True, exist_ok=True)
    (out_dir / "dense_head_variants.json").write_text(json.dumps(report, indent=1) + "\n")


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else "results/speed"),
         sys.argv[2:] or ["1", "2", "3", "2:0,1,1,1"])
