"""What ``view --live`` learns from the tapped link: the device's poses and the link figures.

:class:`LiveFeed` takes the decoded events of both directions (:mod:`.tapdecode`) in arrival order.
A request that carries sensor orientations (INFER, STREAM_FRAME, a raw-CAN sensor set) is kept by
its ``seq`` with its arrival time; its reply (POSE, STREAM_POSE, or ERROR with the same ``seq``;
the next ``0x140`` pose for a raw set) closes it: the round trip *as seen at the tap*
``t_reply − t_request`` goes into the latency percentiles and the pair (inputs, device pose) is
put into a :class:`~.slot.LatestSlot` for the view — overwritten if the view has not taken the
previous one (*dropped for view*). CALIBRATE and model-update requests (docs/protocol.md 3.11,
3.12) are only counted, as is every other message type.

:class:`DecoderThread` reads the copies the forwarding process sends (:meth:`.tap.Tap.read`) and
runs the decoders and the feed in the view's process, apart from the render loop, so the figures
are exact whatever the browser does; only poses are dropped for the view.
"""

from __future__ import annotations

import threading
import time
from collections import Counter, deque
from dataclasses import dataclass

import numpy as np

from .. import protocol as P
from .feed import WINDOW
from .slot import LatestSlot
from .tap import TO_CLIENT, TO_DEVICE, Tap
from .tapdecode import (
    ISOTP_REPLY_ID,
    ISOTP_REQUEST_ID,
    CobsDecoder,
    Message,
    RawPose,
    RawSensors,
    SlcanDecoder,
    Undecodable,
)

#: model update requests of docs/protocol.md 3.12 (MODEL_BEGIN .. MODEL_SLOTS), counted by this name
MODEL_UPDATE_TYPES = range(0x0A, 0x0F)
#: requests older than this are forgotten unanswered (a reply after it is not matched)
PENDING_S = 10.0
_INPUT_TYPES = (P.MsgType.INFER, P.MsgType.STREAM_FRAME)
_POSE_TYPES = (P.MsgType.POSE, P.MsgType.STREAM_POSE)


@dataclass(frozen=True)
class LivePose:
    """One answered inference seen on the link: what went in, what came out, and when."""

    number: int  # answered inferences seen so far, this one included
    index: int | None  # STREAM_FRAME's frame index / raw-CAN frame counter (None for INFER)
    inputs: np.ndarray  # (n_sensors, 4) int16 Q14, INFO order
    pose: np.ndarray  # (23, 4) int16 Q14, pelvis-relative
    t: float  # reply seen at the tap (perf_counter)


def type_name(t: int) -> str:
    if t in MODEL_UPDATE_TYPES:
        return "model update"
    try:
        return P.MsgType(t).name
    except ValueError:
        return f"0x{t:02X}"


