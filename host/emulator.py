"""Emulated devices: build the device app for a model (codegen + the firmware Makefile) and run it.

* ``host``: the native binary, on a pseudo-terminal (serial link) or a TCP port on 127.0.0.1;
* every emulated board (``firmware/ports/<board>/board.mk`` with a qemu machine, e.g. ``mps2-an386``):
  its image under qemu (the command line of :func:`sparsepose.codegen.build.qemu_command`) with
  the UART on a TCP server socket on 127.0.0.1 (Nagle off, as on the host links; the CPU starts
  with qemu and gets :data:`BOOT_S` to boot before a host connects), behind qemu's 32-byte
  receive buffer (:func:`uart_socket`), its threads on one CPU (:func:`pin_to_one_cpu`).

Building goes through the one make wrapper, :func:`sparsepose.codegen.build.make`.

``--link can`` makes the device speak SLCAN + ISO-TP on the same line (docs/protocol.md 5.2).
"""

from __future__ import annotations

import os
import selectors
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from sparsepose.codegen import build
from sparsepose.core.errors import SparseposeError

#: How long an emulated board is given to boot (reset to its UART enabled) before a host connects.
BOOT_S = 0.2
TARGETS = build.boards()  # --target choices; start_device checks that a board is emulated
LINKS = ("serial", "can")


def default_build_root() -> Path:
    return Path(os.environ.get("SPARSEPOSE_BUILD_DIR", Path(tempfile.gettempdir()) / "sparsepose-device"))


def check_toolchain(target: str) -> None:
    """Raise SparseposeError naming what is missing to build and run ``target``."""
    if target not in build.boards():
        raise SparseposeError(f"unknown --target {target!r}; use one of {', '.join(build.emulated_boards())}")
    build.check_tools(build.board_info(target), run=True)


def _make_options(extra_make: tuple[str, ...]) -> dict[str, str]:
    opts = {}
    for item in extra_make:
        key, sep, value = item.partition("=")
        if not sep or not key:
            raise SparseposeError(f"make option {item!r} is not KEY=VALUE")
        opts[key] = value
    return opts


def build_device(
    model_path: str | Path,
    target: str,
    build_root: str | Path | None = None,
    extra_make: tuple[str, ...] = (),
    pubkey: str | Path | None = None,
) -> Path:
    """Codegen the model (once per model hash) and make the device app; returns the binary/image.

    ``pubkey``: the Ed25519 public key (``KEY.pub``) model updates must be signed with, built in
    through make's ``PUBKEY=`` (:func:`sparsepose.codegen.build.pubkey_options`); each key gets its
    own build folder (named by the key's first bytes), so builds with and without a key coexist."""
    from sparsepose.core.modelfile import load_model

    check_toolchain(target)
    options = {**_make_options(extra_make), **build.pubkey_options(pubkey)}
    model = load_model(model_path)
    root = Path(build_root) if build_root else default_build_root()
    key = model.content_hash[:16]
    model_dir = root / key / "model"
    _codegen_into(model, model_path, model_dir)
    parts = [a.replace("=", "") for a in extra_make]
    if pubkey is not None:
        from sparsepose.core.keys import public_raw

        parts.append("key" + public_raw(pubkey)[:6].hex())
    suffix = "-".join(parts)
    out_dir = root / key / (f"{target}-device" + (f"-{suffix}" if suffix else ""))
    return build.make(target, "device", out_dir, model_dir, options)


def codegen_model(model_path: str | Path, model_dir: str | Path) -> Path:
    """``sparsepose codegen MODEL --out MODEL_DIR``, rewriting only files that changed."""
    from sparsepose.core.modelfile import load_model

    _codegen_into(load_model(model_path), model_path, Path(model_dir))
    return Path(model_dir)


