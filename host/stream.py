"""``sparsepose stream``: stream a recorded trial through the device at a rate, live poses out.

Frames are sent on a fixed schedule (``rate`` Hz) without waiting for each reply, with at most
``window`` frames in flight (a frame whose turn comes while the window is full waits for a reply:
the stream never queues more than the link can carry). Replies are matched by frame index: the
index STREAM_POSE carries (ISO-TP or serial), or, in raw CAN mode (docs/protocol.md 5.3, ``raw``),
the set counter of status frame 0x140. Latency is measured from a frame's scheduled time; a reply
later than one frame period is *late*, one not there within ``reply_timeout`` is *lost*. The
device's own counters (STREAM_STATS) are merged into the report. A device that resets mid-stream
(``ERROR NOT_STREAMING``) is noticed, reported and the stream restarted.
"""

from __future__ import annotations

import sys
import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from sparsepose.core.errors import SparseposeError

from . import protocol as P
from .client import DeviceClient, LinkCounters, sigterm_raises
from .transports.base import LinkClosed


@dataclass
class StreamResult:
    """A stream's poses, its link counters (one frame = one request) and the latency figures."""

    poses: np.ndarray  # (N, 23, 4) float, NaN where no pose arrived
    counters: LinkCounters = field(default_factory=LinkCounters)
    device_stats: dict = field(default_factory=dict)
    mean_angle_deg: float = float("nan")
    latency_ms_p50: float = float("nan")
    latency_ms_p99: float = float("nan")

    # the report's names for the counters: a frame sent is a request, a lost one timed out
    @property
    def sent(self) -> int:
        return self.counters.requests

    @property
    def answered(self) -> int:
        return self.counters.answered

    @property
    def late(self) -> int:
        return self.counters.late

    @property
    def lost(self) -> int:
        return self.counters.timeouts

    @property
    def restarts(self) -> int:
        return self.counters.restarts

    @property
    def device_errors(self) -> int:
        return self.counters.device_errors

    def to_json(self) -> dict:
        return {
            "sent": self.sent,
            "answered": self.answered,
            "late": self.late,
            "lost": self.lost,
            "restarts": self.restarts,
            "device_errors": self.device_errors,
            "device_stats": self.device_stats,
            "mean_angle_deg": self.mean_angle_deg,
            "latency_ms_p50": self.latency_ms_p50,
            "latency_ms_p99": self.latency_ms_p99,
            "link": self.counters.to_json(),
        }


#: ``on_pose(frame index, unit pose (23, 4), round trip s, the stream's result so far)``
PoseHook = Callable[[int, np.ndarray, float, StreamResult], None]


@dataclass
class Reply:
    """One answer to a stream frame: a pose, or the device's error code for it."""

    index: int
    pose: np.ndarray | None = None  # (23, 4) int16 Q14
    error: int | None = None


class IsotpFrames:
    """STREAM_FRAME requests as protocol frames (serial or ISO-TP); replies by STREAM_POSE index."""

    def __init__(self, client: DeviceClient, counters: LinkCounters) -> None:
        self.client, self.counters = client, counters
        self._index_of_seq: dict[int, int] = {}  # for ERROR replies, which carry only the seq

    def send(self, index: int, quats: np.ndarray) -> None:
        seq = self.client.next_seq()
        self._index_of_seq[seq] = index
        self.client.transport.send(P.build_raw(P.MsgType.STREAM_FRAME, seq, P.pack_stream_frame(index, quats)))

    def poll(self, timeout: float) -> list[Reply]:
        out = []
        for item in self.client.transport.recv(timeout):
            if isinstance(item, P.FrameError):
                self.counters.note_rx_error(item)
                continue
            index = self._index_of_seq.pop(item.seq, None)
            if item.type == P.MsgType.ERROR and index is not None:
                out.append(Reply(index, error=P.unpack_error(item.payload).code))
            elif item.type == P.MsgType.STREAM_POSE and index is not None:
                pose = P.unpack_stream_pose(item.payload)
                out.append(Reply(pose.frame_index if pose.frame_index is not None else index, pose=pose.pose))
            else:
                self.counters.stale_replies += 1
        return out


