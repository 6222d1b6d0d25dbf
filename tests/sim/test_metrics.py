"""Waymo-style evaluator: hand-computed AP/APH cases, difficulty levels, breakdowns, the table."""

from __future__ import annotations

import json

import numpy as np
import pytest
from lef_runtime.errors import InputError
from lef_sim.metrics import (
    CLASS_NAMES,
    LEVELS,
    evaluate,
    format_table,
    match_at_cutoffs,
    score_cutoffs,
    waymo_average_precision,
)

CAR = (4.0, 2.0, 1.5)


def car(x: float, y: float = 0.0, heading: float = 0.0,
        size: tuple[float, float, float] = CAR) -> list[float]:
    return [x, y, size[2] / 2, *size, heading]


def gt_frame(boxes: list[list[float]], points: list[int] | None = None, labels: list[int] | None = None,
             speed: list[float] | None = None) -> dict:
    n = len(boxes)
    frame = {"boxes": np.array(boxes, float).reshape(n, 7),
             "labels": np.array(labels if labels is not None else [0] * n),
             "num_points": np.array(points if points is not None else [100] * n)}
    if speed is not None:
        frame["speed"] = np.array(speed, float)
    return frame


def pred_frame(boxes: list[list[float]], scores: list[float], labels: list[int] | None = None) -> dict:
    n = len(boxes)
    return {"boxes": np.array(boxes, float).reshape(n, 7), "scores": np.array(scores, float),
            "labels": np.array(labels if labels is not None else [0] * n)}


def vehicle(results: dict, level: str = "LEVEL_2") -> dict:
    return results["classes"]["vehicle"][level]


def test_perfect_predictions_give_ap_and_aph_one_for_every_class_and_level() -> None:
    """Exact boxes for every object of every class give AP = APH = BEV AP = 1 at both levels."""
    boxes = [car(10.0), car(-20.0, 5.0, 1.0), car(0.0, 15.0, size=(0.8, 0.8, 1.8)),
             car(30.0, -8.0, -2.0, size=(1.8, 0.6, 1.7))]
    labels = [0, 0, 1, 2]
    gts = [gt_frame(boxes, labels=labels), gt_frame(boxes[:2], labels=labels[:2])]
    pds = [pred_frame(boxes, [0.9, 0.8, 0.7, 0.6], labels), pred_frame(boxes[:2], [0.5, 0.4], labels[:2])]
    results = evaluate(gts, pds)
    for name in CLASS_NAMES:
        for level in LEVELS:
            m = results["classes"][name][level]
            assert (m["ap_3d"], m["aph_3d"], m["ap_bev"]) == pytest.approx((1.0, 1.0, 1.0))
    assert vehicle(results)["num_gt"] == 4


@pytest.mark.parametrize(("shift", "hit"), [(0.70, True), (0.712, False)])
def test_shift_just_over_and_under_the_vehicle_threshold_decides_the_match(shift: float, hit: bool) -> None:
    """A car shifted along its length has 3D IoU (4 - d) / (4 + d): just over 0.7 hits, just under misses."""
    results = evaluate([gt_frame([car(10.0)])], [pred_frame([car(10.0 + shift)], [0.9])])
    m = vehicle(results)
    assert (m["num_tp"], m["num_fp"]) == ((1, 0) if hit else (0, 1))
    assert m["ap_3d"] == pytest.approx(1.0 if hit else 0.0)


def test_box_rotated_by_half_a_turn_matches_with_heading_accuracy_zero() -> None:
    """A box turned by 180 degrees overlaps fully (AP 1) but its heading accuracy is 0 (APH 0)."""
    results = evaluate([gt_frame([car(10.0, heading=0.3)])],
                       [pred_frame([car(10.0, heading=0.3 - np.pi)], [0.9])])
    m = vehicle(results)
    assert (m["ap_3d"], m["aph_3d"], m["ap_bev"]) == pytest.approx((1.0, 0.0, 1.0))


