"""`lef thresholds`: per-class default score thresholds chosen on simulated validation seeds.

A box counts as right when its centre lies within `phantoms.NEAR_M` of a labelled object of its class
(the measure `lef eval-real` reports on real frames), an object as found when a box of its class scores
at least the threshold within that distance. For each class the threshold with the best F1 of that
precision and recall is chosen, on the world given (the "clutter" world by default: its poles, trunks
and bicycle racks are what the real frames' phantoms sit on). Only objects with at least one point
count; every box above MIN_SCORE is kept for the sweep.
"""

from __future__ import annotations

import os
from collections.abc import Sequence

import numpy as np
from lef_runtime.detector import Detector
from lef_sim.evaluation import check_seeds, run_sequence
from lef_sim.progress import Progress, quiet
from lef_sim.sim import SimConfig
from lef_sim.sim_config import world_clutter

from .phantoms import NEAR_M

MIN_SCORE = 0.05  # the sweep's floor: the graph marks boxes below the model's min_box_score invalid
CANDIDATES = np.round(np.arange(0.10, 0.951, 0.01), 2)  # thresholds tried


def _near(boxes: np.ndarray, truth: np.ndarray) -> np.ndarray:
    """(D, G) bool: BEV centre distance within NEAR_M."""
    if not len(boxes) or not len(truth):
        return np.zeros((len(boxes), len(truth)), dtype=bool)
    return np.linalg.norm(boxes[:, None, :2] - truth[None, :, :2], axis=2) <= NEAR_M


def class_curves(runs, class_names: Sequence[str]) -> dict:
    """{class: {"threshold", "precision", "recall", "f1"} lists over CANDIDATES, plus the counts}."""
    out = {}
    for c, name in enumerate(class_names):
        box_scores, box_right, best_near = [], [], []
        for run in runs:
            for truth, found in zip(run.ground_truth, run.predictions, strict=True):
                objects = truth["boxes"][(truth["labels"] == c) & (truth["num_points"] > 0)]
                mine = found["labels"] == c
                boxes, scores = found["boxes"][mine], found["scores"][mine]
                near = _near(boxes, objects)
                box_scores.append(scores)
                box_right.append(near.any(axis=1))
                best_near.append(np.where(near, scores[:, None], 0.0).max(axis=0, initial=0.0))
        scores, right, best = (np.concatenate(a) for a in (box_scores, box_right, best_near))
        kept = scores[None, :] >= CANDIDATES[:, None]  # (K, D)
        shown = kept.sum(axis=1)
        precision = np.where(shown > 0, (kept & right[None, :]).sum(axis=1) / np.maximum(shown, 1), 1.0)
        recall = (best[None, :] >= CANDIDATES[:, None]).mean(axis=1) if len(best) else np.zeros(len(shown))
        total = precision + recall
        f1 = np.where(total > 0, 2 * precision * recall / np.maximum(total, 1e-12), 0.0)
        out[name] = {"objects": int(len(best)), "boxes": int(len(scores)),
                     "threshold": CANDIDATES.tolist(), "precision": precision.round(4).tolist(),
                     "recall": recall.round(4).tolist(), "f1": f1.round(4).tolist()}
    return out


def choose_thresholds(model: str | os.PathLike | None, seeds: Sequence[int] = (0, 1, 2, 3), frames: int = 20,
                      world: str = "clutter", threads: int = 2, progress: Progress = quiet) -> dict:
    """Run the model over the validation `seeds` of `world` and choose each class's threshold (best F1,
    the highest of equal ones). JSON-ready: {"thresholds": {class: t}, "at_threshold": {class: {precision,
    recall, f1}}, "curves", "settings"}."""
    seeds = check_seeds(seeds)
    detector = Detector(model, threads=threads, score_threshold=MIN_SCORE)
    config = SimConfig(clutter=world_clutter(world))
    runs = [run_sequence(detector, seed, frames, config=config, progress=progress)
            for seed in progress(seeds, "sequences", len(seeds), "seq")]
    curves = class_curves(runs, detector.grid.class_names)
    chosen, at = {}, {}
    for name, curve in curves.items():
        f1 = np.array(curve["f1"])
        k = int(len(f1) - 1 - np.argmax(f1[::-1]))  # the highest threshold of the best F1
        chosen[name] = float(CANDIDATES[k])
        at[name] = {key: curve[key][k] for key in ("precision", "recall", "f1")}
    return {"thresholds": chosen, "at_threshold": at, "curves": curves,
            "settings": {"model": str(model or "bundled"), "seeds": list(seeds), "frames": frames,
                         "world": world, "near_m": NEAR_M,
                         "rule": "best F1 of boxes near an object of their class"}}
