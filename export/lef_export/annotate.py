"""`lef annotate`: write a metrics summary into an exported model's `lef.training` metadata (the graph is
untouched). EVAL.json is what `lef eval -o` writes; its LEVEL_1/LEVEL_2 3D AP and APH per class join the
existing training summary under `metrics` (or `metrics_<name>`)."""

from __future__ import annotations

import json
from pathlib import Path

import onnx
from lef_runtime.contract import CLASS_NAMES

from .seal import seal


def metrics_summary(results: dict) -> dict:
    """{class: {level: {ap_3d, aph_3d}}} rounded, plus the evaluation settings, from `lef eval` JSON."""
    classes = results["results"]["classes"]
    return {"settings": results.get("settings", {}),
            **{name: {level: {k: (None if v[k] is None else round(v[k], 4)) for k in ("ap_3d", "aph_3d")}
                      for level, v in classes[name].items()} for name in CLASS_NAMES if name in classes}}


def annotate(path: str | Path, key: str, value: dict) -> None:
    proto = onnx.load(str(path))
    props = {p.key: p for p in proto.metadata_props}
    training = json.loads(props["lef.training"].value) if "lef.training" in props else {}
    training[key] = value
    if "lef.training" in props:
        props["lef.training"].value = json.dumps(training)
    else:
        proto.metadata_props.add(key="lef.training", value=json.dumps(training))
    onnx.checker.check_model(proto, full_check=True)
    onnx.save(proto, str(path))
    seal(path)


def annotate_with_eval(model: str | Path, eval_json: str | Path, name: str | None = None) -> str:
    """Annotate `model` with the summary of `eval_json`; returns the metadata key written."""
    key = f"metrics_{name}" if name else "metrics"
    annotate(model, key, metrics_summary(json.loads(Path(eval_json).read_text())))
    return key


def set_class_thresholds(path: str | Path, thresholds: dict[str, float], chosen_by: dict) -> None:
    """Write per-class default score thresholds into the model's metadata (`lef.class_score_thresholds`,
    which the runtime applies unless told otherwise) and how they were chosen into `lef.training`."""
    proto = onnx.load(str(path))
    props = {p.key: p for p in proto.metadata_props}
    values = json.dumps([float(thresholds[name]) for name in CLASS_NAMES])
    if "lef.class_score_thresholds" in props:
        props["lef.class_score_thresholds"].value = values
    else:
        proto.metadata_props.add(key="lef.class_score_thresholds", value=values)
    onnx.checker.check_model(proto, full_check=True)
    onnx.save(proto, str(path))
    seal(path)
    annotate(path, "class_score_thresholds", {"thresholds": thresholds, **chosen_by})
