"""The per-frame graph contract: tensor names, shapes, dtypes and the model-file metadata.

This module is the one source of truth shared by the PyTorch reference (`lef_model`), the
exporter (`lef_export`) and the runtime. Capacities are fixed; validity is always explicit:

inputs
  points            (P, S, F) float32  per pillar, up to S points: x, y, z, intensity[, time lag]
  num_points        (P,)      int32    valid points of each pillar (0 = padded pillar)
  pillar_coords     (P, 2)    int32    BEV cell (row, col) of each pillar
  history_features  (K, D)    float32  late-stage features of the previous frame's foreground
  history_coords    (K, 2)    int32    their BEV cells (row, col) in the previous frame
  history_valid     (K,)      bool
  prev_from_cur     (4, 4)    float32  inv(g_{i-1}) @ g_i: current vehicle frame -> previous one
  dt                (1,)      float32  t_i - t_{i-1} in seconds (0 on the first frame)
outputs
  boxes             (M, 7)    float32  x, y, z_centre, length, width, height, heading
  scores            (M,)      float32
  labels            (M,)      int32    index into class_names
  box_valid         (M,)      bool
  next_history_*    the next state, same layout as the history inputs
  diffusion_overflow (1,)     int32    empty cells around the foreground that voxel diffusion wanted but its
                                       capacity left out (0: none, or a model without diffusion)
"""

from __future__ import annotations

import hashlib
import json
import math
from dataclasses import asdict, dataclass, field

import numpy as np

CONTRACT_VERSION = "2"  # 2: the diffusion_overflow output

POINTS = "points"
NUM_POINTS = "num_points"
PILLAR_COORDS = "pillar_coords"
HISTORY_FEATURES = "history_features"
HISTORY_COORDS = "history_coords"
HISTORY_VALID = "history_valid"
PREV_FROM_CUR = "prev_from_cur"
DT = "dt"

BOXES = "boxes"
SCORES = "scores"
LABELS = "labels"
BOX_VALID = "box_valid"
NEXT_HISTORY_FEATURES = "next_history_features"
NEXT_HISTORY_COORDS = "next_history_coords"
NEXT_HISTORY_VALID = "next_history_valid"
DIFFUSION_OVERFLOW = "diffusion_overflow"

INPUT_NAMES = (POINTS, NUM_POINTS, PILLAR_COORDS, HISTORY_FEATURES, HISTORY_COORDS, HISTORY_VALID,
               PREV_FROM_CUR, DT)
OUTPUT_NAMES = (BOXES, SCORES, LABELS, BOX_VALID, NEXT_HISTORY_FEATURES, NEXT_HISTORY_COORDS,
                NEXT_HISTORY_VALID, DIFFUSION_OVERFLOW)
# The state fed back: output name -> input name.
# The ego vehicle of the training world (lef_sim.sim_world builds it): its footprint in the vehicle frame
# as x centre, y centre, length, width (m), and its height. The exporter writes two zones from it into the
# model's metadata; `Detector` drops the boxes whose centre lies in the first (the footprint grown by
# EGO_MARGIN_M: the network has drawn a vehicle on the point-free shadow around a real sensor, centred
# up to 1.2 m to the side) and the points inside the second (the ego's own returns).
EGO_BOX = (0.3, 0.0, 4.9, 2.0)
EGO_HEIGHT_M = 2.0
EGO_MARGIN_M = 0.5


def ego_zones(box: tuple[float, ...] = EGO_BOX, height: float = EGO_HEIGHT_M, margin: float = EGO_MARGIN_M
              ) -> tuple[tuple[float, ...], tuple[float, ...]]:
    """(box zone (x_min, x_max, y_min, y_max), point crop (x_min, x_max, y_min, y_max, z_min, z_max)) of
    an ego footprint: the footprint grown by `margin` for box centres, the footprint up to `height` above
    the ground (from below the grid's floor) for points."""
    cx, cy, length, width = box
    foot = (cx - length / 2, cx + length / 2, cy - width / 2, cy + width / 2)
    zone = (foot[0] - margin, foot[1] + margin, foot[2] - margin, foot[3] + margin)
    return tuple(round(v, 6) for v in zone), tuple(round(v, 6) for v in (*foot, -1e3, height))


def zone_problem(zone: tuple[float, ...], size: int) -> str | None:
    """What an ego zone of `size` values (lo, hi pairs) should have been, when it is not; None when it is
    one; () is off."""
    if len(zone) == 0:
        return None
    if len(zone) != size or not all(math.isfinite(v) for v in zone):
        return f"{size} finite numbers (lo, hi pairs) or () for none"
    if any(zone[i] >= zone[i + 1] for i in range(0, size, 2)):
        return "each lo below its hi"
    return None