class RawCanFrames:
    """Raw CAN streaming (docs/protocol.md 5.3): one CAN frame per sensor in, per segment out.

    The device answers each complete set, in order, with 23 segment frames and a status frame
    whose first u32 counts the sets of this stream (1, 2, ...), or with one error frame 0x141; so
    the k-th answer belongs to the k-th set sent, which gives the frame index.
    """

    def __init__(self, transport: object, n_segments: int = 23) -> None:
        from .transports.can import RAW_ERROR_ID, RAW_IN_BASE, RAW_OUT_BASE, RAW_STATUS_ID, CanTransport

        if not isinstance(transport, CanTransport):
            raise SparseposeError(
                f"raw CAN streaming needs a CAN link (can://INTERFACE/CHANNEL), not "
                f"{getattr(transport, 'url', transport)}"
            )
        self.transport = transport
        self.ids = (RAW_IN_BASE, RAW_OUT_BASE, RAW_STATUS_ID, RAW_ERROR_ID)
        self.n_segments = n_segments
        self._sent: list[int] = []  # frame index of each set, in sending order
        self._answers = 0
        self._pose = np.zeros((n_segments, 4), np.int16)
        transport.drain_can()

    def send(self, index: int, quats: np.ndarray) -> None:
        base = self.ids[0]
        self._sent.append(index)
        for k, q in enumerate(np.asarray(quats, dtype="<i2")):
            self.transport.send_can(base + k, q.tobytes())

    def poll(self, timeout: float) -> list[Reply]:
        _, out_base, status_id, error_id = self.ids
        out: list[Reply] = []
        deadline = time.perf_counter() + timeout
        while True:
            msg = self.transport.recv_can(max(0.0, deadline - time.perf_counter()) if not out else 0.0)
            if msg is None:
                return out
            cid, data = msg.arbitration_id, bytes(msg.data)
            if out_base <= cid < out_base + self.n_segments and len(data) == 8:
                self._pose[cid - out_base] = np.frombuffer(data, "<i2")
            elif cid in (status_id, error_id):
                k = int.from_bytes(data[:4], "little") if cid == status_id else self._answers + 1
                self._answers = max(self._answers, k)
                if 1 <= k <= len(self._sent):
                    index = self._sent[k - 1]
                    if cid == status_id:
                        out.append(Reply(index, pose=self._pose.copy()))
                    else:
                        out.append(Reply(index, error=int.from_bytes(data[:2], "little", signed=True)))


