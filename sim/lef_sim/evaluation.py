"""A Detector over simulated validation sequences: ground truth and predictions per frame, then AP.

`run_sequence` is the one loop over a simulated sequence (`lef eval` and `lef demo` both call it);
`evaluate_model` runs it over several validation seeds and scores the result with
`metrics.evaluate`. Ground truth is limited to the boxes whose centre lies inside the model's BEV
grid: the model cannot see beyond it (the simulator labels everything within its LiDAR's range).
"""

from __future__ import annotations

import json
import os
import re
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path

import numpy as np
from lef_runtime.contract import Grid
from lef_runtime.detector import Detections, Detector, Diagnostics
from lef_runtime.errors import InputError, OutputError
from lef_runtime.io.jsonl import to_jsonable
from lef_runtime.postprocess import NMS_IOU

from .metrics import evaluate
from .progress import Progress, quiet
from .sim import Frame, SimConfig, iter_sequence
from .sim_config import world_clutter
from .timing import percentiles

VALIDATION_SEED_LIMIT = 1_000_000  # training uses seeds from here on (lef_model.train.TRAIN_SEED_BASE)
DEFAULT_SEEDS = (0, 1, 2, 3, 4)

FrameSink = Callable[[int, Frame, Detections], None]  # (index, simulated frame, its detections)


@dataclass(frozen=True)
class SequenceRun:
    """One simulated sequence run through a Detector: `metrics.evaluate`'s frames and the diagnostics."""

    seed: int
    ground_truth: list[dict]  # per frame: boxes, labels, num_points, speed (inside the model's grid)
    predictions: list[dict]  # per frame: boxes, labels, scores
    diagnostics: list[Diagnostics]


def parse_seeds(text: str) -> list[int]:
    """"0-4" -> [0, 1, 2, 3, 4]; "0,3,7-8" -> [0, 3, 7, 8]. Only validation seeds (< 1,000,000) are accepted;
    InputError names what is wrong."""
    seeds: list[int] = []
    for part in text.split(","):
        match = re.fullmatch(r"\s*(\d+)\s*(?:-\s*(\d+)\s*)?", part)
        if not match:
            raise InputError("seeds", "a range or list of seeds such as 0-4 or 0,3,7-8", repr(text))
        first, last = int(match[1]), int(match[2] or match[1])
        if last < first:
            raise InputError("seeds", "ranges written low-high", repr(part.strip()))
        seeds.extend(range(first, last + 1))
    return check_seeds(seeds)


def check_seeds(seeds: Sequence[int]) -> list[int]:
    """The seeds as a list, refusing none, duplicates and training seeds (>= VALIDATION_SEED_LIMIT)."""
    seeds = [int(s) for s in seeds]
    if not seeds:
        raise InputError("seeds", "at least one seed", "none")
    if len(set(seeds)) != len(seeds):
        raise InputError("seeds", "distinct seeds", str(seeds))
    if max(seeds) >= VALIDATION_SEED_LIMIT or min(seeds) < 0:
        raise InputError("seeds", f"validation seeds in [0, {VALIDATION_SEED_LIMIT}) (training uses the "
                         "rest)", str(seeds))
    return seeds


def in_grid(boxes: np.ndarray, grid: Grid) -> np.ndarray:
    """(M,) bool: the box centre lies inside the grid's [x_min, x_max) x [y_min, y_max)."""
    x, y = boxes[:, 0], boxes[:, 1]
    return (x >= grid.x_min) & (x < grid.x_max) & (y >= grid.y_min) & (y < grid.y_max)


def ground_truth_of(frame: Frame, grid: Grid) -> dict:
    """A simulated frame's ground truth as `metrics.evaluate` reads it, limited to the model's grid."""
    keep = in_grid(frame.boxes, grid)
    return {"boxes": frame.boxes[keep], "labels": frame.labels[keep], "num_points": frame.num_points[keep],
            "speed": frame.speed[keep]}


