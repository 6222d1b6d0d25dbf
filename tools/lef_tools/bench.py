"""`lef bench`: latency, throughput, memory and arithmetic of the per-frame graph on this machine.

Every section is a plain function returning a JSON-ready dict; `run_bench` calls the ones asked for
and `format_bench` prints them. The standard input is a fixed simulated validation sequence of
64-beam frames (~100k points each) run through the real `Detector` loop, the state fed back, after
warm-up. Latencies come from `Diagnostics.latency_ms`.

Sections that measure memory run in a fresh spawned process each (`isolate=True`), so each peak
resident set (`ru_maxrss`) belongs to one configuration only; with `isolate=False` they run in this
process and the peak is this process's high-water mark so far.

Limits: the multiply-add count and the variants need the `onnx` package (the train extra); --torch and
--stacking need torch (imported lazily, in the child process). Point stacking is exported here rather
than by `lef_export.export_model`, whose parity frames are voxelized without the time-lag channel.
"""

from __future__ import annotations

import importlib.util
import json
import multiprocessing
import os
import platform
import resource
import sys
import tempfile
import time
from collections.abc import Callable, Sequence
from concurrent.futures import ProcessPoolExecutor
from dataclasses import replace
from pathlib import Path
from typing import Any

import numpy as np
import onnxruntime as ort
from lef_runtime import contract as c
from lef_runtime.backend import OnnxBackend, RecordingBackend, session_options
from lef_runtime.detector import BUNDLED_MODEL, Detector
from lef_runtime.errors import InputError, LefError
from lef_runtime.stacking import stack_sweeps
from lef_runtime.voxelize import graph_inputs, voxelize
from lef_sim.progress import Say, silent
from lef_sim.sim import SimConfig, iter_sequence
from lef_sim.timing import RawFrame, loop_stats, stage_percentiles

from .compare import compare_graphs, format_compare, recording_frames
from .graph_profile import format_profile, graph_profile

BENCH_SEED = 7  # the fixed simulated validation sequence (training uses seeds >= 1,000,000)
HISTORIES = (3, 6, 9)  # frames of history at which LEF and point stacking are compared
STACKING_HEADROOM = 1.25  # stacking graphs hold 1.25x the stacked frame's pillars
_LEF_MODEL = importlib.util.find_spec("lef_model")  # located, not imported (it imports torch)
# the weights of the bundled model, where the train extra is installed
BUNDLED_CHECKPOINT = (Path(_LEF_MODEL.origin).parent / "weights" / "lef.pt"
                      if _LEF_MODEL and _LEF_MODEL.origin else None)
MATMUL_SIZE = 1024  # the reference matrix product: (n x n) @ (n x n) float32
# `--variants-ap` scores every variant as the model card does: validation seeds 0-3, 40 frames each,
# every box above the graph's 0.05 floor
AP_SEEDS, AP_FRAMES, AP_SCORE_THRESHOLD = (0, 1, 2, 3), 40, 0.05
REAL_TIME_MS = 100.0  # 10 Hz

# ---------------------------------------------------------------- helpers


def peak_rss_mib() -> float:
    """This process's peak resident set in MiB (ru_maxrss: KiB on Linux, bytes on macOS)."""
    peak = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss
    return peak / 2**20 if sys.platform == "darwin" else peak / 2**10


def _measured(fn: Callable[..., dict], args: tuple) -> dict:
    try:
        result = fn(*args)
    except LefError as error:  # re-raised as the base class: subclasses' constructors do not unpickle
        raise LefError(str(error)) from None
    result["peak_rss_mib"] = peak_rss_mib()
    return result


def run_isolated(fn: Callable[..., dict], *args: Any, isolate: bool = True) -> dict:
    """`fn(*args)` with "peak_rss_mib" and "isolated" added; in a fresh spawned process when isolate."""
    if not isolate:
        return {**_measured(fn, args), "isolated": False}
    with ProcessPoolExecutor(max_workers=1, mp_context=multiprocessing.get_context("spawn")) as pool:
        return {**pool.submit(_measured, fn, args).result(), "isolated": True}


def machine_info(threads: int) -> dict:
    """Platform, CPU, library versions, threads and the load average when the run began."""
    cpu = platform.processor() or platform.machine()
    try:
        for line in Path("/proc/cpuinfo").read_text().splitlines():
            if line.startswith("model name"):
                cpu = line.split(":", 1)[1].strip()
                break
    except OSError:
        pass
    usable = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return {"platform": platform.platform(), "cpu": cpu, "cpu_count": os.cpu_count(), "cpus_usable": usable,
            "load_average_1m": os.getloadavg()[0] if hasattr(os, "getloadavg") else None,
            "python": platform.python_version(), "numpy": np.__version__, "onnxruntime": ort.__version__,
            "threads": threads, "idle_threads": "sleep"}  # OnnxBackend's default, spin=False


