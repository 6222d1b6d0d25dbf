"""Outputs: MCAP with Foxglove messages and JSON Lines, written to disk and read back."""

from __future__ import annotations

import json
import math
from types import SimpleNamespace

import numpy as np
import pytest
from lef_runtime.errors import InputError, OutputError
from lef_runtime.geometry import quaternion_from_matrix, yaw_pose
from lef_runtime.io.jsonl import JsonlWriter, frame_record
from lef_runtime.io.mcap_out import (
    GROUND_TRUTH_COLOR,
    McapWriter,
    write_sequence_mcap,
)
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

BOXES = np.array([[10.0, 5.0, 0.8, 4.5, 2.0, 1.6, math.pi / 2],
                  [-8.0, -3.0, 0.9, 0.8, 0.8, 1.8, -0.4]])


def read_mcap(path) -> list[tuple[str, str, int, int, object]]:
    """(topic, schema name, log_time, publish_time, decoded message) of every message, in log order."""
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        return [(channel.topic, schema.name, message.log_time, message.publish_time, decoded)
                for schema, channel, message, decoded in reader.iter_decoded_messages()]


def read_summary(path):
    with open(path, "rb") as f:
        return make_reader(f).get_summary()


def rotation_from_quaternion(x: float, y: float, z: float, w: float) -> np.ndarray:
    return np.array([[1 - 2 * (y * y + z * z), 2 * (x * y - z * w), 2 * (x * z + y * w)],
                     [2 * (x * y + z * w), 1 - 2 * (x * x + z * z), 2 * (y * z - x * w)],
                     [2 * (x * z - y * w), 2 * (y * z + x * w), 1 - 2 * (x * x + y * y)]])


def random_points(n: int, seed: int = 0) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return np.c_[rng.uniform(-40, 40, (n, 2)), rng.uniform(-1, 3, n), rng.uniform(0, 1, n)].astype(np.float32)


def write_three_frames(path) -> list[np.ndarray]:
    clouds = [random_points(100 + 10 * i, seed=i) for i in range(3)]
    with McapWriter(path) as writer:
        for i, cloud in enumerate(clouds):
            t = 1.0 + 0.1 * i
            writer.write_points(cloud, t)
            writer.write_pose(yaw_pose(2.0 * i, 0.5, 0.1 * i), t)
            n = 2 - i  # the last frame has no boxes
            writer.write_boxes(BOXES[:n], np.array([0, 1])[:n], t, scores=np.array([0.87, 0.4])[:n])
    return clouds


def test_mcap_holds_each_topic_with_its_foxglove_schema_and_count(tmp_path):
    """Points, poses and boxes land on their topics as foxglove.PointCloud/FrameTransform/SceneUpdate."""
    write_three_frames(tmp_path / "out.mcap")
    messages = read_mcap(tmp_path / "out.mcap")
    schemas = {topic: name for topic, name, *_ in messages}
    assert schemas == {"/lidar/points": "foxglove.PointCloud", "/tf": "foxglove.FrameTransform",
                       "/lef/detections": "foxglove.SceneUpdate"}
    assert [topic for topic, *_ in messages].count("/lidar/points") == 3
    assert [topic for topic, *_ in messages].count("/tf") == 3
    assert [topic for topic, *_ in messages].count("/lef/detections") == 3


def test_mcap_summary_records_every_message_per_channel(tmp_path):
    """The finished file has a summary whose statistics count 9 messages, 3 on each channel."""
    write_three_frames(tmp_path / "out.mcap")
    summary = read_summary(tmp_path / "out.mcap")
    assert summary is not None and summary.statistics is not None
    assert summary.statistics.message_count == 9
    assert sorted(summary.statistics.channel_message_counts.values()) == [3, 3, 3]


def test_point_cloud_bytes_decode_back_to_the_float32_points(tmp_path):
    """The PointCloud data, read as little-endian float32 with its fields, equals x, y, z, intensity."""
    clouds = write_three_frames(tmp_path / "out.mcap")
    decoded = [m for topic, _, _, _, m in read_mcap(tmp_path / "out.mcap") if topic == "/lidar/points"]
    for cloud, message in zip(clouds, decoded, strict=True):
        assert message.frame_id == "base_link" and message.point_stride == 16
        assert [(f.name, f.offset, f.type) for f in message.fields] == [
            ("x", 0, 7), ("y", 4, 7), ("z", 8, 7), ("intensity", 12, 7)]  # 7 = FLOAT32
        np.testing.assert_array_equal(np.frombuffer(message.data, "<f4").reshape(-1, 4), cloud)
        assert message.pose.orientation.w == 1.0


