"""The `lef` command. Each subcommand parses its arguments here and calls one function elsewhere.

One dialect: `-o/--output` is what a command writes (a file or a folder, as its help says), `--model` is
a LEF .onnx file (default: the bundled one) and `--checkpoint` a PyTorch checkpoint. Exit codes: 0 done,
1 the run failed (a `LefError` or an unwritable output, one line on stderr), 2 the command line is wrong
(argparse's usage error), 3 `lef detect` finished but the recording was incomplete or damaged."""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from collections.abc import Callable
from pathlib import Path

from lef_model import options
from lef_runtime.errors import InputError, LefError
from lef_runtime.postprocess import NMS_IOU
from lef_sim.progress import bars, to_stderr
from lef_sim.sim_config import SENSOR_PRESETS, WORLDS

from .config_options import add_config_options, argparse_type, given

FAILED, INCOMPLETE = 1, 3  # exit codes (0: done; 2: a usage error, which argparse reports and exits with)


def _number(kind: type, low: float | None = None, high: float | None = None, *, low_open: bool = False):
    """An argparse type: a `kind` number in [low, high] ((low, high] with low_open), named in the error."""
    return argparse_type(options.number(kind, low, high, low_open=low_open))


COUNT = _number(int, 1)  # frames, steps, threads: at least one
SEED = _number(int, 0, 2**32 - 1)
FRACTION = _number(float, 0.0, 1.0)  # a score threshold
IOU = _number(float, 0.0, 1.0, low_open=True)


def _output_file(text: str) -> str:
    """An argparse type: a file path whose folder exists, so a run does not end in a traceback at the end."""
    path = Path(text)
    if path.is_dir():
        raise argparse.ArgumentTypeError(f"{text} is a folder; expected a file path")
    if not path.parent.is_dir():
        raise argparse.ArgumentTypeError(f"the folder {path.parent} does not exist")
    return text


def _train_extra(what: str) -> None:
    """Refuse clearly, before importing anything, where the training extra is not installed."""
    try:
        found = importlib.util.find_spec("torch") is not None
    except ValueError:  # torch blocked in sys.modules
        found = False
    if not found or importlib.util.find_spec("lef_model") is None:
        raise LefError(f"`lef {what}` needs the training extra: pip install 'lef-deploy[train]'")


def _add_output(p: argparse.ArgumentParser, help: str, *, folder: bool = False, required: bool = False,
                default: str | None = None) -> None:
    p.add_argument("-o", "--output", required=required, default=default,
                   type=str if folder else _output_file, help=help)


def _add_train(p: argparse.ArgumentParser) -> None:
    from lef_model.config import ModelConfig
    from lef_model.train_config import TrainConfig

    _add_output(p, "the run folder: last.pt, log.jsonl, train_config.json (resumes if present)", folder=True,
                required=True)
    p.add_argument("--no-resume", action="store_true", help="refuse to continue an existing run folder")
    add_config_options(p.add_argument_group("the model (ModelConfig)"), ModelConfig)
    add_config_options(p.add_argument_group("the training (TrainConfig)"), TrainConfig)


def _add_world(p: argparse.ArgumentParser, what: str, default: str = "validation") -> None:
    p.add_argument("--world", default=default, type=_world, metavar="|".join(sorted(WORLDS)),
                   help=f"{what} (default {default}): validation, the world every figure of the project is "
                   "measured in, or clutter, which adds poles, sign posts, bollards, hydrants, bins, trees, "
                   "hedges, bushes, fences, parked bicycles and motorcycles, café terraces and the ego's own "
                   "returns: hard negatives")


def _counts(n: int, low: int = 1) -> Callable[[str], tuple[int, ...]]:
    """A parser of n comma-separated integers >= low."""
    return argparse_type(options.counts(n, low))


def _zone(n: int) -> Callable[[str], tuple[float, ...]]:
    """A parser of n comma-separated numbers in lo, hi pairs, or 'none' (no zone: ())."""
    def parse(text: str) -> tuple[float, ...]:
        from lef_runtime.contract import zone_problem

        if text.strip().lower() == "none":
            return ()
        try:
            zone = tuple(float(part) for part in text.split(","))
        except ValueError:
            zone = (float("nan"),)
        problem = zone_problem(zone, n)
        if problem:
            raise argparse.ArgumentTypeError(f"expected {problem}, got {text!r}")
        return zone

    return parse


