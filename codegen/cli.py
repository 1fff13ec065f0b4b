"""``sparsepose codegen`` and ``sparsepose budget``."""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sparsepose.core import cliargs
from sparsepose.core.errors import SparseposeError

from . import golden


def _load(path: str):
    from sparsepose.core.modelfile import load_model

    if not Path(path).exists():
        raise SparseposeError(f"model file {path} does not exist")
    return load_model(path)


def _codegen(args: argparse.Namespace) -> int:
    from . import codegen, image

    model = _load(args.model)
    command = f"sparsepose codegen {Path(args.model).name} --out {Path(args.out).name}"
    written = codegen.generate(model, args.out, overwrite=args.force, command=command, k_max=args.k_max)
    written.append(image.write_model_image(model, args.out, key=args.key, k_max=args.k_max, overwrite=args.force))
    for path in written:
        print(path)
    return 0


def _budget(args: argparse.Namespace) -> int:
    from . import budget

    target = budget.get_target(args.target, args.targets_file)
    model = _load(args.model)
    m = budget.measure(model, simd=target.simd, k_max=args.k_max, board=target.measure_board)
    rep = budget.report(model, target, m)
    if args.json:
        json.dump(rep, sys.stdout, indent=2, sort_keys=True)
        print()
    else:
        print(budget.format_report(rep))
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add this area's subcommands to the ``sparsepose`` parser."""
    p = sub.add_parser(
        "codegen",
        help="emit the firmware's C headers for a model",
        description="Quantise MODEL and write sp_model.h plus sp_mlp.h or sp_nns.h into --out.",
    )
    p.add_argument("model", metavar="MODEL", help="model file (.spz)")
    p.add_argument("--out", required=True, metavar="DIR", help="output folder for the headers")
    p.add_argument("--force", action="store_true", help="overwrite existing headers")
    p.add_argument("--key", metavar="KEY", help="sign model.img with this Ed25519 private key (docs/hub.md)")
    p.add_argument(
        "--k-max",
        type=cliargs.positive_int(),
        default=golden.K_MAX_DEFAULT,
        help=f"largest NNS k the firmware accepts (default {golden.K_MAX_DEFAULT})",
    )
    p.set_defaults(func=_codegen)

    b = sub.add_parser(
        "budget",
        help="flash, RAM and instructions of a model's firmware on a target",
        description="Build the Cortex-M4 firmware for MODEL, measure it under qemu "
        "(instructions, not cycles) and compare with a target's flash, RAM and 60 Hz frame.",
    )
    b.add_argument("model", metavar="MODEL", help="model file (.spz)")
    b.add_argument("--target", required=True, metavar="NAME", help="target name (built-in or from --targets-file)")
    b.add_argument("--targets-file", metavar="F", help="JSON file with more targets (one object or a list)")
    b.add_argument("--json", action="store_true", help="machine-readable output (schema in docs/budget.md)")
    b.add_argument("--k-max", type=cliargs.positive_int(), default=golden.K_MAX_DEFAULT, help=argparse.SUPPRESS)
    b.set_defaults(func=_budget)
