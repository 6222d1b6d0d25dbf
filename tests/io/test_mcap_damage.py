"""Damaged MCAP files: a corrupt chunk loses only its own messages, the schemas and channels coming from
the summary section (whole or damaged) or from intact chunks, and the report names what was lost."""

from __future__ import annotations

import struct
from io import BytesIO
from pathlib import Path

import numpy as np
import pytest
from lef_runtime.io.readers import encode_pointcloud2, open_recording
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.records import Chunk
from mcap.writer import CompressionType, IndexType
from mcap.writer import Writer as McapWriter
from mcap_ros1._vendor.genpy import Time as Ros1Time
from mcap_ros1._vendor.genpy.dynamic import generate_dynamic
from test_readers import ROS1_POINTCLOUD2, ROS1_TFMESSAGE, T0, sensor_points, vehicle_pose, yaw_quaternion

MAGIC = b"\x89MCAP0\r\n"
CLOUD_TYPES = generate_dynamic("sensor_msgs/PointCloud2", ROS1_POINTCLOUD2)
TF_TYPES = generate_dynamic("tf/tfMessage", ROS1_TFMESSAGE)
STAMPS = [T0 + 0.1 * k for k in range(10)]  # one /tf and one cloud each
POINTS = 200  # per cloud: 3.2 kB, so a chunk of a few clouds outgrows a 4 kB overwrite
NO_INDEX = {"index_types": IndexType.NONE, "repeat_schemas": False, "repeat_channels": False,
            "use_statistics": False, "use_summary_offsets": False}


def ros1_bytes(message) -> bytes:
    out = BytesIO()
    message.serialize(out)
    return out.getvalue()


def ros1_time(t: float) -> Ros1Time:
    return Ros1Time(int(t), int(round((t % 1) * 1e9)))


def ros1_cloud(k: int, t: float) -> bytes:
    """Cloud k (`sensor_points(k, POINTS)` in frame velodyne) stamped t, ROS1-serialised."""
    d = encode_pointcloud2(sensor_points(k, POINTS), "velodyne", t)
    header = CLOUD_TYPES["std_msgs/Header"](seq=k, stamp=ros1_time(t), frame_id="velodyne")
    fields = [CLOUD_TYPES["sensor_msgs/PointField"](**f) for f in d["fields"]]
    rest = {key: v for key, v in d.items() if key not in ("header", "fields")}
    return ros1_bytes(CLOUD_TYPES["sensor_msgs/PointCloud2"](header=header, fields=fields, **rest))


def ros1_tf(t: float) -> bytes:
    """/tf odom -> base_link at `vehicle_pose(t)`, ROS1-serialised."""
    pose = vehicle_pose(t)
    x, y, z, w = yaw_quaternion(pose)
    tx, ty, tz = pose[:3, 3]
    transform = TF_TYPES["geometry_msgs/TransformStamped"](
        header=TF_TYPES["std_msgs/Header"](stamp=ros1_time(t), frame_id="odom"), child_frame_id="base_link",
        transform=TF_TYPES["geometry_msgs/Transform"](
            translation=TF_TYPES["geometry_msgs/Vector3"](x=tx, y=ty, z=tz),
            rotation=TF_TYPES["geometry_msgs/Quaternion"](x=x, y=y, z=z, w=w)))
    return ros1_bytes(TF_TYPES["tf/tfMessage"](transforms=[transform]))


