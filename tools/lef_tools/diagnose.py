"""Which stage loses the vehicles: a swap test and the geometry of the token set (`lef diagnose`).

The PyTorch model runs over simulated validation sequences in the runtime's own `Detector` loop (same
input preparation, the state fed back). On every frame the dense token outputs are kept and compared
with the training targets built on the same tokens:

- the swap test: the graph's top-M selection run with the network's or the target's heatmap and the
  network's or the target's box regression, each scored by `metrics.evaluate` (no IoU rescoring in the
  swaps, so that each isolates one stage; the shipped score, rescored, is reported beside them);
- how many LEVEL_1 objects have a token on their centre cell, among the filled pillars and after
  voxel diffusion;
- the decoded centre error of the supervised tokens, by their distance from the object's centre;
- at each object's centre token (the heatmap target's peak), the error of each part of the regressed box
  and its 3D IoU, as it is and with the true centre put in: which part keeps a box under IoU 0.7;
- LEVEL_1 vehicles by length: the network's strongest vehicle heatmap value inside the box, the share
  the shipped boxes find at 3D IoU 0.1 and at 0.7, and at the centre token the regressed box's median 3D
  IoU and the share whose heading is more than 10 degrees off.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np
import torch
from lef_model.backend import TorchBackend
from lef_model.heads import decode_boxes, top_boxes
from lef_model.model import LEF
from lef_model.targets import build_targets, token_centres
from lef_runtime import contract as c
from lef_runtime.detector import Detector
from lef_runtime.errors import InputError
from lef_runtime.geometry import points_in_boxes
from lef_runtime.iou import iou_3d
from lef_runtime.postprocess import NMS_IOU, nms_bev  # the runtime's default IoU: the variant it runs
from lef_sim.evaluation import ground_truth_of
from lef_sim.metrics import LEVEL_1_MIN_POINTS, evaluate
from lef_sim.progress import Progress, quiet
from lef_sim.sim import SimConfig, iter_sequence

PART_NAMES = ("centre_m", "z_m", "log_length", "log_width", "log_height", "heading_deg", "iou_3d",
              "iou_3d_true_centre")
VARIANTS = ("network", "network_nms", "net_heat_net_box", "net_heat_target_box", "target_heat_net_box",
            "target_heat_target_box", "network_nms_long_placed")
LONG_M = 7.0  # metres: a long vehicle (the size breakdown's large bucket)
DISTANCE_EDGES = (0.5, 1.0, 1.5, 2.5, 5.0)  # metres from the centre: bins of the centre-error table
LENGTH_EDGES = (4.0, 7.0)  # metres: the vehicle size buckets of lef_runtime.geometry.size_bucket


class Recorder(TorchBackend):
    """A TorchBackend that also keeps the dense outputs and the inputs of the last step."""

    @torch.inference_mode()
    def step(self, inputs: dict[str, np.ndarray]) -> dict[str, np.ndarray]:
        self.inputs = {k: torch.from_numpy(np.ascontiguousarray(v)) for k, v in inputs.items()}
        self.dense = self.model(self.inputs, dense=True)
        return {k: self.dense[k].numpy() for k in c.OUTPUT_NAMES}


def _logit(p: torch.Tensor) -> torch.Tensor:
    return torch.logit(p.clamp(1e-4, 1 - 1e-4))


def select_boxes(model: LEF, out: dict, heat: torch.Tensor, reg: torch.Tensor, rescore: bool,
                 alpha: tuple[float, ...] | None = None) -> dict:
    """The graph's top-M selection on one frame's dense outputs with this heatmap and regression (and the
    IoU rescoring at `alpha`, the model's by default): boxes, scores, labels above the validity floor."""
    cfg, g = model.cfg, model.cfg.grid
    iou = out["iou_logits"]
    boxes, scores, labels, keep = top_boxes(
        g, heat, lambda t: reg[t], out["token_coords"], out["token_valid"], out["token_index"],
        cfg.min_box_score, (lambda t: iou[t]) if rescore and iou is not None else None,
        cfg.iou_alpha if alpha is None else alpha)
    keep = keep.numpy()
    return {"boxes": boxes.numpy()[keep], "scores": scores.numpy()[keep], "labels": labels.numpy()[keep]}


def _centre_cells(grid: c.Grid, boxes: np.ndarray) -> np.ndarray:
    return np.stack([np.floor((boxes[:, 1] - grid.y_min) / grid.voxel_size),
                     np.floor((boxes[:, 0] - grid.x_min) / grid.voxel_size)], axis=1).astype(np.int64)


def diagnose(model: LEF, seeds: Sequence[int], frames: int, threads: int = 2, progress: Progress = quiet,
             alphas: Sequence[float] = ()) -> dict:
    """The swap test, the centre-cell coverage and the centre error by distance, per class. JSON-ready.

    alphas: also rescore every frame's boxes with the IoU-aware score at each alpha (the same for every
    class), without and with NMS: the sweep that chooses the alpha a model ships with
    (`lef ship --alphas a,b,c`)."""
    if alphas and model.heads.iou is None:
        raise InputError("alphas", "a model with an IoU head", "a model without one")
    torch.set_num_threads(threads)
    g = model.cfg.grid
    recorder = Recorder(model)
    detector = Detector(recorder, score_threshold=model.cfg.min_box_score, nms_iou=None)  # NMS: a variant
    names = g.class_names
    truth, predicted = [], {v: [] for v in VARIANTS}
    swept = {(a, nms): [] for a in alphas for nms in (False, True)}
    covered = {name: {"objects": 0, "pillars": 0, "tokens": 0} for name in names}
    errors = {name: [] for name in names}  # (distance, centre error) of supervised tokens
    parts = {name: [] for name in names}  # per object at its centre token: PART_NAMES
    vehicles = []  # per LEVEL_1 vehicle: length, strongest heatmap value inside, best IoU of a shipped box
    centre_boxes = []  # per LEVEL_1 vehicle with a centre token: length, heading error (deg), 3D IoU there
    long_boxes = {"on_a_long_vehicle": [], "on_no_object": []}  # scores of kept vehicle boxes > 7 m
    for seed in progress(seeds, "sequences", len(seeds), "seq"):
        detector.reset()
        for frame in progress(iter_sequence(seed, frames, SimConfig()), f"seed {seed}", frames, "frame"):
            detector.step(frame.points, frame.pose, frame.timestamp)
            gt = ground_truth_of(frame, g)
            truth.append(gt)
            out = recorder.dense
            boxes, labels = torch.from_numpy(gt["boxes"]).float(), torch.from_numpy(gt["labels"]).long()
            targets = build_targets(g, out["token_coords"], out["token_valid"], boxes, labels,
                                    model.cfg.center_sigma_min, heading=model.cfg.heading)
            heat, reg = out["heat_logits"], out["regression"]
            target_heat = _logit(targets.heatmap)
            shipped = select_boxes(model, out, heat, reg, rescore=True)
            predicted["network"].append(shipped)
            order = nms_bev(shipped["boxes"], shipped["scores"], shipped["labels"], NMS_IOU)
            predicted["network_nms"].append({k: v[order] for k, v in shipped.items()})
            placed = place_long_vehicles(shipped, gt)
            order = nms_bev(placed["boxes"], placed["scores"], placed["labels"], NMS_IOU)
            predicted["network_nms_long_placed"].append({k: v[order] for k, v in placed.items()})
            _long_boxes(predicted["network_nms"][-1], gt, long_boxes)
            for variant, h, r in (("net_heat_net_box", heat, reg),
                                  ("net_heat_target_box", heat, targets.regression),
                                  ("target_heat_net_box", target_heat, reg),
                                  ("target_heat_target_box", target_heat, targets.regression)):
                predicted[variant].append(select_boxes(model, out, h, r, rescore=False))
            for a in alphas:
                got = select_boxes(model, out, heat, reg, True, (a,) * len(names))
                swept[(a, False)].append(got)
                order = nms_bev(got["boxes"], got["scores"], got["labels"], NMS_IOU)
                swept[(a, True)].append({k: v[order] for k, v in got.items()})
            _coverage(g, recorder.inputs, out, gt, covered)
            _centre_errors(g, out, targets, labels, errors)
            _part_errors(g, out, targets, gt, parts, centre_boxes)
            _vehicle_lengths(g, out, gt, shipped, vehicles)
    report = {"settings": {"seeds": list(seeds), "frames": frames, "min_box_score": model.cfg.min_box_score,
                           "nms_iou": NMS_IOU, "distance_edges_m": list(DISTANCE_EDGES)},
              "swap": {}, "centre_cell_has_token": {}, "centre_error_by_distance": {},
              "at_the_centre_token": {}, "vehicles_by_length": _by_length(vehicles, centre_boxes),
              "long_vehicle_boxes": {
                  where: {"per_frame": len(scores) / max(len(truth), 1),
                          "median_score": float(np.median(scores)) if scores else None}
                  for where, scores in long_boxes.items()}}
    if alphas:
        report["alpha_sweep"] = []
        for (a, nms), preds in swept.items():
            results = evaluate(truth, preds)
            row = {n: {"ap_3d": results["classes"][n]["LEVEL_1"]["ap_3d"],
                       "num_gt": results["classes"][n]["LEVEL_1"]["num_gt"]} for n in names}
            row[names[0]]["ap_3d_long"] = results["breakdowns"]["size"][names[0]]["large"]["LEVEL_1"]["ap_3d"]
            report["alpha_sweep"].append({"alpha": a, "nms": nms, **row})
    for variant, preds in predicted.items():
        results = evaluate(truth, preds)
        report["swap"][variant] = {n: {"ap_3d": results["classes"][n]["LEVEL_1"]["ap_3d"],
                                       "ap_bev": results["classes"][n]["LEVEL_1"]["ap_bev"],
                                       "num_gt": results["classes"][n]["LEVEL_1"]["num_gt"]} for n in names}
        long = results["breakdowns"]["size"][names[0]]["large"]["LEVEL_1"]
        report["swap"][variant][names[0]] |= {"ap_3d_long": long["ap_3d"], "num_gt_long": long["num_gt"]}
    for name in names:
        rows = np.array(parts[name]).reshape(-1, len(PART_NAMES))
        report["at_the_centre_token"][name] = {
            "objects": len(rows), **{part: float(np.median(rows[:, i])) if len(rows) else None
                                     for i, part in enumerate(PART_NAMES)},
            "iou_3d_at_least_0.7": float((rows[:, -2] >= 0.7).mean()) if len(rows) else None,
            "iou_3d_true_centre_at_least_0.7": float((rows[:, -1] >= 0.7).mean()) if len(rows) else None}
        cov = covered[name]
        report["centre_cell_has_token"][name] = {
            "objects": cov["objects"], "filled_pillars": cov["pillars"] / max(cov["objects"], 1),
            "after_diffusion": cov["tokens"] / max(cov["objects"], 1)}
        pairs = np.array(errors[name]).reshape(-1, 2)
        bins = np.digitize(pairs[:, 0], DISTANCE_EDGES)
        report["centre_error_by_distance"][name] = [
            {"tokens": int((bins == b).sum()),
             "median_m": float(np.median(pairs[bins == b, 1])) if (bins == b).any() else None}
            for b in range(len(DISTANCE_EDGES) + 1)]
    return report


def _coverage(g: c.Grid, inputs: dict, out: dict, gt: dict, covered: dict) -> None:
    level_1 = gt["num_points"] >= LEVEL_1_MIN_POINTS
    if not level_1.any():
        return
    cells = _centre_cells(g, gt["boxes"][level_1])
    filled = inputs[c.NUM_POINTS].numpy() > 0
    pillars = set(map(tuple, inputs[c.PILLAR_COORDS].numpy()[filled].astype(np.int64).tolist()))
    valid = out["token_valid"].numpy()
    tokens = set(map(tuple, out["token_coords"].numpy()[valid].tolist()))
    for cell, label in zip(map(tuple, cells.tolist()), gt["labels"][level_1], strict=True):
        entry = covered[g.class_names[int(label)]]
        entry["objects"] += 1
        entry["pillars"] += cell in pillars
        entry["tokens"] += cell in tokens


def _centre_errors(g: c.Grid, out: dict, targets, labels: torch.Tensor, errors: dict) -> None:
    rows = torch.nonzero(targets.regression_weight > 0)[:, 0]
    if len(rows) == 0:
        return
    coords = out["token_coords"][rows]
    box = targets.boxes[targets.assigned[rows]]
    decoded = decode_boxes(g, coords, out["regression"][rows])
    distance = torch.linalg.norm(token_centres(g, coords) - box[:, :2], dim=1)
    error = torch.linalg.norm(decoded[:, :2] - box[:, :2], dim=1)
    label = labels[targets.assigned[rows]]
    for k, name in enumerate(g.class_names):
        pick = label == k
        errors[name].extend(zip(distance[pick].tolist(), error[pick].tolist(), strict=True))


def _part_errors(g: c.Grid, out: dict, targets, gt: dict, parts: dict, centre_boxes: list) -> None:
    """Per LEVEL_1 object, at the token the heatmap target peaks on: the regressed box's errors (and per
    vehicle its length, heading error and IoU into centre_boxes)."""
    peaks = targets.heatmap.amax(dim=1) >= 1.0
    rows = torch.nonzero(peaks)[:, 0]
    if len(rows) == 0:
        return
    box = targets.boxes[targets.assigned[rows]]
    keep = torch.from_numpy(gt["num_points"] >= LEVEL_1_MIN_POINTS)[targets.assigned[rows]]
    rows, box = rows[keep], box[keep]
    if len(rows) == 0:
        return
    label = torch.from_numpy(gt["labels"]).long()[targets.assigned[rows]]
    pred = decode_boxes(g, out["token_coords"][rows], out["regression"][rows])
    heading = torch.remainder(pred[:, 6] - box[:, 6] + np.pi / 2, np.pi) - np.pi / 2  # a flip keeps the IoU
    centred = pred.clone()
    centred[:, :2] = box[:, :2]
    iou = iou_3d(pred.numpy(), box.numpy()).diagonal().copy()
    iou_centred = iou_3d(centred.numpy(), box.numpy()).diagonal().copy()
    values = torch.stack([torch.linalg.norm(pred[:, :2] - box[:, :2], dim=1), (pred[:, 2] - box[:, 2]).abs(),
                          *(torch.log(pred[:, i] / box[:, i]).abs() for i in (3, 4, 5)),
                          torch.rad2deg(heading.abs()), torch.from_numpy(iou).float(),
                          torch.from_numpy(iou_centred).float()], dim=1)
    for k, name in enumerate(g.class_names):
        parts[name].extend(values[label == k].tolist())
    vehicle = label == 0
    heading, iou = values[vehicle, 5].tolist(), values[vehicle, 6].tolist()
    centre_boxes.extend(zip(box[vehicle, 3].tolist(), heading, iou, strict=True))


def place_long_vehicles(shipped: dict, gt: dict) -> dict:
    """The shipped boxes with each LEVEL_1 vehicle longer than LONG_M given its true box in place of the
    best-scoring vehicle box on it (3D IoU >= 0.1); a long vehicle no box reaches is left unfound."""
    boxes = shipped["boxes"].copy()
    vehicle = np.nonzero(shipped["labels"] == 0)[0]
    pick = (gt["labels"] == 0) & (gt["num_points"] >= LEVEL_1_MIN_POINTS) & (gt["boxes"][:, 3] > LONG_M)
    if len(vehicle) and pick.any():
        iou = iou_3d(boxes[vehicle].astype(np.float64), gt["boxes"][pick].astype(np.float64))  # (V, L)
        for k, truth in enumerate(gt["boxes"][pick]):
            on = vehicle[iou[:, k] >= 0.1]
            if len(on):
                boxes[on[np.argmax(shipped["scores"][on])]] = truth
    return {**shipped, "boxes": boxes}


def _long_boxes(kept: dict, gt: dict, long_boxes: dict) -> None:
    """The scores of the kept vehicle boxes longer than LONG_M, on a long vehicle or on no object (3D IoU
    < 0.1 with every ground-truth box)."""
    pick = (kept["labels"] == 0) & (kept["boxes"][:, 3] > LONG_M)
    if not pick.any():
        return
    boxes = kept["boxes"][pick].astype(np.float64)
    iou = iou_3d(boxes, gt["boxes"].astype(np.float64)) if len(gt["boxes"]) else np.zeros((len(boxes), 0))
    on = iou.argmax(axis=1) if iou.shape[1] else np.zeros(len(boxes), np.int64)
    hit = iou.max(axis=1) >= 0.1 if iou.shape[1] else np.zeros(len(boxes), bool)
    long_truth = hit & (gt["labels"][on] == 0) & (gt["boxes"][on, 3] > LONG_M) if iou.shape[1] else hit
    long_boxes["on_a_long_vehicle"].extend(kept["scores"][pick][long_truth].tolist())
    long_boxes["on_no_object"].extend(kept["scores"][pick][~hit].tolist())


def _vehicle_lengths(g: c.Grid, out: dict, gt: dict, shipped: dict, vehicles: list) -> None:
    pick = (gt["labels"] == 0) & (gt["num_points"] >= LEVEL_1_MIN_POINTS)
    if not pick.any():
        return
    boxes = gt["boxes"][pick].astype(np.float64)
    flat = boxes.copy()
    flat[:, 2] = 0.0  # BEV: the token centres are put at each box's height
    xy = token_centres(g, out["token_coords"]).numpy()
    cells = np.column_stack([xy, np.zeros(len(xy))])
    inside = points_in_boxes(cells, flat).T & out["token_valid"].numpy()  # (G, T)
    heat = torch.sigmoid(out["heat_logits"][:, 0]).numpy()
    strongest = np.where(inside, heat[None], 0.0).max(axis=1)
    found = shipped["boxes"][shipped["labels"] == 0].astype(np.float64)
    best = iou_3d(boxes, found).max(axis=1) if len(found) else np.zeros(len(boxes))
    vehicles.extend(zip(boxes[:, 3].tolist(), strongest.tolist(), best.tolist(), strict=True))


def _by_length(vehicles: list, centre_boxes: list) -> dict:
    rows = np.array(vehicles).reshape(-1, 3)
    bucket = np.digitize(rows[:, 0], LENGTH_EDGES)
    at_centre = np.array(centre_boxes).reshape(-1, 3)
    centre_bucket = np.digitize(at_centre[:, 0], LENGTH_EDGES)
    report = {}
    for b, name in enumerate((f"<{LENGTH_EDGES[0]:g} m", f"{LENGTH_EDGES[0]:g}-{LENGTH_EDGES[1]:g} m",
                              f">{LENGTH_EDGES[1]:g} m")):
        r = rows[bucket == b]
        report[name] = {"objects": len(r),
                        "median_strongest_heat": float(np.median(r[:, 1])) if len(r) else None,
                        "found_iou_0.1": float((r[:, 2] >= 0.1).mean()) if len(r) else None,
                        "found_iou_0.7": float((r[:, 2] >= 0.7).mean()) if len(r) else None}
        a = at_centre[centre_bucket == b]
        report[name] |= {"centre_token_objects": len(a),
                         "centre_token_iou_3d": float(np.median(a[:, 2])) if len(a) else None,
                         "centre_token_heading_over_10_deg": float((a[:, 1] > 10).mean()) if len(a) else None}
    return report


def format_report(report: dict) -> str:
    """The three tables as text."""
    names = list(report["centre_cell_has_token"])
    lines = ["LEVEL_1 3D AP (%) by variant (heatmap x box regression; 'network' = the graph's rescored "
             "score)", f"{'variant':<24}" + "".join(f"{n:>12}" for n in names)]
    lines[-1] += f"{'> 7 m':>12}"
    for variant, per in report["swap"].items():
        lines.append(f"{variant:<24}" + "".join(f"{100 * (per[n]['ap_3d'] or 0):>12.1f}" for n in names)
                     + f"{100 * (per[names[0]]['ap_3d_long'] or 0):>12.1f}")
    lines += ["", "LEVEL_1 objects whose centre cell has a token",
              f"{'class':<12}{'objects':>8}{'pillars':>9}{'+diffusion':>12}"]
    for name, cov in report["centre_cell_has_token"].items():
        lines.append(f"{name:<12}{cov['objects']:>8}{100 * cov['filled_pillars']:>8.0f}%"
                     f"{100 * cov['after_diffusion']:>11.0f}%")
    edges = report["settings"]["distance_edges_m"]
    heads = [f"<{edges[0]}", *(f"{a}-{b}" for a, b in zip(edges, edges[1:], strict=False)), f">{edges[-1]}"]
    lines += ["", "median decoded centre error (m) of supervised tokens, by distance from the centre (m)",
              f"{'class':<12}" + "".join(f"{h:>10}" for h in heads)]
    for name, bins in report["centre_error_by_distance"].items():
        cells = ("-" if b["median_m"] is None else f"{b['median_m']:.2f}" for b in bins)
        lines.append(f"{name:<12}" + "".join(f"{cell:>10}" for cell in cells))
    lines += ["", "at each LEVEL_1 object's centre token: median error of each part of the box, and the "
              "share of boxes at 3D IoU >= 0.7 (as regressed / with the true centre)",
              f"{'class':<12}{'objects':>8}{'centre m':>9}{'z m':>6}{'|log l|':>8}{'|log w|':>8}"
              f"{'|log h|':>8}{'head deg':>9}{'IoU':>6}{'>=0.7':>7}{'centred':>8}"]
    for name, r in report["at_the_centre_token"].items():
        if not r["objects"]:
            continue
        lines.append(f"{name:<12}{r['objects']:>8}{r['centre_m']:>9.2f}{r['z_m']:>6.2f}{r['log_length']:>8.3f}"
                     f"{r['log_width']:>8.3f}{r['log_height']:>8.3f}{r['heading_deg']:>9.1f}{r['iou_3d']:>6.2f}"
                     f"{100 * r['iou_3d_at_least_0.7']:>6.0f}%"
                     f"{100 * r['iou_3d_true_centre_at_least_0.7']:>7.0f}%")
    lines += ["", "LEVEL_1 vehicles by length: the strongest vehicle heatmap value inside the box (median), "
              "the share a shipped box finds at 3D IoU 0.1 / 0.7, and at the centre token the median 3D IoU "
              "and the share with the heading > 10 degrees off",
              f"{'length':<12}{'objects':>8}{'heat':>7}{'IoU 0.1':>9}{'IoU 0.7':>9}{'centre IoU':>11}"
              f"{'head>10':>9}"]
    for name, r in report["vehicles_by_length"].items():
        if r["objects"]:
            iou, turned = r["centre_token_iou_3d"], r["centre_token_heading_over_10_deg"]
            lines.append(f"{name:<12}{r['objects']:>8}{r['median_strongest_heat']:>7.2f}"
                         f"{100 * r['found_iou_0.1']:>8.0f}%{100 * r['found_iou_0.7']:>8.0f}%"
                         + ("" if iou is None else f"{iou:>11.2f}{100 * turned:>8.0f}%"))
    lines += ["", f"{names[0]} boxes longer than {LONG_M:g} m that NMS keeps, per frame (median score)"]
    for where, r in report["long_vehicle_boxes"].items():
        score = "-" if r["median_score"] is None else f"{r['median_score']:.2f}"
        lines.append(f"{where.replace('_', ' '):<20}{r['per_frame']:>8.1f}{score:>8}")
    if report.get("alpha_sweep"):
        lines += ["", f"LEVEL_1 3D AP (%) with the IoU-aware score heat^(1-a) * iou^a, without and with "
                  f"rotated-BEV NMS at {report['settings']['nms_iou']}",
                  f"{'alpha':>6}{'nms':>5}" + "".join(f"{n:>12}" for n in names) + f"{'> 7 m':>12}"]
        for row in report["alpha_sweep"]:
            lines.append(f"{row['alpha']:>6}{'on' if row['nms'] else 'off':>5}"
                         + "".join(f"{100 * (row[n]['ap_3d'] or 0):>12.1f}" for n in names)
                         + f"{100 * (row[names[0]]['ap_3d_long'] or 0):>12.1f}")
    return "\n".join(lines)
