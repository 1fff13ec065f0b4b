"""The one Python wrapper around the firmware Makefile, and the one place that starts a board's emulator.

* :func:`make` runs ``make -C firmware TARGET=<board> APP=<app> ...`` (tests, budget, bench and the
  emulated devices of ``host/emulator.py`` all build through it);
* :func:`board_info` reads a board's description, ``firmware/ports/<board>/board.mk``, through
  ``make -s TARGET=<board> board-info`` (so make and Python read the same file, and make's own
  expansion applies);
* :func:`qemu_command` is the qemu command line of an emulated board, from that description: the
  Makefile's ``run`` target calls it too (``python3 -m sparsepose.codegen.build run --target B IMAGE``).
"""

from __future__ import annotations

import argparse
import functools
import json
import shlex
import shutil
import subprocess
import sys
from dataclasses import dataclass
from pathlib import Path

from sparsepose.core.errors import SparseposeError

FIRMWARE_DIR = Path(__file__).resolve().parents[1] / "firmware"
QEMU = "qemu-system-arm"
ARM_GCC = "arm-none-eabi-gcc"
CROSS_PREFIX = "arm-none-eabi-"


@dataclass(frozen=True)
class Board:
    """A board's description (``ports/<name>/board.mk``); see docs/firmware.md for the fields."""

    name: str
    description: str
    kind: str  # "host" (native binary) or "cross" (arm-none-eabi ELF image)
    core: str
    isa: str
    cpu_flags: str
    float_abi: str
    fpu: str
    cycle_unit: str  # "us" (host) or "cpu"
    cpu_hz: int
    flash_origin: int
    flash_size: int
    ram_origin: int
    ram_size: int
    ldscript: str
    links: tuple[str, ...]
    uart: str
    qemu_machine: str
    qemu_args: tuple[str, ...]
    probe_target: str

    @property
    def emulated(self) -> bool:
        """True when qemu runs it (the host board runs natively)."""
        return bool(self.qemu_machine)

    def image(self, app: str, build_dir: Path) -> Path:
        """The program make writes for ``app`` (host: the binary; board: the ELF)."""
        name = Path(app).name
        return Path(build_dir) / (name if self.kind == "host" else f"{name}.elf")


def firmware_dir() -> Path:
    if not (FIRMWARE_DIR / "Makefile").exists():
        raise SparseposeError(f"firmware sources not found at {FIRMWARE_DIR} (run from a source checkout)")
    return FIRMWARE_DIR


def boards() -> tuple[str, ...]:
    """Every board: the folders of ``firmware/ports`` with a ``board.mk``."""
    return tuple(sorted(p.parent.name for p in (FIRMWARE_DIR / "ports").glob("*/board.mk")))


def emulated_boards() -> tuple[str, ...]:
    """``host`` and every board qemu emulates (what ``sparsepose device start --target`` takes)."""
    return tuple(b for b in boards() if b == "host" or board_info(b).emulated)


def _int(text: str, field: str, name: str) -> int:
    try:
        return int(text, 0) if text else 0
    except ValueError:
        raise SparseposeError(f"ports/{name}/board.mk: BOARD_{field} = {text!r} is not a number") from None


