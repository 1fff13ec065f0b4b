"""The ``sparsepose`` command: one entry point, one subcommand module per area.

Each area module exposes ``register(subparsers)`` and sets ``func`` on its parsers. Problems a user
can fix raise :class:`SparseposeError`; they are printed as one ``error:`` line with exit code 2.
"""

from __future__ import annotations

import argparse
import importlib
import os
import sys

from sparsepose import __version__
from sparsepose.core import cliargs
from sparsepose.core.errors import SparseposeError

DESCRIPTION = "Full-body pose from five body-worn IMUs: data, training, codegen, firmware and device link."

# The areas, in the order their commands appear in --help.
COMMAND_MODULES = (
    "sparsepose.trainer.data.cli",
    "sparsepose.trainer.cli",
    "sparsepose.trainer.evaluate.cli",
    "sparsepose.codegen.cli",
    "sparsepose.host.cli",
    "sparsepose.host.flash",
    "sparsepose.host.keys",
    "sparsepose.host.view.cli",
)


def build_parser() -> argparse.ArgumentParser:
    # cliargs.Parser: argparse errors print as one `error: --option: ...` line, exit 2, like ours.
    parser = cliargs.Parser(prog="sparsepose", description=DESCRIPTION)
    parser.add_argument("--version", action="version", version=f"sparsepose {__version__}")
    sub = parser.add_subparsers(dest="command", metavar="COMMAND")
    for name in COMMAND_MODULES:
        importlib.import_module(name).register(sub)
    return parser


def main(argv: list[str] | None = None) -> int:
    parser = build_parser()
    try:
        # Inside the try: renamed options (sparsepose.cliopts) and value types (core.cliargs) raise
        # SparseposeError while the command line is parsed.
        args = parser.parse_args(argv)
        if not hasattr(args, "func"):
            parser.print_help()
            return 2
        return int(args.func(args) or 0)
    except SparseposeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt as exc:
        # Ctrl-C: 130; SIGTERM turned into this exception for a clean exit (host.client.Terminated): 143
        print("terminated" if getattr(exc, "exit_status", 130) != 130 else "interrupted", file=sys.stderr)
        return int(getattr(exc, "exit_status", 130))
    except BrokenPipeError:
        # The reader went away (`sparsepose data info F | head`): stop quietly, like other tools.
        devnull = os.open(os.devnull, os.O_WRONLY)
        os.dup2(devnull, sys.stdout.fileno())
        return 141


if __name__ == "__main__":
    sys.exit(main())
