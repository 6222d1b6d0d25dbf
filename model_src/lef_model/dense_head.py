"""The dense head at stride 2 (ModelConfig.head_stride = 2): the box head on every cell of a 2x coarser
grid, in place of the voxel diffusion and the sparse head at stride 1.

A vehicle's centre cell often holds no point. The diffusion gave such cells tokens (candidates around
the confident foreground, sorted, blended, then a window block over them), which cost about half of
the graph on a CPU and had a capacity that dense real frames overflowed. Here the late-stage stride-1
tokens are averaged into their 2 x 2 parent cell of a dense (rows / 2) x (cols / 2) grid, every cell
(empty ones zero), and a few depthwise-separable residual convolutions spread them into the empty cells
(each k x k block reaches (k // 2) * 0.64 m farther at the default grid). Every cell then has features,
so no centre lacks a token, nothing is cut, and the convolutions run as dense kernels that onnxruntime
spreads over its threads. The head's cells are a token set like any other (coords, valid, index), so
the heads, their decoding, the top-M and the training targets are the stride-1 ones on the coarser grid.
"""

from __future__ import annotations

from dataclasses import replace

import torch
from lef_runtime.contract import Grid
from torch import Tensor, nn

from .sparse import take_rows


def head_grid(grid: Grid, stride: int) -> Grid:
    """The grid the boxes are decoded on: the same extent at `stride` times the pillar size."""
    return grid if stride == 1 else replace(grid, voxel_size=grid.voxel_size * stride)


class DenseBlock(nn.Module):
    """x + pointwise(GELU(depthwise k x k (x))), on (1, d, H, W); the pointwise layer zero at first, so a
    block starts as the identity."""

    def __init__(self, dim: int, kernel: int) -> None:
        super().__init__()
        self.depthwise = nn.Conv2d(dim, dim, kernel, padding=kernel // 2, groups=dim)
        self.project = nn.Conv2d(dim, dim, 1)
        nn.init.zeros_(self.project.weight)
        nn.init.zeros_(self.project.bias)

    def forward(self, x: Tensor) -> Tensor:
        return x + self.project(nn.functional.gelu(self.depthwise(x)))


class DenseHead(nn.Module):
    """Stride-1 tokens -> the features of every stride-2 cell, (H * W, d), row-major, with the cells'
    coords (H * W, 2), validity (all true) and index map (the identity).

    pool "mean": a cell holds the mean of its present children. "concat": a linear layer of its four
    children side by side (absent ones zero), so the cell keeps which child saw what; it starts as the
    mean of the four."""

    def __init__(self, dim: int, blocks: int, kernel: int, pool: str = "mean") -> None:
        super().__init__()
        self.blocks = nn.Sequential(*(DenseBlock(dim, kernel) for _ in range(blocks)))
        self.join = None
        if pool == "concat":
            self.join = nn.Linear(4 * dim, dim)
            with torch.no_grad():
                self.join.weight.copy_(torch.cat([torch.eye(dim) / 4] * 4, dim=1))
                self.join.bias.zero_()

    def forward(self, x: Tensor, index: Tensor, shape: tuple[int, int]
                ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """x (T, d) stride-1 tokens (invalid rows zero), index (rows * cols + 2,) their stride-1 map (T
        where empty) on a grid of `shape` (rows, cols), both even."""
        rows, cols = shape
        h, w, d = rows // 2, cols // 2, x.shape[1]
        t = x.shape[0]
        # each coarse cell's 4 children, read off the dense stride-1 map: (4, h * w) token indices; four
        # slabs added (onnxruntime's ReduceSum over the middle axis of (h * w, 4, d) took 3x as long)
        child = index[: rows * cols].reshape(h, 2, w, 2).permute(1, 3, 0, 2).reshape(4, h * w)
        present = (child < t).to(x.dtype).sum(dim=0)[:, None]  # (h * w, 1)
        slabs = take_rows(x, child)  # (4, h * w, d)
        if self.join is None:
            pooled = (slabs[0] + slabs[1] + slabs[2] + slabs[3]) / present.clamp(min=1.0)  # empty cells: 0
        else:
            pooled = self.join(torch.cat([slabs[0], slabs[1], slabs[2], slabs[3]], dim=1))
        dense = self.blocks(pooled.T.reshape(1, d, h, w)).reshape(d, h * w).T  # (h * w, d)
        cell = torch.arange(h * w, device=x.device)
        coords = torch.stack([cell // w, cell % w], dim=1)
        valid = torch.ones(h * w, dtype=torch.bool, device=x.device)
        head_index = torch.cat([cell, cell.new_full((2,), h * w)])  # the sparse.index_map layout
        return dense, coords, valid, head_index
