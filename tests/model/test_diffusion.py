"""Voxel diffusion and the IoU-aware score: new tokens where the foreground asks for them, and scores
that rank the better-placed box first."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest
import torch
from lef_model.checkpoint import save_checkpoint
from lef_model.config import ModelConfig
from lef_model.diffusion import Diffusion
from lef_model.heads import top_boxes
from lef_model.model import LEF
from lef_model.sparse import cell_ids, index_map
from lef_model.train import initialise_from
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


def test_each_kept_cell_s_candidates_are_contiguous_in_the_blend_order():
    """The blend's scatter-add meets each kept new cell's candidates as one run: onnxruntime 1.32's
    ScatterND "add" splits its updates over the intra-op threads, and two threads adding to one row at
    once can lose an update (a stand-alone test with scattered duplicates was off by up to 3.9 at two
    threads); with one run per row only a run cut by a thread's block boundary is summed in two parts."""
    cfg = small_config(diffusion_capacity=10)  # an overflow too: cut candidates go to the trash row
    g = cfg.grid
    inputs = frame_inputs(cfg, random_points(np.random.default_rng(2), 60))
    filled = inputs[c.NUM_POINTS] > 0
    coords = torch.cat([inputs[c.PILLAR_COORDS][filled].long(), torch.zeros(1, 2, dtype=torch.long)])
    valid = torch.cat([torch.ones(int(filled.sum()), dtype=torch.bool), torch.zeros(1, dtype=torch.bool)])
    index = index_map(cell_ids(coords, valid, g.cols, g.rows * g.cols), g.rows * g.cols)
    seg = torch.full((len(coords),), 4.0)  # every token a confident seed
    _, new_coords, (_, target, _), count = Diffusion(cfg).cells(coords, valid, index, seg)
    order = target.tolist()
    runs = [t for i, t in enumerate(order) if (i == 0 or order[i - 1] != t) and t < len(new_coords)]
    assert int(count) > len(new_coords) == 10 and len(order) > 2 * len(runs)
    assert len(runs) == len(set(runs)) == 10, "a kept cell's candidates are split into several runs"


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


def _graph_equals_dense_forward(model: LEF) -> dict:
    """Run `model` on the shared 80-point frame both ways: every contract output of the per-frame graph
    equals the dense forward's; returns the dense forward's outputs."""
    inputs = frame_inputs(model.cfg, random_points(np.random.default_rng(4), 80))
    with torch.no_grad():
        dense, step = model(inputs), model.step(inputs)
    for name in c.OUTPUT_NAMES:
        torch.testing.assert_close(step[name], dense[name], rtol=1e-5, atol=1e-5)
    return dense


def test_the_per_frame_graph_with_diffusion_equals_the_dense_forward():
    cfg = small_config()
    model = _eager_seeds(cfg)
    assert int(_graph_equals_dense_forward(model)["diffusion_wanted"]) > 0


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


