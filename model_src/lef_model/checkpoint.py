"""Checkpoints that carry their config, so a file rebuilds its own model."""

from __future__ import annotations

from pathlib import Path

import torch

from .config import ModelConfig
from .model import LEF


def save_checkpoint(path: str | Path, model: LEF, **extra) -> None:
    """Write weights and config (plus optimiser state etc. in `extra`) atomically."""
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save({"model_config": model.cfg.to_dict(), "model": model.state_dict(), **extra}, tmp)
    tmp.replace(path)


def load_checkpoint(path: str | Path) -> tuple[LEF, dict]:
    """The model in eval mode and the whole checkpoint dict."""
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    model = LEF(ModelConfig.from_dict(ckpt["model_config"]))
    model.load_state_dict(ckpt["model"])
    return model.eval(), ckpt
