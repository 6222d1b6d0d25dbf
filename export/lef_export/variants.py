"""fp16 and int8 copies of an exported graph, for `lef bench --variants` (needs the onnx package)."""

from __future__ import annotations

import os
from collections.abc import Sequence
from pathlib import Path
from typing import Any

from lef_runtime import contract as c

# ops the fp16 variant keeps in fp32: onnxruntime's CPU kernels lack fp16 ScatterElements(add) and friends
FP32_OPS = ("ScatterElements", "ScatterND", "GatherND", "TopK", "CumSum")
# and the box refinement (lef_model/refine.py), whose masks add a 1e9 sentinel that float16 turns into inf
FP32_CALLS = ("refine_boxes(",)
INT8_MIN_ROWS = 16  # products whose constant weight has a shorter side stay float32 in the int8 variant
# and the products of these modules (the heads, the strided joins between scales), see scoped_products
INT8_FP32_SCOPES = ("model.heads", "model.backbone.down", "model.backbone.up")


def small_products(proto: Any, min_rows: int = INT8_MIN_ROWS) -> list[str]:
    """Names of the MatMul / Gemm nodes with a constant 2-D weight (either side) shorter than `min_rows`.

    int8 leaves these in float32: they cost next to nothing (the pillar net's per-point product, whose
    inner side is the 4 point features, and the heads' output layers), and quantizing so short a side
    buys nothing but rounding."""
    shapes = {init.name: list(init.dims) for init in proto.graph.initializer}
    def small(name: str) -> bool:
        return len(shapes.get(name, [])) == 2 and min(shapes[name]) < min_rows

    return [node.name for node in proto.graph.node
            if node.op_type in ("MatMul", "Gemm") and any(small(name) for name in node.input[:2])]


def scoped_products(proto: Any, scopes: Sequence[str] = INT8_FP32_SCOPES) -> list[str]:
    """Names of the MatMul / Gemm nodes inside any of the PyTorch module scopes `scopes`, found by the
    name scope the exporter records in each node's metadata (none in a file without it).

    int8 leaves those of INT8_FP32_SCOPES in float32. Quantizing the heads moved the box sizes and
    scores enough to cost 1.8 LEVEL_1 3D AP on cyclists; quantizing the strided down- and upsampling
    joins cost 1.1 on vehicles (seeds 0-3, 40 frames each). With both in float32 every class stays
    within 1.0 of float32."""
    def scope(node: Any) -> str:
        return next((p.value for p in node.metadata_props if p.key == "pkg.torch.onnx.name_scopes"), "")

    return [node.name for node in proto.graph.node
            if node.op_type in ("MatMul", "Gemm") and any(s in scope(node) for s in scopes)]


def traced_nodes(proto: Any, calls: Sequence[str] = FP32_CALLS) -> list[str]:
    """Names of the nodes whose exporter stack trace passes through any of the source lines `calls`
    (e.g. "refine_boxes(": every node the box refinement made); none in a file without stack traces.

    The fp16 variant keeps those of FP32_CALLS in float32: in float16 the refinement's masked minima
    and maxima overflow to inf and some vehicle boxes come out NaN."""
    def trace(node: Any) -> str:
        return next((p.value for p in node.metadata_props if p.key == "pkg.torch.onnx.stack_trace"), "")

    return [node.name for node in proto.graph.node if any(call in trace(node) for call in calls)]


def make_variants(model: str | os.PathLike, out_dir: str | os.PathLike) -> dict[str, dict]:
    """fp16 and int8 copies of the graph in out_dir: {name: {"path"} or {"skipped": reason}}."""
    try:
        import onnx
    except ImportError:
        reason = "variants need the onnx package (pip install 'lef-deploy[train]')"
        return {"fp16": {"skipped": reason}, "int8": {"skipped": reason}}
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    source = onnx.load(str(model))
    stem = Path(model).stem
    variants: dict[str, dict] = {}
    try:
        from onnxruntime.transformers.float16 import DEFAULT_OP_BLOCK_LIST, convert_float_to_float16
    except ImportError as error:
        variants["fp16"] = {"skipped": f"onnxruntime.transformers.float16 is not available ({error})"}
    else:
        path = out / f"{stem}.fp16.onnx"
        refine = traced_nodes(source)
        half = convert_float_to_float16(source, keep_io_types=True,
                                        op_block_list=sorted({*DEFAULT_OP_BLOCK_LIST, *FP32_OPS}),
                                        node_block_list=refine)
        onnx.save(half, str(path))
        variants["fp16"] = {"path": str(path), "kept_fp32": [*FP32_OPS, f"{len(refine)} refinement nodes"]}
    from onnxruntime.quantization import QuantType, quantize_dynamic

    path = out / f"{stem}.int8.onnx"
    kept = sorted({*small_products(source), *scoped_products(source)})
    # quantize_dynamic first splits a Gemm into <name>_MatMul + <name>_Add: exclude both spellings
    quantize_dynamic(str(model), str(path), weight_type=QuantType.QInt8, per_channel=True,
                     nodes_to_exclude=kept + [f"{name}_MatMul" for name in kept])
    quantized = onnx.load(str(path))
    if not quantized.metadata_props:  # keep the contract metadata the runtime reads
        for prop in source.metadata_props:
            quantized.metadata_props.add(key=prop.key, value=prop.value)
        onnx.save(quantized, str(path))
    variants["int8"] = {"path": str(path), "per_channel": True, "kept_fp32": kept}
    recorded = {p.key: p.value for p in source.metadata_props}.get(c.CHECKSUM_KEY)
    for entry in variants.values():  # a converted copy records its own checksum
        if recorded and "path" in entry:
            Path(entry["path"]).write_bytes(c.reseal(Path(entry["path"]).read_bytes(), recorded))
    return variants