def standard_frames(count: int, seed: int = BENCH_SEED, config: SimConfig | None = None) -> list[RawFrame]:
    """`count` consecutive frames of the simulated validation sequence `seed` as (points, pose, timestamp)."""
    return [(f.points, f.pose, f.timestamp) for f in iter_sequence(seed, count, config or SimConfig())]


# ---------------------------------------------------------------- sections (each runs in one process)


def lef_by_history(detector: Detector, frames: Sequence[RawFrame], histories: Sequence[int],
                   repeats: int) -> list[dict]:
    """Detector.step latency of one frame, the last of `frames`, with exactly h earlier frames of state
    for each h in `histories`; the lengths take turns, `repeats` rounds after one warm-up round, so a
    drift in the machine's speed spreads over all of them alike."""
    current = frames[-1]
    states = {}
    for h in histories:
        detector.reset()
        for points, pose, t in frames[len(frames) - 1 - h:-1]:
            detector.step(points, pose, t)
        states[h] = detector.state
    diagnostics: dict[int, list] = {h: [] for h in histories}
    for _ in range(repeats + 1):
        for h in histories:
            detector.restore(states[h])
            diagnostics[h].append(detector.step(*current).diagnostics)
    return [{"history": h, "history_tokens": diagnostics[h][-1].history_size,
             "latency_ms": stage_percentiles([d.latency_ms for d in diagnostics[h][1:]])} for h in histories]


def detector_loop(model: str | None, frames: Sequence[RawFrame], warmup: int, timed: int, threads: int,
                  histories: Sequence[int] = (), keep_inputs: bool = False) -> dict:
    """The Detector loop over frames[:warmup + timed] (the first `warmup` untimed), then LEF at each
    history length h: frame max(histories) stepped `timed` times from the state of the h frames before it.
    keep_inputs: "graph_inputs" holds the last timed frame's graph inputs (arrays, not JSON: `run_bench`
    counts their multiply-adds and drops them)."""
    recording = RecordingBackend(OnnxBackend(model or BUNDLED_MODEL, threads=threads), keep=1, copy=False)
    detector = Detector(recording)
    diagnostics = [detector.step(*frame).diagnostics for frame in frames[:warmup + timed]]
    result = loop_stats(diagnostics[warmup:])
    if keep_inputs:
        result["graph_inputs"] = recording.inputs[-1]
    result["warmup"] = warmup
    last = max(histories, default=0)
    result["by_history"] = lef_by_history(detector, frames[:last + 1], histories, timed) if histories else []
    return result


def real_loop(model: str | None, path: str, frames: int, warmup: int, threads: int) -> dict:
    """The Detector loop over `warmup + frames` clouds of a recording, reading timed per frame. A recording
    shorter than that is read again from its start (a step back in time, so the runtime resets there) until
    `frames` are timed: "passes" says how many reads it took, so a 6-frame folder still gives a p50 of 20."""
    from lef_runtime.io.readers import open_recording

    recording = open_recording(path)
    detector = Detector(model, threads=threads)
    iterator, passes, read_this_pass = recording.frames(), 1, 0
    diagnostics, read_ms = [], []
    while len(diagnostics) < warmup + frames:
        start = time.perf_counter()
        frame = next(iterator, None)
        if frame is None:
            if not read_this_pass:  # a pass that yields nothing would loop for ever
                raise InputError("real", "a recording with at least one frame", f"no frame in {path}")
            iterator, passes, read_this_pass = recording.frames(), passes + 1, 0
            continue
        read_this_pass += 1
        read_ms.append(1e3 * (time.perf_counter() - start))
        diagnostics.append(detector.step(frame.points, frame.pose, frame.timestamp).diagnostics)
    result = loop_stats(diagnostics[warmup:], read_ms[warmup:])
    result.update(warmup=warmup, recording=str(path), format=recording.format, passes=passes)
    return result


