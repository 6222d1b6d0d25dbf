"""`lef demo`: one fixed simulated validation sequence through the model, with everything it produces.

Writes into the output folder: demo.mcap (points, poses, ground truth and detections as Foxglove
messages), detections.jsonl (one record per frame), bev.png (the last frame from above) and
summary.json (what `run_demo` returns).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from lef_runtime.detector import Detections, Detector
from lef_runtime.errors import OutputError
from lef_runtime.io.boxes import GROUND_TRUTH_COLOR
from lef_runtime.io.jsonl import JsonlWriter, frame_record
from lef_runtime.io.mcap_out import McapWriter
from lef_sim.evaluation import (
    ap_summary,
    detection_counts,
    format_ap,
    format_stats,
    frame_stats,
    model_name,
    run_sequence,
    write_json,
)
from lef_sim.metrics import evaluate
from lef_sim.progress import Progress, quiet
from lef_sim.sim import Frame, SimConfig

from .bev import draw_bev, grid_extent

DEFAULT_SEED = 7  # a validation seed (training uses seeds >= 1,000,000)
DEFAULT_FRAMES = 40
OUTPUT_NAMES = {"mcap": "demo.mcap", "jsonl": "detections.jsonl", "bev": "bev.png", "summary": "summary.json"}


def run_demo(out_dir: str | os.PathLike = "lef-demo", *, seed: int = DEFAULT_SEED,
             frames: int = DEFAULT_FRAMES, model: str | os.PathLike | None = None, threads: int = 2,
             progress: Progress = quiet) -> dict:
    """Simulate sequence `seed` (`frames` frames), run the model over it, write the four outputs into
    `out_dir` (created) and return the summary: frame statistics (latency p50/p90 per stage, detections,
    resets, history tokens, pillars), the sequence's AP per class and level, the settings and the
    output paths. JSON-ready."""
    out = Path(out_dir)
    try:
        out.mkdir(parents=True, exist_ok=True)
    except OSError as error:
        raise OutputError(str(out), f"cannot create the output folder ({error.strerror or error})") from error
    paths = {key: out / name for key, name in OUTPUT_NAMES.items()}
    detector = Detector(model, threads=threads)
    config = SimConfig()
    extent = grid_extent(detector.grid)

    with McapWriter(paths["mcap"]) as mcap, JsonlWriter(paths["jsonl"]) as jsonl:
        mcap.write_metadata("lef.demo", {"seed": seed, "frames": frames, "model": model_name(detector),
                                         "config": config})

        def write_frame(index: int, frame: Frame, detections: Detections) -> None:
            mcap.write_points(frame.points, frame.timestamp)
            mcap.write_pose(frame.pose, frame.timestamp)
            mcap.write_boxes(frame.boxes, frame.labels, frame.timestamp, topic="/ground_truth",
                             track_ids=frame.track_ids, color=GROUND_TRUTH_COLOR)
            mcap.write_boxes(detections.boxes, detections.labels, frame.timestamp, scores=detections.scores,
                             class_names=detections.class_names, topic="/lef/detections")
            jsonl.write(frame_record(index, frame.timestamp, detections.boxes, detections.scores,
                                     detections.labels, detections.class_names,
                                     detections.diagnostics.to_dict()))
            if index == frames - 1:
                draw_bev(paths["bev"], frame.points,
                         ground_truth={"boxes": frame.boxes, "labels": frame.labels},
                         detections={"boxes": detections.boxes, "labels": detections.labels,
                                     "scores": detections.scores},
                         class_names=detections.class_names, extent=extent,
                         title=f"lef demo: seed {seed}, frame {index}")

        run = run_sequence(detector, seed, frames, config=config, on_frame=write_frame, progress=progress)

    results = evaluate(run.ground_truth, run.predictions)
    summary = {
        "seed": seed, "model": model_name(detector), "threads": threads,
        **frame_stats(run.diagnostics, detection_counts(run)),
        "ground_truth_boxes_per_frame": float(np.mean([len(g["boxes"]) for g in run.ground_truth])),
        "ap": ap_summary(results),
        "outputs": {key: str(path) for key, path in paths.items()},
    }
    write_json(paths["summary"], summary)
    return summary


def format_summary(summary: dict) -> str:
    """The human-readable report of `run_demo`'s summary."""
    lines = [f"lef demo: seed {summary['seed']}, {summary['frames']} frames, model {summary['model']}, "
             f"{summary['threads']} threads", "", format_stats(summary), "",
             "AP of this sequence (ground truth inside the model's grid)", format_ap(summary["ap"]), "",
             "wrote " + ", ".join(summary["outputs"].values())]
    return "\n".join(lines)
