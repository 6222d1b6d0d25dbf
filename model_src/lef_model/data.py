"""Training samples from the simulator: voxelized frames, FrameDrop history, point stacking."""

from __future__ import annotations

from dataclasses import dataclass, replace

import numpy as np
from lef_runtime.contract import Grid
from lef_runtime.geometry import relative_pose, transform_boxes
from lef_runtime.stacking import stack_sweeps
from lef_runtime.voxelize import graph_inputs, voxelize
from lef_sim.sim import SimConfig, simulate_sequence

from .config import ModelConfig


@dataclass(frozen=True)
class Pass:
    """One recurrent pass: the frame's graph inputs except the history, and its ground truth."""

    inputs: dict[str, np.ndarray]  # points, num_points, pillar_coords, prev_from_cur, dt
    boxes: np.ndarray  # (G, 7) in this frame's vehicle frame
    labels: np.ndarray  # (G,)


def frame_drop(rng: np.random.Generator, target: int, max_history: int, window: int) -> list[int]:
    """Stochastic-length FrameDrop: 0..max_history earlier frames, drawn from the `window` frames
    before `target` (not necessarily adjacent), oldest first, then the target itself."""
    count = int(rng.integers(0, max_history + 1))
    earlier = np.arange(max(target - window, 0), target)
    chosen = np.sort(rng.choice(earlier, size=min(count, len(earlier)), replace=False))
    return [*chosen.tolist(), target]


def fixed_history(target: int, history: int) -> list[int]:
    """Without FrameDrop: always the `history` frames right before `target` (fewer at the start), then it."""
    return [*range(max(target - history, 0), target), target]


def crop_grid(grid: Grid, half: float, pillars: int, history: int) -> Grid:
    """A training crop: a (2 half)-metre square grid with the same pillar size and smaller capacities."""
    return replace(grid, x_min=-half, x_max=half, y_min=-half, y_max=half, max_pillars=pillars,
                   history_size=history, max_boxes=min(grid.max_boxes, 128))


def overlaps_grid(boxes: np.ndarray, grid: Grid) -> np.ndarray:
    """(G,) bool: the box's BEV footprint (its axis-aligned bound) reaches into the grid. A crop keeps
    every box it cuts, not only those whose centre it holds: a bus whose centre lies past the crop's
    edge would otherwise teach its visible half as background."""
    cos, sin = np.abs(np.cos(boxes[:, 6])), np.abs(np.sin(boxes[:, 6]))
    half_x = (boxes[:, 3] * cos + boxes[:, 4] * sin) / 2
    half_y = (boxes[:, 3] * sin + boxes[:, 4] * cos) / 2
    return ((boxes[:, 0] + half_x >= grid.x_min) & (boxes[:, 0] - half_x < grid.x_max)
            & (boxes[:, 1] + half_y >= grid.y_min) & (boxes[:, 1] - half_y < grid.y_max))


def crop_transform(centre: tuple[float, float], yaw: float) -> np.ndarray:
    """4x4 vehicle frame -> crop frame: move `centre` to the origin, then turn by `yaw` about z."""
    c, s = np.cos(yaw), np.sin(yaw)
    out = np.eye(4)
    out[:2, :2] = [[c, -s], [s, c]]
    out[:2, 3] = -(out[:2, :2] @ np.asarray(centre, dtype=np.float64))
    return out


class SequenceSampler:
    """Frames of one simulated sequence turned into recurrent training samples on a crop grid.

    Every layer of the model is per token or windowed with in-window positions, so its weights do
    not depend on the grid's extent: training runs on a crop of the full view centred at `centre`
    (both frames of a pass moved by the same offset), deployment on the full grid.
    """

    def __init__(self, seed: int, num_frames: int, cfg: ModelConfig, sim: SimConfig | None = None,
                 keep_cut_boxes: bool = True) -> None:
        self.cfg = cfg
        self.keep_cut_boxes = keep_cut_boxes  # False: only the boxes whose centre the crop holds
        self.frames = simulate_sequence(seed, num_frames, sim).frames

    def passes(self, indices: list[int], centre: tuple[float, float] = (0.0, 0.0), yaw: float = 0.0
               ) -> list[Pass]:
        """The passes of a sample (stacking: one pass of the stacked sweeps), in crop coordinates: every
        frame of the sample moved by the same offset to `centre`, then turned by `yaw` (radians) about
        it, so that the crop's vehicles point in every direction and not mostly along the ego's axis."""
        frames = self.frames
        shift = crop_transform(centre, yaw)  # vehicle frame -> crop frame
        if self.cfg.fusion == "early_to_early":
            picks = indices[-self.cfg.stack_frames:]
            stacked = stack_sweeps([frames[i].points for i in picks], [frames[i].pose for i in picks],
                                   [frames[i].timestamp for i in picks])
            return [self._pass(stacked, frames[indices[-1]], None, shift)]
        out, prev = [], None
        for i in indices:
            out.append(self._pass(frames[i].points, frames[i], prev, shift))
            prev = frames[i]
        return out

    def _pass(self, points: np.ndarray, frame, prev, shift: np.ndarray) -> Pass:
        grid = self.cfg.grid
        moved = points.copy()
        moved[:, :2] = points[:, :2] @ shift[:2, :2].T + shift[:2, 3]
        boxes = transform_boxes(shift, frame.boxes)
        if self.keep_cut_boxes:
            inside = overlaps_grid(boxes, grid)
        else:
            inside = ((boxes[:, 0] >= grid.x_min) & (boxes[:, 0] < grid.x_max)
                      & (boxes[:, 1] >= grid.y_min) & (boxes[:, 1] < grid.y_max))
        prev_from_cur, dt = None, 0.0
        if prev is not None:
            prev_from_cur = shift @ relative_pose(prev.pose, frame.pose) @ np.linalg.inv(shift)
            dt = frame.timestamp - prev.timestamp
        inputs = graph_inputs(grid, voxelize(moved, grid), None, prev_from_cur, dt)
        return Pass(inputs, boxes[inside].astype(np.float32), frame.labels[inside])
