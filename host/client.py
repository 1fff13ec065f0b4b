"""Request/response client for one device: sequence numbers, timeouts, limited retries, counters.

Every call returns within ``timeout * (retries + 1)`` plus the link's own latency: a dead, silent or
wrong device gives a :class:`SparseposeError` naming the link and what was asked, never a hang.
"""

from __future__ import annotations

import signal
import sys
import threading
import time
from collections import Counter
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from typing import TypeVar

import numpy as np

from sparsepose.core.errors import SparseposeError

from . import protocol as P
from .transports.base import LinkClosed, Transport

T = TypeVar("T")

# Unsolicited errors (seq 0xFFFF) that mean "a frame was damaged on the way": resend at once.
_DAMAGED = {P.ErrorCode.BAD_CRC, P.ErrorCode.BAD_FRAME, P.ErrorCode.OVERRUN, P.ErrorCode.BAD_LENGTH}
#: immediate resends per try on such errors: the error may be a stale one, for garbage sent before
#: the request, so a resend does not use up a try (its deadline stays); the bound stops a flood of
#: garbage turning into a flood of requests (docs/protocol.md 4)
RESENDS_PER_TRY = 2
#: the answer of an idle device to STREAM_STOP: a state, not a failure
_IDLE = frozenset({P.ErrorCode.NOT_STREAMING})


class DeviceRejected(SparseposeError):
    """The device answered with an ERROR message."""

    def __init__(self, url: str, error: P.DeviceError) -> None:
        super().__init__(f"device at {url} answered ERROR {error.describe()}")
        self.error = error


class DeviceBusy(DeviceRejected):
    """ERROR BUSY: the device is streaming (docs/protocol.md 3.9), so it answers no INFER.

    A stream left running by a client that was killed looks like this; it must never be taken for
    a wrong answer (a verify that compares the zeros of unanswered requests reports a false model
    mismatch).
    """

    def __init__(self, url: str, error: P.DeviceError) -> None:
        super().__init__(url, error)
        self.args = (
            f"device at {url} is busy streaming (it answered ERROR {error.describe()}): another "
            f"client's stream is running, or was left running by a client that was killed; end "
            f"that client, or run `sparsepose verify`, which stops a stream left running",
        )


class Terminated(KeyboardInterrupt):
    """SIGTERM turned into an exception, so that the same clean path as Ctrl-C runs (``finally``)."""

    exit_status = 128 + signal.SIGTERM


def sigterm_raises() -> Callable[[], None]:
    """From now on SIGTERM raises :class:`Terminated` (a ``KeyboardInterrupt``); returns the undo.

    Python's default SIGTERM action ends the process at once, skipping every ``finally``: a device
    stream would be left running. Outside the main thread signals cannot be handled; there this does
    nothing (and the undo neither).
    """
    if threading.current_thread() is not threading.main_thread():
        return lambda: None

    def _raise(signum: int, frame: object) -> None:
        raise Terminated("terminated (SIGTERM)")

    previous = signal.signal(signal.SIGTERM, _raise)

    def undo() -> None:
        signal.signal(signal.SIGTERM, previous)

    return undo


@dataclass
class LinkCounters:
    """What happened on one link, for request/reply (DeviceClient) and streaming (run_stream) alike.

    A request is a frame the host expects one reply to: ``answered`` + ``timeouts`` (given up on;
    for a stream: lost) count how each ended, ``late`` the replies that came after their deadline
    (a stream's frame period), ``retries`` the tries after the first, ``resends`` the immediate
    resends within a try on an unsolicited damage report. Received garbage is ``crc_errors`` or
    ``decode_errors``; ``stale_replies`` answer something no longer asked; ``device_errors`` are
    ERROR replies by code, ``damaged_reports`` the unsolicited ERRORs that said a request arrived
    damaged; ``restarts`` the streams started again after the device forgot them.
    """

    requests: int = 0
    answered: int = 0
    retries: int = 0
    resends: int = 0
    timeouts: int = 0
    late: int = 0
    crc_errors: int = 0
    decode_errors: int = 0
    stale_replies: int = 0
    device_errors: int = 0
    damaged_reports: int = 0
    restarts: int = 0
    device_error_codes: Counter = field(default_factory=Counter)

    def note_rx_error(self, item: P.FrameError) -> None:
        """Count one undecodable received frame (CRC or other)."""
        if item.code == P.ErrorCode.BAD_CRC:
            self.crc_errors += 1
        else:
            self.decode_errors += 1

    def note_device_error(self, code: int) -> None:
        self.device_errors += 1
        self.device_error_codes[code] += 1

    def to_json(self) -> dict:
        out = {k: v for k, v in asdict(self).items() if k != "device_error_codes"}
        out["device_error_codes"] = {_code_name(c): n for c, n in sorted(self.device_error_codes.items())}
        return out


