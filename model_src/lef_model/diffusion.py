"""Voxel diffusion (SWFormer, section 3.3): new tokens around the predicted foreground.

A vehicle is seen as an outline: its centre cell has no token for most vehicles, so a head that runs on
the occupied cells alone places its peak on the visible side and regresses the centre from there.
Diffusion gives the empty cells of a k x k neighbourhood of each confident foreground token a token of
their own (the seed's features plus an embedding of the offset), refines them together with their seeds
in one window transformer block, and hands the union to the head.
"""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .backbone import Block, Level
from .config import ModelConfig
from .sparse import lookup, pick, take


class Diffusion(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        k = cfg.diffusion_kernel
        self.offset = nn.Parameter(torch.zeros(k * k, cfg.d_model))
        nn.init.normal_(self.offset, std=0.02)
        self.block = Block(cfg)

    def cells(self, coords: Tensor, valid: Tensor, index: Tensor, seg_logits: Tensor
              ) -> tuple[Tensor, Tensor, Tensor, Tensor, Tensor]:
        """The seeds and the new cells: seed tokens (F,), seed validity (F,), new cells (n, 2), the
        candidate each came from (n,) (seed * k^2 + offset), and the count of wanted new cells (1,)
        before the capacity cut (more than `diffusion_capacity`: an overflow)."""
        cfg, g = self.cfg, self.cfg.grid
        k, t = cfg.diffusion_kernel, coords.shape[0]
        n_seeds = cfg.diffusion_seeds
        fg = torch.where(valid, torch.sigmoid(seg_logits), torch.full_like(seg_logits, -1.0))
        top, seed = torch.topk(torch.cat([fg, fg.new_full((n_seeds,), -1.0)]), n_seeds)  # best first
        seed = seed.clamp(max=t - 1)
        seed_ok = top > cfg.foreground_threshold
        step = torch.arange(k, device=coords.device) - k // 2
        dr, dc = step.repeat_interleave(k), step.repeat(k)  # (k^2,), row-major offsets
        rows = take(coords[:, 0], seed)[:, None] + dr  # (F, k^2)
        cols = take(coords[:, 1], seed)[:, None] + dc
        n_cells = g.rows * g.cols
        inside = (rows >= 0) & (rows < g.rows) & (cols >= 0) & (cols < g.cols)
        empty = lookup(index, rows, cols, (g.rows, g.cols)) >= t
        wanted = (seed_ok[:, None] & inside & empty).reshape(-1)
        cell = pick(wanted, (rows * g.cols + cols).reshape(-1), n_cells)  # unwanted: past the grid
        # One candidate per cell: sorted by (cell, candidate), the first of each run of equal cells is
        # the one from the most confident seed (seeds come best first).
        n = cell.shape[0]
        order = torch.argsort(cell * n + torch.arange(n, device=cell.device))
        ordered = cell[order]
        first = torch.cat([ordered[:1] < n_cells, (ordered[1:] != ordered[:-1]) & (ordered[1:] < n_cells)])
        chosen = order[torch.nonzero(first)[:, 0]]
        count = chosen.shape[0] + torch.zeros(1, dtype=torch.int64, device=cell.device)
        chosen = torch.sort(chosen).values[: cfg.diffusion_capacity]  # best seeds first under the cap
        new_cell = cell[chosen]
        new_coords = torch.stack([new_cell // g.cols, new_cell % g.cols], dim=1)
        return seed, seed_ok, new_coords, chosen, count

    def forward(self, x: Tensor, coords: Tensor, valid: Tensor, index: Tensor, seg_logits: Tensor
                ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """(T, d) tokens -> the union (T + n, d) with its coords (T + n, 2) and validity, and the wanted
        count (1,). The first T rows are the old tokens (the seeds refined), then the n new ones."""
        cfg = self.cfg
        k2 = cfg.diffusion_kernel**2
        seed, seed_ok, new_coords, chosen, count = self.cells(coords, valid, index, seg_logits)
        seed_x = take(x, seed)
        new_x = take(seed_x, chosen // k2) + take(self.offset, chosen % k2)
        n_seeds, n_new = seed.shape[0], new_coords.shape[0]
        sub_coords = torch.cat([take(coords, seed), new_coords, new_coords.new_zeros(1, 2)])
        sub_valid = torch.cat([seed_ok, seed_ok.new_ones(n_new), seed_ok.new_zeros(1)])
        sub_x = torch.cat([seed_x, new_x, new_x.new_zeros(1, x.shape[1])])
        level = Level(sub_coords, sub_valid, cfg.stride_shape(0), cfg)
        out = self.block(sub_x, level)
        refined = torch.where(seed_ok[:, None], out[:n_seeds], seed_x)
        x = x.index_copy(0, seed, refined)  # repeated seeds (padding) write their unchanged row
        union_x = torch.cat([x, out[n_seeds:n_seeds + n_new]])
        union_coords = torch.cat([coords, new_coords])
        union_valid = torch.cat([valid, valid.new_ones(n_new)])
        return union_x, union_coords, union_valid, count