def test_heading_error_of_a_quarter_turn_halves_aph() -> None:
    """A square box turned by 90 degrees keeps IoU 1 and heading accuracy 1/2, so APH = 0.5."""
    square = (3.0, 3.0, 1.5)
    results = evaluate([gt_frame([car(10.0, size=square)])],
                       [pred_frame([car(10.0, heading=np.pi / 2, size=square)], [0.9])])
    assert (vehicle(results)["ap_3d"], vehicle(results)["aph_3d"]) == pytest.approx((1.0, 0.5))


def test_heading_error_is_wrapped_across_plus_minus_pi() -> None:
    """Headings 3.0 and -3.0 rad differ by 2 pi - 6 (not 6): APH = 1 - (2 pi - 6) / pi."""
    results = evaluate([gt_frame([car(10.0, heading=3.0)])], [pred_frame([car(10.0, heading=-3.0)], [0.9])])
    assert vehicle(results)["aph_3d"] == pytest.approx(1 - (2 * np.pi - 6.0) / np.pi)


def test_duplicate_prediction_makes_one_true_and_one_false_positive() -> None:
    """Two predictions on one car: the better-scored one is the TP, the other an FP; AP stays 1."""
    results = evaluate([gt_frame([car(10.0)])], [pred_frame([car(10.0), car(10.1)], [0.9, 0.8])])
    m = vehicle(results)
    assert (m["num_tp"], m["num_fp"], m["ap_3d"]) == (1, 1, pytest.approx(1.0))


def test_hungarian_matching_maximises_summed_iou_not_greedy_by_score() -> None:
    """A top-scored prediction between two cars is assigned so both cars are matched."""
    iou = np.array([[0.9, 0.6], [0.8, 0.0]])  # gt 0 overlaps both, gt 1 only prediction 0
    match = match_at_cutoffs(iou, 0.5, np.array([0.9, 0.8]), np.array([0.8, 0.9]))
    np.testing.assert_array_equal(match, [[1, 0], [0, -1]])


def test_missed_objects_lower_recall_to_the_exact_fraction() -> None:
    """Three of four cars found with precision 1: recall 0.75 and AP 0.75 (the curve ends at 0.75)."""
    boxes = [car(10.0), car(20.0), car(-10.0), car(0.0, 10.0)]
    results = evaluate([gt_frame(boxes)], [pred_frame(boxes[:3], [0.9, 0.8, 0.7])])
    m = vehicle(results)
    assert m["recall"] == pytest.approx(0.75)
    assert m["ap_3d"] == pytest.approx(0.75)


def test_higher_scored_false_positive_lowers_ap_by_the_interpolated_amount() -> None:
    """Scores TP 0.9, FP 0.8, TP 0.7 on two cars give PR points (1, 0.5), (2/3, 1) and AP 0.841667.

    By hand: precision 1 on [0, 0.5], a linear ramp from 1 to 2/3 on [0.5, 0.55] (Waymo's inserted
    point), 2/3 on [0.55, 1]: 0.5 + 0.05 * (5/6) + 0.45 * (2/3) = 0.841667.
    """
    boxes = [car(10.0), car(20.0)]
    clean = evaluate([gt_frame(boxes)], [pred_frame(boxes, [0.9, 0.7])])
    noisy = evaluate([gt_frame(boxes)], [pred_frame([boxes[0], car(-30.0), boxes[1]], [0.9, 0.8, 0.7])])
    expected = 0.5 + 0.05 * (1 + 2 / 3) / 2 + 0.45 * 2 / 3
    assert vehicle(clean)["ap_3d"] == pytest.approx(1.0)
    assert vehicle(noisy)["ap_3d"] == pytest.approx(expected, abs=1e-6)
    assert vehicle(noisy)["ap_bev"] == pytest.approx(expected, abs=1e-6)


def test_top_scored_false_positive_caps_precision_everywhere() -> None:
    """An FP above both TPs gives PR points (1/2, 1/2), (2/3, 1): AP = 2/3 flat over [0, 1]."""
    boxes = [car(10.0), car(20.0)]
    results = evaluate([gt_frame(boxes)], [pred_frame([car(-30.0), *boxes], [0.95, 0.9, 0.7])])
    assert vehicle(results)["ap_3d"] == pytest.approx(2 / 3, abs=1e-6)


