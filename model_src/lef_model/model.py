"""LEF: Late-to-Early temporal fusion for LiDAR 3D detection (He et al., IROS 2023), one frame per call.

Data flow of `forward` (paper sections in brackets):
  pillars -> PillarFeatureNet [III-B] -> union with the calibrated history [III-C] -> history fusion
  (2d -> d with tau(dt), eq. 1) -> window attention fusion [III-D] -> SWFormer backbone [III-B]
  -> foreground segmentation + CenterPoint head -> boxes and the next history state [III-B].
The fusion variants (config.fusion) move or remove the history: none (single frame), early_to_early
(stacked points with a time-lag channel, no history), late_to_late (history joined after the backbone).
"""

from __future__ import annotations

import torch
from lef_runtime import contract as c
from torch import Tensor, nn

from .attention import WindowAttentionLayer
from .backbone import Backbone
from .calibration import HistoryFusion, inverse_calibrate
from .config import ModelConfig
from .dense_head import DenseHead, head_grid
from .diffusion import Diffusion
from .heads import Heads, next_state, top_boxes
from .pillar_net import PillarFeatureNet
from .refine import refine_boxes
from .sparse import cell_ids, index_map, mask_rows, pad_rows, take


class FusionStage(nn.Module):
    """History fusion: join calibrated history and tau(dt) (2d -> d), then one window attention layer
    (self: keys are the fused union tokens; cross: the history tokens; mix: both). Both are residual and
    start as the identity, so LEF can begin from the single-frame model's weights (`lef train --init`)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        d = cfg.d_model
        self.history_sets = cfg.fusion_history_sets
        self.join = HistoryFusion(d, cfg.time_dim)
        cross = cfg.attention != "self" and cfg.window_fusion
        self.memory = nn.Linear(d + cfg.time_dim, d) if cross else None
        self.attention = (WindowAttentionLayer(d, cfg.heads, cfg.ffn_ratio, keys=cfg.attention,
                                               geometry=cfg.attention_geometry)
                          if cfg.window_fusion else None)
        if self.attention is not None:  # residual branches zero at the start: the stage starts as identity
            for layer in (self.attention.proj, self.attention.mlp[-1]):
                nn.init.zeros_(layer.weight)
                nn.init.zeros_(layer.bias)

    def forward(self, x: Tensor, history: Tensor, hist_index: Tensor, dt: Tensor, level) -> Tensor:
        fused, has = self.join(x, history, hist_index, dt)
        fused = mask_rows(fused, level.valid)
        if self.attention is None:
            return fused
        memory = None
        if self.memory is not None:
            h, _ = self.join.history_tokens(history, hist_index, dt)
            memory = self.memory(h)
        part = level.partitions[0]
        if not self.history_sets:
            return self.attention(fused, level.valid, part, memory, has)
        with_history = take(pad_rows(has[:, None].to(fused.dtype)), part.slot_token)[:, 0] > 0  # per slot
        # a cold start (no history token anywhere: the first frame, a reset) runs the layer on every set
        chosen = with_history.reshape(-1, part.set_size).any(dim=1) | ~has.any()
        sub, rows = part.restrict(chosen)
        x = take(pad_rows(fused), rows)  # (m, d): the empty slots read the zero row
        valid = take(pad_rows(level.valid[:, None].to(fused.dtype)), rows)[:, 0] > 0
        out = self.attention(x, valid, sub, None if memory is None else take(pad_rows(memory), rows),
                             take(pad_rows(has[:, None].to(fused.dtype)), rows)[:, 0] > 0)
        # each of the sets' tokens once; the empty slots add their zero rows to the extra row T, then dropped
        change = fused.new_zeros(fused.shape[0] + 1, fused.shape[1]).index_add(0, rows, out - x)
        return fused + change[:-1]


class LEF(nn.Module):
    """The per-frame detector. `step(inputs) -> outputs` keyed by the contract names (fixed shapes outside;
    inside, every token set holds only the occupied cells and one invalid sentinel)."""

    def __init__(self, cfg: ModelConfig) -> None:
        super().__init__()
        self.cfg = cfg
        d = cfg.d_model
        self.pillars = PillarFeatureNet(cfg.grid, cfg.pfn_dim)
        self.embed = nn.Linear(cfg.pfn_dim, d)
        self.fusion = FusionStage(cfg) if cfg.fusion in ("late_to_early", "late_to_late") else None
        self.backbone = Backbone(cfg)
        self.diffusion = Diffusion(cfg) if cfg.diffusion_kernel else None
        self.dense = (DenseHead(d, cfg.dense_blocks, cfg.dense_kernel, cfg.dense_pool) if cfg.head_stride == 2
                      else None)
        self.heads = Heads(d, len(cfg.grid.class_names), iou=bool(cfg.iou_alpha), axis=cfg.heading == "axis")

    def forward(self, inputs: dict[str, Tensor], dense: bool = True) -> dict[str, Tensor]:
        """All contract outputs plus the token outputs the losses need (same in train and eval): the
        stride-1 set's (token_*, seg_logits) and the head's (head_*, heat, regression and IoU logits).

        dense=False (the per-frame graph) runs the box regression on the top-M tokens only, and the
        "regression" entry is None; every contract output is the same function."""
        cfg, g = self.cfg, self.cfg.grid
        num_points = inputs[c.NUM_POINTS].to(torch.int64)
        kept = torch.nonzero(num_points > 0)[:, 0]  # the graph runs on the n filled pillars alone
        num_points = num_points[kept]
        pillar_coords = inputs[c.PILLAR_COORDS][kept].to(torch.int64).clamp(min=0)
        pillar_coords = torch.minimum(pillar_coords, torch.tensor([g.rows - 1, g.cols - 1]))
        pillar_valid = num_points > 0
        history_valid = inputs[c.HISTORY_VALID].to(torch.bool)
        if self.fusion is None:  # single frame and stacking ignore the history state
            history_valid = torch.zeros_like(history_valid)
        history_coords = inputs[c.HISTORY_COORDS].to(torch.int64)
        history_valid = history_valid & (history_coords[:, 0] >= 0) & (history_coords[:, 0] < g.rows) \
            & (history_coords[:, 1] >= 0) & (history_coords[:, 1] < g.cols)
        history = torch.where(history_valid[:, None], inputs[c.HISTORY_FEATURES],
                              torch.zeros_like(inputs[c.HISTORY_FEATURES]))  # (K, d), no NaN from padding
        dt = inputs[c.DT]

        pillar_x = self.embed(self.pillars(inputs[c.POINTS], kept, num_points, pillar_coords))  # (n, d)
        motion = inputs[c.PREV_FROM_CUR] if cfg.calibration else torch.eye(4, device=dt.device)  # ablation
        coords, valid, hist_index = inverse_calibrate(g, pillar_coords, pillar_valid, history_coords,
                                                      history_valid, motion)
        extra = coords.shape[0] - pillar_x.shape[0]  # the history-only cells and the sentinel
        x = torch.cat([pillar_x, pillar_x.new_zeros(extra, cfg.d_model)])  # (T, d)
        x = mask_rows(x, valid)
        levels = self.backbone.levels(coords, valid)
        if cfg.fusion == "late_to_early":
            x = self.fusion(x, history, hist_index, dt, levels[0])
        x = self.backbone(x, levels)  # (T, d) late-stage features
        if cfg.fusion == "late_to_late":
            x = self.fusion(x, history, hist_index, dt, levels[0])

        index, wanted = levels[0].index, torch.zeros(1, dtype=torch.int64, device=x.device)
        if self.diffusion is not None:  # new tokens around the foreground; the head runs on the union
            seeds = self.heads.seg(x)[:, 0]
            x, coords, valid, wanted = self.diffusion(x, coords, valid, index, seeds)
            n_cells = g.rows * g.cols
            index = index_map(cell_ids(coords, valid, g.cols, n_cells), n_cells)

        head = (x, coords, valid, index)  # the token set the box head runs on, and its grid
        if self.dense is not None:
            head = self.dense(x, index, cfg.stride_shape(0))
        head_x, head_coords, head_valid, head_index = head
        hg = head_grid(g, cfg.head_stride)
        seg = self.heads.seg(x)[:, 0]
        heat = self.heads.heatmap(head_x)
        reg = self.heads.regress(head_x) if dense else None
        iou = self.heads.iou(head_x)[:, 0] if dense and self.heads.iou is not None else None
        regress = ((lambda tokens: reg[tokens]) if dense
                   else (lambda tokens: self.heads.regress(head_x[tokens])))
        rescore = None
        if self.heads.iou is not None:
            rescore = ((lambda tokens: iou[tokens]) if dense
                       else (lambda tokens: self.heads.iou(head_x[tokens])[:, 0]))
        boxes, scores, labels, box_valid = top_boxes(hg, heat, regress, head_coords, head_valid, head_index,
                                                     cfg.min_box_score, rescore, cfg.iou_alpha)
        if cfg.refine:  # heading and centre refit to the points of the foreground pillars (refine.py)
            n = pillar_x.shape[0]
            boxes = refine_boxes(g, inputs[c.POINTS], kept, num_points, pillar_coords, torch.sigmoid(seg[:n]),
                                 cfg.foreground_threshold, boxes, scores, labels, box_valid)
        # The next state is drawn from the tokens this frame observed (the filled pillars, the first n):
        # a cell only the history covers is fused for one frame, then left out. Carried on, those cells
        # kept their foreground score and filled the state with a trail of stale cells (about two thirds
        # of K, most outside any object), older than the <= 2 earlier frames training unrolls.
        observed = valid & (torch.arange(coords.shape[0], device=valid.device) < pillar_x.shape[0])
        feats, cells, keep = next_state(x, coords, observed, seg, g.history_size, cfg.foreground_threshold)
        return {
            c.BOXES: boxes, c.SCORES: scores, c.LABELS: labels, c.BOX_VALID: box_valid,
            c.NEXT_HISTORY_FEATURES: feats, c.NEXT_HISTORY_COORDS: cells, c.NEXT_HISTORY_VALID: keep,
            c.DIFFUSION_OVERFLOW: (wanted - cfg.diffusion_capacity).clamp(min=0).to(torch.int32),
            "token_coords": coords, "token_valid": valid, "seg_logits": seg, "token_index": index,
            "head_coords": head_coords, "head_valid": head_valid, "head_index": head_index,
            "heat_logits": heat, "regression": reg, "iou_logits": iou, "diffusion_wanted": wanted,
        }

    def step(self, inputs: dict[str, Tensor]) -> dict[str, Tensor]:
        """The per-frame graph: contract inputs -> contract outputs (docs/design.md §3)."""
        out = self.forward(inputs, dense=False)
        return {name: out[name] for name in c.OUTPUT_NAMES}