def stacking_step(model: str, frames: Sequence[RawFrame], repeats: int, threads: int) -> dict:
    """Point stacking of all `frames` into the last one's frame, then voxelize and graph, `repeats` times
    (after one untimed run): latency per stage and what the pillar capacity dropped."""
    backend = OnnxBackend(model, threads=threads)
    grid = backend.metadata.grid
    points, poses, stamps = ([f[i] for f in frames] for i in range(3))
    samples = []
    for _ in range(repeats + 1):
        start = time.perf_counter()
        stacked = stack_sweeps(points, poses, stamps)
        stacked_at = time.perf_counter()
        pillars = voxelize(stacked, grid)
        voxelized = time.perf_counter()
        backend.step(graph_inputs(grid, pillars))
        done = time.perf_counter()
        samples.append({"stack": 1e3 * (stacked_at - start), "voxelize": 1e3 * (voxelized - stacked_at),
                        "graph": 1e3 * (done - voxelized), "total": 1e3 * (done - start)})
    return {"history": len(frames) - 1, "latency_ms": stage_percentiles(samples[1:]),
            "points_stacked": pillars.points_in, "points_kept": pillars.points_kept,
            "points_dropped": {"out_of_range": pillars.dropped_out_of_range,
                               "point_overflow": pillars.dropped_point_overflow,
                               "pillar_overflow": pillars.dropped_pillar_overflow},
            "pillars": pillars.num_pillars, "pillars_dropped": pillars.pillars_dropped}


def matmul_macs(a: Sequence[int], b: Sequence[int], trans_a: bool = False, trans_b: bool = False) -> int:
    """Multiply-adds of A @ B: batch (broadcast) x M x K x N; 1-D operands as numpy treats them."""
    a, b = list(a), list(b)
    if trans_a:
        a[-2:] = a[-2:][::-1]
    if trans_b:
        b[-2:] = b[-2:][::-1]
    a = [1, *a] if len(a) == 1 else a
    b = [*b, 1] if len(b) == 1 else b
    batch = np.broadcast_shapes(tuple(a[:-2]), tuple(b[:-2]))
    return int(np.prod(batch, dtype=np.int64)) * a[-2] * a[-1] * b[-1]


def graph_macs(model: str | os.PathLike, inputs: dict[str, np.ndarray]) -> dict:
    """Multiply-adds of the MatMul and Gemm nodes on one frame's graph inputs. The graph's token sets
    are as large as the frame's occupied cells, so the operand shapes are read where they are known:
    from onnxruntime's profile of one run of the unoptimised graph (its nodes are the file's).
    {"macs", "nodes", "unresolved" (nodes the profile did not show), "method"}."""
    try:
        import onnx
    except ImportError:
        return {"skipped": "counting multiply-adds needs the onnx package (pip install 'lef-deploy[train]')"}
    graph = onnx.load(str(model)).graph
    weights = {w.name: list(w.dims) for w in graph.initializer}
    nodes = [node for node in graph.node if node.op_type in ("MatMul", "Gemm")]
    products = {node.name: node for node in nodes if node.name}  # the profile names nodes by name
    options = session_options(1)
    options.graph_optimization_level = ort.GraphOptimizationLevel.ORT_DISABLE_ALL  # every product as exported
    with tempfile.TemporaryDirectory() as tmp:
        options.enable_profiling = True
        options.profile_file_prefix = str(Path(tmp) / "macs")
        session = ort.InferenceSession(str(model), options, providers=["CPUExecutionProvider"])
        session.run(None, inputs)
        events = json.loads(Path(session.end_profiling()).read_text())
    kernels = [e for e in events if e.get("cat") == "Node" and e["name"].endswith("_kernel_time")]
    shapes = {e["name"].removesuffix("_kernel_time"):  # each input is listed as {dtype: dims}
              [next(iter(x.values())) for x in e["args"]["input_type_shape"]] for e in kernels}
    total, unresolved = 0, [node.output[0] for node in nodes if not node.name]
    for name, node in products.items():
        if name not in shapes:
            unresolved.append(name)
            continue
        seen = iter(shapes[name])  # the profile leaves out some constant operands: those come from the file
        complete = len(shapes[name]) == len(node.input)
        a, b = [next(seen) if complete or x not in weights else weights[x] for x in node.input[:2]]
        attrs = {attr.name: attr.i for attr in node.attribute if attr.name in ("transA", "transB")}
        total += matmul_macs(a, b, bool(attrs.get("transA", 0)), bool(attrs.get("transB", 0)))
    return {"macs": total, "nodes": len(nodes), "unresolved": unresolved,
            "method": "operand shapes from onnxruntime's profile of one frame: sum of batch*M*K*N over "
                      "MatMul/Gemm"}


