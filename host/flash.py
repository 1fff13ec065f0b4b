"""``sparsepose flash``: write a firmware image to a board, check it, start it (docs/flashing.md).

Two ways to the chip, after the image checks of :mod:`sparsepose.host.image`:

* ``--gdb HOST:PORT``: the GDB remote protocol through ``gdb-multiarch`` (qemu's ``-gdb`` stub,
  OpenOCD, pyocd gdbserver, SEGGER's J-Link GDB server): ``load`` (ELF) or ``restore`` (HEX/bin
  segments), ``compare-sections`` for an ELF, then every segment read back (``dump binary memory``)
  and compared here byte for byte, then the server's reset command (``--gdb-server``) and detach.
* ``--probe``: pyocd's Python API (CMSIS-DAP, ST-Link, J-Link probes), the target from the board's
  ``BOARD_PROBE_TARGET``: erase, program, read back and compare, reset.

``--model M --board B [--key KEY.pub]`` first runs codegen and builds the device app for the board
(with the public key that signs model updates built in); ``--verify URL`` then checks the device's
model signature and runs ``sparsepose verify``; ``--dry-run`` checks the image and prints the steps
without writing anything.

``sparsepose flash MODEL.spz --device URL --key KEY`` is the other path: no firmware is written, the
model goes over the link into a flash slot (:mod:`sparsepose.host.update_cli`).
"""

from __future__ import annotations

import argparse
import shutil
import subprocess
import sys
import tempfile
from pathlib import Path

from sparsepose.core.errors import SparseposeError

from .image import Image, load_image

GDB = "gdb-multiarch"
#: how each GDB server resets and runs the target after loading
RESET_COMMANDS = {
    "qemu": "monitor system_reset",
    "openocd": "monitor reset run",
    "pyocd": "monitor reset",
    "jlink": "monitor reset",
}


def parse_gdb_address(text: str) -> tuple[str, int]:
    """``HOST:PORT`` or ``gdb://HOST:PORT`` -> (host, port)."""
    addr = text[len("gdb://") :] if text.startswith("gdb://") else text
    host, sep, port = addr.rpartition(":")
    if not sep or not port.isdigit() or not 0 < int(port) < 65536:
        raise SparseposeError(f"--gdb {text!r}: expected HOST:PORT (e.g. 127.0.0.1:3333)")
    return host or "127.0.0.1", int(port)


def gdb_commands(
    image: Image, elf: bool, server: str, readback: list[tuple[Path, int, int]], segment_files: list[tuple[Path, int]]
) -> list[str]:
    """The gdb -batch command list: connect, write, compare, read back, reset, detach."""
    cmds = ["set confirm off", "set pagination off"]
    if elf:
        cmds += ["load", "compare-sections"]
    else:
        cmds += [f"restore {path} binary 0x{addr:x}" for path, addr in segment_files]
    cmds += [f"dump binary memory {path} 0x{start:x} 0x{end:x}" for path, start, end in readback]
    cmds += [RESET_COMMANDS[server], "detach"]
    return cmds


