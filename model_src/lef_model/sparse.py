"""Export-clean operations on padded sparse token sets.

A token set is (features (T, C), coords (T, 2) int64 row/col, valid (T,) bool) on a grid of
(rows, cols) cells. T may be data-dependent inside the graph (the model's sets hold only occupied cells
and one invalid sentinel); where a lookup finds nothing it returns the index T, which points at a zero
row appended by `pad_rows`. Dense maps hold integer indices only.
"""

from __future__ import annotations

import torch
from torch import Tensor


def pick(cond: Tensor, a: Tensor, b: int | Tensor) -> Tensor:
    """torch.where(cond, a, b) for integer a and b, as arithmetic: onnxruntime's Where costs ~3x a
    multiply-add of the same size (exact for integers; not for floats, where NaN * 0 is NaN)."""
    return b + (a - b) * cond.to(a.dtype)


def with_sentinel(cells: Tensor) -> tuple[Tensor, Tensor]:
    """Flat cells (n,) -> the cells and one invalid sentinel (cell 0) after them, (n + 1,), with their
    validity: every token set of the model ends so, which keeps it from ever being empty."""
    out = torch.cat([cells, cells.new_zeros(1)])
    return out, torch.arange(out.shape[0], device=cells.device) < cells.shape[0]


def cell_ids(coords: Tensor, valid: Tensor, cols: int, n_cells: int) -> Tensor:
    """(T,) flat cell index row * cols + col; invalid tokens get the trash cell n_cells."""
    return pick(valid, coords[:, 0] * cols + coords[:, 1], n_cells)


def index_map(ids: Tensor, n_cells: int) -> Tensor:
    """Dense (n_cells + 2,) map cell -> token index, T where empty.

    Valid ids must be unique. Slot n_cells is the trash cell invalid tokens write to; both trailing
    slots are reset to T, so lookups of the trash cell or of `n_cells + 1` (out of range) find nothing.
    """
    t = ids.shape[0]
    empty = torch.full((n_cells + 2,), t, dtype=torch.int64, device=ids.device)
    written = empty.scatter(0, ids, torch.arange(t, device=ids.device))
    return torch.cat([written[:n_cells], empty[n_cells:]])


def lookup(index: Tensor, rows: Tensor, cols: Tensor, shape: tuple[int, int]) -> Tensor:
    """Token index at integer cells (any shape); cells outside the grid find nothing."""
    h, w = shape
    inside = (rows >= 0) & (rows < h) & (cols >= 0) & (cols < w)
    flat = pick(inside, rows * w + cols, h * w + 1)
    return take(index, flat)


def mask_rows(x: Tensor, valid: Tensor) -> Tensor:
    """Zero the rows of invalid tokens (x must be finite; a multiply is far cheaper than Where in ORT)."""
    return x * valid.reshape(valid.shape + (1,) * (x.dim() - valid.dim())).to(x.dtype)


def pad_rows(x: Tensor) -> Tensor:
    """(T, C) -> (T + 1, C) with a zero row at index T, for lookups that find nothing."""
    return torch.cat([x, x.new_zeros(1, x.shape[1])])


def take(x: Tensor, idx: Tensor) -> Tensor:
    """Rows of x (n, ...) at integer indices of any shape: (*idx.shape, ...). Exports as one Gather."""
    return torch.index_select(x, 0, idx.reshape(-1)).reshape(idx.shape + x.shape[1:])


def take_rows(x: Tensor, idx: Tensor) -> Tensor:
    """Rows of x (T, C) at idx, where index T (nothing found) gives a zero row."""
    return take(pad_rows(x), idx)


def select_cells(counts: Tensor, capacity: int, most: int) -> Tensor:
    """Indices of the `capacity` cells with the highest counts, ties broken by lower cell index first;
    cells of count 0 are not wanted (fewer come back where fewer are counted).

    `counts` (n,) holds integers 0..most (as float). The cells are listed count by count, most first,
    each count's cells in index order: the order of a top-k of count + a tie-breaker falling with the
    index, without its sort of n cells."""
    cells = [torch.nonzero(counts == v)[:, 0] for v in range(most, 0, -1)]
    return torch.cat(cells)[:capacity]