def test_waymo_average_precision_ends_at_the_highest_recall_and_fills_gaps() -> None:
    """One point (p 1, r 0.5) gives 0.5; (p 0.5, r 1) alone gives 0.5; no points give 0."""
    assert waymo_average_precision(np.array([1.0]), np.array([0.5])) == pytest.approx(0.5)
    assert waymo_average_precision(np.array([0.5]), np.array([1.0])) == pytest.approx(0.5)
    assert waymo_average_precision(np.zeros(0), np.zeros(0)) == 0.0
    assert waymo_average_precision(np.array([1.0]), np.array([0.0])) == 0.0


def test_level_2_only_objects_count_in_level_2_and_their_predictions_are_ignored_in_level_1() -> None:
    """A 3-point car counts only in LEVEL_2; its prediction is neither TP nor FP in LEVEL_1."""
    boxes = [car(10.0), car(20.0)]
    results = evaluate([gt_frame(boxes, points=[50, 3])], [pred_frame(boxes, [0.9, 0.95])])
    l1, l2 = vehicle(results, "LEVEL_1"), vehicle(results, "LEVEL_2")
    assert (l1["num_gt"], l1["num_tp"], l1["num_fp"], l1["ap_3d"]) == (1, 1, 0, pytest.approx(1.0))
    assert (l2["num_gt"], l2["num_tp"], l2["num_fp"], l2["ap_3d"]) == (2, 2, 0, pytest.approx(1.0))


def test_five_points_is_level_2_and_six_points_is_level_1() -> None:
    """The LEVEL_1 boundary: 5 points is LEVEL_2 only, 6 points is LEVEL_1; a missed one lowers recall."""
    boxes = [car(10.0), car(20.0)]
    results = evaluate([gt_frame(boxes, points=[6, 5])], [pred_frame(boxes[:1], [0.9])])
    assert vehicle(results, "LEVEL_1")["num_gt"] == 1
    assert vehicle(results, "LEVEL_1")["recall"] == pytest.approx(1.0)
    assert vehicle(results, "LEVEL_2")["recall"] == pytest.approx(0.5)


def test_zero_point_objects_are_ignored_with_their_predictions() -> None:
    """A 0-point car is no ground truth at any level, and a prediction on it is no false positive."""
    boxes = [car(10.0), car(20.0)]
    results = evaluate([gt_frame(boxes, points=[50, 0])], [pred_frame(boxes, [0.9, 0.95])])
    for level in LEVELS:
        m = vehicle(results, level)
        assert (m["num_gt"], m["num_tp"], m["num_fp"], m["ap_3d"]) == (1, 1, 0, pytest.approx(1.0))


def test_predictions_of_another_class_do_not_match() -> None:
    """A pedestrian-labelled box on a car is a pedestrian FP and leaves the car missed."""
    results = evaluate([gt_frame([car(10.0)])], [pred_frame([car(10.0)], [0.9], labels=[1])])
    assert vehicle(results)["ap_3d"] == 0.0
    assert results["classes"]["pedestrian"]["LEVEL_2"]["ap_3d"] is None
    assert results["classes"]["pedestrian"]["LEVEL_2"]["num_fp"] == 1


def breakdown_results() -> dict:
    """A frame with one object per bucket, and a stray prediction in the far range."""
    boxes = [car(10.0), car(40.0, size=(10.0, 2.5, 3.0)), car(0.0, 60.0, size=(3.5, 1.8, 1.5)),
             car(-20.0, 0.0, size=(0.8, 0.8, 1.8))]
    gt = gt_frame(boxes, labels=[0, 0, 0, 1], speed=[0.0, 5.0, 15.0, 0.5])
    pred = pred_frame([*boxes, car(70.0)], [0.9, 0.8, 0.7, 0.6, 0.5], labels=[0, 0, 0, 1, 0])
    return evaluate([gt], [pred])["breakdowns"]


def test_size_breakdown_puts_vehicles_by_largest_dimension() -> None:
    """Vehicles 4 m, 10 m and 3.5 m long land in medium, large and small; the 4 m stray is medium's FP."""
    size = breakdown_results()["size"]
    assert set(size) == {"vehicle"}
    counts = {b: (m["LEVEL_2"]["num_gt"], m["LEVEL_2"]["num_tp"], m["LEVEL_2"]["num_fp"])
              for b, m in size["vehicle"].items()}
    assert counts == {"large": (1, 1, 0), "medium": (1, 1, 1), "small": (1, 1, 0)}


