"""Sparse window attention on padded token sets (paper III-D; SWFormer; sets as in DSVT)."""

from __future__ import annotations

from dataclasses import dataclass

import torch
from torch import Tensor, nn

from .sparse import mask_rows, pick, sinusoid, take, window_slots


@dataclass(frozen=True)
class Partition:
    """Tokens assigned to the attention sets of one window partition (regular or shifted)."""

    slot: Tensor  # (T,) each token's slot; invalid tokens: the trash slot n_sets * set_size
    slot_token: Tensor  # (n_sets * set_size,) each slot's token; T where empty
    n_sets: int
    set_size: int
    picks: Tensor  # (n_sets * set_size,) the token each slot reads (empty slots: the last token)
    position: Tensor  # (n_sets * set_size, d) sinusoidal in-window position of each slot's token
    offset: Tensor  # (n_sets * set_size, 2) each slot's cell (row, col) less its set's first, in windows

    def gather(self, x: Tensor) -> Tensor:
        """Token rows (T, C) -> slot rows (n_sets * set_size, C)."""
        return torch.index_select(x, 0, self.picks)

    def restrict(self, keep: Tensor) -> tuple[Partition, Tensor]:
        """The sets where keep (n_sets,) holds, and one empty set after them (so that there is always
        one), as a partition of their own tokens: token i of it is slot i. Returns it and the rows (m,) of
        those tokens in the full token set (T, the full set's "no token", for the empty slots). A layer
        run on the restricted partition gives its tokens what it gives them on the full one: attention
        stays inside a set, and the rest is per token."""
        g, t = self.set_size, self.slot.shape[0]
        sel = torch.nonzero(keep)[:, 0]
        rows = take(self.slot_token.reshape(-1, g), sel).reshape(-1)
        rows = torch.cat([rows, rows.new_full((g,), t)])  # (m,) the empty set last
        m = rows.shape[0]
        own = pick(rows < t, torch.arange(m, device=rows.device), m)  # slot = token; empty: m
        def sets(x: Tensor) -> Tensor:  # the slot rows of the kept sets, then the empty set's zeros
            c = x.shape[1]
            return torch.cat([take(x.reshape(-1, g, c), sel).reshape(-1, c), x.new_zeros(g, c)])

        position, offset = sets(self.position), sets(self.offset)
        return Partition(own, own, sel.shape[0] + 1, g, own.clamp(max=m - 1), position, offset), rows


def partition(coords: Tensor, valid: Tensor, shape: tuple[int, int], window: int, shift: int,
              set_size: int, dim: int) -> Partition:
    slot, slot_token, n_sets = window_slots(coords, valid, shape, window, shift, set_size)
    picks = slot_token.clamp(max=coords.shape[0] - 1)
    cells = torch.index_select(coords, 0, picks)
    position = window_position(cells, window, shift, dim)
    sets = cells.to(torch.float32).reshape(n_sets, set_size, 2)
    offset = ((sets - sets[:, :1]) / window).reshape(n_sets * set_size, 2)  # small numbers: exact moments
    return Partition(slot, slot_token, n_sets, set_size, picks, position, offset)


