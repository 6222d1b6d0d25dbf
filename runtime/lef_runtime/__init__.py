"""LEF runtime: numpy + onnxruntime, no torch."""

from .contract import CONTRACT_VERSION, Grid, ModelMetadata
from .errors import ContractVersionError, InputError, LefError, ModelError, RecordingError, StateError
from .voxelize import Pillars, voxelize

__all__ = [
    "CONTRACT_VERSION", "Grid", "ModelMetadata", "Pillars", "voxelize",
    "LefError", "InputError", "ModelError", "ContractVersionError", "RecordingError", "StateError",
]
