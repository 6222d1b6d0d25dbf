"""Point cloud files to vehicle-frame frames: KITTI .bin, nuScenes .pcd.bin, PCD v0.7; one file or a folder.

A folder is read in name order. Its frames are timed by `timestamps.txt` in the folder (KITTI raw
'YYYY-MM-DD HH:MM:SS.fffffffff' in UTC, or plain seconds, one line a frame), else at 10 Hz from the
index. Poses come from a KITTI pose file (one line a frame: 12 numbers, a 3x4 sensor-to-world
matrix; vehicle pose = sensor pose @ inv(sensor-to-vehicle)), named by `pose_file` or the one
`poses*.txt` in the folder. Files carry no frame id: frames say "lidar".
"""

from __future__ import annotations

import re
from collections.abc import Iterator
from datetime import datetime, timezone
from pathlib import Path

import numpy as np

from ..errors import PointDataError, RecordingError, SideFileError, UnsupportedRecordingError
from ..geometry import transform_points
from .pointcloud2 import unpack_points
from .recording import ReadReport, RecordedFrame, height_extrinsic

FRAME_ID = "lidar"
FRAME_PERIOD = 0.1  # seconds between frames where no timestamps.txt is given
# format -> (float32 columns per point, default sensor height in metres above the vehicle origin)
BINARY_FORMATS = {"kitti-bin": (4, 1.73), "nuscenes-pcd-bin": (5, 1.84)}
PCD_TYPES = {("F", 4): "f4", ("F", 8): "f8", ("I", 1): "i1", ("I", 2): "i2", ("I", 4): "i4", ("I", 8): "i8",
             ("U", 1): "u1", ("U", 2): "u2", ("U", 4): "u4", ("U", 8): "u8"}


def file_format(path: Path) -> str | None:
    """"kitti-bin", "nuscenes-pcd-bin" or "pcd" by file name; None for other files."""
    name = path.name.lower()
    if name.endswith(".pcd.bin"):
        return "nuscenes-pcd-bin"
    if name.endswith(".bin"):
        return "kitti-bin"
    return "pcd" if name.endswith(".pcd") else None


def lzf_decompress(data: bytes, size: int) -> bytes:
    """Decode an LZF block (as PCL writes in PCD binary_compressed) to exactly `size` bytes.

    Pure Python, one step per literal run or back reference (a few MB/s). Raises ValueError on a
    corrupt block.
    """
    out = bytearray()
    i = 0
    while i < len(data):
        ctrl = data[i]
        i += 1
        if ctrl < 32:  # a run of ctrl + 1 literal bytes
            out += data[i:i + ctrl + 1]
            i += ctrl + 1
            continue
        length = ctrl >> 5
        if length == 7:
            length += data[i]
            i += 1
        ref = len(out) - ((ctrl & 0x1F) << 8) - data[i] - 1
        i += 1
        length += 2
        if ref < 0:
            raise ValueError(f"LZF back reference before the start at output byte {len(out)}")
        if ref + length <= len(out):
            out += out[ref:ref + length]
        else:  # the reference overlaps what it writes: copy byte by byte
            for k in range(length):
                out.append(out[ref + k])
    if len(out) != size:
        raise ValueError(f"LZF block decodes to {len(out)} bytes, header says {size}")
    return bytes(out)


def read_pcd(path: Path) -> np.ndarray:
    """(N, 4) float32 x, y, z, intensity of a PCD v0.7 file (DATA ascii, binary or binary_compressed).

    Intensity is the field named intensity, reflectivity or i, else 0. Fields with COUNT > 1 are read
    at their first element. Raises PointDataError for a header or body that does not parse,
    PointFieldsError for a file without x, y, z.
    """
    raw = path.read_bytes()
    header: dict[str, list[str]] = {}
    pos = 0
    while "DATA" not in header:
        end = raw.find(b"\n", pos)
        if end < 0:
            raise PointDataError(str(path), "a PCD header ending in a DATA line", "end of file")
        line = raw[pos:end].decode("ascii", "replace").strip()
        pos = end + 1
        if line and not line.startswith("#"):
            key, *values = line.split()
            header[key.upper()] = values
    try:
        names = header["FIELDS"]
        sizes = [int(v) for v in header["SIZE"]]
        types = [t.upper() for t in header["TYPE"]]
        counts = [int(v) for v in header.get("COUNT", ["1"] * len(names))]
        if "POINTS" in header:
            n = int(header["POINTS"][0])
        else:
            n = int(header["WIDTH"][0]) * int(header["HEIGHT"][0])
        kinds = [PCD_TYPES[(t, s)] for t, s in zip(types, sizes, strict=True)]
        counts = counts if len(counts) == len(names) else [1] * len(names)
    except (KeyError, ValueError, IndexError) as error:
        raise PointDataError(str(path), "FIELDS, SIZE, TYPE, COUNT, WIDTH/POINTS lines of one length each",
                             f"{type(error).__name__}: {error}") from error
    data_kind = header["DATA"][0].lower() if header["DATA"] else ""
    body = raw[pos:]
    widths = [s * c for s, c in zip(sizes, counts, strict=True)]
    starts = np.cumsum([0] + widths[:-1]).tolist()
    if data_kind == "binary_compressed":
        body, data_kind = _pcd_uncompress(path, body, widths, n), "binary"
    if data_kind == "binary":
        fields = {name: (start, kind) for name, start, kind in zip(names, starts, kinds, strict=True)}
        return unpack_points(body, fields, point_step=sum(widths), width=n, source=str(path))
    if data_kind == "ascii":
        columns = np.cumsum([0] + counts[:-1]).tolist()
        fields = {name: (8 * column, "f8") for name, column in zip(names, columns, strict=True)}
        try:
            values = np.array(body.split(), dtype=np.float64)
        except ValueError as error:
            raise PointDataError(str(path), "numbers in the ASCII body", str(error)) from error
        if values.size != n * sum(counts):
            raise PointDataError(str(path), f"{n} points x {sum(counts)} values", f"{values.size} values")
        return unpack_points(values.tobytes(), fields, point_step=8 * sum(counts), width=n, source=str(path))
    raise PointDataError(str(path), "DATA ascii, binary or binary_compressed", " ".join(header["DATA"]))


