"""MCAP recordings (ROS2, ROS1, Foxglove protobuf) to vehicle-frame frames with poses.

Reading streams the file record by record (no summary needed), so a file cut while it was being
written yields every message before the cut, and a corrupt chunk is skipped and reported (byte range,
messages lost) while the chunks after it are read. The schemas and channels of the summary section,
where the file has one, are read first, so a lost chunk that held them does not lose the messages of
the others. `McapRecording` reads the file twice: once when opened (topics, /tf, /tf_static and
odometry into a `TransformTree`), once per `frames()` pass (the clouds). Poses are looked up at each
cloud's stamp, interpolated between the transform samples around it: linear in translation, slerp in
rotation.
"""

from __future__ import annotations

import os
import struct
import zlib
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from io import BytesIO
from pathlib import Path
from typing import Any, BinaryIO, NamedTuple

import numpy as np
from mcap.data_stream import ReadDataStream
from mcap.opcode import Opcode
from mcap.reader import FOOTER_SIZE
from mcap.records import Channel, Chunk, Footer, Message, MessageIndex, Schema
from mcap.stream_reader import breakup_chunk
from mcap_protobuf.decoder import DecoderFactory as ProtobufDecoderFactory
from mcap_ros1.decoder import DecoderFactory as Ros1DecoderFactory
from mcap_ros2.decoder import DecoderFactory as Ros2DecoderFactory

from ..errors import (
    LefError,
    PointDataError,
    TopicNotFoundError,
    TruncatedRecordingError,
    UnsupportedRecordingError,
)
from ..geometry import matrix_from_quaternion, quaternion_from_matrix, slerp, transform_points
from .pointcloud2 import decode_pointcloud2, unpack_points
from .recording import ReadReport, RecordedFrame, height_extrinsic

MAGIC = b"\x89MCAP0\r\n"
# Schema name -> what the reader does with its messages.
SCHEMA_KINDS = {
    "sensor_msgs/msg/PointCloud2": "cloud", "sensor_msgs/PointCloud2": "cloud",
    "foxglove.PointCloud": "cloud",
    "tf2_msgs/msg/TFMessage": "tf", "tf2_msgs/TFMessage": "tf", "tf/tfMessage": "tf",
    "foxglove.FrameTransform": "tf", "foxglove.FrameTransforms": "tf",
    "nav_msgs/msg/Odometry": "odometry", "nav_msgs/Odometry": "odometry",
}
FORMATS = {"ros2msg": "ros2-mcap", "ros1msg": "ros1-mcap", "protobuf": "foxglove-mcap"}
STATIC_TOPICS = ("/tf_static", "tf_static")
VEHICLE_FRAME = "base_link"
WORLD_FRAMES = ("world", "map", "odom", "earth")
HOLD_LIMIT = 0.1  # seconds a lookup may lie before the first / after the last sample of a track (held)
# foxglove.PackedElementField.NumericType -> numpy base type.
FOXGLOVE_TYPES = {1: "u1", 2: "i1", 3: "u2", 4: "i2", 5: "u4", 6: "i4", 7: "f4", 8: "f8"}


class Skipped(NamedTuple):
    """Messages that could not be read (a corrupt chunk, an unknown channel); reading goes on after them."""

    reason: str
    count: int = 1  # messages lost (1 where unknown)
    detail: str | None = None  # what was lost, for the report's warning
    requested: int = 0  # of them, messages of the requested topics (known from a chunk's message index)


@dataclass
class LostChunk:
    """A chunk whose records cannot be unpacked: its CRC does not match, its compressed data is corrupt or
    its compression unknown. The message index records that follow it count what it held."""

    offset: int  # where the chunk record starts in the file
    length: int  # bytes of the whole record, opcode and length included
    error: str  # the exception's name
    log_times: tuple[int, int] | None  # its first and last message log time (ns), where its header reads
    messages: dict[int, int] | None = field(default_factory=dict)  # channel id -> messages; None: unknown

    def count_index(self, body: bytes) -> None:
        """Add the entries of one message index record after the chunk; an unreadable one makes the count
        unknown."""
        if self.messages is None:
            return
        try:
            index = MessageIndex.read(ReadDataStream(BytesIO(body)))
        except Exception:  # noqa: BLE001 - the damage reaches the index too
            self.messages = None
            return
        self.messages[index.channel_id] = self.messages.get(index.channel_id, 0) + len(index.records)


