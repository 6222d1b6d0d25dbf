"""The config fields that `lef train` offers as command-line options: `option(...)` marks a dataclass field
with its help and the parser of its value, and `lef_tools.config_options` turns every marked field of
`ModelConfig` and `TrainConfig` into a `--name`. The parsers raise ValueError saying what they expected.
Torch-free, so that `lef --help` works without the train extra."""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable
from dataclasses import MISSING, field
from typing import Any

Parse = Callable[[str], Any]


def option(default: Any = MISSING, *, help: str, parse: Parse, metavar: str | None = None,
           default_factory: Callable[[], Any] | None = None) -> Any:
    """A dataclass field offered by `lef train` as --NAME (underscores as dashes): its help (the default is
    appended) and `parse`, from the option's text to the field's value."""
    metadata = {"help": help, "parse": parse, "metavar": metavar}
    if default_factory is not None:
        return field(default_factory=default_factory, metadata=metadata)
    return field(default=default, metadata=metadata)


def number(kind: type, low: float | None = None, high: float | None = None, *,
           low_open: bool = False) -> Parse:
    """A `kind` (int or float) number in [low, high] ((low, high] with low_open)."""
    def parse(text: str):
        try:
            value = kind(text)
        except ValueError:
            what = "an integer" if kind is int else "a number"
            raise ValueError(f"expected {what}, got {text!r}") from None
        if kind is float and not math.isfinite(value):
            raise ValueError(f"expected a finite number, got {text!r}")
        below = low is not None and (value <= low if low_open else value < low)
        if below or (high is not None and value > high):
            lo = "" if low is None else f"{'>' if low_open else '>='} {low:g}"
            hi = "" if high is None else f"<= {high:g}"
            raise ValueError(f"expected a value {' and '.join(x for x in (lo, hi) if x)}, got {text}")
        return value
    parse.__name__ = kind.__name__
    return parse


def counts(n: int, low: int = 1) -> Parse:
    """n comma-separated integers >= low, as a tuple."""
    def parse(text: str) -> tuple[int, ...]:
        try:
            values = tuple(int(part) for part in text.split(","))
        except ValueError:
            values = ()
        if len(values) != n or min(values) < low:
            raise ValueError(f"expected {n} comma-separated integers >= {low}, got {text!r}")
        return values
    return parse


def odd_or_zero(text: str) -> int:
    """0 (off) or an odd kernel size."""
    try:
        k = int(text)
    except ValueError:
        k = -1
    if k < 0 or (k and k % 2 == 0):
        raise ValueError(f"expected 0 or an odd kernel size such as 5, got {text!r}")
    return k


def choice(names: Iterable[str]) -> Parse:
    """One of `names`."""
    names = tuple(names)

    def parse(text: str) -> str:
        if text not in names:
            raise ValueError(f"expected one of {', '.join(names)}, got {text!r}")
        return text
    parse.names = names  # the option's metavar lists them
    return parse


def names_of(names: Iterable[str]) -> Parse:
    """Comma-separated names, each one of `names` (a name may repeat), as a tuple."""
    names = tuple(names)

    def parse(text: str) -> tuple[str, ...]:
        given = tuple(n.strip() for n in text.split(",") if n.strip())
        if not given or any(n not in names for n in given):
            raise ValueError(f"expected names from {', '.join(sorted(names))}, got {text!r}")
        return given
    return parse


def flag(text: str) -> bool:
    """true / false (a boolean option is given alone, as a switch, on the command line)."""
    if text.lower() not in ("true", "false"):
        raise ValueError(f"expected true or false, got {text!r}")
    return text.lower() == "true"


def text(value: str) -> str:
    """Any text (a path, a device name)."""
    return value