def _codegen_into(model, model_path: str | Path, model_dir: Path) -> None:
    """Run codegen into a scratch folder and copy only files that changed (keeps make incremental,
    and a newer codegen always wins over an older build)."""
    from sparsepose.codegen.codegen import generate

    model_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(dir=model_dir.parent) as tmp:
        files = generate(model, tmp, overwrite=True, command=f"sparsepose codegen {model_path} --out {model_dir}")
        for f in files:
            dst = model_dir / f.name
            if not dst.exists() or dst.read_bytes() != f.read_bytes():
                os.replace(f, dst)


def free_port() -> int:
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return int(s.getsockname()[1])


@dataclass
class EmulatedDevice:
    """A running emulated device; ``url`` is what ``sparsepose verify``/``device info`` take."""

    process: subprocess.Popen
    url: str
    target: str
    link: str
    log_path: Path | None = None
    gdb_url: str | None = None  # an empty board started halted (start_empty): its GDB stub

    @property
    def serial_url(self) -> str:
        """The underlying serial line (for CAN: the SLCAN channel)."""
        return self.url.split("/", 3)[3] if self.url.startswith("can://") else self.url

    def alive(self) -> bool:
        return self.process.poll() is None

    def stop(self, timeout: float = 5.0) -> None:
        if self.process.poll() is None:
            self.process.terminate()
            try:
                self.process.wait(timeout=timeout)
            except subprocess.TimeoutExpired:
                self.process.kill()
                self.process.wait(timeout=timeout)
        for stream in (self.process.stdout, self.process.stderr):
            if stream is not None:
                stream.close()

    def __enter__(self) -> EmulatedDevice:
        return self

    def __exit__(self, *exc: object) -> None:
        self.stop()


def _read_url(proc: subprocess.Popen, timeout: float) -> str:
    """The host binary prints 'sparsepose-device: URL link=...' on stderr."""
    assert proc.stderr is not None
    sel = selectors.DefaultSelector()
    sel.register(proc.stderr, selectors.EVENT_READ)
    deadline = time.monotonic() + timeout
    buf = b""
    while time.monotonic() < deadline:
        if proc.poll() is not None:
            rest = proc.stderr.read() or b""
            raise SparseposeError(f"the device exited with code {proc.returncode}: {(buf + rest).decode()[-500:]}")
        if sel.select(timeout=0.1):
            chunk = os.read(proc.stderr.fileno(), 4096)
            buf += chunk
            for line in buf.decode(errors="replace").splitlines():
                if line.startswith("sparsepose-device: ") and " link=" in line:
                    return line.split()[1]
    raise SparseposeError(f"the device did not report its link within {timeout:g} s")


