"""`lef diagnose`: the swap test and the token geometry on the shipped weights, a short sequence."""

from __future__ import annotations

import pytest
from lef_model.checkpoint import SHIPPED, load_checkpoint
from lef_model.diagnose import VARIANTS, diagnose, format_report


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


def test_the_report_prints_every_table(report):
    text = format_report(report)
    for needle in ("net_heat_target_box", "centre cell has a token", "by distance from the centre",
                   "centre token", "IoU-aware score", "vehicles by length", "head>10"):
        assert needle in text


def test_the_alpha_sweep_scores_each_alpha_with_and_without_nms_and_alpha_0_is_the_plain_heatmap(report):
    """alpha 0 ranks by the heatmap alone: the network's boxes as the swap test's net_heat_net_box."""
    rows = report["alpha_sweep"]
    assert [(r["alpha"], r["nms"]) for r in rows] == [(0.0, False), (0.0, True), (1.0, False), (1.0, True)]
    plain = report["swap"]["net_heat_net_box"]
    for name in ("vehicle", "pedestrian"):
        assert rows[0][name]["num_gt"] == plain[name]["num_gt"] > 0
        assert rows[0][name]["ap_3d"] == pytest.approx(plain[name]["ap_3d"])