def write_ros1_drive(path: Path, chunk_size: int, compression: CompressionType = CompressionType.ZSTD,
                     **options) -> bytes:
    """A ROS1 MCAP: per stamp of STAMPS one /tf, then cloud k on /velodyne_points; `options` go to the
    mcap Writer (indexes, summary). The schemas and channels sit in the first chunk only (and in the
    summary where it repeats them). Returns the file's bytes."""
    with open(path, "wb") as f:
        writer = McapWriter(f, chunk_size=chunk_size, compression=compression, **options)
        writer.start(profile="ros1")
        tf_schema = writer.register_schema("tf/tfMessage", "ros1msg", ROS1_TFMESSAGE.encode())
        cloud_schema = writer.register_schema("sensor_msgs/PointCloud2", "ros1msg", ROS1_POINTCLOUD2.encode())
        tf = writer.register_channel("/tf", "ros1", tf_schema)
        clouds = writer.register_channel("/velodyne_points", "ros1", cloud_schema)
        for k, t in enumerate(STAMPS):
            log_time = round(t * 1e9)
            writer.add_message(tf, log_time=log_time, data=ros1_tf(t), publish_time=log_time)
            writer.add_message(clouds, log_time=log_time + 1000, data=ros1_cloud(k, t), publish_time=log_time)
        writer.finish()
    return path.read_bytes()


def chunk_records(data: bytes) -> list[tuple[int, int, Chunk]]:
    """(offset, length of the whole record, parsed chunk) of each chunk record of an intact MCAP file."""
    found, offset = [], len(MAGIC)
    while offset < len(data) - len(MAGIC):
        opcode, length = struct.unpack_from("<BQ", data, offset)
        if opcode == Opcode.CHUNK:
            body = ReadDataStream(BytesIO(data[offset + 9:offset + 9 + length]))
            found.append((offset, 9 + length, Chunk.read(body)))
        offset += 9 + length
    return found


def clouds_in(chunk: Chunk) -> list[int]:
    """The cloud numbers k whose messages the chunk holds (by its log time range)."""
    return [k for k, t in enumerate(STAMPS)
            if chunk.message_start_time <= round(t * 1e9) + 1000 <= chunk.message_end_time]


def log_times(chunk: Chunk) -> str:
    """The chunk's log time range as the report words it."""
    return f"log times {chunk.message_start_time * 1e-9:.3f} to {chunk.message_end_time * 1e-9:.3f} s"


def overwrite_middle(data: bytes, offset: int, length: int, size: int = 4096) -> bytes:
    """`data` with `size` random bytes written over the middle of the record at offset (length bytes)."""
    start = offset + length // 2 - size // 2
    return data[:start] + np.random.default_rng(0).bytes(size) + data[start + size:]


def summary_start(data: bytes) -> int:
    """The summary section's offset, from the footer (29 bytes before the closing magic)."""
    return struct.unpack_from("<Q", data, len(data) - len(MAGIC) - 20)[0]


def check_clouds(rec, frames, expected: list[int]) -> None:
    """Exactly clouds `expected`, in order, with their points, stamps and /tf poses."""
    assert [f.timestamp for f in frames] == pytest.approx([STAMPS[k] for k in expected], abs=1e-9)
    for frame, k in zip(frames, expected, strict=True):
        np.testing.assert_array_equal(frame.points, sensor_points(k, POINTS))
        np.testing.assert_allclose(frame.pose, vehicle_pose(frame.timestamp), atol=1e-6)
    assert rec.topics["/velodyne_points"].messages == len(expected)


@pytest.mark.parametrize("compression", [CompressionType.ZSTD, CompressionType.LZ4, CompressionType.NONE])
def test_corrupt_first_chunk_loses_only_its_messages_with_the_summary_giving_the_channels(tmp_path,
                                                                                          compression):
    """4 kB overwritten in the middle of the first of two chunks (which alone held the schemas and
    channels): every message of the second comes, with channels from the summary; the lost chunk is
    reported by byte range and its 10 messages (from its message indexes), frame indices keep the gap."""
    path = tmp_path / "drive.mcap"
    data = write_ros1_drive(path, chunk_size=17_000, compression=compression)
    (offset, length, first), (_, _, second) = chunk_records(data)
    path.write_bytes(overwrite_middle(data, offset, length))
    rec = open_recording(path)
    frames = list(rec.frames())
    check_clouds(rec, frames, clouds_in(second))
    assert [f.index for f in frames] == clouds_in(second)  # the lost clouds leave a gap
    lost = len(clouds_in(first))
    [(reason, count)] = rec.report.skipped.items()
    assert reason.startswith(f"unreadable chunk of {length} bytes at byte {offset} (")
    assert count == 2 * lost and rec.report.complete
    [warning] = [w for w in rec.report.warnings if w.startswith(reason)]
    assert f"{2 * lost} messages lost ({lost} on /tf, {lost} on /velodyne_points)" in warning
    assert log_times(first) in warning


