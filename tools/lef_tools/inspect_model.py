"""`lef inspect`: what a LEF .onnx file says about itself, for people and for machines.

The file is opened with `OnnxBackend`, so a file that is not a LEF model (or speaks another contract
version, or whose graph differs from its metadata) is refused with that backend's error. The ONNX
header (IR version, opsets, producer) is read from the file's top-level protobuf fields directly, so
no `onnx` package is needed.
"""

from __future__ import annotations

import json
import mmap
import os
from pathlib import Path

from lef_runtime.backend import _ORT_DTYPES, OnnxBackend
from lef_runtime.errors import ModelLoadError

# ModelProto field numbers (onnx.proto3) read by `read_onnx_header`.
_IR_VERSION, _PRODUCER_NAME, _PRODUCER_VERSION, _OPSET_IMPORT = 1, 2, 3, 8


def _varint(data: mmap.mmap | bytes, pos: int) -> tuple[int, int]:
    value = shift = 0
    while True:
        if pos >= len(data):
            raise ValueError("varint runs past the end")
        byte = data[pos]
        pos += 1
        value |= (byte & 0x7F) << shift
        if not byte & 0x80:
            return value, pos
        shift += 7


def _fields(data: mmap.mmap | bytes, start: int, end: int) -> list[tuple[int, int | bytes]]:
    """(field number, value) of the varint and length-delimited fields in data[start:end]; the long
    length-delimited ones (the graph) are skipped, not copied."""
    found: list[tuple[int, int | bytes]] = []
    pos = start
    while pos < end:
        key, pos = _varint(data, pos)
        number, wire = key >> 3, key & 7
        if wire == 0:
            value, pos = _varint(data, pos)
            found.append((number, value))
        elif wire == 2:
            length, pos = _varint(data, pos)
            if pos + length > end:
                raise ValueError(f"field {number} runs past the end")
            if length <= 4096:
                found.append((number, bytes(data[pos:pos + length])))
            pos += length
        elif wire in (1, 5):
            pos += 8 if wire == 1 else 4
        else:
            raise ValueError(f"wire type {wire} of field {number}")
    return found


def read_onnx_header(path: str | os.PathLike) -> dict:
    """{"ir_version", "opsets": {domain: version} ("ai.onnx" for the default domain), "producer"} of an
    ONNX file; ModelLoadError if its top level does not parse as a ModelProto."""
    try:
        with open(path, "rb") as file, mmap.mmap(file.fileno(), 0, access=mmap.ACCESS_READ) as data:
            fields = _fields(data, 0, len(data))
            opsets = {}
            for number, value in fields:
                if number == _OPSET_IMPORT and isinstance(value, bytes):
                    entry = dict(_fields(value, 0, len(value)))
                    domain = entry.get(1, b"")
                    name = domain.decode() if isinstance(domain, bytes) and domain else "ai.onnx"
                    opsets[name] = entry.get(2)
    except (OSError, ValueError, UnicodeDecodeError) as error:
        raise ModelLoadError(str(path), f"its ONNX header does not parse ({error})") from error
    top = dict(fields)

    def text(number: int) -> str:
        value = top.get(number, b"")
        return value.decode(errors="replace") if isinstance(value, bytes) else str(value)

    return {"ir_version": top.get(_IR_VERSION), "opsets": opsets,
            "producer": f"{text(_PRODUCER_NAME)} {text(_PRODUCER_VERSION)}".strip()}