def matmul_rate(threads: int, size: int = MATMUL_SIZE, repeats: int = 5) -> dict:
    """This machine's float32 (size x size) @ (size x size) rate in MAC/s (median of `repeats` after one
    warm-up): an onnxruntime MatMul session with `threads` intra-op threads when the onnx package is
    there to build it, else numpy with BLAS limited to `threads` by threadpoolctl, else plain numpy."""
    rng = np.random.default_rng(0)
    a = rng.standard_normal((size, size), dtype=np.float32)
    b = rng.standard_normal((size, size), dtype=np.float32)
    run, method = _ort_matmul(threads, a, b)
    limiter = None
    if run is None:
        try:
            from threadpoolctl import threadpool_limits

            limiter = threadpool_limits(limits=threads, user_api="blas")
            method = f"numpy float32 matmul, BLAS limited to {threads} threads by threadpoolctl"
        except ImportError:
            method = "numpy float32 matmul, BLAS threads NOT limited (neither onnx nor threadpoolctl found)"

        def run() -> None:
            np.matmul(a, b)
    try:
        run()
        times = []
        for _ in range(repeats):
            start = time.perf_counter()
            run()
            times.append(time.perf_counter() - start)
    finally:
        if limiter is not None:
            limiter.unregister()
    return {"macs_per_s": size**3 / float(np.median(times)), "size": size, "method": method,
            "threads": threads}


def _ort_matmul(threads: int, a: np.ndarray, b: np.ndarray) -> tuple[Callable[[], None] | None, str]:
    try:
        from onnx import TensorProto, helper
    except ImportError:
        return None, ""
    n = a.shape[0]
    node = helper.make_node("MatMul", ["a", "b"], ["y"])
    graph = helper.make_graph([node], "matmul", [helper.make_tensor_value_info(x, TensorProto.FLOAT, [n, n])
                                                 for x in ("a", "b")],
                              [helper.make_tensor_value_info("y", TensorProto.FLOAT, [n, n])])
    proto = helper.make_model(graph, opset_imports=[helper.make_opsetid("", 18)])
    proto.ir_version = 9
    session = ort.InferenceSession(proto.SerializeToString(), session_options(threads),
                                   providers=["CPUExecutionProvider"])
    feeds = {"a": a, "b": b}
    return (lambda: session.run(None, feeds)), f"onnxruntime MatMul session, {threads} intra-op threads"


# ---------------------------------------------------------------- exports (torch / onnx, lazily imported)


def base_config(checkpoint: str | os.PathLike | None, grid: c.Grid) -> tuple[Any, str]:
    """(ModelConfig, where it came from): the checkpoint's when it exists, else default_config on `grid`."""
    from lef_model.config import default_config

    if checkpoint is not None and Path(checkpoint).is_file():
        from lef_model.checkpoint import load_checkpoint

        model, _ = load_checkpoint(checkpoint)
        return model.cfg, f"checkpoint {checkpoint}"
    return default_config(grid=grid, d_model=grid.history_dim), "default_config on the model's grid"


# ---------------------------------------------------------------- the whole run


