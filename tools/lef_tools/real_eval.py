"""`lef eval-real`: AP on the labelled real frames (KITTI object, a nuScenes keyframe, an Argoverse 2 sweep).

Each dataset's labels are brought into the vehicle frame of docs/design.md §2 (x forward, y left, z up,
origin on the ground; boxes `[x, y, z_centre, length, width, height, heading]`):

- KITTI object (`kitti_object/{velodyne,label_2,calib}`): labels in the rectified camera frame (bottom
  centre, h w l, rotation_y about the camera's y axis); moved to the LiDAR by inv(R0_rect Tr_velo_to_cam),
  heading = -rotation_y - pi/2, then up by the LiDAR's 1.73 m, as the folder reader moves the points.
  The labels cover the front camera only: ground truth and predictions are scored where their centre
  projects into the image (x_cam > 0, 0 <= u < 2 cx: the width taken as twice the principal point).
- nuScenes keyframe (`nuscenes_keyframe`): boxes in the LiDAR frame, moved to the ego frame by
  `lidar2ego`, as the points are. The file says z is the bottom face, but the points inside each box
  match its `num_lidar_pts` only with z as the centre (29 points off over its 69 boxes, against 537 with
  z as the bottom), so z is taken as the centre.
- Argoverse 2 (`argoverse2_*`): points and boxes in the egovehicle frame, whose origin is the centre of
  the rear axle, not the ground: both are moved up by `AV2_ORIGIN_HEIGHT`. (Scored as given, the road
  lay 0.33 m below the z = 0 the model is trained on; the parked cars were missed.)

Classes (the maps below): vehicles are cars, vans, trucks, buses and trailers; pedestrians include
KITTI's Person_sitting; cyclists are KITTI Cyclist, nuScenes bicycle and motorcycle, AV2 BICYCLIST and
MOTORCYCLIST. Everything else (barriers, cones, bollards, signs, DontCare) is left out.
The points inside each box are counted on the frame itself (`geometry.points_in_boxes`), which sets
LEVEL_1 / LEVEL_2 as for the simulated frames.
"""

from __future__ import annotations

import json
import os
from collections.abc import Callable
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
from lef_runtime.contract import Grid
from lef_runtime.detector import Detector
from lef_runtime.errors import InputError
from lef_runtime.geometry import points_in_boxes, transform_boxes, wrap_angle
from lef_runtime.io.readers import open_recording
from lef_sim.evaluation import in_grid
from lef_sim.metrics import evaluate
from lef_sim.progress import Progress, quiet

from .bev import draw_bev, grid_extent
from .phantoms import format_phantoms, frame_phantoms, near_bins, total_phantoms

KITTI_SENSOR_HEIGHT = 1.73  # m, as the folder reader's KITTI default
# m: the AV2 egovehicle origin (the rear axle's centre) above the road, measured on the labelled sweep: the
# mode of the returns' z at 5-20 m range is -0.33 (KITTI and nuScenes, on the ground: 0.01-0.09)
AV2_ORIGIN_HEIGHT = 0.33
KITTI_CLASSES = {"Car": 0, "Van": 0, "Truck": 0, "Pedestrian": 1, "Person_sitting": 1, "Cyclist": 2}
KITTI_OTHERS = ("Misc", "Tram")  # labelled in 3D, of no scored class
NUSCENES_CLASSES = {
    "car": 0,
    "truck": 0,
    "bus": 0,
    "trailer": 0,
    "construction_vehicle": 0,
    "pedestrian": 1,
    "bicycle": 2,
    "motorcycle": 2,
}
AV2_CLASSES = {
    **dict.fromkeys(
        (
            "REGULAR_VEHICLE",
            "LARGE_VEHICLE",
            "BUS",
            "BOX_TRUCK",
            "TRUCK",
            "TRUCK_CAB",
            "VEHICULAR_TRAILER",
            "ARTICULATED_BUS",
            "SCHOOL_BUS",
        ),
        0,
    ),
    "PEDESTRIAN": 1,
    "BICYCLIST": 2,
    "MOTORCYCLIST": 2,
}
LENIENT_IOU = (0.5, 0.25, 0.25)  # vehicle, pedestrian, cyclist: KITTI's lenient thresholds


