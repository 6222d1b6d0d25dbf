"""Ordinary command-line mistakes get one line naming the argument and the usage exit code (2), never a
traceback; mistakes only the run can judge get one line and exit code 1; a checkpoint that would run
code when loaded is refused before any of it runs."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest
import torch
from lef_runtime.errors import ModelLoadError
from lef_tools.cli import main

MISSING = "/nonexistent-folder-for-lef-tests"
BAD_ARGUMENTS = [
    ("simulate", ["--frames", "-1", "-o", "x.mcap"], "--frames"),
    ("simulate", ["--frames", "ten", "-o", "x.mcap"], "--frames"),
    ("simulate", ["--seed", "-3", "-o", "x.mcap"], "--seed"),
    ("simulate", ["-o", f"{MISSING}/x.mcap"], "--output"),
    ("demo", ["--frames", "0"], "--frames"),
    ("demo", ["--threads", "0"], "--threads"),
    ("detect", ["in.mcap", "-o", f"{MISSING}/out.mcap"], "--output"),
    ("detect", ["in.mcap", "-o", "out.mcap", "--nms-iou", "0"], "--nms-iou"),
    ("detect", ["in.mcap", "-o", "out.mcap", "--score-threshold", "nan"], "--score-threshold"),
    ("detect", ["in.mcap", "-o", "out.mcap", "--ego-box-zone", "1,0,-1,1"], "--ego-box-zone"),
    ("detect", ["in.mcap", "-o", "out.mcap", "--ego-point-crop", "0,1"], "--ego-point-crop"),
    ("train", ["-o", "runs/x", "--stage-blocks", "0,2,1"], "--stage-blocks"),
    ("train", ["-o", "runs/x", "--diffusion-kernel", "4"], "--diffusion-kernel"),
    ("ship", ["--checkpoint", "x.pt", "-o", "y.pt", "--coarse-capacity", "0,1,1"], "--coarse-capacity"),
    ("bench", ["--rounds", "0"], "--rounds"),
    ("eval", ["--frames", "0"], "--frames"),
    ("eval", ["--world", "city"], "--world"),
    ("simulate", ["-o", "x.mcap", "--world", "city"], "--world"),
    ("eval", ["--score-threshold", "1.5"], "--score-threshold"),
    ("bench", ["--warmup", "-1"], "--warmup"),
    ("bench", ["--frames", "0"], "--frames"),
    ("train", ["-o", "runs/x", "--steps", "0"], "--steps"),
    ("train", ["-o", "runs/x", "--time-budget-min", "-5"], "--time-budget-min"),
    ("train", ["-o", "runs/x", "--sensors", "hdl65"], "--sensors"),
    ("export", ["--checkpoint", "x.pt", "-o", f"{MISSING}/m.onnx"], "--output"),
    ("export", ["--checkpoint", "x.pt", "-o", "m.onnx", "--parity-frames", "0"], "--parity-frames"),
    ("diagnose", ["--frames", "0"], "--frames"),
]


@pytest.mark.parametrize(("command", "argv", "argument"), BAD_ARGUMENTS)
def test_a_bad_argument_is_one_line_naming_it_with_the_usage_exit_code(command, argv, argument, capsys):
    with pytest.raises(SystemExit) as stop:
        main([command, *argv])
    assert stop.value.code == 2
    err = capsys.readouterr().err
    assert "Traceback" not in err
    last = err.strip().splitlines()[-1]
    assert last.startswith(f"lef {command}: error: argument ") and argument in last, last
    assert "expected" in last or "does not exist" in last, last


def test_bad_values_that_only_the_run_can_judge_are_one_line_errors_too(tmp_path, capsys):
    """Seeds written backwards, a demo folder that cannot be made, an input that does not exist."""
    blocker = tmp_path / "a-file"
    blocker.write_text("x")
    for argv in (["eval", "--seeds", "5-1"], ["demo", "-o", str(blocker / "sub")],
                 ["detect", str(tmp_path / "none.mcap"), "-o", str(tmp_path / "o.mcap")]):
        assert main(argv) == 1, argv
        err = capsys.readouterr().err
        assert "Traceback" not in err and err.strip().startswith(f"lef {argv[0]}: error: "), err


class _RunsCode:
    """Unpickling this runs `Path(marker).touch()`: what a malicious checkpoint would do."""

    def __init__(self, marker: Path) -> None:
        self.marker = marker

    def __reduce__(self):
        return (Path.touch, (self.marker,))


def test_a_checkpoint_carrying_code_is_refused_naming_the_file_and_the_code_never_runs(tmp_path):
    from lef_model.checkpoint import load_checkpoint

    marker = tmp_path / "code-ran"
    evil = tmp_path / "evil.pt"
    torch.save({"model_config": {}, "model": {}, "payload": _RunsCode(marker)}, evil)
    with pytest.raises(ModelLoadError) as err:
        load_checkpoint(evil)
    assert str(evil) in str(err.value) and "refused" in str(err.value)
    assert not marker.exists(), "loading the checkpoint ran the code pickled inside it"
    # The control: plain unpickling of the same file does run it, so the test can fail.
    torch.load(evil, weights_only=False)
    assert marker.exists()


def test_lef_export_of_such_a_checkpoint_exits_1_with_one_line_and_runs_nothing(tmp_path):
    marker = tmp_path / "code-ran"
    evil = tmp_path / "evil.pt"
    torch.save({"model_config": {}, "model": {}, "payload": _RunsCode(marker)}, evil)
    done = subprocess.run([sys.executable, "-m", "lef_tools.cli", "export", "--checkpoint", str(evil), "-o",
                           str(tmp_path / "x.onnx")], capture_output=True, text=True, timeout=300)
    assert done.returncode == 1
    assert "Traceback" not in done.stderr and "evil.pt" in done.stderr
    assert not marker.exists() and not (tmp_path / "x.onnx").exists()


def test_a_file_that_is_not_a_checkpoint_is_refused_clearly(tmp_path):
    from lef_model.checkpoint import load_checkpoint

    junk = tmp_path / "junk.pt"
    junk.write_bytes(b"not a checkpoint at all")
    with pytest.raises(ModelLoadError, match="junk.pt"):
        load_checkpoint(junk)
    plain = tmp_path / "plain.pt"
    torch.save({"weights": torch.zeros(2)}, plain)
    with pytest.raises(ModelLoadError, match="not a checkpoint written by `lef train`"):
        load_checkpoint(plain)


def test_every_command_speaks_one_dialect():
    """Every option has help text; whatever a command writes is `-o/--output`, and a model file is
    `--model` (no positional output or model anywhere)."""
    from lef_tools.cli import build_parser

    commands = build_parser()._subparsers._group_actions[0].choices
    for name, parser in commands.items():
        options = {o for a in parser._actions for o in a.option_strings}
        for action in parser._actions:
            assert action.help, f"lef {name}: {action.option_strings or action.dest} has no help"
            assert action.option_strings or action.dest in ("input", "plan"), f"lef {name}: {action.dest}"
        writes = name not in ("inspect", "bench", "annotate")  # annotate rewrites its --model in place
        assert not writes or {"-o", "--output"} <= options, f"lef {name} has no -o/--output"
        assert "--out" not in options and "--out-dir" not in options, name
