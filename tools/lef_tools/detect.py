"""`lef detect`: a recording in, detections out (MCAP for Foxglove, JSON Lines, BEV pictures).

Every frame the reader yields goes through `Detector.step` and gets a JSON Lines record; a frame
whose step fails (a LefError, such as a pose that is not rigid) gets a record with "error" and no
detections, and the loop goes on. The output MCAP holds, per frame, the vehicle-frame points on
/lef/points, the pose on /lef/pose (when known) and a foxglove.SceneUpdate on /lef/detections, all in
the vehicle frame, so it opens alone in Foxglove or beside the input. `run_detect` says whether the
run was complete: every frame processed, nothing skipped by the reader, the recording read to its end.
"""

from __future__ import annotations

import os
from contextlib import ExitStack
from pathlib import Path

import numpy as np
from lef_runtime.detector import Detections, Detector, Diagnostics
from lef_runtime.errors import InputError, LefError, OutputError
from lef_runtime.io.jsonl import JsonlWriter, frame_record, to_jsonable
from lef_runtime.io.mcap_out import McapWriter
from lef_runtime.io.mcap_reader import McapRecording
from lef_runtime.io.readers import RecordedFrame, Recording, open_recording
from lef_runtime.postprocess import NMS_IOU
from lef_sim.evaluation import format_stats, frame_stats, model_name
from lef_sim.progress import Progress, quiet
from scipy.spatial.transform import Rotation

from .bev import draw_bev, grid_extent

POINTS_TOPIC, POSE_TOPIC, DETECTIONS_TOPIC = "/lef/points", "/lef/pose", "/lef/detections"
FILE_VEHICLE_FRAME = "base_link"  # the vehicle frame named for point cloud files, which carry none
MAX_LISTED_ERRORS = 20  # errors listed in the summary (every one is in the JSON Lines)