STATE_FEEDBACK = {
    NEXT_HISTORY_FEATURES: HISTORY_FEATURES,
    NEXT_HISTORY_COORDS: HISTORY_COORDS,
    NEXT_HISTORY_VALID: HISTORY_VALID,
}

# The file's own SHA-256 in its metadata, computed with this placeholder standing in for the value, so a
# flipped byte anywhere in the file (weights included) is caught at load (see `file_checksum`).
CHECKSUM_KEY = "lef.file_sha256"
CHECKSUM_PLACEHOLDER = "0" * 64

CLASS_NAMES = ("vehicle", "pedestrian", "cyclist")
POINT_FEATURES = ("x", "y", "z", "intensity")
STACKED_POINT_FEATURES = ("x", "y", "z", "intensity", "time_lag")
BOX_LAYOUT = ("x", "y", "z", "length", "width", "height", "heading")


def file_checksum(data: bytes, recorded: str = CHECKSUM_PLACEHOLDER) -> str:
    """SHA-256 of a model file's bytes with the recorded checksum replaced by the placeholder."""
    if recorded != CHECKSUM_PLACEHOLDER:
        data = data.replace(recorded.encode(), CHECKSUM_PLACEHOLDER.encode(), 1)
    return hashlib.sha256(data).hexdigest()


def reseal(data: bytes, recorded: str) -> bytes:
    """A model file's bytes with its recorded checksum replaced by the checksum of the bytes as they are
    now: for a deliberate rewrite (a quantized or fp16 copy) of a file that carries one."""
    blank = data.replace(recorded.encode(), CHECKSUM_PLACEHOLDER.encode(), 1)
    return blank.replace(CHECKSUM_PLACEHOLDER.encode(), file_checksum(blank).encode(), 1)


@dataclass(frozen=True)
class Grid:
    """The BEV grid and the fixed capacities of one frame's graph."""

    x_min: float = -51.2  # metres, vehicle frame
    x_max: float = 51.2
    y_min: float = -51.2
    y_max: float = 51.2
    z_min: float = -2.0  # points outside [z_min, z_max) are dropped
    z_max: float = 4.0
    voxel_size: float = 0.32  # pillar edge in metres
    max_pillars: int = 12288  # P
    max_points_per_pillar: int = 16  # S
    point_features: tuple[str, ...] = POINT_FEATURES  # F, in this order
    history_size: int = 2048  # K
    history_dim: int = 64  # D
    max_boxes: int = 256  # M
    class_names: tuple[str, ...] = CLASS_NAMES
    intensity_scale: float = 1.0  # the model expects intensity in [0, intensity_scale]

    @property
    def rows(self) -> int:
        """Grid height H (along y)."""
        return int(round((self.y_max - self.y_min) / self.voxel_size))

    @property
    def cols(self) -> int:
        """Grid width W (along x)."""
        return int(round((self.x_max - self.x_min) / self.voxel_size))

    def __post_init__(self) -> None:
        for name, lo, hi in (("x", self.x_min, self.x_max), ("y", self.y_min, self.y_max)):
            extent = (hi - lo) / self.voxel_size
            if not math.isclose(extent, round(extent), abs_tol=1e-6) or extent <= 0:
                raise ValueError(f"grid {name} range [{lo}, {hi}) is not a positive multiple of "
                                 f"voxel_size {self.voxel_size}")

    def input_specs(self) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
        """Name -> (shape, dtype) of every graph input."""
        p, s, f = self.max_pillars, self.max_points_per_pillar, len(self.point_features)
        k, d = self.history_size, self.history_dim
        return {
            POINTS: ((p, s, f), np.dtype(np.float32)),
            NUM_POINTS: ((p,), np.dtype(np.int32)),
            PILLAR_COORDS: ((p, 2), np.dtype(np.int32)),
            HISTORY_FEATURES: ((k, d), np.dtype(np.float32)),
            HISTORY_COORDS: ((k, 2), np.dtype(np.int32)),
            HISTORY_VALID: ((k,), np.dtype(np.bool_)),
            PREV_FROM_CUR: ((4, 4), np.dtype(np.float32)),
            DT: ((1,), np.dtype(np.float32)),
        }

    def output_specs(self) -> dict[str, tuple[tuple[int, ...], np.dtype]]:
        """Name -> (shape, dtype) of every graph output."""
        m, k, d = self.max_boxes, self.history_size, self.history_dim
        return {
            BOXES: ((m, 7), np.dtype(np.float32)),
            SCORES: ((m,), np.dtype(np.float32)),
            LABELS: ((m,), np.dtype(np.int32)),
            BOX_VALID: ((m,), np.dtype(np.bool_)),
            NEXT_HISTORY_FEATURES: ((k, d), np.dtype(np.float32)),
            NEXT_HISTORY_COORDS: ((k, 2), np.dtype(np.int32)),
            NEXT_HISTORY_VALID: ((k,), np.dtype(np.bool_)),
            DIFFUSION_OVERFLOW: ((1,), np.dtype(np.int32)),
        }

    def empty_state(self) -> dict[str, np.ndarray]:
        """The history inputs of a first frame: nothing valid."""
        specs = self.input_specs()
        return {name: np.zeros(*specs[name]) for name in (HISTORY_FEATURES, HISTORY_COORDS, HISTORY_VALID)}

    def to_dict(self) -> dict:
        return asdict(self)

    @classmethod
    def from_dict(cls, values: dict) -> Grid:
        values = dict(values)
        for key in ("point_features", "class_names"):
            if key in values:
                values[key] = tuple(values[key])
        return cls(**values)