_world = argparse_type(options.choice(sorted(WORLDS)))  # a named world of sim_config.WORLDS


def _run_train(args: argparse.Namespace) -> int:
    _train_extra("train")
    from lef_model.config import ModelConfig, variant_config
    from lef_model.train import TrainConfig, train

    shape = given(args, ModelConfig)
    fusion = shape.pop("fusion", "late_to_early")
    if shape.get("head_stride") == 2:
        shape.setdefault("diffusion_kernel", 0)  # the stride-2 head has no diffusion
    try:
        cfg = TrainConfig(model=variant_config(fusion, **shape), **given(args, TrainConfig))
    except ValueError as error:  # options that do not fit together (InputError is one)
        raise LefError(f"the options do not make a model and a training: {error}") from error
    path = train(cfg, args.output, resume=not args.no_resume, on_step=_train_bar())
    print(f"checkpoint: {path}")
    return 0


def _train_bar():
    """An `on_step` callback drawing the training progress bar with the losses on stderr."""
    from tqdm import tqdm

    bar = None

    def on_step(step: int, last_step: int, losses: dict[str, float]) -> None:
        nonlocal bar
        if bar is None:
            bar = tqdm(total=last_step, initial=step - 1, desc="train", unit="step")
        bar.update(1)
        shown = ("loss", "seg", "center", "box", "corner")
        bar.set_postfix({k: f"{losses[k]:.3f}" for k in shown if k in losses})
        if step == last_step:
            bar.close()
    return on_step


def _add_export(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", required=True, help="a checkpoint written by `lef train` (last.pt) or a "
                   "shipped weights file")
    _add_output(p, "the .onnx file to write", required=True)
    p.add_argument("--parity-frames", type=COUNT, default=3,
                   help="real-size simulated frames onnxruntime must reproduce before the file is written")


def _run_export(args: argparse.Namespace) -> int:
    _train_extra("export")
    from lef_export import export_model
    from lef_model.checkpoint import load_checkpoint

    model, ckpt = load_checkpoint(args.checkpoint)
    training = {"checkpoint_step": ckpt.get("step"), "train_config": ckpt.get("train_config"),
                **ckpt.get("summary", {})}
    parity = export_model(model, args.output, training=training, parity_count=args.parity_frames)
    print(f"wrote {args.output}; parity over {parity.frames} frames (max |onnxruntime - torch|):")
    for name, diff in parity.max_abs.items():
        print(f"  {name:24s} {diff:.3g}")
    return 0


