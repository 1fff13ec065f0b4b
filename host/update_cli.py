"""``sparsepose flash MODEL.spz --device URL [--key KEY]``: a model update over the link, and the slot
table of ``sparsepose device info`` (docs/hub.md, docs/protocol.md 3.12).

The image is built in memory from the model file exactly as ``sparsepose codegen`` writes
``model.img`` (:func:`sparsepose.codegen.image.build_image`), signed with the private key ``KEY``;
a ready ``model.img`` (it starts with the magic ``SPMI``) is sent as it is. After the update the
command checks INFO (the device reports the new model's hash) and prints the slot table.
"""

from __future__ import annotations

import argparse
import json
import sys
from pathlib import Path

from sparsepose.core import cliargs
from sparsepose.core.errors import SparseposeError

from . import protocol as P


def _image_bytes(path: str, key: str | None) -> tuple[bytes, str]:
    """The image to send and where it came from: a ``model.img`` as it is, or a ``.spz`` signed with ``key``."""
    from sparsepose.codegen import golden
    from sparsepose.codegen.image import MAGIC, build_image, verify_image

    p = Path(path)
    if not p.is_file():
        raise SparseposeError(f"model {p} does not exist or is not a file")
    with p.open("rb") as fh:
        magic = fh.read(len(MAGIC))
    if magic == MAGIC:
        data = p.read_bytes()
        verify_image(data)  # length and payload digest, as the device checks them
        if key:
            raise SparseposeError(f"{p} is a model image, signed (or not) when it was written; drop --key")
        return data, f"image {p}"
    if not key:
        raise SparseposeError(
            f"--key KEY is needed to sign the image of {p} (the device refuses unsigned images); "
            f"`sparsepose keys generate --out KEY` makes one"
        )
    from sparsepose.core.modelfile import load_model

    private = _private_key(key)
    model = load_model(p)
    return build_image(golden.integer_model(model), private_key=private), f"model {p} signed with {key}"


def _private_key(path: str):
    """The signing key; a public key given by mistake is named as such."""
    from sparsepose.core.keys import load_private, load_public

    try:
        return load_private(path)
    except SparseposeError as exc:
        try:
            load_public(path)
        except SparseposeError:
            raise exc from None
        raise SparseposeError(
            f"--key {path} is a public key; the image is signed with the private key (the file without .pub)"
        ) from None


def _client(args: argparse.Namespace):
    from .cli import open_client

    link = argparse.Namespace(
        url=args.device,
        can_interface=None,
        can_channel=None,
        can_bitrate=500000,
        can_tx_id=None,
        can_rx_id=None,
        timeout=args.timeout,
        retries=args.retries,
    )
    return open_client(link)


def cmd_flash_device(args: argparse.Namespace) -> int:
    """``sparsepose flash MODEL --device URL``: update, check INFO, print the slot table."""
    from . import update as U

    clash = [f"--{n}" for n in ("board", "gdb", "probe", "model", "verify") if getattr(args, n, None)]
    if clash:
        raise SparseposeError(
            f"--device URL updates the model over the link; {', '.join(clash)}: for firmware flashing, without --device"
        )
    if not args.image:
        raise SparseposeError("--device URL needs the model to send: sparsepose flash MODEL.spz --device URL --key KEY")
    image, what = _image_bytes(args.image, args.key)
    client = _client(args)
    try:
        res = U.update(client, image, confirm=not args.no_confirm, progress=not args.json and sys.stderr.isatty())
        info = client.hello()
        table = U.slots(client)
    finally:
        client.close()
    if info.model_hash != res.model_hash:
        raise SparseposeError(
            f"the device at {args.device} reports model {info.model_hash[:16]}, not {res.model_hash[:16]}"
        )
    if args.json:
        print(json.dumps({**res.to_json(), "slots": table.to_json(), "info": info.to_json()}, indent=1))
        return 0
    state = "confirmed" if res.confirmed else "on trial (not confirmed: it falls back by itself)"
    print(
        f"updated the device at {args.device}: {what}, {res.image_bytes} bytes into slot {res.slot} in "
        f"{res.seconds:.2f} s ({res.bytes_per_s / 1000:.1f} kB/s, {res.chunks} chunks, {res.repeats} repeats); "
        f"model {res.model_hash[:16]} {state}"
    )
    for line in U.describe_table(table):
        print(line)
    return 0


def info_slots(client) -> P.SlotTable | None:
    """The slot table of a device that announces model updates (INFO flags bit 0), else None."""
    from . import update as U

    info = client.info if client.info is not None else client.hello()
    return U.slots(client) if info.model_update else None


def add_flash_args(f: argparse.ArgumentParser) -> None:
    """The model-update options of ``sparsepose flash``."""
    f.add_argument(
        "--device",
        metavar="URL",
        help="update the model of the device at URL over its link (IMAGE is then a model .spz or a model.img)",
    )
    f.add_argument(
        "--key",
        metavar="KEY",
        help="--device: the private key that signs the image; --model: the public key (KEY.pub) built "
        "into the firmware",
    )
    f.add_argument("--no-confirm", action="store_true", help="--device: leave the new model on trial (it falls back)")
    f.add_argument(
        "--retries",
        type=cliargs.non_negative_int(100),
        default=2,
        help="--device: retries of an unanswered request (default 2)",
    )
    f.add_argument("--json", action="store_true", help="--device: print one JSON object")


def _cmd_slots(args: argparse.Namespace) -> int:
    """``sparsepose device slots URL [--confirm | --rollback | --factory]``: the slot table, after one op."""
    from . import update as U
    from .cli import open_client

    client = open_client(args)
    try:
        U.require_support(client)
        if args.confirm:
            table = U.slots(client)
            if not table.on_trial:
                raise SparseposeError(
                    f"no model is on trial on the device at {client.url} (active {P.SLOT_NAMES[table.active]}, "
                    f"confirmed): nothing to confirm"
                )
            table = U.confirm(client, table.active_entry.model_hash)
        elif args.rollback:
            table = U.slots(client, P.SlotOp.ROLLBACK)
        elif args.factory:
            table = U.slots(client, P.SlotOp.FACTORY)
        else:
            table = U.slots(client)
    finally:
        client.close()
    if args.json:
        print(json.dumps(table.to_json(), indent=1))
    else:
        for line in U.describe_table(table):
            print(line)
    return 0


def register_slots(dsub: argparse._SubParsersAction, link_args) -> None:
    """``sparsepose device slots``: show the slot table; confirm, roll back or go to the factory model."""
    s = dsub.add_parser(
        "slots",
        help="a device's model slots (factory, A, B); confirm or roll back a trial, or switch to the factory model",
    )
    link_args(s)
    op = s.add_mutually_exclusive_group()
    op.add_argument("--confirm", action="store_true", help="confirm the model on trial (after your own checks)")
    op.add_argument("--rollback", action="store_true", help="end the trial now: back to its fallback")
    op.add_argument("--factory", action="store_true", help="make the factory model active (confirmed)")
    s.add_argument("--json", action="store_true")
    s.set_defaults(func=_cmd_slots)