def test_extra_point_columns_are_dropped_from_the_cloud(tmp_path):
    """A (N, 5) input writes only its first four columns."""
    points = np.c_[random_points(20), np.full(20, 9.0)]
    with McapWriter(tmp_path / "out.mcap") as writer:
        writer.write_points(points, 0.0)
    (_, _, _, _, message), = read_mcap(tmp_path / "out.mcap")
    np.testing.assert_array_equal(np.frombuffer(message.data, "<f4").reshape(-1, 4), points[:, :4])


def test_boxes_decode_to_cubes_with_pose_size_yaw_quaternion_and_score_text(tmp_path):
    """Each box is a cube at x, y, z, size l, w, h, a quaternion about z, and a text 'class score' above."""
    with McapWriter(tmp_path / "out.mcap") as writer:
        writer.write_boxes(BOXES, np.array([0, 1]), 3.0, scores=np.array([0.87, 0.4]), frame_id="velodyne")
    (_, _, _, _, update), = read_mcap(tmp_path / "out.mcap")
    (entity,) = update.entities
    assert entity.frame_id == "velodyne" and entity.id == "lef/detections"
    assert entity.lifetime.ToNanoseconds() == 100_000_000
    for box, cube in zip(BOXES, entity.cubes, strict=True):
        p, q, s = cube.pose.position, cube.pose.orientation, cube.size
        np.testing.assert_allclose([p.x, p.y, p.z], box[:3])
        np.testing.assert_allclose([s.x, s.y, s.z], box[3:6])
        np.testing.assert_allclose([q.x, q.y, q.z, q.w], [0, 0, math.sin(box[6] / 2), math.cos(box[6] / 2)])
    assert [t.text for t in entity.texts] == ["vehicle 0.87", "pedestrian 0.40"]
    assert [t.pose.position.z for t in entity.texts] == pytest.approx([0.8 + 0.8 + 0.5, 0.9 + 0.9 + 0.5])
    assert entity.cubes[0].color.a > entity.cubes[1].color.a  # the surer box is more opaque
    first, second = entity.cubes[0].color, entity.cubes[1].color
    assert (first.r, first.g, first.b) != (second.r, second.g, second.b)  # colour by class


def test_frame_without_boxes_writes_an_update_with_an_empty_entity(tmp_path):
    """An empty frame still writes a SceneUpdate whose one entity has no cubes, clearing the last boxes."""
    with McapWriter(tmp_path / "out.mcap") as writer:
        writer.write_boxes(np.zeros((0, 7)), np.zeros(0, np.int32), 1.0, scores=np.zeros(0))
    (_, name, _, _, update), = read_mcap(tmp_path / "out.mcap")
    assert name == "foxglove.SceneUpdate"
    (entity,) = update.entities
    assert len(entity.cubes) == 0 and len(entity.texts) == 0 and entity.id == "lef/detections"


@pytest.mark.parametrize(("seconds", "ns"), [
    (0.0, 0), (0.3, 300_000_000), (1.1, 1_100_000_000), (2.9999999999, 3_000_000_000),
    (1_700_000_000.25, 1_700_000_000_250_000_000)])
def test_timestamps_become_the_nearest_nanosecond_in_log_time_and_message_stamp(tmp_path, seconds, ns):
    """Float seconds round to the nearest ns (0.3 s is not 299999999 ns) with nanos carried below 1e9."""
    with McapWriter(tmp_path / "out.mcap") as writer:
        writer.write_points(random_points(3), seconds)
        writer.write_pose(np.eye(4), seconds)
        writer.write_boxes(BOXES, np.array([0, 1]), seconds)
    messages = read_mcap(tmp_path / "out.mcap")
    assert len(messages) == 3
    stamps = [m.timestamp for *_, m in messages[:2]] + [messages[2][4].entities[0].timestamp]
    for (_, _, log_time, publish_time, _), stamp in zip(messages, stamps, strict=True):
        assert log_time == publish_time == ns
        assert (stamp.seconds, stamp.nanos) == divmod(ns, 1_000_000_000)


def test_pose_becomes_a_world_to_vehicle_transform_with_its_translation_and_rotation(tmp_path):
    """The FrameTransform links world -> vehicle frame and its quaternion rebuilds the pose's 3x3."""
    pose = yaw_pose(12.0, -4.0, 2.5, z=0.3)
    with McapWriter(tmp_path / "out.mcap", world_frame="map", vehicle_frame="ego") as writer:
        writer.write_pose(pose, 0.5)
    (_, _, _, _, message), = read_mcap(tmp_path / "out.mcap")
    assert (message.parent_frame_id, message.child_frame_id) == ("map", "ego")
    t, q = message.translation, message.rotation
    np.testing.assert_allclose([t.x, t.y, t.z], [12.0, -4.0, 0.3])
    np.testing.assert_allclose([q.x, q.y, q.z, q.w], [0, 0, math.sin(1.25), math.cos(1.25)], atol=1e-12)