def run_sequence(detector: Detector, seed: int, num_frames: int, *, config: SimConfig | None = None,
                 on_frame: FrameSink | None = None, progress: Progress = quiet) -> SequenceRun:
    """Run `detector` over the simulated sequence `seed` frame by frame (through `progress`), calling
    `on_frame(index, frame, detections)` after each step where given. A detector that has run frames
    before is reset first, so every sequence starts with an empty history."""
    if detector.state.timestamp is not None:
        detector.reset()
    ground_truth, predictions, diagnostics = [], [], []
    frames = iter_sequence(seed, num_frames, config or SimConfig())
    for index, frame in enumerate(progress(frames, f"seed {seed}", num_frames, "frame")):
        detections = detector.step(frame.points, frame.pose, frame.timestamp)
        ground_truth.append(ground_truth_of(frame, detector.grid))
        predictions.append({"boxes": detections.boxes, "labels": detections.labels,
                            "scores": detections.scores})
        diagnostics.append(detections.diagnostics)
        if on_frame is not None:
            on_frame(index, frame, detections)
    return SequenceRun(seed=seed, ground_truth=ground_truth, predictions=predictions, diagnostics=diagnostics)


def model_name(detector: Detector) -> str:
    """The model file a detector runs, or its backend's type."""
    return str(getattr(detector.backend, "path", type(detector.backend).__name__))


def detection_counts(run: SequenceRun) -> list[int]:
    """Detections per frame of a run."""
    return [len(p["boxes"]) for p in run.predictions]


def frame_stats(diagnostics: Sequence[Diagnostics], detection_counts: Sequence[int]) -> dict:
    """What a run of frames did: latency percentiles per stage (ms), detections, resets, history and
    pillars per frame. JSON-ready."""
    stages = list(diagnostics[0].latency_ms) if diagnostics else ["voxelize", "graph", "postprocess", "total"]
    reasons: dict[str, int] = {}
    for d in diagnostics:
        if d.reset:
            reasons[d.reset_reason or "unknown"] = reasons.get(d.reset_reason or "unknown", 0) + 1

    def spread(values: Sequence[float]) -> dict[str, float | None]:
        array = np.asarray(values, dtype=np.float64)
        if not array.size:
            return {"mean": None, "min": None, "max": None}
        return {"mean": float(array.mean()), "min": float(array.min()), "max": float(array.max())}

    return {
        "frames": len(diagnostics),
        "latency_ms": {stage: percentiles([d.latency_ms[stage] for d in diagnostics]) for stage in stages},
        "detections_per_frame": spread(detection_counts),
        "resets": {"count": sum(reasons.values()), "reasons": reasons},
        "history_tokens_per_frame": spread([d.history_size for d in diagnostics]),
        "pillars_per_frame": spread([d.pillars for d in diagnostics]),
        # non-empty pillars beyond the pillar capacity P (the far field), and how often
        "pillars_dropped_per_frame": spread([d.pillars_dropped for d in diagnostics]),
        "pillar_overflow_frames": sum(d.pillars_dropped > 0 for d in diagnostics),
        "points_per_frame": spread([d.points_in for d in diagnostics]),
        # cells the voxel diffusion wanted beyond its capacity (left without a token), and how often
        "diffusion_overflow_per_frame": spread([d.diffusion_overflow for d in diagnostics]),
        "diffusion_overflow_frames": sum(d.diffusion_overflow > 0 for d in diagnostics),
        # what the ego zones dropped (Detector): boxes centred on the ego, the ego's own points
        "ego_boxes_dropped": sum(d.ego_boxes_dropped for d in diagnostics),
        "ego_points_dropped": sum(d.points_dropped.get("ego", 0) for d in diagnostics),
    }


def ap_summary(results: dict) -> dict:
    """{class: {level: {"ap_3d", "aph_3d", "num_gt"}}} of `metrics.evaluate`'s results."""
    keys = ("ap_3d", "aph_3d", "num_gt")
    return {name: {level: {key: m[key] for key in keys} for level, m in levels.items()}
            for name, levels in results["classes"].items()}


def format_ap(summary: dict) -> str:
    """A small class x level table of `ap_summary`'s 3D AP and APH ("-" without ground truth)."""
    def cell(value: float | None) -> str:
        return "-" if value is None else f"{value:.4f}"

    lines = [f"{'class':<11}{'level':<9}{'3D AP':>7}{'3D APH':>8}{'#GT':>6}"]
    for name, levels in summary.items():
        for level, m in levels.items():
            lines.append(f"{name:<11}{level:<9}{cell(m['ap_3d']):>7}{cell(m['aph_3d']):>8}{m['num_gt']:>6}")
    return "\n".join(lines)


