"""Recording readers: PointCloud2 layouts, real MCAP files (ROS2, ROS1, Foxglove) with TF and odometry,
truncated and corrupt files, point cloud folders, and the real recordings in shared/data/real."""

from __future__ import annotations

import io
import struct
from datetime import datetime, timezone
from pathlib import Path
from types import SimpleNamespace

import numpy as np
import pytest
from foxglove_schemas_protobuf.FrameTransform_pb2 import FrameTransform
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from hypothesis import given, settings
from hypothesis import strategies as st
from lef_runtime.errors import (
    InputError,
    PointDataError,
    PointFieldsError,
    SideFileError,
    TopicNotFoundError,
    UnsupportedRecordingError,
)
from lef_runtime.geometry import transform_points, yaw_pose
from lef_runtime.io.folder_reader import lzf_decompress, read_pcd
from lef_runtime.io.readers import decode_pointcloud2, encode_pointcloud2, open_recording
from mcap.reader import make_reader
from mcap.writer import CompressionType
from mcap.writer import Writer as McapWriter
from mcap_protobuf.writer import Writer as ProtobufWriter
from mcap_ros1._vendor.genpy import Time as Ros1Time
from mcap_ros1._vendor.genpy.dynamic import generate_dynamic
from mcap_ros1.writer import Writer as Ros1Writer
from mcap_ros2.writer import Writer as Ros2Writer

SEP = "\n" + "=" * 80 + "\n"

ROS2_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
ROS2_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
ROS2_POINTFIELD = """MSG: sensor_msgs/PointField
uint8 INT8    = 1
uint8 UINT8   = 2
uint8 INT16   = 3
uint8 UINT16  = 4
uint8 INT32   = 5
uint8 UINT32  = 6
uint8 FLOAT32 = 7
uint8 FLOAT64 = 8
string name
uint32 offset
uint8  datatype
uint32 count
"""
ROS2_POINTCLOUD2 = SEP.join([
    "std_msgs/Header header\nuint32 height\nuint32 width\nsensor_msgs/PointField[] fields\n"
    "bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n",
    ROS2_HEADER, ROS2_TIME, ROS2_POINTFIELD])
ROS2_GEOMETRY = [
    "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n",
    "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
]
ROS2_TFMESSAGE = SEP.join([
    "geometry_msgs/TransformStamped[] transforms\n",
    "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n"
    "geometry_msgs/Transform transform\n",
    "MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
    *ROS2_GEOMETRY, ROS2_HEADER, ROS2_TIME])
ROS2_ODOMETRY = SEP.join([
    "std_msgs/Header header\nstring child_frame_id\ngeometry_msgs/PoseWithCovariance pose\n"
    "geometry_msgs/TwistWithCovariance twist\n",
    "MSG: geometry_msgs/PoseWithCovariance\ngeometry_msgs/Pose pose\nfloat64[36] covariance\n",
    "MSG: geometry_msgs/Pose\ngeometry_msgs/Point position\ngeometry_msgs/Quaternion orientation\n",
    "MSG: geometry_msgs/Point\nfloat64 x\nfloat64 y\nfloat64 z\n",
    "MSG: geometry_msgs/TwistWithCovariance\ngeometry_msgs/Twist twist\nfloat64[36] covariance\n",
    "MSG: geometry_msgs/Twist\ngeometry_msgs/Vector3 linear\ngeometry_msgs/Vector3 angular\n",
    *ROS2_GEOMETRY, ROS2_HEADER, ROS2_TIME])

ROS1_HEADER = "MSG: std_msgs/Header\nuint32 seq\ntime stamp\nstring frame_id\n"
ROS1_POINTCLOUD2 = SEP.join([
    "Header header\nuint32 height\nuint32 width\nPointField[] fields\nbool is_bigendian\nuint32 point_step\n"
    "uint32 row_step\nuint8[] data\nbool is_dense\n",
    ROS1_HEADER,
    "MSG: sensor_msgs/PointField\nuint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\nuint8 INT32=5\n"
    "uint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\n"
    "string name\nuint32 offset\nuint8 datatype\nuint32 count\n"])
ROS1_TFMESSAGE = SEP.join([
    "geometry_msgs/TransformStamped[] transforms\n",
    "MSG: geometry_msgs/TransformStamped\nHeader header\nstring child_frame_id\nTransform transform\n",
    ROS1_HEADER,
    "MSG: geometry_msgs/Transform\nVector3 translation\nQuaternion rotation\n",
    "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n",
    "MSG: geometry_msgs/Quaternion\nfloat64 x\nfloat64 y\nfloat64 z\nfloat64 w\n"])

T0 = 1_700_000_000.0  # recording start, seconds


def vehicle_pose(t: float) -> np.ndarray:
    """The odom -> base_link motion of the test drives: linear in x, y and yaw, so interpolation is exact."""
    dt = t - T0
    return yaw_pose(2.0 * dt, 0.5 * dt, 0.3 * dt)


def mount_matrix() -> np.ndarray:
    """base_link -> lidar of the test vehicle: 1.2 m forward, 1.9 m up, yawed 0.1 rad."""
    return yaw_pose(1.2, 0.0, 0.1, z=1.9)


