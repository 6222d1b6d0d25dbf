"""`lef train`'s options, generated from the config fields marked with `lef_model.options.option`: each
marked field of `ModelConfig` and `TrainConfig` is a `--name` (underscores as dashes) with the field's help,
its default and its parser. A boolean field is a switch (`--name` turns on a field that is off by default,
`--no-name` turns off one that is on). An option not given leaves the field at its config default."""

from __future__ import annotations

import argparse
import dataclasses
from typing import Any

from lef_model.options import Parse, flag


def argparse_type(parse: Parse) -> Parse:
    """`parse` as an argparse type: its ValueError becomes the error argparse prints beside the option."""
    def convert(text: str) -> Any:
        try:
            return parse(text)
        except ValueError as error:
            raise argparse.ArgumentTypeError(str(error)) from None
    convert.__name__ = getattr(parse, "__name__", "value")
    return convert


def marked_fields(cls: type) -> list[dataclasses.Field]:
    """The fields of the config dataclass `cls` that the command line offers."""
    return [f for f in dataclasses.fields(cls) if "parse" in f.metadata]


def _default(f: dataclasses.Field) -> Any:
    return f.default_factory() if f.default is dataclasses.MISSING else f.default


def _shown(value: Any) -> str:
    if isinstance(value, tuple):
        return ",".join(str(v) for v in value) if value else "none"
    return repr(value) if value == "" else str(value)


def add_config_options(parser: argparse.ArgumentParser, cls: type) -> None:
    """An option for every marked field of `cls`; a value not given is absent from the parsed namespace."""
    for f in marked_fields(cls):
        meta, default = f.metadata, _default(f)
        name = f.name.replace("_", "-")
        if meta["parse"] is flag:
            switch = f"--no-{name}" if default else f"--{name}"
            state = "on" if default else "off"
            parser.add_argument(switch, dest=f.name, action="store_false" if default else "store_true",
                                default=argparse.SUPPRESS, help=f"{meta['help']} (default {state})")
            continue
        parser.add_argument(f"--{name}", dest=f.name, type=argparse_type(meta["parse"]),
                            default=argparse.SUPPRESS,
                            metavar=meta["metavar"] or "|".join(getattr(meta["parse"], "names", ())) or None,
                            help=f"{meta['help']} (default {_shown(default)})")


def given(args: argparse.Namespace, cls: type) -> dict[str, Any]:
    """The marked fields of `cls` that the command line set, by field name."""
    return {f.name: getattr(args, f.name) for f in marked_fields(cls) if hasattr(args, f.name)}
