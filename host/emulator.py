"""Emulated devices: build the device app for a model (codegen + the firmware Makefile) and run it.

* ``host``: the native binary, on a pseudo-terminal (serial link) or a TCP port on 127.0.0.1;
* ``mps2-an386``: the Cortex-M4 image under ``qemu-system-arm -M mps2-an386`` with the UART on
  ``-serial tcp:127.0.0.1:PORT,server=on,wait=on,nodelay=on`` (Nagle off, as on the host links).

``--link can`` makes the device speak SLCAN + ISO-TP on the same line (docs/protocol.md 5.2).
"""

from __future__ import annotations

import os
import selectors
import shutil
import socket
import subprocess
import tempfile
import time
from dataclasses import dataclass
from pathlib import Path

from sparsepose.core.errors import SparseposeError

FIRMWARE_DIR = Path(__file__).resolve().parents[1] / "firmware"
TARGETS = ("host", "mps2-an386")
LINKS = ("serial", "can")
QEMU = "qemu-system-arm"


def default_build_root() -> Path:
    return Path(os.environ.get("SPARSEPOSE_BUILD_DIR", Path(tempfile.gettempdir()) / "sparsepose-device"))


def check_toolchain(target: str) -> None:
    """Raise SparseposeError naming what is missing for ``target``."""
    if target not in TARGETS:
        raise SparseposeError(f"unknown --target {target!r}; use one of {', '.join(TARGETS)}")
    need = ["make", "gcc"] if target == "host" else ["make", "arm-none-eabi-gcc", QEMU]
    missing = [t for t in need if shutil.which(t) is None]
    if missing:
        raise SparseposeError(f"target {target} needs {', '.join(missing)} on PATH (see .ci/setup)")


def build_device(model_path: str | Path, target: str, build_root: str | Path | None = None,
                 extra_make: tuple[str, ...] = ()) -> Path:
    """Codegen the model (once per model hash) and make the device app; returns the binary/image."""
    from sparsepose.core.modelfile import load_model

    check_toolchain(target)
    model = load_model(model_path)
    root = Path(build_root) if build_root else default_build_root()
    key = model.content_hash[:16]
    model_dir = root / key / "model"
    _codegen_into(model, model_path, model_dir)
    suffix = "-".join(a.replace("=", "") for a in extra_make)
    build = root / key / (f"{target}-device" + (f"-{suffix}" if suffix else ""))
    cmd = ["make", "-s", "-C", str(FIRMWARE_DIR), f"TARGET={target}", f"MODEL_DIR={model_dir}", "APP=device",
           f"BUILD={build}", *extra_make]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if res.returncode != 0:
        raise SparseposeError(f"building the device app failed ({' '.join(cmd)}):\n{res.stderr[-3000:]}")
    out = build / ("device" if target == "host" else "device.elf")
    if not out.exists():
        raise SparseposeError(f"the firmware build did not produce {out}")
    return out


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


def start_device(binary: str | Path, target: str, link: str = "serial", tcp: bool = False,
                 port: int | None = None, timeout: float = 10.0, can_rx_id: int | None = None,
                 can_tx_id: int | None = None) -> EmulatedDevice:
    """Start a built device. Host: pty (default) or TCP; mps2-an386: qemu with the UART on TCP.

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
    if ids and target != "host":
        raise SparseposeError(f"target {target} uses the fixed ISO-TP ids 0x6A0/0x6A8; --can-rx-id/--can-tx-id "
                              "are for --target host")
    if (0x6A0 if can_rx_id is None else can_rx_id) == (0x6A8 if can_tx_id is None else can_tx_id):
        raise SparseposeError("the device's --can-rx-id and --can-tx-id must differ")
    if target == "host":
        args = [str(binary), "--link", link, *ids, "--exit-with-parent"] + (
            ["--tcp", str(port or 0)] if tcp else ["--pty"])
        proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                process_group=0)
        try:
            serial_url = _read_url(proc, timeout)
        except BaseException:
            proc.kill()
            proc.wait()
            raise
    else:
        port = port or free_port()
        args = [QEMU, "-M", "mps2-an386", "-display", "none", "-monitor", "none", "-nodefaults",
                "-serial", f"tcp:127.0.0.1:{port},server=on,wait=on,nodelay=on",
                "-semihosting-config", "enable=on,target=native", "-icount", "shift=0", "-kernel", str(binary)]
        proc = subprocess.Popen(args, stdin=subprocess.DEVNULL, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                                process_group=0)
        serial_url = f"socket://127.0.0.1:{port}"
        deadline = time.monotonic() + timeout
        while True:  # qemu listens before it starts the CPU (wait=on): poll for the socket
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
    url = f"can://slcan/{serial_url}" if link == "can" else serial_url
    return EmulatedDevice(proc, url, target, link)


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