def axis_angle(axis: tuple[float, float, float], angle: float) -> np.ndarray:
    """Rodrigues: the 3x3 rotation by `angle` about `axis`."""
    k = np.asarray(axis) / np.linalg.norm(axis)
    cross = np.array([[0, -k[2], k[1]], [k[2], 0, -k[0]], [-k[1], k[0], 0]])
    return np.eye(3) + math.sin(angle) * cross + (1 - math.cos(angle)) * cross @ cross


@pytest.mark.parametrize(("axis", "angle"), [
    ((0.3, -0.5, 0.8), 0.7),  # trace > 0
    ((1.0, 0.2, -0.1), 3.0), ((0.2, 1.0, 0.1), 3.0), ((0.1, -0.2, 1.0), 3.0),  # near half turns, one per axis
    ((1.0, 0.0, 0.0), math.pi), ((0.0, 1.0, 0.0), math.pi), ((0.0, 0.0, 1.0), -math.pi)])
def test_quaternion_rebuilds_any_rotation_including_half_turns(axis, angle):
    """quaternion_from_matrix gives a unit quaternion, w >= 0, that rebuilds the rotation, in every branch."""
    rotation = axis_angle(axis, angle)
    quat = quaternion_from_matrix(rotation)
    assert np.linalg.norm(quat) == pytest.approx(1.0) and quat[3] >= 0
    np.testing.assert_allclose(rotation_from_quaternion(*quat), rotation, atol=1e-12)


def test_exception_inside_the_block_still_leaves_a_finished_readable_file(tmp_path):
    """Leaving the with-block by an exception writes the summary; the message before it is readable."""
    with pytest.raises(RuntimeError), McapWriter(tmp_path / "out.mcap") as writer:
        writer.write_pose(np.eye(4), 1.0)
        raise RuntimeError("crash")
    assert read_summary(tmp_path / "out.mcap").statistics.message_count == 1
    assert len(read_mcap(tmp_path / "out.mcap")) == 1


@pytest.mark.parametrize(("call", "name"), [
    (lambda w: w.write_points(np.zeros((5, 3)), 0.0), "points"),
    (lambda w: w.write_points(np.zeros((5, 4)), -0.1), "timestamp"),
    (lambda w: w.write_points(np.zeros((5, 4)), math.nan), "timestamp"),
    (lambda w: w.write_pose(np.eye(3), 0.0), "pose"),
    (lambda w: w.write_boxes(np.zeros((2, 6)), [0, 0], 0.0), "boxes"),
    (lambda w: w.write_boxes(BOXES, [0], 0.0), "labels"),
    (lambda w: w.write_boxes(BOXES, [0, 3], 0.0), "labels"),
    (lambda w: w.write_boxes(BOXES, [0, 1], 0.0, scores=[0.5]), "scores"),
])
def test_inputs_that_do_not_fit_raise_input_error_naming_them(tmp_path, call, name):
    """Bad shapes, labels, or negative/NaN timestamps raise InputError naming the input."""
    with McapWriter(tmp_path / "out.mcap") as writer, pytest.raises(InputError) as error:
        call(writer)
    assert error.value.name == name


def test_writing_after_close_or_a_second_type_on_a_topic_raises_output_error(tmp_path):
    """A topic keeps one message type, and a closed writer refuses writes, both with OutputError."""
    writer = McapWriter(tmp_path / "out.mcap")
    writer.write_pose(np.eye(4), 0.0)
    with pytest.raises(OutputError, match="/tf"):
        writer.write_points(random_points(3), 0.0, topic="/tf")
    writer.close()
    with pytest.raises(OutputError, match="closed"):
        writer.write_pose(np.eye(4), 0.1)


def hand_built_sequence() -> SimpleNamespace:
    frames = []
    for i in range(3):
        boxes = BOXES[: 2 - i % 2]
        frames.append(SimpleNamespace(
            points=random_points(50 + i, seed=i), pose=yaw_pose(1.5 * i, 0.0, 0.0), timestamp=0.1 * i,
            boxes=boxes, labels=np.array([0, 2], np.int32)[: len(boxes)],
            track_ids=np.array([7, 11])[: len(boxes)], num_points=np.full(len(boxes), 30),
            speed=np.zeros(len(boxes)), size_bucket=np.full(len(boxes), 2)))
    return SimpleNamespace(seed=42, config={"frames": 3}, frames=frames)