def window_position(coords: Tensor, window: int, shift: int, dim: int) -> Tensor:
    """Sinusoidal absolute position of each token inside its window: (T, 2) -> (T, dim)."""
    inner = (coords + shift) % window
    table = sinusoid(torch.arange(window, device=coords.device), dim // 2, 2.0 * window)  # (window, dim / 2)
    cells = torch.cat([table[:, None].expand(-1, window, -1), table[None].expand(window, -1, -1)], dim=2)
    return cells.reshape(window * window, dim)[inner[:, 0] * window + inner[:, 1]]  # one gather


GEOMETRY = 5  # per head: the attended keys' mean row and column offset and 3 second moments


def set_attention(q: Tensor, keys: list[tuple[Tensor, Tensor, Tensor]], slot: Tensor, slot_token: Tensor,
                  n_sets: int, set_size: int, heads: int, self_keys: bool, offset: Tensor | None = None
                  ) -> Tensor:
    """Masked multi-head attention inside each set of slots.

    q (n_sets * G, d) and each key source's k, v (n_sets * G, d) are slot rows (`Partition.gather`);
    key_valid (T,) is per token. Slots attend only within their set, to valid keys. slot (T,) and
    slot_token (n_sets * G,) from `window_slots`. Returns (T, d) per token; a valid query with no valid
    key gets 0, and the rows of invalid tokens (slot = the trash slot) are finite but meaningless: the
    caller masks them. self_keys: the first source's key_valid is the queries' own validity, so every
    valid query has a valid key (itself) and masked keys get exactly 0 weight from the softmax alone.
    Empty slots are masked as keys and nothing reads their outputs.

    offset (n_sets * G, 2): each slot's cell. With it, every head also reports where the keys it attends
    to lie: the attention-weighted mean of their row and column offsets from the query and the three
    second moments (rr, rc, cc) of those offsets, appended after the d output channels ((T, d + 5 heads)).
    The values carry no position, so without these moments a token learns its neighbours' features but not
    how they are arranged: an object's orientation is invisible to it.
    """
    t = slot.shape[0]
    d = q.shape[1]
    dh = d // heads

    def sets(x: Tensor) -> Tensor:  # (S * G, d) -> (h, S, G, dh)
        return x.reshape(n_sets * set_size, heads, dh).transpose(0, 1).reshape(heads, n_sets, set_size, dh)

    masks = [torch.cat([key_valid, key_valid.new_zeros(1)])[slot_token].reshape(n_sets, set_size)
             for _, _, key_valid in keys]
    k_all = torch.cat([sets(k) for k, _, _ in keys], dim=2)  # (h, S, G * sources, dh)
    v_all = torch.cat([sets(v) for _, v, _ in keys], dim=2)
    mask = torch.cat(masks, dim=1).to(q.dtype)[None, :, None, :]  # (1, S, 1, G * sources)
    scores = sets(q) @ k_all.transpose(-1, -2) / dh**0.5 + (mask - 1.0) * 1e4  # (h, S, G, G * sources)
    attn = torch.softmax(scores, dim=-1)
    if not self_keys:  # a query whose keys are all masked would otherwise spread its weight over them
        attn = attn * mask
    rows = slot.clamp(max=n_sets * set_size - 1)

    def per_token(x: Tensor) -> Tensor:  # (h, S * G, c) -> (T, h * c)
        return torch.index_select(x, 1, rows).transpose(0, 1).reshape(t, heads * x.shape[2])

    out = per_token((attn @ v_all).reshape(heads, n_sets * set_size, dh))
    if offset is None:
        return out
    return torch.cat([out, per_token(_moments(attn, offset, n_sets, set_size, len(keys)))], dim=1)


def _moments(attn: Tensor, offset: Tensor, n_sets: int, set_size: int, sources: int) -> Tensor:
    """(h, S, G, G * sources) attention weights and slot cells (S * G, 2) -> (h, S * G, 5): per query i,
    sum_j a_ij d_j for d = (row, col) offsets c_j - c_i, and sum_j a_ij of d_r^2, d_r d_c, d_c^2 (every
    source's keys are the same slots)."""
    c = offset.reshape(n_sets, set_size, 2)
    r, col = c[..., 0], c[..., 1]  # (S, G)
    powers = torch.stack([r, col, r * r, r * col, col * col], dim=-1)  # (S, G, 5)
    sums = attn @ torch.cat([powers] * sources, dim=1)  # (h, S, G, 5): sum_j a_ij powers_j
    total = attn.sum(dim=-1)  # (h, S, G): 1, or 0 for a query with no valid key
    sr, sc, srr, src, scc = sums.unbind(-1)
    moments = torch.stack([sr - total * r, sc - total * col, srr - 2 * r * sr + total * r * r,
                           src - r * sc - col * sr + total * r * col, scc - 2 * col * sc + total * col * col],
                          dim=-1)
    return moments.reshape(attn.shape[0], n_sets * set_size, GEOMETRY)


class WindowAttentionLayer(nn.Module):
    """Pre-norm transformer layer: window attention on the token set, then an MLP, both residual.

    With a memory (cross / mix attention) the keys and values come from the memory tokens, or from both.
    """

    def __init__(self, dim: int, heads: int, ffn_ratio: int, keys: str = "self", geometry: bool = False
                 ) -> None:
        super().__init__()
        self.heads, self.keys = heads, keys
        self.norm1 = nn.LayerNorm(dim)
        self.qk = nn.Linear(dim, 2 * dim)
        self.v = nn.Linear(dim, dim)
        self.memory_kv = nn.Linear(dim, 2 * dim) if keys in ("cross", "mix") else None
        self.proj = nn.Linear(dim, dim)
        # the heads' key moments (set_attention's offset) -> d; zero at first, so a layer trained without
        # them starts as it was
        self.geometry = nn.Linear(GEOMETRY * heads, dim) if geometry else None
        if self.geometry is not None:
            nn.init.zeros_(self.geometry.weight)
            nn.init.zeros_(self.geometry.bias)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, ffn_ratio * dim), nn.GELU(), nn.Linear(ffn_ratio * dim, dim))

    def forward(self, x: Tensor, valid: Tensor, partition: Partition, memory: Tensor | None = None,
                memory_valid: Tensor | None = None) -> Tensor:
        """The normed tokens are gathered into their slots once; q, k and v are projected there (the
        slots are the tokens in window order, so the products cost the same) and split into heads."""
        d = x.shape[1]
        h = partition.gather(self.norm1(x))  # (S * G, d)
        hp = h + partition.position
        w, b = self.qk.weight, self.qk.bias  # q and k from one parameter, computed apart: no split
        q, k = nn.functional.linear(hp, w[:d], b[:d]), nn.functional.linear(hp, w[d:], b[d:])
        v = self.v(h)  # values carry no position
        sources = []
        if self.keys in ("self", "mix"):
            sources.append((k, v, valid))
        if self.memory_kv is not None:
            mk, mv = self.memory_kv(partition.gather(memory)).split(d, dim=1)
            sources.append((mk + partition.position, mv, memory_valid & valid))
        att = set_attention(q, sources, partition.slot, partition.slot_token, partition.n_sets,
                            partition.set_size, self.heads, self_keys=self.keys in ("self", "mix"),
                            offset=partition.offset if self.geometry is not None else None)
        if self.geometry is not None:
            att, moments = att.split([d, GEOMETRY * self.heads], dim=1)
            x = x + self.geometry(moments)
        x = x + self.proj(att)  # invalid rows: finite, zeroed by the mask below
        x = x + self.mlp(self.norm2(x))
        return mask_rows(x, valid)
