"""Phantoms: the boxes on a labelled frame that lie near no labelled object (`lef eval-real`).

AP ranks boxes; it does not say how many boxes a user sees on things that are not objects. Here each box
drawn at the model's default thresholds is put in one of three bins by the BEV distance from its centre to
the nearest labelled object's centre: near one of its own class (within NEAR_M), near only objects of
other classes (a pedestrian box on a cyclist, or on a labelled object of no scored class: a barrier, a
cone, a bollard, a sign, label -1), or near none (a pole, a trunk, a wall the labels leave out: a
phantom). The labels are those `real_eval` reads, inside the model's grid and, for KITTI, the camera's
view.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

NEAR_M = 2.0  # metres, centre to centre in BEV


def near_bins(boxes: np.ndarray, labels: np.ndarray, truth_boxes: np.ndarray, truth_labels: np.ndarray
              ) -> np.ndarray:
    """(D,) int per box: 0 near a labelled object of its class, 1 near only others, 2 near none."""
    if len(boxes) == 0:
        return np.zeros(0, dtype=np.int64)
    if len(truth_boxes) == 0:
        return np.full(len(boxes), 2, dtype=np.int64)
    dist = np.linalg.norm(boxes[:, None, :2] - truth_boxes[None, :, :2], axis=2)  # (D, G)
    near = dist <= NEAR_M
    own = (near & (labels[:, None] == truth_labels[None, :])).any(axis=1)
    return np.where(own, 0, np.where(near.any(axis=1), 1, 2))


def frame_phantoms(boxes: np.ndarray, labels: np.ndarray, truth_boxes: np.ndarray, truth_labels: np.ndarray,
                   class_names: Sequence[str]) -> dict:
    """{class: {"boxes", "near_own", "near_other", "phantoms"}} of one frame's boxes."""
    bins = near_bins(boxes, labels, truth_boxes, truth_labels)
    return {name: {"boxes": int((labels == c).sum()), "near_own": int(((labels == c) & (bins == 0)).sum()),
                   "near_other": int(((labels == c) & (bins == 1)).sum()),
                   "phantoms": int(((labels == c) & (bins == 2)).sum())}
            for c, name in enumerate(class_names)}


def total_phantoms(frames: Sequence[dict]) -> dict:
    """The per-frame counts of `frame_phantoms` summed, with per class the share of boxes near an object
    of their class (None without boxes) and the phantoms per frame."""
    out = {}
    for name in frames[0] if frames else {}:
        sums = {key: sum(f[name][key] for f in frames) for key in frames[0][name]}
        sums["share_near_own"] = sums["near_own"] / sums["boxes"] if sums["boxes"] else None
        sums["phantoms_per_frame"] = sums["phantoms"] / len(frames)
        out[name] = sums
    return out


def format_phantoms(per_frame: Sequence[dict], names: Sequence[str], total: dict) -> list[str]:
    lines = [f"boxes at the default thresholds: near an object of their class / of another / of none "
             f"(phantoms), centres within {NEAR_M:g} m"]
    classes = list(total)
    lines.append(f"{'frame':<34}" + "".join(f"{c:>22}" for c in classes))
    for name, frame in [*zip(names, per_frame, strict=True), ("all", total)]:
        lines.append(f"{name:<34}" + "".join(
            f"{frame[c]['boxes']:>7}: {frame[c]['near_own']:>3} /{frame[c]['near_other']:>3} /"
            f"{frame[c]['phantoms']:>4}" for c in classes))
    def share(value: float | None) -> str:
        return "-" if value is None else f"{100 * value:.0f} %"

    lines.append("share near their class: " + ", ".join(f"{c} {share(total[c]['share_near_own'])}"
                                                        for c in classes))
    return lines