@functools.cache
def board_info(name: str) -> Board:
    """The board description, as make reads it (``make -s TARGET=name board-info``)."""
    if name not in boards():
        raise SparseposeError(f"unknown board {name!r}; boards are: {', '.join(boards())}")
    _need("make")
    cmd = ["make", "-s", "--no-print-directory", "-C", str(firmware_dir()), f"TARGET={name}", "board-info"]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=60)
    try:
        raw = json.loads(res.stdout.strip().splitlines()[-1]) if res.returncode == 0 else None
    except (json.JSONDecodeError, IndexError):
        raw = None
    if not isinstance(raw, dict):
        raise SparseposeError(f"cannot read ports/{name}/board.mk ({' '.join(cmd)}):\n{res.stdout}{res.stderr}")
    f = {k.lower(): str(v) for k, v in raw.items()}
    kind = f.get("kind", "")
    if kind not in ("host", "cross"):
        raise SparseposeError(f"ports/{name}/board.mk: BOARD_KIND must be host or cross, not {kind!r}")
    return Board(
        name=f["name"],
        description=f.get("description", ""),
        kind=kind,
        core=f.get("core", ""),
        isa=f.get("isa", ""),
        cpu_flags=f.get("cpu_flags", ""),
        float_abi=f.get("float_abi", ""),
        fpu=f.get("fpu", ""),
        cycle_unit=f.get("cycle_unit", ""),
        cpu_hz=_int(f.get("cpu_hz", ""), "CPU_HZ", name),
        flash_origin=_int(f.get("flash_origin", ""), "FLASH_ORIGIN", name),
        flash_size=_int(f.get("flash_size", ""), "FLASH_SIZE", name),
        ram_origin=_int(f.get("ram_origin", ""), "RAM_ORIGIN", name),
        ram_size=_int(f.get("ram_size", ""), "RAM_SIZE", name),
        ldscript=f.get("ldscript", ""),
        links=tuple(f.get("links", "").split()),
        uart=f.get("uart", ""),
        qemu_machine=f.get("qemu_machine", ""),
        qemu_args=tuple(shlex.split(f.get("qemu_args", ""))),
        probe_target=f.get("probe_target", ""),
    )


def _need(*tools: str) -> None:
    missing = [t for t in tools if shutil.which(t) is None]
    if missing:
        raise SparseposeError(
            f"{', '.join(missing)} not installed (see .ci/setup: apt-get install make gcc "
            "gcc-arm-none-eabi libnewlib-arm-none-eabi qemu-system-arm)"
        )


def check_tools(board: Board, run: bool = False) -> None:
    """Raise naming what is missing to build (and, with ``run``, to emulate) ``board``."""
    tools = ["make", "gcc"] if board.kind == "host" else ["make", ARM_GCC]
    if run and board.kind != "host":
        if not board.emulated:
            raise SparseposeError(
                f"board {board.name} is not emulated (no BOARD_QEMU_MACHINE); flash it instead "
                "(sparsepose flash) or pick one of: " + ", ".join(emulated_boards())
            )
        tools.append(QEMU)
    _need(*tools)


def have_arm_toolchain() -> bool:
    return shutil.which(ARM_GCC) is not None and shutil.which(QEMU) is not None


def make(
    target: str,
    app: str,
    build_dir: Path,
    model_dir: Path | None = None,
    options: dict | None = None,
    timeout: float = 600,
) -> Path:
    """``make -C firmware TARGET=.. APP=.. MODEL_DIR=.. BUILD=.. K=V...``; returns the program path
    (host binary, board ELF, or ``lib<app>.so`` for an ``APP_KIND := shared`` app)."""
    board = board_info(target)
    check_tools(board)
    if options and "HOST_CC" in options:
        _need(str(options["HOST_CC"]))
    cmd = ["make", "-s", "-j2", "-C", str(firmware_dir()), f"TARGET={target}", f"APP={app}", f"BUILD={build_dir}"]
    if model_dir is not None:
        cmd.append(f"MODEL_DIR={model_dir}")
    cmd += [f"{key}={value}" for key, value in (options or {}).items()]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if res.returncode != 0:
        raise SparseposeError(f"firmware build failed ({' '.join(cmd)}):\n{res.stdout}{res.stderr[-4000:]}")
    shared = Path(build_dir) / f"lib{Path(app).name}.so"
    out = shared if shared.exists() and board.kind == "host" else board.image(app, build_dir)
    if not out.exists():
        raise SparseposeError(f"the firmware build did not produce {out}")
    return out


