"""Device poses and live link figures, written by a producer thread and read by the view.

A :class:`DeviceFeed` holds the device's pose for every frame index of the recording (one
preallocated (N, 23, 4) array: the producer writes a row, then publishes its index through a
:class:`~.slot.LatestSlot`), the link figures (:class:`LinkMonitor`) and the producer's status or
error. The view never waits on it and the producer never waits on the view.
"""

from __future__ import annotations

import threading
import time
from collections import deque

import numpy as np

from .slot import LatestSlot

#: Round trips kept for the latency percentiles and the rate (the last ones, about 10 s at 60 Hz).
WINDOW = 600


class LinkMonitor:
    """Counters of one device link, updated by the producer, read as one snapshot by the view.

    ``rate_hz`` is answered frames per second over the last ``WINDOW`` answers (or 2 s, whichever
    is shorter); latency percentiles are over the same round trips (request sent → reply read).
    """

    def __init__(self, window: int = WINDOW) -> None:
        self._lock = threading.Lock()
        self._rtt: deque[float] = deque(maxlen=window)
        self._at: deque[float] = deque(maxlen=window)
        self.sent = self.answered = self.late = self.lost = 0
        self.restarts = self.device_errors = self.passes = 0
        self.crc_errors = 0
        self.device_stats: dict = {}

    def on_sent(self) -> None:
        with self._lock:
            self.sent += 1

    def on_answer(self, rtt_s: float, late: bool) -> None:
        with self._lock:
            self.answered += 1
            self.late += late
            self._rtt.append(rtt_s)
            self._at.append(time.monotonic())

    def on_stream_answer(self, rtt_s: float, counts: dict[str, int]) -> None:
        """One answer of ``sparsepose stream`` (host/stream.py): its round trip and the stream's own counters.

        The stream counts sent/answered/late/lost itself; the monitor takes them as they are so the page
        shows exactly the figures the stream reports, and adds the round trip to the percentiles and rate.
        """
        with self._lock:
            self._rtt.append(rtt_s)
            self._at.append(time.monotonic())
            for k, v in counts.items():
                setattr(self, k, v)

    def set_counts(self, **counts: int) -> None:
        """Set named counters to the values given (a stream's final figures)."""
        with self._lock:
            for k, v in counts.items():
                setattr(self, k, v)

    def add(self, **counts: int) -> None:
        """Add to named counters (lost, restarts, device_errors, passes, crc_errors)."""
        with self._lock:
            for k, v in counts.items():
                setattr(self, k, getattr(self, k) + v)

    def set_device_stats(self, stats: dict) -> None:
        with self._lock:
            self.device_stats = dict(stats)

    def snapshot(self) -> dict:
        with self._lock:
            rtt = np.asarray(self._rtt) * 1e3
            at = list(self._at)
            out = {
                k: getattr(self, k)
                for k in ("sent", "answered", "late", "lost", "restarts", "device_errors", "passes", "crc_errors")
            }
            out["device_stats"] = dict(self.device_stats)
        now = time.monotonic()
        recent = [t for t in at if now - t <= 2.0]
        span = now - recent[0] if len(recent) > 1 else 0.0
        out["rate_hz"] = (len(recent) - 1) / span if span > 0 else 0.0
        for q in (50, 99):
            out[f"latency_ms_p{q}"] = float(np.percentile(rtt, q)) if len(rtt) else float("nan")
        out["latency_ms_max"] = float(rtt.max()) if len(rtt) else float("nan")
        return out


class DeviceFeed:
    """What a device source hands the view: poses by frame index, the latest index, figures, status."""

    def __init__(self, frames: int, name: str = "device") -> None:
        self.name = name
        self.poses = np.full((frames, 23, 4), np.nan, dtype=np.float64)
        self.slot: LatestSlot[int] = LatestSlot()
        self.monitor = LinkMonitor()
        self._lock = threading.Lock()
        self._status = "connecting"
        self._error: str | None = None

    def publish(self, index: int, pose: np.ndarray) -> None:
        """Store the device's pose of frame ``index`` (unit quaternions) and offer the index to the view."""
        self.poses[index] = pose
        self.slot.put(index)

    def set_status(self, text: str) -> None:
        with self._lock:
            self._status = text

    def fail(self, message: str) -> None:
        with self._lock:
            self._error = message
            self._status = "error"

    @property
    def status(self) -> str:
        with self._lock:
            return self._status

    @property
    def error(self) -> str | None:
        with self._lock:
            return self._error