class LiveFeed:
    """Counters, latency and the latest answered pose of a tapped link (one writer: the decoder)."""

    def __init__(self, info: P.DeviceInfo) -> None:
        self.info = info
        self.n_sensors = info.n_sensors
        self.slot: LatestSlot[LivePose] = LatestSlot()
        self._lock = threading.Lock()
        self._rtt: deque[float] = deque(maxlen=WINDOW)
        self._at: deque[float] = deque(maxlen=WINDOW)
        self._pending: dict[int, tuple[float, int, np.ndarray | None, int | None]] = {}
        self._raw_pending: deque[tuple[float, np.ndarray]] = deque(maxlen=8)
        self.requests: Counter[str] = Counter()
        self.replies: Counter[str] = Counter()
        self.undecodable: list[Counter[str]] = [Counter(), Counter()]  # to device, to client
        self.answered = self.device_errors = self.unmatched = self.bad_payload = 0
        self.status = "waiting for the client's first frame"

    # -- events ---------------------------------------------------------------------------------
    def handle(self, ev) -> None:
        with self._lock:
            if isinstance(ev, Message):
                (self._request if ev.direction == TO_DEVICE else self._reply)(ev)
            elif isinstance(ev, Undecodable):
                self.undecodable[ev.direction][ev.reason] += 1
            elif isinstance(ev, RawSensors):
                self.requests["raw CAN sensor set"] += 1
                self._raw_pending.append((ev.t, ev.quats))
            elif isinstance(ev, RawPose):
                self._raw_pose(ev)

    def _request(self, ev: Message) -> None:
        f = ev.frame
        self.requests[type_name(f.type)] += 1
        self.status = f"last request {type_name(f.type)}"
        inputs, index = None, None
        if f.type in _INPUT_TYPES:
            body = f.payload[4:] if f.type == P.MsgType.STREAM_FRAME else f.payload
            try:
                inputs = P.unpack_quats(body, self.n_sensors)
            except P.FrameError:
                self.bad_payload += 1  # the device answers it with ERROR BAD_LENGTH
                inputs = None
            if f.type == P.MsgType.STREAM_FRAME and len(f.payload) >= 4:
                index = int.from_bytes(f.payload[:4], "little")
        self._pending[f.seq] = (ev.t, f.type, inputs, index)  # a retry (same seq) restarts the clock
        if len(self._pending) > 4 * WINDOW:
            cutoff = ev.t - PENDING_S
            self._pending = {s: p for s, p in self._pending.items() if p[0] >= cutoff}

    def _reply(self, ev: Message) -> None:
        f = ev.frame
        self.replies[type_name(f.type)] += 1
        if f.type == P.MsgType.ERROR:
            self.device_errors += 1
        req = self._pending.pop(f.seq, None)
        if req is None:
            self.unmatched += f.seq != P.SEQ_UNSOLICITED
            return
        t0, req_type, inputs, index = req
        if f.type == P.MsgType.INFO:
            try:
                self.info = P.unpack_info(f.payload)
                self.n_sensors = self.info.n_sensors
            except P.FrameError:
                self.bad_payload += 1
        if f.type not in _POSE_TYPES or inputs is None:
            return
        try:
            pose = P.unpack_pose(f.payload) if f.type == P.MsgType.POSE else P.unpack_stream_pose(f.payload)
        except P.FrameError:
            self.bad_payload += 1
            return
        self._answer(ev.t, ev.t - t0, index, inputs, pose.pose)

    def _raw_pose(self, ev: RawPose) -> None:
        self.replies["raw CAN pose" if ev.pose is not None else "raw CAN error"] += 1
        if not self._raw_pending:
            self.unmatched += 1
            return
        t0, inputs = self._raw_pending.popleft()
        if ev.pose is None:
            self.device_errors += 1
            return
        self._answer(ev.t, ev.t - t0, ev.counter, inputs, ev.pose)

    def _answer(self, t: float, rtt: float, index: int | None, inputs: np.ndarray, pose: np.ndarray) -> None:
        self.answered += 1
        self._rtt.append(rtt)
        self._at.append(t)
        self.status = "inferences passing"
        self.slot.put(LivePose(self.answered, index, inputs, pose, t))

    # -- figures --------------------------------------------------------------------------------
    def snapshot(self) -> dict:
        with self._lock:
            rtt = np.asarray(self._rtt) * 1e3
            at = list(self._at)
            out = {
                "requests": dict(self.requests),
                "replies": dict(self.replies),
                "undecodable": [dict(c) for c in self.undecodable],
                "answered": self.answered,
                "device_errors": self.device_errors,
                "unmatched": self.unmatched,
                "bad_payload": self.bad_payload,
                "status": self.status,
            }
        now = time.perf_counter()
        recent = [t for t in at if now - t <= 2.0]
        span = recent[-1] - recent[0] if len(recent) > 1 else 0.0
        out["rate_hz"] = (len(recent) - 1) / span if span > 0 and now - recent[-1] < 0.5 else 0.0
        for q in (50, 99):
            out[f"latency_ms_p{q}"] = float(np.percentile(rtt, q)) if len(rtt) else float("nan")
        out["latency_ms_max"] = float(rtt.max()) if len(rtt) else float("nan")
        return out


class DecoderThread(threading.Thread):
    """Takes the tap's chunks in order, decodes each direction and feeds :class:`LiveFeed`."""

    def __init__(self, tap: Tap, feed: LiveFeed, can_tx_id: int | None = None, can_rx_id: int | None = None) -> None:
        super().__init__(name="sparsepose-tap-decoder", daemon=True)
        self.tap, self.feed = tap, feed
        if tap.target.framing == "slcan":
            n = feed.n_sensors
            req = ISOTP_REQUEST_ID if can_tx_id is None else can_tx_id
            rep = ISOTP_REPLY_ID if can_rx_id is None else can_rx_id
            self.decoders: list = [SlcanDecoder(TO_DEVICE, n, req), SlcanDecoder(TO_CLIENT, n, rep)]
        else:
            self.decoders = [CobsDecoder(TO_DEVICE), CobsDecoder(TO_CLIENT)]
        self._halt = threading.Event()

    def stop(self, timeout: float = 5.0) -> None:
        """Stop after the copies already sent are decoded (call :meth:`Tap.stop` first)."""
        self._halt.set()
        if self.is_alive():
            self.join(timeout)

    def run(self) -> None:
        while self.tap.reading:
            items = self.tap.read(0.1)
            for direction, t, data, gap in items:
                for ev in self.decoders[direction].feed(t, data, gap):
                    self.feed.handle(ev)
            if self._halt.is_set() and not items:
                return
