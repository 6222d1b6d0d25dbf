"""Packed point buffers (ROS sensor_msgs/PointCloud2, foxglove.PointCloud, PCD) to (N, 4) float32 arrays.

One vectorised unpacker serves every packed format: a numpy structured dtype (names, formats, offsets,
itemsize = point step) viewed over the buffer with row strides, so row padding, any field order and
either byte order cost no Python loop over points. Nothing is dropped: NaN points pass through (the
voxelizer counts them).
"""

from __future__ import annotations

import math
from collections.abc import Mapping
from typing import Any

import numpy as np

from ..errors import PointDataError, PointFieldsError

# sensor_msgs/PointField datatype -> numpy base type (INT8 = 1 ... FLOAT64 = 8).
ROS_DATATYPES = {1: "i1", 2: "u1", 3: "i2", 4: "u2", 5: "i4", 6: "u4", 7: "f4", 8: "f8"}
INTENSITY_NAMES = ("intensity", "reflectivity", "i")  # the first one present is the 4th column
_FLOAT32 = 7


def unpack_points(data: bytes | bytearray | memoryview, fields: Mapping[str, tuple[int, str]], *,
                  point_step: int, width: int, height: int = 1, row_step: int | None = None,
                  big_endian: bool = False, source: str = "point cloud") -> np.ndarray:
    """(height * width, 4) float32 x, y, z, intensity from a packed point buffer.

    fields: name -> (byte offset inside a point, numpy base type such as "f4", "u2"); only x, y, z and
    the first of `INTENSITY_NAMES` are read (intensity is 0 where none is present, values as recorded).
    Points are `point_step` bytes apart inside a row and rows `row_step` bytes apart (default
    width * point_step; a larger step is padding at row ends). Raises PointFieldsError naming the
    fields found when x, y or z is missing, PointDataError when the buffer or a field does not fit.
    """
    if not all(name in fields for name in ("x", "y", "z")):
        raise PointFieldsError(source, list(fields))
    intensity = next((name for name in INTENSITY_NAMES if name in fields), None)
    wanted = ["x", "y", "z"] + ([intensity] if intensity else [])
    row_step = width * point_step if row_step is None else row_step
    order = ">" if big_endian else "<"
    formats = [np.dtype(order + fields[name][1]) for name in wanted]
    offsets = [fields[name][0] for name in wanted]
    for name, fmt, offset in zip(wanted, formats, offsets, strict=True):
        if offset < 0 or offset + fmt.itemsize > point_step:
            raise PointDataError(source, f"field {name!r} inside the {point_step}-byte point",
                                 f"offset {offset} with {fmt.itemsize} bytes")
    if width < 0 or height < 0 or row_step < width * point_step:
        raise PointDataError(source, f"row_step >= width * point_step = {width * point_step}",
                             f"row_step {row_step} (width {width}, height {height})")
    n = width * height
    needed = 0 if n == 0 else (height - 1) * row_step + width * point_step
    if len(data) < needed:
        raise PointDataError(source, f"at least {needed} bytes for {height} x {width} points",
                             f"{len(data)} bytes")
    out = np.zeros((n, 4), dtype=np.float32)
    if n == 0:
        return out
    point_dtype = np.dtype({"names": wanted, "formats": formats, "offsets": offsets, "itemsize": point_step})
    view = np.ndarray((height, width), dtype=point_dtype, buffer=memoryview(data)[:needed],
                      strides=(row_step, point_step))
    for column, name in enumerate(wanted):
        out[:, column] = view[name].reshape(n)
    return out


def decode_pointcloud2(msg: Any, source: str = "PointCloud2") -> np.ndarray:
    """(height * width, 4) float32 x, y, z, intensity of a decoded sensor_msgs/PointCloud2 (ROS1 or ROS2).

    `msg` is any object with the ROS fields height, width, fields (name, offset, datatype), is_bigendian,
    point_step, row_step and data. Intensity is read from a field named intensity, reflectivity or i
    (any datatype, values as recorded), else 0. Raises PointFieldsError / PointDataError (see
    `unpack_points`) or PointDataError for an unknown field datatype.
    """
    fields: dict[str, tuple[int, str]] = {}
    for field in msg.fields:
        if field.name in fields:
            continue
        if field.datatype not in ROS_DATATYPES:
            raise PointDataError(source, f"field datatype 1..8 for {field.name!r}", str(field.datatype))
        fields[field.name] = (int(field.offset), ROS_DATATYPES[field.datatype])
    data = msg.data if isinstance(msg.data, (bytes, bytearray, memoryview)) else bytes(msg.data)
    return unpack_points(data, fields, point_step=int(msg.point_step), width=int(msg.width),
                         height=int(msg.height), row_step=int(msg.row_step),
                         big_endian=bool(msg.is_bigendian), source=source)


def encode_pointcloud2(points: np.ndarray, frame_id: str, stamp: float, *, big_endian: bool = False,
                       row_padding: int = 0) -> dict:
    """A sensor_msgs/PointCloud2 as the nested dict mcap_ros2's writer accepts (ROS2 header layout).

    points: (N, 4) float32 x, y, z, intensity (one row, height 1) or organised (H, W, 4). Fields are
    FLOAT32 at offsets 0, 4, 8, 12 (point_step 16), in the byte order asked; `row_padding` zero bytes
    end every row (row_step = 16 W + row_padding). stamp: seconds, split into sec / nanosec.
    """
    points = np.asarray(points)
    grid = points[None] if points.ndim == 2 else points
    if grid.ndim != 3 or grid.shape[2] != 4:
        raise ValueError(f"points: expected (N, 4) or (H, W, 4), got shape {points.shape}")
    height, width = grid.shape[:2]
    rows = np.ascontiguousarray(grid, dtype=(">" if big_endian else "<") + "f4").view(np.uint8)
    rows = rows.reshape(height, width * 16)
    padded = np.zeros((height, width * 16 + row_padding), dtype=np.uint8)
    padded[:, : width * 16] = rows
    sec = math.floor(stamp)
    nanosec = min(int(round((stamp - sec) * 1e9)), 999_999_999)
    return {
        "header": {"stamp": {"sec": sec, "nanosec": nanosec}, "frame_id": frame_id},
        "height": height,
        "width": width,
        "fields": [{"name": name, "offset": 4 * i, "datatype": _FLOAT32, "count": 1}
                   for i, name in enumerate(("x", "y", "z", "intensity"))],
        "is_bigendian": big_endian,
        "point_step": 16,
        "row_step": width * 16 + row_padding,
        "data": padded.tobytes(),
        "is_dense": bool(np.isfinite(grid).all()),
    }
