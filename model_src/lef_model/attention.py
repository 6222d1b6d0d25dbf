"""Sparse window attention on padded token sets (paper III-D; SWFormer; sets as in DSVT)."""

from __future__ import annotations

import torch
from torch import Tensor, nn

from .sparse import sinusoid


def window_position(coords: Tensor, window: int, shift: int, dim: int) -> Tensor:
    """Sinusoidal absolute position of each token inside its window: (T, 2) -> (T, dim)."""
    inner = (coords + shift) % window
    return torch.cat([sinusoid(inner[:, 0], dim // 2, 2.0 * window),
                      sinusoid(inner[:, 1], dim // 2, 2.0 * window)], dim=1)


def set_attention(q: Tensor, keys: list[tuple[Tensor, Tensor, Tensor]], slot: Tensor, n_sets: int,
                  set_size: int, heads: int) -> Tensor:
    """Masked multi-head attention inside each set of slots.

    q (T, d); each key source is (k (T, d), v (T, d), key_valid (T,)): its tokens are placed in the same
    slots as the queries and attend only within their set, to valid keys. slot (T,) from
    `window_slots`. Returns (T, d); a query with no valid key gets 0.
    """
    t, d = q.shape
    n_slots = (n_sets + 1) * set_size
    dh = d // heads

    def to_sets(x: Tensor) -> Tensor:  # (T, C) -> (n_sets + 1, G, C)
        buf = x.new_zeros(n_slots, x.shape[1]).scatter(0, slot[:, None].expand(-1, x.shape[1]), x)
        return buf.reshape(n_sets + 1, set_size, x.shape[1])

    def heads_first(x: Tensor) -> Tensor:  # (S, G, d) -> (S, h, G, dh)
        return x.reshape(x.shape[0], set_size, heads, dh).transpose(1, 2)

    qs = heads_first(to_sets(q))
    ks, vs, masks = [], [], []
    for k, v, key_valid in keys:
        kv = to_sets(torch.cat([k, v, key_valid[:, None].to(k.dtype)], dim=1))
        ks.append(heads_first(kv[..., :d]))
        vs.append(heads_first(kv[..., d:2 * d]))
        masks.append(kv[..., 2 * d] > 0.5)  # (S, G)
    k_all, v_all, mask = torch.cat(ks, dim=2), torch.cat(vs, dim=2), torch.cat(masks, dim=1)
    scores = qs @ k_all.transpose(-1, -2) / dh**0.5  # (S, h, G, G * sources)
    scores = torch.where(mask[:, None, None, :], scores, torch.full_like(scores, -1e4))
    attn = torch.softmax(scores, dim=-1)
    attn = torch.where(mask[:, None, None, :], attn, torch.zeros_like(attn))
    out = (attn @ v_all).transpose(1, 2).reshape(n_slots, d)  # (S * G, d)
    return out[slot]


class WindowAttentionLayer(nn.Module):
    """Pre-norm transformer layer: window attention on the token set, then an MLP, both residual.

    With a memory (cross / mix attention) the keys and values come from the memory tokens, or from both.
    """

    def __init__(self, dim: int, heads: int, ffn_ratio: int, keys: str = "self") -> None:
        super().__init__()
        self.heads, self.keys = heads, keys
        self.norm1 = nn.LayerNorm(dim)
        self.qk = nn.Linear(dim, 2 * dim)
        self.v = nn.Linear(dim, dim)
        self.memory_kv = nn.Linear(dim, 2 * dim) if keys in ("cross", "mix") else None
        self.proj = nn.Linear(dim, dim)
        self.norm2 = nn.LayerNorm(dim)
        self.mlp = nn.Sequential(nn.Linear(dim, ffn_ratio * dim), nn.GELU(), nn.Linear(ffn_ratio * dim, dim))

    def forward(self, x: Tensor, valid: Tensor, pos: Tensor, slot: Tensor, n_sets: int, set_size: int,
                memory: Tensor | None = None, memory_valid: Tensor | None = None) -> Tensor:
        d = x.shape[1]
        h = self.norm1(x)
        q, k = self.qk(h + pos).split(d, dim=1)
        v = self.v(h)  # values carry no position
        sources = []
        if self.keys in ("self", "mix"):
            sources.append((k, v, valid))
        if self.memory_kv is not None:
            mk, mv = self.memory_kv(memory).split(d, dim=1)
            sources.append((mk + pos, mv, memory_valid & valid))
        att = set_attention(q, sources, slot, n_sets, set_size, self.heads)
        x = x + torch.where(valid[:, None], self.proj(att), torch.zeros_like(x))
        x = x + self.mlp(self.norm2(x))
        return torch.where(valid[:, None], x, torch.zeros_like(x))
