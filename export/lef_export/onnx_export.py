"""Checkpoint -> one stateless per-frame ONNX graph, checked, described and parity-tested.

The file is only written when onnxruntime reproduces the PyTorch outputs, frame by frame with the state
fed back, on real-size simulated frames within the tolerances below.
"""

from __future__ import annotations

import shutil
import subprocess
import tempfile
from dataclasses import dataclass
from pathlib import Path

import numpy as np
import onnx
import onnxruntime as ort
import torch
from lef_model.backend import TorchBackend
from lef_model.model import LEF
from lef_runtime import contract as c
from lef_runtime.backend import RecordingBackend, session_options
from lef_runtime.contract import ModelMetadata
from lef_runtime.stacking import detector_for
from lef_sim.parity import output_differences
from lef_sim.sim import simulate_sequence
from onnxscript import optimizer

from .seal import ExportError, seal

OPSET = 20
PARITY_SEED = 917_000  # a validation-range seed (training uses >= 1_000_000)
# Bounds on lef_sim.parity.output_differences(onnxruntime, torch) per frame, and why:
TOLERANCES = {
    "boxes": 2e-3,  # metres: float32 reassociation in fused kernels, box centres up to ~50 m
    # radians: atan2 of two regressed values; near zero for round objects (pedestrians), where a 1e-6
    # change in either moves the heading by up to 1e-2 (the golden sequence's frame 6: 9.8e-3)
    "headings": 2e-2,
    "scores": 1e-4,  # sigmoid outputs in [0, 1]
    "unmatched_box_score": 0.051,  # a box on one side only must sit at the validity threshold (0.05)
    "history_features": 2e-3,  # late-stage features of magnitude ~1-10 after 10+ layers
    "history_cells_differing": 4,  # cells whose foreground score sits at the state threshold
}


@dataclass(frozen=True)
class Parity:
    """The largest of each `output_differences` measure over the parity frames."""

    max_abs: dict[str, float]
    frames: int

    def failures(self) -> list[str]:
        return [f"{name}: {self.max_abs[name]:.3g} > {tol:g}"
                for name, tol in TOLERANCES.items() if self.max_abs[name] > tol]


class _Graph(torch.nn.Module):
    """Positional wrapper: contract inputs in order -> contract outputs in order."""

    def __init__(self, model: LEF) -> None:
        super().__init__()
        self.model = model

    def forward(self, *args: torch.Tensor) -> tuple[torch.Tensor, ...]:
        out = self.model.step(dict(zip(c.INPUT_NAMES, args, strict=True)))
        return tuple(out[name] for name in c.OUTPUT_NAMES)


def parity_frames(model: LEF, count: int, seed: int = PARITY_SEED) -> list[dict[str, np.ndarray]]:
    """Graph inputs of `count` consecutive simulated frames as the runtime's loop makes them on the torch
    model, its state fed back (point stacking: each frame stacked with up to `stack_frames - 1` before it)."""
    backend = RecordingBackend(TorchBackend(model))
    detector = detector_for(backend, sweeps=model.cfg.stack_frames)
    for frame in simulate_sequence(seed, count).frames:
        detector.step(frame.points, frame.pose, frame.timestamp)
    return backend.inputs


def check_parity(model: LEF, onnx_path: str | Path, frames: list[dict[str, np.ndarray]],
                 threads: int = 2) -> Parity:
    """Run torch and onnxruntime on the same inputs and record the largest difference per output."""
    session = ort.InferenceSession(str(onnx_path), session_options(threads),
                                   providers=["CPUExecutionProvider"])
    backend = TorchBackend(model)
    worst = dict.fromkeys(TOLERANCES, 0.0)
    for inputs in frames:
        want = backend.step(inputs)
        got = dict(zip(c.OUTPUT_NAMES, session.run(list(c.OUTPUT_NAMES), inputs), strict=True))
        for name, diff in output_differences(got, want).items():
            worst[name] = max(worst[name], diff)
    return Parity(worst, len(frames))


def git_revision() -> str:
    try:
        rev = subprocess.run(["git", "rev-parse", "--short", "HEAD"], capture_output=True, text=True,
                             cwd=Path(__file__).parent, timeout=10, check=True).stdout.strip()
        dirty = subprocess.run(["git", "status", "--porcelain", "--untracked-files=no"], capture_output=True,
                               text=True, cwd=Path(__file__).parent, timeout=10, check=True).stdout.strip()
        return rev + ("-dirty" if dirty else "")
    except (OSError, subprocess.SubprocessError):
        return "unknown"


def export_model(model: LEF, path: str | Path, *, training: dict | None = None, parity_count: int = 3,
                 score_threshold: float = 0.3) -> Parity:
    """Export `model` to `path` (opset OPSET) with metadata, checker and parity; ExportError on a miss."""
    model = model.eval()
    cfg = model.cfg
    zone, crop = c.ego_zones()
    metadata = ModelMetadata(grid=cfg.grid, fusion=cfg.fusion, score_threshold=score_threshold,
                             foreground_threshold=cfg.foreground_threshold, ego_box_zone=zone,
                             ego_point_crop=crop, training=training or {}, git_revision=git_revision())
    frames = parity_frames(model, max(parity_count, 1))
    sample = tuple(torch.from_numpy(frames[-1][name]) for name in c.INPUT_NAMES)
    path = Path(path)
    with tempfile.TemporaryDirectory() as tmp:
        raw = Path(tmp) / "graph.onnx"
        torch.onnx.export(_Graph(model).eval(), sample, str(raw), input_names=list(c.INPUT_NAMES),
                          output_names=list(c.OUTPUT_NAMES), opset_version=OPSET, dynamo=True,
                          external_data=False, optimize=False, verbose=False)
        # Fold only small constants: folding every index range and filled map (arange, full over the
        # 102k-cell grid) would store them as weights, 5x the file; onnxruntime folds those on load.
        proto = optimizer.optimize(onnx.load(str(raw)), output_size_limit=4096)
        proto.producer_name = "lef-deploy"
        del proto.metadata_props[:]
        for key, value in metadata.to_props().items():
            proto.metadata_props.add(key=key, value=value)
        onnx.checker.check_model(proto, full_check=True)
        final = Path(tmp) / "model.onnx"
        onnx.save(proto, str(final))
        seal(final)
        parity = check_parity(model, final, frames)
        if parity.failures():
            raise ExportError(f"onnxruntime does not reproduce the PyTorch outputs on {parity.frames} "
                              f"frames; not writing {path}: " + "; ".join(parity.failures()))
        path.parent.mkdir(parents=True, exist_ok=True)
        shutil.move(str(final), str(path))
    return parity
