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
from .client import DeviceClient
from .transports.base import LinkClosed


@dataclass
class StreamResult:
    poses: np.ndarray  # (N, 23, 4) float, NaN where no pose arrived
    sent: int = 0
    answered: int = 0
    late: int = 0
    lost: int = 0
    restarts: int = 0
    device_errors: int = 0
    device_stats: dict = field(default_factory=dict)
    mean_angle_deg: float = float("nan")
    latency_ms_p50: float = float("nan")
    latency_ms_p99: float = float("nan")

    def to_json(self) -> dict:
        return {k: v for k, v in self.__dict__.items() if k != "poses"}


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
            res.sent += 1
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
                client.counters.crc_errors += item.code == P.ErrorCode.BAD_CRC
                continue
            if item.seq not in pending:
                continue
            idx, sent_at = pending.pop(item.seq)
            if item.type == P.MsgType.ERROR:
                err = P.unpack_error(item.payload)
                res.device_errors += 1
                if err.code == P.ErrorCode.NOT_STREAMING:  # the device was reset: start again
                    res.restarts += 1
                    print(f"device stopped streaming at frame {idx} (reset?); restarting the stream",
                          file=sys.stderr)
                    client.stream_start(rate)
                continue
            pose = P.unpack_stream_pose(item.payload)
            res.answered += 1
            rtt = now - sent_at
            rtts.append(rtt)
            if rtt > period:
                res.late += 1
            q = pose.pose.astype(np.float64) / 16384.0
            res.poses[idx] = q / np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
            if reference is not None:
                errs.append(float(np.rad2deg(np.mean(angle_between(res.poses[idx], reference[idx])))))
        for seq, (_idx, sent_at) in list(pending.items()):
            if now - sent_at > reply_timeout:
                del pending[seq]
                res.lost += 1
        if display and now - last_print > 0.25:
            last_print = now
            e = f", error {np.mean(errs[-50:]):6.2f} deg" if errs else ""
            print(f"\rframe {i}/{n}: answered {res.answered}, late {res.late}, lost {res.lost}{e}   ",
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
