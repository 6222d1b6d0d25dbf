"""Write point clouds, poses and 3D boxes to MCAP as Foxglove protobuf messages.

The file opens in Foxglove beside the input recording: clouds are `foxglove.PointCloud` in the
vehicle frame, poses are `foxglove.FrameTransform` world -> vehicle, boxes are one
`foxglove.SceneUpdate` per frame whose single entity (same id every frame, so each update replaces
the last) carries a cube and a label per box in the cloud's frame.

Timestamps are float seconds >= 0; they become integer nanoseconds (log and publish time) and a
protobuf Timestamp by rounding to the nearest nanosecond of the float's value.
"""

from __future__ import annotations

import math
import os
from collections.abc import Mapping, Sequence
from typing import Any, Protocol

import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.CubePrimitive_pb2 import CubePrimitive
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.Quaternion_pb2 import Quaternion
from foxglove_schemas_protobuf.SceneEntity_pb2 import SceneEntity
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from foxglove_schemas_protobuf.TextPrimitive_pb2 import TextPrimitive
from foxglove_schemas_protobuf.Vector3_pb2 import Vector3
from google.protobuf.duration_pb2 import Duration
from google.protobuf.timestamp_pb2 import Timestamp
from mcap_protobuf.writer import Writer

from ..contract import CLASS_NAMES
from ..errors import InputError, OutputError
from ..geometry import quaternion_from_matrix
from .boxes import CLASS_COLORS, GROUND_TRUTH_COLOR, as_boxes

# RGB in [0, 1] per class index (vehicle, pedestrian, cyclist); readable on dark and light backgrounds.
# Ground truth is drawn in GROUND_TRUTH_COLOR, which no class uses.
POINT_FIELDS = ("x", "y", "z", "intensity")  # float32 each, little-endian, 16-byte stride
_NS_PER_S = 1_000_000_000


def timestamp_ns(seconds: float) -> int:
    """Float seconds -> integer nanoseconds, nearest to the float's value; InputError if < 0 or not finite."""
    if not math.isfinite(seconds) or seconds < 0:
        raise InputError("timestamp", "finite seconds >= 0", repr(seconds))
    whole = math.floor(seconds)
    return whole * _NS_PER_S + round((seconds - whole) * _NS_PER_S)  # the subtraction is exact


