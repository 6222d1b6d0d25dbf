"""Small model configs and random frames for the model tests."""

from __future__ import annotations

import numpy as np
import torch
from lef_model.config import ModelConfig, variant_config
from lef_runtime.contract import Grid
from lef_runtime.voxelize import graph_inputs, voxelize

SMALL_GRID = Grid(x_min=-6.4, x_max=6.4, y_min=-6.4, y_max=6.4, max_pillars=256, max_points_per_pillar=8,
                  history_size=64, history_dim=16, max_boxes=16)


def small_config(fusion: str = "late_to_early", **overrides) -> ModelConfig:
    base = ModelConfig(grid=SMALL_GRID, d_model=16, heads=2, pfn_dim=16, set_size=16,
                       coarse_capacity=(128, 64, 32), time_dim=8, diffusion_seeds=64,
                       diffusion_capacity=256)
    return variant_config(fusion, base, **overrides)


def random_points(rng: np.random.Generator, n: int, extent: float = 6.0, features: int = 4) -> np.ndarray:
    xy = rng.uniform(-extent, extent, (n, 2))
    z = rng.uniform(0.0, 2.0, (n, 1))
    rest = rng.uniform(0.0, 1.0, (n, features - 3))
    return np.concatenate([xy, z, rest], axis=1).astype(np.float32)


def frame_inputs(cfg: ModelConfig, points: np.ndarray, state: dict | None = None,
                 prev_from_cur: np.ndarray | None = None, dt: float = 0.0) -> dict[str, torch.Tensor]:
    inputs = graph_inputs(cfg.grid, voxelize(points, cfg.grid), state, prev_from_cur, dt)
    return {k: torch.from_numpy(np.asarray(v)) for k, v in inputs.items()}
