"""Waymo-style detection metrics: 3D AP, 3D APH and BEV AP at LEVEL_1/LEVEL_2, with breakdowns.

numpy + scipy only. The definitions follow the Waymo Open Dataset detection metrics
(`waymo_open_dataset/metrics/detection_metrics.cc`, `metrics_utils.cc`); where this module departs
from them, the docstring of `evaluate` says so.
"""

from __future__ import annotations

import numpy as np
from lef_runtime.contract import CLASS_NAMES
from lef_runtime.errors import InputError
from lef_runtime.geometry import SIZE_BUCKETS, size_bucket, wrap_angle
from lef_runtime.iou import bev_and_3d_iou
from scipy.optimize import linear_sum_assignment

LEVELS = ("LEVEL_1", "LEVEL_2")
LEVEL_1_MIN_POINTS = 6  # more than 5 points; 1-5 points is LEVEL_2 only, 0 points is ignored
IOU_THRESHOLDS = (0.7, 0.5, 0.5)  # vehicle, pedestrian, cyclist
SPEED_BUCKETS = ("stationary", "slow", "medium", "fast", "very_fast")
SPEED_EDGES = (0.2, 1.0, 3.0, 10.0)  # m/s; a speed on an edge falls in the faster bucket
RANGE_BUCKETS = ("0-30m", "30-50m", "50m+")
RANGE_EDGES = (30.0, 50.0)  # BEV distance of the box centre from the sensor; an edge goes outward
HEADING_BUCKETS = ("along", "oblique", "across")
HEADING_EDGES_DEG = (15.0, 75.0)  # the box's angle to the ego's x-axis, folded into [0, 90] degrees
BREAKDOWNS = ("size", "speed", "range", "heading")
SIZE_CLASS = 0  # the size breakdown is for vehicles only


def waymo_average_precision(precisions: np.ndarray, recalls: np.ndarray, recall_delta: float = 0.05) -> float:
    """Area under a PR curve as Waymo's `ComputeMeanAveragePrecision` computes it.

    precisions, recalls: (K,) one point per score cutoff. Reading of the Waymo code: keep the best
    precision per distinct recall and add the point (recall 0, precision 1); walk from the highest
    recall down, keeping the running maximum precision (so precision(r) = max precision at recall
    >= r) and inserting a point every `recall_delta` wherever two recalls lie further apart; then set
    the precision at recall 0 to that of its neighbour and integrate with the trapezoid rule. The
    curve ends at the highest recall reached: recall beyond it adds no area. No points give 0.
    This differs from sampling precision on the fixed grid 0, 0.05, ..., 1: one point (p 1, r 0.75)
    gives 0.75 here, 0.775 on the grid (which ramps down to 0 at 0.8).
    """
    if len(precisions) == 0:
        return 0.0
    best = {0.0: 1.0}
    for p, r in zip(np.asarray(precisions, float).tolist(), np.asarray(recalls, float).tolist(), strict=True):
        best[r] = max(best.get(r, 0.0), p)
    curve: list[tuple[float, float]] = []  # (precision, recall), recall descending
    top = 0.0
    last = max(best)
    for recall in sorted(best, reverse=True):
        while last - recall > recall_delta + 1e-6:
            last -= recall_delta
            curve.append((top, last))
        top = max(top, best[recall])
        curve.append((top, recall))
        last = recall
    if len(curve) < 2:
        return 0.0
    curve[-1] = (curve[-2][0], 0.0)
    prec, rec = np.array(curve).T
    return float(np.sum(0.5 * (rec[:-1] - rec[1:]) * (prec[:-1] + prec[1:])))


def heading_accuracy(pred_heading: np.ndarray, gt_heading: np.ndarray) -> np.ndarray:
    """`1 - |dtheta| / pi` with dtheta wrapped to [0, pi]; broadcasts like its arguments."""
    return np.clip(1.0 - np.abs(wrap_angle(pred_heading - gt_heading)) / np.pi, 0.0, 1.0)


def score_cutoffs(scores: np.ndarray, max_cutoffs: int = 100) -> np.ndarray:
    """Ascending score cutoffs of one class: every distinct score when there are at most `max_cutoffs`,
    else `max_cutoffs` quantile-spaced scores from the lowest to the highest (duplicates merged).

    A prediction is kept at cutoff c when its score >= c, so the lowest cutoff keeps every prediction.
    """
    distinct = np.unique(scores)
    if len(distinct) <= max_cutoffs:
        return distinct
    return np.unique(np.quantile(scores, np.linspace(0.0, 1.0, max_cutoffs)))


