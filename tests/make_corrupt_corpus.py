"""A corpus of damaged inputs for the reliability tests: a small ROS2 MCAP drive and a LEF ONNX model,
cut at many offsets and byte-flipped, plus model files that are well formed but off the contract.

Every file is made from a source the script writes (the MCAP) or is given (the model), so the corpus
is generated, never edited by hand. Run as a script to write one to a folder:

    python tests/make_corrupt_corpus.py OUT_DIR [--model M.onnx] [--cuts 40] [--flips 40] [--seed 0]

It writes OUT_DIR/drive.mcap, OUT_DIR/mcap/{cut,flip}_<offset>.mcap and, with --model,
OUT_DIR/onnx/... and prints one line per file.
"""

from __future__ import annotations

import argparse
from collections.abc import Sequence
from dataclasses import dataclass, replace
from pathlib import Path

import numpy as np
import onnx
from lef_runtime.contract import CHECKSUM_KEY, ModelMetadata
from lef_runtime.geometry import quaternion_from_matrix, yaw_pose
from lef_runtime.io.readers import encode_pointcloud2
from mcap.writer import CompressionType
from mcap_ros2.writer import Writer as Ros2Writer

SEP = "\n" + "=" * 80 + "\n"
ROS2_HEADER = "MSG: std_msgs/Header\nbuiltin_interfaces/Time stamp\nstring frame_id\n"
ROS2_TIME = "MSG: builtin_interfaces/Time\nint32 sec\nuint32 nanosec\n"
ROS2_POINTCLOUD2 = SEP.join([
    "std_msgs/Header header\nuint32 height\nuint32 width\nsensor_msgs/PointField[] fields\n"
    "bool is_bigendian\nuint32 point_step\nuint32 row_step\nuint8[] data\nbool is_dense\n",
    ROS2_HEADER, ROS2_TIME,
    "MSG: sensor_msgs/PointField\nuint8 INT8=1\nuint8 UINT8=2\nuint8 INT16=3\nuint8 UINT16=4\n"
    "uint8 INT32=5\nuint8 UINT32=6\nuint8 FLOAT32=7\nuint8 FLOAT64=8\n"
    "string name\nuint32 offset\nuint8 datatype\nuint32 count\n"])
ROS2_TFMESSAGE = SEP.join([
    "geometry_msgs/TransformStamped[] transforms\n",
    "MSG: geometry_msgs/TransformStamped\nstd_msgs/Header header\nstring child_frame_id\n"
    "geometry_msgs/Transform transform\n",
    "MSG: geometry_msgs/Transform\ngeometry_msgs/Vector3 translation\ngeometry_msgs/Quaternion rotation\n",
    "MSG: geometry_msgs/Vector3\nfloat64 x\nfloat64 y\nfloat64 z\n",
    "MSG: geometry_msgs/Quaternion\nfloat64 x 0\nfloat64 y 0\nfloat64 z 0\nfloat64 w 1\n",
    ROS2_HEADER, ROS2_TIME])
T0 = 1_700_000_000.0  # the drive's first stamp, seconds


def drive_cloud(k: int, n: int = 200) -> np.ndarray:
    """(n, 4) float32 vehicle-frame points of frame k, inside the small model's 12.8 m grid."""
    rng = np.random.default_rng(k)
    return np.c_[rng.uniform(-6, 6, (n, 2)), rng.uniform(0, 2, n), rng.uniform(0, 1, n)].astype(np.float32)


def drive_pose(t: float) -> np.ndarray:
    """Vehicle-to-world at t s after T0: 5 m/s forward, turning 0.1 rad/s."""
    return yaw_pose(5.0 * t, 0.0, 0.1 * t)


