"""Two graphs timed on the same inputs, alternating in one run (`lef bench --against OTHER.onnx`).

The Detector loop runs the model under test over the frames and records every graph input; then, round
after round, each frame goes through one graph and then the other, so a drift in the host's speed (this
machine's matrix products have read 47 to 240 GMAC/s on different days) falls on both alike. Reported:
each graph's p50 over all its timed runs, and the ratio of the two medians.
"""

from __future__ import annotations

import os
import time
from collections.abc import Sequence

import numpy as np
import onnxruntime as ort
from lef_runtime import contract as c
from lef_runtime.backend import OnnxBackend, RecordingBackend, session_options
from lef_runtime.detector import Detector
from lef_runtime.errors import InputError
from lef_sim.timing import RawFrame


def graph_inputs(model: str, frames: Sequence[RawFrame], warmup: int, threads: int
                 ) -> list[dict[str, np.ndarray]]:
    """The graph inputs of frames[warmup:], as the Detector loop on `model` builds them (its own state)."""
    recording = RecordingBackend(OnnxBackend(model, threads=threads))
    detector = Detector(recording)
    for frame in frames:
        detector.step(*frame)
    return recording.inputs[warmup:]


PILLAR_INPUTS = (c.POINTS, c.NUM_POINTS, c.PILLAR_COORDS)


def fit_pillars(feed: dict[str, np.ndarray], capacity: int) -> dict[str, np.ndarray]:
    """The inputs with the pillar rows cut or zero-padded to `capacity` P. The voxelizer ranks the pillars
    nearest first, so the first P rows are what a graph of capacity P would be given."""
    fitted = dict(feed)
    for name in PILLAR_INPUTS:
        rows = feed[name][:capacity]
        pad = np.zeros((capacity - len(rows), *rows.shape[1:]), dtype=rows.dtype)
        fitted[name] = np.ascontiguousarray(np.concatenate([rows, pad])) if len(pad) else rows
    return fitted


def alternate(models: dict[str, str], feeds: Sequence[dict[str, np.ndarray]], rounds: int, threads: int
              ) -> dict[str, list[float]]:
    """Milliseconds of every run of each graph: one untimed run of each on the first feed, then `rounds`
    rounds in which every feed goes through each graph in turn (its pillar rows fitted to the graph's
    capacity P, `fit_pillars`)."""
    sessions = {name: ort.InferenceSession(path, session_options(threads), providers=["CPUExecutionProvider"])
                for name, path in models.items()}
    own = {name: [fit_pillars(feed, next(i.shape[0] for i in session.get_inputs() if i.name == c.NUM_POINTS))
                  for feed in feeds] for name, session in sessions.items()}
    for name, session in sessions.items():
        session.run(None, own[name][0])
    times: dict[str, list[float]] = {name: [] for name in sessions}
    for _ in range(rounds):
        for i in range(len(feeds)):
            for name, session in sessions.items():
                feed = own[name][i]
                start = time.perf_counter()
                session.run(None, feed)
                times[name].append(1e3 * (time.perf_counter() - start))
    return times


def compare_graphs(model: str | os.PathLike, against: str | os.PathLike, frames: Sequence[RawFrame],
                   warmup: int, rounds: int, threads: int, inputs_from: str = "model") -> dict:
    """{"model", "against", "frames", "rounds", "p50_ms": {model, against}, "ratio": model / against,
    "pillars": per timed frame}: the graph of `model` and that of `against` on the inputs that the loop on
    one of them (`inputs_from`: "model" or "against") built; an untrained model's foreground, and so its
    history state, is not the trained one's."""
    if len(frames) <= warmup:
        raise InputError("frames", f"more than the {warmup} warm-up frames", f"{len(frames)} frames")
    if rounds < 1:
        raise InputError("rounds", "at least 1", str(rounds))
    if inputs_from not in ("model", "against"):
        raise InputError("inputs_from", '"model" or "against"', repr(inputs_from))
    feeds = graph_inputs(str(model if inputs_from == "model" else against), frames, warmup, threads)
    times = alternate({"model": str(model), "against": str(against)}, feeds, rounds, threads)
    p50 = {name: float(np.median(t)) for name, t in times.items()}
    return {"model": str(model), "against": str(against), "frames": len(feeds), "rounds": rounds,
            "threads": threads, "p50_ms": p50,
            "p90_ms": {name: float(np.percentile(t, 90)) for name, t in times.items()},
            "ratio": p50["model"] / p50["against"], "inputs_from": inputs_from,
            "history_tokens": [int(f[c.HISTORY_VALID].sum()) for f in feeds],
            "pillars": [int((f[c.NUM_POINTS] > 0).sum()) for f in feeds],
            "method": f"graph inputs recorded from the Detector loop on the {inputs_from} graph, pillar "
                      "rows fitted to each graph's P; each round runs every frame through one graph, then "
                      "the other"}


def recording_frames(path: str | os.PathLike, count: int) -> list[RawFrame]:
    """The first `count` clouds of a recording (anything `lef detect` reads) as (points, pose, t)."""
    from lef_runtime.io.readers import open_recording

    frames = []
    for frame in open_recording(path).frames():
        frames.append((frame.points, frame.pose, frame.timestamp))
        if len(frames) == count:
            break
    return frames


def format_compare(report: dict, title: str) -> list[str]:
    p50 = report["p50_ms"]
    pillars = report["pillars"]
    return [f"{title}: {report['frames']} frames x {report['rounds']} rounds, alternating, "
            f"{min(pillars)}-{max(pillars)} pillars",
            f"  graph p50  {p50['model']:.1f} ms  {report['model']}",
            f"  graph p50  {p50['against']:.1f} ms  {report['against']}",
            f"  ratio      {report['ratio']:.3f}"]