def parse_extrinsic(text: str) -> np.ndarray:
    """A 4x4 sensor-to-vehicle transform from "x,y,z,roll,pitch,yaw" (metres, radians; rotation
    Rz(yaw) Ry(pitch) Rx(roll), the ROS convention) or from a file: .npy, or text holding 16 numbers
    (4x4) or 12 (3x4) separated by spaces, commas or newlines. InputError says what is wrong."""
    path = Path(text)
    if path.is_file():
        try:
            if path.suffix == ".npy":
                values = np.load(path, allow_pickle=False)
            else:
                words = path.read_text(encoding="utf-8").replace(",", " ").split()
                values = np.array(words, dtype=np.float64)
        except (OSError, ValueError) as error:
            raise InputError("extrinsic", "a .npy file or a text file of 12 or 16 numbers",
                             f"{path}: {error}") from error
        values = np.asarray(values, dtype=np.float64).reshape(-1)
        if values.size not in (12, 16):
            raise InputError("extrinsic", "12 (3x4) or 16 (4x4) numbers", f"{values.size} in {path}")
        matrix = np.eye(4)
        matrix[: values.size // 4] = values.reshape(-1, 4)
        return matrix
    parts = text.split(",")
    try:
        numbers = [float(part) for part in parts]
    except ValueError:
        numbers = []
    if len(numbers) != 6 or not np.isfinite(numbers).all():
        raise InputError("extrinsic", '"x,y,z,roll,pitch,yaw" (metres, radians) or a path to a 4x4 file',
                         repr(text))
    matrix = np.eye(4)
    matrix[:3, :3] = Rotation.from_euler("xyz", numbers[3:]).as_matrix()
    matrix[:3, 3] = numbers[:3]
    return matrix


def output_frames(recording: Recording, frame_id: str) -> tuple[str, str]:
    """(vehicle frame, world frame) the output names for a cloud of `frame_id`: the recording's own
    where it is an MCAP file (so the output lines up beside it), else base_link and world."""
    if not isinstance(recording, McapRecording):
        return FILE_VEHICLE_FRAME, "world"
    vehicle = recording.mount(frame_id).vehicle_frame
    root = recording.tree.root(vehicle)
    return vehicle, root if root != vehicle else "world"


def expected_frames(recording: Recording) -> int | None:
    """How many clouds the recording holds, where it says (for the progress bar)."""
    if isinstance(recording, McapRecording):
        return recording.topics[recording.points_topic].messages
    files = getattr(recording, "files", None)
    return len(files) if files is not None else None


def error_record(frame: RecordedFrame, message: str) -> dict:
    """The JSON Lines record of a frame that could not be processed."""
    return to_jsonable({"frame": frame.index, "timestamp": frame.timestamp, "source": frame.source,
                        "pose": frame.pose is not None, "error": message, "detections": []})


def _check_paths(input_path: Path, output: Path, jsonl: Path | None, png_dir: Path | None) -> None:
    for path in (output, jsonl):
        if path is None:
            continue
        if path.resolve() == input_path.resolve():
            raise OutputError(str(path), "is the input recording; choose another output path")
        if not path.parent.is_dir():
            raise OutputError(str(path), f"folder {path.parent} does not exist")
    if png_dir is not None:
        try:
            png_dir.mkdir(parents=True, exist_ok=True)
        except OSError as error:
            reason = f"cannot create the folder ({error.strerror or error})"
            raise OutputError(str(png_dir), reason) from error


def run_detect(input_path: str | os.PathLike, output: str | os.PathLike, *,
               jsonl: str | os.PathLike | None = None, png_dir: str | os.PathLike | None = None,
               points_topic: str | None = None, pose_topic: str | None = None,
               extrinsic: str | np.ndarray | None = None, sensor_height: float | None = None,
               pose_file: str | os.PathLike | None = None, score_threshold: float | None = None,
               nms_iou: float | None = NMS_IOU, model: str | os.PathLike | None = None,
               threads: int = 2, spin: bool = False, ego_box_zone: tuple[float, ...] | None = None,
               ego_point_crop: tuple[float, ...] | None = None, progress: Progress = quiet) -> dict:
    """Detect in every frame of a recording (anything `open_recording` reads) and write the outputs.

    extrinsic: a 4x4 sensor-to-vehicle matrix, or the text `parse_extrinsic` reads. Returns the summary,
    JSON-ready: frames read and with errors, the reader's report (skipped by reason, complete or where
    it stopped, warnings), format, extrinsic source, frame statistics (latency p50/p90 ...), and
    "complete" with the "problems" that make a run incomplete. ego_box_zone and ego_point_crop replace
    the model's ego zones (`Detector`).
    """
    input_path, output = Path(input_path), Path(output)
    jsonl_path = None if jsonl is None else Path(jsonl)
    pictures = None if png_dir is None else Path(png_dir)
    given = parse_extrinsic(extrinsic) if isinstance(extrinsic, str) else extrinsic
    detector = Detector(model, threads=threads, spin=spin, score_threshold=score_threshold, nms_iou=nms_iou,
                        ego_box_zone=ego_box_zone, ego_point_crop=ego_point_crop)
    recording = open_recording(input_path, points_topic=points_topic, pose_topic=pose_topic,
                               extrinsic=given, sensor_height=sensor_height, pose_file=pose_file)
    _check_paths(input_path, output, jsonl_path, pictures)
    extent = grid_extent(detector.grid)
    diagnostics: list[Diagnostics] = []
    counts: list[int] = []
    errors: list[dict] = []
    frames_read = no_pose = pictures_written = 0
    vehicles: dict[str, str] = {}  # cloud frame -> vehicle frame
    with ExitStack() as stack:
        lines = stack.enter_context(JsonlWriter(jsonl_path)) if jsonl_path else None
        writer: McapWriter | None = None
        for frame in progress(recording.frames(), "detect", expected_frames(recording), "frame"):
            frames_read += 1
            no_pose += frame.pose is None
            if frame.frame_id not in vehicles:
                vehicles[frame.frame_id], world = output_frames(recording, frame.frame_id)
                if writer is None:  # the first frame names the frames of the poses
                    writer = stack.enter_context(McapWriter(output, world_frame=world,
                                                            vehicle_frame=vehicles[frame.frame_id]))
                    writer.write_metadata("lef.detect", {"input": input_path, "model": model_name(detector),
                                                         "format": recording.format})
            detections: Detections | None = None
            problem = None
            try:
                detections = detector.step(frame.points, frame.pose, frame.timestamp)
            except LefError as error:
                problem = str(error)
            try:
                _write_frame(writer, frame, detections, vehicles[frame.frame_id])
            except OutputError:
                raise
            except LefError as error:
                problem = problem or f"cannot write this frame: {error}"
            if problem is not None or detections is None:
                errors.append({"frame": frame.index, "source": frame.source, "error": problem})
                record = error_record(frame, problem or "")
            else:
                diagnostics.append(detections.diagnostics)
                counts.append(len(detections.boxes))
                record = frame_record(frame.index, frame.timestamp, detections.boxes, detections.scores,
                                      detections.labels, detections.class_names,
                                      detections.diagnostics.to_dict())
                record.update(source=frame.source, pose=frame.pose is not None)
            if lines is not None:
                lines.write(record)
            if pictures is not None:
                _draw(pictures / f"{frame.index:06d}.png", frame, detections, extent)
                pictures_written += 1
        if writer is None:  # no frames at all: still leave a valid (empty) output
            stack.enter_context(McapWriter(output))
    report = recording.report
    problems = []
    if errors:
        problems.append(f"{len(errors)} of {frames_read} frames could not be processed")
    if report.skipped:
        problems.append(f"{sum(report.skipped.values())} messages or files were skipped by the reader")
    if not report.complete:
        problems.append(f"the recording was not read to its end ({report.stopped_at or 'stopped early'})")
    stats = frame_stats(diagnostics, counts)
    stats.pop("frames")
    return {
        "input": str(input_path), "format": recording.format, "model": model_name(detector),
        "outputs": {"mcap": str(output), "jsonl": None if jsonl_path is None else str(jsonl_path),
                    "png_dir": None if pictures is None else str(pictures), "pictures": pictures_written},
        "frames_read": frames_read, "frames_processed": len(diagnostics), "frames_with_errors": len(errors),
        "frames_without_pose": no_pose, "errors": errors[:MAX_LISTED_ERRORS],
        "reader": {"frames": report.frames, "skipped": dict(report.skipped), "complete": report.complete,
                   "stopped_at": report.stopped_at, "warnings": list(report.warnings)},
        "extrinsic_source": report.extrinsic_source,
        **stats,
        "complete": not problems, "problems": problems,
    }


def _write_frame(writer: McapWriter, frame: RecordedFrame, detections: Detections | None,
                 vehicle: str) -> None:
    """Points, pose (when known) and one SceneUpdate (empty when the frame failed) of a frame."""
    writer.write_points(frame.points, frame.timestamp, topic=POINTS_TOPIC, frame_id=vehicle)
    if frame.pose is not None:
        writer.write_pose(frame.pose, frame.timestamp, topic=POSE_TOPIC)
    if detections is None:
        writer.write_boxes(np.zeros((0, 7)), np.zeros(0, dtype=np.int32), frame.timestamp,
                           scores=np.zeros(0), topic=DETECTIONS_TOPIC, frame_id=vehicle)
    else:
        writer.write_boxes(detections.boxes, detections.labels, frame.timestamp, scores=detections.scores,
                           class_names=detections.class_names, topic=DETECTIONS_TOPIC, frame_id=vehicle)


def _draw(path: Path, frame: RecordedFrame, detections: Detections | None, extent: float) -> None:
    shown = None if detections is None else {"boxes": detections.boxes, "labels": detections.labels,
                                             "scores": detections.scores}
    draw_bev(path, frame.points, detections=shown,
             class_names=() if detections is None else detections.class_names, extent=extent,
             title=f"{frame.source}" + ("" if detections is not None else " (failed)"))


def format_summary(summary: dict) -> str:
    """The human-readable report of `run_detect`'s summary."""
    reader = summary["reader"]
    skipped = ", ".join(f"{reason}: {n}" for reason, n in reader["skipped"].items()) or "none"
    state = "read to its end" if reader["complete"] else f"stopped early: {reader['stopped_at']}"
    outputs = summary["outputs"]
    wrote = [outputs["mcap"]] + ([outputs["jsonl"]] if outputs["jsonl"] else [])
    if outputs["png_dir"]:
        wrote.append(f"{outputs['pictures']} pictures in {outputs['png_dir']}")
    lines = [
        f"lef detect: {summary['input']} ({summary['format']}), model {summary['model']}",
        f"{'frames read':<24}{summary['frames_read']} ({summary['frames_with_errors']} with errors, "
        f"{summary['frames_without_pose']} without pose)",
        f"{'recording':<24}{state}",
        f"{'skipped by the reader':<24}{skipped}",
        f"{'extrinsic':<24}{summary['extrinsic_source']}",
    ]
    lines += [f"{'warning':<24}{w}" for w in reader["warnings"]]
    lines += [f"{'error':<24}frame {e['frame']}: {e['error']}" for e in summary["errors"]]
    lines += ["", format_stats(summary), "", "wrote " + ", ".join(wrote)]
    return "\n".join(lines)