def run_bench(model: str | os.PathLike | None = None, *, threads: int = 2, frames: int = 30, warmup: int = 5,
              real: str | os.PathLike | None = None, stacking: bool = False, variants: bool = False,
              variants_ap: bool = False, variants_dir: str | os.PathLike | None = None,
              torch: bool = False, checkpoint: str | os.PathLike | None = BUNDLED_CHECKPOINT,
              histories: Sequence[int] = HISTORIES, sim_config: SimConfig | None = None,
              profile: bool = False, against: str | os.PathLike | None = None, rounds: int = 3,
              isolate: bool = True, say: Say = silent) -> dict:
    """Every section asked for, JSON-ready: machine, detector (with matmul and MACs), and optionally
    profile (where the graph's time goes, `graph_profile`), real, torch, stacking, variants. Each
    section's dict carries "peak_rss_mib" (see the module doc).
    say(message) hears what the run is doing (the CLI prints it on stderr)."""
    if frames < 1 or warmup < 0:
        raise InputError("frames/warmup", "frames >= 1 and warmup >= 0", f"{frames}/{warmup}")
    if min(histories, default=1) < 1:
        raise InputError("histories", "history lengths >= 1", str(list(histories)))
    model_path = str(model or BUNDLED_MODEL)
    grid = OnnxBackend(model_path, threads=threads).metadata.grid
    count = max(warmup + frames, max(histories, default=0) + 1)
    report: dict[str, Any] = {"machine": machine_info(threads), "model": model_path}
    say(f"simulating {count} frames of validation sequence {BENCH_SEED}")
    sequence = standard_frames(count, BENCH_SEED, sim_config)
    config = sim_config or SimConfig()
    report["sequence"] = {"seed": BENCH_SEED, "beams": len(config.beam_elevations_deg()),
                          "frames": frames, "warmup": warmup}
    say(f"Detector loop: {warmup} warm-up + {frames} timed frames, then LEF after "
              f"{list(histories)} frames of history")
    detector = run_isolated(detector_loop, model_path, sequence, warmup, frames, threads, tuple(histories),
                            True, isolate=isolate)
    report["detector"] = detector
    say("counting multiply-adds and timing the reference matrix product")
    inputs = detector.pop("graph_inputs")
    report["arithmetic"] = arithmetic(model_path, inputs, threads, detector["latency_ms"]["graph"]["p50"])
    if profile:
        say("profiling the graph on the last timed frame")
        report["profile"] = graph_profile(model_path, inputs, threads)
    if against is not None:
        say(f"{model_path} against {against}: {frames} frames x {rounds} rounds, alternating")
        report["against"] = run_isolated(compare_graphs, model_path, str(against), sequence[:warmup + frames],
                                         warmup, rounds, threads, isolate=isolate)
        if real is not None:
            say(f"the same on {real}")
            report["against_real"] = run_isolated(compare_graphs, model_path, str(against),
                                                  recording_frames(real, frames), 0,
                                                  rounds, threads, isolate=isolate)
    if real is not None:
        say(f"reading {real}")
        report["real"] = run_isolated(real_loop, model_path, str(real), frames, warmup, threads,
                                      isolate=isolate)
    if torch:
        if checkpoint is None or not Path(checkpoint).is_file():
            report["torch"] = {"skipped": f"no checkpoint at {checkpoint}"}
        else:
            say(f"PyTorch eager on {checkpoint}")
            try:
                from lef_export.bench_torch import torch_loop  # the train extra

                eager = run_isolated(torch_loop, str(checkpoint), model_path, sequence[:warmup + frames],
                                     warmup, threads, isolate=isolate)
            except LefError as error:
                report["torch"] = {"skipped": str(error)}
            else:
                report["torch"] = torch_section(eager, grid)
    if stacking:
        report["stacking"] = stacking_section(model_path, grid, sequence, histories, frames, threads,
                                              checkpoint, isolate, say)
    if variants or variants_ap:
        report["variants"] = variants_section(model_path, sequence[:warmup + frames], warmup, threads,
                                              variants_dir, variants_ap, isolate, say)
    return report


def arithmetic(model: str, inputs: dict[str, np.ndarray], threads: int, graph_p50_ms: float | None) -> dict:
    """Multiply-adds of one frame (`inputs`), the rate achieved at graph p50, this machine's matmul rate."""
    macs = graph_macs(model, inputs)
    peak = matmul_rate(threads)
    result = {"graph": macs, "matmul": peak}
    if "macs" in macs and graph_p50_ms:
        achieved = macs["macs"] / (graph_p50_ms / 1e3)
        result["achieved_macs_per_s"] = achieved
        result["share_of_matmul_rate"] = achieved / peak["macs_per_s"]
    return result


def torch_section(loops: dict, grid: c.Grid) -> dict:
    """Graph p50 of PyTorch eager and of onnxruntime, stepped in turn on the same frames, and their ratio."""
    ort_p50 = loops["onnxruntime"]["latency_ms"]["graph"]["p50"]
    torch_p50 = loops["torch"]["latency_ms"]["graph"]["p50"]
    return {"onnxruntime_graph_p50_ms": ort_p50, "torch_graph_p50_ms": torch_p50,
            "torch_over_onnxruntime": torch_p50 / ort_p50, "torch": loops["torch_version"],
            "same_grid": loops["grid"] == grid.to_dict(), "frames": loops["torch"]["frames"],
            "peak_rss_mib": loops["peak_rss_mib"]}


def stacked_pillars(frames: Sequence[RawFrame], grid: c.Grid) -> int:
    """Non-empty pillars of the frames stacked into the last one (no capacity limit)."""
    stacked = stack_sweeps(*([f[i] for f in frames] for i in range(3)))
    return voxelize(stacked, replace(grid, point_features=c.STACKED_POINT_FEATURES,
                                     max_pillars=max(len(stacked), 1))).num_pillars


