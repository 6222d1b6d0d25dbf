"""JSON Lines output: one JSON object per frame, one frame per line.

Values are converted to plain JSON: numpy scalars to numbers, arrays to (nested) lists, tuples to
lists, mapping keys to strings. JSON has no NaN or infinity, so non-finite floats are written as
`null`. Each line is flushed to the operating system as it is written, so a crash of the process
loses no line already written (a power loss may; there is no fsync).
"""

from __future__ import annotations

import json
import math
import os
from collections.abc import Mapping, Sequence
from typing import Any

import numpy as np

from ..errors import OutputError
from .boxes import as_boxes


def to_jsonable(value: Any, where: str = "record") -> Any:
    """`value` as plain JSON types, non-finite floats as None; OutputError names a value JSON can't hold."""
    if isinstance(value, np.ndarray):
        return to_jsonable(value.tolist(), where)
    if isinstance(value, np.generic):
        return to_jsonable(value.item(), where)
    if isinstance(value, float):
        return value if math.isfinite(value) else None
    if value is None or isinstance(value, (bool, int, str)):
        return value
    if isinstance(value, Mapping):
        return {str(key): to_jsonable(item, f"{where}.{key}") for key, item in value.items()}
    if isinstance(value, (list, tuple)):
        return [to_jsonable(item, f"{where}[{i}]") for i, item in enumerate(value)]
    raise OutputError(where, f"a {type(value).__name__} cannot be written as JSON")


def frame_record(index: int, timestamp: float, boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray,
                 class_names: Sequence[str], diagnostics: Mapping[str, Any]) -> dict[str, Any]:
    """The JSON Lines record of one frame, in plain JSON types.

    boxes (M, 7) [x, y, z_centre, length, width, height, heading] in the vehicle frame, scores (M,),
    labels (M,) indices into class_names (InputError otherwise). Result: {"frame", "timestamp",
    "detections": [{"box": [7 floats], "score", "label", "class"}], "diagnostics": {...}}.
    """
    boxes, labels, scores, _ = as_boxes(boxes, labels, scores, None, len(class_names))
    detections = [{"box": box, "score": score, "label": label, "class": class_names[label]}
                  for box, score, label in zip(boxes, scores, labels, strict=True)]
    return to_jsonable({"frame": index, "timestamp": timestamp, "detections": detections,
                        "diagnostics": diagnostics})


class JsonlWriter:
    """Context manager writing one JSON object per line to a new UTF-8 file, flushed per line."""

    def __init__(self, path: str | os.PathLike) -> None:
        self.path = os.fspath(path)
        self._file = open(self.path, "w", encoding="utf-8")

    def __enter__(self) -> JsonlWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Close the file; a second call does nothing."""
        self._file.close()

    def write(self, record: Mapping[str, Any]) -> None:
        """Append `record` as one line (see the module docstring for conversions) and flush it."""
        if self._file.closed:
            raise OutputError(self.path, "write after the writer was closed")
        line = json.dumps(to_jsonable(record), allow_nan=False, separators=(",", ":"))
        self._file.write(line + "\n")
        self._file.flush()
