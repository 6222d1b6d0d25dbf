"""The model's one configuration: frozen, explicit, stored in every checkpoint."""

from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field, replace

from lef_runtime.contract import STACKED_POINT_FEATURES, Grid

from .options import choice, counts, flag, number, odd_or_zero, option

FUSIONS = ("late_to_early", "none", "early_to_early", "late_to_late")
ATTENTIONS = ("self", "cross", "mix")


# The values of the parts added since the first checkpoints, for a stored config that lacks them.
LEGACY = {"diffusion_kernel": 0, "iou_alpha": (), "attention_geometry": False, "local_conv": 0,
          "heading": "sincos", "refine": False, "upsample_position": False, "head_stride": 1,
          "diffusion_layers": 2, "diffusion_sparse": False, "fusion_history_sets": False}
HEADINGS = ("axis", "sincos")


@dataclass(frozen=True)
class ModelConfig:
    grid: Grid = field(default_factory=Grid)  # BEV grid and graph capacities (the ONNX contract)
    fusion: str = option("late_to_early", parse=choice(FUSIONS),
                         help="temporal fusion: late_to_early (LEF), none (single frame), early_to_early "
                         "(point stacking), late_to_late")
    attention: str = option("self", parse=choice(ATTENTIONS),
                            help="the fusion's window attention keys: self, cross (the history) or mix "
                            "(both)")
    stack_frames: int = 3  # early_to_early only: frames stacked (the current one included)
    d_model: int = 64  # token width d; the history state carries d-wide features
    heads: int = 4  # attention heads
    window: int = 10  # window edge in cells at every stride (paper: 10 x 10)
    set_size: int = 16  # tokens per attention set; a window of n tokens splits into ceil(n / set_size) sets
    stage_blocks: tuple[int, ...] = option((0, 2, 1, 1), parse=counts(4, low=0), metavar="N,N,N,N",
                                           help="window attention blocks (a regular and a shifted layer "
                                           "each) at strides 1, 2, 4 and 8; with --init, the blocks the "
                                           "checkpoint has start from its weights")
    coarse_capacity: tuple[int, ...] = (4096, 2048, 1024)  # token capacity of each coarser stride
    ffn_ratio: int = 2  # transformer MLP hidden width = ffn_ratio * d_model
    pfn_dim: int = 32  # pillar feature net width
    time_dim: int = 16  # sinusoidal time encoding width
    min_box_score: float = 0.05  # boxes below this score are marked invalid inside the graph
    foreground_threshold: float = 0.3  # seg score a token needs to join the next history state
    calibration: bool = True  # inverse calibration of the history (off: the history stays in place)
    # The fusion's window attention only on the attention sets that hold a history token (the others keep
    # the join's output): the history reaches no other set, and the layer costs a fraction of its tokens.
    # A frame with no history token at all (a cold start) runs it on every set, as the full layer does.
    fusion_history_sets: bool = option(False, parse=flag,
                                       help="run the fusion's window attention only on the attention sets "
                                       "that hold a history token (the rest keep the join's output); on "
                                       "every set in a frame with no history")
    window_fusion: bool = option(True, parse=flag,
                                 help="the window attention layer of the fusion stage (off: the history "
                                 "joins each token of its own cell alone, 2d -> d)")
    center_sigma_min: float = 0.32  # metres: smallest Gaussian sigma of the centre heatmap target
    # Voxel diffusion (SWFormer): each of the `diffusion_seeds` most confident foreground tokens spawns
    # the empty cells of its k x k neighbourhood (k = diffusion_kernel, 0 = off), at most
    # `diffusion_capacity` of them, so that object centres have a token before the head runs.
    diffusion_kernel: int = option(9, parse=odd_or_zero, metavar="K",
                                   help="the voxel diffusion's K x K neighbourhood for the stride-1 head "
                                   "(odd K; 0: no diffusion)")
    diffusion_seeds: int = 1024
    diffusion_capacity: int = 4096
    diffusion_layers: int = option(2, parse=number(int, 1, 2),
                                   help="window attention layers of the diffusion block over the seeds and "
                                   "new cells: 2 (regular and shifted) or 1 (the regular partition alone)")
    # beyond each seed's own 3 x 3, only the cells of even row and column of the grid: the same +-4-cell
    # reach, a quarter of the far cells (the union over neighbouring seeds stays a lattice); every cell is
    # at most one row and one column from a new or occupied one
    diffusion_sparse: bool = option(False, parse=flag,
                                    help="beyond each seed's own 3 x 3, the diffusion spawns only cells of "
                                    "even row and column (the same reach, a quarter of the far cells)")
    # IoU-aware score (AFDetV2): score = heat^(1 - a) * iou^a with a per class; () = no IoU head.
    iou_alpha: tuple[float, ...] = (0.5, 0.5, 0.5)
    # Every window attention layer also tells each token where the keys its heads attend to lie (their
    # mean offset and second moments, attention.set_attention): the values carry no position, and without
    # it the network never saw orientation (every vehicle regressed at 0 or 180 degrees).
    attention_geometry: bool = True
    # A dense depthwise k x k convolution over the stride-4 tokens after their attention blocks
    # (backbone.LocalConv; 0 = off): fixed spatial taps, so each token sees the outline's shape around it.
    local_conv: int = option(0, parse=odd_or_zero, metavar="K",
                             help="a dense depthwise K x K convolution over the stride-4 tokens (odd K; 0: "
                             "none); with --init it starts as the identity")
    # How the box head regresses the heading θ. "axis": sin 2θ, cos 2θ (the box's axis, the same for θ and
    # θ + 180°) and a direction logit (which end of the axis is the front). "sincos": sin θ, cos θ, the
    # first models' encoding; where the front cannot be told from the back, the smooth-L1 optimum of a
    # target that is (sin θ, cos θ) half the time and its negation the other half is any point of a box
    # about the origin, so the loss no longer fixes the axis and oblique boxes fall onto the grid's axes.
    heading: str = option("axis", parse=choice(HEADINGS),
                          help="the box head's heading: axis (sin 2θ, cos 2θ and a direction logit) or "
                          "sincos (sin θ, cos θ, the first models'); with --init from a sincos model, the "
                          "direction head starts fresh")
    # Refit each of the best-scoring vehicle boxes' heading and centre to the points of the foreground
    # pillars around it, inside the graph (refine.py; no weights, so any trained model can turn it on).
    refine: bool = True
    # The top-down join adds an embedding of each fine token's place in its 2 x 2 parent cell (zero at
    # first, so a model trained without it starts as it was). Without it the join is pointwise and every
    # child of a coarse cell reads the same parent: a token on a bus's side cannot tell where along the
    # bus it lies to better than the stride-8 cell (2.56 m), which only the coarse levels' windows see whole.
    upsample_position: bool = True
    # Where the box head runs. 1: on the stride-1 tokens, with the voxel diffusion giving the empty cells
    # near the foreground tokens of their own. 2: on every cell of the stride-2 grid (dense_head.py), after
    # `dense_blocks` depthwise `dense_kernel` x `dense_kernel` residual convolutions; no diffusion, no cut.
    # The foreground segmentation and the next state stay on the stride-1 tokens either way.
    head_stride: int = option(1, parse=number(int, 1, 2),
                              help="where the box head runs: 1, the stride-1 tokens with the voxel "
                              "diffusion; 2, every cell of the stride-2 grid after --dense-blocks "
                              "convolutions (no diffusion: --diffusion-kernel 0 unless given)")
    dense_blocks: int = option(2, parse=number(int, 1),
                               help="depthwise 5 x 5 residual blocks of the stride-2 head")
    dense_kernel: int = 5
    dense_pool: str = option("mean", parse=choice(("mean", "concat")),
                             help="how a stride-2 cell of that head joins its 4 stride-1 children: their "
                             "mean or a linear layer of the four side by side (dense_head.py)")

    def __post_init__(self) -> None:
        if self.fusion not in FUSIONS:
            raise ValueError(f"fusion must be one of {FUSIONS}, got {self.fusion!r}")
        if self.attention not in ATTENTIONS:
            raise ValueError(f"attention must be one of {ATTENTIONS}, got {self.attention!r}")
        if self.heading not in HEADINGS:
            raise ValueError(f"heading must be one of {HEADINGS}, got {self.heading!r}")
        if self.d_model % self.heads or self.d_model % 4:
            raise ValueError(f"d_model {self.d_model} must divide by heads {self.heads} and by 4")
        if self.grid.history_dim != self.d_model:
            raise ValueError(f"grid.history_dim {self.grid.history_dim} must equal d_model {self.d_model}")
        if len(self.coarse_capacity) != len(self.stage_blocks) - 1:
            raise ValueError("coarse_capacity needs one entry per stride after the first")
        if self.diffusion_kernel and self.diffusion_kernel % 2 == 0:
            raise ValueError(f"diffusion_kernel must be odd (or 0 = off), got {self.diffusion_kernel}")
        if self.diffusion_kernel and min(self.diffusion_seeds, self.diffusion_capacity) < 1:
            raise ValueError(f"diffusion_seeds and diffusion_capacity must be at least 1, got "
                             f"{self.diffusion_seeds} and {self.diffusion_capacity}")
        if self.diffusion_layers not in (1, 2):
            raise ValueError(f"diffusion_layers must be 1 or 2, got {self.diffusion_layers}")
        if self.dense_pool not in ("mean", "concat"):
            raise ValueError(f"dense_pool must be mean or concat, got {self.dense_pool!r}")
        if self.head_stride not in (1, 2):
            raise ValueError(f"head_stride must be 1 or 2, got {self.head_stride}")
        if self.head_stride == 2 and (self.diffusion_kernel or self.grid.rows % 2 or self.grid.cols % 2
                                      or self.dense_kernel % 2 == 0):
            raise ValueError(f"head_stride 2 needs diffusion_kernel 0 (got {self.diffusion_kernel}), an even "
                             f"grid (got {self.grid.rows} x {self.grid.cols}) and an odd dense_kernel "
                             f"(got {self.dense_kernel})")
        if self.local_conv and (self.local_conv % 2 == 0 or len(self.stage_blocks) < 3):
            raise ValueError(f"local_conv must be odd (or 0 = off) and needs a stride-4 stage, got "
                             f"{self.local_conv} with {len(self.stage_blocks)} strides")
        if self.iou_alpha and len(self.iou_alpha) != len(self.grid.class_names):
            raise ValueError(f"iou_alpha needs one value per class {self.grid.class_names}, "
                             f"got {self.iou_alpha}")
        want = len(STACKED_POINT_FEATURES) if self.fusion == "early_to_early" else 4
        if len(self.grid.point_features) != want:
            raise ValueError(f"fusion {self.fusion} needs {want} point features, grid has "
                             f"{self.grid.point_features}")

    @property
    def tokens(self) -> int:
        """Stride-1 token capacity: current pillars plus history-only cells."""
        return self.grid.max_pillars + self.grid.history_size

    def stride_shape(self, level: int) -> tuple[int, int]:
        """(rows, cols) of the grid at stride 2**level."""
        s = 2**level
        return math.ceil(self.grid.rows / s), math.ceil(self.grid.cols / s)

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> ModelConfig:
        values = dict(values)
        values["grid"] = Grid.from_dict(values["grid"])
        values = {**LEGACY, **values}  # a checkpoint from before a part existed was trained without it
        for key in ("stage_blocks", "coarse_capacity", "iou_alpha"):
            values[key] = tuple(values[key])
        return cls(**values)


