"""Voxel diffusion and the IoU-aware score: new tokens where the foreground asks for them, and scores
that rank the better-placed box first."""

from __future__ import annotations

import numpy as np
import torch
from lef_model.config import ModelConfig
from lef_model.heads import top_boxes
from lef_model.model import LEF
from lef_runtime import contract as c
from model_fixtures import frame_inputs, random_points, small_config


def _eager_seeds(cfg: ModelConfig) -> LEF:
    """A random model whose foreground score is high everywhere, so that every token seeds."""
    torch.manual_seed(0)
    model = LEF(cfg).eval()
    torch.nn.init.constant_(model.heads.seg[-1].bias, 4.0)
    return model


def test_diffused_cells_are_new_unique_near_a_seed_and_within_the_capacity():
    cfg = small_config()
    model = _eager_seeds(cfg)
    inputs = frame_inputs(cfg, random_points(np.random.default_rng(1), 60))
    with torch.no_grad():
        out = model(inputs)
    filled = inputs[c.NUM_POINTS] > 0
    pillars = {tuple(rc) for rc in inputs[c.PILLAR_COORDS][filled].tolist()}
    coords, valid = out["token_coords"], out["token_valid"]
    n_old = int(filled.sum()) + 1  # the filled pillars and the sentinel (no history on a first frame)
    new = [tuple(rc) for rc in coords[n_old:].tolist()]
    assert len(new) > 0 and bool(valid[n_old:].all())
    assert len(set(new)) == len(new), "a cell got two tokens"
    assert not set(new) & pillars, "a diffused token sits on an occupied cell"
    reach = cfg.diffusion_kernel // 2
    old = np.array(sorted(pillars))
    for r, col in new:
        assert np.abs(old - [r, col]).max(axis=1).min() <= reach
    assert len(new) == min(int(out["diffusion_wanted"]), cfg.diffusion_capacity)


def test_an_overflow_keeps_the_capacity_and_reports_how_many_cells_were_wanted():
    cfg = small_config(diffusion_capacity=10)
    model = _eager_seeds(cfg)
    inputs = frame_inputs(cfg, random_points(np.random.default_rng(2), 60))
    with torch.no_grad():
        out = model(inputs)
    n_old = int((inputs[c.NUM_POINTS] > 0).sum()) + 1
    assert out["token_coords"].shape[0] - n_old == 10
    assert int(out["diffusion_wanted"]) > 10


def test_no_confident_foreground_means_no_new_tokens():
    cfg = small_config()
    torch.manual_seed(0)
    model = LEF(cfg).eval()
    torch.nn.init.constant_(model.heads.seg[-1].bias, -8.0)
    inputs = frame_inputs(cfg, random_points(np.random.default_rng(3), 60))
    with torch.no_grad():
        out = model(inputs)
    assert out["token_coords"].shape[0] == int((inputs[c.NUM_POINTS] > 0).sum()) + 1
    assert int(out["diffusion_wanted"]) == 0


def test_the_per_frame_graph_with_diffusion_equals_the_dense_forward():
    cfg = small_config()
    model = _eager_seeds(cfg)
    inputs = frame_inputs(cfg, random_points(np.random.default_rng(4), 80))
    with torch.no_grad():
        dense, step = model(inputs), model.step(inputs)
    assert int(dense["diffusion_wanted"]) > 0
    for name in c.OUTPUT_NAMES:
        torch.testing.assert_close(step[name], dense[name], rtol=1e-5, atol=1e-5)


def test_a_legacy_config_without_the_new_parts_builds_the_old_model():
    values = small_config().to_dict()
    for key in ("diffusion_kernel", "iou_alpha"):
        del values[key]
    model = LEF(ModelConfig.from_dict(values))
    assert model.diffusion is None and model.heads.iou is None


def test_the_rectified_score_ranks_the_better_placed_of_two_equal_peaks_first():
    """Two separate peaks with the same heatmap score: the one whose IoU head says 0.9 outranks the one
    that says 0.2, and each score is heat^(1 - a) * iou^a."""
    cfg = small_config()
    g = cfg.grid
    coords = torch.tensor([[2, 2], [10, 10], [0, 0]])
    valid = torch.tensor([True, True, False])
    heat = torch.full((3, 3), -9.0)
    heat[0, 0] = heat[1, 0] = 0.0  # both vehicle peaks at score 0.5
    iou = torch.logit(torch.tensor([0.2, 0.9, 0.5]))
    index = torch.full((g.rows * g.cols + 2,), 3)
    index[2 * g.cols + 2], index[10 * g.cols + 10] = 0, 1
    _, scores, labels, keep = top_boxes(g, heat, lambda t: torch.zeros(len(t), 8), coords, valid, index,
                                        0.05, lambda t: iou[t], (0.5, 0.5, 0.5))
    got = {round(float(s), 4) for s in scores[keep]}
    assert got == {round(0.5**0.5 * 0.9**0.5, 4), round(0.5**0.5 * 0.2**0.5, 4)}
    assert int(labels[keep][0]) == 0