def _pcd_uncompress(path: Path, body: bytes, widths: list[int], n: int) -> bytes:
    """binary_compressed body -> the binary layout: two uint32 sizes, then an LZF block holding each
    field's values one field after another, interleaved here into points."""
    if len(body) < 8:
        raise PointDataError(str(path), "8 bytes of compressed and raw sizes", f"{len(body)} bytes")
    packed, size = (int(v) for v in np.frombuffer(body[:8], dtype="<u4"))
    if size != sum(widths) * n:
        raise PointDataError(str(path), f"{sum(widths) * n} raw bytes for {n} points", f"{size}")
    try:
        plain = lzf_decompress(body[8:8 + packed], size)
    except (ValueError, IndexError) as error:
        raise PointDataError(str(path), "a valid LZF block", str(error)) from error
    starts = np.cumsum([0] + [w * n for w in widths[:-1]]).tolist()
    blocks = [np.frombuffer(plain, np.uint8, count=w * n, offset=s).reshape(n, w)
              for s, w in zip(starts, widths, strict=True)]
    return np.concatenate(blocks, axis=1).tobytes()


def read_binary(path: Path, columns: int) -> np.ndarray:
    """(N, 4) float32 of a raw little-endian float32 file, `columns` values a point (the first four kept)."""
    raw = path.read_bytes()
    if len(raw) % (4 * columns):
        raise PointDataError(str(path), f"a multiple of {4 * columns} bytes ({columns} float32 a point)",
                             f"{len(raw)} bytes")
    return np.frombuffer(raw, dtype="<f4").reshape(-1, columns)[:, :4].astype(np.float32)


_KITTI_TIME = re.compile(r"^(\d{4}-\d{2}-\d{2} \d{2}:\d{2}:\d{2})(?:\.(\d+))?$")


def read_timestamps(path: Path) -> list[float]:
    """Seconds per line of a timestamps file: KITTI raw 'YYYY-MM-DD HH:MM:SS.fffffffff' (UTC) or seconds.

    Fractions keep all their digits (nanoseconds). Blank lines are ignored. Raises SideFileError.
    """
    out = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        line = line.strip()
        if not line:
            continue
        match = _KITTI_TIME.match(line)
        try:
            if match:
                whole = datetime.strptime(match[1], "%Y-%m-%d %H:%M:%S").replace(tzinfo=timezone.utc)
                fraction = int(match[2]) / 10 ** len(match[2]) if match[2] else 0.0
                out.append(whole.timestamp() + fraction)
            else:
                out.append(float(line))
        except ValueError as error:
            raise SideFileError(str(path), number,
                                f"expected a date-time or seconds, got {line!r}") from error
    return out


def read_kitti_poses(path: Path) -> np.ndarray:
    """(T, 4, 4) float64 from a KITTI pose file: one line a frame, 12 numbers (a 3x4 row-major matrix).

    Raises SideFileError naming the first bad line.
    """
    poses = []
    for number, line in enumerate(path.read_text().splitlines(), start=1):
        if not line.strip():
            continue
        try:
            values = [float(v) for v in line.split()]
        except ValueError as error:
            raise SideFileError(str(path), number, f"not a number in {line.strip()[:60]!r}") from error
        if len(values) != 12 or not np.isfinite(values).all():
            raise SideFileError(str(path), number, f"expected 12 finite numbers, got {len(values)}")
        pose = np.eye(4)
        pose[:3] = np.reshape(values, (3, 4))
        poses.append(pose)
    return np.array(poses).reshape(-1, 4, 4)


