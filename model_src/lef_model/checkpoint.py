"""Checkpoints that carry their config, so a file rebuilds its own model."""

from __future__ import annotations

from pathlib import Path

import torch

from .config import ModelConfig
from .model import LEF


def save_checkpoint(path: str | Path, model: LEF, config: ModelConfig | None = None, **extra) -> None:
    """Write weights and config atomically (plus optimiser state etc. in `extra`).

    `config` is the configuration the weights are deployed with (default: the model's own); a model
    trained on a crop grid is saved with the full grid it runs on.
    """
    path = Path(path)
    tmp = path.with_suffix(path.suffix + ".tmp")
    cfg = config or model.cfg
    torch.save({"model_config": cfg.to_dict(), "model": model.state_dict(), **extra}, tmp)
    tmp.replace(path)


def load_checkpoint(path: str | Path) -> tuple[LEF, dict]:
    """The model in eval mode and the whole checkpoint dict."""
    ckpt = torch.load(path, map_location="cpu", weights_only=False)
    model = LEF(ModelConfig.from_dict(ckpt["model_config"]))
    model.load_state_dict(ckpt["model"])
    return model.eval(), ckpt
