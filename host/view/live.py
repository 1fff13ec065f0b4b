"""``sparsepose view --live --device URL [--listen URL] [--model M.spz]``: watch what a device is sent.

The command asks the device for its INFO once (a clear error when nothing answers at the URL, or
when ``--model`` is not the model it runs), then opens a :class:`~.tap.Tap` on the device link and
prints two lines on stdout: the page's address, then the **client URL** to give the real client
(``sparsepose stream|verify|device info CLIENT_URL ...``). The tap forwards every byte unchanged;
a :class:`~.livefeed.DecoderThread` decodes the copies into a :class:`~.livefeed.LiveFeed`; the
render loop here (:class:`LiveSession`) takes the newest answered inference at most ``--max-fps``
times a second and shows:

* the device's skeleton: forward kinematics of its pose (``unit_pose`` of the Q14 reply) on the
  reference 1.77 m body (``body.scaled_offsets``), lifted so its feet stand on the ground;
* with ``--model``: the float model run on the same tapped inputs (``PoseModel.predict`` of the
  dequantised sensor quaternions, placed at their INFO segments), beside it, and the device's
  joints coloured by their distance to the float model's, ``d_j = ||p_j^device − p_j^float||``
  (green 0 cm, red 15 cm), with the mean of ``d_j`` over time in the plot;
* the link figures of :func:`live_text`.

The forwarding runs in a process of its own (:class:`~.tap.Tap`), so the page's server, the render
loop and the decoder — Python threads sharing one interpreter lock — cannot delay a byte: a browser
that is slow to take the scene makes this process busier, never the link slower.
"""

from __future__ import annotations

import argparse
import sys
import threading
import time
from collections import deque
from collections.abc import Callable

import numpy as np

from sparsepose.core.errors import SparseposeError

from .. import protocol as P
from . import skeleton
from .livefeed import DecoderThread, LiveFeed, LivePose
from .page import PLOT_SECONDS, ViewPage
from .session import REFRESH_S
from .sources import COLOURS
from .tap import Tap


def _ms(x: float) -> str:
    return "–" if not np.isfinite(x) else f"{x:.2f} ms"


def _counts(c: dict[str, int]) -> str:
    return ", ".join(f"{k} {v}" for k, v in sorted(c.items())) or "none"


def live_text(feed: LiveFeed, tap: Tap) -> str:
    """The tapped link's figures as markdown (what the page shows under "tapped link")."""
    f = feed.snapshot()
    st = tap.stats
    fwd = np.asarray(st.forward_s) * 1e3
    fwd_txt = f"p50 {_ms(float(np.percentile(fwd, 50)))}, p99 {_ms(float(np.percentile(fwd, 99)))}" if len(fwd) else "–"
    published, dropped = feed.slot.counts()
    to_dev, to_cli = f["undecodable"]
    crc = to_dev.get("BAD_CRC", 0) + to_cli.get("BAD_CRC", 0)
    state = "tap stopped" if tap.error else st.client
    return "\n".join(
        [
            f"**tapped link** — {state}; {f['status']}",
            "",
            f"- client `{tap.client_url}` ↔ device `{tap.target.url}`",
            f"- rate {f['rate_hz']:.1f} Hz answered inferences, {f['answered']} in all",
            f"- latency request→reply at the tap p50 {_ms(f['latency_ms_p50'])}, p99 {_ms(f['latency_ms_p99'])}, "
            f"max {_ms(f['latency_ms_max'])}",
            f"- requests: {_counts(f['requests'])}",
            f"- replies: {_counts(f['replies'])}; device errors {f['device_errors']}",
            f"- CRC errors {crc}; undecodable to device: {_counts(to_dev)}; to client: {_counts(to_cli)}",
            f"- forwarded {st.bytes[0]} bytes to the device, {st.bytes[1]} to the client; "
            f"tap delay (read → written) {fwd_txt}",
            f"- dropped for view {dropped} of {published} poses"
            + (f", {st.chunks_dropped} chunks not decoded" if st.chunks_dropped else ""),
        ]
    )