def iter_records(path: Path) -> Iterator[Schema | Channel | Message | LostChunk | Skipped]:
    """Schema, Channel and Message records of an MCAP file in file order, chunks unpacked, up to the footer.

    Streams (reads each record once, never seeks). Raises UnsupportedRecordingError (before the first
    record) when the file does not start with the MCAP magic, TruncatedRecordingError where the file
    ends before its footer: every record before the cut has been yielded by then. A chunk that cannot
    be unpacked (corrupt, unknown compression, or its uncompressed CRC does not match where the writer
    stored one) is yielded as a `LostChunk` once the message indexes after it are counted, and reading
    goes on with the next record; a Schema, Channel or Message record that does not parse is `Skipped`.
    """
    with open(path, "rb") as f:
        if f.read(len(MAGIC)) != MAGIC:
            raise UnsupportedRecordingError(str(path), "not an MCAP file (bad magic)")
        end = os.fstat(f.fileno()).st_size
        lost: LostChunk | None = None
        try:
            for offset, opcode, body in _framed(f, path, len(MAGIC), end):
                if lost is not None and opcode == Opcode.MESSAGE_INDEX:
                    lost.count_index(body)
                    continue
                if lost is not None:
                    yield lost
                    lost = None
                if opcode == Opcode.FOOTER:
                    tail = f.read(len(MAGIC))
                    if tail != MAGIC:
                        after = offset + 9 + len(body) + len(tail)
                        raise TruncatedRecordingError(str(path), after, "inside the closing magic")
                    return
                if opcode == Opcode.CHUNK:
                    records = _unpack_chunk(offset, body)
                    if isinstance(records, LostChunk):
                        lost = records
                    else:
                        yield from records
                elif opcode in (Opcode.SCHEMA, Opcode.CHANNEL, Opcode.MESSAGE):
                    yield _parse(opcode, body)
            raise TruncatedRecordingError(str(path), end, "before the footer")
        except TruncatedRecordingError:
            if lost is not None:
                yield lost
            raise


def _framed(f: BinaryIO, path: Path, offset: int, end: int) -> Iterator[tuple[int, int, bytes]]:
    """(offset, opcode, body) of each record from `offset` (where f stands) up to byte `end`.

    Raises TruncatedRecordingError where a record runs past `end`, before reading it.
    """
    while offset < end:
        if end - offset < 9:
            raise TruncatedRecordingError(str(path), end, "before the footer")
        opcode, length = struct.unpack("<BQ", f.read(9))
        if length > end - offset - 9:
            where = f"inside a {_opcode_name(opcode)} record of {length} bytes starting at byte {offset}"
            raise TruncatedRecordingError(str(path), end, where)
        yield offset, opcode, f.read(length)
        offset += 9 + length


def _opcode_name(opcode: int) -> str:
    try:
        return Opcode(opcode).name
    except ValueError:
        return f"opcode {opcode}"


def _unpack_chunk(offset: int, body: bytes) -> list[Schema | Channel | Message] | LostChunk:
    """The records of the chunk record at `offset`, or what is known of it where they do not unpack."""
    try:
        chunk = Chunk.read(ReadDataStream(BytesIO(body)))
    except Exception as error:  # noqa: BLE001 - corrupt bytes fail in struct or mcap
        return LostChunk(offset, 9 + len(body), type(error).__name__, None)
    try:
        return breakup_chunk(chunk, validate_crc=True)  # a flipped byte is caught
    except Exception as error:  # noqa: BLE001 - corrupt bytes fail in struct, zstd, lz4 or mcap
        times = (chunk.message_start_time, chunk.message_end_time)
        return LostChunk(offset, 9 + len(body), type(error).__name__, times)


