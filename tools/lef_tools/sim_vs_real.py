"""`lef sim-vs-real`: a real labelled sweep beside a simulated one, as a person would compare them.

One picture of six panels and the figures behind it: the two sweeps in BEV, points per metre of range,
the beams' elevation angles, the intensity (as the Detector sees it, rescaled to 0..1), and the points on
each vehicle against its distance. The real sweep is the Argoverse 2 one (two stacked 32-beam sensors,
ego frame) or a KITTI object frame (HDL-64E); the simulated one is the same sensor's preset
(`sim_config.SENSOR_PRESETS`: its beams, azimuth steps and mounting height; the world, the intensity
and the noise stay the simulator's own).
"""

from __future__ import annotations

import os
from pathlib import Path

import numpy as np
from lef_runtime.contract import Grid
from lef_runtime.detector import prepare_points
from lef_runtime.errors import InputError
from lef_runtime.geometry import points_in_boxes
from lef_sim.sim import simulate_sequence
from lef_sim.sim_config import SENSOR_PRESETS, sensor_preset
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .real_eval import LabelledFrame, argoverse_frame, kitti_frames

RANGE_BINS = np.arange(0.0, 80.5, 1.0)  # metres from the sensor, one bin a metre
CAR_RANGES = ((5.0, 15.0), (25.0, 35.0), (45.0, 55.0))  # "a car at 10, 30 and 50 m"
PRESET = {"argoverse2": "av2_2x_vlp32c", "kitti": "hdl64e"}  # the simulator's preset of each real sensor


def _sweep_stats(points: np.ndarray, boxes: np.ndarray, labels: np.ndarray, sensor_height: float) -> dict:
    xyz = points[:, :3].astype(np.float64)
    rng = np.hypot(xyz[:, 0], xyz[:, 1])
    elevation = np.degrees(np.arctan2(xyz[:, 2] - sensor_height, np.maximum(rng, 1e-6)))
    intensity = prepare_points(points[:, :4].astype(np.float32), Grid()).points[:, 3]
    vehicles = boxes[labels == 0]
    counts = points_in_boxes(xyz, vehicles).sum(axis=0) if len(vehicles) else np.zeros(0, int)
    distance = np.hypot(vehicles[:, 0], vehicles[:, 1]) if len(vehicles) else np.zeros(0)
    per_range = {
        f"{lo:g}-{hi:g} m": {
            "vehicles": int(((distance >= lo) & (distance < hi)).sum()),
            "median_points": float(np.median(counts[(distance >= lo) & (distance < hi)]))
            if ((distance >= lo) & (distance < hi)).any()
            else None,
        }
        for lo, hi in CAR_RANGES
    }
    return {
        "points": len(xyz),
        "range": rng,
        "elevation_deg": elevation,
        "intensity": intensity,
        "vehicle_distance": distance,
        "vehicle_points": counts,
        "summary": {
            "points": int(len(xyz)),
            "points_within_10_30_50_m": [int((rng < r).sum()) for r in (10, 30, 50)],
            "intensity_median": float(np.median(intensity)),
            "intensity_share_zero": float(np.mean(intensity == 0)),
            "elevation_deg_range": [
                float(np.percentile(elevation[rng > 3], 1)),
                float(np.percentile(elevation[rng > 3], 99)),
            ],
            "vehicle_points_by_distance": per_range,
        },
    }


def _real_frame(root: Path, which: str) -> LabelledFrame:
    if which == "argoverse2":
        found = sorted(root.glob("argoverse2_*"))
        if not found:
            raise InputError("real data", "an argoverse2_* folder", f"none under {root}")
        return argoverse_frame(found[0])
    if which == "kitti":
        return kitti_frames(root / "kitti_object")[3]
    raise InputError("real sweep", "argoverse2 or kitti", which)


def compare(
    root: str | os.PathLike, out_dir: str | os.PathLike, which: str = "argoverse2", seed: int = 7
) -> dict:
    """Write sim_vs_real_<which>.png into out_dir and return the figures (JSON-ready)."""
    real = _real_frame(Path(root), which)
    config = sensor_preset(PRESET[which])
    frame = simulate_sequence(seed, 1, config).frames[0]
    height = SENSOR_PRESETS[PRESET[which]]["sensor_height"]  # the real sensor's too, near enough
    a = _sweep_stats(real.points, real.boxes, real.labels, height)
    b = _sweep_stats(frame.points, frame.boxes, frame.labels, height)
    fig = Figure(figsize=(15, 9.5), dpi=100)
    FigureCanvasAgg(fig)
    axes = fig.subplots(2, 3)
    for ax, pts, title in (
        (axes[0, 0], real.points, f"real: {real.name}"),
        (axes[0, 1], frame.points, f"simulated: seed {seed}, preset {PRESET[which]}"),
    ):
        near = (np.abs(pts[:, 0]) < 50) & (np.abs(pts[:, 1]) < 50)
        ax.scatter(pts[near, 0], pts[near, 1], s=0.05, c="k", alpha=0.5)
        ax.set(
            title=title,
            xlabel="x forward (m)",
            ylabel="y left (m)",
            xlim=(-50, 50),
            ylim=(-50, 50),
            aspect="equal",
        )
    ax = axes[0, 2]
    for s, name in ((a, "real"), (b, "simulated")):
        hist, edges = np.histogram(s["range"], RANGE_BINS)
        ax.step(edges[:-1], hist, where="post", label=f"{name} ({s['points']:,} points)")
    ax.set(title="points per metre of range", xlabel="range (m)", ylabel="points", yscale="log")
    ax.legend()
    ax = axes[1, 0]
    for s, name in ((a, "real"), (b, "simulated")):
        ax.hist(
            s["elevation_deg"][s["range"] > 3], bins=np.arange(-30, 16, 0.25), histtype="step", label=name
        )
    ax.set(title="elevation angle from the sensor (points beyond 3 m)", xlabel="degrees", ylabel="points")
    ax.legend()
    ax = axes[1, 1]
    for s, name in ((a, "real"), (b, "simulated")):
        ax.hist(s["intensity"], bins=np.linspace(0, 1, 51), histtype="step", density=True, label=name)
    ax.set(
        title="intensity as the Detector sees it (rescaled to 0..1)",
        xlabel="intensity",
        ylabel="density",
        yscale="log",
    )
    ax.legend()
    ax = axes[1, 2]
    for s, name in ((a, "real"), (b, "simulated")):
        ax.scatter(s["vehicle_distance"], np.maximum(s["vehicle_points"], 0.8), s=12, label=name)
    ax.set(
        title="points on each vehicle",
        xlabel="distance (m)",
        ylabel="points inside the box",
        yscale="log",
        xlim=(0, 80),
    )
    ax.legend()
    fig.tight_layout()
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    picture = out / f"sim_vs_real_{which}.png"
    fig.savefig(picture)
    return {
        "real": {"frame": real.name, **a["summary"]},
        "simulated": {"frame": f"seed {seed}", "preset": PRESET[which], **b["summary"]},
        "picture": str(picture),
    }