class FolderRecording:
    """Point cloud files (one file, or a folder of one format) as `RecordedFrame`s; see `open_recording`."""

    def __init__(self, path: Path, *, extrinsic: np.ndarray | None, sensor_height: float | None,
                 pose_file: str | Path | None, ignored_topics: list[str]) -> None:
        self.path = path
        self._opened = ReadReport()
        if ignored_topics:
            self._opened.warnings.append(f"topics {ignored_topics} ignored: {path} is not an MCAP file")
        self.files, self.format = self._list(path)
        folder = path if path.is_dir() else path.parent
        columns_height = BINARY_FORMATS.get(self.format)
        if extrinsic is not None:
            self.extrinsic, self._opened.extrinsic_source = extrinsic, "given"
        elif sensor_height is not None:
            self.extrinsic = height_extrinsic(sensor_height)
            self._opened.extrinsic_source = "sensor_height"
        elif columns_height is not None:
            self.extrinsic = height_extrinsic(columns_height[1])
            self._opened.extrinsic_source = "sensor_height"
            self._opened.warnings.append(f"no extrinsic or sensor_height given: using the {self.format} "
                                         f"default sensor height {columns_height[1]} m")
        else:
            self.extrinsic, self._opened.extrinsic_source = np.eye(4), "identity"
            self._opened.warnings.append("no extrinsic or sensor_height given: points taken as vehicle-frame "
                                         "(sensor height 0)")
        self.timestamps = self._timestamps(folder if path.is_dir() else None)
        self.poses = self._poses(folder if path.is_dir() else None, pose_file)
        self.report = self._fresh_report()

    def _fresh_report(self) -> ReadReport:
        return ReadReport(skipped=dict(self._opened.skipped), warnings=list(self._opened.warnings),
                          extrinsic_source=self._opened.extrinsic_source)

    @staticmethod
    def _list(path: Path) -> tuple[list[Path], str]:
        if path.is_file():
            kind = file_format(path)
            if kind is None:
                raise UnsupportedRecordingError(str(path), "not a .mcap, .bin, .pcd.bin or .pcd file")
            return [path], kind
        by_kind: dict[str, list[Path]] = {}
        for child in sorted(path.iterdir()):
            kind = file_format(child) if child.is_file() else None
            if kind is not None:
                by_kind.setdefault(kind, []).append(child)
        if len(by_kind) != 1:
            found = ", ".join(f"{len(v)} {k}" for k, v in by_kind.items()) or "no point cloud files"
            raise UnsupportedRecordingError(str(path),
                                            f"expected point cloud files of one format, found {found}")
        (kind, files), = by_kind.items()
        return files, kind

    def _timestamps(self, folder: Path | None) -> np.ndarray:
        """(F,) seconds: timestamps.txt where it has one line per file, else 10 Hz from the index."""
        fallback = np.arange(len(self.files)) * FRAME_PERIOD
        stamps_file = folder / "timestamps.txt" if folder else None
        if stamps_file is None or not stamps_file.is_file():
            return fallback
        stamps = read_timestamps(stamps_file)
        if len(stamps) != len(self.files):
            self._opened.warnings.append(f"{stamps_file} has {len(stamps)} lines for {len(self.files)} "
                                         f"files: timestamps at {1 / FRAME_PERIOD:g} Hz from the index")
            return fallback
        return np.array(stamps)

    def _poses(self, folder: Path | None, pose_file: str | Path | None) -> np.ndarray:
        """(F', 4, 4) vehicle-to-world from the pose file (F' = its lines; frames beyond get no pose)."""
        if pose_file is None and folder is not None:
            found = sorted(folder.glob("poses*.txt"))
            if len(found) == 1:
                pose_file = found[0]
                self._opened.warnings.append(f"poses from {pose_file.name}, found in the folder")
        if pose_file is None:
            return np.zeros((0, 4, 4))
        sensor_poses = read_kitti_poses(Path(pose_file))
        if len(sensor_poses) != len(self.files):
            self._opened.warnings.append(f"{pose_file} has {len(sensor_poses)} poses "
                                         f"for {len(self.files)} files")
        return sensor_poses @ np.linalg.inv(self.extrinsic)

    def frames(self) -> Iterator[RecordedFrame]:
        """The files in name order, in the vehicle frame; fills a fresh `self.report`. A file that cannot
        be read is counted in report.skipped (its index is left out)."""
        report = self.report = self._fresh_report()
        columns = BINARY_FORMATS.get(self.format, (0, 0.0))[0]
        for index, file in enumerate(self.files):
            try:
                points = read_pcd(file) if self.format == "pcd" else read_binary(file, columns)
            except (RecordingError, OSError) as error:
                report.skip(f"unreadable file ({type(error).__name__})", str(error))
                continue
            points = points.copy()
            points[:, :3] = transform_points(self.extrinsic, points[:, :3])
            pose = self.poses[index].copy() if index < len(self.poses) else None
            report.frames += 1
            yield RecordedFrame(index, float(self.timestamps[index]), points, pose, FRAME_ID, str(file))
        report.complete = True

    def describe(self) -> str:
        """Format, file count and range, where timestamps and poses come from."""
        first, last = self.files[0].name, self.files[-1].name
        return "\n".join([
            f"{self.path} ({self.format}): {len(self.files)} files, {first} .. {last}",
            f"  timestamps {self.timestamps[0]:.6f} .. {self.timestamps[-1]:.6f} s",
            f"  poses: {len(self.poses)}, sensor-to-vehicle from {self._opened.extrinsic_source}",
        ])
