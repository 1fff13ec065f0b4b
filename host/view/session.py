"""The render loop: moves the view's clock and pushes what it shows to the page, at most ``max_fps``.

Without a device the clock is the player's: ``frame += dt · rate · speed`` while playing, jumping to
wherever the slider is dragged, wrapping at the trial's end. With a device the clock follows the
device: each tick shows the newest answered frame taken from the feed's latest-value slot, with the
truth and the host models at the same frame index; while paused nothing is taken (those frames are
counted as dropped for the view; the device link does not notice). The error plot shows the mean
joint position error (:func:`.skeleton.frame_error_cm`) of every estimate over the last
``PLOT_SECONDS``; the figures refresh four times a second.
"""

from __future__ import annotations

import threading
import time
from collections.abc import Callable

import numpy as np

from . import skeleton
from .feed import DeviceFeed
from .page import PLOT_SECONDS, ViewPage
from .sources import Recording, Track

REFRESH_S = 0.25


def _ms(x: float) -> str:
    return "–" if not np.isfinite(x) else f"{x:.2f} ms"


def link_text(feed: DeviceFeed, target_hz: float) -> str:
    """The link figures as markdown (what the page shows under "device link")."""
    f = feed.monitor.snapshot()
    published, dropped = feed.slot.counts()
    dev = f["device_stats"]
    dev_line = (
        ("device (last pass): " + ", ".join(f"{k} {v}" for k, v in dev.items()))
        if dev
        else "device counters: after the first pass"
    )
    return "\n".join(
        [
            f"**device link** — {feed.status}",
            "",
            f"- rate {f['rate_hz']:.1f} Hz (target {target_hz:g} Hz)",
            f"- latency p50 {_ms(f['latency_ms_p50'])}, p99 {_ms(f['latency_ms_p99'])}, max {_ms(f['latency_ms_max'])}",
            f"- sent {f['sent']}, answered {f['answered']}, late {f['late']}, lost {f['lost']}",
            f"- CRC errors {f['crc_errors']}, device errors {f['device_errors']}, restarts {f['restarts']}, "
            f"passes {f['passes']}",
            f"- {dev_line}",
            f"- dropped for view {dropped} of {published}",
        ]
    )


class ViewSession:
    def __init__(
        self,
        page: ViewPage,
        rec: Recording,
        tracks: list[Track],
        feed: DeviceFeed | None,
        rate_hz: float,
        max_fps: float = 60.0,
    ) -> None:
        self.page, self.rec, self.feed = page, rec, feed
        self.tracks = {t.name: t for t in tracks}
        self.truth = self.tracks["truth"]
        self.rate = float(rate_hz)
        self.period = 1.0 / max_fps
        self.errors = {
            n: skeleton.frame_error_cm(t.errors_cm) for n, t in self.tracks.items() if t.errors_cm is not None
        }
        if feed is not None:
            self.errors[feed.name] = np.full(rec.frames, np.nan)
        self.current = 0
        self.shown = 0
        self.skipped = 0
        self._last_device = -1
        self._reported_error = False

    # -- one frame ------------------------------------------------------------------------------
    def show_frame(self, i: int) -> None:
        for name, t in self.tracks.items():
            self.page.show(name, t.pos[i], t.errors_cm[i] if t.errors_cm is not None else None)
        if self.feed is not None and np.all(np.isfinite(self.feed.poses[i])):
            pos = skeleton.positions(self.feed.poses[i], self.rec.offsets, self.rec.ends)
            self.page.show(self.feed.name, pos, skeleton.joint_errors_cm(pos, self.truth.pos[i]))
        self.shown += 1
        self.current = i

    def _device_errors_upto(self, i: int) -> None:
        """Fill the device's error curve for the frames answered since the last tick (vectorised FK)."""
        assert self.feed is not None
        lo = self._last_device + 1 if i > self._last_device else 0
        rows = np.arange(lo, i + 1)
        q = self.feed.poses[rows]
        ok = np.all(np.isfinite(q), axis=(1, 2))
        if ok.any():
            pos = skeleton.positions(q[ok], self.rec.offsets, self.rec.ends)
            self.errors[self.feed.name][rows[ok]] = skeleton.frame_error_cm(
                skeleton.joint_errors_cm(pos, self.truth.pos[rows[ok]])
            )
        self._last_device = i

    # -- refresh --------------------------------------------------------------------------------
    def refresh(self, fps: float) -> None:
        page, n = self.page, self.rec.frames
        window = int(PLOT_SECONDS * self.rate)
        hi = self.current + 1
        lo = max(0, hi - window)
        hi = max(hi, min(n, lo + window))  # early in a pass: the rest of the window from the last pass
        t = np.arange(lo, hi) / self.rate
        page.set_plot(t, {k: v[lo:hi] for k, v in self.errors.items()})
        page.set_frame(self.current)
        state = "playing" if page.playing else "paused"
        dropped = self.feed.slot.counts()[1] if self.feed is not None else self.skipped
        page.set_status(
            f"frame {self.current}/{n - 1} · t {self.current / self.rate:.2f} s · {state} · "
            f"view {fps:.0f} fps, {self.shown} frames shown, {dropped} dropped for view"
        )
        if self.feed is not None:
            page.set_link(link_text(self.feed, self.rate))

    def run(self, stop: threading.Event, on_error: Callable[[str], None]) -> None:
        """Loop until ``stop`` is set; ``on_error`` is called once with the device feed's error."""
        page, n = self.page, self.rec.frames
        clock = 0.0
        self.show_frame(0)
        last = last_refresh = time.monotonic()
        frames_since = 0
        fps = 0.0
        while not stop.is_set():
            now = time.monotonic()
            dt, last = now - last, now
            if self.feed is not None:
                idx = self.feed.slot.take() if page.playing else None
                if idx is not None:
                    self._device_errors_upto(idx)
                    self.show_frame(idx)
                    frames_since += 1
                if self.feed.error and not self._reported_error:
                    self._reported_error = True
                    page.set_error(self.feed.error)
                    on_error(self.feed.error)
            else:
                if page.seek_to is not None:
                    clock, page.seek_to = float(page.seek_to), None
                elif page.playing:
                    clock = (clock + dt * self.rate * float(page.speed.value)) % n
                i = int(clock)
                if i != self.current:
                    if page.playing:
                        self.skipped += max(0, (i - self.current) % n - 1)
                    self.show_frame(i)
                    frames_since += 1
            if now - last_refresh >= REFRESH_S:
                fps, frames_since = frames_since / (now - last_refresh), 0
                last_refresh = now
                self.refresh(fps)
            stop.wait(max(0.0, self.period - (time.monotonic() - now)))