def match_at_cutoffs(iou: np.ndarray, threshold: float, scores: np.ndarray,
                     cutoffs: np.ndarray) -> np.ndarray:
    """Hungarian matching of one frame and class at every score cutoff.

    iou (G, P) ground truth x predictions, scores (P,), cutoffs (K,). Returns (K, P) int: the ground
    truth matched to each prediction kept at that cutoff, -1 for none. Among pairs with IoU >=
    threshold (> 0), the matching maximises the summed IoU. Kept predictions with a candidate pair
    are a prefix of them sorted by score, so one assignment is solved per distinct prefix length.
    """
    match = np.full((len(cutoffs), iou.shape[1]), -1, dtype=np.intp)
    valid = iou >= threshold
    rows_any = np.flatnonzero(valid.any(axis=1))
    cols_any = np.flatnonzero(valid.any(axis=0))
    if len(cols_any) == 0:
        return match
    cols_any = cols_any[np.argsort(-scores[cols_any], kind="stable")]
    weight = np.where(valid, iou, 0.0)[np.ix_(rows_any, cols_any)]  # (G', P')
    kept = (scores[cols_any][None, :] >= cutoffs[:, None]).sum(axis=1)  # (K,) prefix lengths, descending
    lengths, first = np.unique(-kept, return_index=True)
    for n, lo, hi in zip(-lengths, first, [*first[1:], len(kept)], strict=True):
        if n == 0:
            continue
        rows, cols = linear_sum_assignment(weight[:, :n], maximize=True)
        pair = weight[rows, cols] > 0
        match[lo:hi, cols_any[cols[pair]]] = rows_any[rows[pair]]
    return match


def _bucket_slots(label: int, gt_boxes: np.ndarray, gt_speed: np.ndarray,
                  pred_boxes: np.ndarray) -> tuple[list[tuple[str, str]], np.ndarray, np.ndarray]:
    """Subsets of one class: names (S,) as (breakdown, bucket), ground truth in each (S, G), and
    predictions whose unmatched ones count as false positives in each (S, P)."""
    n_gt, n_pred = len(gt_boxes), len(pred_boxes)
    names = [("all", "all")]
    gt_in, pred_in = [np.ones(n_gt, bool)], [np.ones(n_pred, bool)]
    if label == SIZE_CLASS:
        gt_size, pred_size = size_bucket(gt_boxes), size_bucket(pred_boxes)
        for b, name in enumerate(SIZE_BUCKETS):
            names.append(("size", name))
            gt_in.append(gt_size == b)
            pred_in.append(pred_size == b)
    gt_speed_bucket = np.digitize(gt_speed, SPEED_EDGES)
    for b, name in enumerate(SPEED_BUCKETS):
        names.append(("speed", name))
        gt_in.append(gt_speed_bucket == b)
        pred_in.append(np.ones(n_pred, bool))  # a prediction has no speed: its FP counts everywhere
    gt_range = np.digitize(np.hypot(gt_boxes[:, 0], gt_boxes[:, 1]), RANGE_EDGES)
    pred_range = np.digitize(np.hypot(pred_boxes[:, 0], pred_boxes[:, 1]), RANGE_EDGES)
    for b, name in enumerate(RANGE_BUCKETS):
        names.append(("range", name))
        gt_in.append(gt_range == b)
        pred_in.append(pred_range == b)
    gt_heading, pred_heading = heading_bucket(gt_boxes), heading_bucket(pred_boxes)
    for b, name in enumerate(HEADING_BUCKETS):
        names.append(("heading", name))
        gt_in.append(gt_heading == b)
        pred_in.append(pred_heading == b)
    return names, np.stack(gt_in), np.stack(pred_in)


def heading_bucket(boxes: np.ndarray) -> np.ndarray:
    """(N,) index into HEADING_BUCKETS: along the ego's axis (either way), oblique to it, or across it."""
    angle = np.abs(wrap_angle(boxes[:, 6]))
    folded = np.degrees(np.minimum(angle, np.pi - angle))
    return np.digitize(folded, HEADING_EDGES_DEG)


