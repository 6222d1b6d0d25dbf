"""The parts of `lef bench` that run PyTorch (eager timing of the reference, the random-weight stacking
export). They live on the torch side, so the runtime package holds no torch code; `lef_tools.bench`
imports them only for --torch and --stacking."""

from __future__ import annotations

import os
from collections.abc import Sequence
from dataclasses import replace
from typing import Any

import torch
from lef_model.backend import TorchBackend
from lef_model.checkpoint import load_checkpoint
from lef_model.config import variant_config
from lef_model.model import LEF
from lef_runtime.detector import Detector
from lef_runtime.errors import LefError
from lef_sim.timing import RawFrame, loop_stats

from lef_export.onnx_export import export_model


def torch_loop(checkpoint: str, model: str, frames: Sequence[RawFrame], warmup: int, threads: int) -> dict:
    """The Detector loop on the PyTorch reference (eager, `threads` intra-op threads) and on the ONNX file
    `model`, the two stepped in turn on every frame (which goes first alternates), so that a change in
    the host's speed reaches both alike: {"torch": loop stats, "onnxruntime": loop stats, ...}."""
    torch.set_num_threads(threads)
    torch.set_num_interop_threads(1)
    try:
        reference, _ = load_checkpoint(checkpoint)
    except (RuntimeError, KeyError, TypeError) as error:  # weights or config of other model code
        raise LefError(f"checkpoint {checkpoint} does not load into this lef_model: {error}"[:500]) from error
    detectors = {"torch": Detector(TorchBackend(reference)), "onnxruntime": Detector(model, threads=threads)}
    diagnostics: dict[str, list] = {name: [] for name in detectors}
    for i, frame in enumerate(frames):
        for name in list(detectors)[:: 1 if i % 2 == 0 else -1]:
            diagnostics[name].append(detectors[name].step(*frame).diagnostics)
    return {**{name: loop_stats(d[warmup:]) for name, d in diagnostics.items()},
            "torch_version": torch.__version__, "grid": reference.cfg.grid.to_dict()}


# ---------------------------------------------------------------- arithmetic


def export_stacking(base: Any, path: str | os.PathLike, max_pillars: int | None = None) -> None:
    """Export `variant_config("early_to_early", base)` with random weights (seed 0) through lef_export,
    parity gate included (stacked sweeps of simulated frames). With max_pillars, the pillar capacity is
    that and the coarse capacities grow in proportion (multiples of 256). Stacking reads no history, so
    its history capacity is cut to 16 slots: it does not pay for LEF's K tokens."""
    torch.manual_seed(0)
    cfg = variant_config("early_to_early", base)
    grid = replace(cfg.grid, history_size=min(cfg.grid.history_size, 16))
    if max_pillars is not None:
        scale = max_pillars / cfg.grid.max_pillars
        coarse = tuple(-(-int(n * scale) // 256) * 256 for n in cfg.coarse_capacity)
        cfg = replace(cfg, coarse_capacity=coarse)
        grid = replace(grid, max_pillars=max_pillars)
    cfg = replace(cfg, grid=grid)
    model = LEF(cfg).eval()
    export_model(model, path, training={"note": "random weights: lef bench latency baseline"}, parity_count=2)