def _two_seeds(cfg: ModelConfig, first: float, second: float) -> dict[tuple[int, int], torch.Tensor]:
    """Diffusion on two foreground tokens at (5, 5) and (5, 9), features 1 and -1, with these foreground
    logits and no offset embedding: each new cell's features."""
    g = cfg.grid
    coords = torch.tensor([[5, 5], [5, 9], [0, 0]])
    valid = torch.tensor([True, True, False])
    index = index_map(cell_ids(coords, valid, g.cols, g.rows * g.cols), g.rows * g.cols)
    diffusion = Diffusion(cfg)
    torch.nn.init.zeros_(diffusion.offset)
    x = torch.tensor([[1.0], [-1.0], [0.0]]).expand(-1, cfg.d_model)
    seed, new_coords, (candidate, target, weight), _ = diffusion.cells(
        coords, valid, index, torch.tensor([first, second, -9.0]))
    proposal = x[seed[candidate // cfg.diffusion_kernel**2]]
    new_x = torch.zeros(len(new_coords), cfg.d_model).index_add(0, target, proposal * weight[:, None])
    return {tuple(rc): new_x[i, 0] for i, rc in enumerate(new_coords.tolist())}


def test_a_cell_two_seeds_share_follows_the_more_confident_and_blends_near_ties():
    """Two seeds four cells apart share the cells between them: a clearly more confident seed gives them
    its features, and two near-equal scores blend evenly, so that the order in which another library's
    rounding puts them cannot swap the features (a near-tie of 1e-7 moved a history token by 6e-3)."""
    cfg = small_config(diffusion_kernel=9)
    clear = _two_seeds(cfg, 2.0, 1.0)
    assert float(clear[(5, 7)]) > 0.999 and float(clear[(5, 3)]) == 1.0 and float(clear[(5, 11)]) == -1.0
    tie, swapped = _two_seeds(cfg, 1.5 + 1e-7, 1.5), _two_seeds(cfg, 1.5, 1.5 + 1e-7)
    assert abs(float(tie[(5, 7)])) < 1e-4
    assert max(abs(float(tie[k] - swapped[k])) for k in tie) < 1e-4


def test_the_top_m_boxes_are_cut_by_the_rescored_score():
    """Three peaks and room for two: the peak with the lowest heatmap score but a near-perfect IoU outranks
    a higher one with a poor IoU, so a library that orders the heatmap's near-ties differently cannot
    change which boxes are kept."""
    cfg = small_config()
    g = replace(cfg.grid, max_boxes=2)
    coords = torch.tensor([[2, 2], [10, 10], [2, 10], [0, 0]])
    valid = torch.tensor([True, True, True, False])
    heat = torch.full((4, 3), -9.0)
    heat[:3, 0] = torch.logit(torch.tensor([0.6, 0.5, 0.4]))
    iou = torch.logit(torch.tensor([0.9, 0.1, 0.95, 0.5]))
    index = index_map(cell_ids(coords, valid, g.cols, g.rows * g.cols), g.rows * g.cols)
    boxes, scores, _, keep = top_boxes(g, heat, lambda t: torch.zeros(len(t), 8), coords, valid, index,
                                       0.05, lambda t: iou[t], (0.5, 0.5, 0.5))
    assert bool(keep.all())
    want = [0.6**0.5 * 0.9**0.5, 0.4**0.5 * 0.95**0.5]
    torch.testing.assert_close(scores, torch.tensor(want))
    centres = {(round(float(x), 2), round(float(y), 2)) for x, y in boxes[:, :2].tolist()}
    cell = g.voxel_size
    assert centres == {(round(g.x_min + 2.5 * cell, 2), round(g.y_min + 2.5 * cell, 2)),
                       (round(g.x_min + 10.5 * cell, 2), round(g.y_min + 2.5 * cell, 2))}


def test_a_smaller_kernel_warm_starts_from_the_centre_offsets_of_a_larger_one(tmp_path):
    """`initialise_from` across diffusion kernels: the k x k centre of the 9 x 9 offsets, row for row; a
    larger kernel keeps its own ring around the copied centre."""
    torch.manual_seed(3)
    nine = LEF(small_config(diffusion_kernel=9))
    save_checkpoint(tmp_path / "nine.pt", nine)
    five = LEF(small_config(diffusion_kernel=5))
    assert "diffusion.offset" not in initialise_from(five, tmp_path / "nine.pt")
    source = nine.diffusion.offset.detach().reshape(9, 9, -1)
    torch.testing.assert_close(five.diffusion.offset.detach().reshape(5, 5, -1), source[2:7, 2:7])
    save_checkpoint(tmp_path / "five.pt", five)
    eleven = LEF(small_config(diffusion_kernel=11))
    ring = eleven.diffusion.offset.detach().clone().reshape(11, 11, -1)
    initialise_from(eleven, tmp_path / "five.pt")
    got = eleven.diffusion.offset.detach().reshape(11, 11, -1)
    torch.testing.assert_close(got[3:8, 3:8], source[2:7, 2:7])
    torch.testing.assert_close(got[0], ring[0])


def test_a_one_layer_diffusion_block_refines_with_the_regular_partition_alone():
    """diffusion_layers 1: the block keeps its first layer (a two-layer checkpoint's `layers.0` fits it);
    the graph still equals the dense forward; 3 layers are refused."""
    cfg = small_config(diffusion_layers=1)
    model = _eager_seeds(cfg)
    assert len(model.diffusion.block.layers) == 1
    two = _eager_seeds(small_config()).diffusion.block.state_dict()
    assert set(model.diffusion.block.state_dict()) < set(two)
    assert int(_graph_equals_dense_forward(model)["diffusion_wanted"]) > 0
    with pytest.raises(ValueError, match="diffusion_layers"):
        small_config(diffusion_layers=3)


def test_a_sparse_diffusion_spawns_its_own_3_x_3_and_an_even_lattice_beyond():
    """diffusion_sparse: the new cells more than one cell from every seed lie on even rows and columns of
    the grid, and the new cells next to a seed are all there; the graph equals the dense forward."""
    cfg = small_config(diffusion_kernel=9, diffusion_sparse=True)
    model = _eager_seeds(cfg)
    inputs = frame_inputs(cfg, random_points(np.random.default_rng(4), 80))
    dense = _graph_equals_dense_forward(model)
    with torch.no_grad():
        full = _eager_seeds(small_config(diffusion_kernel=9))(inputs)
    n = int(inputs[c.NUM_POINTS].gt(0).sum()) + int(inputs[c.HISTORY_VALID].sum()) + 1  # old tokens, sentinel
    new = dense["token_coords"][n:][dense["token_valid"][n:]]
    old = dense["token_coords"][:n][dense["token_valid"][:n]]
    gap = (new[:, None, :] - old[None, :, :]).abs().amax(dim=2).amin(dim=1)  # to the nearest old token
    far = new[gap > 1]
    assert len(far) and bool(((far % 2) == 0).all())
    assert 0 < int(dense["diffusion_wanted"]) < int(full["diffusion_wanted"])
