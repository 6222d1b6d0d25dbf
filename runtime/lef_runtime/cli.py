"""The `lef` command. Each subcommand parses its arguments here and calls one function elsewhere."""

from __future__ import annotations

import argparse
import importlib.util
import json
import sys
from collections.abc import Callable
from pathlib import Path

from .errors import LefError


def _train_extra(what: str) -> None:
    """Refuse clearly, before importing anything, where the training extra is not installed."""
    try:
        found = importlib.util.find_spec("torch") is not None
    except ValueError:  # torch blocked in sys.modules
        found = False
    if not found or importlib.util.find_spec("lef_model") is None:
        raise LefError(f"`lef {what}` needs the training extra: pip install 'lef-deploy[train]'")


def _add_train(p: argparse.ArgumentParser) -> None:
    p.add_argument("out_dir", help="run folder: last.pt, log.jsonl, train_config.json (resumes if present)")
    p.add_argument("--fusion", default="late_to_early",
                   choices=["late_to_early", "none", "early_to_early", "late_to_late"])
    p.add_argument("--attention", default="self", choices=["self", "cross", "mix"])
    p.add_argument("--steps", type=int, default=None, help="optimiser steps (default: TrainConfig.steps)")
    p.add_argument("--time-budget-min", type=float, default=0.0,
                   help="stop with a checkpoint after this many minutes (0: run all steps)")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--threads", type=int, default=2, help="torch threads per process")
    p.add_argument("--no-resume", action="store_true", help="refuse to continue an existing run folder")


def _run_train(args: argparse.Namespace) -> int:
    _train_extra("train")
    from dataclasses import replace

    from lef_model.config import variant_config
    from lef_model.train import TrainConfig, train

    cfg = TrainConfig(model=variant_config(args.fusion, attention=args.attention), seed=args.seed,
                      threads=args.threads, time_budget_min=args.time_budget_min)
    if args.steps is not None:
        cfg = replace(cfg, steps=args.steps)
    path = train(cfg, args.out_dir, resume=not args.no_resume)
    print(f"checkpoint: {path}")
    return 0