@dataclass(frozen=True)
class LabelledFrame:
    name: str  # dataset/frame
    points: np.ndarray  # (N, 4) vehicle frame
    boxes: np.ndarray  # (G, 7) vehicle frame
    labels: np.ndarray  # (G,) int64
    in_view: Callable[[np.ndarray], np.ndarray] | None = None  # boxes (K, 7) -> (K,) bool where labelled
    # (O, 7) the labelled objects of no scored class (barriers, cones, bollards, signs, KITTI's Misc and
    # Tram): not scored, but a box on one is near a labelled object, not a phantom
    others: np.ndarray = field(default_factory=lambda: np.zeros((0, 7)))


def _read_points(path: Path, **where) -> np.ndarray:
    frames = list(open_recording(path, **where).frames())
    if len(frames) != 1:
        raise InputError(str(path), "one point cloud", f"{len(frames)}")
    return frames[0].points


def _kitti_calib(path: Path) -> dict[str, np.ndarray]:
    values = {}
    for line in path.read_text().splitlines():
        if ":" in line:
            key, numbers = line.split(":", 1)
            values[key.strip()] = np.array(numbers.split(), dtype=np.float64)
    rect = np.eye(4)
    rect[:3, :3] = values["R0_rect"].reshape(3, 3)
    velo_to_cam = np.eye(4)
    velo_to_cam[:3] = values["Tr_velo_to_cam"].reshape(3, 4)
    return {"P2": values["P2"].reshape(3, 4), "velo_to_rect": rect @ velo_to_cam}


def kitti_frames(folder: Path) -> list[LabelledFrame]:
    """The KITTI object frames with their labels in the vehicle frame (see the module doc)."""
    out = []
    for cloud in sorted((folder / "velodyne").glob("*.bin")):
        calib = _kitti_calib(folder / "calib" / f"{cloud.stem}.txt")
        rect_to_velo = np.linalg.inv(calib["velo_to_rect"])
        boxes, labels, others = [], [], []
        for line in (folder / "label_2" / f"{cloud.stem}.txt").read_text().splitlines():
            f = line.split()
            if f[0] not in KITTI_CLASSES and f[0] not in KITTI_OTHERS:
                continue  # DontCare: an image region, with no box in 3D
            h, w, length = map(float, f[8:11])
            bottom = rect_to_velo @ np.array([*map(float, f[11:14]), 1.0])
            heading = float(wrap_angle(-float(f[14]) - np.pi / 2))
            box = [bottom[0], bottom[1], bottom[2] + h / 2 + KITTI_SENSOR_HEIGHT, length, w, h, heading]
            if f[0] in KITTI_OTHERS:
                others.append(box)
                continue
            boxes.append(box)
            labels.append(KITTI_CLASSES[f[0]])
        points = _read_points(cloud)  # the folder reader moves KITTI points up by 1.73 m
        velo_to_rect, p2 = calib["velo_to_rect"], calib["P2"]

        def in_view(b: np.ndarray, velo_to_rect=velo_to_rect, p2=p2) -> np.ndarray:
            centre = np.c_[b[:, 0], b[:, 1], b[:, 2] - KITTI_SENSOR_HEIGHT, np.ones(len(b))]
            cam = (velo_to_rect @ centre.T).T
            u = (p2 @ cam.T).T
            with np.errstate(divide="ignore", invalid="ignore"):
                col = u[:, 0] / u[:, 2]
            return (cam[:, 2] > 0) & (col >= 0) & (col < 2 * p2[0, 2])

        out.append(
            LabelledFrame(
                f"kitti/{cloud.stem}",
                points,
                np.array(boxes).reshape(-1, 7),
                np.array(labels, dtype=np.int64),
                in_view,
                np.array(others).reshape(-1, 7),
            )
        )
    return out


def nuscenes_frame(folder: Path) -> LabelledFrame:
    meta = json.loads((folder / "annotations.json").read_text())
    lidar_to_ego = np.array(meta["lidar2ego"], dtype=np.float64)
    kept = [b for b in meta["boxes"] if b["category"] in NUSCENES_CLASSES]
    boxes = np.array([b["box"] for b in kept], dtype=np.float64).reshape(-1, 7)
    others = np.array([b["box"] for b in meta["boxes"] if b["category"] not in NUSCENES_CLASSES],
                      dtype=np.float64).reshape(-1, 7)
    points = _read_points(folder / "LIDAR_TOP.pcd.bin", extrinsic=lidar_to_ego)
    return LabelledFrame(
        "nuscenes/keyframe",
        points,
        transform_boxes(lidar_to_ego, boxes),
        np.array([NUSCENES_CLASSES[b["category"]] for b in kept], dtype=np.int64),
        others=transform_boxes(lidar_to_ego, others),
    )