def sensor_points(seed: int, n: int = 40) -> np.ndarray:
    """(n, 4) float32 points in the sensor frame, one of them NaN."""
    rng = np.random.default_rng(seed)
    points = np.concatenate([rng.uniform(-30, 30, (n, 3)), rng.uniform(0, 1, (n, 1))], axis=1)
    points = points.astype(np.float32)
    points[n // 2, :3] = np.nan
    return points


def ros2_time(t: float) -> dict:
    sec = int(np.floor(t))
    return {"sec": sec, "nanosec": int(round((t - sec) * 1e9))}


def yaw_quaternion(pose: np.ndarray) -> tuple[float, float, float, float]:
    """(x, y, z, w) of the rotation of a pose that turns about z alone, as the test drives do."""
    assert np.allclose(pose[2, :3], [0, 0, 1]), "not a rotation about z"
    half = np.arctan2(pose[1, 0], pose[0, 0]) / 2
    return 0.0, 0.0, float(np.sin(half)), float(np.cos(half))


def ros2_transform(parent: str, child: str, t: float, matrix: np.ndarray) -> dict:
    x, y, z, w = yaw_quaternion(matrix)
    tx, ty, tz = matrix[:3, 3]
    return {"header": {"stamp": ros2_time(t), "frame_id": parent}, "child_frame_id": child,
            "transform": {"translation": {"x": tx, "y": ty, "z": tz},
                          "rotation": {"x": x, "y": y, "z": z, "w": w}}}


def ros2_odometry(t: float, matrix: np.ndarray) -> dict:
    x, y, z, w = yaw_quaternion(matrix)
    tx, ty, tz = matrix[:3, 3]
    zero = {"x": 0.0, "y": 0.0, "z": 0.0}
    return {"header": {"stamp": ros2_time(t), "frame_id": "odom"}, "child_frame_id": "base_link",
            "pose": {"pose": {"position": {"x": tx, "y": ty, "z": tz},
                              "orientation": {"x": x, "y": y, "z": z, "w": w}}, "covariance": [0.0] * 36},
            "twist": {"twist": {"linear": zero, "angular": zero}, "covariance": [0.0] * 36}}


CLOUD_STAMPS = [T0 + 0.037 + 0.1 * k for k in range(8)]  # between the 20 Hz TF samples
TF_STAMPS = [T0 + 0.05 * k for k in range(18)]


def write_ros2_drive(path: Path, *, tf: bool = True, static: bool = True, odometry: bool = False,
                     cloud_frame: str = "lidar", chunk_size: int = 1024 * 1024,
                     compression: CompressionType = CompressionType.ZSTD,
                     **cloud_options) -> list[np.ndarray]:
    """A ROS2 MCAP drive: clouds on /points, optionally /tf (map -> odom static, odom -> base_link moving),
    /tf_static (base_link -> lidar) and /odom. Returns the sensor-frame points of each cloud."""
    clouds = []
    with open(path, "wb") as f:
        writer = Ros2Writer(f, chunk_size=chunk_size, compression=compression)
        pc2 = writer.register_msgdef("sensor_msgs/msg/PointCloud2", ROS2_POINTCLOUD2)
        tfm = writer.register_msgdef("tf2_msgs/msg/TFMessage", ROS2_TFMESSAGE)
        odom = writer.register_msgdef("nav_msgs/msg/Odometry", ROS2_ODOMETRY)
        if static:
            statics = [ros2_transform("base_link", "lidar", T0, mount_matrix()),
                       ros2_transform("map", "odom", T0, yaw_pose(10.0, -5.0, 0.0))]
            writer.write_message("/tf_static", tfm, {"transforms": statics}, log_time=int(T0 * 1e9))
        events = [(t, "tf") for t in TF_STAMPS] + [(t, "cloud") for t in CLOUD_STAMPS]
        for k, (t, kind) in enumerate(sorted(events)):
            log_time = int(t * 1e9) + 1000
            if kind == "tf" and tf:
                message = {"transforms": [ros2_transform("odom", "base_link", t, vehicle_pose(t))]}
                writer.write_message("/tf", tfm, message, log_time=log_time)
            if kind == "tf" and odometry:
                writer.write_message("/odom", odom, ros2_odometry(t, vehicle_pose(t)), log_time=log_time)
            if kind == "cloud":
                points = sensor_points(k)
                clouds.append(points)
                cloud = encode_pointcloud2(points, cloud_frame, t, **cloud_options)
                writer.write_message("/points", pc2, cloud, log_time=log_time)
        writer.finish()
    return clouds


def as_message(value):
    """A nested dict as an object with attributes, as a decoder returns it."""
    if isinstance(value, dict):
        return SimpleNamespace(**{k: as_message(v) for k, v in value.items()})
    if isinstance(value, list):
        return [as_message(v) for v in value]
    return value


# PointCloud2 layouts

def test_encoded_cloud_decodes_to_the_same_points_in_both_byte_orders():
    """encode -> decode_pointcloud2 returns the points exactly, little- and big-endian, NaN kept."""
    points = sensor_points(0)
    for big_endian in (False, True):
        msg = as_message(encode_pointcloud2(points, "lidar", 1.5, big_endian=big_endian))
        np.testing.assert_array_equal(decode_pointcloud2(msg), points)


def test_organised_cloud_with_row_padding_decodes_every_row():
    """An organised H x W cloud with padding at each row end decodes to H * W points in row order."""
    grid = sensor_points(1, 24).reshape(4, 6, 4)
    msg = as_message(encode_pointcloud2(grid, "lidar", 0.0, row_padding=7))
    assert msg.row_step == 6 * 16 + 7
    np.testing.assert_array_equal(decode_pointcloud2(msg), grid.reshape(-1, 4))


ROS_STRUCT = {1: "b", 2: "B", 3: "h", 4: "H", 5: "i", 6: "I", 7: "f", 8: "d"}


@settings(max_examples=40, deadline=None, database=None, derandomize=True)
@given(st.data())
def test_any_field_layout_decodes_like_a_point_by_point_struct_unpack(data):
    """Any datatypes, field order, gaps, byte order and row padding decode to the values packed by struct."""
    intensity = data.draw(st.sampled_from(["intensity", "reflectivity", "i"]))
    names = data.draw(st.permutations(["x", "y", "z", intensity]))
    types = {name: data.draw(st.integers(1, 8)) for name in names}
    offsets, cursor = {}, 0
    for name in names:
        cursor += data.draw(st.integers(0, 3))
        offsets[name] = cursor
        cursor += struct.calcsize(ROS_STRUCT[types[name]])
    point_step = cursor + data.draw(st.integers(0, 5))
    height, width = data.draw(st.integers(1, 3)), data.draw(st.integers(0, 4))
    row_step = width * point_step + data.draw(st.integers(0, 9))
    order = data.draw(st.sampled_from(["<", ">"]))
    values = {name: [] for name in names}
    buffer = bytearray(height * row_step)
    for p in range(height * width):
        for name in names:
            code = ROS_STRUCT[types[name]]
            if code in "fd":
                value = float(np.float32(data.draw(st.floats(-1e4, 1e4, width=32))))
            else:
                bits = 8 * struct.calcsize(code)
                signed = code.islower()
                low, high = (-(2 ** (bits - 1)), 2 ** (bits - 1) - 1) if signed else (0, 2**bits - 1)
                value = data.draw(st.integers(low, high))
            values[name].append(value)
            start = (p // width) * row_step + (p % width) * point_step + offsets[name]
            struct.pack_into(order + code, buffer, start, value)
    msg = SimpleNamespace(height=height, width=width, is_bigendian=order == ">", point_step=point_step,
                          row_step=row_step, data=bytes(buffer),
                          fields=[SimpleNamespace(name=n, offset=offsets[n], datatype=types[n], count=1)
                                  for n in names])
    expected = np.array([values[n] for n in ["x", "y", "z", intensity]], dtype=np.float64).T
    expected = expected.reshape(-1, 4).astype(np.float32)
    np.testing.assert_array_equal(decode_pointcloud2(msg), expected)


def test_cloud_without_xyz_raises_an_error_naming_the_fields_found():
    """A cloud whose fields lack z raises PointFieldsError listing the fields it has."""
    msg = as_message(encode_pointcloud2(sensor_points(2), "lidar", 0.0))
    msg.fields[2].name = "range"
    with pytest.raises(PointFieldsError, match=r"\['x', 'y', 'range', 'intensity'\]"):
        decode_pointcloud2(msg)


def test_cloud_shorter_than_its_layout_raises_point_data_error():
    """A data buffer cut short of height * row_step raises PointDataError saying how many bytes it needs."""
    msg = as_message(encode_pointcloud2(sensor_points(3), "lidar", 0.0))
    msg.data = msg.data[:-1]
    with pytest.raises(PointDataError, match="at least 640 bytes"):
        decode_pointcloud2(msg)


def test_cloud_without_intensity_reads_zero_intensity():
    """A cloud with only x, y, z gets a zero intensity column."""
    msg = as_message(encode_pointcloud2(sensor_points(4), "lidar", 0.0))
    msg.fields = msg.fields[:3]
    out = decode_pointcloud2(msg)
    np.testing.assert_array_equal(out[:, 3], 0)
    np.testing.assert_array_equal(out[:, :3], sensor_points(4)[:, :3])


# MCAP recordings

def test_ros2_drive_reads_vehicle_frame_points_and_interpolated_tf_poses(tmp_path):
    """ROS2 clouds come out in base_link via /tf_static, posed map <- base_link at the cloud stamp (slerp)."""
    path = tmp_path / "drive.mcap"
    clouds = write_ros2_drive(path)
    rec = open_recording(path)
    frames = list(rec.frames())
    assert rec.format == "ros2-mcap"
    assert [f.timestamp for f in frames] == pytest.approx(CLOUD_STAMPS, abs=1e-6)
    map_from_odom = yaw_pose(10.0, -5.0, 0.0)
    for frame, points in zip(frames, clouds, strict=True):
        expected = points.copy()
        expected[:, :3] = transform_points(mount_matrix(), points[:, :3])
        np.testing.assert_allclose(frame.points, expected, atol=1e-5)
        np.testing.assert_allclose(frame.pose, map_from_odom @ vehicle_pose(frame.timestamp), atol=1e-6)
        assert frame.frame_id == "lidar" and frame.source.startswith("drive.mcap:/points@")
    assert np.isnan(frames[0].points).any(axis=1).sum() == 1
    report = rec.report
    assert (report.frames, report.complete, report.stopped_at) == (8, True, None)
    assert report.extrinsic_source == "tf_static"
    assert "/points" in rec.describe() and "sensor_msgs/msg/PointCloud2" in rec.describe()


def test_ros2_big_endian_row_padded_clouds_read_like_plain_ones(tmp_path):
    """Big-endian, row-padded PointCloud2 messages in an MCAP give the same frames as the plain layout."""
    plain, odd = tmp_path / "plain.mcap", tmp_path / "odd.mcap"
    write_ros2_drive(plain)
    write_ros2_drive(odd, big_endian=True, row_padding=5)
    for a, b in zip(open_recording(plain).frames(), open_recording(odd).frames(), strict=True):
        np.testing.assert_array_equal(a.points, b.points)


def test_odometry_poses_the_vehicle_when_there_is_no_tf(tmp_path):
    """With only nav_msgs/Odometry, poses come from /odom at the cloud stamp; base_link clouds stay put."""
    path = tmp_path / "odom.mcap"
    clouds = write_ros2_drive(path, tf=False, static=False, odometry=True, cloud_frame="base_link")
    rec = open_recording(path)
    frames = list(rec.frames())
    assert rec.pose_topics == ["/odom"] and rec.report.extrinsic_source == "identity"
    for frame, points in zip(frames, clouds, strict=True):
        np.testing.assert_array_equal(frame.points, points)
        np.testing.assert_allclose(frame.pose, vehicle_pose(frame.timestamp), atol=1e-6)


def test_recording_without_poses_yields_frames_with_no_pose_and_sensor_height(tmp_path):
    """Clouds without any TF or odometry still come, pose None, lifted by the given sensor height."""
    path = tmp_path / "bare.mcap"
    clouds = write_ros2_drive(path, tf=False, static=False)
    rec = open_recording(path, sensor_height=1.5)
    frames = list(rec.frames())
    assert len(frames) == len(clouds) and all(f.pose is None for f in frames)
    np.testing.assert_allclose(frames[0].points[:, 2], clouds[0][:, 2] + 1.5, atol=1e-5)
    assert rec.report.extrinsic_source == "sensor_height"
    assert any("have no pose" in w for w in rec.report.warnings)


def test_given_extrinsic_wins_over_tf_static_and_is_reported(tmp_path):
    """An extrinsic passed to open_recording replaces the recording's /tf_static mount."""
    path = tmp_path / "drive.mcap"
    clouds = write_ros2_drive(path)
    extrinsic = yaw_pose(0.0, 0.0, 0.0, z=2.0)
    rec = open_recording(path, extrinsic=extrinsic)
    frame = next(iter(rec.frames()))
    np.testing.assert_allclose(frame.points[:, 2], clouds[0][:, 2] + 2.0, atol=1e-5)
    assert rec.report.extrinsic_source == "given"


def test_non_rigid_extrinsic_is_refused(tmp_path):
    """A scaled matrix as extrinsic raises InputError before anything is read."""
    (tmp_path / "000000.bin").write_bytes(np.zeros((4, 4), np.float32).tobytes())
    with pytest.raises(InputError, match="rigid transform"):
        open_recording(tmp_path, extrinsic=np.diag([2.0, 1, 1, 1]))


def test_named_points_topic_is_read_and_an_unknown_one_lists_the_topics(tmp_path):
    """points_topic picks one of two cloud topics; an absent one raises TopicNotFoundError listing them."""
    path = tmp_path / "two.mcap"
    with open(path, "wb") as f:
        writer = Ros2Writer(f)
        pc2 = writer.register_msgdef("sensor_msgs/msg/PointCloud2", ROS2_POINTCLOUD2)
        for k in range(3):
            front = encode_pointcloud2(sensor_points(k), "front", T0 + k)
            writer.write_message("/front", pc2, front, log_time=k)
            rear = encode_pointcloud2(sensor_points(10 + k), "rear", T0 + k)
            writer.write_message("/rear", pc2, rear, log_time=k)
        writer.finish()
    assert next(iter(open_recording(path).frames())).frame_id == "front"
    rear = list(open_recording(path, points_topic="/rear").frames())
    np.testing.assert_array_equal(rear[2].points, sensor_points(12))
    with pytest.raises(TopicNotFoundError, match=r"/front \(sensor_msgs/msg/PointCloud2\)"):
        open_recording(path, points_topic="/lidar")


def test_ros1_big_endian_clouds_with_tf_message_read_with_given_extrinsic(tmp_path):
    """ROS1 MCAP: big-endian sensor_msgs/PointCloud2 and tf/tfMessage give base_link points and poses."""
    cloud_types = generate_dynamic("sensor_msgs/PointCloud2", ROS1_POINTCLOUD2)
    tf_types = generate_dynamic("tf/tfMessage", ROS1_TFMESSAGE)
    path = tmp_path / "ros1.mcap"
    clouds = []
    with open(path, "wb") as f:
        writer = Ros1Writer(f)
        for t in TF_STAMPS:
            x, y, z, w = yaw_quaternion(vehicle_pose(t))
            tx, ty, tz = vehicle_pose(t)[:3, 3]
            transform = tf_types["geometry_msgs/TransformStamped"](
                header=tf_types["std_msgs/Header"](stamp=Ros1Time(int(t), int(round((t % 1) * 1e9))),
                                                   frame_id="/odom"),
                child_frame_id="/base_link",
                transform=tf_types["geometry_msgs/Transform"](
                    translation=tf_types["geometry_msgs/Vector3"](x=tx, y=ty, z=tz),
                    rotation=tf_types["geometry_msgs/Quaternion"](x=x, y=y, z=z, w=w)))
            message = tf_types["tf/tfMessage"](transforms=[transform])
            writer.write_message("/tf", message, log_time=int(t * 1e9))
        for k, t in enumerate(CLOUD_STAMPS):
            clouds.append(sensor_points(k))
            d = encode_pointcloud2(clouds[-1], "velodyne", t, big_endian=True)
            header = cloud_types["std_msgs/Header"](seq=k, stamp=Ros1Time(d["header"]["stamp"]["sec"],
                                                                         d["header"]["stamp"]["nanosec"]),
                                                    frame_id="velodyne")
            fields = [cloud_types["sensor_msgs/PointField"](**field) for field in d["fields"]]
            msg = cloud_types["sensor_msgs/PointCloud2"](
                header=header, fields=fields, **{k: v for k, v in d.items() if k not in ("header", "fields")})
            writer.write_message("/velodyne_points", msg, log_time=int(t * 1e9))
        writer.finish()
    rec = open_recording(path, extrinsic=mount_matrix())
    frames = list(rec.frames())
    assert rec.format == "ros1-mcap" and rec.report.extrinsic_source == "given"
    for frame, points in zip(frames, clouds, strict=True):
        expected = transform_points(mount_matrix(), points[:, :3])
        np.testing.assert_allclose(frame.points[:, :3], expected, atol=1e-5)
        np.testing.assert_allclose(frame.pose, vehicle_pose(frame.timestamp), atol=1e-6)


def test_foxglove_point_cloud_applies_its_own_pose_and_frame_transforms(tmp_path):
    """foxglove.PointCloud (uint16 reflectivity, padded stride, own pose) + FrameTransform -> base_link."""
    path = tmp_path / "foxglove.mcap"
    stride = 16
    fields = [PackedElementField(name=n, offset=4 * i, type=PackedElementField.FLOAT32)
              for i, n in enumerate("xyz")]
    fields.append(PackedElementField(name="reflectivity", offset=12, type=PackedElementField.UINT16))
    clouds = []
    with open(path, "wb") as f:
        writer = ProtobufWriter(f)
        static = FrameTransform(parent_frame_id="base_link", child_frame_id="lidar")
        static.translation.z = 1.9
        static.rotation.w = 1.0
        writer.write_message("/tf_static", static, log_time=int(T0 * 1e9))
        for t in TF_STAMPS:
            message = FrameTransform(parent_frame_id="world", child_frame_id="base_link")
            message.timestamp.FromNanoseconds(int(round(t * 1e9)))
            x, y, z, w = yaw_quaternion(vehicle_pose(t))
            message.translation.x, message.translation.y = vehicle_pose(t)[:2, 3]
            message.rotation.x, message.rotation.y, message.rotation.z, message.rotation.w = x, y, z, w
            writer.write_message("/tf", message, log_time=int(t * 1e9))
        for k, t in enumerate(CLOUD_STAMPS):
            points = sensor_points(k)
            points[:, 3] = np.arange(len(points)) * 100
            clouds.append(points)
            layout = {"names": ["xyz", "r"], "formats": [("<f4", 3), "<u2"], "offsets": [0, 12],
                      "itemsize": stride}
            packed = np.zeros(len(points), dtype=np.dtype(layout))
            packed["xyz"], packed["r"] = points[:, :3], points[:, 3]
            cloud = PointCloud(frame_id="lidar", point_stride=stride, fields=fields, data=packed.tobytes())
            cloud.timestamp.FromNanoseconds(int(round(t * 1e9)))
            cloud.pose.position.x = 0.5
            cloud.pose.orientation.w = 1.0
            writer.write_message("/lidar", cloud, log_time=int(t * 1e9))
        writer.finish()
    rec = open_recording(path)
    frames = list(rec.frames())
    assert rec.format == "foxglove-mcap" and rec.report.extrinsic_source == "tf_static"
    for frame, points in zip(frames, clouds, strict=True):
        np.testing.assert_allclose(frame.points[:, :3], points[:, :3] + [0.5, 0, 1.9], atol=1e-5)
        np.testing.assert_array_equal(frame.points[:, 3], points[:, 3])
        np.testing.assert_allclose(frame.pose, vehicle_pose(frame.timestamp), atol=1e-6)


def test_truncated_file_yields_every_cloud_before_the_cut_and_says_where_it_stopped(tmp_path):
    """Cut at several offsets, a file yields exactly the clouds of its whole chunks, then complete=False."""
    path = tmp_path / "full.mcap"
    clouds = write_ros2_drive(path, chunk_size=1)  # one message a chunk
    raw = path.read_bytes()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    cloud_channel = next(c.id for c in summary.channels.values() if c.topic == "/points")
    cloud_chunk_ends = sorted(ci.chunk_start_offset + ci.chunk_length for ci in summary.chunk_indexes
                              if cloud_channel in ci.message_index_offsets)
    data_end = max(ci.chunk_start_offset + ci.chunk_length for ci in summary.chunk_indexes)
    ends = cloud_chunk_ends
    cuts = [ends[1] - 1, ends[1], ends[4] + 3, data_end + 20, len(raw) - 1]
    for cut in cuts:
        cut_path = tmp_path / f"cut{cut}.mcap"
        cut_path.write_bytes(raw[:cut])
        rec = open_recording(cut_path)
        frames = list(rec.frames())
        expected = sum(end <= cut for end in cloud_chunk_ends)
        assert len(frames) == expected, cut
        for frame, points in zip(frames, clouds, strict=False):
            np.testing.assert_allclose(frame.points[:, :3], transform_points(mount_matrix(), points[:, :3]),
                                       atol=1e-5)
        assert not rec.report.complete and f"ends at byte {cut}" in rec.report.stopped_at
    (tmp_path / "head.mcap").write_bytes(raw[:200])
    with pytest.raises(TopicNotFoundError, match="truncated"):
        open_recording(tmp_path / "head.mcap")


def test_undecodable_cloud_is_counted_and_reading_goes_on(tmp_path):
    """A cloud of garbage bytes and one without x/y/z are skipped with their reasons; the rest come."""
    good = io.BytesIO()
    writer = Ros2Writer(good)
    pc2 = writer.register_msgdef("sensor_msgs/msg/PointCloud2", ROS2_POINTCLOUD2)
    no_xyz = encode_pointcloud2(sensor_points(9), "lidar", T0)
    no_xyz["fields"] = no_xyz["fields"][3:]
    for k, message in enumerate([encode_pointcloud2(sensor_points(0), "lidar", T0), no_xyz,
                                 encode_pointcloud2(sensor_points(2), "lidar", T0 + 2)]):
        writer.write_message("/points", pc2, message, log_time=k)
    writer.finish()
    good.seek(0)
    encoded = [m.data for _, _, m in make_reader(good).iter_messages()]
    path = tmp_path / "corrupt.mcap"
    with open(path, "wb") as f:
        raw = McapWriter(f)
        raw.start(profile="ros2")
        schema = raw.register_schema("sensor_msgs/msg/PointCloud2", "ros2msg", ROS2_POINTCLOUD2.encode())
        channel = raw.register_channel("/points", "cdr", schema)
        for k, data in enumerate([encoded[0], b"\x00\x01\x00\x00\xff\xff", encoded[1], encoded[2]]):
            raw.add_message(channel, log_time=k, data=data, publish_time=k)
        raw.finish()
    rec = open_recording(path)
    frames = list(rec.frames())
    assert [f.index for f in frames] == [0, 3]
    np.testing.assert_array_equal(frames[1].points, sensor_points(2))
    assert rec.report.complete and sum(rec.report.skipped.values()) == 2
    assert any("PointFieldsError" in reason for reason in rec.report.skipped)


def test_file_that_is_not_mcap_is_refused(tmp_path):
    """A .mcap file without the MCAP magic raises UnsupportedRecordingError."""
    path = tmp_path / "fake.mcap"
    path.write_bytes(b"not an mcap file at all")
    with pytest.raises(UnsupportedRecordingError, match="bad magic"):
        open_recording(path)


# Folders and files

def lzf_compress(data: bytes) -> bytes:
    """A small greedy LZF encoder (literal runs and back references), to make binary_compressed PCD files."""
    out, literal, table, i = bytearray(), bytearray(), {}, 0

    def flush() -> None:
        while literal:
            out.append(min(len(literal), 32) - 1)
            out.extend(literal[:32])
            del literal[:32]

    while i < len(data):
        ref = table.get(data[i:i + 3]) if i + 3 <= len(data) else None
        table[data[i:i + 3]] = i
        if ref is not None and i - ref - 1 < 8192:
            length = 3
            while i + length < len(data) and length < 264 and data[ref + length] == data[i + length]:
                length += 1
            flush()
            offset, n = i - ref - 1, length - 2
            out.extend([(min(n, 7) << 5) | (offset >> 8)] + ([n - 7] if n >= 7 else []) + [offset & 0xFF])
            i += length
        else:
            literal.append(data[i])
            i += 1
    flush()
    return bytes(out)


def test_lzf_decoder_inverts_an_encoder_with_overlapping_back_references():
    """lzf_decompress restores data whose encoding uses literal runs and overlapping back references."""
    assert lzf_decompress(b"\x00a\xe0\x00\x00", 10) == b"a" * 10
    data = np.repeat(np.arange(300, dtype=np.float32), 3).tobytes() + bytes(500) + b"tail"
    packed = lzf_compress(data)
    assert len(packed) < len(data) / 2
    assert lzf_decompress(packed, len(data)) == data
    with pytest.raises(ValueError, match="decodes to"):
        lzf_decompress(packed, len(data) + 1)


def pcd_header(fields: str, sizes: str, types: str, n: int, data: str) -> bytes:
    return (f"# .PCD v0.7 - Point Cloud Data file format\nVERSION 0.7\nFIELDS {fields}\nSIZE {sizes}\n"
            f"TYPE {types}\nCOUNT {' '.join('1' * len(fields.split()))}\nWIDTH {n}\nHEIGHT 1\n"
            f"VIEWPOINT 0 0 0 1 0 0 0\nPOINTS {n}\nDATA {data}\n").encode()


def test_pcd_ascii_binary_and_binary_compressed_read_the_same_points(tmp_path):
    """One cloud as PCD ascii, binary (float64 x, uint8 intensity) and binary_compressed reads the same."""
    points = sensor_points(5, 30)
    points[:, 3] = np.arange(30)
    ascii_path, binary_path, packed_path = tmp_path / "a.pcd", tmp_path / "b.pcd", tmp_path / "c.pcd"
    rows = "\n".join(" ".join(repr(float(v)) for v in row) for row in points)
    ascii_path.write_bytes(pcd_header("x y z intensity", "4 4 4 4", "F F F F", 30, "ascii") + rows.encode())
    layout = np.dtype([("intensity", "u1"), ("x", "<f8"), ("y", "<f4"), ("z", "<f4")])
    table = np.zeros(30, dtype=layout)
    for name in layout.names:
        table[name] = points[:, "xyzi".index(name[0])]
    header = pcd_header("intensity x y z", "1 8 4 4", "U F F F", 30, "binary")
    binary_path.write_bytes(header + table.tobytes())
    columns = b"".join(np.ascontiguousarray(table[name]).tobytes() for name in layout.names)
    packed = lzf_compress(columns)
    packed_path.write_bytes(pcd_header("intensity x y z", "1 8 4 4", "U F F F", 30, "binary_compressed")
                            + struct.pack("<II", len(packed), len(columns)) + packed)
    for path in (ascii_path, binary_path, packed_path):
        np.testing.assert_array_equal(read_pcd(path), points, err_msg=path.name)


def test_kitti_folder_reads_timestamps_poses_and_default_sensor_height(tmp_path):
    """KITTI .bin in name order, timestamps.txt with nanoseconds, pose = sensor pose @ inv(extrinsic)."""
    clouds = [sensor_points(k) for k in range(3)]
    for k, points in enumerate(clouds):
        points.tofile(tmp_path / f"{k:06d}.bin")
    (tmp_path / "timestamps.txt").write_text("2011-09-26 13:02:44.317412123\n2011-09-26 13:02:44.420553\n"
                                             "2011-09-26 13:02:44.523680000\n")
    sensor_poses = [yaw_pose(k * 1.0, 0.0, 0.1 * k) for k in range(3)]
    pose_file = tmp_path / "trajectory.txt"
    pose_file.write_text("\n".join(" ".join(f"{v:.17g}" for v in p[:3].ravel()) for p in sensor_poses))
    rec = open_recording(tmp_path, pose_file=pose_file)
    frames = list(rec.frames())
    base = datetime(2011, 9, 26, 13, 2, 44, tzinfo=timezone.utc).timestamp()
    assert rec.format == "kitti-bin" and rec.report.extrinsic_source == "sensor_height"
    expected = [base + 0.317412123, base + 0.420553, base + 0.52368]
    assert [f.timestamp for f in frames] == pytest.approx(expected, abs=1e-6)
    lift = yaw_pose(0, 0, 0, z=1.73)
    for frame, points, sensor_pose in zip(frames, clouds, sensor_poses, strict=True):
        np.testing.assert_allclose(frame.points[:, 2], points[:, 2] + 1.73, atol=1e-5)
        np.testing.assert_allclose(frame.pose, sensor_pose @ np.linalg.inv(lift), atol=1e-9)
    assert any("1.73" in w for w in rec.report.warnings)


def test_folder_without_timestamps_is_timed_at_10_hz_and_skips_a_broken_file(tmp_path):
    """Without timestamps.txt frames are 0.1 s apart; a .bin of the wrong size is counted, not raised."""
    sensor_points(0).tofile(tmp_path / "a.bin")
    (tmp_path / "b.bin").write_bytes(b"\x00" * 18)
    sensor_points(2).tofile(tmp_path / "c.bin")
    rec = open_recording(tmp_path, sensor_height=0.0)
    frames = list(rec.frames())
    assert [(f.index, f.timestamp) for f in frames] == [(0, 0.0), (2, pytest.approx(0.2))]
    assert rec.report.skipped == {"unreadable file (PointDataError)": 1} and rec.report.complete


def test_nuscenes_file_drops_the_ring_column(tmp_path):
    """A .pcd.bin of five float32 columns reads x, y, z, intensity and the nuScenes default 1.84 m height."""
    points = np.concatenate([sensor_points(6), np.full((40, 1), 7.0, np.float32)], axis=1)
    points.tofile(tmp_path / "sweep.pcd.bin")
    frame = next(iter(open_recording(tmp_path / "sweep.pcd.bin").frames()))
    np.testing.assert_allclose(frame.points[:, 3], points[:, 3])
    np.testing.assert_allclose(frame.points[:, 2], points[:, 2] + 1.84, atol=1e-5)


def test_folder_mixing_formats_and_bad_pose_line_are_refused(tmp_path):
    """A folder of .bin and .pcd raises UnsupportedRecordingError; a short pose line raises SideFileError."""
    sensor_points(0).tofile(tmp_path / "a.bin")
    (tmp_path / "b.pcd").write_bytes(pcd_header("x y z", "4 4 4", "F F F", 0, "binary"))
    with pytest.raises(UnsupportedRecordingError, match="1 kitti-bin, 1 pcd"):
        open_recording(tmp_path)
    (tmp_path / "b.pcd").unlink()
    (tmp_path / "poses.txt").write_text("1 0 0 0 0 1 0 0 0 0 1\n")
    with pytest.raises(SideFileError, match="line 1: expected 12 finite numbers, got 11"):
        open_recording(tmp_path)


# Real recordings

def real(folder: Path, name: str) -> Path:
    path = folder / name
    if not path.exists():
        pytest.skip(f"real recording {path} is absent")
    return path


def test_real_kitti_object_frames_have_full_clouds_unit_intensity_and_ground_near_zero(real_data):
    """KITTI velodyne: six frames of 113k-127k points, reflectance in [0, 1], ground near z = 0 at 1.73 m."""
    rec = open_recording(real(real_data, "kitti_object/velodyne"))
    frames = list(rec.frames())
    assert len(frames) == 6 and rec.report.complete
    for frame in frames:
        assert 110_000 < len(frame.points) < 130_000
        assert frame.points[:, 3].min() >= 0 and frame.points[:, 3].max() <= 1
        ring = np.hypot(frame.points[:, 0], frame.points[:, 1])
        counts, edges = np.histogram(frame.points[(ring > 4) & (ring < 15), 2], bins=np.arange(-1, 1, 0.05))
        assert abs(edges[counts.argmax()]) < 0.1  # the ground is the most common height near the car


def test_real_kitti_raw_timestamps_are_about_ten_hz(real_data):
    """kitti_raw_0002: three frames timed by timestamps.txt, ~0.103 s apart, from 2011-09-26 13:02:44.317."""
    frames = list(open_recording(real(real_data, "kitti_raw_0002")).frames())
    start = datetime(2011, 9, 26, 13, 2, 44, 317412, tzinfo=timezone.utc).timestamp()
    assert frames[0].timestamp == pytest.approx(start, abs=1e-6)
    np.testing.assert_allclose(np.diff([f.timestamp for f in frames]), [0.103141, 0.103127], atol=1e-6)


def test_real_nuscenes_keyframe_keeps_0_255_intensity(real_data):
    """nuScenes LIDAR_TOP: 34,688 points, intensity as recorded (up to 255), ring dropped."""
    frame = next(iter(open_recording(real(real_data, "nuscenes_keyframe/LIDAR_TOP.pcd.bin")).frames()))
    assert frame.points.shape == (34_688, 4) and frame.points[:, 3].max() == 255


def test_real_ouster_poses_are_sensor_poses_moved_to_the_vehicle(real_data):
    """Ouster OS1-128: the folder's poses_kitti.txt gives pose = sensor pose @ inv(sensor-to-vehicle)."""
    rec = open_recording(real(real_data, "ouster_os1_128"), sensor_height=1.3)
    frames = list(rec.frames())
    sensor_poses = np.loadtxt(real(real_data, "ouster_os1_128/poses_kitti.txt")).reshape(-1, 3, 4)
    assert len(frames) == 3 and all(1 <= f.points[:, 3].max() <= 255 for f in frames)
    lift = yaw_pose(0, 0, 0, z=1.3)
    for frame, sensor_pose in zip(frames, sensor_poses, strict=True):
        expected = np.vstack([sensor_pose, [0, 0, 0, 1]]) @ np.linalg.inv(lift)
        np.testing.assert_allclose(frame.pose, expected, atol=1e-12)


def test_real_vls128_pcd_has_no_intensity_and_is_taken_as_vehicle_frame(real_data):
    """VLS-128 PCD (binary, x y z only): 208,680 points, zero intensity, identity extrinsic with a warning."""
    rec = open_recording(real(real_data, "velodyne_vls128.pcd"))
    frame = next(iter(rec.frames()))
    assert frame.points.shape == (208_680, 4) and not frame.points[:, 3].any()
    assert rec.report.extrinsic_source == "identity" and rec.report.warnings
