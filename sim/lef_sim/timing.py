"""Latency statistics over runs of frames, shared by the benchmark and its PyTorch side."""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
from lef_runtime.detector import Diagnostics

PERCENTILES = (50, 90)
RawFrame = tuple[np.ndarray, np.ndarray | None, float]  # points, pose, timestamp


def percentiles(values: Sequence[float]) -> dict[str, float | None]:
    """{"p50", "p90"} of the values (None for none)."""
    array = np.asarray(values, dtype=np.float64)
    return {f"p{q}": float(np.percentile(array, q)) if array.size else None for q in PERCENTILES}


def stage_percentiles(samples: Sequence[dict[str, float]]) -> dict[str, dict[str, float | None]]:
    """{stage: {"p50", "p90"}} over per-frame {stage: ms} samples."""
    return {stage: percentiles([s[stage] for s in samples]) for stage in samples[0]} if samples else {}


def loop_stats(diagnostics: Sequence[Diagnostics], read_ms: Sequence[float] | None = None) -> dict:
    """Latency p50/p90 per stage (read first when given), frames per second, pillars and history tokens."""
    samples = [dict(d.latency_ms) for d in diagnostics]
    if read_ms is not None:
        samples = [{"read": r, **s} for r, s in zip(read_ms, samples, strict=True)]
    total_s = sum(d.latency_ms["total"] for d in diagnostics) / 1e3
    pillars = float(np.mean([d.pillars for d in diagnostics]))
    history = float(np.mean([d.history_size for d in diagnostics]))
    stats = {
        "frames": len(diagnostics),
        "latency_ms": stage_percentiles(samples),
        "fps": len(diagnostics) / total_s if total_s > 0 else None,  # timed frames / their Detector.step time
        "points_per_frame": float(np.mean([d.points_in for d in diagnostics])),
        "pillars_per_frame": pillars,
        "pillars_dropped_per_frame": float(np.mean([d.pillars_dropped for d in diagnostics])),
        "history_tokens_per_step": history,
        "pillars_per_history_token": pillars / history if history else None,
        "resets": sum(d.reset for d in diagnostics),
    }
    if read_ms is not None:
        total_with_read = total_s + sum(read_ms) / 1e3
        stats["fps_with_read"] = len(diagnostics) / total_with_read if total_with_read > 0 else None
    return stats