def test_corrupt_first_chunk_and_damaged_summary_still_give_the_second_chunk(tmp_path):
    """As above with the summary's statistics and chunk indexes overwritten too (its CRC fails, its
    framing breaks): the schemas and channels before the damage still stand in, and a warning says so."""
    path = tmp_path / "drive.mcap"
    data = write_ros1_drive(path, chunk_size=17_000)
    (offset, length, first), (_, _, second) = chunk_records(data)
    damaged = bytearray(overwrite_middle(data, offset, length))
    start = summary_start(data)
    definitions_end = start
    while data[definitions_end] in (Opcode.SCHEMA, Opcode.CHANNEL):
        definitions_end += 9 + struct.unpack_from("<Q", data, definitions_end + 1)[0]
    footer = len(data) - len(MAGIC) - 29
    damaged[definitions_end:footer] = b"\xff" * (footer - definitions_end)
    path.write_bytes(bytes(damaged))
    rec = open_recording(path)
    frames = list(rec.frames())
    check_clouds(rec, frames, clouds_in(second))
    [(reason, count)] = rec.report.skipped.items()
    assert reason.startswith(f"unreadable chunk of {length} bytes at byte {offset} (")
    assert count == 2 * len(clouds_in(first))
    [warning] = [w for w in rec.report.warnings if w.startswith("summary section damaged")]
    assert "CRC mismatch" in warning and f"starting at byte {definitions_end}" in warning
    assert "its 2 schemas and 2 channels stand in" in warning


def test_file_without_summary_or_index_loses_only_its_corrupt_middle_chunk(tmp_path):
    """No summary, no message or chunk index: the middle of three chunks is corrupt; every message of
    the first and the last comes (the first chunk defines the channels), and the lost one is reported
    by byte range and log times, its message count being unknown."""
    path = tmp_path / "bare.mcap"
    data = write_ros1_drive(path, chunk_size=11_000, **NO_INDEX)
    assert summary_start(data) == 0
    chunks = chunk_records(data)
    assert len(chunks) == 3
    offset, length, middle = chunks[1]
    path.write_bytes(overwrite_middle(data, offset, length))
    rec = open_recording(path)
    frames = list(rec.frames())
    check_clouds(rec, frames, clouds_in(chunks[0][2]) + clouds_in(chunks[2][2]))
    [(reason, count)] = rec.report.skipped.items()
    assert reason.startswith(f"unreadable chunk of {length} bytes at byte {offset} (") and count == 1
    [warning] = [w for w in rec.report.warnings if w.startswith(reason)]
    assert "its messages are unknown (no readable message index)" in warning
    assert log_times(middle) in warning


def test_file_cut_in_its_second_chunk_gives_every_message_of_the_first(tmp_path):
    """Cut in the middle of the second of two chunks (summary and footer gone): every cloud of the first
    chunk comes, and the report says where the file ends, inside which chunk."""
    path = tmp_path / "drive.mcap"
    data = write_ros1_drive(path, chunk_size=17_000)
    (_, _, first), (offset, length, _) = chunk_records(data)
    cut = offset + length // 2
    path.write_bytes(data[:cut])
    rec = open_recording(path)
    frames = list(rec.frames())
    check_clouds(rec, frames, clouds_in(first))
    assert not rec.report.skipped and not rec.report.complete
    assert f"ends at byte {cut} inside a CHUNK record of {length - 9} bytes starting at byte {offset}" \
        in rec.report.stopped_at