def _add_ship(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", required=True, help="a training checkpoint (last.pt)")
    _add_output(p, "the weights file to write: the checkpoint without its optimiser state", required=True)
    p.add_argument("--alphas", type=_alphas, default=None,
                   help="the IoU-aware score's alpha per class, e.g. 0,0,0 (chosen with lef diagnose "
                   "--alphas; default: lef_model.config.SHIP_DEFAULTS's, what ships)")
    p.add_argument("--refine", action=argparse.BooleanOptionalAction, default=None,
                   help="refit the vehicle boxes' heading and centre to their points inside the graph "
                   "(no weights, so it turns on for any model; default: the checkpoint's, off for models "
                   "from before it)")
    p.add_argument("--diffusion-seeds", type=COUNT, default=None,
                   help="foreground tokens the voxel diffusion grows from (default: the checkpoint's)")
    p.add_argument("--diffusion-capacity", type=COUNT, default=None,
                   help="new cells the voxel diffusion may add a frame (default: "
                   "lef_model.config.SHIP_DEFAULTS's, what ships; fewer is faster and may cut cells: "
                   "docs/performance.md)")
    p.add_argument("--max-pillars", type=COUNT, default=None,
                   help="the pillar capacity P, an input shape of the graph (default: "
                   "lef_model.config.SHIP_DEFAULTS's, what ships)")
    p.add_argument("--coarse-capacity", type=_counts(3), default=None, metavar="N,N,N",
                   help="the backbone's token capacity at strides 2, 4 and 8 (default: "
                   "lef_model.config.SHIP_DEFAULTS's, what ships)")


def _run_ship(args: argparse.Namespace) -> int:
    _train_extra("ship")
    from lef_model.checkpoint import ship

    ship(args.checkpoint, args.output, args.alphas, args.refine, args.diffusion_seeds,
         args.diffusion_capacity, args.max_pillars, args.coarse_capacity)
    print(f"wrote {args.output}")
    return 0


def _add_annotate(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", required=True, help="the LEF .onnx file to annotate (rewritten in place)")
    p.add_argument("--eval", required=True, dest="eval_json", help="a JSON file written by `lef eval -o`")
    p.add_argument("--name", default=None, help="store under metrics_NAME instead of metrics")


def _run_annotate(args: argparse.Namespace) -> int:
    _train_extra("annotate")
    from lef_export.annotate import annotate_with_eval

    key = annotate_with_eval(args.model, args.eval_json, args.name)
    print(f"wrote lef.training[{key}] into {args.model}")
    return 0


def _add_card(p: argparse.ArgumentParser) -> None:
    p.add_argument("--results", default="results",
                   help="the folder of the files the card is made from (default results/; the card names "
                   "each file and the command that writes it)")
    _add_output(p, "also write the card to this file (results/model_card.md is the shipped one)")


def _run_card(args: argparse.Namespace) -> int:
    from .model_card import model_card

    text = model_card(args.results)
    if args.output:
        Path(args.output).write_text(text)
    print(text)
    return 0


def _add_ablate(p: argparse.ArgumentParser) -> None:
    p.add_argument("plan", help="the ablation plan (JSON), e.g. experiments/ablations_rt.json")
    _add_output(p, "the folder for the run checkpoints, results.json and RESULTS.md (resumes)", folder=True,
                required=True)
    p.add_argument("--tables-only", action="store_true",
                   help="only rewrite RESULTS.md from out_dir/results.json with the plan's edited tables")
    p.add_argument("--latency", action="store_true",
                   help="only time every run's step, in one pass on the same validation frames (the runs "
                   "taking turns; each its architecture with the plan's init weights), into "
                   "out_dir/latency.json: the tables' latency column")
    p.add_argument("--latency-frames", type=COUNT, default=20,
                   help="frames timed for --latency, after 3 untimed ones (default 20)")
    p.add_argument("--threads", type=COUNT, default=1, help="PyTorch threads for --latency (default 1)")


def _run_ablate(args: argparse.Namespace) -> int:
    _train_extra("ablate")
    from lef_tools.ablation import LATENCY_FILE, rewrite_tables, run_plan, write_latency

    if args.latency:
        write_latency(args.plan, args.output, frames=args.latency_frames, threads=args.threads, progress=bars)
        print(f"wrote {Path(args.output) / LATENCY_FILE}")
        return 0
    if args.tables_only:
        rewrite_tables(args.plan, args.output)
    else:
        run_plan(args.plan, args.output, progress=bars, on_step=_train_bar())
    print(f"wrote {Path(args.output) / 'RESULTS.md'} and results.json")
    return 0


def _add_simulate(p: argparse.ArgumentParser) -> None:
    _add_output(p, "the .mcap file to write", required=True)
    p.add_argument("--seed", type=SEED, default=0, help="simulated sequence (default 0; < 1000000 are "
                   "validation sequences)")
    p.add_argument("--frames", type=COUNT, default=50, help="frames to simulate (default 50)")
    p.add_argument("--sensor", default=None, choices=sorted(SENSOR_PRESETS),
                   help="a real sensor's beams, azimuth steps and mounting height (default: the simulator's "
                   "64-beam sensor)")
    _add_world(p, "the world simulated")


def _run_simulate(args: argparse.Namespace) -> int:
    from lef_runtime.io.mcap_out import write_sequence_mcap
    from lef_sim.sim import Sequence, SimConfig, iter_sequence
    from lef_sim.sim_config import sensor_preset

    clutter = WORLDS[args.world]
    config = sensor_preset(args.sensor, clutter=clutter) if args.sensor else SimConfig(clutter=clutter)
    frames = list(bars(iter_sequence(args.seed, args.frames, config), "simulate", args.frames, "frame"))
    counts = write_sequence_mcap(Sequence(seed=args.seed, config=config, frames=frames), args.output)
    print(f"wrote {args.output}: {counts}")
    return 0


def _add_model(p: argparse.ArgumentParser, json_help: str = "print the result as one JSON document") -> None:
    p.add_argument("--model", default=None,
                   help="a LEF .onnx file (default: the bundled model, lef_runtime/models/lef.onnx)")
    p.add_argument("--threads", type=COUNT, default=2, help="onnxruntime intra-op threads (default 2)")
    p.add_argument("--json", action="store_true", help=json_help + " on stdout (progress stays on stderr)")


def _print_json(value: object) -> None:
    from lef_runtime.io.jsonl import to_jsonable

    print(json.dumps(to_jsonable(value), indent=2, allow_nan=False))


def _show(args: argparse.Namespace, value: object, as_text: Callable[[object], str]) -> None:
    """The result as one JSON document with --json, else as text."""
    if args.json:
        _print_json(value)
    else:
        print(as_text(value))


def _add_demo(p: argparse.ArgumentParser) -> None:
    _add_output(p, "the folder to write into (default ./lef-demo)", folder=True, default="lef-demo")
    p.add_argument("--seed", type=SEED, default=7, help="simulated validation sequence (default 7)")
    p.add_argument("--frames", type=COUNT, default=40, help="frames to simulate (default 40)")
    _add_model(p, "print the summary")


def _run_demo(args: argparse.Namespace) -> int:
    from .demo import format_summary, run_demo

    summary = run_demo(args.output, seed=args.seed, frames=args.frames, model=args.model,
                       threads=args.threads, progress=bars)
    _show(args, summary, format_summary)
    return 0


def _add_detect(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", help="an MCAP file (ROS2, ROS1, Foxglove), or a file or folder of KITTI .bin, "
                   "nuScenes .pcd.bin or .pcd point clouds")
    _add_output(p, "the .mcap file to write (SceneUpdate boxes, points, poses in the vehicle frame)",
                required=True)
    p.add_argument("--jsonl", default=None, help="also write one JSON Lines record per input frame")
    p.add_argument("--png-dir", default=None, help="also draw a BEV picture of every frame into this folder")
    p.add_argument("--points-topic", default=None, help="MCAP point cloud topic (default: found by schema)")
    p.add_argument("--pose-topic", default=None, help="MCAP tf or odometry topic (default: found by schema)")
    p.add_argument("--extrinsic", default=None,
                   help='sensor-to-vehicle: "x,y,z,roll,pitch,yaw" (metres, radians) or a path to a 4x4 '
                   "text or .npy file (default: the recording's /tf_static, else --sensor-height)")
    p.add_argument("--sensor-height", type=_number(float, -10.0, 10.0), default=None,
                   help="sensor height above the vehicle origin in metres, where no extrinsic is known")
    p.add_argument("--pose-file", default=None, help="KITTI pose file for point cloud files and folders")
    p.add_argument("--score-threshold", type=FRACTION, default=None,
                   help="detection score threshold (default: the model's)")
    _add_nms(p)
    p.add_argument("--spin", action="store_true", help="let onnxruntime's idle threads spin-wait instead of "
                   "sleeping: faster on a CPU with nothing else to do, slower when other work shares it")
    p.add_argument("--ego-box-zone", type=_zone(4), default=None, metavar="X0,X1,Y0,Y1",
                   help="drop the boxes centred in this rectangle (m, vehicle frame; default: the model's "
                   "ego zone, `lef inspect`; 'none' keeps every box)")
    p.add_argument("--ego-point-crop", type=_zone(6), default=None, metavar="X0,X1,Y0,Y1,Z0,Z1",
                   help="drop the points inside this box before detection (default: the model's; 'none' "
                   "keeps every point)")
    _add_model(p, "print the summary")


def _run_detect(args: argparse.Namespace) -> int:
    from .detect import format_summary, run_detect

    summary = run_detect(args.input, args.output, jsonl=args.jsonl, png_dir=args.png_dir,
                         points_topic=args.points_topic, pose_topic=args.pose_topic, extrinsic=args.extrinsic,
                         sensor_height=args.sensor_height, pose_file=args.pose_file,
                         score_threshold=args.score_threshold, nms_iou=_nms_iou(args), model=args.model,
                         threads=args.threads, spin=args.spin, ego_box_zone=args.ego_box_zone,
                         ego_point_crop=args.ego_point_crop, progress=bars)
    _show(args, summary, format_summary)
    if not summary["complete"]:
        print(f"lef detect: incomplete: {'; '.join(summary['problems'])}", file=sys.stderr)
        return INCOMPLETE
    return 0


def _add_inspect(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", default=None,
                   help="a LEF .onnx file (default: the bundled model, lef_runtime/models/lef.onnx)")
    p.add_argument("--json", action="store_true", help="print the contract and metadata as one JSON document")


def _run_inspect(args: argparse.Namespace) -> int:
    from lef_runtime.detector import BUNDLED_MODEL

    from .inspect_model import format_inspection, inspect_model

    info = inspect_model(args.model or BUNDLED_MODEL)
    _show(args, info, format_inspection)
    return 0


def _add_nms(p: argparse.ArgumentParser) -> None:
    nms = p.add_mutually_exclusive_group()
    nms.add_argument("--nms-iou", type=IOU, default=NMS_IOU,
                     help=f"per-class rotated-BEV NMS at this IoU (default: the runtime's, {NMS_IOU})")
    nms.add_argument("--no-nms", action="store_true", help="no NMS: every peak the graph keeps")


def _nms_iou(args: argparse.Namespace) -> float | None:
    """The NMS IoU that --nms-iou / --no-nms ask for (None: no NMS)."""
    return None if args.no_nms else args.nms_iou


def _add_eval(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", default="0-4",
                   help="validation seeds: a range or list such as 0-4 or 0,3,7-8 (default 0-4; < 1000000)")
    p.add_argument("--frames", type=COUNT, default=50, help="frames per sequence (default 50)")
    p.add_argument("--score-threshold", type=FRACTION, default=None,
                   help="detection score threshold (default: the model's)")
    _add_nms(p)
    _add_output(p, "also write the JSON results to this file")
    p.add_argument("--checkpoint", default=None,
                   help="evaluate a training checkpoint (last.pt) in PyTorch instead of a model file "
                   "(train extra)")
    _add_world(p, "the world the validation sequences are drawn in")
    _add_model(p, "print the full results and settings")


def _run_eval(args: argparse.Namespace) -> int:
    from lef_sim.evaluation import evaluate_model, parse_seeds, write_json
    from lef_sim.metrics import format_table

    model = args.model
    if args.checkpoint is not None:
        _train_extra("eval --checkpoint")
        from lef_model.backend import checkpoint_backend

        model = checkpoint_backend(args.checkpoint, args.threads)
    report = evaluate_model(model, parse_seeds(args.seeds), args.frames, args.threads,
                            score_threshold=args.score_threshold, nms_iou=_nms_iou(args), world=args.world,
                            progress=bars)
    if args.output:
        write_json(args.output, report)
    if args.json:
        _print_json(report)
    else:
        settings = report["settings"]
        print(f"lef eval: model {settings['model']}, seeds {args.seeds} of the {args.world} world, "
              f"{settings['frames']} frames each (ground truth inside the model's grid)")
        print(format_table(report["results"]))
        if args.output:
            print(f"wrote {args.output}")
    return 0


def _add_eval_real(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True,
                   help="the folder of labelled real frames: kitti_object/, nuscenes_keyframe/, "
                   "argoverse2_*/ (as ../shared/data/real)")
    p.add_argument("--png-dir", default=None,
                   help="also draw each frame's BEV picture with ground truth and detections here")
    _add_output(p, "also write the JSON results to this file")
    _add_model(p, "print the full results")


def _run_eval_real(args: argparse.Namespace) -> int:
    from lef_sim.evaluation import write_json

    from .real_eval import evaluate_real, format_real

    report = evaluate_real(args.data, args.model, args.threads, png_dir=args.png_dir, progress=bars)
    if args.output:
        write_json(args.output, report)
    _show(args, report, format_real)
    return 0


def _add_sim_vs_real(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True,
                   help="the folder of labelled real frames (as ../shared/data/real)")
    p.add_argument("--real", default="argoverse2", choices=["argoverse2", "kitti"],
                   help="the real sweep: the Argoverse 2 one (default) or KITTI object frame 000003")
    p.add_argument("--seed", type=SEED, default=7, help="the simulated validation sequence (default 7)")
    _add_output(p, "the folder for sim_vs_real_<real>.png and .json", folder=True, required=True)


def _run_sim_vs_real(args: argparse.Namespace) -> int:
    from lef_sim.evaluation import write_json

    from .sim_vs_real import compare

    report = compare(args.data, args.output, args.real, args.seed)
    write_json(Path(args.output) / f"sim_vs_real_{args.real}.json", report)
    _print_json(report)
    return 0


def _add_clutter_vs_real(p: argparse.ArgumentParser) -> None:
    p.add_argument("--data", required=True,
                   help="the folder of labelled real frames (as ../shared/data/real)")
    p.add_argument("--model", default=None,
                   help="the .onnx whose phantoms are drawn (default: the bundled model)")
    _add_output(p, "the folder for clutter_vs_real.png and .json", folder=True, required=True)


def _run_clutter_vs_real(args: argparse.Namespace) -> int:
    from lef_sim.evaluation import write_json

    from .clutter_vs_real import clutter_vs_real

    report = clutter_vs_real(args.data, args.output, args.model)
    write_json(Path(args.output) / "clutter_vs_real.json", report)
    print(f"wrote {report['picture']}: {len(report['simulated'])} simulated things, "
          f"{len(report['real_phantoms'])} real phantom boxes")
    return 0


def _add_thresholds(p: argparse.ArgumentParser) -> None:
    p.add_argument("--model", default=None, help="the .onnx file (default: the bundled model)")
    p.add_argument("--seeds", default="0-3", help="validation seeds (default 0-3)")
    p.add_argument("--frames", type=COUNT, default=20, help="frames per sequence (default 20)")
    _add_world(p, "the world the seeds are drawn in", default="clutter")
    p.add_argument("--threads", type=COUNT, default=2, help="onnxruntime intra-op threads (default 2)")
    p.add_argument("--write", action="store_true",
                   help="write the chosen thresholds into the model file's metadata (needs the onnx package)")
    _add_output(p, "also write the JSON results (with the precision-recall curves) to this file")


def _run_thresholds(args: argparse.Namespace) -> int:
    from lef_sim.evaluation import parse_seeds, write_json

    from .thresholds import choose_thresholds

    report = choose_thresholds(args.model, parse_seeds(args.seeds), args.frames, args.world, args.threads,
                               progress=bars)
    for name, t in report["thresholds"].items():
        at = report["at_threshold"][name]
        print(f"{name:<12} threshold {t:.2f}: precision {at['precision']:.3f}, recall {at['recall']:.3f} "
              f"({report['curves'][name]['objects']} objects)")
    if args.output:
        write_json(args.output, report)
    if args.write:
        from lef_export.annotate import set_class_thresholds

        if args.model is None:
            raise InputError("--model", "a model file to write into (not the bundled one)", "none given")
        set_class_thresholds(args.model, report["thresholds"], report["settings"])
        print(f"wrote the thresholds into {args.model}")
    return 0


def _add_diagnose(p: argparse.ArgumentParser) -> None:
    p.add_argument("--checkpoint", default=None,
                   help="the checkpoint to diagnose (default: the shipped lef_model/weights/lef.pt)")
    p.add_argument("--seeds", default="0-3", help="validation seeds (default 0-3)")
    p.add_argument("--frames", type=COUNT, default=20, help="frames per sequence (default 20)")
    p.add_argument("--threads", type=COUNT, default=2, help="torch threads (default 2)")
    p.add_argument("--alphas", type=_alphas, default=(),
                   help="also sweep the IoU-aware score's alpha over these values, e.g. 0,0.25,0.5,0.75,1, "
                   "without and with NMS (choose the shipped alpha on seeds apart from the model card's)")
    p.add_argument("--turns", type=_degrees, default=(),
                   help="run the turn test instead, at these yaws in degrees, e.g. 0,20,45: each frame "
                   "turned about the sensor, does the network turn its vehicle boxes with it?")
    _add_output(p, "also write the JSON report to this file")


def _degrees(text: str) -> tuple[float, ...]:
    """An argparse type: comma-separated yaws in [-180, 180] degrees."""
    parse = _number(float, -180.0, 180.0)
    return tuple(parse(v) for v in text.split(",") if v.strip())


def _alphas(text: str) -> tuple[float, ...]:
    """An argparse type: comma-separated alphas in [0, 1] ("" = none)."""
    parse = _number(float, 0.0, 1.0)
    return tuple(parse(v) for v in text.split(",")) if text.strip() else ()


def _run_diagnose(args: argparse.Namespace) -> int:
    _train_extra("diagnose")
    from lef_model.checkpoint import SHIPPED, load_checkpoint
    from lef_sim.evaluation import parse_seeds, write_json

    from lef_tools.diagnose import diagnose, format_report

    path = args.checkpoint or str(SHIPPED)
    if args.turns:
        import torch

        from lef_tools.turn_test import format_turns, turn_test

        torch.set_num_threads(args.threads)
        rows = turn_test(load_checkpoint(path)[0], parse_seeds(args.seeds), args.frames, args.turns, bars)
        if args.output:
            write_json(args.output, {"checkpoint": path, "seeds": args.seeds, "frames": args.frames,
                                     "turns": rows})
        print(format_turns(rows))
        return 0
    report = diagnose(load_checkpoint(path)[0], parse_seeds(args.seeds), args.frames, args.threads,
                      progress=bars, alphas=args.alphas)
    report["settings"]["checkpoint"] = path
    if args.output:
        write_json(args.output, report)
    print(format_report(report))
    return 0


def _add_bench(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=COUNT, default=30, help="timed frames (default 30)")
    p.add_argument("--warmup", type=_number(int, 0), default=5, help="untimed frames before them (default 5)")
    p.add_argument("--real", default=None, help="also time a real recording (anything `lef detect` reads), "
                   "reading and decoding included")
    p.add_argument("--stacking", action="store_true",
                   help="compare with early-to-early point stacking at 3, 6 and 9 frames of history (torch)")
    p.add_argument("--variants", action="store_true", help="time fp16 and int8 variants of the graph")
    p.add_argument("--variants-ap", action="store_true",
                   help="also evaluate each variant's 3D AP as the model card does: validation seeds "
                        "0-3, 40 frames, boxes above 0.05 (implies --variants)")
    p.add_argument("--variants-dir", default=None,
                   help="where the variants are written (default: a new temporary folder, kept)")
    p.add_argument("--torch", action="store_true", help="compare with PyTorch eager on the same weights")
    p.add_argument("--profile", action="store_true",
                   help="where the graph's time goes: onnxruntime's profile of the last timed frame, by part "
                        "of the model and by operator (needs the onnx package for the parts)")
    p.add_argument("--checkpoint", default=None,
                   help="the checkpoint of the model's weights (default: lef_model/weights/lef.pt)")
    p.add_argument("--plot", default=None,
                   help="draw latency against history length, LEF and point stacking, into this PNG "
                   "(implies --stacking)")
    p.add_argument("--against", default=None,
                   help="another .onnx graph (a previous release, say), timed against the model on the same "
                        "inputs, alternating frame by frame; with --real, on that recording too")
    p.add_argument("--rounds", type=COUNT, default=3, help="rounds of the --against comparison (default 3)")
    _add_model(p, "print every figure")


def _run_bench(args: argparse.Namespace) -> int:
    from .bench import BUNDLED_CHECKPOINT, format_bench, plot_history, run_bench

    report = run_bench(args.model, threads=args.threads, frames=args.frames, warmup=args.warmup,
                       real=args.real, stacking=args.stacking or bool(args.plot), variants=args.variants,
                       variants_ap=args.variants_ap,
                       variants_dir=args.variants_dir, torch=args.torch, profile=args.profile,
                       checkpoint=args.checkpoint or BUNDLED_CHECKPOINT, against=args.against,
                       rounds=args.rounds, say=to_stderr("lef bench"))
    if args.plot:
        report["plot"] = str(plot_history(report, args.plot))
    if args.json:
        _print_json(report)
    else:
        print(format_bench(report))
        if args.plot:
            print(f"wrote {args.plot}")
    return 0


Adder = Callable[[argparse.ArgumentParser], None]
Runner = Callable[[argparse.Namespace], int]
COMMANDS: dict[str, tuple[str, Adder, Runner]] = {
    "train": ("train a model on the simulator (needs the train extra)", _add_train, _run_train),
    "export": ("export a checkpoint to parity-checked ONNX (train extra)", _add_export, _run_export),
    "ship": ("the weights that ship from a training checkpoint, with the chosen IoU alpha (train extra)",
             _add_ship, _run_ship),
    "annotate": ("write a `lef eval` summary into a model file's metadata (train extra)", _add_annotate,
                 _run_annotate),
    "card": ("the model card, made from the evaluations, the benchmark and the guard's record", _add_card,
             _run_card),
    "ablate": ("train and evaluate the paper's ablation variants from a plan (train extra)", _add_ablate,
               _run_ablate),
    "simulate": ("write a simulated sequence as an MCAP recording", _add_simulate, _run_simulate),
    "demo": ("run the model over a simulated sequence: summary, AP, MCAP, JSON Lines, BEV picture",
             _add_demo, _run_demo),
    "detect": ("detect objects in a recording (MCAP, KITTI/nuScenes/PCD files); write MCAP, JSON Lines, PNG",
               _add_detect, _run_detect),
    "inspect": ("show a model file's contract and metadata", _add_inspect, _run_inspect),
    "eval": ("Waymo-style AP/APH of a model on simulated validation sequences", _add_eval, _run_eval),
    "eval-real": ("AP on labelled real frames (KITTI object, nuScenes, Argoverse 2), strict and lenient IoU",
                  _add_eval_real, _run_eval_real),
    "sim-vs-real": ("a real labelled sweep beside a simulated one: pictures and figures of the gap",
                    _add_sim_vs_real, _run_sim_vs_real),
    "clutter-vs-real": ("the simulator's street clutter beside the phantom boxes on real frames: one picture",
                        _add_clutter_vs_real, _run_clutter_vs_real),
    "thresholds": ("per-class default score thresholds chosen on validation seeds (best F1), optionally "
                   "written into the model", _add_thresholds, _run_thresholds),
    "diagnose": ("which stage loses the objects: swap test, centre cells, centre error (train extra)",
                 _add_diagnose, _run_diagnose),
    "bench": ("latency, memory and arithmetic on this machine; against point stacking, PyTorch, fp16/int8",
              _add_bench, _run_bench),
}


def build_parser() -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog="lef", description="LEF temporal LiDAR 3D detector")
    sub = parser.add_subparsers(dest="command", required=True)
    for name, (help_text, add, _) in COMMANDS.items():
        add(sub.add_parser(name, help=help_text, description=help_text))
    return parser


def main(argv: list[str] | None = None) -> int:
    args = build_parser().parse_args(argv)
    run = COMMANDS[args.command][2]
    try:
        return run(args)
    except LefError as exc:
        print(f"lef {args.command}: error: {exc}", file=sys.stderr)
        return FAILED
    except OSError as exc:  # an output that cannot be written, a folder in the way: one line, no traceback
        where = f"{exc.filename}: " if exc.filename else ""
        print(f"lef {args.command}: error: {where}{exc.strerror or exc}", file=sys.stderr)
        return FAILED


if __name__ == "__main__":
    sys.exit(main())
