"""Order-insensitive comparison of two runs of the graph (onnxruntime against torch, or a loop against a
reference). Top-M and top-K selections may order near-equal scores differently in two libraries, so
boxes are matched by label and value, and history tokens by their cell, before values are compared."""

from __future__ import annotations

from collections.abc import Mapping

import numpy as np
from lef_runtime import contract as c
from lef_runtime.geometry import wrap_angle

TIE_SCORE = 1e-5  # two scores this close are a tie that another library's rounding may break either way
TIE_DISTANCE_M = 1.0  # the decoded centres of two neighbouring tokens' boxes


def box_differences(got: Mapping[str, np.ndarray], want: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Match valid boxes greedily (highest reference score first, same label, closest values).

    Returns max |box diff| over the position and size ("boxes", metres), max |heading diff| ("headings",
    radians, wrapped), max |score diff| over matched pairs, and `unmatched_box_score`: the highest score
    of a box present in only one of the two (0 if none), leaving out those that sit at one of the graph's
    decisions, which near-equal values may take either way:
    - the other side's top-M cut: its M boxes are all valid and this box scores at most its lowest;
    - a local-maximum tie: the same side has a box of the same label within TIE_DISTANCE_M whose score
      is equal to within TIE_SCORE (two neighbouring tokens; the other library found one a hair higher).
    A box at the validity threshold is on one side only too; that one stays counted, and the bound
    (0.051) admits it. The heading is atan2 of two regressed values; for a round object both are near
    zero and the heading is ill-conditioned, so it gets its own bound.
    """
    gv, wv = got[c.BOX_VALID], want[c.BOX_VALID]
    gb, gs, gl = got[c.BOXES][gv], got[c.SCORES][gv], got[c.LABELS][gv]
    wb, ws, wl = want[c.BOXES][wv], want[c.SCORES][wv], want[c.LABELS][wv]
    delta = wb[:, None, :].astype(np.float64) - gb[None].astype(np.float64)  # (W, G, 7)
    cost = np.maximum(np.maximum(np.abs(delta[..., :6]).max(-1), np.abs(wrap_angle(delta[..., 6]))),
                      np.abs(ws[:, None].astype(np.float64) - gs[None]))  # (W, G); headings wrapped
    cost[wl[:, None] != gl[None]] = np.inf
    used = np.zeros(len(gb), bool)
    alone = np.zeros(len(wb), bool)  # reference boxes with no match
    box_diff = heading_diff = score_diff = 0.0
    for i in np.argsort(-ws, kind="stable"):
        row = np.where(used, np.inf, cost[i]) if len(gb) else np.array([np.inf])
        j = int(np.argmin(row))
        if not np.isfinite(row[j]) or row[j] > 1.0:  # nothing close: present in the reference only
            alone[i] = True
            continue
        used[j] = True
        box_diff = max(box_diff, float(np.abs(wb[i, :6].astype(np.float64) - gb[j, :6]).max()))
        heading_diff = max(heading_diff, abs(float(wrap_angle(float(wb[i, 6]) - float(gb[j, 6])))))
        score_diff = max(score_diff, float(abs(float(ws[i]) - float(gs[j]))))
    unmatched = max(_unexcused(wb, ws, wl, alone, gs, bool(gv.all())),
                    _unexcused(gb, gs, gl, ~used, ws, bool(wv.all())))
    return {"boxes": box_diff, "headings": heading_diff, "scores": score_diff,
            "unmatched_box_score": unmatched}


def _unexcused(boxes: np.ndarray, scores: np.ndarray, labels: np.ndarray, alone: np.ndarray,
               other_scores: np.ndarray, other_full: bool) -> float:
    """The highest score among one side's unmatched boxes that no decision boundary explains."""
    worst = 0.0
    for i in np.flatnonzero(alone):
        if other_full and len(other_scores) and scores[i] <= other_scores.min() + TIE_SCORE:
            continue  # cut by the other side's top-M
        twin = ((labels == labels[i]) & (np.abs(scores - scores[i]) <= TIE_SCORE)
                & (np.hypot(*(boxes[:, :2] - boxes[i, :2]).T) <= TIE_DISTANCE_M))
        twin[i] = False
        if twin.any():
            continue  # a local-maximum tie
        worst = max(worst, float(scores[i]))
    return worst


def history_differences(got: Mapping[str, np.ndarray], want: Mapping[str, np.ndarray],
                        feature_key: str = c.NEXT_HISTORY_FEATURES, coord_key: str = c.NEXT_HISTORY_COORDS,
                        valid_key: str = c.NEXT_HISTORY_VALID) -> dict[str, float]:
    """Match valid history tokens by cell: max |feature diff| over common cells, and the number of cells
    kept by only one side (tokens whose foreground score sits at the threshold)."""

    def by_cell(out: Mapping[str, np.ndarray]) -> dict[tuple[int, int], np.ndarray]:
        valid = out[valid_key]
        return {(int(r), int(q)): f for (r, q), f in zip(out[coord_key][valid], out[feature_key][valid],
                                                         strict=True)}

    g, w = by_cell(got), by_cell(want)
    common = g.keys() & w.keys()
    diff = max((float(np.abs(g[k].astype(np.float64) - w[k]).max()) for k in common), default=0.0)
    return {"history_features": diff, "history_cells_differing": float(len(g.keys() ^ w.keys()))}


def output_differences(got: Mapping[str, np.ndarray], want: Mapping[str, np.ndarray]) -> dict[str, float]:
    """Every difference measure between two frames' graph outputs (see the two functions above)."""
    return box_differences(got, want) | history_differences(got, want)
