"""`lef diagnose`: the swap test and the token geometry on the shipped weights, a short sequence."""

from __future__ import annotations

import numpy as np
import pytest
from lef_model.checkpoint import SHIPPED, load_checkpoint
from lef_tools.diagnose import VARIANTS, diagnose, format_report, place_long_vehicles


@pytest.fixture(scope="module")
def report() -> dict:
    return diagnose(load_checkpoint(SHIPPED)[0], [0], 3, threads=1, alphas=(0.0, 1.0))


def test_the_targets_through_the_graph_selection_find_almost_every_object(report):
    """Target heatmap and target boxes must score near 100 %: the check that the swap test itself (targets,
    selection, decode, evaluator) agrees, so that a low network figure means the network."""
    for name in ("vehicle", "pedestrian"):
        swap = report["swap"]["target_heat_target_box"][name]
        assert swap["num_gt"] > 0
        assert swap["ap_3d"] > 0.9, (name, swap)
    assert set(report["swap"]) == set(VARIANTS)


def test_diffusion_gives_more_centre_cells_a_token_than_the_pillars_alone(report):
    cov = report["centre_cell_has_token"]["vehicle"]
    assert cov["objects"] > 0
    assert cov["after_diffusion"] > cov["filled_pillars"]


def test_the_vehicles_by_length_count_every_level_1_vehicle_once_and_a_strict_find_is_rarer(report):
    rows = report["vehicles_by_length"]
    vehicles = report["centre_cell_has_token"]["vehicle"]["objects"]
    assert sum(r["objects"] for r in rows.values()) == vehicles > 0
    for r in rows.values():
        if r["objects"]:
            assert 0 <= r["median_strongest_heat"] <= 1 and r["found_iou_0.7"] <= r["found_iou_0.1"]


def test_the_centre_token_figures_by_length_cover_the_vehicles_of_the_centre_token_table(report):
    """Every vehicle with a centre token falls in one length bucket; IoU and the turned share are
    fractions."""
    rows = report["vehicles_by_length"].values()
    vehicles = report["at_the_centre_token"]["vehicle"]["objects"]
    assert sum(r["centre_token_objects"] for r in rows) == vehicles > 0
    for r in rows:
        if r["centre_token_objects"]:
            assert 0 <= r["centre_token_iou_3d"] <= 1 and 0 <= r["centre_token_heading_over_10_deg"] <= 1


def test_placing_the_long_vehicles_right_only_changes_their_boxes(report):
    """The long-vehicle swap replaces vehicle boxes alone: pedestrians and cyclists score as the shipped
    boxes with NMS; every variant reports the > 7 m AP."""
    placed, shipped = report["swap"]["network_nms_long_placed"], report["swap"]["network_nms"]
    for name in ("pedestrian", "cyclist"):
        assert placed[name]["ap_3d"] == pytest.approx(shipped[name]["ap_3d"])
    assert all("ap_3d_long" in per["vehicle"] for per in report["swap"].values())
    boxes = report["long_vehicle_boxes"]  # the shipped model finds seed 0's long vehicles, with confidence
    assert boxes["on_a_long_vehicle"]["per_frame"] > 0.5 and boxes["on_a_long_vehicle"]["median_score"] > 0.3
    assert boxes["on_no_object"]["median_score"] < boxes["on_a_long_vehicle"]["median_score"]


def test_a_long_vehicle_gets_its_true_box_in_place_of_the_best_scoring_box_on_it():
    truth = np.array([[10.0, 0.0, 1.5, 14.0, 2.5, 3.0, 0.0], [0.0, 8.0, 0.8, 4.5, 1.9, 1.6, 0.0]])
    gt = {"boxes": truth, "labels": np.array([0, 0]), "num_points": np.array([500, 500])}
    boxes = np.array([[7.0, 0.0, 1.5, 9.0, 2.5, 3.0, 0.0],  # on the truck, best score
                      [12.0, 0.0, 1.5, 8.0, 2.5, 3.0, 0.0],  # on the truck
                      [10.0, 0.0, 1.5, 14.0, 2.5, 3.0, 0.0],  # on the truck, a pedestrian's label
                      [0.2, 8.0, 0.8, 4.5, 1.9, 1.6, 0.0]])  # on the car, best score of all
    shipped = {"boxes": boxes, "scores": np.array([0.6, 0.4, 0.9, 0.95]), "labels": np.array([0, 0, 1, 0])}
    placed = place_long_vehicles(shipped, gt)
    assert np.array_equal(placed["boxes"][0], truth[0])
    assert np.array_equal(placed["boxes"][1:], boxes[1:])  # the car is not long: its box stays
    assert placed["scores"] is shipped["scores"] and placed["labels"] is shipped["labels"]


def test_the_report_prints_every_table(report):
    text = format_report(report)
    for needle in ("net_heat_target_box", "centre cell has a token", "by distance from the centre",
                   "centre token", "IoU-aware score", "vehicles by length", "head>10", "> 7 m",
                   "network_nms_long_placed", "on no object"):
        assert needle in text


def test_the_alpha_sweep_scores_each_alpha_with_and_without_nms_and_alpha_0_is_the_plain_heatmap(report):
    """alpha 0 ranks by the heatmap alone: the network's boxes as the swap test's net_heat_net_box."""
    rows = report["alpha_sweep"]
    assert [(r["alpha"], r["nms"]) for r in rows] == [(0.0, False), (0.0, True), (1.0, False), (1.0, True)]
    plain = report["swap"]["net_heat_net_box"]
    assert rows[0]["vehicle"]["ap_3d_long"] == pytest.approx(plain["vehicle"]["ap_3d_long"])  # > 7 m too
    for name in ("vehicle", "pedestrian"):
        assert rows[0][name]["num_gt"] == plain[name]["num_gt"] > 0
        assert rows[0][name]["ap_3d"] == pytest.approx(plain[name]["ap_3d"])