def start_device(
    binary: str | Path,
    target: str,
    link: str = "serial",
    tcp: bool = False,
    port: int | None = None,
    timeout: float = 10.0,
    can_rx_id: int | None = None,
    can_tx_id: int | None = None,
    pin: bool = True,
    rx_buffer: bool = True,
    qemu_extra: tuple[str, ...] = (),
    monitor: str = "none",
) -> EmulatedDevice:
    """Start a built device. Host: pty (default) or TCP; an emulated board: qemu with the UART on TCP.

    ``pin``: an emulated board's qemu threads are put on one CPU (:func:`pin_to_one_cpu`, which
    says why); ``rx_buffer``: its UART socket is read through qemu's receive buffer
    (:func:`uart_socket`). ``False`` gives the plain set-up (for the before/after of
    bench/bench_stream.py). ``qemu_extra``: more qemu options (e.g. a ``-device loader`` that puts a
    saved flash store back); ``monitor``: qemu's monitor chardev (:func:`sparsepose.codegen.build.qemu_command`).

    ``can_rx_id``/``can_tx_id`` are the ISO-TP identifiers the *device* receives and sends on
    (defaults 0x6A0/0x6A8; host build only). The device runs in its own process group, so a Ctrl-C
    in the terminal reaches only the caller, which stops it (:meth:`EmulatedDevice.stop`); the host
    binary also exits by itself when its starter dies (``--exit-with-parent``).
    """
    if link not in LINKS:
        raise SparseposeError(f"unknown --link {link!r}; use serial or can")
    check_toolchain(target)
    ids: list[str] = []
    for flag, value in (("--can-rx-id", can_rx_id), ("--can-tx-id", can_tx_id)):
        if value is None:
            continue
        if not 0 <= value <= 0x7FF:
            raise SparseposeError(f"{flag} 0x{value:x} is not an 11-bit CAN identifier")
        ids += [flag, f"0x{value:03X}"]
    board = build.board_info(target)
    if ids and board.kind != "host":
        raise SparseposeError(
            f"target {target} uses the fixed ISO-TP ids 0x6A0/0x6A8; --can-rx-id/--can-tx-id are for --target host"
        )
    if (0x6A0 if can_rx_id is None else can_rx_id) == (0x6A8 if can_tx_id is None else can_tx_id):
        raise SparseposeError("the device's --can-rx-id and --can-tx-id must differ")
    if board.kind == "host":
        args = [str(binary), "--link", link, *ids, "--exit-with-parent"] + (
            ["--tcp", str(port or 0)] if tcp else ["--pty"]
        )
        proc = subprocess.Popen(
            args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
        )
        try:
            serial_url = _read_url(proc, timeout)
        except BaseException:
            proc.kill()
            proc.wait()
            raise
    else:
        port = port or free_port()
        # wait=off: the CPU starts with qemu, not when the host connects. Emulated UARTs drop what
        # arrives before the driver enables the receiver (qemu's STM32 USART does), so the guest
        # must have booted before the first request; BOOT_S below gives it that head start.
        serial, extra = uart_socket(port, rx_buffer)
        # device time = wall time on a link (-icount is for budgets)
        args = build.qemu_command(board, binary, serial=serial, wall_clock=True, monitor=monitor) + extra
        args += list(qemu_extra)
        proc = subprocess.Popen(
            args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
        )
        serial_url = f"socket://127.0.0.1:{port}"
        deadline = time.monotonic() + timeout
        while True:  # poll for the socket
            if proc.poll() is not None:
                err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
                raise SparseposeError(f"qemu exited with code {proc.returncode}: {err[-500:]}")
            if _listening(port):
                break
            if time.monotonic() > deadline:
                proc.kill()
                proc.wait()
                raise SparseposeError(f"qemu did not open 127.0.0.1:{port} within {timeout:g} s")
            time.sleep(0.05)
        if pin:
            pin_to_one_cpu(proc.pid)
        time.sleep(BOOT_S)
    url = f"can://slcan/{serial_url}" if link == "can" else serial_url
    return EmulatedDevice(proc, url, target, link)


def uart_socket(port: int, rx_buffer: bool = True) -> tuple[str, list[str]]:
    """The ``-serial`` value and the extra qemu options for a board's UART on a TCP server socket
    on 127.0.0.1:``port`` (``wait=off``, ``nodelay=on``).

    ``rx_buffer``: the socket is a ``mux=on`` chardev, the UART its only user (``-serial
    chardev:ID``). Why: the CMSDK UART and the STM32 USART take one byte at a time (their
    ``can_receive`` is 1 while the RX register is empty), so on a plain socket qemu's main loop
    reads one byte, waits until the guest has read it and only then polls the socket again: a
    thread hand-off per byte. The mux keeps a 32-byte buffer (MUX_BUFFER_SIZE) that the main loop
    fills on its own, and refills the UART from it in the guest's own read of the data register
    (``mux_chr_accept_input``), so a burst of bytes reaches the guest without waiting on the main
    loop between them. ``-echr 256`` turns the mux's escape character (Ctrl-A, then ``x`` quits
    qemu) off: a received byte (0..255) never equals 256, and a COBS frame holds 0x01 bytes."""
    options = "server=on,wait=off,nodelay=on"
    if not rx_buffer:
        return f"tcp:127.0.0.1:{port},{options}", []
    chardev = f"socket,id=sp-uart,host=127.0.0.1,port={port},{options},mux=on"
    return "chardev:sp-uart", ["-chardev", chardev, "-echr", "256"]