def _code_name(code: int) -> str:
    try:
        return P.ErrorCode(code).name
    except ValueError:
        return str(code)


class DeviceClient:
    def __init__(self, transport: Transport, timeout: float = 1.0, retries: int = 2) -> None:
        self.transport = transport
        self.timeout = float(timeout)
        self.retries = int(retries)
        self.counters = LinkCounters()
        self._seq = 0
        self.info: P.DeviceInfo | None = None

    @property
    def url(self) -> str:
        return self.transport.url

    def next_seq(self) -> int:
        self._seq = (self._seq + 1) % 0xFFFF  # never 0xFFFF (reserved for unsolicited messages)
        return self._seq

    # -- core ------------------------------------------------------------------------------
    def request(
        self,
        msg_type: P.MsgType,
        payload: bytes = b"",
        timeout: float | None = None,
        retries: int | None = None,
        answers: frozenset[int] = frozenset(),
    ) -> P.Frame:
        """Send a request and return its reply frame (raises DeviceRejected on an ERROR reply).

        ``answers``: error codes that are an answer here, not a device error (NOT_STREAMING to a
        STREAM_STOP that probes the state): raised as DeviceRejected all the same, but not counted.
        """
        timeout = self.timeout if timeout is None else timeout
        retries = self.retries if retries is None else retries
        seq = self.next_seq()
        raw = P.build_raw(msg_type, seq, payload)
        want = P.REPLY_OF[msg_type]
        self.counters.requests += 1
        for attempt in range(retries + 1):
            if attempt:
                self.counters.retries += 1
            self._send(raw, msg_type)
            deadline = time.monotonic() + timeout
            resends = RESENDS_PER_TRY
            while True:
                remaining = deadline - time.monotonic()
                if remaining <= 0:
                    break
                try:
                    items = self.transport.recv(remaining)
                except LinkClosed as exc:
                    raise SparseposeError(
                        f"link to the device at {self.url} closed ({exc}) while waiting for {want.name}"
                    ) from exc
                for item in items:
                    if isinstance(item, P.FrameError):
                        self.counters.note_rx_error(item)
                        continue
                    if item.version != P.PROTOCOL_VERSION:
                        if item.seq != seq:
                            self.counters.stale_replies += 1
                            continue
                        raise SparseposeError(
                            f"device at {self.url} answered {msg_type.name} in protocol version {item.version}, "
                            f"this host speaks version {P.PROTOCOL_VERSION}"
                        )
                    if item.type == P.MsgType.ERROR:
                        err = self._error_of(item, msg_type)
                        if item.seq == seq and seq != P.SEQ_UNSOLICITED:
                            if err.code in answers:
                                self.counters.answered += 1
                                raise DeviceRejected(self.url, err)
                            self.counters.note_device_error(err.code)
                            if err.code == P.ErrorCode.BUSY:
                                raise DeviceBusy(self.url, err)
                            raise DeviceRejected(self.url, err)
                        if item.seq == P.SEQ_UNSOLICITED and err.code in _DAMAGED:
                            self.counters.damaged_reports += 1
                            if resends > 0:  # ours or a stale one: resend now, within this try
                                resends -= 1
                                self.counters.resends += 1
                                self._send(raw, msg_type)
                            continue
                        self.counters.stale_replies += 1
                        continue
                    if item.seq != seq:
                        self.counters.stale_replies += 1
                        continue
                    if item.type != want:
                        raise SparseposeError(
                            f"device at {self.url} answered {msg_type.name} with message type 0x{item.type:02x}, "
                            f"expected {want.name}: is this a sparsepose device of protocol version "
                            f"{P.PROTOCOL_VERSION}?"
                        )
                    self.counters.answered += 1
                    return item
            self.counters.timeouts += 1
        c = self.counters
        hint = self.transport.hint()
        raise SparseposeError(
            f"no valid {want.name} reply from the device at {self.url} to {msg_type.name} after {retries + 1} "
            f"tries of {timeout:g} s (crc errors {c.crc_errors}, undecodable frames {c.decode_errors}, "
            f"requests reported damaged {c.damaged_reports}, replies to other requests {c.stale_replies}); "
            f"is the device running and on this link?" + (f" {hint}" if hint else "")
        )

    def _send(self, raw: bytes, msg_type: P.MsgType) -> None:
        try:
            self.transport.send(raw)
        except LinkClosed as exc:
            raise SparseposeError(f"link to the device closed ({exc}) while sending {msg_type.name}") from exc

    def _error_of(self, item: P.Frame, msg_type: P.MsgType) -> P.DeviceError:
        try:
            return P.unpack_error(item.payload)
        except P.FrameError as exc:
            raise SparseposeError(
                f"device at {self.url} answered {msg_type.name} with a malformed ERROR: {exc}"
            ) from exc

    def _decode(self, frame: P.Frame, unpack: Callable[[bytes], T], what: str) -> T:
        """Unpack a reply payload; a malformed one (good CRC, wrong content) is a clear error."""
        try:
            return unpack(frame.payload)
        except P.FrameError as exc:
            raise SparseposeError(f"device at {self.url} sent a malformed {what}: {exc}") from exc

    # -- messages --------------------------------------------------------------------------
    def hello(self) -> P.DeviceInfo:
        info = self._decode(self.request(P.MsgType.HELLO), P.unpack_info, "INFO")
        if info.protocol_version != P.PROTOCOL_VERSION:
            raise SparseposeError(
                f"device at {self.url} speaks protocol version {info.protocol_version}, this host {P.PROTOCOL_VERSION}"
            )
        self.info = info
        return info

    def ping(self, payload: bytes = b"") -> float:
        """Round-trip time in seconds; checks the echo."""
        t0 = time.perf_counter()
        frame = self.request(P.MsgType.PING, payload)
        dt = time.perf_counter() - t0
        if frame.payload != payload:
            raise SparseposeError(f"device at {self.url} echoed a different PING payload")
        return dt

    def _n_sensors(self) -> int:
        if self.info is None:
            self.hello()
        assert self.info is not None
        return self.info.n_sensors

    def infer(self, sensors_q14: np.ndarray) -> P.Pose:
        q = np.asarray(sensors_q14)
        if q.shape != (self._n_sensors(), 4):
            raise SparseposeError(f"INFER needs ({self._n_sensors()}, 4) Q14 quaternions, got {q.shape}")
        return self._decode(self.request(P.MsgType.INFER, P.pack_quats(q)), P.unpack_pose, "POSE")

    def stream_start(self, rate_hz: int, raw_can: bool = False, smooth: int = 0) -> None:
        """Start (or restart) a stream at ``rate_hz``; ``smooth``: the device smooths its answers with
        that many filters in series, 0 (off), 1 or 2 (docs/protocol.md 3.4, ``codegen/golden_smooth.py``)."""
        request = P.pack_stream_start(rate_hz, raw_can, smooth)
        frame = self.request(P.MsgType.STREAM_START, request)
        if frame.payload != request:
            raise SparseposeError(f"device at {self.url} acknowledged another stream than it was asked for")

    def stream_stop(
        self, timeout: float | None = None, retries: int | None = None, answers: frozenset[int] = frozenset()
    ) -> dict[str, int]:
        frame = self.request(P.MsgType.STREAM_STOP, timeout=timeout, retries=retries, answers=answers)
        return self._decode(frame, P.unpack_stream_stats, "STREAM_STATS")

    def stop_stream_bounded(self) -> str | None:
        """Stop a stream after an exception or a signal, in bounded time; None, or why it failed.

        One STREAM_STOP with at most two tries of ``min(timeout, 0.5)`` s: a dead link must not
        hang the exit (at most about 1 s here). Never raises a :class:`SparseposeError`: the
        exception that ended the stream is the one to report.
        """
        try:
            self.stream_stop(timeout=min(self.timeout, 0.5), retries=1, answers=_IDLE)
        except DeviceRejected as exc:
            if exc.error.code != P.ErrorCode.NOT_STREAMING:  # NOT_STREAMING: already stopped (reset)
                return str(exc)
        except SparseposeError as exc:
            return str(exc)
        return None

    def ensure_idle(self, note: Callable[[str], None] | None = None) -> dict[str, int] | None:
        """Leave the device idle: stop a stream it is running, and say so; its STREAM_STATS or None.

        STREAM_STOP is the state probe of the protocol (docs/protocol.md 3.6): a running stream (either
        mode, raw CAN included) answers STREAM_STATS and is stopped, an idle device ERROR
        NOT_STREAMING. ``note`` (default: a line on stderr) hears about a stopped stream, so that a
        command never silently ends what another client started.
        """
        try:
            stats = self.stream_stop(answers=_IDLE)
        except DeviceRejected as exc:
            if exc.error.code == P.ErrorCode.NOT_STREAMING:
                return None
            raise
        say = note or (lambda text: print(text, file=sys.stderr, flush=True))
        say(
            f"note: the device at {self.url} was streaming (a stream left running by another or a killed "
            f"client: {stats.get('received', 0)} frames received, last index {stats.get('last_index', 0)}); "
            f"stopped that stream first"
        )
        return stats

    def reset(self) -> int:
        frame = self.request(P.MsgType.RESET)
        self.info = None
        if len(frame.payload) != 4:
            raise SparseposeError(f"device at {self.url} sent a malformed RESET_ACK of {len(frame.payload)} bytes")
        return int.from_bytes(frame.payload, "little")

    def stats(self) -> dict[str, int]:
        return self._decode(self.request(P.MsgType.STATS), P.unpack_link_stats, "LINK_STATS")

    def close(self) -> None:
        self.transport.close()
