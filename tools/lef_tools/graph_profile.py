"""Where a frame's graph time goes (`lef bench --profile`): onnxruntime's own profile, summed by the part
of the model each node was exported from.

The exporter records, on every node of the ONNX file, the PyTorch module it came from (its name scopes)
and the Python stack that made it. A node is put under its module two levels down (`model.diffusion.
block`, `model.backbone.stages.1.0`: one transformer block), or, for the graph's top level, under the
line of the model's code that made it (`model.py:103 self.backbone.levels(coords, val`: the exporter
keeps only the outermost frames of the stack). Nodes that
onnxruntime fused keep the first node's name before the fusion's suffix; those it made anew fall under
"(fused by onnxruntime)". Timings come from onnxruntime's profiler, which adds a little time per node,
so the figures are shares of one profiled run, not latencies (those are the Detector section's).
"""

from __future__ import annotations

import ast
import json
import os
import re
import tempfile
from collections import Counter
from pathlib import Path

import numpy as np
import onnxruntime as ort
from lef_runtime.backend import session_options

SCOPES = "pkg.torch.onnx.name_scopes"
STACK = "pkg.torch.onnx.stack_trace"
FRAME = re.compile(r'lef_model/(\w+\.py)", line (\d+), in \w+\n\s*(.*)')  # the innermost model frame
FUSED = "(fused by onnxruntime)"
TOP_LEVEL = "model (top level)"
LINE_CHARS = 30  # of a top-level node's source line, in its part's name
WARMUP = 2  # runs before the timed ones, left out of the sums


def node_parts(model: str | os.PathLike) -> dict[str, str]:
    """Each node's name -> the part of the model it came from (see the module); {} without the onnx
    package or the exporter's metadata."""
    try:
        import onnx
    except ImportError:
        return {}
    parts = {}
    for node in onnx.load(str(model), load_external_data=False).graph.node:
        meta = {p.key: p.value for p in node.metadata_props}
        if SCOPES not in meta:
            continue
        scopes = [s for s in ast.literal_eval(meta[SCOPES])[1:-1] if s]  # the module path, not the op
        if scopes:
            parts[node.name] = scopes[min(len(scopes), 2) - 1]
            continue
        frames = FRAME.findall(meta.get(STACK, ""))
        if not frames:
            parts[node.name] = TOP_LEVEL
            continue
        file, line, code = frames[-1]
        code = code.split(" = ", 1)[-1].strip()
        parts[node.name] = f"{file}:{line} {code[:LINE_CHARS]}"
    return parts


def graph_profile(model: str | os.PathLike, inputs: dict[str, np.ndarray], threads: int, runs: int = 10,
                  top: int = 12) -> dict:
    """Profile `runs` runs of the optimised graph on one frame's inputs (after WARMUP runs, left out):
    {"runs", "threads", "kernel_ms_per_run", "by_part": [{"part", "ms", "share"}] (the `top` largest,
    then the rest as one row), "by_operator": the same by ONNX operator type, "method"}."""
    if runs < 1:
        raise ValueError(f"runs must be >= 1, got {runs}")
    parts = node_parts(model)
    options = session_options(threads)
    with tempfile.TemporaryDirectory() as tmp:
        options.enable_profiling = True
        options.profile_file_prefix = str(Path(tmp) / "profile")
        session = ort.InferenceSession(str(model), options, providers=["CPUExecutionProvider"])
        for _ in range(WARMUP + runs):
            session.run(None, inputs)
        events = json.loads(Path(session.end_profiling()).read_text())
    starts = sorted(e["ts"] for e in events if e.get("cat") == "Session" and e["name"] == "model_run")
    timed_from = starts[WARMUP] if len(starts) > WARMUP else 0  # the warm-up runs are left out
    by_part: Counter = Counter()
    by_op: Counter = Counter()
    for event in events:
        kernel = event.get("cat") == "Node" and event["name"].endswith("_kernel_time")
        if not kernel or event["ts"] < timed_from:
            continue
        ms = event["dur"] / 1000.0 / runs
        name = event["name"].removesuffix("_kernel_time")
        by_part[parts.get(name, parts.get(name.split("/")[0], FUSED if parts else "(no metadata)"))] += ms
        by_op[event["args"].get("op_name", "?")] += ms
    total = sum(by_part.values())
    return {"runs": runs, "threads": threads, "kernel_ms_per_run": total,
            "by_part": _rows(by_part, total, top, "part"),
            "by_operator": _rows(by_op, total, top, "operator"),
            "method": "onnxruntime's profiler, each node's kernel time summed by the model part the exporter "
                      "recorded on it, averaged over the runs"}


def _rows(counts: Counter, total: float, top: int, key: str) -> list[dict]:
    rows = [{key: k, "ms": v, "share": v / total if total else 0.0} for k, v in counts.most_common(top)]
    rest = total - sum(r["ms"] for r in rows)
    if len(counts) > top:
        rows.append({key: f"({len(counts) - top} more)", "ms": rest, "share": rest / total if total else 0.0})
    return rows


def format_profile(p: dict) -> list[str]:
    lines = [f"where the graph's time goes (onnxruntime profile, {p['runs']} runs at {p['threads']} threads, "
             f"{p['kernel_ms_per_run']:.1f} ms of kernels a run)"]
    for title, key in (("part of the model", "part"), ("operator", "operator")):
        lines.append(f"  {title:<48}{'ms':>8}{'share':>8}")
        lines += [f"  {r[key]:<48}{r['ms']:>8.1f}{100 * r['share']:>7.0f}%" for r in p[f"by_{key}"]]
    return lines