def _parse(opcode: int, body: bytes) -> Schema | Channel | Message | Skipped:
    """One Schema, Channel or Message record, or `Skipped` where its bytes do not parse."""
    stream = ReadDataStream(BytesIO(body))
    try:
        if opcode == Opcode.SCHEMA:
            return Schema.read(stream)
        if opcode == Opcode.CHANNEL:
            return Channel.read(stream)
        return Message.read(stream, len(body))
    except Exception as error:  # noqa: BLE001 - corrupt bytes fail in struct or mcap; counted
        return Skipped(f"unreadable {Opcode(opcode).name.lower()} record ({type(error).__name__})")


@dataclass
class Definitions:
    """Schemas and channels by id, as a file's summary section repeats them."""

    schemas: dict[int, Schema] = field(default_factory=dict)
    channels: dict[int, Channel] = field(default_factory=dict)
    problem: str | None = None  # why the section is not whole (damaged, out of the file); None where fine


def read_summary(path: Path) -> Definitions:
    """The schemas and channels of the summary section, read before the data, so that a corrupt chunk
    which held a definition loses only its own messages, not those of the chunks after it.

    Empty where the file has no summary section, or no footer (cut short: streaming reports that). Where
    the section fails its CRC or a record in it does not read, what does read is kept and `problem` says
    so; the definitions in intact chunks replace these as the stream meets them.
    """
    with open(path, "rb") as f:
        footer_at = f.seek(0, os.SEEK_END) - FOOTER_SIZE - len(MAGIC)
        if footer_at < len(MAGIC):
            return Definitions()
        f.seek(footer_at)
        tail = f.read()
        if tail[:9] != struct.pack("<BQ", Opcode.FOOTER, FOOTER_SIZE - 9) or tail[-len(MAGIC):] != MAGIC:
            return Definitions()
        footer = Footer.read(ReadDataStream(BytesIO(tail[9:])))
        if footer.summary_start == 0:
            return Definitions()
        if not len(MAGIC) <= footer.summary_start <= footer_at:
            return Definitions(problem=f"summary section not read: the footer places it at byte "
                                       f"{footer.summary_start}, outside the file")
        f.seek(footer.summary_start)
        section = f.read(footer_at - footer.summary_start)
    found, problems = Definitions(), []
    if footer.summary_crc and zlib.crc32(tail[:FOOTER_SIZE - 4], zlib.crc32(section)) != footer.summary_crc:
        problems.append("CRC mismatch")
    try:
        for _, opcode, body in _framed(BytesIO(section), path, footer.summary_start, footer_at):
            record = _parse(opcode, body) if opcode in (Opcode.SCHEMA, Opcode.CHANNEL) else None
            if isinstance(record, Skipped):
                problems.append(record.reason)
            elif isinstance(record, Schema):
                found.schemas[record.id] = record
            elif isinstance(record, Channel):
                found.channels[record.id] = record
    except TruncatedRecordingError as error:
        problems.append(f"it ends {error.where}")
    if problems:
        found.problem = (f"summary section damaged ({'; '.join(problems)}): its {len(found.schemas)} schemas "
                         f"and {len(found.channels)} channels stand in for those of unreadable chunks")
    return found


class Decoders:
    """Message decoders per channel, from the ROS2, ROS1 and protobuf decoder factories."""

    def __init__(self) -> None:
        self._factories = (Ros2DecoderFactory(), Ros1DecoderFactory(), ProtobufDecoderFactory())
        self._by_channel: dict[int, Callable[[bytes], Any]] = {}

    def decode(self, channel: Channel, schema: Schema | None, data: bytes) -> Any:
        """The decoded message; raises LookupError where no factory speaks the channel's encoding."""
        decoder = self._by_channel.get(channel.id)
        if decoder is None:
            decoder = next((d for f in self._factories
                            if (d := f.decoder_for(channel.message_encoding, schema)) is not None), None)
            if decoder is None:
                raise LookupError(f"no decoder for encoding {channel.message_encoding!r}")
            self._by_channel[channel.id] = decoder
        return decoder(data)


