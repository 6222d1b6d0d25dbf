"""What the graph's fixed capacities cut on the labelled real frames, and whether a labelled object loses
cells to the cut (#35, "no silent cuts"), and the same for the voxel diffusion's new cells.

For every frame of `lef eval-real`'s set: the occupied pillars against the pillar capacity P (the
voxelizer keeps the nearest pillars), then the occupied cells at strides 2, 4 and 8 against the
backbone's coarse capacities (`downsample_cells` keeps the cells with the most children), each stride
built from what the finer one kept, as in the graph. A labelled object loses cells where a cell holding
one of its points is cut. The diffusion: the PyTorch model runs the frame as `lef eval-real` does (the
runtime loop, no history) and the new cells it wanted are listed best seed first without a capacity; those
beyond `diffusion_capacity` are cut, and an object loses cells where a cut cell's centre lies in its box
(BEV). A dense head has no diffusion.
    python experiments/capacity_cuts.py [DATA] [MODEL_CONFIG_CHECKPOINT] [OUT]
(defaults: ../shared/data/real, the shipped lef.pt, results/speed/capacity_cuts.json)
"""

from __future__ import annotations

import json
import sys
from dataclasses import replace
from pathlib import Path

import numpy as np
from lef_model.backend import TorchBackend
from lef_model.checkpoint import load_checkpoint
from lef_model.diffusion import Diffusion
from lef_runtime.detector import Detector
from lef_runtime.geometry import points_in_boxes
from lef_runtime.voxelize import voxelize
from lef_tools.real_eval import _scored, real_frames

ROOT = Path(__file__).resolve().parents[1]


def kept_coarse(cells: np.ndarray, capacity: int, cols: int) -> np.ndarray:
    """The coarse cells (row, col) of fine cells (n, 2) that `downsample_cells` keeps: the `capacity` with
    the most fine children, ties to the lower cell index."""
    coarse = cells // 2
    ids, counts = np.unique(coarse[:, 0] * cols + coarse[:, 1], return_counts=True)
    order = np.lexsort((ids, -counts))[:capacity]
    kept = ids[order]
    return np.stack([kept // cols, kept % cols], axis=1)


def diffusion_cuts(model, frame, boxes: np.ndarray) -> dict:
    """What the diffusion's capacity cuts on one frame, and how many labelled boxes hold a cut cell."""
    cfg, grid = model.cfg, model.cfg.grid
    unlimited = Diffusion(replace(cfg, diffusion_capacity=grid.rows * grid.cols))  # cells() has no weights
    seen = {}
    cells = model.diffusion.cells

    def recording(coords, valid, index, seg_logits):
        seen["all"] = unlimited.cells(coords, valid, index, seg_logits)[1].numpy()  # (u, 2), best seed first
        return cells(coords, valid, index, seg_logits)

    model.diffusion.cells = recording
    try:
        Detector(TorchBackend(model)).step(frame.points, None, 0.0)
    finally:
        del model.diffusion.cells
    wanted = seen["all"]
    cut = wanted[cfg.diffusion_capacity:]
    v = grid.voxel_size
    centres = np.c_[grid.x_min + (cut[:, 1] + 0.5) * v, grid.y_min + (cut[:, 0] + 0.5) * v]
    flat = np.c_[boxes[:, :2], np.zeros(len(boxes)), boxes[:, 3:5], np.full(len(boxes), 1e3), boxes[:, 6]] \
        if len(boxes) else np.zeros((0, 7))
    hit = points_in_boxes(np.c_[centres, np.zeros(len(centres))], flat)
    return {"wanted": int(len(wanted)), "capacity": cfg.diffusion_capacity, "cut": int(len(cut)),
            "objects_cut": int(hit.any(axis=0).sum())}


def frame_cuts(frame, cfg, model=None) -> dict:
    grid = cfg.grid
    pillars = voxelize(frame.points, grid)
    everything = voxelize(frame.points, replace(grid, max_pillars=grid.rows * grid.cols))
    kept = {tuple(rc) for rc in pillars.coords[pillars.num_points > 0].tolist()}
    all_cells = everything.coords[everything.num_points > 0]
    keep_gt = _scored(frame.boxes, frame, grid)
    boxes = frame.boxes[keep_gt]
    inside = (points_in_boxes(frame.points[:, :3], boxes) if len(boxes)
              else np.zeros((len(frame.points), 0), bool))
    v = grid.voxel_size
    col = np.floor((frame.points[:, 0] - grid.x_min) / v).astype(int)
    row = np.floor((frame.points[:, 1] - grid.y_min) / v).astype(int)
    object_cells = [{(r, c) for r, c in zip(row[inside[:, i]], col[inside[:, i]], strict=True)}
                    for i in range(len(boxes))]
    report = {"frame": frame.name, "objects": len(boxes),
              "pillars": {"occupied": int(len(all_cells)), "capacity": grid.max_pillars,
                          "cut": int(len(all_cells) - len(kept)),
                          "objects_cut": sum(bool(cells - kept) for cells in object_cells if cells)}}
    level = np.array(sorted(kept))
    for i, capacity in enumerate(cfg.coarse_capacity):
        stride = 2 ** (i + 1)
        shape_cols = -(-grid.cols // stride)
        wanted = {tuple(rc) for rc in (level // 2).tolist()}
        coarse = kept_coarse(level, capacity, shape_cols)
        kept_set = {tuple(rc) for rc in coarse.tolist()}
        # an object's cells at this stride that the finer stride passed on, and of those the ones cut here
        reached = [{(r // stride, c // stride) for r, c in cells} & wanted for cells in object_cells]
        report[f"stride_{stride}"] = {
            "occupied": len(wanted), "capacity": capacity, "cut": len(wanted) - len(coarse),
            "objects_cut": sum(bool(cells - kept_set) for cells in reached)}
        level = coarse
    if model is not None and model.diffusion is not None:
        report["diffusion"] = diffusion_cuts(model, frame, boxes)
    return report


def main(data: Path, checkpoint: Path, out: Path) -> None:
    model = load_checkpoint(checkpoint)[0].eval()
    cfg = model.cfg
    rows = [frame_cuts(frame, cfg, model) for frame in real_frames(data)]
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(json.dumps({"checkpoint": str(checkpoint), "frames": rows}, indent=1) + "\n")
    stages = ["pillars"] + [f"stride_{2 ** (i + 1)}" for i in range(len(cfg.coarse_capacity))] + \
        (["diffusion"] if "diffusion" in rows[0] else [])
    print(f"{'frame':<34}{'objects':>8}" + "".join(f"{s:>26}" for s in stages))
    for r in rows:
        print(f"{r['frame']:<34}{r['objects']:>8}" + "".join(
            f"{r[s].get('occupied', r[s].get('wanted')):>8}/{r[s]['capacity']:<6} cut {r[s]['cut']:>5} "
            f"({r[s]['objects_cut']})"
            for s in stages))


if __name__ == "__main__":
    main(Path(sys.argv[1] if len(sys.argv) > 1 else ROOT.parent / "shared" / "data" / "real"),
         Path(sys.argv[2] if len(sys.argv) > 2 else ROOT / "model_src" / "lef_model" / "weights" / "lef.pt"),
         Path(sys.argv[3] if len(sys.argv) > 3 else ROOT / "results" / "speed" / "capacity_cuts.json"))