def argoverse_frame(folder: Path) -> LabelledFrame:
    meta = json.loads((folder / "annotations.json").read_text())
    kept = [b for b in meta["boxes"] if b["category"] in AV2_CLASSES]
    cloud = next(folder.glob("*.bin"))
    up = np.eye(4)
    up[2, 3] = AV2_ORIGIN_HEIGHT
    points = _read_points(cloud, extrinsic=up)  # the egovehicle frame, its origin put on the ground
    boxes = np.array([b["box"] for b in kept], dtype=np.float64).reshape(-1, 7)
    boxes[:, 2] += AV2_ORIGIN_HEIGHT
    others = np.array([b["box"] for b in meta["boxes"] if b["category"] not in AV2_CLASSES],
                      dtype=np.float64).reshape(-1, 7)
    others[:, 2] += AV2_ORIGIN_HEIGHT
    return LabelledFrame(
        f"argoverse2/{cloud.stem}",
        points,
        boxes,
        np.array([AV2_CLASSES[b["category"]] for b in kept], dtype=np.int64),
        others=others,
    )


def real_frames(root: str | os.PathLike) -> list[LabelledFrame]:
    """Every labelled real frame found under `root` (the folder of ../shared/data/real)."""
    root = Path(root)
    if not root.is_dir():
        raise InputError(
            "real data", "a folder holding kitti_object, nuscenes_keyframe, argoverse2_*", str(root)
        )
    frames = kitti_frames(root / "kitti_object") if (root / "kitti_object").is_dir() else []
    if (root / "nuscenes_keyframe" / "annotations.json").is_file():
        frames.append(nuscenes_frame(root / "nuscenes_keyframe"))
    frames += [
        argoverse_frame(f) for f in sorted(root.glob("argoverse2_*")) if (f / "annotations.json").is_file()
    ]
    if not frames:
        raise InputError(
            "real data",
            "labelled frames (kitti_object, nuscenes_keyframe, argoverse2_*)",
            f"none under {root}",
        )
    return frames


def _scored(boxes: np.ndarray, frame: LabelledFrame, grid: Grid) -> np.ndarray:
    """(K,) bool: inside the model's grid and, where the frame has one, the labelled view."""
    keep = in_grid(boxes, grid)
    return keep & frame.in_view(boxes) if frame.in_view is not None and len(boxes) else keep


def near_objects(frame: LabelledFrame, grid: Grid) -> tuple[np.ndarray, np.ndarray]:
    """The labelled objects a drawn box may lie near (`phantoms.near_bins`), inside the model's grid and
    the labelled view: the scored ones with their labels, then those of no scored class with label -1."""
    keep = _scored(frame.boxes, frame, grid)
    others = frame.others[_scored(frame.others, frame, grid)]
    return (np.concatenate([frame.boxes[keep], others]),
            np.concatenate([frame.labels[keep], np.full(len(others), -1, dtype=np.int64)]))


