"""The paper's ablations on the synthetic benchmark: train every variant of a plan, evaluate them on the
same held-out sequences, write the tables as Markdown and JSON (`lef ablate PLAN.json -o OUT_DIR`).

A plan (JSON, see experiments/ablations_rt.json) holds:
  "model": ModelConfig overrides shared by every run (a smaller model than the shipped one is fine);
  "train": TrainConfig overrides shared by every run (the budget);
  "eval": {"seeds", "frames", "frame_lengths", "stride", "lenient_iou"?}: validation sequences, the
          lengths of the frame-length table in frames seen, the scored one included (the models train on
          3: the current frame and up to 2 earlier; each length n scored on every `stride`-th frame from
          frame max(frame_lengths) - 1 on, after its n - 1 earlier frames), and optional lower IoU
          thresholds (vehicle, pedestrian, cyclist) that every run is also scored at;
  "runs": [{"name", "fusion", "attention"?, "model"?, "train"?, "seeds"?}]: one variant each, trained
          once per training seed (default [0]);
  "tables": [{"title", "paper", "runs", "columns"}]: which runs a table compares, and on what
          ("overall", "large", "medium", "small", "speed", "history", "tokens", "latency"; any but
          "tokens" and "latency" with the suffix "@lenient": the same, scored at "lenient_iou").
  "eval" may also give "curve_steps": steps at which every run is also scored part-way (a learning curve,
          to show where the ordering of the variants settles), and "shipped_capacities": true, to score
          every checkpoint at the capacities that ship (config.SHIP_DEFAULTS) rather than those it
          trained with.
The "latency" column is `time_variants`' (`lef ablate PLAN -o OUT_DIR --latency`, kept apart in
OUT_DIR/latency.json): every run's step timed in one pass on the same frames, the runs taking turns.
A second call goes on where the first stopped: the runs it already scored (results.json, same plan) are
kept without their folders, and a run folder's checkpoint resumes its training. Calls may also run side by
side on one folder (one a core): each claims the run it trains (a lock on its folder, released when the
process ends, however it ends), passes over the runs another call holds, and stores each score into the
results.json on disk under a lock, so that no call's scores overwrite another's.
"""

from __future__ import annotations

import fcntl
import json
import os
import time
from collections.abc import Callable, Iterator
from contextlib import contextmanager
from dataclasses import replace
from pathlib import Path

import numpy as np
import torch
from lef_model import LEF
from lef_model.backend import TorchBackend
from lef_model.checkpoint import at_shipped_capacities, load_checkpoint
from lef_model.config import ModelConfig, default_config, variant_config
from lef_model.train import StepCallback, TrainConfig, initialise_from, train
from lef_runtime.errors import InputError
from lef_runtime.stacking import StackingDetector, detector_for
from lef_sim.evaluation import check_seeds, ground_truth_of, run_sequence
from lef_sim.metrics import SPEED_BUCKETS, evaluate
from lef_sim.progress import Progress, quiet
from lef_sim.sim import simulate_sequence

SCORE_THRESHOLD = 0.05  # every run is scored on its detections above this (as `lef eval --score-threshold`)
COLUMNS = ("overall", "large", "medium", "small", "speed", "history", "tokens", "latency")
LATENCY_FILE = "latency.json"  # time_variants' output, in the plan's output folder
LENIENT = "@lenient"  # column suffix: scored at the plan's "lenient_iou" thresholds