def test_speed_breakdown_counts_unmatched_predictions_in_every_bucket() -> None:
    """Cars at 0, 5 and 15 m/s are stationary, fast and very fast; the stray FP counts in each bucket."""
    speed = breakdown_results()["speed"]
    counts = {b: (m["LEVEL_2"]["num_gt"], m["LEVEL_2"]["num_tp"], m["LEVEL_2"]["num_fp"])
              for b, m in speed["vehicle"].items()}
    assert counts == {"stationary": (1, 1, 1), "slow": (0, 0, 1), "medium": (0, 0, 1), "fast": (1, 1, 1),
                      "very_fast": (1, 1, 1)}
    assert speed["vehicle"]["slow"]["LEVEL_2"]["ap_3d"] is None
    assert speed["pedestrian"]["slow"]["LEVEL_2"]["num_gt"] == 1


def test_range_breakdown_uses_bev_distance_of_the_centre() -> None:
    """Cars at 10, 40 and 60 m fall in 0-30, 30-50 and 50+; the stray at 70 m is an FP only at 50+."""
    ranges = breakdown_results()["range"]
    counts = {b: (m["LEVEL_2"]["num_gt"], m["LEVEL_2"]["num_tp"], m["LEVEL_2"]["num_fp"])
              for b, m in ranges["vehicle"].items()}
    assert counts == {"0-30m": (1, 1, 0), "30-50m": (1, 1, 0), "50m+": (1, 1, 1)}
    assert ranges["vehicle"]["0-30m"]["LEVEL_2"]["ap_3d"] == pytest.approx(1.0)
    assert ranges["pedestrian"]["0-30m"]["LEVEL_2"]["num_gt"] == 1


def test_heading_breakdown_folds_the_angle_to_the_ego_axis() -> None:
    """Cars heading 170, -100 and 40 degrees lie along, across and oblique to the ego's axis; a stray
    prediction turned by 80 degrees is an FP across it only."""
    cars = [car(10.0, heading=np.radians(170)), car(20.0, heading=np.radians(-100)),
            car(30.0, heading=np.radians(40))]
    results = evaluate([gt_frame(cars)], [pred_frame([*cars, car(60.0, heading=np.radians(80))],
                                                     [0.9, 0.8, 0.7, 0.6])])
    counts = {b: (m["LEVEL_2"]["num_gt"], m["LEVEL_2"]["num_tp"], m["LEVEL_2"]["num_fp"])
              for b, m in results["breakdowns"]["heading"]["vehicle"].items()}
    assert counts == {"along": (1, 1, 0), "oblique": (1, 1, 0), "across": (1, 1, 1)}


def test_prediction_matched_across_a_bucket_edge_is_ignored_in_its_own_bucket() -> None:
    """A car at 29.9 m found by a box at 30.3 m is a TP in 0-30 m and neither TP nor FP in 30-50 m."""
    results = evaluate([gt_frame([car(29.9)])], [pred_frame([car(30.3)], [0.9])])
    ranges = results["breakdowns"]["range"]["vehicle"]
    near, far = ranges["0-30m"]["LEVEL_2"], ranges["30-50m"]["LEVEL_2"]
    assert (near["num_tp"], near["ap_3d"]) == (1, pytest.approx(1.0))
    assert (far["num_tp"], far["num_fp"], far["num_gt"]) == (0, 0, 0)


