"""One exception tree for the runtime. Each constructor writes its own message."""

from __future__ import annotations


class LefError(Exception):
    """Base of every error the runtime raises on purpose."""


class InputError(LefError, ValueError):
    """A frame's points, pose or timestamp cannot be used as given."""

    def __init__(self, name: str, expected: str, got: str) -> None:
        super().__init__(f"{name}: expected {expected}, got {got}")
        self.name, self.expected, self.got = name, expected, got


class ModelError(LefError):
    """A model file is missing, unreadable, or does not match the contract."""


class ContractVersionError(ModelError):
    """The model speaks another contract version than this runtime."""

    def __init__(self, model_version: str, runtime_version: str, path: str = "model") -> None:
        super().__init__(f"{path} has contract version {model_version!r}, but this runtime speaks "
                         f"version {runtime_version!r}; re-export the model or install a matching runtime")
        self.model_version, self.runtime_version = model_version, runtime_version


class RecordingError(LefError):
    """A recording (MCAP, point cloud file or folder) cannot be read as asked."""


class StateError(LefError):
    """A saved detector state does not fit this model."""


class OutputError(LefError):
    """An output (MCAP, JSON Lines, picture) cannot be written as asked."""

    def __init__(self, path: str, reason: str) -> None:
        super().__init__(f"{path}: {reason}")
        self.path, self.reason = path, reason


class ModelLoadError(ModelError):
    """A model cannot be used: the file is missing, unreadable, or its metadata is incomplete or invalid."""

    def __init__(self, path: str, reason: str) -> None:
        super().__init__(f"cannot use model {path}: {reason}")
        self.path, self.reason = path, reason


class GraphSpecError(ModelError):
    """A graph tensor's name, rank, dimension or dtype differs from the one its metadata's grid implies."""

    def __init__(self, path: str, tensor: str, aspect: str, expected: str, got: str) -> None:
        super().__init__(f"model {path}: tensor {tensor!r} {aspect}: expected {expected}, got {got}")
        self.path, self.tensor, self.aspect, self.expected, self.got = path, tensor, aspect, expected, got