def format_stats(stats: dict) -> str:
    """Latency p50/p90 per stage, detections, resets, history tokens and pillars of `frame_stats`."""
    def number(value: float | None, digits: int = 1) -> str:
        return "-" if value is None else f"{value:.{digits}f}"

    lines = [f"{'latency (ms)':<16}{'p50':>9}{'p90':>9}"]
    for stage, p in stats["latency_ms"].items():
        lines.append(f"  {stage:<14}{number(p['p50']):>9}{number(p['p90']):>9}")
    d, h, p = stats["detections_per_frame"], stats["history_tokens_per_frame"], stats["pillars_per_frame"]
    resets = stats["resets"]
    reasons = ", ".join(f"{reason}: {n}" for reason, n in resets["reasons"].items()) or "none"
    lines += [
        f"{'detections/frame':<24}mean {number(d['mean'])} (min {number(d['min'], 0)}, "
        f"max {number(d['max'], 0)})",
        f"{'resets':<24}{resets['count']} ({reasons})",
        f"{'history tokens/frame':<24}mean {number(h['mean'])}",
        f"{'pillars/frame':<24}mean {number(p['mean'])} (max {number(p['max'], 0)})",
    ]
    lines.append(f"{'ego zones dropped':<24}{stats['ego_boxes_dropped']} boxes, "
                 f"{stats['ego_points_dropped']} points")
    c = stats["pillars_dropped_per_frame"]
    lines.append(f"{'pillar overflow':<24}{stats['pillar_overflow_frames']} frames, "
                 f"mean {number(c['mean'])} pillars (max {number(c['max'], 0)})")
    o = stats["diffusion_overflow_per_frame"]
    lines.append(f"{'diffusion overflow':<24}{stats['diffusion_overflow_frames']} frames, "
                 f"mean {number(o['mean'])} cells (max {number(o['max'], 0)})")
    return "\n".join(lines)


def evaluate_model(model: str | os.PathLike | None, seeds: Sequence[int] = DEFAULT_SEEDS, frames: int = 50,
                   threads: int = 2, *, score_threshold: float | None = None,
                   nms_iou: float | None = NMS_IOU, world: str = "validation",
                   progress: Progress = quiet) -> dict:
    """Run the model over the simulated validation sequences `seeds` of `frames` frames each and score it.
    world: the named world they are drawn in (sim_config.WORLDS).

    model: a .onnx path, None for the bundled model, or a backend (`lef eval --checkpoint`: the PyTorch
    reference); score_threshold overrides the model's default; nms_iou is the runtime's per-class rotated-BEV
    NMS IoU (default the runtime's, None: no NMS).
    Returns {"settings": {...}, "results": metrics.evaluate(...) over every frame of every sequence,
    "sequences": [{"seed", **frame_stats}]}, JSON-ready.
    """
    seeds = check_seeds(seeds)
    if frames < 1:
        raise InputError("frames", "at least 1", str(frames))
    on_file = model is None or isinstance(model, (str, os.PathLike))  # else a backend, threads its own
    detector = Detector(model, threads=threads if on_file else None, score_threshold=score_threshold,
                        nms_iou=nms_iou)
    config = SimConfig(clutter=world_clutter(world))
    runs = [run_sequence(detector, seed, frames, config=config, progress=progress)
            for seed in progress(seeds, "sequences", len(seeds), "seq")]
    results = evaluate([g for run in runs for g in run.ground_truth],
                       [p for run in runs for p in run.predictions])
    grid = detector.grid
    settings = {
        "model": model_name(detector), "seeds": seeds, "frames": frames, "world": world,
        "threads": threads, "score_thresholds": dict(zip(grid.class_names,
                                                         map(float, detector.thresholds), strict=True)),
        "nms_iou": detector.nms_iou, "ground_truth": "boxes whose centre lies inside the model's grid",
        "grid": {"x": [grid.x_min, grid.x_max], "y": [grid.y_min, grid.y_max]},
    }
    sequences = [{"seed": run.seed, **frame_stats(run.diagnostics, detection_counts(run))} for run in runs]
    return {"settings": settings, "results": results, "sequences": sequences}


def write_json(path: str | os.PathLike, value: object) -> None:
    """Write `value` as one indented JSON document to `path`, creating its parent folder; OutputError."""
    path = Path(path)
    try:
        path.parent.mkdir(parents=True, exist_ok=True)
        path.write_text(json.dumps(to_jsonable(value), indent=2, allow_nan=False) + "\n", encoding="utf-8")
    except OSError as error:
        raise OutputError(str(path), f"cannot write ({error.strerror or error})") from error