def random_scene(rng: np.random.Generator, n_frames: int, n_gt: int, n_pred: int) -> tuple[list, list]:
    gts, pds = [], []
    for _ in range(n_frames):
        labels = rng.integers(0, 3, n_gt)
        sizes = np.array([[4.5, 2.0, 1.6], [0.8, 0.8, 1.8], [1.8, 0.7, 1.7]])[labels]
        sizes *= rng.uniform(0.7, 2.5, (n_gt, 1))
        boxes = np.column_stack([rng.uniform(-70, 70, (n_gt, 2)), sizes[:, 2] / 2, sizes,
                                 rng.uniform(-np.pi, np.pi, n_gt)])
        gts.append({"boxes": boxes, "labels": labels, "num_points": rng.integers(0, 50, n_gt),
                    "speed": rng.exponential(3.0, n_gt)})
        source = rng.integers(0, n_gt, n_pred)
        noisy = boxes[source] + rng.normal(0, 1, (n_pred, 7)) * [0.3, 0.3, 0.1, 0.2, 0.1, 0.1, 0.2]
        noisy[:, 3:6] = np.abs(noisy[:, 3:6])
        pds.append({"boxes": noisy, "labels": labels[source], "scores": rng.uniform(0, 1, n_pred)})
    return gts, pds


def test_breakdown_buckets_partition_the_class_totals() -> None:
    """On random scenes, range and speed buckets sum to the class's GT and TP counts; APH <= AP."""
    gts, pds = random_scene(np.random.default_rng(0), 10, 30, 60)
    results = evaluate(gts, pds)
    json.dumps(results, allow_nan=False)
    for name in CLASS_NAMES:
        for level in LEVELS:
            total = results["classes"][name][level]
            assert 0.0 < total["ap_3d"] < 1.0 and total["aph_3d"] <= total["ap_3d"]
            for breakdown in ("range", "speed", "heading"):
                buckets = results["breakdowns"][breakdown][name].values()
                for key in ("num_gt", "num_tp"):
                    assert sum(b[level][key] for b in buckets) == total[key]
            if name == "vehicle":
                buckets = results["breakdowns"]["size"][name].values()
                assert sum(b[level]["num_fp"] for b in buckets) == total["num_fp"]


def test_quantile_cutoffs_are_capped_and_keep_every_prediction() -> None:
    """Many distinct scores give at most `max_cutoffs` ascending cutoffs, the lowest being the minimum."""
    scores = np.random.default_rng(3).uniform(0, 1, 1000)
    cutoffs = score_cutoffs(scores, 100)
    assert len(cutoffs) == 100 and cutoffs[0] == scores.min() and np.all(np.diff(cutoffs) > 0)
    np.testing.assert_array_equal(score_cutoffs(np.array([0.5, 0.2, 0.5]), 100), [0.2, 0.5])


def test_malformed_frames_raise_input_errors_naming_the_field() -> None:
    """Frame lists of different lengths and boxes of the wrong width raise InputError naming the place."""
    with pytest.raises(InputError, match="predictions"):
        evaluate([gt_frame([car(10.0)])], [])
    bad = pred_frame([car(10.0)], [0.9])
    bad["boxes"] = bad["boxes"][:, :6]
    with pytest.raises(InputError, match=r"predictions\[0\]\['boxes'\]"):
        evaluate([gt_frame([car(10.0)])], [bad])
    with pytest.raises(InputError, match="labels"):
        evaluate([gt_frame([car(10.0)], labels=[3])], [pred_frame([], [])])
    with pytest.raises(InputError, match="max_score_cutoffs"):
        evaluate([], [], max_score_cutoffs=0)


def test_format_table_names_every_class_level_and_bucket() -> None:
    """The table has a row per class and level, the column names, and every breakdown bucket."""
    gts, pds = random_scene(np.random.default_rng(1), 2, 10, 20)
    table = format_table(evaluate(gts, pds))
    for word in ("3D AP", "3D APH", "BEV AP", "#GT", *CLASS_NAMES, *LEVELS, "large", "very_fast", "50m+"):
        assert word in table
    rows = [line.split() for line in table.splitlines()]
    assert sum(1 for r in rows if len(r) == 6 and r[0] in CLASS_NAMES and r[1] in LEVELS) == 6


def test_empty_evaluation_reports_no_ground_truth_as_none() -> None:
    """No frames at all give None APs, zero counts, and a table with dashes."""
    results = evaluate([], [])
    assert vehicle(results) == {"ap_3d": None, "aph_3d": None, "ap_bev": None, "num_gt": 0, "recall": None,
                                "num_tp": 0, "num_fp": 0}
    assert " - " in format_table(results)
