"""`lef train`'s options are generated from the config fields marked with `options.option`: one option per
field, its help and default shown, its value parsed into the field, and the field's default when it is not
given."""

from __future__ import annotations

import dataclasses

import pytest
from lef_model.config import ModelConfig, variant_config
from lef_model.train_config import TrainConfig
from lef_tools.cli import build_parser, main
from lef_tools.config_options import given, marked_fields

GIVEN = {  # a value for every marked field, none of them the default
    "fusion": "early_to_early", "attention": "mix", "stage_blocks": "0,1,1,0", "diffusion_kernel": "5",
    "diffusion_layers": "1", "local_conv": "3", "heading": "sincos", "head_stride": "1", "dense_blocks": "3",
    "dense_pool": "concat", "steps": "77", "lr": "0.0005", "seed": "12", "threads": "1", "device": "cuda",
    "time_budget_min": "1.5", "stop_step": "40", "sensors": "hdl64e,hdl64e,vlp32c", "parked_rows": "0.3",
    "world": "clutter", "init": "runs/x/last.pt", "corner_weight": "0.5", "targets": "round", "rotate": "90",
    "rotate_share": "0.25", "ema": "0.999", "world_share": "0.3", "intensity_gamma": "2.5",
}


def train_args(*extra: str):
    return build_parser().parse_args(["train", "-o", "runs/x", *extra])


def test_every_marked_field_is_an_option_with_its_help_and_default(capsys):
    with pytest.raises(SystemExit):
        build_parser().parse_args(["train", "--help"])
    text = " ".join(capsys.readouterr().out.split())
    for cls in (ModelConfig, TrainConfig):
        for f in marked_fields(cls):
            switch = ("no-" if f.default is True else "") + f.name.replace("_", "-")
            assert f"--{switch}" in text, f.name
            assert " ".join(f.metadata["help"].split())[:40] in text, f.name
    assert "(default 2400)" in text and "(default 0,2,1,1)" in text and "(default off)" in text
    assert {f.name for f in marked_fields(ModelConfig)} | {f.name for f in marked_fields(TrainConfig)} == \
        set(GIVEN) | {"diffusion_sparse", "window_fusion", "fusion_history_sets"}


def test_options_not_given_leave_the_config_defaults():
    args = train_args()
    assert given(args, ModelConfig) == {} and given(args, TrainConfig) == {}


def test_each_option_given_sets_its_field():
    args = train_args(*[part for name, value in GIVEN.items()
                        for part in (f"--{name.replace('_', '-')}", value)], "--diffusion-sparse",
                      "--no-window-fusion")
    model, training = given(args, ModelConfig), given(args, TrainConfig)
    assert model["stage_blocks"] == (0, 1, 1, 0) and model["diffusion_sparse"] is True
    assert model.pop("window_fusion") is False
    assert training["sensors"] == ("hdl64e", "hdl64e", "vlp32c") and training["lr"] == 5e-4
    fusion = model.pop("fusion")
    cfg = TrainConfig(model=variant_config(fusion, **model), **training)
    for name in set(GIVEN) | {"diffusion_sparse"}:
        holder = cfg.model if name in {f.name for f in dataclasses.fields(ModelConfig)} else cfg
        value = getattr(holder, name)
        shown = ",".join(map(str, value)) if isinstance(value, tuple) else str(value)
        assert shown.lower() in (GIVEN.get(name, "true").lower(), str(float(GIVEN.get(name, 0))) if
                                 isinstance(value, float) else None), name


@pytest.mark.parametrize("option, value", [("--rotate", "181"), ("--heading", "yaw"), ("--local-conv", "4"),
                                            ("--lr", "0"), ("--stop-step", "0"), ("--world", "moon")])
def test_a_value_the_field_does_not_take_is_a_usage_error_naming_the_option(option, value, capsys):
    with pytest.raises(SystemExit) as exit_:
        train_args(option, value)
    assert exit_.value.code == 2 and option in capsys.readouterr().err


def test_options_that_do_not_fit_together_fail_in_one_line(tmp_path, capsys):
    """Each value is valid alone, but a stride-2 head with a diffusion kernel is not a model."""
    pytest.importorskip("torch")
    code = main(["train", "-o", str(tmp_path / "run"), "--head-stride", "2", "--diffusion-kernel", "9"])
    err = capsys.readouterr().err
    assert code == 1 and "do not make a model" in err and "head_stride 2 needs diffusion_kernel 0" in err
