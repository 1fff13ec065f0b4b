"""``sparsepose stream ... --view``: the live view beside a stream (docs/view.md, "stream --view").

The stream itself is untouched: :func:`host.stream.run_stream` runs in the command's main thread,
owns the device link and sends on its own schedule. Its ``on_pose`` hook is
:meth:`StreamView.on_pose`, which does O(1) work and never waits on the view: it copies the
stream's counters into the :class:`~.feed.LinkMonitor` and publishes the frame index through the
feed's bounded latest-value slot (:class:`~.slot.LatestSlot`; an index the view has not taken yet
is overwritten and counted as *dropped for view*) after copying the (23, 4) pose into the feed's
preallocated row. The render loop
(:class:`~.session.ViewSession`) runs in a daemon thread and takes the newest index at most
``--max-fps`` times a second; a slow browser therefore only makes it skip frames.

The page is served before the device is touched, so a port in use is an ``error:`` before the
stream starts. After the stream has ended and printed its report the page stays up, showing the
last frame and the final figures, until Ctrl-C or SIGTERM; the command's exit status is then the
stream's own.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

import numpy as np

from .. import protocol as P
from ..stream import StreamResult
from .cli import check_view_args, lift_m
from .feed import DeviceFeed
from .page import ViewPage
from .session import ViewSession
from .sources import COLOURS, recording_of, recording_tracks


def stream_counts(result: StreamResult) -> dict[str, int]:
    """The stream's counters under the names the link figures use."""
    c = result.counters
    return {
        "sent": c.requests,
        "answered": c.answered,
        "late": c.late,
        "lost": c.timeouts,
        "restarts": c.restarts,
        "device_errors": c.device_errors,
        "crc_errors": c.crc_errors,
    }


class StreamView:
    """The page, the feed and the render-loop thread of one ``stream --view``."""

    def __init__(self, page: ViewPage, session: ViewSession, feed: DeviceFeed, model=None) -> None:
        self.page, self.session, self.feed, self.model = page, session, feed, model
        self._stop = threading.Event()
        self._streaming = True
        self._thread = threading.Thread(target=self._render, name="sparsepose-stream-view", daemon=True)
        self._old_term = signal.signal(signal.SIGTERM, self._term)
        self._thread.start()

    @classmethod
    def open(cls, args: argparse.Namespace, ds, frames: int) -> StreamView:
        """Serve the view of ``frames`` frames of trial ``args.trial`` of ``ds`` (before the device is touched)."""
        check_view_args(args)
        rec = recording_of(ds, args.data, args.trial, frames)
        model = None
        if args.model:
            from sparsepose.core.modelfile import load_model

            model = load_model(args.model)
            model.meta.setdefault("path", str(args.model))
        tracks = recording_tracks(rec, model)
        feed = DeviceFeed(rec.frames)
        names = [(t.name, t.colour) for t in tracks] + [("device", COLOURS["device"])]
        sources = ", ".join(n for n, _ in names)
        title = (
            f"**sparsepose view** — stream of {rec.path}, trial {rec.trial} `{rec.name}`, {rec.frames} "
            f"frames at {args.rate:g} Hz; {sources}" + (f"; model `{args.model}`" if model else "")
        )
        page = ViewPage(args.host, args.port, title, names, rec.frames, lift_m(tracks[0].pos), seekable=False)
        session = ViewSession(page, rec, tracks, feed, args.rate, args.max_fps)
        view = cls(page, session, feed, model)
        print(
            f"view: {page.url()} (sources {sources}; the page stays up after the stream until Ctrl-C)",
            file=sys.stderr,
            flush=True,
        )
        return view

    # -- the stream's side ----------------------------------------------------------------------
    def connected(self, url: str, info: P.DeviceInfo, rate_hz: float) -> None:
        """The device answered INFO: check it runs ``--model`` (if given) and say so on the page."""
        if self.model is not None:
            from .producer import check_device_model

            check_device_model(self.model, info, url)
        self.feed.set_status(
            f"streaming to {url} at {rate_hz:g} Hz ({info.build_target}, model {info.model_hash[:12]}…)"
        )

    def on_pose(self, index: int, pose: np.ndarray, rtt_s: float, result: StreamResult) -> None:
        """``run_stream``'s hook: counters into the monitor, the pose row and its index into the feed."""
        self.feed.monitor.on_stream_answer(rtt_s, stream_counts(result))
        self.feed.publish(index, pose)

    def finished(self, result: StreamResult) -> None:
        """The stream's final counters and the device's STREAM_STATS (frames lost at the end included)."""
        mon = self.feed.monitor
        mon.set_counts(**stream_counts(result), passes=1)
        mon.set_device_stats(result.device_stats)
        self._streaming = False
        self.feed.set_status(f"stream finished: sent {result.sent}, answered {result.answered}, lost {result.lost}")

    # -- the view's side ------------------------------------------------------------------------
    def _render(self) -> None:
        try:
            self.session.run(self._stop, lambda message: None)
        except Exception as exc:  # noqa: BLE001 - a failing view must not end the stream; say why, once
            print(
                f"\nerror: the view stopped (the stream goes on): {type(exc).__name__}: {exc}",
                file=sys.stderr,
                flush=True,
            )

    def _term(self, *_: object) -> None:
        self._stop.set()
        if self._streaming:
            raise KeyboardInterrupt  # SIGTERM during the stream ends it like Ctrl-C (the link is closed)

    def linger(self, status: int) -> int:
        """After the report: keep the page up until Ctrl-C or SIGTERM; returns the stream's ``status``."""
        self._streaming = False
        print(f"stream done; the view stays at {self.page.url()} until Ctrl-C", file=sys.stderr, flush=True)
        try:
            while not self._stop.is_set() and self._thread.is_alive():
                self._stop.wait(0.2)
        except KeyboardInterrupt:
            pass
        return status

    def close(self) -> None:
        self._stop.set()
        self._thread.join(timeout=5.0)
        signal.signal(signal.SIGTERM, self._old_term)
        self.page.close()
        print("view stopped", file=sys.stderr, flush=True)

    def __enter__(self) -> StreamView:
        return self

    def __exit__(self, *_: object) -> None:
        self.close()