def iter_messages(path: Path, topics: set[str] | None, summary: Definitions,
                  ) -> Iterator[tuple[Channel, Schema | None, Message] | Skipped]:
    """(channel, schema, message) of the given topics (all where None) in file order, or `Skipped`.

    Schemas and channels start as the summary's; those the stream meets replace them. Raises as
    `iter_records` does.
    """
    schemas = dict(summary.schemas)
    channels = dict(summary.channels)
    for record in iter_records(path):
        if isinstance(record, Schema):
            schemas[record.id] = record
        elif isinstance(record, Channel):
            channels[record.id] = record
        elif isinstance(record, Message):
            channel = channels.get(record.channel_id)
            if channel is None:
                yield Skipped(f"message on unknown channel {record.channel_id}")
            elif topics is None or channel.topic in topics:
                yield channel, schemas.get(channel.schema_id), record
        elif isinstance(record, LostChunk):
            yield _lost(record, channels, topics)
        else:
            yield record


def _lost(chunk: LostChunk, channels: dict[int, Channel], topics: set[str] | None) -> Skipped:
    """What a lost chunk held: its byte range and log times, and its messages by topic where its message
    indexes tell."""
    reason = f"unreadable chunk of {chunk.length} bytes at byte {chunk.offset} ({chunk.error})"
    times = ("" if chunk.log_times is None
             else f", log times {chunk.log_times[0] * 1e-9:.3f} to {chunk.log_times[1] * 1e-9:.3f} s")
    if not chunk.messages:
        return Skipped(reason, detail=f"its messages are unknown (no readable message index){times}")

    def topic(channel_id: int) -> str:
        return channels[channel_id].topic if channel_id in channels else f"channel {channel_id}"

    lost = sum(chunk.messages.values())
    listed = ", ".join(f"{n} on {topic(i)}" for i, n in chunk.messages.items())
    requested = sum(n for i, n in chunk.messages.items()
                    if i in channels and (topics is None or topic(i) in topics))
    return Skipped(reason, lost, f"{lost} messages lost ({listed}){times}", requested)


def stamp_seconds(stamp: Any) -> float:
    """Seconds of a ROS2 (sec, nanosec), ROS1 (secs, nsecs) or protobuf (seconds, nanos) time stamp."""
    for whole, part in (("sec", "nanosec"), ("secs", "nsecs"), ("seconds", "nanos")):
        if hasattr(stamp, whole):
            return getattr(stamp, whole) + getattr(stamp, part) * 1e-9
    raise TypeError(f"not a time stamp: {type(stamp).__name__}")


def _frame_name(frame_id: str) -> str:
    return frame_id.lstrip("/")


def rigid(translation: Any, rotation: Any) -> np.ndarray:
    """4x4 from objects with x, y, z (translation) and x, y, z, w (unit quaternion; all-zero = identity)."""
    quat = np.array([rotation.x, rotation.y, rotation.z, rotation.w], dtype=np.float64)
    matrix = np.eye(4)
    if np.linalg.norm(quat) > 0:
        matrix[:3, :3] = matrix_from_quaternion(quat)
    matrix[:3, 3] = [translation.x, translation.y, translation.z]
    return matrix


@dataclass(frozen=True)
class TransformSample:
    """One stamped parent_from_child transform (the child frame's pose in its parent)."""

    parent: str
    child: str
    time: float  # seconds
    matrix: np.ndarray  # (4, 4) float64


def transform_samples(kind: str, msg: Any, log_time: float) -> list[TransformSample]:
    """The transforms of a decoded TF message (ROS TFMessage, foxglove FrameTransform(s)) or odometry.

    A zero stamp falls back to the log time; odometry without child_frame_id is taken as base_link.
    """
    def when(stamp: Any) -> float:
        return stamp_seconds(stamp) or log_time

    if kind == "odometry":
        pose = msg.pose.pose
        child = _frame_name(msg.child_frame_id) or VEHICLE_FRAME
        return [TransformSample(_frame_name(msg.header.frame_id), child, when(msg.header.stamp),
                                rigid(pose.position, pose.orientation))]
    out = []
    for tr in (msg.transforms if hasattr(msg, "transforms") else [msg]):
        if hasattr(tr, "transform"):  # geometry_msgs/TransformStamped
            matrix = rigid(tr.transform.translation, tr.transform.rotation)
            out.append(TransformSample(_frame_name(tr.header.frame_id), _frame_name(tr.child_frame_id),
                                       when(tr.header.stamp), matrix))
        else:  # foxglove.FrameTransform
            out.append(TransformSample(_frame_name(tr.parent_frame_id), _frame_name(tr.child_frame_id),
                                       when(tr.timestamp), rigid(tr.translation, tr.rotation)))
    return out


