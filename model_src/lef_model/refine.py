"""Box refinement inside the graph: each vehicle box's heading and centre refit to its points.

The network finds vehicles but places them loosely: their centre is regressed from an outline, a median
0.3 m off for the vehicles along the ego's axis and about 1 m for oblique ones, whose heading it also
keeps on the grid's axes. The points themselves give both. For each of the best-scoring vehicle boxes,
the points of the nearest foreground pillars that lie near the box and within its height are read; the
box's axis becomes that of the rectangle whose edges they hug most closely (the closeness criterion of
L-shape fitting, Zhang et al., IV 2017: the sum over the points of 1 / their distance to the nearest
edge; of the four headings on that axis, the one within 45 degrees of the network's), and its centre
is set from the edges the sensor sees: the box's length and width (the network's) hang from the nearer
end of the points' extent along each axis, or, where the sensor lies within that extent, slide from
one end's hang to the other's (`hang`). A box with too few such points, or whose refit would move its
centre by more than MAX_SHIFT_M, is kept; every step is continuous in the points but the choice of
axis, so onnxruntime and PyTorch agree. The size, z, score and label
are the network's. No weights: any model can run it (ModelConfig.refine).
"""

from __future__ import annotations

import math

import torch
from lef_runtime.contract import Grid
from torch import Tensor

ANGLES = 15  # candidate axes over [0, 90 degrees), 6 degrees apart
CANDIDATES = 2048  # the most likely foreground pillars, among which each box's nearest are found
PILLARS = 96  # the foreground pillars nearest a box whose points it reads
REFINED = 32  # the best-scoring vehicle boxes refined
POINTS_PER_PILLAR = 4  # the first points of each pillar read
MIN_POINTS = 8  # fewer points near a box: it is kept as the network gave it
MARGIN_M = 0.3  # points above the box's bottom + this and below its top + this
REACH_M = 0.3  # and within its half diagonal + this of its centre
MAX_SHIFT_M = 0.75  # a refit that moves the centre farther is dropped: the box stays the network's
BLEND_M = 0.25  # ... and one that moves it by MAX_SHIFT_M - BLEND_M to MAX_SHIFT_M is taken in part
CLOSE_M = 0.01  # the closeness criterion's floor on a point's distance to its nearest edge
FAR = 1e9
# The criterion, ANGLES, PILLARS and REACH_M were chosen on simulated validation seeds 4-7, not on the
# model card's seeds 0-3; MAX_SHIFT_M on those seeds and the real frames (results/model_card.md).


def wrap_quarter(x: Tensor) -> Tensor:
    """x in radians wrapped into [-45, 45) degrees: the nearest of x + k * 90 degrees to 0."""
    q = math.pi / 2
    return x - torch.floor(x / q + 0.5) * q


