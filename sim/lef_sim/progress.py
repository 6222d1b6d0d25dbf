"""Progress without printing: long library functions take `progress`, a wrapper around what they iterate,
and call it as `progress(items, desc, total, unit)`. The default, `quiet`, hands the items back
untouched; the `lef` command line passes `bars`, which draws tqdm bars on stderr."""

from __future__ import annotations

import sys
from collections.abc import Callable, Iterable
from typing import TypeVar

T = TypeVar("T")
Progress = Callable[..., Iterable]  # (items, desc, total=None, unit="it") -> the same items, in order
Say = Callable[[str], None]  # one line about what a long run is doing now


def quiet(items: Iterable[T], desc: str = "", total: int | None = None, unit: str = "it") -> Iterable[T]:
    return items


def bars(items: Iterable[T], desc: str = "", total: int | None = None, unit: str = "it") -> Iterable[T]:
    from tqdm import tqdm

    return tqdm(items, desc=desc, total=total, unit=unit, leave=False)


def silent(message: str) -> None:
    """A `Say` that keeps quiet."""


def to_stderr(prefix: str) -> Say:
    """A `Say` printing "prefix: message" lines on stderr."""
    def say(message: str) -> None:
        print(f"{prefix}: {message}", file=sys.stderr, flush=True)
    return say