def run_stream(
    client: DeviceClient,
    sensors_q14: np.ndarray,
    rate_hz: float,
    reference: np.ndarray | None = None,
    display: bool = False,
    reply_timeout: float = 1.0,
    raw: bool = False,
    window: int = 2,
    on_pose: PoseHook | None = None,
    smooth: int = 0,
) -> StreamResult:
    """Stream (N, n_sensors, 4) Q14 frames; ``reference`` (N, 23, 4) pelvis-relative poses for the error display.

    ``raw``: raw CAN mode (CAN links only); ``window``: most frames in flight (>= 1); ``smooth``: the
    device smooths its answers with 1 or 2 filters in series (STREAM_START flag bits 1–2,
    docs/protocol.md 3.4; 0: off). ``on_pose(index,
    pose, rtt_s, result)`` is called in the stream's loop for every answered frame, after its unit
    pose (23, 4) is stored in ``result.poses`` and counted: it must return at once (the live view
    only puts the index into a latest-value slot), since the stream waits for it.
    """
    from sparsepose.core.quaternion import angle_between

    n = len(sensors_q14)
    info = client.info or client.hello()
    if sensors_q14.shape[1:] != (info.n_sensors, 4):
        raise SparseposeError(f"the device takes {info.n_sensors} sensors, the frames have {sensors_q14.shape[1]}")
    rate = int(round(rate_hz))
    if not 1 <= rate <= 1000:
        raise SparseposeError(f"--rate {rate_hz} must be 1..1000 Hz")
    if window < 1:
        raise SparseposeError(f"--window {window} must be at least 1 frame")
    res = StreamResult(poses=np.full((n, 23, 4), np.nan))
    cnt = res.counters
    link: IsotpFrames | RawCanFrames = RawCanFrames(client.transport) if raw else IsotpFrames(client, cnt)
    period = 1.0 / rate
    pending: dict[int, float] = {}  # frame index -> scheduled time
    rtts: list[float] = []
    errs: list[float] = []
    t0 = time.perf_counter()
    last_print = 0.0
    i = 0
    undo_sigterm = sigterm_raises()  # SIGTERM takes the Ctrl-C path below: the device is left idle
    try:
        client.stream_start(rate, raw_can=raw, smooth=smooth)
        t0 = time.perf_counter()  # the schedule starts once the device streams
        while i < n or pending:
            now = time.perf_counter()
            due = t0 + i * period
            if i < n and now >= due and len(pending) < window:
                link.send(i, sensors_q14[i])
                pending[i] = due
                cnt.requests += 1
                i += 1
                continue
            wait = max(0.0, min(due - now, 0.02)) if i < n and len(pending) < window else 0.005
            replies = link.poll(wait)
            now = time.perf_counter()
            for r in replies:
                if r.index not in pending:
                    cnt.stale_replies += 1
                    continue
                due_at = pending.pop(r.index)
                if r.error is not None:
                    cnt.note_device_error(r.error)
                    if r.error == P.ErrorCode.NOT_STREAMING and not raw:  # the device was reset: start again
                        cnt.restarts += 1
                        print(
                            f"device stopped streaming at frame {r.index} (reset?); restarting the stream",
                            file=sys.stderr,
                        )
                        client.stream_start(rate, smooth=smooth)
                    continue
                assert r.pose is not None
                cnt.answered += 1
                rtt = now - due_at
                rtts.append(rtt)
                if rtt > period:
                    cnt.late += 1
                res.poses[r.index] = P.unit_pose(r.pose)
                if reference is not None:
                    errs.append(float(np.rad2deg(np.mean(angle_between(res.poses[r.index], reference[r.index])))))
                if on_pose is not None:
                    on_pose(r.index, res.poses[r.index], rtt, res)
            for idx, due_at in list(pending.items()):
                if now - due_at > reply_timeout:
                    del pending[idx]
                    cnt.timeouts += 1
            if display and now - last_print > 0.25:
                last_print = now
                e = f", error {np.mean(errs[-50:]):6.2f} deg" if errs else ""
                print(
                    f"\rframe {i}/{n}: answered {cnt.answered}, late {cnt.late}, lost {cnt.timeouts}{e}   ",
                    end="",
                    file=sys.stderr,
                    flush=True,
                )
    except BaseException as exc:  # an error, Ctrl-C or SIGTERM: stop the device's stream, bounded, then go on
        if display:
            print(file=sys.stderr)
        why = client.stop_stream_bounded()
        if why:
            print(f"note: the stream on the device may still be running: {why}", file=sys.stderr)
        if isinstance(exc, LinkClosed):
            raise SparseposeError(f"link to {client.url} closed during the stream at frame {i}: {exc}") from exc
        raise
    finally:
        undo_sigterm()
    if display:
        print(file=sys.stderr)
    try:
        res.device_stats = client.stream_stop()
    except SparseposeError as exc:
        res.device_stats = {"error": str(exc)}
    if errs:
        res.mean_angle_deg = float(np.mean(errs))
    if rtts:
        res.latency_ms_p50 = float(np.percentile(rtts, 50) * 1e3)
        res.latency_ms_p99 = float(np.percentile(rtts, 99) * 1e3)
    return res
