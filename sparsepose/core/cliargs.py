"""Typed numeric command-line options: one place that decides what a number may be.

``type=float`` accepts ``nan``, ``inf`` and ``-3`` alike, and what happens next depends on the
code that meets the value first (NaN noise means no noise, a negative ``--frames`` streams the
whole file, ``--tolerance-deg nan`` passes every comparison). These factories are given to
argparse as ``type=``; they refuse at parse time, with the option named by argparse and the rule
stated here:

    error: --frames: must be ≥ 1, not -3

* :func:`real` — a finite float within optional bounds ``lo ≤ x ≤ hi`` (or strict ``lo < x``);
  :func:`positive`, :func:`non_negative`, :func:`probability` are the common cases;
* :func:`integer` — an integer (``3``, not ``3.5`` or ``1e3``) within optional bounds;
  :func:`positive_int`, :func:`non_negative_int`;
* :func:`name_list`, :func:`size_list` — comma-separated names, and positive integers (layer sizes).

This is the only home of option *value types*; ``sparsepose.cliopts`` has the option *spellings*
(renamed, deprecated, not-here).

:class:`Parser` turns argparse's own value errors into the same :class:`SparseposeError` (printed
as ``error: ...``, exit status 2); the ``sparsepose`` entry point uses it for every subcommand.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable
from typing import NoReturn

from sparsepose.core.errors import SparseposeError


class Parser(argparse.ArgumentParser):
    """An ArgumentParser whose value errors are one ``error: --option: rule, not value`` line, exit 2."""

    def error(self, message: str) -> NoReturn:
        if message.startswith("argument "):
            # A bad value: the option and the rule say it all. Raised, not printed, so that
            # ``sparsepose.cli.main`` answers it like every other user error (exit status 2).
            raise SparseposeError(message[len("argument ") :])
        self.print_usage(sys.stderr)  # a missing or unknown argument: show how the command is called
        self.exit(2, f"error: {message}\n")


def _fmt(x: float) -> str:
    return f"{x:g}"


def real(
    lo: float | None = None, hi: float | None = None, lo_open: bool = False, hi_open: bool = False
) -> Callable[[str], float]:
    """A finite float with ``lo ≤ x ≤ hi`` (``lo < x`` / ``x < hi`` when open); None: unbounded."""

    def parse(text: str) -> float:
        try:
            x = float(text)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be a number, not {text!r}") from None
        if not math.isfinite(x):
            raise argparse.ArgumentTypeError(f"must be a finite number, not {text}")
        if lo is not None and (x <= lo if lo_open else x < lo):
            raise argparse.ArgumentTypeError(f"must be {'>' if lo_open else '≥'} {_fmt(lo)}, not {text}")
        if hi is not None and (x >= hi if hi_open else x > hi):
            raise argparse.ArgumentTypeError(f"must be {'<' if hi_open else '≤'} {_fmt(hi)}, not {text}")
        return x

    parse.__name__ = "number"  # argparse names the type in its own messages
    return parse


def positive(hi: float | None = None) -> Callable[[str], float]:
    """A finite float ``> 0`` (and ``≤ hi``): rates, durations, sizes."""
    return real(0.0, hi, lo_open=True)


def non_negative(hi: float | None = None) -> Callable[[str], float]:
    """A finite float ``≥ 0`` (and ``≤ hi``): noise levels, tolerances, angles of spread."""
    return real(0.0, hi)


def probability() -> Callable[[str], float]:
    """A finite float in [0, 1]."""
    return real(0.0, 1.0)


def integer(lo: int | None = None, hi: int | None = None) -> Callable[[str], int]:
    """An integer written as one (``12``, ``-3``), with ``lo ≤ n ≤ hi``; None: unbounded."""

    def parse(text: str) -> int:
        try:
            n = int(text.strip(), 10)
        except ValueError:
            raise argparse.ArgumentTypeError(f"must be an integer, not {text!r}") from None
        if lo is not None and n < lo:
            raise argparse.ArgumentTypeError(f"must be ≥ {lo}, not {text}")
        if hi is not None and n > hi:
            raise argparse.ArgumentTypeError(f"must be ≤ {hi}, not {text}")
        return n

    parse.__name__ = "integer"
    return parse


def positive_int(hi: int | None = None) -> Callable[[str], int]:
    """An integer ``≥ 1`` (and ``≤ hi``): counts, frames, folds, epochs."""
    return integer(1, hi)


def non_negative_int(hi: int | None = None) -> Callable[[str], int]:
    """An integer ``≥ 0`` (and ``≤ hi``): seeds, indices, offsets."""
    return integer(0, hi)


def name_list() -> Callable[[str], tuple[str, ...]]:
    """Comma-separated names, blanks dropped, at least one (``--learners mlp,nns``, ``--configs A,D``)."""

    def parse(text: str) -> tuple[str, ...]:
        names = tuple(x.strip() for x in text.split(",") if x.strip())
        if not names:
            raise argparse.ArgumentTypeError(f"give at least one name, separated by commas, not {text!r}")
        return names

    parse.__name__ = "names"
    return parse


def size_list(hi: int = 1_000_000, example: str = "250,100") -> Callable[[str], tuple[int, ...]]:
    """Comma-separated integers in ``1..hi`` (MLP layer sizes): ``--hidden 250,100``.

    Each entry through :func:`integer`, so ``1e3`` or ``2.5`` is refused like anywhere else; the
    bound keeps a typo (``--hidden 2500000``) from allocating gigabytes of weights.
    """
    one = integer(1, hi)

    def parse(text: str) -> tuple[int, ...]:
        parts = [x for x in text.split(",") if x.strip()]
        try:
            sizes = tuple(one(x) for x in parts)
        except argparse.ArgumentTypeError as exc:
            raise argparse.ArgumentTypeError(
                f"{exc} in {text!r} (give sizes separated by commas, e.g. {example})"
            ) from None
        if not sizes:
            raise argparse.ArgumentTypeError(f"give sizes separated by commas, e.g. {example}, not {text!r}")
        return sizes

    parse.__name__ = "sizes"
    return parse
