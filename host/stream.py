"""``sparsepose stream``: stream a recorded trial through the device at a rate, live poses out.

Frames are sent on a fixed schedule (``rate`` Hz) without waiting for replies; replies are matched
by sequence number. A reply later than one frame period is *late*, one not there within the
timeout is *lost*; the device's own counters (STREAM_STATS) are merged into the report. A device
that resets mid-stream (``ERROR NOT_STREAMING``) is noticed, reported and the stream restarted.
"""

from __future__ import annotations

import sys
import time
from dataclasses import dataclass, field

import numpy as np

from sparsepose.core.errors import SparseposeError

from . import protocol as P
from .client import DeviceClient, LinkCounters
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
        return {"sent": self.sent, "answered": self.answered, "late": self.late, "lost": self.lost,
                "restarts": self.restarts, "device_errors": self.device_errors, "device_stats": self.device_stats,
                "mean_angle_deg": self.mean_angle_deg, "latency_ms_p50": self.latency_ms_p50,
                "latency_ms_p99": self.latency_ms_p99, "link": self.counters.to_json()}


def run_stream(client: DeviceClient, sensors_q14: np.ndarray, rate_hz: float, reference: np.ndarray | None = None,
               display: bool = False, reply_timeout: float = 1.0) -> StreamResult:
    """Stream (N, n_sensors, 4) Q14 frames; ``reference`` (N, 23, 4) pelvis-relative poses for the error display."""
    from sparsepose.core.quaternion import angle_between

    n = len(sensors_q14)
    info = client.info or client.hello()
    if sensors_q14.shape[1:] != (info.n_sensors, 4):
        raise SparseposeError(f"the device takes {info.n_sensors} sensors, the frames have {sensors_q14.shape[1]}")
    rate = int(round(rate_hz))
    if not 1 <= rate <= 1000:
        raise SparseposeError(f"--rate {rate_hz} must be 1..1000 Hz")
    res = StreamResult(poses=np.full((n, 23, 4), np.nan))
    cnt = res.counters
    client.stream_start(rate)
    period = 1.0 / rate
    pending: dict[int, tuple[int, float]] = {}  # seq -> (frame index, send time)
    rtts: list[float] = []
    errs: list[float] = []
    t0 = time.perf_counter()
    last_print = 0.0
    transport = client.transport
    i = 0
    while i < n or pending:
        now = time.perf_counter()
        if i < n and now >= t0 + i * period:
            seq = client.next_seq()
            try:
                transport.send(P.build_raw(P.MsgType.STREAM_FRAME, seq, P.pack_stream_frame(i, sensors_q14[i])))
            except LinkClosed as exc:
                raise SparseposeError(f"link to {client.url} closed during the stream at frame {i}: {exc}") from exc
            pending[seq] = (i, now)
            cnt.requests += 1
            i += 1
            continue
        wait = (t0 + i * period - now) if i < n else 0.02
        try:
            items = transport.recv(max(0.0, min(wait, 0.02)))
        except LinkClosed as exc:
            raise SparseposeError(f"link to {client.url} closed during the stream: {exc}") from exc
        now = time.perf_counter()
        for item in items:
            if isinstance(item, P.FrameError):
                cnt.note_rx_error(item)
                continue
            if item.seq not in pending:
                cnt.stale_replies += 1
                continue
            idx, sent_at = pending.pop(item.seq)
            if item.type == P.MsgType.ERROR:
                err = P.unpack_error(item.payload)
                cnt.note_device_error(err.code)
                if err.code == P.ErrorCode.NOT_STREAMING:  # the device was reset: start again
                    cnt.restarts += 1
                    print(f"device stopped streaming at frame {idx} (reset?); restarting the stream",
                          file=sys.stderr)
                    client.stream_start(rate)
                continue
            pose = P.unpack_stream_pose(item.payload)
            cnt.answered += 1
            rtt = now - sent_at
            rtts.append(rtt)
            if rtt > period:
                cnt.late += 1
            q = pose.pose.astype(np.float64) / 16384.0
            res.poses[idx] = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
            if reference is not None:
                errs.append(float(np.rad2deg(np.mean(angle_between(res.poses[idx], reference[idx])))))
        for seq, (_idx, sent_at) in list(pending.items()):
            if now - sent_at > reply_timeout:
                del pending[seq]
                cnt.timeouts += 1
        if display and now - last_print > 0.25:
            last_print = now
            e = f", error {np.mean(errs[-50:]):6.2f} deg" if errs else ""
            print(f"\rframe {i}/{n}: answered {cnt.answered}, late {cnt.late}, lost {cnt.timeouts}{e}   ",
                  end="", file=sys.stderr, flush=True)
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
