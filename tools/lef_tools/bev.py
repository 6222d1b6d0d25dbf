"""Bird's-eye-view pictures (PNG) of a frame's points, ground truth and detections.

Drawn with matplotlib's Agg canvas on a `Figure` of its own (no pyplot, no screen, no global state),
so it is safe in threads and on headless machines. The view is from above in the vehicle frame:
x (forward) to the right, y (left) up, metres on both axes.
"""

from __future__ import annotations

import os
from collections.abc import Mapping, Sequence

import numpy as np
from lef_runtime.contract import CLASS_NAMES, Grid
from lef_runtime.errors import InputError
from lef_runtime.geometry import box_corners_bev
from lef_runtime.io.boxes import CLASS_COLORS, GROUND_TRUTH_COLOR, as_boxes
from matplotlib.axes import Axes
from matplotlib.backends.backend_agg import FigureCanvasAgg
from matplotlib.colors import LinearSegmentedColormap
from matplotlib.figure import Figure
from matplotlib.lines import Line2D

Z_RANGE = (-2.0, 4.0)  # metres: the grey scale of point heights, light (low) to black (high)
_HEIGHT_CMAP = LinearSegmentedColormap.from_list("lef_height", ["#d0d0d0", "#000000"])


def grid_extent(grid: Grid) -> float:
    """Half-width in metres of a square view that holds the model's whole grid."""
    g = grid
    return float(max(abs(g.x_min), abs(g.x_max), abs(g.y_min), abs(g.y_max)))


def _outline(ax: Axes, boxes: np.ndarray, colors: list, linewidth: float, heading_tick: bool) -> None:
    """Closed BEV outlines of (N, 7) boxes; with heading_tick, a line from the centre to the front face."""
    for box, corners, color in zip(boxes, box_corners_bev(boxes), colors, strict=True):
        ring = np.vstack([corners, corners[:1]])  # (5, 2)
        ax.plot(ring[:, 0], ring[:, 1], color=color, linewidth=linewidth, solid_joinstyle="miter")
        if heading_tick:
            front = corners[[0, 3]].mean(axis=0)  # corners 0 and 3 lie at +length/2
            ax.plot([box[0], front[0]], [box[1], front[1]], color=color, linewidth=linewidth)


def draw_bev(path: str | os.PathLike, points: np.ndarray, *, ground_truth: Mapping | None = None,
             detections: Mapping | None = None, class_names: Sequence[str] = CLASS_NAMES,
             extent: float = 51.2, title: str = "", dpi: int = 100, size_inches: float = 8.0,
             marked: np.ndarray | None = None, marked_label: str = "phantom (near no label)") -> None:
    """Write a PNG of size_inches * dpi pixels square showing [-extent, extent] metres around the ego.

    points (N, >=3) x, y, z in the vehicle frame, dotted in grey by z over Z_RANGE (darker is higher); points
    outside the view are not drawn. ground_truth {"boxes" (G, 7), "labels" (G,)} as green outlines;
    detections {"boxes" (D, 7), "labels" (D,), "scores" (D,)} as outlines in the class colour with a
    heading tick and the score beside the front corner. Either may be None or empty. marked (D,) bool:
    detections crossed out in red at their centre, named `marked_label` in the legend.
    """
    points = np.asarray(points, dtype=np.float64)
    points = points.reshape(0, 3) if points.size == 0 else points
    if points.ndim != 2 or points.shape[1] < 3:
        raise InputError("points", "shape (N, >=3): x, y, z", str(points.shape))
    fig = Figure(figsize=(size_inches, size_inches), dpi=dpi, layout="constrained")
    FigureCanvasAgg(fig)
    ax = fig.add_subplot()
    inside = (np.abs(points[:, 0]) <= extent) & (np.abs(points[:, 1]) <= extent)
    cloud = ax.scatter(points[inside, 0], points[inside, 1], c=points[inside, 2], s=0.5, cmap=_HEIGHT_CMAP,
                       vmin=Z_RANGE[0], vmax=Z_RANGE[1], linewidths=0, rasterized=True)
    fig.colorbar(cloud, ax=ax, shrink=0.6, pad=0.01, label="point height z (m)")
    legend = [Line2D([], [], marker=">", color="black", linestyle="", markersize=9, label="ego (forward +x)")]
    if ground_truth is not None:
        gt_boxes, _, _, _ = as_boxes(ground_truth["boxes"], ground_truth["labels"], None, None,
                                     len(class_names))
        _outline(ax, gt_boxes, [GROUND_TRUTH_COLOR] * len(gt_boxes), 2.0, heading_tick=False)
        legend.append(Line2D([], [], color=GROUND_TRUTH_COLOR, linewidth=2.0, label="ground truth"))
    if detections is not None:
        boxes, labels, scores, _ = as_boxes(detections["boxes"], detections["labels"], detections["scores"],
                                            None, len(class_names))
        colors = [CLASS_COLORS[label % len(CLASS_COLORS)] for label in labels]
        _outline(ax, boxes, colors, 1.2, heading_tick=True)
        for corner, score, color in zip(box_corners_bev(boxes)[:, 0], scores, colors, strict=True):
            ax.annotate(f"{score:.2f}", corner, color=color, fontsize=7, xytext=(2, 2),
                        textcoords="offset points", annotation_clip=True)
        legend += [Line2D([], [], color=CLASS_COLORS[i % len(CLASS_COLORS)], linewidth=1.2, label=name)
                   for i, name in enumerate(class_names)]
        if marked is not None and np.any(marked):
            centres = boxes[np.asarray(marked, dtype=bool), :2]
            ax.plot(centres[:, 0], centres[:, 1], linestyle="", marker="x", color="red", markersize=7,
                    markeredgewidth=1.5)
            legend.append(Line2D([], [], linestyle="", marker="x", color="red", markersize=7,
                                 markeredgewidth=1.5, label=marked_label))
    ax.plot([0.0], [0.0], marker=">", color="black", markersize=9)
    ax.set_xlim(-extent, extent)
    ax.set_ylim(-extent, extent)
    ax.set_aspect("equal")
    ax.set_xlabel("x forward (m)")
    ax.set_ylabel("y left (m)")
    ax.grid(True, linewidth=0.3, alpha=0.5)
    ax.legend(handles=legend, loc="upper right", fontsize=8, framealpha=0.85)
    if title:
        ax.set_title(title)
    fig.savefig(os.fspath(path), format="png", dpi=dpi)
