"""Where onnxruntime and PyTorch eager spend a frame, kernel class by kernel class:
python experiments/kernels.py [--model MODEL.onnx] [--checkpoint lef.pt] [--frames 8] [--threads 2] [--spin]

Both run the same weights on the same inputs (onnxruntime with OnnxBackend's session options,
`lef_runtime.backend.session_options`): the graph inputs of the standard bench sequence's frames
(`lef_tools.bench.standard_frames`), recorded from a Detector loop on the ONNX file. Each profiler
reports its own kernels' time (onnxruntime: node kernel time; PyTorch: self CPU time of each aten op),
grouped into classes. Profilers inflate small operators, so the two whole-frame times and the
single-kernel timings below the table are taken without a profiler, the two frameworks in turn.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
from collections import Counter

import numpy as np
import onnxruntime as ort
import torch
from lef_model.backend import TorchBackend
from lef_model.checkpoint import load_checkpoint
from lef_runtime.backend import OnnxBackend, session_options
from lef_runtime.detector import BUNDLED_MODEL, Detector
from lef_tools.bench import RecordingBackend, standard_frames
from torch.profiler import ProfilerActivity, profile

CLASSES = {  # class: (onnxruntime op types, aten ops)
    "matrix products": ({"Gemm", "MatMul", "FusedMatMul"},
                        {"aten::addmm", "aten::mm", "aten::bmm", "aten::matmul"}),
    "LayerNorm": ({"LayerNormalization"}, {"aten::native_layer_norm"}),
    "gathers and scatters": ({"Gather", "GatherND", "GatherElements", "ScatterElements", "ScatterND"},
                             {"aten::index_select", "aten::index", "aten::gather", "aten::scatter",
                              "aten::scatter_", "aten::scatter_add_", "aten::index_put_"}),
    "sort and top-k": ({"TopK"}, {"aten::sort", "aten::topk"}),
    "softmax and GELU": ({"Softmax", "Gelu"}, {"aten::_softmax", "aten::gelu"}),
    "copies (transpose, concat, slice)": ({"Transpose", "Concat", "Split", "Slice", "Expand", "Tile"},
                                          {"aten::copy_", "aten::cat", "aten::clone"}),
}
REST = "elementwise and the rest"


def graph_inputs(model: str, count: int) -> list[dict[str, np.ndarray]]:
    """The graph inputs of the last `count` of the bench sequence's first count + 3 frames."""
    recording = RecordingBackend(OnnxBackend(model, threads=2))
    detector, inputs = Detector(recording), []
    for frame in standard_frames(count + 3):
        detector.step(*frame)
        inputs.append({k: v.copy() for k, v in recording.last.items()})
    return inputs[3:]


def classify(times: Counter, column: int) -> Counter:
    out = Counter()
    for op, ms in times.items():
        out[next((name for name, ops in CLASSES.items() if op in ops[column]), REST)] += ms
    return out


def ort_profile(options: ort.SessionOptions, model: str, frames: list) -> Counter:
    with tempfile.TemporaryDirectory() as folder:
        options.enable_profiling = True
        options.profile_file_prefix = os.path.join(folder, "ort")
        session = ort.InferenceSession(model, options, providers=["CPUExecutionProvider"])
        for inputs in frames:
            session.run(None, inputs)
        with open(session.end_profiling()) as f:
            events = json.load(f)
    times = Counter()
    for event in events:
        if event.get("cat") == "Node" and event["name"].endswith("_kernel_time"):
            times[event["args"]["op_name"]] += event["dur"] / 1e3 / len(frames)
    return times


def torch_profile(backend: TorchBackend, frames: list) -> Counter:
    with profile(activities=[ProfilerActivity.CPU]) as prof:
        for inputs in frames:
            backend.step(inputs)
    return Counter({e.key: e.self_cpu_time_total / 1e3 / len(frames) for e in prof.key_averages()})


def in_turn(runs: dict, repeats: int) -> dict[str, float]:
    """Median ms of each callable, the callables run in turn (which goes first alternates)."""
    times = {name: [] for name in runs}
    for i in range(repeats):
        for name in list(runs)[:: 1 if i % 2 == 0 else -1]:
            start = time.perf_counter()
            runs[name]()
            times[name].append(1e3 * (time.perf_counter() - start))
    return {name: float(np.median(t)) for name, t in times.items()}


