"""In-process device: the C firmware's device side, built as a shared library, driven through ctypes.

``inproc:///path/model.spz`` (or ``inproc:///path/codegen-folder`` with ``sp_model.h``) builds
``firmware/app/inproc`` for that model — the real dispatcher ``firmware/src/protocol_device.c``,
``sp_infer`` and the codegen'd weights, the same objects as the host binary — loads it and talks
COBS frames to it over two in-memory byte buffers. No firmware process is started and no port is
opened, so client and protocol tests run in one process, and every reply is the device's own.

A ``send`` feeds the bytes to the device, which answers synchronously; ``recv`` drains what it wrote
(and, when nothing is there, waits out the timeout as a silent device would, advancing the
device's clock so that its timers run). The two byte seams are :meth:`InprocTransport.to_device`
and :meth:`InprocTransport.from_device`: a subclass there sees exactly the bytes a serial line would
carry (the tests' fault injector sits there).

Query options: ``?link=serial`` (default) or ``auto``.
"""

from __future__ import annotations

import ctypes
import threading
import time
from pathlib import Path
from urllib.parse import parse_qs, urlsplit

from sparsepose.core.errors import SparseposeError

from ..protocol import Deframer, Frame, FrameError, cobs_encode
from .base import LinkClosed, LinkOptions, Transport

LINK_MODES = {"auto": 0, "serial": 1}  # enum sp_link_mode (sp_protocol_device.h); CAN needs an SLCAN peer
_DRAIN_CHUNK = 65536  # the device's output buffer (SP_INPROC_OUT_CAP in firmware/app/inproc/inproc.c)
_IDLE_STEP = 0.002  # seconds between clock ticks while waiting for a reply that is not there

_libs: dict[Path, ctypes.CDLL] = {}
_built: dict[tuple[str, int, int], Path] = {}
_lock = threading.Lock()


def _now_ms() -> int:
    return int(time.monotonic() * 1000.0) & 0xFFFFFFFF


def library_for(source: str | Path, build_root: str | Path | None = None) -> Path:
    """Build (incrementally) the in-process device for a model file or codegen folder; its ``.so`` path.

    A model file is generated into ``BUILD_ROOT/<hash>/model`` first (as ``device start`` does);
    builds go to ``BUILD_ROOT/<hash>/host-inproc`` (``$SPARSEPOSE_BUILD_DIR`` or the temp folder).
    Results are remembered per file version within the process.
    """
    import hashlib

    from sparsepose.codegen.build import make

    from .. import emulator

    src = Path(source).expanduser().resolve()
    if not src.exists():
        raise SparseposeError(f"inproc: {src} does not exist (give a model file .spz or a codegen folder)")
    if src.is_dir() and not (src / "sp_model.h").exists():
        raise SparseposeError(f"inproc: {src} has no sp_model.h (run `sparsepose codegen MODEL --out {src}`)")
    stats = [f.stat() for f in (sorted(src.iterdir()) if src.is_dir() else [src]) if f.is_file()]
    key = (str(src), max(s.st_mtime_ns for s in stats), sum(s.st_size for s in stats))
    with _lock:
        if key in _built and _built[key].exists():
            return _built[key]
    root = Path(build_root) if build_root else emulator.default_build_root()
    if src.is_dir():
        model_dir = src
        tag = "dir-" + hashlib.sha256(str(src).encode()).hexdigest()[:16]
    else:
        from sparsepose.core.modelfile import load_model

        tag = load_model(src).content_hash[:16]
        model_dir = emulator.codegen_model(src, root / tag / "model")
    build = root / tag / "host-inproc"
    make("host", "inproc", build, model_dir=model_dir)
    lib = build / "libinproc.so"
    if not lib.exists():
        raise SparseposeError(f"the firmware build did not produce {lib}")
    with _lock:
        _built[key] = lib
    return lib


def _load(lib_path: Path) -> ctypes.CDLL:
    with _lock:
        if lib_path not in _libs:
            lib = ctypes.CDLL(str(lib_path))
            lib.sp_inproc_size.restype = ctypes.c_size_t
            lib.sp_inproc_reset.restype = ctypes.c_int
            lib.sp_inproc_reset.argtypes = [
                ctypes.c_void_p,
                ctypes.c_int,
                ctypes.c_uint,
                ctypes.c_uint,
                ctypes.c_uint32,
            ]
            lib.sp_inproc_feed.restype = None
            lib.sp_inproc_feed.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_size_t, ctypes.c_uint32]
            lib.sp_inproc_poll.restype = None
            lib.sp_inproc_poll.argtypes = [ctypes.c_void_p, ctypes.c_uint32]
            lib.sp_inproc_drain.restype = ctypes.c_size_t
            lib.sp_inproc_drain.argtypes = [ctypes.c_void_p, ctypes.c_char_p, ctypes.c_size_t]
            lib.sp_inproc_lost.restype = ctypes.c_uint32
            lib.sp_inproc_lost.argtypes = [ctypes.c_void_p]
            _libs[lib_path] = lib
        return _libs[lib_path]