def pin_to_one_cpu(pid: int) -> int | None:
    """Put every thread of process ``pid`` (a qemu link device) on one CPU; returns it, or None
    where there is nothing to choose (one CPU allowed, or no ``sched_setaffinity``).

    Why: qemu's UART models take one received byte at a time (the CMSDK UART and the STM32 USART
    have a one-byte RX register), so every byte the host sends is handed from qemu's main loop
    thread (which reads it from the socket) to the vCPU thread (which reads the data register and
    so asks for the next byte) and back: two thread wake-ups per byte, about 110 bytes per raw-CAN
    pose and 190 per ISO-TP STREAM_FRAME. On two CPUs each hand-off can be a cross-CPU wake-up
    (in a VM an inter-processor interrupt, and a wait for a halted CPU), and under load the
    device fell behind the 60 Hz stream. On one CPU a hand-off is a local context switch. The CPU
    is the one qemu's main thread last ran on, so that devices started side by side spread out.
    Threads qemu starts later inherit the affinity of the thread that starts them."""
    if not hasattr(os, "sched_setaffinity"):
        return None
    try:
        allowed = os.sched_getaffinity(pid)
        if len(allowed) < 2:
            return None
        with open(f"/proc/{pid}/stat") as fh:
            last = int(fh.read().rsplit(")", 1)[1].split()[36])  # field 39, "processor"
        cpu = last if last in allowed else min(allowed)
        for tid in os.listdir(f"/proc/{pid}/task"):
            os.sched_setaffinity(int(tid), {cpu})
    except (OSError, ValueError, IndexError):
        return None  # the process ended, or /proc is not Linux's: run unpinned
    return cpu


def start_empty(
    target: str, port: int | None = None, gdb_port: int | None = None, timeout: float = 10.0
) -> EmulatedDevice:
    """Start an emulated board halted, with nothing in flash, its GDB stub on 127.0.0.1:``gdb_port``
    and its UART on 127.0.0.1:``port`` (``sparsepose device start --empty``): ``sparsepose flash
    IMAGE --gdb 127.0.0.1:GDB_PORT`` then loads, checks and starts a program. ``gdb_url`` of the
    result is ``gdb://127.0.0.1:GDB_PORT``; ``url`` is the UART's."""
    check_toolchain(target)
    board = build.board_info(target)
    if board.kind == "host":
        raise SparseposeError("--empty is for emulated boards (a host device has no flash to write)")
    port = port or free_port()
    gdb_port = gdb_port or free_port()
    serial, extra = uart_socket(port)
    args = build.qemu_command(board, "", serial=serial, halted=True, gdb_port=gdb_port) + extra
    proc = subprocess.Popen(
        args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, start_new_session=True
    )
    deadline = time.monotonic() + timeout
    while not (_listening(port) and _listening(gdb_port)):
        if proc.poll() is not None:
            err = proc.stderr.read().decode(errors="replace") if proc.stderr else ""
            raise SparseposeError(f"qemu exited with code {proc.returncode}: {err[-500:]}")
        if time.monotonic() > deadline:
            proc.kill()
            proc.wait()
            raise SparseposeError(f"qemu did not open 127.0.0.1:{port} and :{gdb_port} within {timeout:g} s")
        time.sleep(0.05)
    dev = EmulatedDevice(proc, f"socket://127.0.0.1:{port}", target, "serial")
    dev.gdb_url = f"gdb://127.0.0.1:{gdb_port}"
    return dev


def _listening(port: int) -> bool:
    """True when something listens on the port (checked without connecting: qemu takes one client)."""
    try:
        with open("/proc/net/tcp") as fh:
            for line in fh.readlines()[1:]:
                parts = line.split()
                if parts[3] == "0A" and int(parts[1].split(":")[1], 16) == port:
                    return True
    except OSError:
        time.sleep(0.3)
        return True
    return False
