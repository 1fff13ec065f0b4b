"""Command-line registration for this area (filled in by its issue)."""

from __future__ import annotations

import argparse


def register(sub: argparse._SubParsersAction) -> None:  # noqa: ARG001
    """Add this area's subcommands to the ``sparsepose`` parser."""