def load_plan(path: str | Path) -> dict:
    """The plan at `path`, checked: InputError names the first thing wrong."""
    plan = json.loads(Path(path).read_text())
    for key in ("runs", "tables", "eval"):
        if key not in plan:
            raise InputError(str(path), f"a plan with {key!r}", f"keys {sorted(plan)}")
    names = [run["name"] for run in plan["runs"]]
    if len(set(names)) != len(names):
        raise InputError(str(path), "distinct run names", str(names))
    for table in plan["tables"]:
        unknown = set(table["runs"]) - set(names)
        allowed = set(COLUMNS) | ({col + LENIENT for col in COLUMNS if col not in ("tokens", "latency")}
                                  if "lenient_iou" in plan["eval"] else set())
        bad = set(table["columns"]) - allowed
        if unknown or bad:
            raise InputError(str(path), f"tables naming known runs and columns of {COLUMNS} (or "
                             f"'COLUMN{LENIENT}', where eval gives 'lenient_iou')",
                             f"{table['title']}: runs {sorted(unknown)}, columns {sorted(bad)}")
    if "histories" in plan["eval"]:  # counted earlier frames, so "3" meant 4 frames seen
        raise InputError(str(path), "eval 'frame_lengths' (frames seen, the scored one included)",
                         "'histories', its name before 2026-12-25, which counted the earlier frames only")
    check_seeds(plan["eval"]["seeds"])
    return plan


def model_config(plan: dict, run: dict) -> ModelConfig:
    """The run's ModelConfig: the default, the plan's shared overrides, the run's own, its fusion."""
    values = {**plan.get("model", {}), **run.get("model", {})}
    base = default_config()
    grid = {**({"history_dim": values["d_model"]} if "d_model" in values else {}), **values.pop("grid", {})}
    for key in ("stage_blocks", "coarse_capacity"):
        if key in values:
            values[key] = tuple(values[key])
    base = replace(base, grid=replace(base.grid, **grid), **values)
    return variant_config(run["fusion"], base, attention=run.get("attention", "self"))


def train_config(plan: dict, run: dict, seed: int) -> TrainConfig:
    values = {**plan.get("train", {}), **run.get("train", {})}
    for key in ("crop_coarse", "sensors"):
        if key in values:
            values[key] = tuple(values[key])
    return TrainConfig(model=model_config(plan, run), seed=seed, **values)


def run_folder(out_dir: Path, run: dict, seed: int) -> Path:
    return out_dir / "runs" / f"{run['name']}-seed{seed}"


def train_run(plan: dict, run: dict, seed: int, out_dir: Path, on_step: StepCallback | None = None) -> Path:
    """Train one variant (or resume it); the path of its checkpoint."""
    return train(train_config(plan, run, seed), run_folder(out_dir, run, seed), on_step=on_step)


def evaluate_checkpoint(checkpoint: Path, seeds: list[int], frames: int, history: int | None = None,
                        stride: int = 1, start: int = 0, lenient_iou: list[float] | None = None,
                        progress: Progress = quiet, shipped_capacities: bool = False) -> dict:
    """Score a checkpoint on the validation sequences, through the runtime's loops (`Detector`,
    `StackingDetector`) on the PyTorch model, at SCORE_THRESHOLD and without NMS, as the tables ran.

    history None: the loop over whole sequences (stacking: its trained number of frames).
    history h: frame t is scored after exactly h earlier frames: LEF runs t-h..t from an empty state,
    stacking stacks t-h..t, single frame ignores it. Scored frames: start, start + stride, ...
    shipped_capacities: the model at the capacities that ship (`at_shipped_capacities`), not those it
    trained with.
    Returns {"results": metrics.evaluate(...), "lenient": the same at `lenient_iou` (or None),
    "history_tokens": mean per scored frame, "seconds"}.
    """
    model, _ = load_checkpoint(checkpoint)
    if shipped_capacities:
        model = at_shipped_capacities(model)
    cfg = model.cfg
    options = {"score_threshold": SCORE_THRESHOLD, "nms_iou": None}
    if cfg.fusion == "early_to_early" and history is not None and start < history:
        raise ValueError(f"history {history}: the scored frames start at {start}, before {history} "
                         "earlier frames exist")
    sweeps = cfg.stack_frames if history is None else history + 1
    detector = detector_for(TorchBackend(model), sweeps=sweeps, **options)
    gts, preds, tokens = [], [], []
    began = time.monotonic()
    for seed in progress(seeds, f"eval {checkpoint.parent.name} h={history}", len(seeds), "seq"):
        run = None
        if history is None or isinstance(detector, StackingDetector):
            # the whole sequence in one loop; stacking at t >= h holds exactly the h sweeps before t
            run = run_sequence(detector, seed, frames)
        scored = range(frames) if history is None else range(start, frames, stride)
        sequence = None if run is not None else simulate_sequence(seed, frames).frames
        for t in scored:
            if run is not None:
                gts.append(run.ground_truth[t])
                preds.append(run.predictions[t])
                tokens.append(run.diagnostics[t].history_size)
                continue
            detector.reset()
            for earlier in sequence[max(t - history, 0):t]:
                detector.step(earlier.points, earlier.pose, earlier.timestamp)
            frame = sequence[t]
            det = detector.step(frame.points, frame.pose, frame.timestamp)
            preds.append({"boxes": det.boxes, "labels": det.labels, "scores": det.scores})
            tokens.append(det.diagnostics.history_size)
            gts.append(ground_truth_of(frame, cfg.grid))
    lenient = evaluate(gts, preds, iou_thresholds=tuple(lenient_iou)) if lenient_iou else None
    return {"results": evaluate(gts, preds), "lenient": lenient, "history_tokens": float(np.mean(tokens)),
            "seconds": time.monotonic() - began}