def single_kernels(threads: int, spin: bool, rows: int) -> list[tuple[str, dict[str, float]]]:
    """LayerNorm and one linear layer on (rows, 64) float32 tokens, each framework on its own kernel."""
    from onnx import TensorProto, helper, numpy_helper

    rng = np.random.default_rng(0)
    x = rng.standard_normal((rows, 64), dtype=np.float32)
    w, b = rng.standard_normal((128, 64), dtype=np.float32), rng.standard_normal(128, dtype=np.float32)
    gamma, beta = np.ones(64, np.float32), np.zeros(64, np.float32)
    cases = [("LayerNorm 64", helper.make_node("LayerNormalization", ["x", "g", "b"], ["y"], epsilon=1e-5),
              [numpy_helper.from_array(gamma, "g"), numpy_helper.from_array(beta, "b")],
              lambda t: torch.nn.functional.layer_norm(t, (64,), torch.from_numpy(gamma),
                                                       torch.from_numpy(beta))),
             ("linear 64 -> 128", helper.make_node("Gemm", ["x", "w", "b"], ["y"], transB=1),
              [numpy_helper.from_array(w, "w"), numpy_helper.from_array(b, "b")],
              lambda t: torch.nn.functional.linear(t, torch.from_numpy(w), torch.from_numpy(b)))]
    options = session_options(threads, spin)
    tokens, out = torch.from_numpy(x), []
    for name, node, weights, torch_fn in cases:
        tokens_in = helper.make_tensor_value_info("x", TensorProto.FLOAT, [None, 64])
        graph = helper.make_graph([node], "k", [tokens_in],
                                  [helper.make_tensor_value_info("y", TensorProto.FLOAT, None)], weights)
        model = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 20)], ir_version=9)
        session = ort.InferenceSession(model.SerializeToString(), options, providers=["CPUExecutionProvider"])
        with torch.inference_mode():
            runs = {"onnxruntime": lambda s=session: s.run(None, {"x": x}),
                    "torch": lambda f=torch_fn: f(tokens)}
            in_turn(runs, 10)
            out.append((name, in_turn(runs, 60)))
    return out


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--model", default=str(BUNDLED_MODEL))
    parser.add_argument("--checkpoint", default="model_src/lef_model/weights/lef.pt")
    parser.add_argument("--frames", type=int, default=8)
    parser.add_argument("--threads", type=int, default=2)
    parser.add_argument("--spin", action="store_true",
                        help="onnxruntime's idle threads spin-wait (default: they sleep, as in the runtime)")
    args = parser.parse_args()
    torch.set_num_threads(args.threads)
    torch.set_num_interop_threads(1)
    frames = graph_inputs(args.model, args.frames)
    backend = TorchBackend(load_checkpoint(args.checkpoint)[0])
    options = session_options(args.threads, args.spin)
    session = ort.InferenceSession(args.model, options, providers=["CPUExecutionProvider"])
    for inputs in frames[:2]:
        backend.step(inputs)
        session.run(None, inputs)

    ort_ms = classify(ort_profile(options, args.model, frames), 0)
    torch_ms = classify(torch_profile(backend, frames), 1)
    print(f"kernel time per frame inside each profiler, ms ({len(frames)} frames, {args.threads} threads)")
    print(f"{'class':36s} {'onnxruntime':>12s} {'torch':>8s} {'ratio':>6s}")
    for name in [*CLASSES, REST]:
        ratio = ort_ms[name] / max(torch_ms[name], 1e-9)
        print(f"{name:36s} {ort_ms[name]:12.2f} {torch_ms[name]:8.2f} {ratio:6.2f}")
    print(f"{'all':36s} {sum(ort_ms.values()):12.2f} {sum(torch_ms.values()):8.2f}")

    wall = {"onnxruntime": [], "torch": []}
    for inputs in frames * 2:
        one = in_turn({"onnxruntime": lambda x=inputs: session.run(None, x),
                       "torch": lambda x=inputs: backend.step(x)}, 2)
        for name, ms in one.items():
            wall[name].append(ms)
    med = {name: float(np.median(t)) for name, t in wall.items()}
    print(f"\nwhole graph without a profiler, in turn: onnxruntime {med['onnxruntime']:.1f} ms, "
          f"torch {med['torch']:.1f} ms (torch / onnxruntime {med['torch'] / med['onnxruntime']:.2f})")
    rows = int(np.mean([(f["num_points"] > 0).sum() for f in frames]))
    for name, ms in single_kernels(args.threads, args.spin, rows):
        print(f"{name} on ({rows}, 64) tokens, in turn: onnxruntime {ms['onnxruntime']:.3f} ms, "
              f"torch {ms['torch']:.3f} ms (onnxruntime / torch {ms['onnxruntime'] / ms['torch']:.2f})")


if __name__ == "__main__":
    main()