def _add_export(p: argparse.ArgumentParser) -> None:
    p.add_argument("checkpoint", help="a checkpoint written by `lef train` (last.pt)")
    p.add_argument("-o", "--output", required=True, help="the .onnx file to write")
    p.add_argument("--parity-frames", type=int, default=3,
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


def _add_ablate(p: argparse.ArgumentParser) -> None:
    p.add_argument("plan", help="the ablation plan (JSON), e.g. experiments/ablations.json")
    p.add_argument("out_dir", help="folder for the run checkpoints, results.json and RESULTS.md (resumes)")
    p.add_argument("--tables-only", action="store_true",
                   help="only rewrite RESULTS.md from out_dir/results.json with the plan's edited tables")


def _run_ablate(args: argparse.Namespace) -> int:
    _train_extra("ablate")
    from lef_model.ablation import rewrite_tables, run_plan

    (rewrite_tables if args.tables_only else run_plan)(args.plan, args.out_dir)
    print(f"wrote {Path(args.out_dir) / 'RESULTS.md'} and results.json")
    return 0


def _add_simulate(p: argparse.ArgumentParser) -> None:
    p.add_argument("out", help="output .mcap")
    p.add_argument("--seed", type=int, default=0)
    p.add_argument("--frames", type=int, default=50)


def _run_simulate(args: argparse.Namespace) -> int:
    from tqdm import tqdm

    from .io.mcap_out import write_sequence_mcap
    from .sim import Sequence, SimConfig, iter_sequence

    config = SimConfig()
    frames = list(tqdm(iter_sequence(args.seed, args.frames, config), total=args.frames, desc="simulate",
                       unit="frame"))
    counts = write_sequence_mcap(Sequence(seed=args.seed, config=config, frames=frames), args.out)
    print(f"wrote {args.out}: {counts}")
    return 0


def _add_model(p: argparse.ArgumentParser, json_help: str = "print the result as one JSON document") -> None:
    p.add_argument("--model", default=None,
                   help="a LEF .onnx file (default: the bundled model, lef_runtime/models/lef.onnx)")
    p.add_argument("--threads", type=int, default=2, help="onnxruntime intra-op threads (default 2)")
    p.add_argument("--json", action="store_true", help=json_help + " on stdout (progress stays on stderr)")


def _print_json(value: object) -> None:
    from .io.jsonl import to_jsonable

    print(json.dumps(to_jsonable(value), indent=2, allow_nan=False))


def _add_demo(p: argparse.ArgumentParser) -> None:
    p.add_argument("--out", default="lef-demo", help="output folder (default ./lef-demo)")
    p.add_argument("--seed", type=int, default=7, help="simulated validation sequence (default 7)")
    p.add_argument("--frames", type=int, default=40, help="frames to simulate (default 40)")
    _add_model(p, "print the summary")


def _run_demo(args: argparse.Namespace) -> int:
    from .demo import format_summary, run_demo

    summary = run_demo(args.out, seed=args.seed, frames=args.frames, model=args.model, threads=args.threads)
    if args.json:
        _print_json(summary)
    else:
        print(format_summary(summary))
    return 0


def _add_detect(p: argparse.ArgumentParser) -> None:
    p.add_argument("input", help="an MCAP file (ROS2, ROS1, Foxglove), or a file or folder of KITTI .bin, "
                   "nuScenes .pcd.bin or .pcd point clouds")
    p.add_argument("-o", "--output", required=True,
                   help="the .mcap file to write (SceneUpdate boxes, points, poses in the vehicle frame)")
    p.add_argument("--jsonl", default=None, help="also write one JSON Lines record per input frame")
    p.add_argument("--png-dir", default=None, help="also draw a BEV picture of every frame into this folder")
    p.add_argument("--points-topic", default=None, help="MCAP point cloud topic (default: found by schema)")
    p.add_argument("--pose-topic", default=None, help="MCAP tf or odometry topic (default: found by schema)")
    p.add_argument("--extrinsic", default=None,
                   help='sensor-to-vehicle: "x,y,z,roll,pitch,yaw" (metres, radians) or a path to a 4x4 '
                   "text or .npy file (default: the recording's /tf_static, else --sensor-height)")
    p.add_argument("--sensor-height", type=float, default=None,
                   help="sensor height above the vehicle origin in metres, where no extrinsic is known")
    p.add_argument("--pose-file", default=None, help="KITTI pose file for point cloud files and folders")
    p.add_argument("--score-threshold", type=float, default=None,
                   help="detection score threshold (default: the model's)")
    p.add_argument("--nms-iou", type=float, default=None, help="per-class rotated-BEV NMS at this IoU "
                   "(default: off)")
    p.add_argument("--spin", action="store_true", help="let onnxruntime's idle threads spin-wait instead of "
                   "sleeping: faster on a CPU with nothing else to do, slower when other work shares it")
    _add_model(p, "print the summary")


def _run_detect(args: argparse.Namespace) -> int:
    from .detect import format_summary, run_detect

    summary = run_detect(args.input, args.output, jsonl=args.jsonl, png_dir=args.png_dir,
                         points_topic=args.points_topic, pose_topic=args.pose_topic, extrinsic=args.extrinsic,
                         sensor_height=args.sensor_height, pose_file=args.pose_file,
                         score_threshold=args.score_threshold, nms_iou=args.nms_iou, model=args.model,
                         threads=args.threads, spin=args.spin)
    if args.json:
        _print_json(summary)
    else:
        print(format_summary(summary))
    if not summary["complete"]:
        print(f"lef detect: incomplete: {'; '.join(summary['problems'])}", file=sys.stderr)
        return 3
    return 0


def _add_inspect(p: argparse.ArgumentParser) -> None:
    p.add_argument("model", help="a LEF .onnx file")
    p.add_argument("--json", action="store_true", help="print the contract and metadata as one JSON document")


def _run_inspect(args: argparse.Namespace) -> int:
    from .inspect_model import format_inspection, inspect_model

    info = inspect_model(args.model)
    if args.json:
        _print_json(info)
    else:
        print(format_inspection(info))
    return 0


def _add_eval(p: argparse.ArgumentParser) -> None:
    p.add_argument("--seeds", default="0-4",
                   help="validation seeds: a range or list such as 0-4 or 0,3,7-8 (default 0-4; < 1000000)")
    p.add_argument("--frames", type=int, default=50, help="frames per sequence (default 50)")
    p.add_argument("--score-threshold", type=float, default=None,
                   help="detection score threshold (default: the model's)")
    p.add_argument("--out", default=None, help="also write the JSON results to this file")
    _add_model(p, "print the full results and settings")


def _run_eval(args: argparse.Namespace) -> int:
    from .evaluation import evaluate_model, parse_seeds, write_json
    from .metrics import format_table

    report = evaluate_model(args.model, parse_seeds(args.seeds), args.frames, args.threads,
                            score_threshold=args.score_threshold)
    if args.out:
        write_json(args.out, report)
    if args.json:
        _print_json(report)
    else:
        settings = report["settings"]
        print(f"lef eval: model {settings['model']}, seeds {args.seeds}, {settings['frames']} frames each "
              f"(ground truth inside the model's grid)")
        print(format_table(report["results"]))
        if args.out:
            print(f"wrote {args.out}")
    return 0


def _add_bench(p: argparse.ArgumentParser) -> None:
    p.add_argument("--frames", type=int, default=30, help="timed frames (default 30)")
    p.add_argument("--warmup", type=int, default=5, help="untimed frames before them (default 5)")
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
    p.add_argument("--checkpoint", default=None,
                   help="the checkpoint of the model's weights (default: lef_model/weights/lef.pt)")
    p.add_argument("--plot", default=None,
                   help="draw latency against history length, LEF and point stacking, into this PNG "
                   "(implies --stacking)")
    _add_model(p, "print every figure")


def _run_bench(args: argparse.Namespace) -> int:
    from .bench import BUNDLED_CHECKPOINT, format_bench, plot_history, run_bench

    report = run_bench(args.model, threads=args.threads, frames=args.frames, warmup=args.warmup,
                       real=args.real, stacking=args.stacking or bool(args.plot), variants=args.variants,
                       variants_ap=args.variants_ap,
                       variants_dir=args.variants_dir, torch=args.torch,
                       checkpoint=args.checkpoint or BUNDLED_CHECKPOINT)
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
    "ablate": ("train and evaluate the paper's ablation variants from a plan (train extra)", _add_ablate,
               _run_ablate),
    "simulate": ("write a simulated sequence as an MCAP recording", _add_simulate, _run_simulate),
    "demo": ("run the model over a simulated sequence: summary, AP, MCAP, JSON Lines, BEV picture",
             _add_demo, _run_demo),
    "detect": ("detect objects in a recording (MCAP, KITTI/nuScenes/PCD files); write MCAP, JSON Lines, PNG",
               _add_detect, _run_detect),
    "inspect": ("show a model file's contract and metadata", _add_inspect, _run_inspect),
    "eval": ("Waymo-style AP/APH of a model on simulated validation sequences", _add_eval, _run_eval),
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
        return 2


if __name__ == "__main__":
    sys.exit(main())