def refine_boxes(grid: Grid, points: Tensor, rows: Tensor, num_points: Tensor, coords: Tensor,
                 foreground: Tensor, threshold: float, boxes: Tensor, scores: Tensor, labels: Tensor,
                 valid: Tensor) -> Tensor:
    """The boxes (M, 7) with the best-scoring vehicle ones refit to their points (see the module).

    points (P, S, F) the padded input; rows (n,) the filled pillars' rows in it, with their num_points
    (n,), cells coords (n, 2) and foreground probability (n,): of those above threshold, the CANDIDATES
    most likely are read. boxes (M, 7), scores (M,), labels (M,), valid (M,).
    """
    m, s, n = boxes.shape[0], min(points.shape[1], POINTS_PER_PILLAR), rows.shape[0]
    r, k = min(REFINED, m), PILLARS
    vehicle = valid & (labels == 0)
    _, sel = torch.topk(torch.where(vehicle, scores, scores.new_full((m,), -1.0)), r)  # (R,)
    box = boxes[sel]  # (R, 7)
    # the candidate pillars; an empty one after the filled ones stands in where there are fewer
    prob, cand = torch.topk(torch.cat([foreground, foreground.new_full((CANDIDATES,), -1.0)]), CANDIDATES)
    cand_ok = prob > threshold
    cand = cand.clamp(max=n)
    rows = torch.cat([rows, rows.new_zeros(1)])[cand]
    num_points = torch.cat([num_points, num_points.new_zeros(1)])[cand] * cand_ok.to(num_points.dtype)
    coords = torch.cat([coords, coords.new_zeros(1, 2)])[cand]
    v = grid.voxel_size
    centre = torch.stack([grid.x_min + (coords[:, 1].to(box.dtype) + 0.5) * v,
                          grid.y_min + (coords[:, 0].to(box.dtype) + 0.5) * v], dim=1)  # (C, 2)
    dist = ((box[:, None, :2] - centre[None]) ** 2).sum(-1)  # (R, C) squared
    dist = torch.where(cand_ok[None, :], dist, dist.new_full((), FAR))
    near, pillar = torch.topk(dist, k, dim=1, largest=False)  # (R, K)
    found = near < FAR / 2
    slot_ok = torch.arange(s, device=points.device)[None, None, :] < num_points[pillar][..., None]
    pts = torch.where(slot_ok[..., None], points[rows[pillar]][:, :, :s, :3], 0.0)  # (R, K, S, 3), no padding
    q = pts[..., :2] - box[:, None, None, :2]  # relative to the box centre
    z, half = pts[..., 2], box[:, 5:6, None] / 2
    reach = (box[:, 3] ** 2 + box[:, 4] ** 2).sqrt()[:, None, None] / 2 + REACH_M
    near_box = found[..., None] & slot_ok & (q.norm(dim=-1) < reach)
    inside = near_box & (z > box[:, 2:3, None] - half + MARGIN_M) & (z < box[:, 2:3, None] + half + MARGIN_M)
    q, inside = q.reshape(r, k * s, 2), inside.reshape(r, k * s)
    count = inside.sum(dim=1)
    pen = (~inside).to(q.dtype)[..., None] * FAR  # (R, N, 1): masked points fall out of min and max

    angle = torch.arange(ANGLES, device=q.device, dtype=q.dtype) * (math.pi / 2 / ANGLES)  # (A,)
    u = q[..., 0:1] * torch.cos(angle) + q[..., 1:2] * torch.sin(angle)  # (R, N, A)
    w = q[..., 1:2] * torch.cos(angle) - q[..., 0:1] * torch.sin(angle)
    u_lo, u_hi = (u + pen).amin(1, keepdim=True), (u - pen).amax(1, keepdim=True)
    w_lo, w_hi = (w + pen).amin(1, keepdim=True), (w - pen).amax(1, keepdim=True)
    gap = torch.minimum(torch.minimum(u - u_lo, u_hi - u), torch.minimum(w - w_lo, w_hi - w))  # nearest edge
    closeness = ((1.0 - pen[..., 0:1] / FAR) / gap.clamp(min=CLOSE_M)).sum(1)  # (R, A), masked points 0
    axis = angle[closeness.argmax(dim=1)]  # (R,)
    turn = wrap_quarter(axis - box[:, 6])  # to the fitted axis nearest the network's heading
    heading = box[:, 6] + turn  # unwrapped: only its sine and cosine are read below

    c, sn = torch.cos(heading)[:, None], torch.sin(heading)[:, None]
    lx, ly = q[..., 0] * c + q[..., 1] * sn, q[..., 1] * c - q[..., 0] * sn  # (R, N) in the refit box frame
    sensor_x = -(box[:, 0:1] * c + box[:, 1:2] * sn)[:, 0]  # the sensor (the origin) in that frame
    sensor_y = -(box[:, 1:2] * c - box[:, 0:1] * sn)[:, 0]
    pen2 = pen[..., 0]

    def hang(t: Tensor, sensor: Tensor, size: Tensor) -> Tensor:
        """The centre along one axis: hung from the nearer end of the extent [lo, hi], and where the sensor
        lies within it, slid from one end's hang to the other's as it moves along (the middle halfway)."""
        lo, hi = (t + pen2).amin(1), (t - pen2).amax(1)
        along = ((sensor - lo) / (hi - lo).clamp(min=1e-3)).clamp(0.0, 1.0)
        return (lo + size / 2) * (1.0 - along) + (hi - size / 2) * along

    cx, cy = hang(lx, sensor_x, box[:, 3]), hang(ly, sensor_y, box[:, 4])
    c, sn = c[:, 0], sn[:, 0]
    moved = torch.stack([box[:, 0] + cx * c - cy * sn, box[:, 1] + cx * sn + cy * c], dim=1)
    shift = ((moved - box[:, :2]) ** 2).sum(1).sqrt()
    # all of the refit up to MAX_SHIFT_M - BLEND_M of shift, none of it from MAX_SHIFT_M, linear between
    weight = ((MAX_SHIFT_M - shift) / BLEND_M).clamp(0.0, 1.0) * (vehicle[sel] & (count >= MIN_POINTS))
    # where, not a product with weight 0: a box without points has an extent of -+FAR, its `moved` out of
    # float16's range in the fp16 variant, and 0 * inf would be NaN
    taken = weight > 0
    xy = torch.where(taken[:, None], box[:, :2] + weight[:, None] * (moved - box[:, :2]), box[:, :2])
    yaw = torch.where(taken, box[:, 6] + weight * turn, box[:, 6])
    yaw = torch.atan2(torch.sin(yaw), torch.cos(yaw))  # into (-180, 180]
    new = torch.cat([xy, box[:, 2:6], yaw[:, None]], dim=1)
    return boxes.index_copy(0, sel, new)
