"""SWFormer-style sparse window backbone: window transformer blocks at strides 1, 2, 4, ..., strided
sparse downsampling, and top-down multi-scale fusion back to stride 1."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .attention import WindowAttentionLayer, partition
from .config import ModelConfig
from .sparse import cell_ids, downsample_cells, index_map, lookup, mask_rows, take, take_rows

LOCAL_CONV_LEVEL = 2  # LocalConv runs on the stride-4 tokens (1.28 m cells: a 5 x 5 kernel spans 6.4 m)


class Level:
    """A token set at one stride with its lookup map and its two window partitions (plain values)."""

    def __init__(self, coords: Tensor, valid: Tensor, shape: tuple[int, int], cfg: ModelConfig,
                 shifted: bool = True) -> None:
        """shifted=False: the regular partition alone (a one-layer Block needs no other)."""
        self.coords, self.valid, self.shape = coords, valid, shape
        n = shape[0] * shape[1]
        self.index = index_map(cell_ids(coords, valid, shape[1], n), n)
        self.partitions = [partition(coords, valid, shape, cfg.window, shift, cfg.set_size, cfg.d_model)
                           for shift in (0, cfg.window // 2)[:1 + shifted]]


class Block(nn.Module):
    """Window attention layers: the regular partition, then the shifted one (`layers` 2), or the regular
    one alone (`layers` 1)."""

    def __init__(self, cfg: ModelConfig, layers: int = 2) -> None:
        super().__init__()
        self.layers = nn.ModuleList(WindowAttentionLayer(cfg.d_model, cfg.heads, cfg.ffn_ratio,
                                                         geometry=cfg.attention_geometry)
                                    for _ in range(layers))

    def forward(self, x: Tensor, level: Level) -> Tensor:
        for layer, part in zip(self.layers, level.partitions, strict=True):
            x = layer(x, level.valid, part)
        return x


class Downsample(nn.Module):
    """Stride x2: each coarse token joins its 2 x 2 children (absent ones are 0), linear-norm."""

    def __init__(self, dim: int) -> None:
        super().__init__()
        self.proj = nn.Sequential(nn.Linear(4 * dim, dim), nn.LayerNorm(dim))

    def forward(self, x: Tensor, fine: Level, coarse: Level) -> Tensor:
        r, c = coarse.coords[:, 0:1] * 2, coarse.coords[:, 1:2] * 2  # (T2, 1)
        dr = torch.tensor([0, 0, 1, 1], device=x.device)
        dc = torch.tensor([0, 1, 0, 1], device=x.device)
        child = lookup(fine.index, r + dr, c + dc, fine.shape)  # (T2, 4)
        out = self.proj(take_rows(x, child).reshape(child.shape[0], -1))
        return mask_rows(out, coarse.valid)


class Upsample(nn.Module):
    """Top-down fusion: each fine token joins its coarse parent's features, 2d -> d, residual."""

    def __init__(self, dim: int, position: bool = False) -> None:
        super().__init__()
        self.proj = nn.Sequential(nn.Linear(2 * dim, dim), nn.LayerNorm(dim), nn.ReLU(), nn.Linear(dim, dim))
        # with `position`: one vector per place in the 2 x 2 parent (row-major), added to the first layer's
        # output, as if the input held a one-hot of the place; zero at first
        self.position = nn.Parameter(torch.zeros(4, dim)) if position else None

    def forward(self, fine_x: Tensor, coarse_x: Tensor, fine: Level, coarse: Level) -> Tensor:
        """fine_x + proj(cat[fine_x, parent's features]), the first linear layer split by input: the
        parent's part is computed on the coarse tokens and gathered (no concatenation of T rows)."""
        d = fine_x.shape[1]
        parent = lookup(coarse.index, fine.coords[:, 0] // 2, fine.coords[:, 1] // 2, coarse.shape)
        first = self.proj[0]
        pre = nn.functional.linear(fine_x, first.weight[:, :d], first.bias) \
            + take_rows(coarse_x @ first.weight[:, d:].T, parent)
        if self.position is not None:
            pre = pre + take(self.position, (fine.coords[:, 0] % 2) * 2 + fine.coords[:, 1] % 2)
        return mask_rows(fine_x + self.proj[1:](pre), fine.valid)


class LocalConv(nn.Module):
    """A dense depthwise k x k convolution over one stride's tokens, residual: the tokens are scattered
    into their BEV grid, convolved channel by channel, and read back at their cells, then a pointwise
    layer (zero at first, so a model trained without the block starts as it was).

    Window attention sees its keys' features but only their mean position and spread (set_attention's
    moments), and a set holds a window's tokens in row order; a convolution's taps are fixed offsets, so
    every token sees the shape of the outline around it (its orientation and extent)."""

    def __init__(self, dim: int, kernel: int) -> None:
        super().__init__()
        self.norm = nn.LayerNorm(dim)
        self.conv = nn.Conv2d(dim, dim, kernel, padding=kernel // 2, groups=dim)
        self.proj = nn.Linear(dim, dim)
        nn.init.zeros_(self.proj.weight)
        nn.init.zeros_(self.proj.bias)

    def forward(self, x: Tensor, level: Level) -> Tensor:
        (h, w), d = level.shape, x.shape[1]
        ids = cell_ids(level.coords, level.valid, w, h * w)  # invalid tokens: the trash cell h * w
        dense = x.new_zeros(h * w + 1, d).index_copy(0, ids, self.norm(x))[: h * w]
        conv = self.conv(dense.T.reshape(1, d, h, w)).reshape(d, h * w).T  # (h * w, d)
        y = take(torch.cat([conv, conv.new_zeros(1, d)]), ids)  # the trash cell reads zeros
        return mask_rows(x + self.proj(nn.functional.gelu(y)), level.valid)


class Backbone(nn.Module):
    """Stride-1 tokens (T, d) -> late-stage stride-1 tokens (T, d) through every stride and back."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        self.stages = nn.ModuleList(nn.ModuleList(Block(cfg) for _ in range(n)) for n in cfg.stage_blocks)
        self.down = nn.ModuleList(Downsample(cfg.d_model) for _ in cfg.coarse_capacity)
        self.up = nn.ModuleList(Upsample(cfg.d_model, cfg.upsample_position) for _ in cfg.coarse_capacity)
        self.local = LocalConv(cfg.d_model, cfg.local_conv) if cfg.local_conv else None

    def levels(self, coords: Tensor, valid: Tensor) -> list[Level]:
        """The token sets at every stride, coarser ones derived from the finer ones."""
        cfg = self.cfg
        levels = [Level(coords, valid, cfg.stride_shape(0), cfg)]
        for i, capacity in enumerate(cfg.coarse_capacity):
            fine = levels[-1]
            c, v = downsample_cells(fine.coords, fine.valid, fine.shape, capacity)
            levels.append(Level(c, v, cfg.stride_shape(i + 1), cfg))
        return levels

    def forward(self, x: Tensor, levels: list[Level]) -> Tensor:
        outs = []
        for i, blocks in enumerate(self.stages):
            if i > 0:
                x = self.down[i - 1](x, levels[i - 1], levels[i])
            for block in blocks:
                x = block(x, levels[i])
            if self.local is not None and i == LOCAL_CONV_LEVEL:
                x = self.local(x, levels[i])
            outs.append(x)
        x = outs[-1]
        for i in range(len(outs) - 2, -1, -1):
            x = self.up[i](outs[i], x, levels[i], levels[i + 1])
        return x
