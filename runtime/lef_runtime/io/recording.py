"""What every reader yields: `RecordedFrame`s with points in the vehicle frame, a `ReadReport` filled while
it iterates, and the checks of a sensor-to-vehicle transform (`open_recording` in `readers` picks the
reader)."""

from __future__ import annotations

from collections.abc import Iterator
from dataclasses import dataclass, field
from typing import Protocol

import numpy as np

from ..errors import InputError
from ..geometry import rigid_problem

EXTRINSIC_SOURCES = ("given", "tf_static", "sensor_height", "identity")


@dataclass(frozen=True)
class RecordedFrame:
    """One point cloud of a recording, in the vehicle frame."""

    index: int  # 0-based position among the recording's clouds (a skipped cloud leaves a gap)
    timestamp: float  # seconds (header stamp, else log time; folders: timestamps.txt, else 10 Hz)
    points: np.ndarray  # (N, 4) float32 x, y, z, intensity as recorded (0-1, 0-255...; 0 if absent)
    pose: np.ndarray | None  # (4, 4) float64 vehicle-to-world, None where no pose is known
    frame_id: str  # the cloud's frame ("lidar" for files, which carry none)
    source: str  # "file.mcap:/points@1700000000.1" or the file path


@dataclass
class ReadReport:
    """What reading skipped and why; filled while `frames()` iterates."""

    frames: int = 0  # frames yielded
    skipped: dict[str, int] = field(default_factory=dict)  # reason -> count
    warnings: list[str] = field(default_factory=list)
    complete: bool = False  # the recording was read to its end
    stopped_at: str | None = None  # why and where reading stopped early
    extrinsic_source: str = "identity"  # one of EXTRINSIC_SOURCES

    def skip(self, reason: str, detail: str | None = None, count: int = 1) -> None:
        """Count `count` skipped items (one by default) under their reason; the first of each reason with a
        detail also warns."""
        if detail is not None and reason not in self.skipped:
            self.warnings.append(f"{reason}: {detail}")
        self.skipped[reason] = self.skipped.get(reason, 0) + count


class Recording(Protocol):
    """What `open_recording` returns."""

    format: str  # "ros2-mcap", "ros1-mcap", "foxglove-mcap", "kitti-bin", "nuscenes-pcd-bin", "pcd"
    report: ReadReport  # the report of the latest `frames()` pass

    def frames(self) -> Iterator[RecordedFrame]: ...

    def describe(self) -> str: ...


def check_extrinsic(extrinsic: np.ndarray | None) -> np.ndarray | None:
    """The given 4x4 sensor-to-vehicle transform as float64 (None stays None).

    Raises InputError for a matrix that is not a finite rigid transform.
    """
    if extrinsic is None:
        return None
    matrix = np.asarray(extrinsic, dtype=np.float64)
    if matrix.shape != (4, 4) or not np.isfinite(matrix).all():
        raise InputError("extrinsic", "a finite 4x4 matrix", f"shape {matrix.shape}")
    problem = rigid_problem(matrix)
    if problem:
        raise InputError("extrinsic", "a rigid transform (rotation + translation, last row 0 0 0 1)",
                         f"{problem}: {np.array2string(matrix, precision=4)}")
    return matrix


def height_extrinsic(sensor_height: float) -> np.ndarray:
    """4x4 sensor-to-vehicle of a sensor `sensor_height` metres above the vehicle origin, unrotated."""
    if not np.isfinite(sensor_height):
        raise InputError("sensor_height", "a finite height in metres", repr(sensor_height))
    matrix = np.eye(4)
    matrix[2, 3] = sensor_height
    return matrix