def flash_gdb(
    image: Image, address: str, server: str = "qemu", timeout: float = 120.0, dry_run: bool = False
) -> list[str]:
    """Write ``image`` through the GDB server at ``address``; returns the log lines."""
    if server not in RESET_COMMANDS:
        raise SparseposeError(f"--gdb-server {server!r}: use one of {', '.join(RESET_COMMANDS)}")
    host, port = parse_gdb_address(address)
    with tempfile.TemporaryDirectory(prefix="sparsepose-flash-") as tmp:
        work = Path(tmp)
        segment_files = []
        readback = []
        for i, (addr, data) in enumerate(image.segments):
            seg = work / f"seg{i}.bin"
            seg.write_bytes(data)
            segment_files.append((seg, addr))
            readback.append((work / f"back{i}.bin", addr, addr + len(data)))
        cmds = gdb_commands(image, image.format == "elf", server, readback, segment_files)
        argv = [GDB, "-nx", "-batch", "-ex", f"target remote {host}:{port}"]
        for c in cmds:
            argv += ["-ex", c]
        if image.format == "elf":
            argv.append(str(image.path))
        if dry_run:
            return ["would run: " + " ".join(argv)]
        if shutil.which(GDB) is None:
            raise SparseposeError(f"{GDB} is not installed (apt-get install gdb-multiarch; .ci/setup does)")
        try:
            res = subprocess.run(argv, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
        except subprocess.TimeoutExpired:
            raise SparseposeError(
                f"{GDB} did not finish within {timeout:g} s (is a GDB server at {host}:{port}?)"
            ) from None
        out = (res.stdout + res.stderr).strip()
        if res.returncode != 0 or "Connection refused" in out or "Connection timed out" in out:
            raise SparseposeError(f"flashing through the GDB server at {host}:{port} failed:\n{out[-2000:]}")
        if image.format == "elf" and ("MIS-MATCHED" in out or "matched" not in out):
            raise SparseposeError(f"compare-sections after load did not match:\n{out[-2000:]}")
        for (path, start, end), (_, data) in zip(readback, image.segments, strict=True):
            back = path.read_bytes() if path.exists() else b""
            if back != data:
                pairs = enumerate(zip(back, data, strict=False))
                bad = next((i for i, (a, b) in pairs if a != b), min(len(back), len(data)))
                raise SparseposeError(
                    f"read-back of 0x{start:08x}..0x{end:08x} differs from {image.path} at "
                    f"0x{start + bad:08x} (flash not written?)"
                )
    return [line for line in out.splitlines() if line.strip()] + [
        f"read back {image.size} bytes in {len(image.segments)} segment(s): identical"
    ]


def flash_probe(
    image: Image, probe_target: str, board_name: str, dry_run: bool = False, unique_id: str | None = None
) -> list[str]:
    """Erase, program, read back and reset through a debug probe (pyocd)."""
    if not probe_target:
        raise SparseposeError(
            f"board {board_name} names no debug-probe target (BOARD_PROBE_TARGET in its "
            "board.mk); it is flashed through --gdb only"
        )
    plan = [
        f"pyocd: target {probe_target}: erase the sectors of 0x{image.start:08x}..0x{image.end:08x}, "
        f"program {image.size} bytes, read back, reset"
    ]
    if dry_run:
        return ["would run: " + plan[0]]
    try:
        from pyocd.core.helpers import ConnectHelper
        from pyocd.flash.file_programmer import FileProgrammer
    except ImportError:
        raise SparseposeError("--probe needs pyocd (pip install pyocd)") from None
    probes = ConnectHelper.get_all_connected_probes(blocking=False, unique_id=unique_id)
    if not probes:
        raise SparseposeError(
            "no debug probe found: pyocd searched USB for CMSIS-DAP (v1 HID and v2 bulk), "
            "ST-Link and J-Link probes"
            + (f" with id {unique_id}" if unique_id else "")
            + "; connect one (check permissions: udev rules) or use --gdb HOST:PORT"
        )
    if len(probes) > 1 and unique_id is None:
        ids = ", ".join(p.unique_id for p in probes)
        raise SparseposeError(f"{len(probes)} debug probes attached ({ids}); pick one with --probe-id")
    session = ConnectHelper.session_with_chosen_probe(
        unique_id=probes[0].unique_id, target_override=probe_target, blocking=False, options={"frequency": 4000000}
    )
    if session is None:
        raise SparseposeError(f"could not open the debug probe {probes[0].unique_id}")
    log = list(plan)
    with session:
        target = session.board.target
        programmer = FileProgrammer(session, chip_erase="sector")
        for addr, data in image.segments:
            programmer.program(list(data), base_address=addr, file_format="bin")
        for addr, data in image.segments:
            back = bytes(target.read_memory_block8(addr, len(data)))
            if back != data:
                raise SparseposeError(f"read-back of 0x{addr:08x} (+{len(data)} bytes) differs from {image.path}")
        target.reset()
    log.append(f"read back {image.size} bytes: identical; reset")
    return log


# ------------------------------------------------------------------------------ the command
def _board(name: str | None):
    from sparsepose.codegen import build

    if not name:
        raise SparseposeError(
            "--board is required (the board the image is for: "
            + ", ".join(b for b in build.boards() if b != "host")
            + ")"
        )
    return build.board_info(name)


def _verify_after(args: argparse.Namespace, model_path: str | None) -> int:
    """--verify URL: the device's model signature, then ``sparsepose verify`` (parsed by the real
    parser, so that every verify option keeps its default)."""
    from sparsepose.cli import build_parser
    from sparsepose.core.modelfile import load_model

    from .cli import open_client

    if not model_path:
        raise SparseposeError("--verify needs --model (the model the device must carry)")
    model = load_model(model_path)
    argv = [
        "verify",
        args.verify,
        "--model",
        str(model_path),
        "--frames",
        str(args.frames),
        "--timeout",
        str(args.timeout),
    ] + (["--data", str(args.data)] if args.data else [])
    vargs = build_parser().parse_args(argv)
    client = open_client(vargs)
    try:
        info = client.hello().to_json()
    finally:
        client.close()
    if info["model_hash"] != model.content_hash:
        raise SparseposeError(
            f"the device at {args.verify} carries model {info['model_hash'][:16]}, not "
            f"{model.content_hash[:16]} ({model_path})"
        )
    print(f"device at {args.verify}: {info['build_target']}, model {info['model_hash'][:16]} (matches)")
    return int(vargs.func(vargs) or 0)


def cmd_flash(args: argparse.Namespace) -> int:
    from . import emulator

    if args.device:
        from .update_cli import cmd_flash_device

        return cmd_flash_device(args)
    if args.no_confirm or args.json:
        raise SparseposeError("--no-confirm and --json are for a model update over the link (--device URL)")
    if args.key and not args.model:
        raise SparseposeError(
            "--key: with --model, the public key built into the firmware; with --device, the key that signs"
        )
    board = _board(args.board)
    if bool(args.image) == bool(args.model):
        raise SparseposeError("give an IMAGE or --model MODEL.spz (which builds the device firmware), not both")
    if bool(args.gdb) == bool(args.probe):
        raise SparseposeError("choose how to reach the board: --gdb HOST:PORT or --probe")
    if args.model:
        image_path = emulator.build_device(args.model, board.name, args.build_dir, pubkey=args.key)
        print(f"built {image_path}")
    else:
        image_path = Path(args.image)
    address = int(args.address, 0) if args.address else None
    image = load_image(image_path, board, fmt=args.format, address=address)
    print(
        f"image {image.path}: {image.format}, {image.size} bytes in {len(image.segments)} segment(s) at "
        f"0x{image.start:08x}..0x{image.end:08x}"
        + (f", {image.arch}" if image.arch else "")
        + f"; fits board {board.name} (flash {board.flash_size // 1024} KB at 0x{board.flash_origin:08x})"
    )
    if args.gdb:
        log = flash_gdb(image, args.gdb, args.gdb_server, dry_run=args.dry_run)
    else:
        log = flash_probe(image, board.probe_target, board.name, dry_run=args.dry_run, unique_id=args.probe_id)
    for line in log:
        print(f"  {line}")
    if args.dry_run:
        if args.verify:
            print(f"would verify: {args.verify} against {args.model}")
        return 0
    print(f"flashed {board.name}")
    if args.verify:
        return _verify_after(args, args.model)
    return 0


def cmd_start_empty(args: argparse.Namespace) -> int:
    """``sparsepose device start --target BOARD --empty``: print the GDB and UART URLs, run until stopped."""
    import signal

    from . import emulator

    if args.model:
        raise SparseposeError(
            "--empty starts the board with nothing in flash; flash the model's firmware with "
            "`sparsepose flash --model M --board B --gdb ...` instead of --model here"
        )
    dev = emulator.start_empty(args.target, port=args.port)
    gdb_url = dev.gdb_url or ""
    print(gdb_url, flush=True)
    print(dev.url, flush=True)
    print(
        f"board {args.target} halted with empty flash; flash it with `sparsepose flash IMAGE --board "
        f"{args.target} --gdb {gdb_url[len('gdb://') :]}`; Ctrl-C stops it",
        file=sys.stderr,
        flush=True,
    )
    stop = {"now": False}
    signal.signal(signal.SIGTERM, lambda *_: stop.update(now=True))
    try:
        while not stop["now"] and dev.alive():
            try:
                dev.process.wait(timeout=0.2)
            except subprocess.TimeoutExpired:
                continue
    except KeyboardInterrupt:
        pass
    finally:
        code = dev.process.poll()
        dev.stop()
        print("device stopped", file=sys.stderr)
    if code is not None and not stop["now"]:
        raise SparseposeError(f"the emulated board exited by itself with code {code}")
    return 0


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``sparsepose flash`` to the ``sparsepose`` parser."""
    from .update_cli import add_flash_args

    f = sub.add_parser(
        "flash",
        help="write a firmware image (or a model's device firmware) to a board and check it; "
        "with --device, update a device's model over its link",
    )
    f.add_argument(
        "image",
        nargs="?",
        help="ELF, Intel HEX or raw .bin image (checked against the board first); with --device: the model "
        "(.spz, or a model.img)",
    )
    f.add_argument("--board", help="the board (firmware/ports/<board>/board.mk)")
    f.add_argument("--model", help="build the device firmware for this model (.spz) and the board, then flash it")
    f.add_argument("--gdb", metavar="HOST:PORT", help="through a GDB server (qemu -gdb, OpenOCD, pyocd, J-Link)")
    f.add_argument(
        "--gdb-server",
        choices=sorted(RESET_COMMANDS),
        default="qemu",
        help="the GDB server's kind, for its reset command (default qemu)",
    )
    f.add_argument("--probe", action="store_true", help="through a debug probe with pyocd (CMSIS-DAP, ST-Link, J-Link)")
    f.add_argument("--probe-id", help="--probe: the probe's unique id when several are attached")
    f.add_argument("--format", choices=("elf", "hex", "bin"), help="image format (default: from the content)")
    f.add_argument("--address", help="raw .bin: load address (default the board's flash origin)")
    f.add_argument("--verify", metavar="URL", help="afterwards: check the model signature at URL and run verify")
    f.add_argument("--data", help="--verify: dataset (.spd) to take test frames from (default synthetic)")
    f.add_argument("--frames", type=int, default=50, help="--verify: test frames (default 50)")
    f.add_argument("--timeout", type=float, default=3.0, help="--verify, --device: seconds per reply (default 3)")
    f.add_argument("--build-dir", help="--model: where builds go (default $TMPDIR/sparsepose-device)")
    f.add_argument("--dry-run", action="store_true", help="check the image and print the steps; write nothing")
    add_flash_args(f)
    f.set_defaults(func=cmd_flash)