def evaluate_real(
    root: str | os.PathLike,
    model: str | os.PathLike | None = None,
    threads: int = 2,
    *,
    png_dir: str | os.PathLike | None = None,
    progress: Progress = quiet,
    change_points: Callable[[np.ndarray], np.ndarray] | None = None,
) -> dict:
    """Run the model on each labelled real frame (a fresh state each: they are single sweeps) and score
    all of them together, and each dataset apart, at Waymo's IoU thresholds and at LENIENT_IOU. Ground
    truth and predictions are limited to the model's grid (and, for KITTI, the camera's view).
    png_dir: a BEV picture of each frame with the ground truth and the predictions. change_points: each
    frame's points (N, 4) as the model gets them, from those read (a probe; None: as read). JSON-ready."""
    detector = Detector(model, threads=threads)
    truth, preds, names, phantoms = [], [], [], []
    for frame in progress(real_frames(root), "real frames", None, "frame"):
        detector.reset()
        points = frame.points if change_points is None else change_points(frame.points)
        found = detector.step(points, None, 0.0)
        gt_keep = _scored(frame.boxes, frame, detector.grid)
        boxes, labels = frame.boxes[gt_keep], frame.labels[gt_keep]
        counts = points_in_boxes(frame.points[:, :3], boxes).sum(axis=0) if len(boxes) else np.zeros(0, int)
        keep = _scored(found.boxes.astype(np.float64), frame, detector.grid)
        truth.append({"boxes": boxes, "labels": labels, "num_points": counts})
        preds.append({"boxes": found.boxes[keep], "labels": found.labels[keep], "scores": found.scores[keep]})
        names.append(frame.name)
        p = preds[-1]
        near_boxes, near_labels = near_objects(frame, detector.grid)
        phantoms.append(frame_phantoms(p["boxes"], p["labels"], near_boxes, near_labels,
                                       detector.grid.class_names))
        if png_dir is not None:
            Path(png_dir).mkdir(parents=True, exist_ok=True)
            draw_bev(
                Path(png_dir) / f"{frame.name.replace('/', '_')}.png",
                frame.points,
                ground_truth=truth[-1],
                detections=preds[-1],
                class_names=detector.grid.class_names,
                extent=grid_extent(detector.grid),
                title=f"{frame.name}: ground truth (green) and detections",
                marked=near_bins(p["boxes"], p["labels"], near_boxes, near_labels) == 2,
            )
    datasets = sorted({n.split("/")[0] for n in names})
    report = {
        "settings": {
            "model": str(model or "bundled"),
            "frames": names,
            "lenient_iou": list(LENIENT_IOU),
            "score_threshold": "the model's",
        },
        "all": _scores(truth, preds),
        "by_dataset": {},
        "phantoms": {"per_frame": dict(zip(names, phantoms, strict=True)), "all": total_phantoms(phantoms)},
    }
    for d in datasets:
        idx = [i for i, n in enumerate(names) if n.startswith(d + "/")]
        report["by_dataset"][d] = _scores([truth[i] for i in idx], [preds[i] for i in idx])
    return report


def _scores(truth: list[dict], preds: list[dict]) -> dict:
    strict = evaluate(truth, preds)["classes"]
    lenient = evaluate(truth, preds, iou_thresholds=LENIENT_IOU)["classes"]
    return {
        name: {
            "objects_level_2": strict[name]["LEVEL_2"]["num_gt"],
            "objects_level_1": strict[name]["LEVEL_1"]["num_gt"],
            "ap_3d_level_1": strict[name]["LEVEL_1"]["ap_3d"],
            "ap_bev_level_2": strict[name]["LEVEL_2"]["ap_bev"],
            "lenient_ap_bev_level_2": lenient[name]["LEVEL_2"]["ap_bev"],
            "lenient_ap_3d_level_2": lenient[name]["LEVEL_2"]["ap_3d"],
        }
        for name in strict
    }


def format_real(report: dict) -> str:
    def pct(v: float | None) -> str:
        return "-" if v is None else f"{100 * v:.1f}"

    t = report["settings"]["lenient_iou"]
    lines = [
        f"AP (%) on {len(report['settings']['frames'])} labelled real frames; strict = Waymo's IoU "
        f"(0.7 / 0.5 / 0.5), lenient = {t[0]} / {t[1]} / {t[2]}",
        f"{'set':<12}{'class':<12}{'objects':>8}{'3D L1':>8}{'BEV L2':>8}"
        f"{'lenient BEV':>13}{'lenient 3D':>12}",
    ]
    for name, scores in [("all", report["all"]), *report["by_dataset"].items()]:
        for cls, s in scores.items():
            lines.append(
                f"{name:<12}{cls:<12}{s['objects_level_2']:>8}{pct(s['ap_3d_level_1']):>8}"
                f"{pct(s['ap_bev_level_2']):>8}{pct(s['lenient_ap_bev_level_2']):>13}"
                f"{pct(s['lenient_ap_3d_level_2']):>12}"
            )
    if "phantoms" in report:
        ph = report["phantoms"]
        lines += ["", *format_phantoms(list(ph["per_frame"].values()), list(ph["per_frame"]), ph["all"])]
    return "\n".join(lines)