def _count(match: np.ndarray, kept: np.ndarray, accuracy: np.ndarray, gt_slots: np.ndarray,
           pred_slots: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """TP, FP and heading-weighted TP per slot and cutoff, each (T, K).

    match (K, P) from `match_at_cutoffs`, kept (K, P) bool, accuracy (G, P) heading accuracy,
    gt_slots (T, G) ground truth counted in each slot, pred_slots (T, P) as in `_bucket_slots`.
    A prediction matched to ground truth outside the slot is ignored there.
    """
    matched = match >= 0
    fp = (kept & ~matched).astype(np.float64) @ pred_slots.T.astype(np.float64)  # (K, T)
    ever = np.flatnonzero(matched.any(axis=0))  # only predictions matched at some cutoff can be TPs
    safe = match[:, ever].clip(0)  # (K, P')
    tp_mask = gt_slots[:, safe] & matched[:, ever]  # (T, K, P')
    weights = accuracy[safe, ever]  # (K, P')
    return tp_mask.sum(axis=2), fp.T, (tp_mask * weights).sum(axis=2)


def _check_frame(frame: dict, where: str, fields: tuple[str, ...]) -> dict[str, np.ndarray]:
    """Read one frame's arrays as float64 / int64 and check their shapes; raises InputError."""
    if not isinstance(frame, dict):
        raise InputError(where, "a dict of numpy arrays", type(frame).__name__)
    for name in ("boxes", *fields):
        if name not in frame and name != "speed":
            raise InputError(where, f"key {name!r}", f"keys {sorted(frame)}")
    boxes = np.asarray(frame["boxes"], dtype=np.float64)
    if boxes.ndim != 2 or boxes.shape[1] != 7 or not np.isfinite(boxes).all():
        raise InputError(f"{where}['boxes']", "finite (N, 7)", f"shape {boxes.shape}")
    out = {"boxes": boxes}
    n = len(boxes)
    for name in fields:
        value = np.asarray(frame.get(name, np.zeros(n)))
        if value.shape != (n,):
            raise InputError(f"{where}[{name!r}]", f"shape ({n},)", f"shape {value.shape}")
        out[name] = value.astype(np.int64 if name == "labels" else np.float64)
    if n and (out["labels"].min() < 0 or out["labels"].max() >= len(CLASS_NAMES)):
        raise InputError(f"{where}['labels']", f"class indices in [0, {len(CLASS_NAMES)})",
                         f"[{out['labels'].min()}, {out['labels'].max()}]")
    return out


def _slot_metrics(tp: np.ndarray, fp: np.ndarray, ha: np.ndarray, n_gt: int, bev_tp: np.ndarray,
                  bev_fp: np.ndarray, recall_delta: float) -> dict:
    """One slot's JSON-ready metrics from its (K,) counts per cutoff."""
    def average_precision(hits: np.ndarray, weighted: np.ndarray, false: np.ndarray) -> float:
        predicted = hits + false
        precision = np.where(predicted > 0, weighted / np.maximum(predicted, 1), 0.0)
        recall = hits / n_gt
        return waymo_average_precision(precision, recall, recall_delta)

    if n_gt == 0:
        ap = aph = ap_bev = recall = None
    else:
        ap, aph = average_precision(tp, tp, fp), average_precision(tp, ha, fp)
        ap_bev = average_precision(bev_tp, bev_tp, bev_fp)
        recall = float(tp[0] / n_gt) if len(tp) else 0.0
    return {"ap_3d": ap, "aph_3d": aph, "ap_bev": ap_bev, "num_gt": n_gt, "recall": recall,
            "num_tp": int(tp[0]) if len(tp) else 0, "num_fp": int(fp[0]) if len(fp) else 0}


def evaluate(ground_truth: list[dict], predictions: list[dict], *,
             iou_thresholds: tuple[float, float, float] = IOU_THRESHOLDS, max_score_cutoffs: int = 100,
             recall_delta: float = 0.05) -> dict:
    """Waymo-style 3D AP, 3D APH and BEV AP per class and difficulty level, with breakdowns.

    ground_truth, predictions: lists of frames, frame i of one matching frame i of the other.
    A ground-truth frame holds `boxes (N, 7)`, `labels (N,)`, `num_points (N,)` and optionally
    `speed (N,)` in m/s (default 0); a prediction frame `boxes (M, 7)`, `labels (M,)`, `scores (M,)`.
    Boxes `[x, y, z_centre, length, width, height, heading]`, labels 0 vehicle, 1 pedestrian, 2 cyclist.

    Definitions:
    - Per frame and class, at each score cutoff (`score_cutoffs`: the class's distinct scores, or
      `max_score_cutoffs` quantiles of them), predictions with score >= cutoff are matched to ground
      truth by `match_at_cutoffs` (Hungarian, IoU >= threshold: 3D IoU for 3D AP/APH, BEV IoU for BEV
      AP, thresholds per class `iou_thresholds`); TP, FP, FN are summed over frames per cutoff.
    - Difficulty: ground truth with 0 points never counts; > 5 points is LEVEL_1, 1-5 LEVEL_2 only;
      LEVEL_2 counts both. Matching always uses all ground truth of the class; a prediction matched to
      ground truth that does not count at a level (or in a breakdown bucket) is ignored there, neither
      TP nor FP. Unmatched predictions are FPs.
    - precision = TP / (TP + FP) (0 without predictions), recall = TP / #GT. (Waymo also sets the
      precision to 1 where recall is 0; its AP never reads those points, so neither is it done here.)
      APH weights each TP by `heading_accuracy` in the precision only, as Waymo does.
      AP is `waymo_average_precision` over the cutoffs with `recall_delta`.
    - Breakdowns, per class and level (size for vehicles only): size bucket by
      `geometry.size_bucket`, speed bucket (`SPEED_EDGES`), range bucket (`RANGE_EDGES`), heading
      bucket (`HEADING_EDGES_DEG`: the box's angle to the ego's x-axis, either way along it). Ground
      truth by its own box and speed; a match counts as a TP in its ground truth's bucket; an unmatched
      prediction is an FP in its own box's size, range and heading bucket and, having no speed, in every
      speed bucket.
    Departures from the Waymo code: matching is done once per cutoff on all ground truth (Waymo
    re-matches within size and range shards); a prediction matched to a LEVEL_2-only object is
    ignored at LEVEL_1 (Waymo's measurement counts it as a TP at every level); there is no minimum
    heading accuracy for a TP; no no-label zones.

    Returns, JSON-ready (None where a slot has no ground truth):
      {"classes": {class: {level: metrics}},
       "breakdowns": {"size" | "speed" | "range" | "heading": {class: {bucket: {level: metrics}}}},
       "config": {"iou_thresholds": {class: t}, "recall_delta": d, "num_frames": n,
                  "max_score_cutoffs": m, "num_score_cutoffs": {class: K}}}
    with metrics = {"ap_3d", "aph_3d", "ap_bev": float | None, "num_gt": int, and at the lowest cutoff
    (every prediction, 3D matching) "num_tp", "num_fp": int, "recall": float | None}.
    Raises InputError for frame lists of different lengths, malformed frames or options out of range.
    """
    if len(ground_truth) != len(predictions):
        raise InputError("predictions", f"{len(ground_truth)} frames, as many as ground_truth",
                         f"{len(predictions)}")
    if len(iou_thresholds) != len(CLASS_NAMES) or not all(0 < t <= 1 for t in iou_thresholds):
        raise InputError("iou_thresholds", f"{len(CLASS_NAMES)} values in (0, 1]", repr(iou_thresholds))
    if max_score_cutoffs < 1 or not 0 < recall_delta <= 1:
        raise InputError("max_score_cutoffs, recall_delta", ">= 1 and in (0, 1]",
                         f"{max_score_cutoffs}, {recall_delta}")
    gts = [_check_frame(f, f"ground_truth[{i}]", ("labels", "num_points", "speed"))
           for i, f in enumerate(ground_truth)]
    pds = [_check_frame(f, f"predictions[{i}]", ("labels", "scores")) for i, f in enumerate(predictions)]

    results: dict = {"classes": {}, "breakdowns": {b: {} for b in BREAKDOWNS}}
    cutoff_counts = {}
    for label, class_name in enumerate(CLASS_NAMES):
        all_scores = np.concatenate([p["scores"][p["labels"] == label] for p in pds] + [np.zeros(0)])
        cutoffs = score_cutoffs(all_scores, max_score_cutoffs)
        cutoff_counts[class_name] = len(cutoffs)
        totals: dict[str, np.ndarray] = {}
        names: list[tuple[str, str]] = []
        for gt, pd in zip(gts, pds, strict=True):
            g, p = gt["labels"] == label, pd["labels"] == label
            gt_boxes, pred_boxes, scores = gt["boxes"][g], pd["boxes"][p], pd["scores"][p]
            names, gt_buckets, pred_buckets = _bucket_slots(label, gt_boxes, gt["speed"][g], pred_boxes)
            points = gt["num_points"][g]
            levels = np.stack([points >= LEVEL_1_MIN_POINTS, points > 0])  # (L, G)
            gt_slots = (levels[:, None] & gt_buckets[None]).reshape(len(LEVELS) * len(names), len(gt_boxes))
            pred_slots = np.tile(pred_buckets, (len(LEVELS), 1))  # (L * S, P)
            kept = scores[None, :] >= cutoffs[:, None]  # (K, P)
            accuracy = heading_accuracy(pred_boxes[None, :, 6], gt_boxes[:, None, 6])  # (G, P)
            threshold = iou_thresholds[label]
            counts = {}
            iou_bev, iou_3d = bev_and_3d_iou(gt_boxes, pred_boxes)  # (G, P) each
            for kind, iou in (("3d", iou_3d), ("bev", iou_bev)):
                match = match_at_cutoffs(iou, threshold, scores, cutoffs)
                counts[f"tp_{kind}"], counts[f"fp_{kind}"], counts[f"ha_{kind}"] = _count(
                    match, kept, accuracy, gt_slots, pred_slots)
            counts["n_gt"] = gt_slots.sum(axis=1)
            for key, value in counts.items():
                totals[key] = totals[key] + value if key in totals else value
        if not totals:  # no frames at all
            names = _bucket_slots(label, np.zeros((0, 7)), np.zeros(0), np.zeros((0, 7)))[0]
            empty = np.zeros((len(LEVELS) * len(names), len(cutoffs)))
            totals = {k: empty for k in ("tp_3d", "fp_3d", "ha_3d", "tp_bev", "fp_bev")}
            totals["n_gt"] = np.zeros(len(LEVELS) * len(names), dtype=int)
        for slot in range(len(LEVELS) * len(names)):
            level = LEVELS[slot // len(names)]
            breakdown, bucket = names[slot % len(names)]
            metrics = _slot_metrics(totals["tp_3d"][slot], totals["fp_3d"][slot], totals["ha_3d"][slot],
                                    int(totals["n_gt"][slot]), totals["tp_bev"][slot],
                                    totals["fp_bev"][slot], recall_delta)
            if breakdown == "all":
                results["classes"].setdefault(class_name, {})[level] = metrics
            else:
                node = results["breakdowns"][breakdown].setdefault(class_name, {})
                node.setdefault(bucket, {})[level] = metrics
    results["config"] = {
        "iou_thresholds": dict(zip(CLASS_NAMES, map(float, iou_thresholds), strict=True)),
        "recall_delta": recall_delta, "num_frames": len(gts), "max_score_cutoffs": max_score_cutoffs,
        "num_score_cutoffs": cutoff_counts,
    }
    return results


def _row(cells: list[str], widths: list[int]) -> str:
    return "  ".join(c.ljust(w) if i < len(widths) - 4 else c.rjust(w)
                     for i, (c, w) in enumerate(zip(cells, widths, strict=True))).rstrip()


def _figures(metrics: dict) -> list[str]:
    def cell(value: float | None) -> str:
        return "-" if value is None else f"{value:.4f}"
    return [cell(metrics["ap_3d"]), cell(metrics["aph_3d"]), cell(metrics["ap_bev"]), str(metrics["num_gt"])]


def format_table(results: dict) -> str:
    """Plain-text tables of `evaluate`'s results: class x level, then each breakdown's buckets.

    Columns 3D AP, 3D APH, BEV AP, #GT; "-" where a row has no ground truth.
    """
    header = ["class", "level", "3D AP", "3D APH", "BEV AP", "#GT"]
    widths = [10, 7, 6, 6, 6, 6]
    lines = [_row(header, widths)]
    for class_name, levels in results["classes"].items():
        lines += [_row([class_name, level, *_figures(m)], widths) for level, m in levels.items()]
    for breakdown, classes in results["breakdowns"].items():
        bucket_width = max([len(b) for buckets in classes.values() for b in buckets] + [6])
        b_widths = [bucket_width, 10, 7, 6, 6, 6, 6]
        lines += ["", f"by {breakdown}", _row(["bucket", *header], b_widths)]
        for class_name, buckets in classes.items():
            for bucket, levels in buckets.items():
                lines += [_row([bucket, class_name, level, *_figures(m)], b_widths)
                          for level, m in levels.items()]
    return "\n".join(lines)