def test_write_sequence_mcap_writes_points_poses_and_labelled_ground_truth_per_frame(tmp_path):
    """A 3-frame sequence gives 3 clouds, 3 transforms, 3 ground-truth updates and the counts it reports."""
    sequence = hand_built_sequence()
    counts = write_sequence_mcap(sequence, tmp_path / "sim.mcap")
    assert counts == {"frames": 3, "points": 50 + 51 + 52, "boxes": 2 + 1 + 2, "messages": 9}
    messages = read_mcap(tmp_path / "sim.mcap")
    assert {(topic, name) for topic, name, *_ in messages} == {
        ("/lidar/points", "foxglove.PointCloud"), ("/tf", "foxglove.FrameTransform"),
        ("/ground_truth", "foxglove.SceneUpdate")}
    updates = [m for topic, _, _, _, m in messages if topic == "/ground_truth"]
    assert [t.text for t in updates[0].entities[0].texts] == ["vehicle #7", "cyclist #11"]
    assert [len(u.entities[0].cubes) for u in updates] == [2, 1, 2]
    assert updates[0].entities[0].cubes[0].color.g == pytest.approx(GROUND_TRUTH_COLOR[1])
    tf_times = [log_time for topic, _, log_time, _, _ in messages if topic == "/tf"]
    assert tf_times == [0, 100_000_000, 200_000_000]
    with open(tmp_path / "sim.mcap", "rb") as f:
        (metadata,) = make_reader(f).iter_metadata()
    assert metadata.name == "lef.sequence" and metadata.metadata["seed"] == "42"


def test_jsonl_writes_one_parsable_line_per_record_with_numpy_values_converted(tmp_path):
    """Each write is one line; numpy scalars, arrays, bools and tuples come back as plain JSON values."""
    with JsonlWriter(tmp_path / "out.jsonl") as writer:
        writer.write({"a": np.float32(0.5), "b": np.int64(3), "c": np.arange(3, dtype=np.int16)})
        writer.write({"d": np.bool_(True), "e": (1, 2), np.int32(4): np.zeros((2, 2))})
    lines = (tmp_path / "out.jsonl").read_text().splitlines()
    assert [json.loads(line) for line in lines] == [
        {"a": 0.5, "b": 3, "c": [0, 1, 2]}, {"d": True, "e": [1, 2], "4": [[0.0, 0.0], [0.0, 0.0]]}]


def test_jsonl_writes_nan_and_infinity_as_null(tmp_path):
    """Non-finite floats, plain or numpy, inside arrays or not, are written as JSON null."""
    with JsonlWriter(tmp_path / "out.jsonl") as writer:
        writer.write({"nan": math.nan, "inf": np.float64(np.inf), "arr": np.array([1.0, -np.inf, np.nan])})
    line = (tmp_path / "out.jsonl").read_text()
    assert "NaN" not in line and "Infinity" not in line
    assert json.loads(line) == {"nan": None, "inf": None, "arr": [1.0, None, None]}


def test_jsonl_lines_are_on_disk_before_the_writer_is_closed(tmp_path):
    """A line is flushed when written, so a crash before close loses nothing already written."""
    writer = JsonlWriter(tmp_path / "out.jsonl")
    writer.write({"frame": 0})
    assert (tmp_path / "out.jsonl").read_text() == '{"frame":0}\n'
    writer.close()


def test_jsonl_refuses_values_json_cannot_hold_and_writes_after_close(tmp_path):
    """An object JSON cannot hold raises OutputError naming where it sits; so does a write after close."""
    writer = JsonlWriter(tmp_path / "out.jsonl")
    with pytest.raises(OutputError, match=r"record\.diagnostics\.stage"):
        writer.write({"diagnostics": {"stage": object()}})
    writer.close()
    with pytest.raises(OutputError, match="closed"):
        writer.write({"frame": 1})
    assert (tmp_path / "out.jsonl").read_text() == ""


def test_frame_record_lists_each_detection_with_box_score_label_and_class(tmp_path):
    """frame_record gives frame, timestamp, detections with 7-float boxes and class names, and diagnostics."""
    record = frame_record(4, 0.4, BOXES.astype(np.float32), np.array([0.9, 0.25], np.float32),
                          np.array([0, 2], np.int32), ("vehicle", "pedestrian", "cyclist"),
                          {"points_dropped": np.int64(12), "latency_ms": {"total": np.float32(8.5)}})
    assert record["frame"] == 4 and record["timestamp"] == 0.4
    assert [(d["label"], d["class"]) for d in record["detections"]] == [(0, "vehicle"), (2, "cyclist")]
    assert record["detections"][1]["score"] == pytest.approx(0.25)
    box = record["detections"][0]["box"]
    assert len(box) == 7 and all(type(v) is float for v in box) and box == pytest.approx(BOXES[0], abs=1e-6)
    assert record["diagnostics"] == {"points_dropped": 12, "latency_ms": {"total": 8.5}}
    assert json.loads(json.dumps(record)) == record


def test_frame_record_of_an_empty_frame_has_no_detections():
    """No boxes gives an empty detections list."""
    record = frame_record(0, 0.0, np.zeros((0, 7)), np.zeros(0), np.zeros(0, np.int32), ("vehicle",), {})
    assert record == {"frame": 0, "timestamp": 0.0, "detections": [], "diagnostics": {}}
