"""LEF runtime: numpy + onnxruntime, no torch."""

from .backend import Backend, OnnxBackend
from .contract import CONTRACT_VERSION, Grid, ModelMetadata
from .detector import Detections, Detector, DetectorState, Diagnostics
from .errors import ContractVersionError, InputError, LefError, ModelError, RecordingError, StateError
from .stacking import StackingDetector, detector_for, stack_sweeps
from .voxelize import Pillars, voxelize

__all__ = [
    "CONTRACT_VERSION", "Grid", "ModelMetadata", "Pillars", "voxelize",
    "Backend", "OnnxBackend", "Detector", "Detections", "DetectorState", "Diagnostics", "StackingDetector",
    "detector_for", "stack_sweeps",
    "LefError", "InputError", "ModelError", "ContractVersionError", "RecordingError", "StateError",
]