class InprocDevice:
    """One device in this process: its whole state lives in memory this object owns.

    Several devices of one library are independent (the C side keeps no global state).
    Calls are serialised by a lock, so a device may be shared between threads.
    """

    def __init__(
        self, lib_path: str | Path, link: str = "serial", can_rx_id: int = 0x6A0, can_tx_id: int = 0x6A8
    ) -> None:
        if link not in LINK_MODES:
            raise SparseposeError(f"inproc: link={link!r}; use one of {', '.join(LINK_MODES)}")
        self.lib_path = Path(lib_path)
        self._lib = _load(self.lib_path)
        size = int(self._lib.sp_inproc_size())
        self._mem = (ctypes.c_uint64 * ((size + 7) // 8))()  # 8-byte aligned, as the C side asks
        self._out = ctypes.create_string_buffer(_DRAIN_CHUNK)
        self._lock = threading.Lock()
        if self._lib.sp_inproc_reset(self._mem, LINK_MODES[link], can_rx_id, can_tx_id, _now_ms()) != 0:
            raise SparseposeError(
                f"inproc: the device refused link={link} with CAN ids 0x{can_rx_id:x}/0x{can_tx_id:x}"
            )

    def feed(self, data: bytes) -> None:
        """Bytes arriving at the device, as on its serial line."""
        with self._lock:
            self._lib.sp_inproc_feed(self._mem, data, len(data), _now_ms())

    def poll(self) -> None:
        """Let the device's clock advance to now (its ISO-TP timers run in poll)."""
        with self._lock:
            self._lib.sp_inproc_poll(self._mem, _now_ms())

    def drain(self) -> bytes:
        """Every byte the device has written since the last drain."""
        chunks = []
        with self._lock:
            while True:
                n = int(self._lib.sp_inproc_drain(self._mem, self._out, _DRAIN_CHUNK))
                if n == 0:
                    break
                chunks.append(self._out.raw[:n])
        return b"".join(chunks)

    @property
    def lost(self) -> int:
        """Bytes the device could not buffer (0 unless the host never drains)."""
        return int(self._lib.sp_inproc_lost(self._mem))


class InprocTransport(Transport):
    """COBS frames to an :class:`InprocDevice` (the serial link, without a line)."""

    def __init__(self, device: InprocDevice, url: str = "inproc://") -> None:
        super().__init__()
        self.url = url
        self.device = device
        self._deframer = Deframer()
        self._closed = False

    @classmethod
    def from_url(cls, url: str, options: LinkOptions) -> InprocTransport:
        parts = urlsplit(url)
        path = parts.netloc + parts.path if parts.netloc else parts.path
        if not path:
            raise SparseposeError(
                f"inproc URL {url!r} needs a model: inproc:///path/model.spz or inproc:///path/codegen-folder"
            )
        query = parse_qs(parts.query)
        unknown = sorted(set(query) - {"link"})
        if unknown:
            raise SparseposeError(f"inproc URL {url!r}: unknown option {unknown[0]!r} (known: link)")
        link = query.get("link", ["serial"])[-1]
        return cls(InprocDevice(library_for(path), link=link), url=url)

    # -- the byte seams -------------------------------------------------------------------
    def to_device(self, data: bytes) -> None:
        """Bytes towards the device (a serial line's host -> device direction)."""
        self.device.feed(data)

    def from_device(self) -> bytes:
        """Bytes the device has sent since the last call (device -> host)."""
        return self.device.drain()

    # -- Transport ------------------------------------------------------------------------
    def send(self, raw: bytes) -> None:
        # A leading delimiter flushes any partial garbage the device holds (docs/protocol.md 2).
        self.send_bytes(b"\x00" + cobs_encode(raw) + b"\x00")

    def send_bytes(self, data: bytes) -> None:
        if self._closed:
            raise LinkClosed(f"{self.url} is closed")
        self.to_device(data)

    def recv(self, timeout: float) -> list[Frame | FrameError]:
        deadline = time.monotonic() + max(0.0, timeout)
        while True:
            if self._closed:
                raise LinkClosed(f"{self.url} is closed")
            data = self.from_device()
            if data:
                items = self._count(self._deframer.feed(data))
                if items:
                    return items
            remaining = deadline - time.monotonic()
            if remaining <= 0:
                return []
            time.sleep(min(remaining, _IDLE_STEP))
            self.device.poll()

    def hint(self) -> str:
        return f"the in-process device is {self.device.lib_path}"

    def close(self) -> None:
        self._closed = True