def pubkey_options(pubkey: str | Path | None) -> dict[str, str]:
    """The make options that build the Ed25519 public key ``pubkey`` (``KEY.pub``) into the
    firmware, ``PUBKEY=<absolute path>`` (the key is checked first: a missing file or another key
    type is an error here, not in make); ``{}`` without a key."""
    if pubkey is None:
        return {}
    from sparsepose.core.keys import public_raw

    public_raw(pubkey)  # raises SparseposeError naming the file and what is wrong with it
    return {"PUBKEY": str(Path(pubkey).resolve())}


def qemu_command(
    board: Board | str,
    image: str | Path,
    serial: str = "stdio",
    halted: bool = False,
    gdb_port: int | None = None,
    wall_clock: bool = False,
    monitor: str = "none",
) -> list[str]:
    """The command that runs ``image`` on the emulated ``board``, its first UART on ``serial``
    (a qemu chardev: ``stdio``, ``tcp:127.0.0.1:PORT,server=on,wait=on``, ...). ``halted``: start
    with the CPU stopped (``-S``); ``gdb_port``: qemu's GDB stub on 127.0.0.1:PORT. An empty image
    (``""``) starts the board with nothing loaded (to be flashed over GDB).

    ``wall_clock``: drop the board's ``-icount`` so that the virtual clock (SysTick, the device's
    milliseconds) follows wall time, as a peer on the link expects of ISO-TP's STmin, N_Cr and N_Bs;
    ``-icount shift=0`` (one instruction per virtual ns) stays for cycle and budget measurements,
    where time must count instructions (docs/budget.md).

    ``monitor``: a chardev for qemu's human monitor (``unix:PATH,server=on,wait=off``), e.g. for
    ``system_reset`` (a reboot that keeps RAM, so the qemu boards' flash store, docs/hub.md) or
    ``pmemsave``; ``none`` by default."""
    b = board_info(board) if isinstance(board, str) else board
    if not b.emulated:
        raise SparseposeError(f"board {b.name} has no qemu machine (BOARD_QEMU_MACHINE in its board.mk)")
    args = list(b.qemu_args)
    while wall_clock and "-icount" in args:
        i = args.index("-icount")
        del args[i : i + 2]
    cmd = [QEMU, "-M", b.qemu_machine, "-display", "none", "-monitor", monitor, "-nodefaults", "-serial", serial, *args]
    if halted:
        cmd.append("-S")
    if gdb_port is not None:
        cmd += ["-gdb", f"tcp:127.0.0.1:{gdb_port}"]
    if str(image):
        cmd += ["-kernel", str(image)]
    return cmd


def run(target: str, binary: Path, timeout: float = 300) -> tuple[int, str]:
    """Run a host binary, or a board image under its emulator; (exit code, stdout + stderr)."""
    board = board_info(target)
    if board.kind == "host":
        cmd = [str(binary)]
    else:
        check_tools(board, run=True)
        cmd = qemu_command(board, binary)
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired as exc:
        raise SparseposeError(f"{' '.join(cmd)} did not finish within {timeout:.0f} s") from exc
    return res.returncode, res.stdout + res.stderr


def parse_kv(line: str) -> dict[str, str]:
    """``name k1=v1 k2=v2`` → {'k1': 'v1', ...}."""
    return dict(part.split("=", 1) for part in line.split()[1:] if "=" in part)


def main(argv: list[str] | None = None) -> int:
    """``python3 -m sparsepose.codegen.build run --target BOARD IMAGE`` (the Makefile's ``run``):
    the board's emulator with the UART on this terminal; exits with the program's status."""
    p = argparse.ArgumentParser(prog="python3 -m sparsepose.codegen.build")
    sub = p.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run an image on its board (host binary or the board's qemu machine)")
    r.add_argument("--target", required=True)
    r.add_argument("image")
    args = p.parse_args(argv)
    try:
        board = board_info(args.target)
        check_tools(board, run=True)
        cmd = [args.image] if board.kind == "host" else qemu_command(board, args.image)
    except SparseposeError as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return subprocess.run(cmd).returncode


if __name__ == "__main__":
    sys.exit(main())