def _stamp(ns: int) -> Timestamp:
    return Timestamp(seconds=ns // _NS_PER_S, nanos=ns % _NS_PER_S)


def _box_label(class_name: str, track_id: int | None, score: float | None) -> str:
    text = class_name if track_id is None else f"{class_name} #{track_id}"
    return text if score is None else f"{text} {score:.2f}"


def _cube(box: np.ndarray, rgb: tuple[float, float, float], alpha: float) -> CubePrimitive:
    half = box[6] / 2
    pose = Pose(position=Vector3(x=box[0], y=box[1], z=box[2]),
                orientation=Quaternion(x=0.0, y=0.0, z=math.sin(half), w=math.cos(half)))
    return CubePrimitive(pose=pose, size=Vector3(x=box[3], y=box[4], z=box[5]),
                         color=Color(r=rgb[0], g=rgb[1], b=rgb[2], a=alpha))


def _text_above(box: np.ndarray, text: str) -> TextPrimitive:
    top = box[2] + box[5] / 2 + 0.5  # half a metre above the roof
    pose = Pose(position=Vector3(x=box[0], y=box[1], z=top), orientation=Quaternion(w=1.0))
    return TextPrimitive(pose=pose, billboard=True, font_size=14.0, scale_invariant=True,
                         color=Color(r=1.0, g=1.0, b=1.0, a=1.0), text=text)


class McapWriter:
    """Context manager writing Foxglove messages to a new MCAP file (zstd chunks, summary on close).

    One topic holds one message type. Leaving the `with` block, also on an exception, finishes the
    file so that what was written stays readable.
    """

    def __init__(self, path: str | os.PathLike, *, world_frame: str = "world",
                 vehicle_frame: str = "base_link", box_lifetime: float = 0.1) -> None:
        """`box_lifetime` (s): how long Foxglove shows a box update if no newer one replaces it."""
        self.path = os.fspath(path)
        self.world_frame, self.vehicle_frame = world_frame, vehicle_frame
        self._lifetime = Duration()
        self._lifetime.FromNanoseconds(round(box_lifetime * _NS_PER_S))
        self._file = open(self.path, "wb")
        self._writer = Writer(self._file)
        self._closed = False

    def __enter__(self) -> McapWriter:
        return self

    def __exit__(self, *exc: object) -> None:
        self.close()

    def close(self) -> None:
        """Write the summary and close the file; a second call does nothing."""
        if not self._closed:
            self._closed = True
            try:
                self._writer.finish()
            finally:
                self._file.close()

    def _check_open(self, what: str) -> None:
        if self._closed:
            raise OutputError(self.path, f"write to {what} after the writer was closed")

    def _write(self, topic: str, message: Any, ns: int) -> None:
        self._check_open(topic)
        try:
            self._writer.write_message(topic, message, log_time=ns, publish_time=ns)
        except ValueError as error:  # the topic already holds another message type
            raise OutputError(self.path, str(error)) from error

    def write_metadata(self, name: str, values: Mapping[str, object]) -> None:
        """An MCAP metadata record `name`; keys and values are written as their str()."""
        self._check_open(name)
        self._writer.add_metadata(name, {str(k): str(v) for k, v in values.items()})

    def write_points(self, points: np.ndarray, timestamp: float, topic: str = "/lidar/points",
                     frame_id: str | None = None) -> None:
        """One foxglove.PointCloud of (N, >=4) points: x, y, z, intensity as float32 (extra columns dropped).

        `frame_id` defaults to the vehicle frame; the cloud's pose in it is the identity.
        """
        points = np.asarray(points)
        if points.ndim != 2 or points.shape[1] < 4:
            raise InputError("points", "shape (N, >=4): x, y, z, intensity", str(points.shape))
        data = np.ascontiguousarray(points[:, :4], dtype="<f4").tobytes()
        fields = [PackedElementField(name=name, offset=4 * i, type=PackedElementField.FLOAT32)
                  for i, name in enumerate(POINT_FIELDS)]
        ns = timestamp_ns(timestamp)
        message = PointCloud(timestamp=_stamp(ns), frame_id=frame_id or self.vehicle_frame,
                             pose=Pose(position=Vector3(), orientation=Quaternion(w=1.0)),
                             point_stride=16, fields=fields, data=data)
        self._write(topic, message, ns)

    def write_pose(self, pose: np.ndarray, timestamp: float, topic: str = "/tf") -> None:
        """One foxglove.FrameTransform world_frame -> vehicle_frame of a 4x4 vehicle-to-world pose."""
        pose = np.asarray(pose, dtype=np.float64)
        if pose.shape != (4, 4) or not np.isfinite(pose).all():
            raise InputError("pose", "a finite 4x4 vehicle-to-world matrix", f"shape {pose.shape}")
        x, y, z, w = quaternion_from_matrix(pose[:3, :3])
        ns = timestamp_ns(timestamp)
        message = FrameTransform(timestamp=_stamp(ns), parent_frame_id=self.world_frame,
                                 child_frame_id=self.vehicle_frame,
                                 translation=Vector3(x=pose[0, 3], y=pose[1, 3], z=pose[2, 3]),
                                 rotation=Quaternion(x=x, y=y, z=z, w=w))
        self._write(topic, message, ns)

    def write_boxes(self, boxes: np.ndarray, labels: np.ndarray, timestamp: float, *,
                    scores: np.ndarray | None = None, class_names: Sequence[str] = CLASS_NAMES,
                    topic: str = "/lef/detections", frame_id: str | None = None,
                    track_ids: np.ndarray | None = None,
                    color: tuple[float, float, float] | None = None) -> None:
        """One foxglove.SceneUpdate of (M, 7) boxes [x, y, z_centre, l, w, h, heading] with labels (M,).

        Each box is a cube (colour by class, or `color` for all; alpha 0.2 + 0.6 * score, 0.5 without
        scores) and a text "<class>[ #<track id>][ <score>]" half a metre above it. The entity id is
        the topic, so each update replaces the previous one; M = 0 writes an entity with no cubes,
        which clears the scene. `frame_id` defaults to the vehicle frame: pass the cloud's frame.
        """
        boxes, labels, scores, track_ids = as_boxes(boxes, labels, scores, track_ids, len(class_names))
        ns = timestamp_ns(timestamp)
        entity = SceneEntity(timestamp=_stamp(ns), frame_id=frame_id or self.vehicle_frame,
                             id=topic.strip("/"), lifetime=self._lifetime)
        for i, (box, label) in enumerate(zip(boxes, labels, strict=True)):
            score = None if scores is None else float(scores[i])
            alpha = 0.5 if score is None else 0.2 + 0.6 * min(max(score, 0.0), 1.0)
            entity.cubes.append(_cube(box, color or CLASS_COLORS[label % len(CLASS_COLORS)], alpha))
            track_id = None if track_ids is None else int(track_ids[i])
            entity.texts.append(_text_above(box, _box_label(class_names[label], track_id, score)))
        self._write(topic, SceneUpdate(entities=[entity]), ns)


class _Frame(Protocol):
    points: np.ndarray  # (N, 4) float32
    pose: np.ndarray  # (4, 4)
    timestamp: float
    boxes: np.ndarray  # (M, 7)
    labels: np.ndarray  # (M,) int32
    track_ids: np.ndarray  # (M,)


class _Sequence(Protocol):
    seed: int
    config: object
    frames: Sequence[_Frame]


def write_sequence_mcap(sequence: _Sequence, path: str | os.PathLike) -> dict[str, int]:
    """Write a simulated sequence: per frame /lidar/points, /tf and /ground_truth (class and track id).

    The seed and config go into a metadata record "lef.sequence". Returns counts written:
    {"frames", "points", "boxes", "messages"}.
    """
    points = boxes = 0
    with McapWriter(path) as writer:
        writer.write_metadata("lef.sequence", {"seed": sequence.seed, "config": sequence.config})
        for frame in sequence.frames:
            writer.write_points(frame.points, frame.timestamp)
            writer.write_pose(frame.pose, frame.timestamp)
            writer.write_boxes(frame.boxes, frame.labels, frame.timestamp, topic="/ground_truth",
                               track_ids=frame.track_ids, color=GROUND_TRUTH_COLOR)
            points += len(frame.points)
            boxes += len(frame.boxes)
    frames = len(sequence.frames)
    return {"frames": frames, "points": points, "boxes": boxes, "messages": 3 * frames}
