"""Recordings in, frames out: `open_recording` picks the reader for an MCAP file, a cloud file or a folder.

Every reader yields `RecordedFrame`s with points in the vehicle frame (docs/design.md §2) and fills a
`ReadReport` while it iterates: what it skipped and why, whether it reached the end, and where the
sensor-to-vehicle transform came from. `frames()` never raises for bad or truncated data; it counts,
warns and stops. `open_recording` raises a RecordingError subclass when the path cannot be read at all.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from ..errors import UnsupportedRecordingError
from .pointcloud2 import decode_pointcloud2, encode_pointcloud2
from .recording import ReadReport, RecordedFrame, Recording, check_extrinsic, height_extrinsic

__all__ = ["RecordedFrame", "ReadReport", "Recording", "open_recording", "decode_pointcloud2",
           "encode_pointcloud2", "check_extrinsic", "height_extrinsic"]


def open_recording(path: str | Path, *, points_topic: str | None = None, pose_topic: str | None = None,
                   extrinsic: np.ndarray | None = None, sensor_height: float | None = None,
                   pose_file: str | Path | None = None) -> Recording:
    """Open an MCAP file, a KITTI .bin / nuScenes .pcd.bin / .pcd file, or a folder of one of those.

    extrinsic: 4x4 sensor-to-vehicle, used before the recording's /tf_static, which is used before
    `sensor_height` (a pure translation up), else identity (points taken as vehicle-frame; folders use
    their format's default height, see `folder_reader`). points_topic / pose_topic name MCAP topics
    (default: detected by schema); pose_file is a KITTI pose file for files and folders.
    Raises UnsupportedRecordingError, TopicNotFoundError, SideFileError or InputError.
    """
    from . import folder_reader, mcap_reader  # imported on use: the MCAP reader pulls in the mcap libraries

    path = Path(path)
    if not path.exists():
        raise UnsupportedRecordingError(str(path), "no such file or folder")
    given = check_extrinsic(extrinsic)
    if path.is_file() and path.suffix == ".mcap":
        return mcap_reader.McapRecording(path, points_topic=points_topic, pose_topic=pose_topic,
                                         extrinsic=given, sensor_height=sensor_height, pose_file=pose_file)
    return folder_reader.FolderRecording(path, extrinsic=given, sensor_height=sensor_height,
                                         pose_file=pose_file,
                                         ignored_topics=[t for t in (points_topic, pose_topic) if t])
