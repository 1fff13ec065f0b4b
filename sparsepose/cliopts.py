"""argparse pieces the command modules share: renamed options, deprecated aliases, checked value types.

Everything here answers bad input by raising :class:`SparseposeError`, which ``sparsepose.cli.main``
prints as one ``error: ...`` line with exit status 2 (argparse's own messages are a usage block
and a generic "invalid value"; these name the option, the value and what would be right).
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Callable, Sequence

from sparsepose.core.errors import SparseposeError


class _Renamed(argparse.Action):
    """An old spelling: using it at all is an error that names the new one."""

    def __init__(self, option_strings: list[str], dest: str, new: str = "", **kwargs: object) -> None:
        self.new = new
        super().__init__(option_strings, dest, nargs="?", help=argparse.SUPPRESS, **kwargs)  # type: ignore[arg-type]

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> None:  # fmt: skip
        raise SparseposeError(f"{option_string} was renamed: use {self.new}")


def renamed(parser: argparse.ArgumentParser, old: str, new: str) -> None:
    """Answer ``old`` (with or without a value) by ``error: OLD was renamed: use NEW``.

    Registering the old spelling also keeps argparse's prefix matching from reading it silently
    as an abbreviation of the new one (``--noise-heading`` is a prefix of ``--noise-heading-deg``).
    """
    parser.add_argument(old, action=_Renamed, new=new, dest=f"_renamed_{old.lstrip('-').replace('-', '_')}")


class _NotHere(argparse.Action):
    """An option of the command's siblings that this one does not take: an error that says so."""

    def __init__(self, option_strings: list[str], dest: str, why: str = "", **kwargs: object) -> None:
        self.why = why
        super().__init__(option_strings, dest, nargs="?", help=argparse.SUPPRESS, **kwargs)  # type: ignore[arg-type]

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> None:  # fmt: skip
        raise SparseposeError(f"{option_string} {self.why}")


def not_here(parser: argparse.ArgumentParser, flag: str, why: str) -> None:
    """Answer ``flag`` by ``error: FLAG WHY`` (e.g. "does not apply to the cost experiment; ...")."""
    parser.add_argument(flag, action=_NotHere, why=why, dest=f"_not_here_{flag.lstrip('-').replace('-', '_')}")


class _Deprecated(argparse.Action):
    """An old spelling still accepted: stores into the new option's ``dest`` and warns once on stderr."""

    def __init__(self, option_strings: list[str], dest: str, new: str = "", **kwargs: object) -> None:
        self.new = new
        super().__init__(option_strings, dest, help=argparse.SUPPRESS, **kwargs)  # type: ignore[arg-type]

    def __call__(self, parser: argparse.ArgumentParser, namespace: argparse.Namespace,
                 values: object, option_string: str | None = None) -> None:  # fmt: skip
        print(f"warning: {option_string} is deprecated; use {self.new}", file=sys.stderr)
        setattr(namespace, self.dest, values)


def deprecated_alias(parser: argparse.ArgumentParser, old: str, new: str, dest: str, **kwargs: object) -> None:
    """Accept ``old`` as ``new`` (same ``dest`` and ``kwargs``, e.g. choices) with a one-line warning."""
    parser.add_argument(old, action=_Deprecated, new=new, dest=dest, **kwargs)  # type: ignore[arg-type]


def positive_int(flag: str) -> Callable[[str], int]:
    """An argparse type: an integer >= 1."""

    def parse(text: str) -> int:
        try:
            value = int(text)
        except ValueError:
            raise SparseposeError(f"{flag} {text!r}: expected an integer") from None
        if value < 1:
            raise SparseposeError(f"{flag} must be at least 1, not {value}")
        return value

    return parse


def _float(flag: str, text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise SparseposeError(f"{flag} {text!r}: expected a number") from None
    if not math.isfinite(value):  # inf noise or an infinite cap is as meaningless as NaN
        raise SparseposeError(f"{flag}: must be a finite number, not {text}")
    return value


def positive_float(flag: str) -> Callable[[str], float]:
    """An argparse type: a number > 0 (``nan`` is not)."""

    def parse(text: str) -> float:
        value = _float(flag, text)
        if not value > 0:
            raise SparseposeError(f"{flag} must be positive, not {text}")
        return value

    return parse


def non_negative_float(flag: str) -> Callable[[str], float]:
    """An argparse type: a number >= 0 (``nan`` is not)."""

    def parse(text: str) -> float:
        value = _float(flag, text)
        if not value >= 0:
            raise SparseposeError(f"{flag} must not be negative, not {text}")
        return value

    return parse


def name_list(flag: str) -> Callable[[str], tuple[str, ...]]:
    """An argparse type: comma-separated names, blanks dropped, at least one."""

    def parse(text: str) -> tuple[str, ...]:
        names = tuple(x.strip() for x in text.split(",") if x.strip())
        if not names:
            raise SparseposeError(f"{flag} {text!r}: give at least one name, separated by commas")
        return names

    return parse


def size_list(flag: str, example: str = "250,100") -> Callable[[str], tuple[int, ...]]:
    """An argparse type: comma-separated positive integers (layer sizes)."""

    def parse(text: str) -> tuple[int, ...]:
        try:
            sizes = tuple(int(x) for x in text.split(",") if x.strip())
        except ValueError:
            sizes = ()
        if not sizes or min(sizes) < 1:
            raise SparseposeError(f"{flag} {text!r}: give positive integers separated by commas, e.g. {example}")
        return sizes

    return parse


def joined(values: Sequence[str]) -> str:
    """``a|b|c``: the choices of an option, for messages."""
    return "|".join(values)
