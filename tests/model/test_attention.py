"""Window grouping and masked set attention against a naive per-window loop."""

from __future__ import annotations

import numpy as np
import pytest
import torch
from lef_model.attention import GEOMETRY, WindowAttentionLayer, partition, set_attention
from lef_model.sparse import downsample_cells, window_slots


def _naive(q, k, v, coords, valid, window, shift, set_size, heads):
    """Windows row by row in a snake (odd window rows right to left), tokens row-major inside each; the
    whole sequence cut into consecutive sets of set_size, and full attention inside each set. Also the
    key moments per head: sum_j a_ij of d, d_r^2, d_r d_c, d_c^2 with d = (c_j - c_i) / window."""
    t, d = q.shape
    dh = d // heads
    out = torch.zeros(t, d)
    moments = torch.zeros(t, GEOMETRY * heads)
    r, c = coords[:, 0] + shift, coords[:, 1] + shift

    def order(i):
        wr, wc = int(r[i]) // window, int(c[i]) // window
        return (wr, -wc if wr % 2 else wc, int(r[i]) % window, int(c[i]) % window)

    members = sorted((i for i in range(t) if valid[i]), key=order)
    for s in range(0, len(members), set_size):
        idx = torch.tensor(members[s:s + set_size])
        for h in range(heads):
            sl = slice(h * dh, (h + 1) * dh)
            att = torch.softmax(q[idx, sl] @ k[idx, sl].T / dh**0.5, dim=-1)
            out[idx, sl] = att @ v[idx, sl]
            diff = (coords[idx][None, :, :] - coords[idx][:, None, :]).float() / window  # (n, n, 2): j - i
            dr, dc = diff[..., 0], diff[..., 1]
            for m, term in enumerate((dr, dc, dr * dr, dr * dc, dc * dc)):
                moments[idx, GEOMETRY * h + m] = (att * term).sum(dim=1)
    return out, moments


