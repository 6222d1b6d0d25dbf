"""The stride-2 dense head: every coarse cell gets its children's mean, the boxes are decoded on the coarse
grid, the per-frame graph equals the dense forward, and a stride-1 model warm-starts it."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lef_model.checkpoint import save_checkpoint
from lef_model.config import ModelConfig
from lef_model.dense_head import DenseHead, head_grid
from lef_model.model import LEF
from lef_model.sparse import cell_ids, index_map
from lef_model.train import frame_loss, initialise_from
from lef_runtime import contract as c
from model_fixtures import frame_inputs, random_points, small_config


def dense_config(**overrides) -> ModelConfig:
    return small_config(diffusion_kernel=0, head_stride=2, **overrides)


def test_each_coarse_cell_holds_the_mean_of_its_present_children_and_empty_cells_zero():
    coords = torch.tensor([[0, 0], [0, 1], [1, 1], [5, 6], [0, 0]])  # the last: the invalid sentinel
    valid = torch.tensor([True, True, True, True, False])
    x = torch.tensor([[1.0, 2.0], [3.0, 4.0], [5.0, 9.0], [7.0, -1.0], [0.0, 0.0]])
    index = index_map(cell_ids(coords, valid, 8, 64), 64)
    head = DenseHead(2, blocks=1, kernel=3)  # starts as the identity: the pooled features come out
    with torch.no_grad():
        features, cells, cell_valid, cell_index = head(x, index, (8, 8))
    assert features.shape == (16, 2) and bool(cell_valid.all())
    torch.testing.assert_close(features[0], torch.tensor([3.0, 5.0]))  # (0, 0): children (0,0) (0,1) (1,1)
    torch.testing.assert_close(features[2 * 4 + 3], torch.tensor([7.0, -1.0]))  # (2, 3): child (5, 6)
    assert float(features.abs().sum()) == pytest.approx(3 + 5 + 7 + 1)  # every other cell is zero
    assert cells[2 * 4 + 3].tolist() == [2, 3] and cell_index[: 16].tolist() == list(range(16))
    assert cell_index[16:].tolist() == [16, 16]


def test_the_head_grid_has_twice_the_cell_and_the_same_extent():
    grid = small_config().grid
    coarse = head_grid(grid, 2)
    assert coarse.voxel_size == 2 * grid.voxel_size and (coarse.rows, coarse.cols) == (grid.rows // 2,
                                                                                       grid.cols // 2)
    assert (coarse.x_min, coarse.y_max) == (grid.x_min, grid.y_max) and head_grid(grid, 1) is grid


def test_a_dense_head_needs_the_diffusion_off():
    with pytest.raises(ValueError, match="diffusion_kernel 0"):
        small_config(head_stride=2)
    with pytest.raises(ValueError, match="head_stride must be 1 or 2"):
        small_config(diffusion_kernel=0, head_stride=4)


def test_the_per_frame_graph_equals_the_dense_forward_and_reports_no_overflow():
    cfg = dense_config()
    torch.manual_seed(0)
    model = LEF(cfg).eval()
    torch.nn.init.constant_(model.heads.heatmap[-1].bias, 1.0)  # boxes above the threshold
    inputs = frame_inputs(cfg, random_points(np.random.default_rng(4), 300))
    with torch.no_grad():
        dense, step = model(inputs), model.step(inputs)
    assert bool(step[c.BOX_VALID].any()) and int(step[c.DIFFUSION_OVERFLOW]) == 0
    assert dense["head_coords"].shape[0] == cfg.grid.rows * cfg.grid.cols // 4
    for name in c.OUTPUT_NAMES:
        torch.testing.assert_close(step[name], dense[name], rtol=1e-5, atol=1e-5)
    # every box centre is a coarse cell's centre plus its regressed offset, inside the grid's extent
    boxes = step[c.BOXES][step[c.BOX_VALID]]
    g = cfg.grid
    assert bool(((boxes[:, 0] > g.x_min - 2) & (boxes[:, 0] < g.x_max + 2)).all())


def test_a_dense_model_trains_its_loss_down_on_one_frame():
    cfg = dense_config()
    torch.manual_seed(1)
    model = LEF(cfg).train()
    inputs = frame_inputs(cfg, random_points(np.random.default_rng(5), 400))
    boxes = torch.tensor([[1.0, -0.5, 0.8, 4.0, 2.0, 1.6, 0.3]])
    opt = torch.optim.Adam(model.parameters(), lr=3e-3)
    losses = []
    for _ in range(12):
        loss = frame_loss(cfg, model(inputs), boxes, torch.tensor([0]))["loss"]
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss.detach()))
    assert all(np.isfinite(losses)) and losses[-1] < 0.7 * losses[0], losses


def test_a_stride_1_checkpoint_warm_starts_the_dense_model_with_offsets_in_coarse_cells(tmp_path):
    torch.manual_seed(2)
    sparse = LEF(small_config())
    save_checkpoint(tmp_path / "sparse.pt", sparse)
    dense = LEF(dense_config())
    fresh = initialise_from(dense, tmp_path / "sparse.pt")
    assert fresh and all(name.startswith("dense.") for name in fresh)
    for name in ("heads.regression.3.weight", "heads.regression.3.bias"):
        want, got = sparse.state_dict()[name], dense.state_dict()[name]
        torch.testing.assert_close(got[:2], want[:2] / 2)
        torch.testing.assert_close(got[2:], want[2:])


def test_the_concat_join_starts_as_the_mean_of_all_four_children():
    coords = torch.tensor([[0, 0], [0, 1], [1, 1], [0, 0]])
    valid = torch.tensor([True, True, True, False])
    x = torch.tensor([[1.0, 2.0], [3.0, 4.0], [5.0, 9.0], [0.0, 0.0]])
    index = index_map(cell_ids(coords, valid, 4, 16), 16)
    with torch.no_grad():
        features = DenseHead(2, blocks=1, kernel=3, pool="concat")(x, index, (4, 4))[0]
    torch.testing.assert_close(features[0], torch.tensor([9.0 / 4, 15.0 / 4]))
    assert float(features[1:].abs().sum()) == 0.0
    with pytest.raises(ValueError, match="dense_pool"):
        dense_config(dense_pool="max")