@dataclass(frozen=True)
class ModelMetadata:
    """What the ONNX file says about itself (`metadata_props`), docs/design.md §4."""

    grid: Grid
    contract_version: str = CONTRACT_VERSION
    fusion: str = "late_to_early"  # which variant this graph is
    score_threshold: float = 0.3  # default detection threshold the runtime applies
    class_score_thresholds: tuple[float, ...] = ()  # per class; empty = score_threshold for all
    foreground_threshold: float = 0.3  # seg score above which a token joins the next state
    # the ego's zones (`ego_zones`): boxes centred in ego_box_zone (x_min, x_max, y_min, y_max) and points
    # inside ego_point_crop (the same and z_min, z_max) are dropped by the runtime; () = none (a model from
    # before them)
    ego_box_zone: tuple[float, ...] = ()
    ego_point_crop: tuple[float, ...] = ()
    training: dict = field(default_factory=dict)  # data, budget, metrics summary
    git_revision: str = "unknown"

    def __post_init__(self) -> None:
        for name, size in (("ego_box_zone", 4), ("ego_point_crop", 6)):
            zone = getattr(self, name)
            problem = zone_problem(zone, size)
            if problem:
                raise ValueError(f"{name}: expected {problem}, got {list(zone)}")

    def to_props(self) -> dict[str, str]:
        """Flatten to string key/value pairs for ONNX `metadata_props`."""
        g = self.grid
        return {
            "lef.contract_version": self.contract_version,
            "lef.fusion": self.fusion,
            "lef.grid": json.dumps(g.to_dict()),
            "lef.inputs": ",".join(INPUT_NAMES),
            "lef.outputs": ",".join(OUTPUT_NAMES),
            "lef.state_feedback": json.dumps(STATE_FEEDBACK),
            "lef.point_features": ",".join(g.point_features),
            "lef.intensity_scale": repr(g.intensity_scale),
            "lef.class_names": ",".join(g.class_names),
            "lef.box_layout": ",".join(BOX_LAYOUT),
            "lef.score_threshold": repr(self.score_threshold),
            "lef.class_score_thresholds": json.dumps(list(self.class_score_thresholds)),
            "lef.foreground_threshold": repr(self.foreground_threshold),
            "lef.ego_box_zone": json.dumps(list(self.ego_box_zone)),
            "lef.ego_point_crop": json.dumps(list(self.ego_point_crop)),
            "lef.training": json.dumps(self.training),
            "lef.git_revision": self.git_revision,
        }

    @classmethod
    def from_props(cls, props: dict[str, str]) -> ModelMetadata:
        """Parse `metadata_props`; raises KeyError naming a missing key, ValueError on a bad value."""
        if "lef.contract_version" not in props:
            raise KeyError("lef.contract_version")
        return cls(
            grid=Grid.from_dict(json.loads(props["lef.grid"])),
            contract_version=props["lef.contract_version"],
            fusion=props.get("lef.fusion", "late_to_early"),
            score_threshold=float(props["lef.score_threshold"]),
            class_score_thresholds=tuple(json.loads(props.get("lef.class_score_thresholds", "[]"))),
            foreground_threshold=float(props["lef.foreground_threshold"]),
            ego_box_zone=tuple(float(v) for v in json.loads(props.get("lef.ego_box_zone", "[]"))),
            ego_point_crop=tuple(float(v) for v in json.loads(props.get("lef.ego_point_crop", "[]"))),
            training=json.loads(props.get("lef.training", "{}")),
            git_revision=props.get("lef.git_revision", "unknown"),
        )
