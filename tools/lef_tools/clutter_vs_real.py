"""`lef clutter-vs-real`: the simulator's street clutter beside the real things the detector mistakes.

One picture: a row of panel pairs for each clutter kind of `sim_config.Clutter`, and rows for the
phantom pedestrian and cyclist boxes the model draws on the labelled real frames (`phantoms.near_bins`:
near no labelled object). Each pair is the points within CROP_M of the thing in BEV (coloured by height)
and seen from the side (height against the distance along the road, or along the box's axis), so that a
person can judge whether the simulated pole, trunk or bicycle rack has the outline and the heights of
what the model fires on in real sweeps.
"""

from __future__ import annotations

import os
from dataclasses import replace
from pathlib import Path

import numpy as np
from lef_runtime.detector import Detector
from lef_runtime.geometry import transform_boxes
from lef_sim.sim import simulate_sequence
from lef_sim.sim_config import WORLDS, Clutter, sensor_preset
from lef_sim.sim_world import build_world
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.figure import Figure

from .phantoms import near_bins
from .real_eval import _scored, near_objects, real_frames

CROP_M = 1.6  # half the side of the square cut around a thing
RANGE_M = (6.0, 20.0)  # the simulated things shown lie this far from the sensor
HEIGHT_M = 3.5  # the side views' height axis


def _crop(points: np.ndarray, centre: np.ndarray, yaw: float) -> np.ndarray:
    """(n, 3) the points near `centre`: along and across `yaw`, and the height."""
    c, s = np.cos(yaw), np.sin(yaw)
    d = points[:, :2] - centre[:2]
    along, across = d[:, 0] * c + d[:, 1] * s, -d[:, 0] * s + d[:, 1] * c
    near = (np.abs(along) < CROP_M) & (np.abs(across) < CROP_M)
    return np.c_[along[near], across[near], points[near, 2]]


def simulated_things(seeds: tuple[int, ...] = (3, 4, 5), sensor: str = "hdl64e", per_kind: int = 2
                     ) -> list[tuple[str, np.ndarray]]:
    """[(kind, crop)] for each clutter density: that kind alone at five times its density in the named world
    (sim_config.WORLDS) that draws it most densely, in the first frame of each of `seeds` on `sensor`
    (KITTI's by default, on flat ground) until `per_kind` of the nearest things in RANGE_M that the parked
    vehicles do not hide are found."""
    out = []
    for name in (f for f in Clutter.__dataclass_fields__ if f.endswith("_per_100m")):
        clutter = Clutter(**{name: 5 * max(getattr(world, name) for world in WORLDS.values())})
        config = sensor_preset(sensor, clutter=clutter, max_tilt_deg=0.0)  # flat ground: level side views
        found = 0
        for seed in seeds:
            found += len(crops := _visible(seed, config, per_kind - found))
            out += [(name.removesuffix("_per_100m").replace("_", " "), crop) for crop in crops]
            if found == per_kind:
                break
    return out


def _visible(seed: int, config, count: int) -> list[np.ndarray]:
    """Crops of up to `count` clutter things of the first frame of `seed` in RANGE_M, nearest first, each
    with 15 returns above 0.3 m and up to 80 % of what a sensor at 1.7-2 m sees of it from there."""
    plain = build_world(np.random.default_rng(seed), 1, replace(config, clutter=Clutter()))
    world = build_world(np.random.default_rng(seed), 1, config)
    frame = simulate_sequence(seed, 1, config).frames[0]
    things = transform_boxes(np.linalg.inv(frame.pose), world.static_box[len(plain.static_box):])
    shown: list[np.ndarray] = []
    crops = []
    for box in things[np.argsort(np.hypot(things[:, 0], things[:, 1]))]:
        if len(crops) == count:
            break
        if not RANGE_M[0] <= np.hypot(box[0], box[1]) <= RANGE_M[1] or any(
                np.hypot(*(box[:2] - s[:2])) < 3 for s in shown):
            continue
        crop = _crop(frame.points, box, box[6])
        on = (np.abs(crop[:, 0]) < box[3] / 2 + 0.15) & (np.abs(crop[:, 1]) < box[4] / 2 + 0.15)
        if (on & (crop[:, 2] > 0.3)).sum() >= 15 and crop[on, 2].max() >= 0.8 * min(box[2] + box[5] / 2, 1.8):
            shown.append(box)
            crops.append(crop)
    return crops