def time_variants(plan: dict, frames: int = 20, warmup: int = 3, threads: int = 1, seed: int = 0,
                  progress: Progress = quiet) -> dict:
    """Every run's `Detector.step` (voxelization, the PyTorch model, decoding) on the same validation
    frames, in one pass: frame by frame, each run's loop steps in turn, so that the host's speed, which
    drifts over the hours a plan trains, is the same for all. Each model is the run's architecture with
    the weights its training starts from (the plan's "init", where shapes fit; the rest as initialised),
    at the capacities it is scored at: the time depends on the architecture and on the token counts, not
    on the training (the foreground tokens that make the history come from the same segmentation head).
    Returns {"frames", "warmup", "threads", "seed", "runs": {name: {"p50_ms", "p90_ms", "ratio"}}} with
    ratio = p50 / the first run's p50."""
    torch.set_num_threads(threads)
    init = plan.get("train", {}).get("init")
    shipped = bool(plan["eval"].get("shipped_capacities", False))
    loops = {}
    for run in plan["runs"]:
        cfg = model_config(plan, run)
        model = LEF(cfg).eval()
        if init:
            initialise_from(model, init)
        if shipped:
            model = at_shipped_capacities(model)
        loops[run["name"]] = detector_for(TorchBackend(model), sweeps=cfg.stack_frames,
                                          score_threshold=SCORE_THRESHOLD, nms_iou=None)
    times: dict[str, list[float]] = {name: [] for name in loops}
    sequence = simulate_sequence(seed, warmup + frames).frames
    with torch.no_grad():
        for t, frame in enumerate(progress(sequence, "latency", len(sequence), "frame")):
            for name, loop in loops.items():
                began = time.perf_counter()
                loop.step(frame.points, frame.pose, frame.timestamp)
                if t >= warmup:
                    times[name].append(1e3 * (time.perf_counter() - began))
    p50 = {name: float(np.median(t)) for name, t in times.items()}
    first = next(iter(p50.values()))
    return {"frames": frames, "warmup": warmup, "threads": threads, "seed": seed,
            "runs": {name: {"p50_ms": p50[name], "p90_ms": float(np.percentile(t, 90)),
                            "ratio": p50[name] / first} for name, t in times.items()}}


def _latency(plan: dict, out: Path) -> dict | None:
    """out/latency.json where it timed this plan's runs, else None."""
    path = out / LATENCY_FILE
    if not path.is_file():
        return None
    stored = json.loads(path.read_text())
    same = all(stored.get("plan", {}).get(key) == plan.get(key) for key in ("model", "train", "runs"))
    return stored["latency"] if same else None


