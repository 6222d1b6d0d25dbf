"""The PyTorch reference as a runtime backend: the same `Detector` loop drives it and onnxruntime."""

from __future__ import annotations

import numpy as np
import torch
from lef_runtime.contract import ModelMetadata, ego_zones

from .checkpoint import load_checkpoint
from .model import LEF


class TorchBackend:
    """`step(inputs) -> outputs` on numpy arrays, running `LEF.step` in eval and inference mode (no
    autograd bookkeeping: PyTorch's fastest eager setting, about 2 % faster than no_grad here)."""

    def __init__(self, model: LEF, metadata: ModelMetadata | None = None) -> None:
        self.model = model.eval()
        cfg = model.cfg
        zone, crop = ego_zones()
        self.metadata = metadata or ModelMetadata(grid=cfg.grid, fusion=cfg.fusion,
                                                  foreground_threshold=cfg.foreground_threshold,
                                                  ego_box_zone=zone, ego_point_crop=crop)

    @torch.inference_mode()
    def step(self, inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        out = self.model.step({k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in inputs.items()})
        return {k: v.numpy() for k, v in out.items()}


def checkpoint_backend(path: str, threads: int) -> TorchBackend:
    """The PyTorch reference of a training checkpoint as a `Detector` backend, on `threads` threads."""
    torch.set_num_threads(threads)
    return TorchBackend(load_checkpoint(path)[0])