def real_phantoms(root: str | os.PathLike, model: str | os.PathLike | None = None, count: int = 12
                  ) -> list[tuple[str, np.ndarray]]:
    """[(frame and class, crop)] of up to `count` pedestrian and cyclist boxes near no labelled object on
    the labelled real frames, at the model's default thresholds, the best-scored first."""
    detector = Detector(model)
    found = []
    for frame in real_frames(root):
        detector.reset()
        out = detector.step(frame.points, None, 0.0)
        boxes = out.boxes.astype(np.float64)
        keep = _scored(boxes, frame, detector.grid)
        phantom = keep & (out.labels > 0)
        phantom[keep] &= near_bins(boxes[keep], out.labels[keep], *near_objects(frame, detector.grid)) == 2
        for i in np.flatnonzero(phantom):  # every reader puts the ground near z = 0
            crop = _crop(frame.points, boxes[i], 0.0)
            found.append((float(out.scores[i]), f"{frame.name} {detector.grid.class_names[out.labels[i]]} "
                          f"{out.scores[i]:.2f}", crop))
    found.sort(key=lambda f: -f[0])
    return [(name, crop) for _, name, crop in found[:count]]


def draw(things: list[tuple[str, np.ndarray]], path: str | os.PathLike, columns: int = 6) -> Path:
    """The panel pairs of `things` (name, crop), `columns` things a row, into one PNG."""
    rows = -(-len(things) // columns)
    fig = Figure(figsize=(2.2 * columns, 4.0 * rows))
    FigureCanvasAgg(fig)
    for k, (name, crop) in enumerate(things):
        r, c = divmod(k, columns)
        top = fig.add_subplot(2 * rows, columns, 2 * r * columns + c + 1)
        side = fig.add_subplot(2 * rows, columns, (2 * r + 1) * columns + c + 1)
        above = crop[:, 2] > 0.15
        top.scatter(crop[above, 0], crop[above, 1], c=crop[above, 2], s=3, cmap="viridis", vmin=0,
                    vmax=HEIGHT_M)
        top.set(xlim=(-CROP_M, CROP_M), ylim=(-CROP_M, CROP_M), aspect="equal", xticks=[], yticks=[])
        top.set_title(name, fontsize=7)
        side.scatter(crop[:, 0], crop[:, 2], s=2, c="k")
        side.set(xlim=(-CROP_M, CROP_M), ylim=(0, HEIGHT_M), aspect="equal", xticks=[])
        side.tick_params(labelsize=6)
    fig.suptitle(f"Street clutter in the simulator and phantom boxes on real frames: points within "
                 f"{CROP_M} m, "
                 "BEV (colour: height 0-3.5 m) over the side view (height in m)", fontsize=9)
    fig.tight_layout()
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=75)
    return path


def clutter_vs_real(root: str | os.PathLike, output: str | os.PathLike, model: str | os.PathLike | None = None
                    ) -> dict:
    """Draw `output`/clutter_vs_real.png: every simulated kind, then the real phantoms. JSON-ready summary."""
    simulated = simulated_things()
    phantoms = real_phantoms(root, model)
    path = draw(simulated + [(f"real: {n}", crop) for n, crop in phantoms],
                Path(output) / "clutter_vs_real.png")
    return {"picture": str(path), "simulated": [{"kind": n, "points": len(c)} for n, c in simulated],
            "real_phantoms": [{"box": n, "points": len(c)} for n, c in phantoms]}
