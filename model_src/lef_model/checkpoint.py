"""Checkpoints that carry their config, so a file rebuilds its own model."""

from __future__ import annotations

import pickle
from pathlib import Path

import torch
from lef_runtime.errors import ModelLoadError

from .config import SHIP_DEFAULTS, ModelConfig
from .model import LEF

SHIPPED = Path(__file__).parent / "weights" / "lef.pt"  # the bundled LEF model's weights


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
    """The model in eval mode and the whole checkpoint dict.

    The file is read with `weights_only=True`: tensors and plain values only, so a file that carries
    anything else (an object whose unpickling would run code) is refused with a ModelLoadError before any
    of it runs. A file that is not a checkpoint of this project is refused the same way."""
    try:
        ckpt = torch.load(path, map_location="cpu", weights_only=True)
    except FileNotFoundError:
        raise ModelLoadError(str(path), "no such file") from None
    except (pickle.UnpicklingError, RuntimeError, EOFError, ValueError, OSError) as error:
        first = str(error).strip().splitlines()[0] if str(error).strip() else type(error).__name__
        raise ModelLoadError(str(path), "not a plain checkpoint (tensors and plain values only); refused "
                             f"without running anything in it: {first}") from None
    if not isinstance(ckpt, dict) or not {"model_config", "model"} <= ckpt.keys():
        raise ModelLoadError(str(path), "not a checkpoint written by `lef train` (no model_config / model)")
    try:
        model = LEF(ModelConfig.from_dict(ckpt["model_config"]))
        model.load_state_dict(ckpt["model"])
    except (TypeError, ValueError, KeyError, RuntimeError) as error:
        raise ModelLoadError(str(path), f"its config or weights do not build this model: {error}") from None
    return model.eval(), ckpt


def with_changes(config: dict, changes: dict) -> dict:
    """A model config (ModelConfig.to_dict's form) with the given values replaced, None leaving one as it
    is; max_pillars is the grid's. Refused (ValueError) where the model cannot take a value."""
    changes = {k: v for k, v in changes.items() if v is not None}
    grid = {**config["grid"], **({"max_pillars": int(changes.pop("max_pillars"))} if "max_pillars" in changes
                                 else {})}
    config = {**config, **changes, "grid": grid}
    ModelConfig.from_dict(config)
    return config


def at_shipped_capacities(model: LEF) -> LEF:
    """The same weights in a model with the capacities that ship (config.SHIP_DEFAULTS' pillar capacity,
    coarse strides' token capacities and diffusion cells, none of which has weights), never below the
    model's own (a point-stacking run keeps the room it was given for its stacked sweeps): a training
    checkpoint scored as `lef ship` would write it, its IoU alpha and the rest its own."""
    cfg = model.cfg
    ship = SHIP_DEFAULTS
    coarse = zip(cfg.coarse_capacity, ship["coarse_capacity"], strict=True)
    changes = {"max_pillars": max(cfg.grid.max_pillars, ship["max_pillars"]),
               "coarse_capacity": tuple(max(a, b) for a, b in coarse),
               "diffusion_capacity": max(cfg.diffusion_capacity, ship["diffusion_capacity"])}
    out = LEF(ModelConfig.from_dict(with_changes(cfg.to_dict(), changes)))
    out.load_state_dict(model.state_dict())
    return out.train(model.training)


def ship(path: str | Path, out: str | Path, iou_alpha: tuple[float, ...] | None = None,
         refine: bool | None = None, diffusion_seeds: int | None = None,
         diffusion_capacity: int | None = None, max_pillars: int | None = None,
         coarse_capacity: tuple[int, ...] | None = None) -> None:
    """Write the weights of a training checkpoint without its optimiser state: the file that ships.
    iou_alpha replaces the score's IoU exponents (chosen after training on validation seeds); refine
    turns the box refinement on or off (ModelConfig.refine); diffusion_seeds and diffusion_capacity
    replace the voxel diffusion's seed count and new-cell capacity (graph constants without weights,
    which trade accuracy for speed); max_pillars (the pillar capacity P, an input shape of the graph) and
    coarse_capacity (the backbone's token capacity at strides 2, 4, 8) are capacities without weights
    too. None: the value of config.SHIP_DEFAULTS where it has one (what ships), else the checkpoint's.
    A checkpoint trained with a moving average of its weights (`lef train --ema`) ships the average."""
    _, ckpt = load_checkpoint(path)
    shipped = {key: ckpt[key] for key in ("model_config", "model", "step", "train_config") if key in ckpt}
    if "ema" in ckpt:
        shipped["model"], shipped["weights"] = ckpt["ema"], "moving average"
    changes = {"iou_alpha": None if iou_alpha is None else tuple(iou_alpha),
               "refine": None if refine is None else bool(refine),
               "diffusion_seeds": diffusion_seeds, "diffusion_capacity": diffusion_capacity,
               "coarse_capacity": None if coarse_capacity is None else tuple(coarse_capacity),
               "max_pillars": max_pillars}
    changes = {k: SHIP_DEFAULTS.get(k) if v is None else v for k, v in changes.items()}
    # a value the model cannot take is refused before anything is written
    shipped["model_config"] = with_changes(shipped["model_config"], changes)
    torch.save(shipped, out)