class Track:
    """The samples of one moving parent_from_child transform, looked up at any time inside them."""

    def __init__(self, parent: str, samples: list[TransformSample]) -> None:
        samples = sorted(samples, key=lambda s: s.time)
        self.parent = parent
        self.times = np.array([s.time for s in samples])  # (T,)
        self.translations = np.array([s.matrix[:3, 3] for s in samples])  # (T, 3)
        self.rotations = np.array([quaternion_from_matrix(s.matrix[:3, :3]) for s in samples])  # (T, 4)

    def at(self, t: float) -> np.ndarray | None:
        """4x4 at time t: linear in translation, slerp in rotation between the samples around t.

        Before the first / after the last sample the end sample is held for HOLD_LIMIT seconds; further
        out there is no answer (None).
        """
        times = self.times
        if t <= times[0] or t >= times[-1]:
            end = 0 if t <= times[0] else len(times) - 1
            if abs(t - times[end]) > HOLD_LIMIT:
                return None
            i, a = end, 0.0
        else:
            i = int(np.searchsorted(times, t, side="right"))  # times[i-1] <= t < times[i]
            i, a = i - 1, (t - times[i - 1]) / (times[i] - times[i - 1])
        matrix = np.eye(4)
        if a > 0:
            matrix[:3, :3] = matrix_from_quaternion(slerp(self.rotations[i], self.rotations[i + 1], a))
            matrix[:3, 3] = (1 - a) * self.translations[i] + a * self.translations[i + 1]
        else:
            matrix[:3, :3] = matrix_from_quaternion(self.rotations[i])
            matrix[:3, 3] = self.translations[i]
        return matrix


class TransformTree:
    """Frames linked child -> parent by static transforms (timeless) and moving tracks (stamped).

    A child with a static parent ignores any moving samples for it.
    """

    def __init__(self, static: list[TransformSample], moving: list[TransformSample]) -> None:
        self.static = {s.child: (s.parent, s.matrix) for s in static}  # the latest sample per child wins
        by_child: dict[str, list[TransformSample]] = {}
        for s in moving:
            by_child.setdefault(s.child, []).append(s)
        self.tracks = {child: Track(samples[0].parent, samples) for child, samples in by_child.items()}

    @property
    def frames(self) -> set[str]:
        named = set(self.static) | set(self.tracks)
        return named | {p for p, _ in self.static.values()} | {t.parent for t in self.tracks.values()}

    def static_parent(self, frame: str) -> str | None:
        return self.static[frame][0] if frame in self.static else None

    def static_chain(self, child: str, ancestor: str) -> np.ndarray | None:
        """4x4 ancestor_from_child through static transforms only; None where they do not link them."""
        matrix, frame, seen = np.eye(4), child, {child}
        while frame != ancestor:
            if frame not in self.static:
                return None
            frame, step = self.static[frame]
            if frame in seen:
                return None
            seen.add(frame)
            matrix = step @ matrix
        return matrix

    def root(self, frame: str) -> str:
        """The topmost ancestor of a frame (itself where it has no parent)."""
        seen = {frame}
        while (parent := self._parent(frame)) is not None and parent not in seen:
            frame = parent
            seen.add(frame)
        return frame

    def _parent(self, frame: str) -> str | None:
        if frame in self.static:
            return self.static[frame][0]
        return self.tracks[frame].parent if frame in self.tracks else None

    def world_from(self, frame: str, t: float) -> np.ndarray | None:
        """4x4 root_from_frame at time t, the whole chain up to the root; None where the frame has no
        parent or a moving link has no sample near t."""
        if self._parent(frame) is None:
            return None
        matrix, seen = np.eye(4), {frame}
        while (parent := self._parent(frame)) is not None and parent not in seen:
            step = self.static[frame][1] if frame in self.static else self.tracks[frame].at(t)
            if step is None:
                return None
            matrix = step @ matrix
            frame = parent
            seen.add(frame)
        return matrix