def standing_lift_m(offsets: np.ndarray, ends: np.ndarray) -> float:
    """Height that puts the lowest point of the neutral (all-identity) pose on the ground plane."""
    q = np.zeros((23, 4))
    q[:, 0] = 1.0
    return float(-np.min(skeleton.positions(q, offsets, ends)[:, 2]))


class LiveSession:
    """The render loop of ``view --live``: newest tapped pose, the model on its inputs, the figures."""

    def __init__(self, page: ViewPage, feed: LiveFeed, tap: Tap, model=None, max_fps: float = 60.0) -> None:
        from sparsepose.core import body

        self.page, self.feed, self.tap, self.model = page, feed, tap, model
        self.offsets, self.ends = body.scaled_offsets(), body.scaled_ends()
        self.period = 1.0 / max_fps
        self.shown = 0
        self.history: deque[tuple[float, float]] = deque(maxlen=int(PLOT_SECONDS * 240))
        self._t0: float | None = None
        self._reported = False

    def float_pose(self, inputs_q14: np.ndarray) -> np.ndarray:
        """The float model's (23, 4) pose on the tapped Q14 inputs (INFO sensor order)."""
        from sparsepose.core.body import SEGMENT_INDEX

        world = np.zeros((1, 23, 4))
        world[..., 0] = 1.0
        q = np.asarray(inputs_q14, np.float64) / P.Q_ONE
        q /= np.maximum(np.linalg.norm(q, axis=-1, keepdims=True), 1e-12)
        world[0, [SEGMENT_INDEX[s] for s in self.feed.info.sensor_segments]] = q
        return self.model.predict(world)[0]

    def show(self, lp: LivePose) -> None:
        pos = skeleton.positions(P.unit_pose(lp.pose), self.offsets, self.ends)
        diff = None
        if self.model is not None and len(lp.inputs) == self.feed.info.n_sensors:
            ref = skeleton.positions(self.float_pose(lp.inputs), self.offsets, self.ends)
            diff = skeleton.joint_errors_cm(pos, ref)
            self.page.show("float", ref, None)
            if self._t0 is None:
                self._t0 = lp.t
            self.history.append((lp.t - self._t0, float(skeleton.frame_error_cm(diff))))
        self.page.show("device", pos, diff)
        self.shown += 1

    def refresh(self, fps: float) -> None:
        page = self.page
        if len(self.history) >= 2:
            t_end = self.history[-1][0]
            rows = [(t, d) for t, d in self.history if t >= t_end - PLOT_SECONDS]
            if len(rows) >= 2:
                t, d = np.asarray(rows).T
                page.set_plot(t, {"device": d})
        published, dropped = self.feed.slot.counts()
        state = "playing" if page.playing else "paused"
        page.set_status(f"live · {state} · view {fps:.0f} fps, {self.shown} poses shown, {dropped} dropped for view")
        page.set_link(live_text(self.feed, self.tap))

    def run(self, stop: threading.Event, on_error: Callable[[str], None]) -> None:
        last_refresh = time.monotonic()
        frames_since, fps = 0, 0.0
        self.refresh(0.0)
        while not stop.is_set():
            now = time.monotonic()
            lp = self.feed.slot.take() if self.page.playing else None
            if lp is not None:
                self.show(lp)
                frames_since += 1
            if self.tap.error and not self._reported:
                self._reported = True
                self.page.set_error(self.tap.error)
                on_error(self.tap.error)
            if now - last_refresh >= REFRESH_S:
                fps, frames_since = frames_since / (now - last_refresh), 0
                last_refresh = now
                self.refresh(fps)
            stop.wait(max(0.0, self.period - (time.monotonic() - now)))


