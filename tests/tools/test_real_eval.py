"""`lef eval-real`: the labelled real frames' boxes land on their points in the vehicle frame, and the
evaluation scores every frame, each dataset apart and all together, with a picture of each."""

from __future__ import annotations

import json

import numpy as np
import pytest
from lef_runtime.geometry import points_in_boxes
from lef_tools.real_eval import (
    NUSCENES_CLASSES,
    argoverse_frame,
    evaluate_real,
    format_real,
    kitti_frames,
    nuscenes_frame,
    real_frames,
)


def _folder(real_data, pattern: str):
    found = sorted(real_data.glob(pattern))
    if not found:
        pytest.skip(f"no {pattern} in {real_data}")
    return found[0]


def test_argoverse_boxes_hold_exactly_the_points_the_annotation_counts(real_data):
    folder = _folder(real_data, "argoverse2_*")
    frame = argoverse_frame(folder)
    given = [
        b["num_points"]
        for b in json.loads((folder / "annotations.json").read_text())["boxes"]
        if b["category"] in ("REGULAR_VEHICLE", "LARGE_VEHICLE", "BUS", "BOX_TRUCK", "TRUCK", "PEDESTRIAN")
    ]
    counted = points_in_boxes(frame.points[:, :3], frame.boxes).sum(axis=0)
    assert len(frame.boxes) == len(given) == 41
    assert np.mean(np.abs(counted - np.array(given)) <= 1) > 0.95


def test_every_real_frames_road_lies_at_z_zero_as_in_the_vehicle_frame_the_model_is_trained_in(real_data):
    """docs/design.md §2: the origin is on the ground. The most common height of the returns at 5-20 m
    (the road) is within 0.1 m of z = 0 in every dataset; AV2's egovehicle origin, the rear axle, is not
    on the ground and has to be moved (it was 0.33 m off)."""
    for frame in real_frames(real_data):
        p = frame.points
        near = p[(np.hypot(p[:, 0], p[:, 1]) > 5) & (np.hypot(p[:, 0], p[:, 1]) < 20), 2]
        counts, edges = np.histogram(near, bins=np.arange(-1.5, 1.5, 0.02))
        assert abs(edges[counts.argmax()] + 0.01) < 0.1, frame.name


def test_nuscenes_boxes_moved_to_the_ego_frame_hold_the_points_the_annotation_counts(real_data):
    """Points and boxes both go through lidar2ego; the counts match the file's num_lidar_pts."""
    folder = _folder(real_data, "nuscenes_keyframe")
    frame = nuscenes_frame(folder)
    kept = [
        b
        for b in json.loads((folder / "annotations.json").read_text())["boxes"]
        if b["category"]
        in ("car", "truck", "bus", "trailer", "construction_vehicle", "pedestrian", "bicycle", "motorcycle")
    ]
    counted = points_in_boxes(frame.points[:, :3], frame.boxes).sum(axis=0)
    given = np.array([b["num_lidar_pts"] for b in kept])
    assert np.abs(counted - given).sum() <= 0.1 * given.sum()
    assert abs(np.median(frame.points[:, 2])) < 1.0  # the ground near z = 0 in the ego frame


def test_the_labelled_objects_of_no_scored_class_are_kept_apart_on_their_points(real_data):
    """Barriers, cones, bollards, signs (and KITTI's Misc, Tram) are read as `others`: every labelled box
    is either scored or one of them (KITTI's DontCare has no box in 3D), and they hold their points."""
    folder = _folder(real_data, "nuscenes_keyframe")
    frame = nuscenes_frame(folder)
    meta = json.loads((folder / "annotations.json").read_text())["boxes"]
    assert len(frame.boxes) + len(frame.others) == len(meta) and len(frame.others) > 0
    counted = points_in_boxes(frame.points[:, :3], frame.others).sum(axis=0)
    given = np.array([b["num_lidar_pts"] for b in meta if b["category"] not in NUSCENES_CLASSES])
    assert np.abs(counted - given).sum() <= 0.1 * given.sum()
    av2 = argoverse_frame(_folder(real_data, "argoverse2_*"))
    assert len(av2.boxes) + len(av2.others) == len(
        json.loads((_folder(real_data, "argoverse2_*") / "annotations.json").read_text())["boxes"])


