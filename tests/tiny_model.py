"""Builder of small, real ONNX files that honour the per-frame contract, for runtime tests.

The graph's outputs are simple known functions of its inputs, so a test can check the runtime
loop's feedback exactly (`expected_outputs` computes the same in numpy). For pillar slot m < M
with cell (row, col), centre cx = x_min + (col + 0.5) v, cy = y_min + (row + 0.5) v:

  boxes[m]               [cx, cy, dt, v, v, 1, cx]   (the heading is cx, so it leaves [-pi, pi))
  scores[m]              num_points[m] / S
  labels[m]              row mod 3
  box_valid[m]           num_points[m] > 0
  next_history_features  history_features + 1
  next_history_coords    pillar_coords[:K] where num_points[:K] > 0, else history_coords
  next_history_valid     history_valid | (num_points[:K] > 0)
  diffusion_overflow     0

`points` and `prev_from_cur` are graph inputs the graph does not read, so a test may declare them
with a wrong shape or dtype and still get a loadable file.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import onnx
from lef_runtime.contract import (
    BOX_VALID,
    BOXES,
    DIFFUSION_OVERFLOW,
    DT,
    HISTORY_COORDS,
    HISTORY_FEATURES,
    HISTORY_VALID,
    LABELS,
    NEXT_HISTORY_COORDS,
    NEXT_HISTORY_FEATURES,
    NEXT_HISTORY_VALID,
    NUM_POINTS,
    PILLAR_COORDS,
    SCORES,
    Grid,
    ModelMetadata,
)
from onnx import TensorProto, helper, numpy_helper

# x/y +-6.4 m at 0.8 m: a 16 x 16 grid; P=64, S=4, K=16, D=8, M=8.
TINY_GRID = Grid(x_min=-6.4, x_max=6.4, y_min=-6.4, y_max=6.4, voxel_size=0.8, max_pillars=64,
                 max_points_per_pillar=4, history_size=16, history_dim=8, max_boxes=8)

Spec = tuple[tuple[int | str, ...], np.dtype]  # shape (a str is a symbolic dimension), dtype

_ELEM_TYPE = {np.dtype(np.float32): TensorProto.FLOAT, np.dtype(np.float64): TensorProto.DOUBLE,
              np.dtype(np.int32): TensorProto.INT32, np.dtype(np.int64): TensorProto.INT64,
              np.dtype(np.bool_): TensorProto.BOOL}


def _const(name: str, value: np.ndarray) -> onnx.NodeProto:
    return helper.make_node("Constant", [], [name], value=numpy_helper.from_array(value, name))


def _nodes(grid: Grid) -> list[onnx.NodeProto]:
    m, k, s, v = grid.max_boxes, grid.history_size, grid.max_points_per_pillar, grid.voxel_size
    f32, i64 = np.float32, np.int64
    node = helper.make_node
    return [
        _const("zero", np.array([0], i64)),
        _const("axis1", np.array([1], i64)),
        _const("m", np.array([m], i64)),
        _const("k", np.array([k], i64)),
        _const("shape_m1", np.array([m, 1], i64)),
        _const("shape_m3", np.array([m, 3], i64)),
        _const("izero", np.array(0, np.int32)),
        _const("three", np.array(3, np.int32)),
        _const("s", np.array(s, f32)),
        _const("one", np.array(1, f32)),
        _const("half", np.array(0.5, f32)),
        _const("voxel", np.array(v, f32)),
        _const("origin", np.array([grid.y_min, grid.x_min], f32)),
        _const("size", np.array([[v, v, 1.0]], f32)),
        # the first M pillars -> boxes, scores, labels, validity
        node("Slice", [NUM_POINTS, "zero", "m"], ["np_m"]),  # (M,)
        node("Slice", [PILLAR_COORDS, "zero", "m"], ["pc_m"]),  # (M, 2) row, col
        node("Greater", ["np_m", "izero"], [BOX_VALID]),
        node("Cast", ["np_m"], ["np_m_f"], to=TensorProto.FLOAT),
        node("Div", ["np_m_f", "s"], [SCORES]),
        node("Cast", ["pc_m"], ["pc_f"], to=TensorProto.FLOAT),
        node("Add", ["pc_f", "half"], ["pc_half"]),
        node("Mul", ["pc_half", "voxel"], ["pc_scaled"]),
        node("Add", ["pc_scaled", "origin"], ["yx"]),  # (M, 2) cell centre y, x
        node("Split", ["yx"], ["cy", "cx"], axis=1),  # (M, 1) each
        node("Expand", [DT, "shape_m1"], ["dtz"]),  # (M, 1)
        node("Expand", ["size", "shape_m3"], ["lwh"]),  # (M, 3)
        node("Concat", ["cx", "cy", "dtz", "lwh", "cx"], [BOXES], axis=1),  # (M, 7)
        node("Split", ["pc_m"], ["row_m1", "col_m1"], axis=1),
        node("Squeeze", ["row_m1", "axis1"], ["row_m"]),  # (M,)
        node("Mod", ["row_m", "three"], [LABELS]),
        # the next state
        node("Add", [HISTORY_FEATURES, "one"], [NEXT_HISTORY_FEATURES]),
        node("Slice", [NUM_POINTS, "zero", "k"], ["np_k"]),
        node("Slice", [PILLAR_COORDS, "zero", "k"], ["pc_k"]),  # (K, 2)
        node("Greater", ["np_k", "izero"], ["occupied_k"]),  # (K,)
        node("Or", [HISTORY_VALID, "occupied_k"], [NEXT_HISTORY_VALID]),
        node("Unsqueeze", ["occupied_k", "axis1"], ["occupied_k1"]),  # (K, 1)
        node("Where", ["occupied_k1", "pc_k", HISTORY_COORDS], [NEXT_HISTORY_COORDS]),
        _const(DIFFUSION_OVERFLOW, np.array([0], np.int32)),  # no diffusion
    ]


def _value_info(name: str, spec: Spec) -> onnx.ValueInfoProto:
    shape, dtype = spec
    return helper.make_tensor_value_info(name, _ELEM_TYPE[np.dtype(dtype)], list(shape))


def build_model(grid: Grid = TINY_GRID, *, props: dict[str, str] | None = None,
                input_specs: dict[str, Spec] | None = None) -> onnx.ModelProto:
    """A tiny contract graph for `grid`.

    props: the metadata_props (default `ModelMetadata(grid).to_props()`); input_specs: declared
    (shape, dtype) replacing the contract's for the named inputs (use it on `points` or
    `prev_from_cur`, which the graph does not read).
    """
    inputs = {**grid.input_specs(), **(input_specs or {})}
    graph = helper.make_graph(
        _nodes(grid), "lef_tiny",
        [_value_info(name, spec) for name, spec in inputs.items()],
        [_value_info(name, spec) for name, spec in grid.output_specs().items()])
    model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 17)], ir_version=8)
    helper.set_model_props(model, ModelMetadata(grid).to_props() if props is None else props)
    onnx.checker.check_model(model)
    return model


def write_model(path: Path, grid: Grid = TINY_GRID, *, props: dict[str, str] | None = None,
                input_specs: dict[str, Spec] | None = None) -> Path:
    """Write `build_model(...)` to `path` and return the path."""
    onnx.save(build_model(grid, props=props, input_specs=input_specs), str(path))
    return path


def expected_outputs(inputs: dict[str, np.ndarray], grid: Grid = TINY_GRID) -> dict[str, np.ndarray]:
    """The tiny graph's outputs for `inputs`, computed in numpy (float32 like the graph)."""
    m, k, v = grid.max_boxes, grid.history_size, np.float32(grid.voxel_size)
    num_points, coords = inputs[NUM_POINTS], inputs[PILLAR_COORDS]
    centre = (coords[:m].astype(np.float32) + np.float32(0.5)) * v + np.array(
        [grid.y_min, grid.x_min], np.float32)  # (M, 2) y, x
    cy, cx = centre[:, :1], centre[:, 1:]
    boxes = np.concatenate([cx, cy, np.broadcast_to(inputs[DT], (m, 1)),
                            np.broadcast_to(np.array([[v, v, 1.0]], np.float32), (m, 3)), cx], axis=1)
    occupied = num_points[:k] > 0
    return {
        BOXES: boxes,
        SCORES: num_points[:m].astype(np.float32) / np.float32(grid.max_points_per_pillar),
        LABELS: coords[:m, 0] % 3,
        BOX_VALID: num_points[:m] > 0,
        NEXT_HISTORY_FEATURES: inputs[HISTORY_FEATURES] + np.float32(1),
        NEXT_HISTORY_COORDS: np.where(occupied[:, None], coords[:k], inputs[HISTORY_COORDS]),
        NEXT_HISTORY_VALID: inputs[HISTORY_VALID] | occupied,
        DIFFUSION_OVERFLOW: np.zeros(1, np.int32),
    }
