"""The `lef` command. Each subcommand parses its arguments here and calls one function elsewhere."""

from __future__ import annotations

import argparse
import sys
from collections.abc import Callable

from .errors import LefError


def _train_extra(what: str) -> None:
    try:
        import torch  # noqa: F401
    except ImportError as exc:
        raise LefError(f"`lef {what}` needs the training extra: pip install 'lef-deploy[train]'") from exc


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


Adder = Callable[[argparse.ArgumentParser], None]
Runner = Callable[[argparse.Namespace], int]
COMMANDS: dict[str, tuple[str, Adder, Runner]] = {
    "train": ("train a model on the simulator (needs the train extra)", _add_train, _run_train),
    "export": ("export a checkpoint to parity-checked ONNX (train extra)", _add_export, _run_export),
    "simulate": ("write a simulated sequence as an MCAP recording", _add_simulate, _run_simulate),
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