# The graph constants without weights that ship, chosen after training (docs/performance.md): `lef ship`
# writes them into the shipped checkpoint's config unless told otherwise. The models train on crops, at
# 12,288 pillars, 4,096 / 2,048 / 1,024 tokens at strides 2 / 4 / 8 and 4,096 diffusion cells; a whole
# simulated frame fills the pillar capacity (the far objects go) and the stride-2 one (the long vehicles
# lose cells), and real frames fill those and the diffusion's: the release ships with room for them
# (16,384 pillars, 6,144 / 2,048 / 1,024 tokens, 6,144 new cells), at 1.03-1.07x the time. The diffusion
# keeps the 1,024 seeds it trained with (2,048 read lower on the real-time graph).
SHIP_DEFAULTS = {"iou_alpha": (0.25, 0.25, 0.25), "max_pillars": 16384, "coarse_capacity": (6144, 2048, 1024),
                 "diffusion_capacity": 6144}


def default_config(**overrides) -> ModelConfig:
    """The shipped CPU model: +-51.2 m at 0.32 m, d = 64, 12k pillars x 16 points, K = 2048, M = 256."""
    return replace(ModelConfig(), **overrides)


def paper_config(**overrides) -> ModelConfig:
    """The paper's scale: a 164 m square at 0.32 m pillars, d = 128, 10 x 10 windows."""
    grid = Grid(x_min=-81.92, x_max=81.92, y_min=-81.92, y_max=81.92, max_pillars=32768,
                history_size=4096, history_dim=128, max_boxes=512)
    return replace(ModelConfig(grid=grid, d_model=128, heads=8, stage_blocks=(1, 2, 2),
                               coarse_capacity=(16384, 8192)), **overrides)


def variant_config(fusion: str, base: ModelConfig | None = None, **overrides) -> ModelConfig:
    """`base` turned into another fusion variant (stacking gets the time-lag point channel)."""
    base = base or default_config()
    features = STACKED_POINT_FEATURES if fusion == "early_to_early" else base.grid.point_features[:4]
    return replace(base, grid=replace(base.grid, point_features=features), fusion=fusion, **overrides)
