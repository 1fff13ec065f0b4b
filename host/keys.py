"""``sparsepose keys generate --out KEY``: the command around :mod:`sparsepose.core.keys`."""

from __future__ import annotations

import argparse

from sparsepose.core.keys import generate


def _generate(args: argparse.Namespace) -> int:
    key, pub = generate(args.out, force=args.force)
    print(key)
    print(pub)
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """``sparsepose keys generate --out KEY``."""
    p = sub.add_parser(
        "keys", help="Ed25519 keys that sign model images", description="Keys for signed model updates (docs/hub.md)."
    )
    ksub = p.add_subparsers(dest="keys_command", metavar="ACTION", required=True)
    g = ksub.add_parser("generate", help="write a new private key (mode 0600) and KEY.pub")
    g.add_argument("--out", required=True, metavar="KEY", help="private key file; the public key goes to KEY.pub")
    g.add_argument("--force", action="store_true", help="overwrite existing key files")
    g.set_defaults(func=_generate)