@pytest.mark.parametrize("shift,set_size", [(0, 100), (5, 100), (0, 7), (5, 16)])
def test_set_attention_equals_a_naive_loop_over_the_window_order(shift, set_size):
    """Sparse tokens in 10 x 10 windows (regular and shifted, in sets of 7 to 100) match the loop."""
    rng = np.random.default_rng(shift + set_size)
    shape, t, d, heads = (37, 43), 400, 16, 2
    cells = rng.choice(shape[0] * shape[1], 300, replace=False)
    coords = np.zeros((t, 2), np.int64)
    coords[:300] = np.stack([cells // shape[1], cells % shape[1]], 1)
    coords[300:] = rng.integers(0, 30, (100, 2))  # padded slots with garbage coordinates
    valid = np.zeros(t, bool)
    valid[:300] = True
    perm = rng.permutation(t)
    coords, valid = torch.from_numpy(coords[perm]), torch.from_numpy(valid[perm])
    q, k, v = (torch.from_numpy(rng.normal(size=(t, d)).astype(np.float32)) for _ in range(3))
    slot, slot_token, n_sets = window_slots(coords, valid, shape, 10, shift, set_size)
    want, want_moments = _naive(q, k, v, coords, valid, 10, shift, set_size, heads)
    picks = slot_token.clamp(max=t - 1)
    q, k, v = (x[picks] for x in (q, k, v))  # into their slots
    for self_keys in (True, False):  # the keys are the queries' own tokens: the weight mask is redundant
        got = set_attention(q, [(k, v, valid)], slot, slot_token, n_sets, set_size, heads, self_keys)
        assert torch.allclose(got[valid], want[valid], atol=1e-5)
    offset = partition(coords, valid, shape, 10, shift, set_size, d).offset
    got = set_attention(q, [(k, v, valid)], slot, slot_token, n_sets, set_size, heads, True, offset)
    assert got.shape == (t, d + GEOMETRY * heads)
    assert torch.allclose(got[valid, :d], want[valid], atol=1e-5)
    assert torch.allclose(got[valid, d:], want_moments[valid], atol=1e-4)


def test_every_valid_token_gets_its_own_slot_and_no_slot_is_padding_before_the_last_set():
    """A fully occupied grid: slots of valid tokens are unique, below the trash slot, and fill the
    slots from the first on; consecutive sets step between neighbouring windows only."""
    shape = (30, 30)
    rows, cols = np.meshgrid(np.arange(30), np.arange(30), indexing="ij")
    coords = torch.from_numpy(np.stack([rows.ravel(), cols.ravel()], 1))
    valid = torch.ones(900, dtype=torch.bool)
    for shift in (0, 5):
        slot, slot_token, n_sets = window_slots(coords, valid, shape, 10, shift, 32)
        assert len(torch.unique(slot)) == 900
        assert int(slot.max()) < n_sets * 32
        assert torch.equal(slot_token[slot], torch.arange(900))
        assert n_sets == -(-900 // 32) and torch.equal(torch.sort(slot).values, torch.arange(900))
        wins = (coords[slot_token[:900]] + shift) // 10  # window (row, col) of each slot in order
        step = (wins[1:] - wins[:-1]).abs().sum(dim=1)
        assert int(step.max()) == 1  # the next token is in the same window or a neighbouring one


def test_query_without_valid_keys_gets_zero():
    """Masking by key validity: a set whose keys are all invalid returns zeros, not NaN."""
    coords = torch.tensor([[0, 0], [0, 1]])
    valid = torch.tensor([True, True])
    slot, slot_token, n_sets = window_slots(coords, valid, (10, 10), 10, 0, 4)
    q = torch.ones(4, 4)  # one set of 4 slots
    out = set_attention(q, [(q, q, torch.tensor([False, False]))], slot, slot_token, n_sets, 4, 1,
                        self_keys=False)
    assert torch.equal(out, torch.zeros(2, 4))


def test_with_geometry_a_layer_tells_a_row_of_tokens_from_a_column_without_it_cannot():
    """Eight tokens with the same features, along a row or along a column: the values carry no position,
    so a layer without geometry gives every token the same output either way (the orientation of an
    object is invisible to it); with the key moments the two arrangements differ."""
    torch.manual_seed(0)
    d, window = 16, 10
    row = torch.stack([torch.full((8,), 4), torch.arange(1, 9)], dim=1)
    column = row.flip(1)
    valid = torch.ones(8, dtype=torch.bool)
    x = torch.randn(1, d).expand(8, d)
    for geometry in (False, True):
        layer = WindowAttentionLayer(d, 2, 2, geometry=geometry)
        if geometry:
            torch.nn.init.normal_(layer.geometry.weight)
        outs = [layer(x, valid, partition(cells, valid, (10, 10), window, 0, 16, d))
                for cells in (row, column)]
        differ = not torch.allclose(outs[0].sort(dim=0).values, outs[1].sort(dim=0).values, atol=1e-5)
        assert differ == geometry


@pytest.mark.parametrize("keys", ["self", "mix"])
def test_a_layer_on_the_restricted_partition_gives_its_tokens_what_the_full_one_gives(keys):
    """Partition.restrict keeps some sets (and adds an empty one): the layer run on their tokens alone
    gives each of them exactly its output on the whole set, since attention stays inside a set."""
    torch.manual_seed(1)
    d, t = 16, 150
    coords = torch.stack([torch.randint(0, 40, (t,)), torch.randint(0, 40, (t,))], dim=1)
    coords = torch.unique(coords, dim=0)
    t = coords.shape[0]
    valid = torch.ones(t, dtype=torch.bool)
    valid[-1] = False  # a sentinel, as the token sets have
    x, memory = torch.randn(t, d), torch.randn(t, d)
    has = torch.rand(t) < 0.1
    layer = WindowAttentionLayer(d, 2, 2, keys=keys, geometry=True)
    torch.nn.init.normal_(layer.geometry.weight)
    part = partition(coords, valid, (40, 40), 10, 0, 8, d)
    keep = torch.zeros(part.n_sets, dtype=torch.bool)
    keep[::3] = True
    sub, rows = part.restrict(keep)
    assert sub.n_sets == int(keep.sum()) + 1 and rows.shape == (sub.n_sets * 8,)
    full = layer(x, valid, part, memory, has)
    padded = lambda a: torch.cat([a, a[:1] * 0])  # noqa: E731  (row t: the empty slots)
    out = layer(padded(x)[rows], padded(valid)[rows], sub, padded(memory)[rows], padded(has)[rows])
    real = rows < t
    in_kept = part.slot_token.reshape(-1, 8)[keep].reshape(-1)
    assert set(rows[real].tolist()) == set(in_kept[in_kept < t].tolist())  # every token of the kept sets
    torch.testing.assert_close(out[real], full[rows[real]], atol=1e-5, rtol=1e-5)
    assert (out[~real] == 0).all()


def test_the_coarse_cells_are_those_with_most_children_first_then_by_index_up_to_the_capacity():
    """downsample_cells against a plain sort: the occupied stride-2 cells by their count of valid children,
    most first, ties by lower cell index; the capacity cuts the last of that order; a sentinel ends it."""
    rng = np.random.default_rng(3)
    fine, t = (21, 17), 150
    cells = rng.choice(fine[0] * fine[1], t, replace=False)
    coords = torch.from_numpy(np.stack([cells // fine[1], cells % fine[1]], 1))
    valid = torch.from_numpy(rng.random(t) < 0.8)
    cw = (fine[1] + 1) // 2
    parent = (coords[:, 0] // 2 * cw + coords[:, 1] // 2)[valid].tolist()
    counts = {p: parent.count(p) for p in set(parent)}
    want = sorted(counts, key=lambda p: (-counts[p], p))
    assert max(counts.values()) > 1 and len(set(counts.values())) > 1  # ties and counts to sort by
    for capacity in (len(want) + 5, len(want), 7):
        got, keep = downsample_cells(coords, valid, fine, capacity)
        n = min(capacity, len(want))
        assert torch.equal(keep, torch.arange(n + 1) < n)
        assert (got[:n, 0] * cw + got[:n, 1]).tolist() == want[:n]