def write_latency(plan_path: str | Path, out_dir: str | Path, frames: int = 20, threads: int = 1,
                  progress: Progress = quiet) -> dict:
    """time_variants into out_dir/latency.json, and RESULTS.md again where out_dir has results.json."""
    plan = load_plan(plan_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    latency = time_variants(plan, frames=frames, threads=threads, progress=progress)
    (out / LATENCY_FILE).write_text(json.dumps({"plan": plan, "latency": latency}, indent=2))
    if (out / "results.json").is_file():
        results = json.loads((out / "results.json").read_text())
        (out / "RESULTS.md").write_text(format_tables(results, latency))
    return latency


def _metric(results: dict, column: str, level: str = "LEVEL_2") -> dict[str, float | None]:
    """3D AP and BEV AP of a column: overall (mean over classes), a vehicle size bucket or speed buckets."""
    if column == "overall":
        values = [m[level] for m in results["classes"].values() if m[level]["num_gt"]]
        if not values:
            return {"3d": None, "bev": None}
        return {kind: float(np.mean([v[key] for v in values]))
                for kind, key in (("3d", "ap_3d"), ("bev", "ap_bev"))}
    if column in ("large", "medium", "small"):
        m = results["breakdowns"]["size"]["vehicle"][column][level]
        return {"3d": m["ap_3d"], "bev": m["ap_bev"]}
    raise ValueError(column)


def run_plan(plan_path: str | Path, out_dir: str | Path, progress: Progress = quiet,
             on_step: StepCallback | None = None) -> dict:
    """Train and evaluate every run of the plan; write results.json and RESULTS.md into out_dir."""
    plan = load_plan(plan_path)
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    for run in plan["runs"]:
        for seed in run.get("seeds", [0]):
            if _scored(plan, out, run, seed):  # by an earlier or a parallel call: its folder may be gone
                continue
            with _claimed(run_folder(out, run, seed)) as mine:
                if mine and not _scored(plan, out, run, seed):  # else a parallel call holds it or scored it
                    _train_and_score(plan, run, seed, out, progress, on_step)
    with _results_lock(out):  # the tables of every score stored, not of an older snapshot
        results = _merged(plan, out / "results.json", {})
        (out / "RESULTS.md").write_text(format_tables(results, _latency(plan, out)))
    return results


def _train_and_score(plan: dict, run: dict, seed: int, out: Path, progress: Progress,
                     on_step: StepCallback | None) -> None:
    """Train one run of the plan (or resume it), score it and store its scores into out/results.json."""
    ev = plan["eval"]
    seeds, frames, lengths = ev["seeds"], ev["frames"], ev.get("frame_lengths", [])
    needs_history = {name for t in plan["tables"] for col in t["columns"]
                     if col.removesuffix(LENIENT) == "history" for name in t["runs"]}
    began, steps = time.monotonic(), []

    def counted(step: int, last: int, losses: dict, steps: list = steps) -> None:
        steps.append(step)
        if on_step is not None:
            on_step(step, last, losses)

    lenient, shipped = ev.get("lenient_iou"), bool(ev.get("shipped_capacities", False))
    folder = run_folder(out, run, seed)
    curve_file = folder / "curve.json"  # the part-way scores, kept as they are made
    curve = json.loads(curve_file.read_text()) if curve_file.is_file() else {}
    for at in ev.get("curve_steps", []):  # the learning curve: scored part-way, then trained on
        if str(at) in curve or _trained_steps(folder) > at:
            continue
        ckpt = train(replace(train_config(plan, run, seed), stop_step=at), folder, on_step=counted)
        curve[str(at)] = _summary(evaluate_checkpoint(ckpt, seeds, frames, lenient_iou=lenient,
                                                      progress=progress, shipped_capacities=shipped))
        curve_file.write_text(json.dumps(curve, indent=2))
    ckpt = train_run(plan, run, seed, out, counted)
    trained_s = time.monotonic() - began
    scores = {"train_seconds_this_call": trained_s, "steps_trained_this_call": len(steps),
              "full": _summary(evaluate_checkpoint(ckpt, seeds, frames, lenient_iou=lenient,
                                                   progress=progress, shipped_capacities=shipped)),
              **({"curve": curve} if curve else {})}
    if run["name"] in needs_history:
        start, stride = history_frames(ev)
        scores["by_history"] = {  # keyed by frames seen; scored after n - 1 earlier frames
            str(n): _summary(evaluate_checkpoint(ckpt, seeds, frames, n - 1, stride, start, lenient,
                                                 progress, shipped))
            for n in lengths}
    with _results_lock(out):
        results = _merged(plan, out / "results.json", {(run["name"], str(seed)): scores})
        temporary = out / "results.json.tmp"
        temporary.write_text(json.dumps(results, indent=2))
        os.replace(temporary, out / "results.json")  # never half written


def history_frames(ev: dict) -> tuple[int, int]:
    """The frame-length table's first scored frame and stride: every `stride`-th frame from the first
    that has max(frame_lengths) - 1 earlier frames."""
    return max(ev.get("frame_lengths", []), default=1) - 1, ev.get("stride", 1)


def _scored(plan: dict, out: Path, run: dict, seed: int) -> bool:
    return str(seed) in _stored_runs(plan, out / "results.json").get(run["name"], {})


@contextmanager
def _claimed(folder: Path) -> Iterator[bool]:
    """Whether this process may train the run in `folder`: True while it holds the folder's lock, False
    where another process holds it. The operating system drops the lock when its process ends."""
    folder.mkdir(parents=True, exist_ok=True)
    with open(folder / "claim.lock", "w") as handle:
        try:
            fcntl.flock(handle, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            yield False
            return
        yield True


@contextmanager
def _results_lock(out: Path) -> Iterator[None]:
    """Held while results.json is read and written again, so that parallel calls add to it in turn."""
    with open(out / "results.lock", "w") as handle:
        fcntl.flock(handle, fcntl.LOCK_EX)
        yield


def _merged(plan: dict, path: Path, new: dict[tuple[str, str], dict]) -> dict:
    """The plan's results: the scores stored in `path` (same plan) with `new` ((run, seed): scores) added,
    in the plan's order of runs and seeds."""
    stored = _stored_runs(plan, path)
    runs = {}
    for run in plan["runs"]:
        name = run["name"]
        seeds = {**stored.get(name, {}), **{seed: v for (n, seed), v in new.items() if n == name}}
        runs[name] = {"seeds": {str(s): seeds[str(s)] for s in run.get("seeds", [0]) if str(s) in seeds}}
    return {"plan": plan, "runs": runs}


def _trained_steps(folder: Path) -> int:
    """The step of the run folder's checkpoint (0: none yet)."""
    path = folder / "last.pt"
    return int(load_checkpoint(path)[1]["step"]) if path.is_file() else 0


def _stored_runs(plan: dict, path: Path) -> dict[str, dict]:
    """The scores an earlier call of the same plan stored in `path`, by run name and training seed: those
    of the runs whose definition, and the plan's model, train and eval, are unchanged (else none)."""
    if not path.is_file():
        return {}
    earlier = json.loads(path.read_text())
    if any(plan.get(key) != earlier["plan"].get(key) for key in ("model", "train", "eval")):
        return {}
    defined = {run["name"]: run for run in earlier["plan"]["runs"]}
    return {run["name"]: earlier["runs"].get(run["name"], {}).get("seeds", {}) for run in plan["runs"]
            if defined.get(run["name"]) == run}


def rewrite_tables(plan_path: str | Path, out_dir: str | Path) -> dict:
    """RESULTS.md again from out_dir's results.json, with the plan's (edited) tables and texts.

    Only "tables" and "about" may differ from the plan the results were made with; anything that changes
    what was trained or scored is refused (InputError): run the plan instead."""
    plan = load_plan(plan_path)
    out = Path(out_dir)
    stored = out / "results.json"
    if not stored.is_file():
        raise InputError(str(stored), "the results of a plan run (lef ablate PLAN -o OUT_DIR)",
                         "no such file")
    results = json.loads(stored.read_text())
    for key in ("model", "train", "eval", "runs"):
        if plan.get(key) != results["plan"].get(key):
            raise InputError(str(plan_path), f"the same {key!r} as the plan {stored} was made with "
                             "(only 'tables' and 'about' may change)", json.dumps(plan.get(key))[:200])
    results["plan"] = plan
    stored.write_text(json.dumps(results, indent=2))
    (out / "RESULTS.md").write_text(format_tables(results, _latency(plan, out)))
    return results


def _summary(evaluation: dict) -> dict:
    summary = {**_scores(evaluation["results"]), "history_tokens": evaluation["history_tokens"],
               "eval_seconds": evaluation["seconds"]}
    if evaluation.get("lenient"):
        summary["lenient"] = _scores(evaluation["lenient"])
    return summary


def _scores(r: dict) -> dict:
    columns = {col: {lvl: _metric(r, col, lvl) for lvl in ("LEVEL_1", "LEVEL_2")}
               for col in ("overall", "large", "medium", "small")}
    speed = {bucket: v["LEVEL_2"]["ap_3d"] for bucket, v in r["breakdowns"]["speed"]["vehicle"].items()}
    classes = {name: {lvl: m[lvl]["ap_3d"] for lvl in ("LEVEL_1", "LEVEL_2")}
               for name, m in r["classes"].items()}
    return {"columns": columns, "vehicle_speed_l2_3d": speed, "classes": classes,
            "iou_thresholds": r["config"]["iou_thresholds"]}


def _fmt(values: list[float | None]) -> str:
    """Mean over training seeds (x 100), with the spread where there are several."""
    got = [v for v in values if v is not None]
    if not got:
        return "-"
    if len(got) == 1:
        return f"{100 * got[0]:.1f}"
    return f"{100 * np.mean(got):.1f} ± {100 * np.std(got):.1f}"


def _mean_count(values: list[float | None]) -> str:
    got = [v for v in values if v is not None]
    return f"{np.mean(got):.0f}" if got else "-"


def _cells(column: str, lengths: list[int]) -> list[tuple[str, Callable[[dict], float | None], Callable]]:
    """(header, value in one training seed's scores, formatter over the seeds) per cell of a column."""
    base, lenient = column.removesuffix(LENIENT), column.endswith(LENIENT)
    tag = " lenient" if lenient else ""

    def pick(summary: dict) -> dict:  # the scores at the standard or at the lenient thresholds
        return summary["lenient"] if lenient else summary

    if base in ("overall", "large", "medium", "small"):
        return [(f"{base} L{lvl[-1]} {kind.upper()}{tag}",
                 lambda s, lvl=lvl, kind=kind: pick(s["full"])["columns"][base][lvl][kind], _fmt)
                for lvl in ("LEVEL_1", "LEVEL_2") for kind in ("3d", "bev")]
    if base == "speed":
        return [(f"vehicle L2 3D{tag} {b}", lambda s, b=b: pick(s["full"])["vehicle_speed_l2_3d"][b], _fmt)
                for b in SPEED_BUCKETS]
    if base == "history":  # overall, and the large vehicles the paper's Table VI reports
        def at(h: int, column: str, level: str) -> Callable[[dict], float | None]:
            return lambda s: (pick(s["by_history"][str(h)])["columns"][column][level]["3d"]
                              if "by_history" in s else None)
        return ([(f"L2 3D{tag} at {h} frames", at(h, "overall", "LEVEL_2"), _fmt) for h in lengths]
                + [(f"large L1 3D{tag} at {h} frames", at(h, "large", "LEVEL_1"), _fmt) for h in lengths])
    return [("history tokens / step", lambda s: s["full"]["history_tokens"], _mean_count)]


def format_tables(results: dict, latency: dict | None = None) -> str:
    """Every table of the plan as Markdown: AP x 100, mean ± std over training seeds; the latency column
    from time_variants' output ("-" without it)."""
    plan, runs = results["plan"], results["runs"]
    lengths = plan["eval"].get("frame_lengths", [])
    lines = ["# Ablations on the synthetic benchmark", "",
             f"Evaluation: seeds {plan['eval']['seeds']}, {plan['eval']['frames']} frames each; AP x 100 "
             "(mean ± std over training seeds where there are several). Plan: see results.json.", ""]
    if "lenient_iou" in plan["eval"]:
        lines += ["Columns marked lenient are scored at IoU thresholds (vehicle, pedestrian, cyclist) "
                  f"{tuple(plan['eval']['lenient_iou'])} instead of Waymo's (0.7, 0.5, 0.5).", ""]
    for table in plan["tables"]:
        lines += [f"## {table['title']}", "", f"Paper: {table.get('paper', '-')}", ""]
        standard = [col for col in table["columns"] if not col.endswith(LENIENT)]
        lenient = [col for col in table["columns"] if col.endswith(LENIENT)]
        for columns in (standard, lenient):  # a second table for the lenient columns keeps rows short
            if columns:
                lines += _table(columns, table["runs"], runs, lengths, latency) + [""]
    if plan["eval"].get("curve_steps"):
        lines += _curve_table(plan, runs) + [""]
    if latency and any("latency" in t["columns"] for t in plan["tables"]):
        lines += [f"Latency: `Detector.step` p50 on validation seed {latency['seed']}, {latency['frames']} "
                  f"frames after {latency['warmup']}, {latency['threads']} thread(s), PyTorch; every run "
                  "timed in one pass, taking turns frame by frame (`lef ablate --latency`); × the first "
                  "run's.", ""]
    return "\n".join(lines)


def _curve_table(plan: dict, runs: dict) -> list[str]:
    """Every run's LEVEL_1 3D AP at each step of eval "curve_steps" and at the end of its training: whether
    the orderings of the tables hold while the runs train."""
    steps = [str(at) for at in plan["eval"]["curve_steps"]]
    end = str(plan.get("train", {}).get("steps", "the end"))
    picks = [("overall", lambda scores: scores["columns"]["overall"]["LEVEL_1"]["3d"]),
             ("vehicle", lambda scores: scores["classes"].get("vehicle", {}).get("LEVEL_1")),
             ("large", lambda scores: scores["columns"]["large"]["LEVEL_1"]["3d"])]
    header = ["run"] + [f"{name} L1 3D at step {at}" for name, _ in picks for at in steps + [end]]
    lines = ["## Learning curve", "", "Every run scored part-way (eval \"curve_steps\") and at the end, so "
             "that each table shows whether its ordering holds while the runs train.", "",
             "| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for run in plan["runs"]:
        per_seed = list(runs.get(run["name"], {}).get("seeds", {}).values())
        row = [run["name"]]
        for _, value in picks:
            row += [_fmt([value(s["curve"][at]) if at in s.get("curve", {}) else None for s in per_seed])
                    for at in steps]
            row.append(_fmt([value(s["full"]) for s in per_seed]))
        lines.append("| " + " | ".join(row) + " |")
    return lines


def _table(columns: list[str], names: list[str], runs: dict, lengths: list[int],
           latency: dict | None = None) -> list[str]:
    cells = [cell for col in columns if col != "latency" for cell in _cells(col, lengths)]
    header = ["run"] + [head for head, _, _ in cells] + (["latency ms (×)"] if "latency" in columns else [])
    lines = ["| " + " | ".join(header) + " |", "|" + "---|" * len(header)]
    for name in names:
        per_seed = list(runs.get(name, {}).get("seeds", {}).values())
        row = [name] + [fmt([value(s) for s in per_seed]) for _, value, fmt in cells]
        if "latency" in columns:
            timed = (latency or {}).get("runs", {}).get(name)
            row.append(f"{timed['p50_ms']:.0f} ({timed['ratio']:.2f})" if timed else "-")
        lines.append("| " + " | ".join(row) + " |")
    return lines
