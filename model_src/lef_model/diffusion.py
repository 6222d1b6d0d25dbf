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
from .sparse import lookup, take

SHARPNESS = 50.0  # per unit of foreground logit: how sharply a shared cell follows its best seed


def diffusion_offsets(kernel: int) -> list[tuple[int, int]]:
    """The (row, col) offsets of the k x k neighbourhood a seed spawns, row-major."""
    half = kernel // 2
    return [(r, c) for r in range(-half, half + 1) for c in range(-half, half + 1)]


class Diffusion(nn.Module):
    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.offsets = diffusion_offsets(cfg.diffusion_kernel)
        self.offset = nn.Parameter(torch.zeros(len(self.offsets), cfg.d_model))
        nn.init.normal_(self.offset, std=0.02)
        self.block = Block(cfg, cfg.diffusion_layers)

    def cells(self, coords: Tensor, valid: Tensor, index: Tensor, seg_logits: Tensor
              ) -> tuple[Tensor, Tensor, tuple[Tensor, Tensor, Tensor], Tensor]:
        """The seeds and the new cells: the confident seed tokens (F,), best first, the kept new cells
        (n, 2), and every candidate that reaches a kept new cell as (candidate (m,) = seed * k^2 + offset,
        its new cell in [0, n) (m,), its weight (m,)), then the count of wanted new cells (1,) before the
        capacity cut (more than `diffusion_capacity`: an overflow). The weights of a cell's candidates sum
        to 1, and each cell's candidates are one run, most confident seed first.

        Only what reaches the output is built: the seeds below the foreground threshold (a suffix of the
        top-k, which sorts best first) and the candidates of the cells the capacity cuts are dropped
        before any feature is gathered for them."""
        cfg, g = self.cfg, self.cfg.grid
        k, t = len(self.offsets), coords.shape[0]  # k: offsets a seed spawns
        n_seeds = cfg.diffusion_seeds
        fg = torch.where(valid, torch.sigmoid(seg_logits), torch.full_like(seg_logits, -1.0))
        top, seed = torch.topk(torch.cat([fg, fg.new_full((n_seeds,), -1.0)]), n_seeds)  # best first
        seed = take(seed, torch.nonzero(top > cfg.foreground_threshold)[:, 0])  # (F,) all < t
        dr, dc = torch.tensor(self.offsets, dtype=torch.int64, device=coords.device).T  # (k,) each
        rows = take(coords[:, 0], seed)[:, None] + dr  # (F, k^2)
        cols = take(coords[:, 1], seed)[:, None] + dc
        inside = (rows >= 0) & (rows < g.rows) & (cols >= 0) & (cols < g.cols)
        empty = lookup(index, rows, cols, (g.rows, g.cols)) >= t
        if cfg.diffusion_sparse:  # beyond its own 3 x 3, a seed spawns only the cells of even row and column
            near = (dr.abs() <= 1) & (dc.abs() <= 1)
            empty = empty & (near | ((rows % 2 == 0) & (cols % 2 == 0)))
        wanted = torch.nonzero((inside & empty).reshape(-1))[:, 0]  # candidates (w,)
        cell = (rows * g.cols + cols).reshape(-1)[wanted]
        # Sorted by (cell, candidate): each run of equal cells is one new cell, its first candidate the
        # most confident seed's; the cells are kept best seed first under the capacity.
        order = torch.argsort(cell * wanted.shape[0] + torch.arange(wanted.shape[0], device=cell.device))
        ordered = cell[order]
        first = torch.cat([torch.ones_like(ordered[:1], dtype=torch.bool), ordered[1:] != ordered[:-1]])
        run = torch.cumsum(first.to(torch.int64), 0) - 1  # (w,) the new cell of each sorted candidate
        leader = order[torch.nonzero(first)[:, 0]]  # (u,) the first candidate of each cell
        count = leader.shape[0] + torch.zeros(1, dtype=torch.int64, device=cell.device)
        by_seed = torch.argsort(leader)  # the cells, best seed first
        places = torch.arange(by_seed.shape[0], device=cell.device)
        rank = torch.empty_like(by_seed).scatter(0, by_seed, places)  # (u,) each cell's place in that order
        kept = leader[by_seed][: cfg.diffusion_capacity]
        new_cell = cell[kept]
        target = take(rank, run)
        reach = torch.nonzero(target < cfg.diffusion_capacity)[:, 0]  # the sorted candidates of kept cells
        target = take(target, reach)
        candidate = take(take(wanted, order), reach)
        # A cell reached by several seeds takes a blend of their proposals, weighted by
        # exp(SHARPNESS * (logit - the best logit)): in effect the most confident seed's, but two seeds
        # whose scores are equal to 1e-7 (as often happens a few cells apart) blend evenly instead of
        # swapping with another library's rounding.
        logit = take(seg_logits, take(seed, candidate // k))
        best = take(take(seg_logits, take(seed, take(wanted, kept) // k)), target)  # its leader's
        weight = torch.exp(SHARPNESS * (logit - best))
        total = weight.new_zeros(kept.shape[0]).index_add(0, target, weight)
        weight = weight / take(total, target)
        new_coords = torch.stack([new_cell // g.cols, new_cell % g.cols], dim=1)
        return seed, new_coords, (candidate, target, weight), count

    def forward(self, x: Tensor, coords: Tensor, valid: Tensor, index: Tensor, seg_logits: Tensor
                ) -> tuple[Tensor, Tensor, Tensor, Tensor]:
        """(T, d) tokens -> the union (T + n, d) with its coords (T + n, 2) and validity, and the wanted
        count (1,). The first T rows are the old tokens (the seeds refined), then the n new ones."""
        cfg = self.cfg
        k2 = len(self.offsets)
        seed, new_coords, (candidate, target, weight), count = self.cells(coords, valid, index, seg_logits)
        seed_x = take(x, seed)
        proposal = take(seed_x, candidate // k2) + take(self.offset, candidate % k2)
        n_seeds, n_new = seed.shape[0], new_coords.shape[0]
        # Each kept cell's candidates are one run in this order (`cells`): onnxruntime 1.32 spreads a
        # ScatterND "add" over its intra-op threads, and two threads adding to one row at once can lose an
        # update; with one run per row only a run cut by a thread's block boundary is summed in two parts,
        # which changes the last bits from run to run (docs/reliability.md).
        new_x = x.new_zeros(n_new, x.shape[1]).index_add(0, target, proposal * weight[:, None])
        # the seeds, the new cells and one invalid sentinel, so that the set is never empty
        sub_coords = torch.cat([take(coords, seed), new_coords, new_coords.new_zeros(1, 2)])
        sub_valid = torch.arange(n_seeds + n_new + 1, device=x.device) < n_seeds + n_new
        sub_x = torch.cat([seed_x, new_x, new_x.new_zeros(1, x.shape[1])])
        level = Level(sub_coords, sub_valid, cfg.stride_shape(0), cfg, shifted=cfg.diffusion_layers > 1)
        out = self.block(sub_x, level)
        x = x.index_copy(0, seed, out[:n_seeds])
        union_x = torch.cat([x, out[n_seeds:n_seeds + n_new]])
        union_coords = torch.cat([coords, new_coords])
        union_valid = torch.cat([valid, valid.new_ones(n_new)])
        return union_x, union_coords, union_valid, count