def downsample_cells(coords: Tensor, valid: Tensor, fine_shape: tuple[int, int], capacity: int
                     ) -> tuple[Tensor, Tensor]:
    """Coarse (stride x2) cells holding at least one valid token, at most `capacity` of them (those with
    more valid children first), then one invalid sentinel token: coords (n + 1, 2), valid (n + 1,).

    The set is only as large as the occupied cells (a data-dependent size in the graph), and the
    sentinel keeps it from ever being empty.
    """
    ch, cw = (fine_shape[0] + 1) // 2, (fine_shape[1] + 1) // 2
    n = ch * cw
    coarse = cell_ids(coords // 2, valid, cw, n)
    counts = torch.zeros(n + 1, device=coords.device).scatter_add(0, coarse, valid.to(torch.float32))
    counts = counts[:n]
    idx, keep = with_sentinel(select_cells(counts, capacity, 4))  # 2 x 2 children at most
    return torch.stack([idx // cw, idx % cw], dim=1), keep


def window_slots(coords: Tensor, valid: Tensor, shape: tuple[int, int], window: int, shift: int,
                 set_size: int) -> tuple[Tensor, Tensor, int]:
    """Assign tokens to attention sets: windows of window x window cells, shifted by `shift` cells.

    Tokens are sorted by window, then row-major inside it, and cut into consecutive sets of
    `set_size`. The windows are visited row by row, alternately left to right and right to left, so
    consecutive windows are always neighbours: a set holds the tokens of one window, or the end of one
    and the start of its neighbour. No slot is padding except at the very end, so the attention runs on
    ceil(T / set_size) sets however the tokens fall. Returns each token's slot (T,) in
    [0, n_sets * set_size) (invalid tokens: the trash slot n_sets * set_size), the token of each slot
    (n_sets * set_size,) (T where empty), and n_sets.
    """
    t = coords.shape[0]
    win_rows = (shape[0] + shift + window - 1) // window
    win_cols = (shape[1] + shift + window - 1) // window
    n_windows = win_rows * win_cols
    n_sets = (t + set_size - 1) // set_size  # operands >= 0: exports exactly (ONNX Div truncates)
    r, c = coords[:, 0] + shift, coords[:, 1] + shift
    win_row, win_col = r // window, c // window
    win_col = pick(win_row % 2 == 1, win_cols - 1 - win_col, win_col)  # the snake order
    win = pick(valid, win_row * win_cols + win_col, n_windows)
    area = window * window
    key = win * area + (r % window) * window + c % window  # invalid tokens: inside the trash window
    # A counting sort: the valid tokens' keys are unique (one token a cell), so a token's place in window
    # order is the number of valid keys below its own. The same slots as a sort of the T keys, cheaper.
    occupied = torch.zeros((n_windows + 1) * area, dtype=torch.int64, device=coords.device)
    occupied = occupied.scatter(0, key, valid.to(torch.int64))  # an invalid token writes 0: no valid key
    trash = n_sets * set_size
    slot = pick(valid, take(torch.cumsum(occupied, 0), key) - 1, trash)
    tokens = torch.arange(t, device=coords.device)  # each slot's token; the invalid ones land on the trash
    slot_token = torch.full((trash + 1,), t, dtype=torch.int64, device=coords.device).scatter(0, slot, tokens)
    return slot, slot_token[:trash], n_sets


def sinusoid(x: Tensor, dim: int, max_period: float) -> Tensor:
    """(...,) -> (..., dim) sin/cos of x at angular frequencies geometric from 1 to 1 / max_period."""
    half = dim // 2
    freqs = torch.exp(-torch.arange(half, device=x.device, dtype=torch.float32)
                      * (torch.log(torch.tensor(max_period)) / max(half - 1, 1)))
    angles = x.to(torch.float32)[..., None] * freqs
    return torch.cat([torch.sin(angles), torch.cos(angles)], dim=-1)