def test_a_box_on_a_labelled_object_of_no_scored_class_is_not_a_phantom():
    """real_eval passes the unscored objects to the phantom bins with label -1: near them is "near
    another", never "near its own"."""
    from lef_tools.phantoms import frame_phantoms

    barrier = np.array([[5.0, 0.0, 0.5, 2.0, 0.3, 1.0, 0.0]])
    boxes = np.array([[5.5, 0.0, 0.8, 0.6, 0.6, 1.7, 0.0], [30.0, 0.0, 0.8, 0.6, 0.6, 1.7, 0.0]])
    counts = frame_phantoms(boxes, np.array([1, 1]), barrier, np.array([-1]), ("vehicle", "pedestrian"))
    assert counts["pedestrian"] == {"boxes": 2, "near_own": 0, "near_other": 1, "phantoms": 1}


def test_kitti_labels_land_on_their_points_inside_the_camera_view(real_data):
    frames = kitti_frames(_folder(real_data, "kitti_object"))
    assert len(frames) == 6
    for frame in frames:
        counted = points_in_boxes(frame.points[:, :3], frame.boxes).sum(axis=0)
        assert (counted > 5).all(), (frame.name, counted)
        assert frame.in_view(frame.boxes).all()
        behind = frame.boxes.copy()
        behind[:, 0] = -np.abs(behind[:, 0]) - 5.0  # behind the car: outside the front camera
        assert not frame.in_view(behind).any()


def test_evaluate_real_scores_each_dataset_and_all_together_with_a_picture_each(real_data, tmp_path):
    """On the bundled model (its grid holds the labelled objects; the small test model's 12.8 m does not)."""
    report = evaluate_real(real_data, None, threads=1, png_dir=tmp_path)
    frames = report["settings"]["frames"]
    assert len(frames) == len(list(tmp_path.glob("*.png"))) >= 1
    assert set(report["by_dataset"]) == {name.split("/")[0] for name in frames}
    total = sum(s["vehicle"]["objects_level_2"] for s in report["by_dataset"].values())
    assert report["all"]["vehicle"]["objects_level_2"] == total > 0
    assert "lenient BEV" in format_real(report)


def test_evaluate_real_runs_the_model_on_the_changed_points_and_scores_the_labels_as_read(real_data):
    """change_points (a probe) gets each frame's points as read; the model sees what it returns, the
    labels stay: with every point taken away nothing is drawn and every object is missed."""
    seen = []

    def nothing(points):
        seen.append(points.shape)
        return points[:0]

    report = evaluate_real(real_data, None, threads=1, change_points=nothing)
    assert len(seen) == len(report["settings"]["frames"]) and all(s[0] > 1000 for s in seen)
    assert all(v["boxes"] == 0 for v in report["phantoms"]["all"].values())
    assert report["all"]["vehicle"]["objects_level_2"] > 0 and not report["all"]["vehicle"]["ap_bev_level_2"]


def test_the_objects_a_box_may_lie_near_are_the_scored_then_the_unscored_ones(real_data):
    from lef_runtime import Detector
    from lef_tools.real_eval import near_objects

    frame = nuscenes_frame(_folder(real_data, "nuscenes_keyframe"))
    boxes, labels = near_objects(frame, Detector(None).grid)
    scored = int((labels >= 0).sum())
    assert 0 < scored < len(boxes) and (labels[:scored] >= 0).all() and (labels[scored:] == -1).all()


def test_sim_vs_real_writes_the_picture_and_figures_of_both_sweeps(real_data, tmp_path):
    from lef_tools.cli import main

    assert main(["sim-vs-real", "--data", str(real_data), "-o", str(tmp_path)]) == 0
    report = json.loads((tmp_path / "sim_vs_real_argoverse2.json").read_text())
    assert (tmp_path / "sim_vs_real_argoverse2.png").stat().st_size > 50_000
    for side in ("real", "simulated"):
        s = report[side]
        assert s["points"] > 50_000 and 0 <= s["intensity_median"] <= 1
        assert s["points_within_10_30_50_m"] == sorted(s["points_within_10_30_50_m"])
    assert report["simulated"]["preset"] == "av2_2x_vlp32c"
    assert report["simulated"]["elevation_deg_range"][1] <= 15.1  # the VLP-32C's top beam: 15 degrees
