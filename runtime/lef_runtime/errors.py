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


class PointFieldsError(RecordingError):
    """A point cloud's fields do not include x, y and z, so its layout cannot be read."""

    def __init__(self, source: str, found: list[str]) -> None:
        super().__init__(f"{source}: point cloud has no x, y, z fields; fields found: {found}")
        self.source, self.found = source, found


class PointDataError(RecordingError):
    """A point cloud's data buffer does not fit the layout its header declares."""

    def __init__(self, source: str, expected: str, got: str) -> None:
        super().__init__(f"{source}: point data expected {expected}, got {got}")
        self.source, self.expected, self.got = source, expected, got


class UnsupportedRecordingError(RecordingError):
    """A path is not a recording in a format the readers know (or mixes several)."""

    def __init__(self, path: str, reason: str) -> None:
        super().__init__(f"cannot read {path}: {reason}")
        self.path, self.reason = path, reason


class TopicNotFoundError(RecordingError):
    """An MCAP recording has no topic of the kind asked for."""

    def __init__(self, path: str, wanted: str, available: dict[str, str]) -> None:
        listing = ", ".join(f"{topic} ({schema})" for topic, schema in available.items()) or "none"
        super().__init__(f"{path}: no {wanted}; topics: {listing}")
        self.path, self.wanted, self.available = path, wanted, available


class TruncatedRecordingError(RecordingError):
    """An MCAP file ends before its footer: it was cut while being written or copied."""

    def __init__(self, path: str, offset: int, where: str) -> None:
        super().__init__(f"{path} ends at byte {offset} {where}")
        self.path, self.offset, self.where = path, offset, where


class SideFileError(RecordingError):
    """A pose or timestamp file beside a point cloud folder cannot be parsed."""

    def __init__(self, path: str, line: int, problem: str) -> None:
        super().__init__(f"{path} line {line}: {problem}")
        self.path, self.line, self.problem = path, line, problem
