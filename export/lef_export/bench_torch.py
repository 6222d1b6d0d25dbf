"""The parts of `lef bench` that run PyTorch (eager timing of the reference, the random-weight stacking
export). They live on the torch side, so the runtime package holds no torch code; `lef_runtime.bench`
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
from lef_runtime.bench import RawFrame, loop_stats
from lef_runtime.detector import Detector
from lef_runtime.errors import LefError

from lef_export.onnx_export import export_model


def torch_loop(checkpoint: str, frames: Sequence[RawFrame], warmup: int, threads: int) -> dict:
    """The Detector loop driving the PyTorch reference (eager, `threads` intra-op threads)."""
    torch.set_num_threads(threads)
    torch.set_num_interop_threads(1)
    try:
        model, _ = load_checkpoint(checkpoint)
    except (RuntimeError, KeyError, TypeError) as error:  # weights or config of other model code
        raise LefError(f"checkpoint {checkpoint} does not load into this lef_model: {error}"[:500]) from error
    detector = Detector(TorchBackend(model))
    diagnostics = [detector.step(*frame).diagnostics for frame in frames]
    return {**loop_stats(diagnostics[warmup:]), "torch": torch.__version__, "grid": model.cfg.grid.to_dict()}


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