def stacking_capacity(pillars: int, grid: c.Grid) -> int:
    """Pillar capacity of a stacking graph that keeps `pillars` with STACKING_HEADROOM to spare (a multiple
    of 256, never below the LEF model's own)."""
    return max(grid.max_pillars, -(-int(pillars * STACKING_HEADROOM) // 256) * 256)


def stacking_section(model: str, grid: c.Grid, sequence: Sequence[RawFrame], histories: Sequence[int],
                     repeats: int, threads: int, checkpoint: str | os.PathLike | None, isolate: bool,
                     say: Say = silent) -> dict:
    """Point stacking (the same backbone, random weights) at each history length: latency, peak memory,
    drops; next to LEF's latency after as many frames of state. Every length ends on the same current
    frame, sequence[max(histories)], as LEF's rows do. Stacked sweeps fill more pillars than one
    sweep, so each length gets its own export whose pillar capacity (and coarse capacities, in proportion)
    holds the stacked frame's pillars: stacking pays for its points, as in the paper, instead of dropping
    them."""
    base, source = base_config(checkpoint, grid)
    from lef_export.bench_torch import export_stacking  # the train extra

    rows = []
    last = max(histories)
    with tempfile.TemporaryDirectory() as tmp:
        for h in histories:
            frames = sequence[last - h:last + 1]
            pillars = stacked_pillars(frames, grid)
            capacity = stacking_capacity(pillars, grid)
            path = Path(tmp) / f"early_to_early_{h}.onnx"
            say(f"point stacking, {h} frames of history: exporting with P = {capacity} "
                      f"({pillars} stacked pillars; {source})")
            export_stacking(base, path, capacity)
            say(f"point stacking: {h} frames of history + the current one")
            row = run_isolated(stacking_step, str(path), frames, repeats, threads, isolate=isolate)
            rows.append({**row, "max_pillars": capacity})
    return {"architecture": source, "headroom": STACKING_HEADROOM, "by_history": rows}


def variants_section(model: str, sequence: Sequence[RawFrame], warmup: int, threads: int,
                     out_dir: str | os.PathLike | None, with_ap: bool, isolate: bool,
                     say: Say = silent) -> dict:
    """fp16 and int8 graphs: file size and Detector latency; their AP only with with_ap (else the command)."""
    out = Path(out_dir) if out_dir else Path(tempfile.mkdtemp(prefix="lef-bench-variants-"))
    say(f"writing fp16 and int8 variants into {out}")
    from lef_export.variants import make_variants  # onnx, from the train extra

    made = {"fp32": {"path": model}, **make_variants(model, out)}
    for name, entry in made.items():
        if "path" not in entry:
            continue
        entry["file_mib"] = os.path.getsize(entry["path"]) / 2**20
        entry["eval_command"] = (f"lef eval --model {entry['path']} --seeds {AP_SEEDS[0]}-{AP_SEEDS[-1]} "
                                 f"--frames {AP_FRAMES} --score-threshold {AP_SCORE_THRESHOLD}")
        say(f"variant {name}: Detector loop")
        try:
            entry["loop"] = run_isolated(detector_loop, entry["path"], sequence, warmup,
                                         len(sequence) - warmup, threads, isolate=isolate)
        except LefError as error:  # a graph onnxruntime cannot open or run on CPU (e.g. no fp16 kernel)
            made[name] = {"skipped": f"onnxruntime cannot run it: {error}"[:400]}
    if with_ap:
        from lef_sim.evaluation import ap_summary, evaluate_model

        for name, entry in made.items():
            if "loop" in entry:
                say(f"variant {name}: evaluating on seeds {list(AP_SEEDS)}")
                report = evaluate_model(entry["path"], AP_SEEDS, AP_FRAMES, threads,
                                        score_threshold=AP_SCORE_THRESHOLD)
                entry["ap"] = ap_summary(report["results"])
    return {"dir": str(out), "variants": made}


# ---------------------------------------------------------------- printing and plotting


def _ms(value: float | None) -> str:
    return "-" if value is None else f"{value:.1f}"


def _si(value: float) -> str:
    for unit, scale in (("T", 1e12), ("G", 1e9), ("M", 1e6), ("k", 1e3)):
        if abs(value) >= scale:
            return f"{value / scale:.2f} {unit}"
    return f"{value:.0f} "


def _latency_lines(stats: dict, title: str) -> list[str]:
    lines = [f"{title:<26}{'p50':>9}{'p90':>9}"]
    for stage, p in stats["latency_ms"].items():
        label = "total (Detector.step)" if stage == "total" else stage
        lines.append(f"  {label:<24}{_ms(p['p50']):>9}{_ms(p['p90']):>9}")
    return lines


def format_bench(report: dict) -> str:
    """The report as a few small tables."""
    m, d = report["machine"], report["detector"]
    load = "-" if m["load_average_1m"] is None else f"{m['load_average_1m']:.2f}"
    seq = report["sequence"]
    lines = [
        f"lef bench: {report['model']}",
        f"machine: {m['platform']}, {m['cpu']}, {m['cpu_count']} CPUs ({m['cpus_usable']} usable), "
        f"load {load} at start; Python {m['python']}, numpy {m['numpy']}, onnxruntime {m['onnxruntime']}, "
        f"{m['threads']} threads ({m['idle_threads']} when idle)",
        f"frames: simulated validation sequence {seq['seed']} ({seq['beams']} beams, "
        f"{d['points_per_frame']:,.0f} points/frame), {d['frames']} timed after {d['warmup']} warm-up, "
        f"state fed back",
        "",
        *_latency_lines(d, "latency (ms)"),
    ]
    total = d["latency_ms"]["total"]["p50"]
    verdict = "meets" if total is not None and total <= REAL_TIME_MS else "misses"
    lines += [
        f"{'frames per second':<26}{d['fps']:.2f} ({verdict} 10 Hz at p50)",
        f"{'peak resident memory':<26}{d['peak_rss_mib']:.0f} MiB"
        + ("" if d["isolated"] else " (this process's high-water mark)"),
        f"{'history tokens per step':<26}{d['history_tokens_per_step']:.0f} next to "
        f"{d['pillars_per_frame']:.0f} pillars"
        + (f" ({d['pillars_per_history_token']:.1f}x)" if d["pillars_per_history_token"] else ""),
    ]
    a = report["arithmetic"]
    g, mm = a["graph"], a["matmul"]
    if "skipped" in g:
        lines.append(f"{'graph multiply-adds':<26}skipped: {g['skipped']}")
    else:
        unresolved = f", {len(g['unresolved'])} unresolved" if g["unresolved"] else ""
        lines.append(f"{'graph multiply-adds':<26}{_si(g['macs'])}MAC/frame, the last timed one "
                     f"({g['nodes']} MatMul/Gemm{unresolved})")
    if "achieved_macs_per_s" in a:
        lines.append(f"{'achieved at graph p50':<26}{_si(a['achieved_macs_per_s'])}MAC/s "
                     f"({100 * a['share_of_matmul_rate']:.1f}% of the matmul rate)")
    lines.append(f"{'matmul rate':<26}{_si(mm['macs_per_s'])}MAC/s ({mm['size']}^3 float32, {mm['method']})")
    if "profile" in report:
        lines += ["", *format_profile(report["profile"])]
    if "against" in report:
        lines += ["", *format_compare(report["against"], "against, simulated frames")]
    if "against_real" in report:
        lines += ["", *format_compare(report["against_real"], "against, the real recording")]
    if "real" in report:
        r = report["real"]
        lines += ["", f"real recording {r['recording']} ({r['format']}, "
                      f"{r['points_per_frame']:,.0f} points/frame, {r['frames']} timed, "
                      f"{r['passes']} passes, {r['resets']} resets)",
                  *_latency_lines(r, "latency (ms)"),
                  f"{'frames per second':<26}{r['fps']:.2f} ({r['fps_with_read']:.2f} with reading)",
                  f"{'peak resident memory':<26}{r['peak_rss_mib']:.0f} MiB"]
    if "torch" in report:
        t = report["torch"]
        lines.append("")
        if "skipped" in t:
            lines.append(f"PyTorch: skipped: {t['skipped']}")
        else:
            note = "" if t["same_grid"] else " (WARNING: the checkpoint's grid differs from the model's)"
            lines.append(f"graph p50, the two stepped in turn on {t['frames']} frames: onnxruntime "
                         f"{_ms(t['onnxruntime_graph_p50_ms'])} ms, PyTorch eager {t['torch']} "
                         f"{_ms(t['torch_graph_p50_ms'])} ms: ratio torch/onnxruntime "
                         f"{t['torch_over_onnxruntime']:.2f}{note}")
    if "stacking" in report:
        lines += ["", *format_stacking(report)]
    if "variants" in report:
        lines += ["", *format_variants(report["variants"])]
    return "\n".join(lines)


def format_stacking(report: dict) -> list[str]:
    s = report["stacking"]
    lef = {row["history"]: row for row in report["detector"].get("by_history", [])}
    lines = [f"LEF against point stacking (same backbone; stacking: {s['architecture']}, its pillar "
             f"capacity P sized to {s.get('headroom', 1.0)}x the stacked pillars)",
             f"{'history':>7}{'LEF p50':>9}{'stack p50':>10}{'p90':>8}{'(stack/vox/graph)':>22}"
             f"{'peak MiB':>9}{'points':>10}{'dropped':>9}{'pillars':>8}{'P':>7}{'dropped':>8}"]
    for row in s["by_history"]:
        p = row["latency_ms"]
        split = "/".join(_ms(p[k]["p50"]) for k in ("stack", "voxelize", "graph"))
        dropped = sum(row["points_dropped"][k] for k in ("point_overflow", "pillar_overflow"))
        mine = lef.get(row["history"])
        lines.append(f"{row['history']:>7}{_ms(mine['latency_ms']['total']['p50'] if mine else None):>9}"
                     f"{_ms(p['total']['p50']):>10}{_ms(p['total']['p90']):>8}{split:>22}"
                     f"{row['peak_rss_mib']:>9.0f}{row['points_stacked']:>10,}{dropped:>9,}{row['pillars']:>8,}"
                     f"{row.get('max_pillars', 0):>7,}{row['pillars_dropped']:>8,}")
    lines.append("(ms; dropped points: beyond S per pillar or in pillars beyond P; "
                 "LEF's total is Detector.step)")
    return lines


def format_variants(v: dict) -> list[str]:
    lines = [f"graph variants (in {v['dir']})",
             f"{'variant':<8}{'file MiB':>9}{'graph p50':>10}{'total p50':>10}{'vs fp32':>8}"]
    base = v["variants"]["fp32"].get("loop", {}).get("latency_ms", {}).get("total", {}).get("p50")
    for name, e in v["variants"].items():
        if "loop" not in e:
            lines.append(f"{name:<8}skipped: {e['skipped']}")
            continue
        p = e["loop"]["latency_ms"]
        ratio = f"{p['total']['p50'] / base:.2f}x" if base else "-"
        lines.append(f"{name:<8}{e['file_mib']:>9.2f}{_ms(p['graph']['p50']):>10}{_ms(p['total']['p50']):>10}"
                     f"{ratio:>8}")
    if any("ap" in e for e in v["variants"].values()):
        lines.append(f"3D AP LEVEL_1 on seeds {list(AP_SEEDS)}, {AP_FRAMES} frames, boxes above "
                     f"{AP_SCORE_THRESHOLD} (points; change against fp32):")
        base_ap = v["variants"].get("fp32", {}).get("ap")
        for name, e in v["variants"].items():
            if "ap" in e:
                cells = []
                for cls, lv in e["ap"].items():
                    ap = lv["LEVEL_1"]["ap_3d"]
                    ref = base_ap[cls]["LEVEL_1"]["ap_3d"] if base_ap and name != "fp32" else None
                    text = "-" if ap is None else f"{100 * ap:.1f}"
                    if ap is not None and ref is not None:
                        text += f" ({100 * (ap - ref):+.1f})"
                    cells.append(f"{cls} {text}")
                lines.append(f"  {name:<6}" + ", ".join(cells))
    else:
        lines.append("the change in 3D AP: run (or pass --variants-ap):")
        lines += [f"  {e['eval_command']}" for e in v["variants"].values() if "eval_command" in e]
    return lines


def plot_history(report: dict, path: str | os.PathLike) -> Path:
    """Latency p50 (ms) against history length for LEF and, when measured, point stacking, as a PNG."""
    from matplotlib.backends.backend_agg import FigureCanvasAgg
    from matplotlib.figure import Figure

    figure = Figure(figsize=(6, 4), dpi=100)
    FigureCanvasAgg(figure)
    axes = figure.add_subplot()
    lef = report["detector"].get("by_history", [])
    axes.plot([r["history"] for r in lef], [r["latency_ms"]["total"]["p50"] for r in lef], "o-",
              label="LEF (Detector.step)")
    stacked = report.get("stacking", {}).get("by_history", [])
    if stacked:
        axes.plot([r["history"] for r in stacked], [r["latency_ms"]["total"]["p50"] for r in stacked], "s-",
                  label="point stacking (stack + voxelize + graph)")
    axes.axhline(REAL_TIME_MS, color="grey", linestyle=":", label="10 Hz")
    axes.set_xlabel("frames of history")
    axes.set_ylabel("latency p50 (ms)")
    axes.set_ylim(bottom=0)
    m = report["machine"]
    axes.set_title(f"{Path(report['model']).name}: {m['threads']} threads, {m['cpu_count']} CPUs", fontsize=9)
    axes.legend(fontsize=8)
    figure.tight_layout()
    out = Path(path)
    out.parent.mkdir(parents=True, exist_ok=True)
    figure.savefig(out)
    return out
