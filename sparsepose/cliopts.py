"""Option *spellings* the command modules share: renamed options, deprecated aliases, options of a
sibling command that this one does not take, and the output smoother's pair (:func:`smoother_options`).

Each answers its spelling by raising :class:`SparseposeError`, which ``sparsepose.cli.main`` prints
as one ``error: ...`` line with exit status 2, naming the option and what to use instead. Value
*types* (numbers, ranges, lists) live in one place, :mod:`sparsepose.core.cliargs`.
"""

from __future__ import annotations

import argparse
import sys
from collections.abc import Sequence

from sparsepose.core.errors import SparseposeError
from sparsepose.core.quantisation import SMOOTH_MAX_STAGES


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


def smoother_options(parser: argparse.ArgumentParser, smooth_help: str) -> None:
    """``--smooth`` (one filter) and ``--smooth-stages 1|2`` (implies it): the output smoother of
    docs/protocol.md 3.4, on the device or in float; :func:`smoother_stages` reads them."""
    parser.add_argument("--smooth", action="store_true", help=smooth_help)
    parser.add_argument(
        "--smooth-stages",
        type=int,
        choices=tuple(range(1, SMOOTH_MAX_STAGES + 1)),
        default=None,
        help="the smoother's filters in series (implies --smooth): 2 takes out more jitter, at most two frames "
        "of lag (default 1)",
    )


def smoother_stages(args: argparse.Namespace) -> int:
    """The smoother's filters in series that ``--smooth`` / ``--smooth-stages`` ask for (0: off)."""
    return int(args.smooth_stages) if args.smooth_stages else (1 if args.smooth else 0)


def joined(values: Sequence[str]) -> str:
    """``a|b|c``: the choices of an option, for messages."""
    return "|".join(values)