def inspect_model(path: str | os.PathLike) -> dict:
    """The contract and metadata of a LEF model file, JSON-ready: contract version, fusion, grid,
    capacities, point features and intensity scale, class names, thresholds, every graph input and
    output (shape, dtype), training summary, git revision, file size and the ONNX header."""
    backend = OnnxBackend(path, threads=1)
    meta, grid = backend.metadata, backend.metadata.grid

    def tensors(nodes: list) -> list[dict]:
        return [{"name": n.name, "shape": list(n.shape), "dtype": _ORT_DTYPES.get(n.type, n.type)}
                for n in nodes]

    return {
        "path": str(path), "file_size_bytes": Path(path).stat().st_size,
        "contract_version": meta.contract_version, "fusion": meta.fusion,
        "grid": {"x_range": [grid.x_min, grid.x_max], "y_range": [grid.y_min, grid.y_max],
                 "z_range": [grid.z_min, grid.z_max], "pillar_size": grid.voxel_size,
                 "rows": grid.rows, "cols": grid.cols},
        "capacities": {"max_pillars": grid.max_pillars, "max_points_per_pillar": grid.max_points_per_pillar,
                       "history_size": grid.history_size, "history_dim": grid.history_dim,
                       "max_boxes": grid.max_boxes},
        "point_features": list(grid.point_features), "intensity_scale": grid.intensity_scale,
        "class_names": list(grid.class_names),
        "thresholds": {"score": meta.score_threshold, "class_scores": list(meta.class_score_thresholds),
                       "foreground": meta.foreground_threshold},
        "ego": {"box_zone": list(meta.ego_box_zone), "point_crop": list(meta.ego_point_crop)},
        "inputs": tensors(backend.session.get_inputs()), "outputs": tensors(backend.session.get_outputs()),
        "training": meta.training, "git_revision": meta.git_revision,
        **read_onnx_header(path),
    }


def _zone(zone: list[float]) -> str:
    if not zone:
        return "none"
    return " ".join(f"[{lo:g}, {hi:g})" for lo, hi in zip(zone[::2], zone[1::2], strict=True))


def format_inspection(info: dict) -> str:
    """The human-readable report of `inspect_model`'s result."""
    g, c, t = info["grid"], info["capacities"], info["thresholds"]
    opsets = ", ".join(f"{domain} {version}" for domain, version in info["opsets"].items()) or "none"
    pairs = zip(info["class_names"], t["class_scores"], strict=False)
    class_scores = ", ".join(f"{name} {value:g}" for name, value in pairs) or "-"
    lines = [
        f"{'model':<14}{info['path']} ({info['file_size_bytes'] / 1e6:.2f} MB)",
        f"{'onnx':<14}IR {info['ir_version']}, opset {opsets}, producer {info['producer'] or '-'}",
        f"{'contract':<14}version {info['contract_version']}, fusion {info['fusion']}, "
        f"git {info['git_revision']}",
        f"{'grid':<14}x [{g['x_range'][0]:g}, {g['x_range'][1]:g}) "
        f"y [{g['y_range'][0]:g}, {g['y_range'][1]:g}) z [{g['z_range'][0]:g}, {g['z_range'][1]:g}) m, "
        f"pillar {g['pillar_size']:g} m, "
        f"{g['rows']} rows x {g['cols']} cols",
        f"{'capacities':<14}P {c['max_pillars']} pillars, S {c['max_points_per_pillar']} points/pillar, "
        f"K {c['history_size']} history tokens, D {c['history_dim']} features, M {c['max_boxes']} boxes",
        f"{'points':<14}{', '.join(info['point_features'])}; intensity scale {info['intensity_scale']:g}",
        f"{'classes':<14}{', '.join(info['class_names'])}",
        f"{'thresholds':<14}score {t['score']:g} (per class: {class_scores}), foreground {t['foreground']:g}",
        f"{'ego zones':<14}boxes centred in x, y {_zone(info['ego']['box_zone'])}; points in x, y, z "
        f"{_zone(info['ego']['point_crop'])} (dropped by the runtime)",
    ]
    for kind in ("inputs", "outputs"):
        lines.append(kind)
        width = max(len(n["name"]) for n in info[kind]) + 2
        lines += [f"  {n['name']:<{width}}{str(tuple(n['shape'])):<16}{n['dtype']}" for n in info[kind]]
    lines.append("training" if info["training"] else f"{'training':<14}-")
    for key, value in info["training"].items():
        text = json.dumps(value, sort_keys=True)
        lines.append(f"  {key + ':':<22}{text if len(text) <= 90 else text[:87] + '...'}")
    return "\n".join(lines)