def summary_line(feed: LiveFeed, tap: Tap) -> str:
    """The tapped link's totals in one line (printed on stderr when the view stops)."""
    f = feed.snapshot()
    to_dev, to_cli = f["undecodable"]
    return (
        f"tap: {tap.stats.bytes[0]} bytes to the device, {tap.stats.bytes[1]} to the client; "
        f"requests {_counts(f['requests'])}; replies {_counts(f['replies'])}; answered {f['answered']}; "
        f"latency at the tap p50 {_ms(f['latency_ms_p50'])}, p99 {_ms(f['latency_ms_p99'])}; "
        f"undecodable to device {sum(to_dev.values())}, to client {sum(to_cli.values())}; "
        f"dropped for view {feed.slot.counts()[1]} of {feed.slot.counts()[0]}"
    )


class _Threads:
    """What ``serve`` stops at the end: the tap (closing both links), then the decoder once it has caught up."""

    def __init__(self, tap: Tap, decoder: DecoderThread, feed: LiveFeed) -> None:
        self.tap, self.decoder, self.feed = tap, decoder, feed

    def stop(self) -> None:
        self.tap.stop()
        self.decoder.stop()
        self.tap.close()
        print(summary_line(self.feed, self.tap), file=sys.stderr, flush=True)


def _refuse_recording_options(args: argparse.Namespace) -> None:
    for flag, given in (
        ("--data", args.data),
        ("--frames", args.frames is not None),
        ("--rate", args.rate is not None),
        ("--once", args.once),
        ("--no-fake-quant", args.no_fake_quant),
    ):
        if given:
            raise SparseposeError(
                f"{flag} is for a recording; --live shows what another client sends the device (drop {flag})"
            )


def run_live(args: argparse.Namespace) -> int:
    """``sparsepose view --live``: the tap, the decoder and the page, until Ctrl-C or SIGTERM."""
    from sparsepose.core.modelfile import load_model

    from ..cli import open_client
    from .cli import check_view_args, serve
    from .producer import check_device_model
    from .tap import parse_target

    check_view_args(args)
    _refuse_recording_options(args)
    if not args.url and args.can_interface:
        args.url = f"can://{args.can_interface}/{args.can_channel or ''}"
    target = parse_target(args.url or "")
    model = None
    if args.model:
        model = load_model(args.model)
        model.meta.setdefault("path", str(args.model))
    client = open_client(args)  # asked once, before the tap: no device there is an error now
    try:
        info = client.hello()
    finally:
        client.close()
    if model is not None:
        check_device_model(model, info, args.url)
    tap = Tap(target, args.listen, baudrate=args.baudrate)
    tap.start()  # forked before the page's server starts any thread
    try:
        names = [("device", COLOURS["device"])] + ([("float", COLOURS["float"])] if model else [])
        title = (
            f"**sparsepose view** — live tap on `{args.url}` ({info.build_target}, model {info.model_hash[:12]}…, "
            f"{info.n_sensors} sensors); clients connect to `{tap.client_url}`"
            + (f"; beside it the float model `{args.model}` on the tapped inputs" if model else "")
        )
        page = ViewPage(
            args.host,
            args.port,
            title,
            names,
            1,
            standing_lift_m(*_geometry()),
            seekable=False,
            plot_title="device vs float model on the same inputs: mean joint distance (cm)",
            plot_names=["device"] if model else [],
            player=False,
        )
    except BaseException:
        tap.close()
        raise
    feed = LiveFeed(info)
    decoder = DecoderThread(tap, feed, args.can_tx_id, args.can_rx_id)
    decoder.start()
    print(page.url(), flush=True)
    print(tap.client_url, flush=True)
    print(
        f"tap on {args.url}: give the client {tap.client_url} (e.g. sparsepose stream {tap.client_url} --data D); "
        f"view at {page.url()} (Ctrl-C stops)",
        file=sys.stderr,
        flush=True,
    )
    session = LiveSession(page, feed, tap, model, args.max_fps)
    return serve(page, session, _Threads(tap, decoder, feed))


def _geometry() -> tuple[np.ndarray, np.ndarray]:
    from sparsepose.core import body

    return body.scaled_offsets(), body.scaled_ends()
