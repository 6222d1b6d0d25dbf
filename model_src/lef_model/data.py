"""Training samples from the simulator: voxelized frames, FrameDrop history, point stacking."""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from lef_runtime import contract as c
from lef_runtime.geometry import relative_pose
from lef_runtime.sim import SimConfig, simulate_sequence
from lef_runtime.stacking import stack_sweeps
from lef_runtime.voxelize import voxelize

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


class SequenceSampler:
    """Frames of one simulated sequence, voxelized once, turned into recurrent samples."""

    def __init__(self, seed: int, num_frames: int, cfg: ModelConfig, sim: SimConfig | None = None) -> None:
        self.cfg = cfg
        self.frames = simulate_sequence(seed, num_frames, sim).frames
        stacking = cfg.fusion == "early_to_early"
        self.pillars = None if stacking else [voxelize(f.points, cfg.grid).as_inputs() for f in self.frames]

    def passes(self, indices: list[int]) -> list[Pass]:
        """The passes of a sample (stacking: one pass of the stacked sweeps)."""
        frames = self.frames
        if self.cfg.fusion == "early_to_early":
            picks = indices[-self.cfg.stack_frames:]
            stacked = stack_sweeps([frames[i].points for i in picks], [frames[i].pose for i in picks],
                                   [frames[i].timestamp for i in picks])
            inputs = voxelize(stacked, self.cfg.grid).as_inputs()
            last = frames[indices[-1]]
            return [Pass({**inputs, **_motion(None, last)}, last.boxes, last.labels)]
        out, prev = [], None
        for i in indices:
            f = frames[i]
            out.append(Pass({**self.pillars[i], **_motion(prev, f)}, f.boxes, f.labels))
            prev = f
        return out


def _motion(prev, cur) -> dict[str, np.ndarray]:
    if prev is None:
        return {c.PREV_FROM_CUR: np.eye(4, dtype=np.float32), c.DT: np.zeros(1, np.float32)}
    return {c.PREV_FROM_CUR: relative_pose(prev.pose, cur.pose).astype(np.float32),
            c.DT: np.array([cur.timestamp - prev.timestamp], np.float32)}