@dataclass(frozen=True)
class Mount:
    """How a cloud frame sits on the vehicle."""

    vehicle_frame: str
    sensor_to_vehicle: np.ndarray  # (4, 4) float64
    source: str  # "given", "tf_static", "sensor_height", "identity"


@dataclass
class TopicInfo:
    schema: str
    encoding: str  # the schema encoding: ros2msg, ros1msg, protobuf
    messages: int = 0


class McapRecording:
    """An MCAP file's clouds as `RecordedFrame`s; see `open_recording` for the arguments."""

    def __init__(self, path: Path, *, points_topic: str | None, pose_topic: str | None,
                 extrinsic: np.ndarray | None, sensor_height: float | None,
                 pose_file: str | Path | None) -> None:
        self.path = path
        self._extrinsic = extrinsic
        self._height = None if sensor_height is None else height_extrinsic(sensor_height)
        self._opened = ReadReport()  # what opening skipped and warned; every frames() report starts from it
        if pose_file is not None:
            self._opened.warnings.append(f"pose_file {pose_file} ignored: MCAP poses come from the recording")
        self._summary = read_summary(path)
        if self._summary.problem is not None:
            self._opened.warnings.append(self._summary.problem)
        topics, samples, damage = self._scan()
        self.topics = topics
        listing = {t: info.schema for t, info in topics.items()}
        clouds = [t for t, info in topics.items() if SCHEMA_KINDS.get(info.schema) == "cloud"]
        where = f" ({'; '.join(damage)})" if damage else ""
        if points_topic is None and not clouds:
            raise TopicNotFoundError(str(path), "point cloud topic" + where, listing)
        if points_topic is not None and points_topic not in clouds:
            raise TopicNotFoundError(str(path), f"point cloud topic {points_topic!r}" + where, listing)
        self.points_topic = points_topic or clouds[0]
        self.format = FORMATS.get(topics[self.points_topic].encoding, "mcap")
        self.pose_topics = self._pose_topics(pose_topic, topics, listing)
        static = [s for t in STATIC_TOPICS for s in samples.get(t, [])]
        moving = self._moving_samples([s for t in self.pose_topics for s in samples.get(t, [])])
        self.tree = TransformTree(static, moving)
        self.report = self._fresh_report()

    def _fresh_report(self) -> ReadReport:
        return ReadReport(skipped=dict(self._opened.skipped), warnings=list(self._opened.warnings))

    def _scan(self) -> tuple[dict[str, TopicInfo], dict[str, list[TransformSample]], list[str]]:
        """Topics with their message counts, the transform samples of every tf / odometry topic, and what
        damage the file showed (a cut, unreadable records), to explain a topic that is not found."""
        topics: dict[str, TopicInfo] = {}
        samples: dict[str, list[TransformSample]] = {}
        decoders = Decoders()
        unreadable: list[str] = []
        damage: list[str] = []
        try:
            for item in iter_messages(self.path, None, self._summary):
                if isinstance(item, Skipped):
                    unreadable.append(item.reason)  # counted again by the frames pass
                    continue
                channel, schema, message = item
                info = topics.setdefault(channel.topic, TopicInfo(schema.name if schema else "",
                                                                  schema.encoding if schema else ""))
                info.messages += 1
                kind = SCHEMA_KINDS.get(info.schema)
                if kind not in ("tf", "odometry"):
                    continue
                try:
                    msg = decoders.decode(channel, schema, message.data)
                    found = transform_samples(kind, msg, message.log_time * 1e-9)
                except Exception as error:  # noqa: BLE001 - decoders fail in many ways; counted, reading goes on
                    reason = f"{channel.topic}: undecodable message ({type(error).__name__})"
                    self._opened.skip(reason, str(error))
                    continue
                samples.setdefault(channel.topic, []).extend(found)
        except TruncatedRecordingError as error:
            damage.append(f"the file is truncated: {error}")
        if unreadable:
            damage.append(f"{len(unreadable)} unreadable records skipped, the first: {unreadable[0]}")
        return topics, samples, damage

    def _pose_topics(self, pose_topic: str | None, topics: dict[str, TopicInfo],
                     listing: dict[str, str]) -> list[str]:
        """The topics whose transforms move the vehicle: the one named, else every tf topic but /tf_static,
        else the first odometry topic."""
        kinds = {t: SCHEMA_KINDS.get(info.schema) for t, info in topics.items()}
        if pose_topic is not None:
            if kinds.get(pose_topic) not in ("tf", "odometry"):
                raise TopicNotFoundError(str(self.path), f"tf or odometry topic {pose_topic!r}", listing)
            return [pose_topic]
        tf = [t for t, k in kinds.items() if k == "tf" and t not in STATIC_TOPICS]
        odometry = [t for t, k in kinds.items() if k == "odometry"]
        return tf or odometry[:1]

    def _moving_samples(self, samples: list[TransformSample]) -> list[TransformSample]:
        """Drop samples that would give a child a second parent (the first parent seen is kept)."""
        parents: dict[str, str] = {}
        kept = []
        for s in samples:
            if parents.setdefault(s.child, s.parent) == s.parent:
                kept.append(s)
            else:
                self._opened.skip(f"transform {s.parent} -> {s.child} (second parent)",
                           f"{s.child} already has parent {parents[s.child]}")
        return kept

    def mount(self, frame_id: str) -> Mount:
        """Vehicle frame and sensor-to-vehicle transform of a cloud frame.

        The vehicle frame is base_link where the transforms name it, else the cloud frame's static
        parent, else the cloud frame itself. Sensor-to-vehicle: the given extrinsic, else the static
        chain vehicle -> cloud frame, else the sensor height, else identity.
        """
        tree = self.tree
        vehicle = VEHICLE_FRAME if VEHICLE_FRAME in tree.frames else tree.static_parent(frame_id) or frame_id
        if self._extrinsic is not None:
            return Mount(vehicle, self._extrinsic, "given")
        chain = tree.static_chain(frame_id, vehicle) if vehicle != frame_id else None
        if chain is not None:
            return Mount(vehicle, chain, "tf_static")
        if self._height is not None:
            return Mount(vehicle, self._height, "sensor_height")
        return Mount(vehicle, np.eye(4), "identity")

    def pose(self, mount: Mount, frame_id: str, t: float) -> np.ndarray | None:
        """4x4 vehicle-to-world at t, or None where the transforms do not reach the vehicle at t."""
        if mount.vehicle_frame != frame_id:
            return self.tree.world_from(mount.vehicle_frame, t)
        sensor_pose = self.tree.world_from(frame_id, t)
        return None if sensor_pose is None else sensor_pose @ np.linalg.inv(mount.sensor_to_vehicle)

    def frames(self) -> Iterator[RecordedFrame]:
        """The clouds of `points_topic` in file order, in the vehicle frame; fills a fresh `self.report`."""
        report = self.report = self._fresh_report()
        mounts: dict[str, Mount] = {}
        decoders = Decoders()
        index, no_pose = -1, 0
        try:
            for item in iter_messages(self.path, {self.points_topic}, self._summary):
                if isinstance(item, Skipped):
                    report.skip(item.reason, item.detail, item.count)
                    index += item.requested  # lost clouds leave a gap
                    continue
                channel, schema, message = item
                index += 1
                try:
                    points, frame_id, stamp = self._decode_cloud(decoders, channel, schema, message)
                except LefError as error:
                    report.skip(f"{channel.topic}: {type(error).__name__}", str(error))
                    continue
                except Exception as error:  # noqa: BLE001 - decoders fail in many ways; counted, reading goes on
                    report.skip(f"{channel.topic}: undecodable message ({type(error).__name__})", str(error))
                    continue
                if frame_id not in mounts:
                    mounts[frame_id] = self._first_mount(report, frame_id, first=not mounts)
                mount = mounts[frame_id]
                if mount.source != "identity":
                    points[:, :3] = transform_points(mount.sensor_to_vehicle, points[:, :3])
                pose = self.pose(mount, frame_id, stamp)
                no_pose += pose is None
                report.frames += 1
                source = f"{self.path.name}:{channel.topic}@{stamp}"
                yield RecordedFrame(index, stamp, points, pose, frame_id, source)
            report.complete = True
        except TruncatedRecordingError as error:
            report.stopped_at = str(error)
        except OSError as error:
            report.stopped_at = f"read error: {error}"
        if no_pose:
            report.warnings.append(f"{no_pose} of {report.frames} frames have no pose "
                                   f"(pose topics: {', '.join(self.pose_topics) or 'none'})")

    def _first_mount(self, report: ReadReport, frame_id: str, first: bool) -> Mount:
        mount = self.mount(frame_id)
        if first:
            report.extrinsic_source = mount.source
        elif mount.source != report.extrinsic_source:
            report.warnings.append(f"frame {frame_id}: sensor-to-vehicle from {mount.source}, "
                                   f"other frames from {report.extrinsic_source}")
        if mount.source in ("given", "tf_static") and self._height is not None:
            report.warnings.append(f"sensor_height ignored for {frame_id}: "
                                   f"the {mount.source} extrinsic is used")
        if mount.vehicle_frame != frame_id and mount.source not in ("given", "tf_static"):
            report.warnings.append(f"no static transform {mount.vehicle_frame} -> {frame_id}: "
                                   f"sensor-to-vehicle from {mount.source}")
        root = self.tree.root(mount.vehicle_frame)
        if root != mount.vehicle_frame and root not in WORLD_FRAMES:
            report.warnings.append(f"poses are relative to {root!r}, not one of {WORLD_FRAMES}")
        return mount

    def _decode_cloud(self, decoders: Decoders, channel: Channel, schema: Schema | None,
                      message: Message) -> tuple[np.ndarray, str, float]:
        """(N, 4) float32 points in the cloud's frame, its frame id and stamp (log time where zero)."""
        msg = decoders.decode(channel, schema, message.data)
        source = f"{channel.topic}@{message.log_time}"
        log_time = message.log_time * 1e-9
        if self.format == "foxglove-mcap":
            fields = {f.name: (f.offset, FOXGLOVE_TYPES.get(f.type, "")) for f in msg.fields}
            stride = msg.point_stride
            if stride <= 0 or len(msg.data) % stride:
                raise PointDataError(source, "data a whole number of point_stride bytes",
                                     f"{len(msg.data)} bytes, stride {stride}")
            if any(not fmt for _, fmt in fields.values()):
                raise PointDataError(source, "field types UINT8..FLOAT64", str([f.type for f in msg.fields]))
            points = unpack_points(msg.data, fields, point_step=stride, width=len(msg.data) // stride,
                                   source=source)
            if msg.HasField("pose"):
                cloud_pose = rigid(msg.pose.position, msg.pose.orientation)
                points[:, :3] = transform_points(cloud_pose, points[:, :3])
            return points, _frame_name(msg.frame_id), stamp_seconds(msg.timestamp) or log_time
        points = decode_pointcloud2(msg, source)
        return points, _frame_name(msg.header.frame_id), stamp_seconds(msg.header.stamp) or log_time

    def describe(self) -> str:
        """Format, topics (schema, messages), the chosen points and pose topics, and the transform frames."""
        lines = [f"{self.path} ({self.format})"]
        for topic, info in self.topics.items():
            role = "points" if topic == self.points_topic else "poses" if topic in self.pose_topics else ""
            mark = f" <- {role}" if role else ""
            lines.append(f"  {topic}: {info.schema or '(no schema)'}, {info.messages} messages{mark}")
        lines.append(f"  transform frames: {', '.join(sorted(self.tree.frames)) or 'none'}")
        return "\n".join(lines)