def _stamp(t: float) -> dict:
    ns = round(t * 1e9)
    return {"sec": ns // 1_000_000_000, "nanosec": ns % 1_000_000_000}


def _tf(t: float, pose: np.ndarray) -> dict:
    x, y, z, w = quaternion_from_matrix(pose[:3, :3])
    return {"transforms": [{"header": {"stamp": _stamp(t), "frame_id": "odom"}, "child_frame_id": "base_link",
                            "transform": {"translation": {"x": pose[0, 3], "y": pose[1, 3], "z": pose[2, 3]},
                                          "rotation": {"x": x, "y": y, "z": z, "w": w}}}]}


def write_drive(path: Path, offsets: Sequence[float] = tuple(0.1 * k for k in range(8)), *,
                poses: bool = True, chunk_size: int = 1024,
                compression: CompressionType = CompressionType.ZSTD) -> int:
    """A ROS2 MCAP: per entry of `offsets` (seconds after T0, in file order, repeats and steps back
    allowed) one /tf odom -> base_link then one /points cloud in base_link stamped T0 + offset.

    Clouds k use `drive_cloud(k)` for the k-th entry. A small chunk_size puts about one message in
    each chunk, so a cut keeps the messages before it; chunks carry their CRC. Returns the number of
    clouds written.
    """
    with open(path, "wb") as f:
        writer = Ros2Writer(f, chunk_size=chunk_size, compression=compression)
        pc2 = writer.register_msgdef("sensor_msgs/msg/PointCloud2", ROS2_POINTCLOUD2)
        tfm = writer.register_msgdef("tf2_msgs/msg/TFMessage", ROS2_TFMESSAGE)
        for k, offset in enumerate(offsets):
            t = T0 + offset
            if poses:
                writer.write_message("/tf", tfm, _tf(t, drive_pose(offset)), log_time=round(t * 1e9))
            writer.write_message("/points", pc2, encode_pointcloud2(drive_cloud(k), "base_link", t),
                                 log_time=round(t * 1e9) + 1000)
        writer.finish()
    return len(offsets)


def cut_offsets(size: int, count: int) -> list[int]:
    """`count` offsets spread evenly over [0, size), plus the edges: empty, inside and right after the
    magic, one byte short, and eight bytes short (inside the closing magic)."""
    spread = np.linspace(0, size, count, endpoint=False).astype(int).tolist()
    edges = [0, 4, 8, 9, size - 8, size - 1]
    return sorted({o for o in spread + edges if 0 <= o < size})


def flip_offsets(size: int, count: int, seed: int = 0) -> list[int]:
    """`count` distinct offsets in [0, size), drawn from `seed`, sorted."""
    rng = np.random.default_rng(seed)
    return sorted(rng.choice(size, size=min(count, size), replace=False).tolist())


def cut(data: bytes, offset: int) -> bytes:
    """The first `offset` bytes."""
    return data[:offset]


def flip(data: bytes, offset: int) -> bytes:
    """`data` with every bit of the byte at `offset` inverted."""
    return data[:offset] + bytes([data[offset] ^ 0xFF]) + data[offset + 1:]


@dataclass(frozen=True)
class Damaged:
    """One damaged copy of a source file."""

    path: Path
    kind: str  # "cut" or "flip"
    offset: int  # bytes kept (cut) or the byte inverted (flip)


def damage(source: Path, out_dir: Path, cuts: int, flips: int, seed: int = 0) -> list[Damaged]:
    """Cut and byte-flipped copies of `source` in out_dir, named <kind>_<offset><suffix>."""
    data = source.read_bytes()
    out_dir.mkdir(parents=True, exist_ok=True)
    made = []
    for kind, offsets, change in (("cut", cut_offsets(len(data), cuts), cut),
                                  ("flip", flip_offsets(len(data), flips, seed), flip)):
        for offset in offsets:
            path = out_dir / f"{kind}_{offset}{source.suffix}"
            path.write_bytes(change(data, offset))
            made.append(Damaged(path, kind, offset))
    return made


def _set_props(proto: onnx.ModelProto, props: dict[str, str]) -> None:
    """Replace the metadata; a deliberate edit drops the file checksum (the copy is simply unsealed)."""
    del proto.metadata_props[:]
    for key, value in props.items():
        if key != CHECKSUM_KEY:
            proto.metadata_props.add(key=key, value=value)


def with_metadata(source: Path, out: Path, changes: dict[str, str]) -> Path:
    """A copy of a model whose metadata_props has the keys of `changes` set to their values."""
    proto = onnx.load(str(source))
    _set_props(proto, {**{p.key: p.value for p in proto.metadata_props}, **changes})
    onnx.save(proto, str(out))
    return out


def with_capacities(source: Path, out: Path, **grid_changes: int) -> Path:
    """A copy whose metadata claims other grid capacities (max_boxes=32...) than the graph was built for."""
    proto = onnx.load(str(source))
    metadata = ModelMetadata.from_props({p.key: p.value for p in proto.metadata_props})
    _set_props(proto, replace(metadata, grid=replace(metadata.grid, **grid_changes)).to_props())
    onnx.save(proto, str(out))
    return out


def with_renamed_input(source: Path, out: Path, old: str, new: str) -> Path:
    """A copy whose graph input `old` is called `new` (every node reading it renamed too)."""
    proto = onnx.load(str(source))
    for node in proto.graph.input:
        if node.name == old:
            node.name = new
    for node in proto.graph.node:
        node.input[:] = [new if name == old else name for name in node.input]
    _set_props(proto, {p.key: p.value for p in proto.metadata_props})
    onnx.save(proto, str(out))
    return out


def not_onnx_files(out_dir: Path) -> list[Path]:
    """Files named .onnx that are not ONNX: empty, text, a PNG header, random bytes, an npz archive."""
    out_dir.mkdir(parents=True, exist_ok=True)
    contents = {"empty": b"", "text": b"this is not a model\n", "png": b"\x89PNG\r\n\x1a\n" + bytes(64),
                "random": np.random.default_rng(0).bytes(4096), "zip": b"PK\x03\x04" + bytes(100)}
    paths = []
    for name, data in contents.items():
        path = out_dir / f"{name}.onnx"
        path.write_bytes(data)
        paths.append(path)
    return paths


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("out_dir", type=Path)
    parser.add_argument("--model", type=Path, default=None, help="a LEF .onnx file to damage too")
    parser.add_argument("--cuts", type=int, default=40)
    parser.add_argument("--flips", type=int, default=40)
    parser.add_argument("--seed", type=int, default=0)
    args = parser.parse_args(argv)
    args.out_dir.mkdir(parents=True, exist_ok=True)
    source = args.out_dir / "drive.mcap"
    write_drive(source)
    made = damage(source, args.out_dir / "mcap", args.cuts, args.flips, args.seed)
    if args.model is not None:
        onnx_dir = args.out_dir / "onnx"
        made += damage(args.model, onnx_dir, args.cuts, args.flips, args.seed)
        for path in not_onnx_files(onnx_dir):
            made.append(Damaged(path, "not-onnx", 0))
    for item in made:
        print(f"{item.kind:8s} {item.offset:10d} {item.path}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
