"""``sparsepose view``: the live 3-D view (docs/view.md).

Sources: a recording (``--data D --trial T``: its truth, always), host models (``--model M.spz``:
float and fake-quantised estimates) and a device (``--device URL``: the recording streamed through
it by a producer thread, :mod:`.producer`). Bound to 127.0.0.1 unless ``--host`` says otherwise.
With ``--live`` it shows instead what another client sends the device, through a pass-through tap
(:mod:`.live`). Runs until Ctrl-C or SIGTERM; exit status 2 when a device error was reported on the way.
"""

from __future__ import annotations

import argparse
import signal
import sys
import threading

import numpy as np

from sparsepose.core import cliargs
from sparsepose.core.errors import SparseposeError

DEFAULT_PORT = 8080


def add_view_args(p: argparse.ArgumentParser) -> None:
    """The options shared by ``sparsepose view`` and ``sparsepose stream --view``."""
    p.add_argument(
        "--host",
        default="127.0.0.1",
        help="address the page is served on (default 127.0.0.1: this machine only; 0.0.0.0 shares it with the network)",
    )
    p.add_argument("--port", type=int, default=DEFAULT_PORT, help=f"page port (default {DEFAULT_PORT}; 0: any free)")
    p.add_argument("--max-fps", type=float, default=60.0, help="view updates per second at most (default 60)")


def check_view_args(args: argparse.Namespace) -> None:
    """Refuse bad values of the options :func:`add_view_args` adds (the port is checked when it is bound)."""
    if not args.max_fps > 0:
        raise SparseposeError(f"--max-fps {args.max_fps:g} must be > 0")


def _link_args(p: argparse.ArgumentParser) -> None:
    from ..cli import _int_id

    p.add_argument("--device", dest="url", help="device URL: /dev/pts/N, socket://127.0.0.1:PORT, can://slcan/CHANNEL")
    p.add_argument("--can-interface", help="python-can interface (slcan, socketcan, pcan, ...)")
    p.add_argument("--can-channel", help="python-can channel (for slcan: a serial port, pty or socket:// URL)")
    p.add_argument("--can-bitrate", type=int, default=500000, help="CAN bit rate (default 500000)")
    p.add_argument("--can-tx-id", type=_int_id, default=None, help="ISO-TP id host -> device (default 0x6A0)")
    p.add_argument("--can-rx-id", type=_int_id, default=None, help="ISO-TP id device -> host (default 0x6A8)")
    p.add_argument("--timeout", type=float, default=1.0, help="seconds to wait for each reply (default 1)")
    p.add_argument("--retries", type=int, default=2, help="retries of an unanswered request (default 2)")


def lift_m(truth_pos: np.ndarray) -> float:
    """Height that puts the truth's lowest point over the whole trial on the ground plane."""
    return float(-np.nanmin(truth_pos[..., 2]))


def serve(page, session, streamer=None) -> int:
    """Run the render loop in this thread until SIGINT/SIGTERM; returns 2 if an error was reported."""
    stop = threading.Event()
    failed = {"yes": False}

    def _term(*_: object) -> None:
        stop.set()

    def _on_error(message: str) -> None:
        failed["yes"] = True
        print(f"error: {message}", file=sys.stderr, flush=True)

    old = signal.signal(signal.SIGTERM, _term)
    try:
        session.run(stop, _on_error)
    except KeyboardInterrupt:
        pass
    finally:
        signal.signal(signal.SIGTERM, old)
        if streamer is not None:
            streamer.stop()
        page.close()
        print("view stopped", file=sys.stderr, flush=True)
    return 2 if failed["yes"] else 0


def _cmd_view(args: argparse.Namespace) -> int:
    from sparsepose.core.modelfile import load_model

    from ..cli import open_client
    from .feed import DeviceFeed
    from .page import ViewPage
    from .producer import DeviceStreamer
    from .session import ViewSession
    from .sources import COLOURS, load_recording, recording_tracks

    if args.live:
        from .live import run_live

        return run_live(args)
    if args.listen is not None:
        raise SparseposeError("--listen is the tap's client endpoint: add --live")
    if not args.data:
        raise SparseposeError("--data is required (or --live --device URL to watch what another client sends it)")
    if args.frames is not None and args.frames < 1:
        raise SparseposeError("--frames must be at least 1")
    check_view_args(args)
    if args.url is None and (args.can_interface or args.can_channel):
        args.url = ""  # the CAN flags name the device
    rec = load_recording(args.data, args.trial, args.frames)
    model = None
    if args.model:
        model = load_model(args.model)
        model.meta.setdefault("path", str(args.model))
    rate = float(args.rate) if args.rate else rec.rate_hz
    if not 1 <= round(rate) <= 1000:
        raise SparseposeError(f"--rate {rate:g} must be 1..1000 Hz")
    tracks = recording_tracks(rec, model, fake_quant=not args.no_fake_quant)
    feed = DeviceFeed(rec.frames) if args.url is not None else None
    names = [(t.name, t.colour) for t in tracks] + ([("device", COLOURS["device"])] if feed else [])
    sources = ", ".join(n for n, _ in names)
    title = (
        f"**sparsepose view** — {rec.path}, trial {rec.trial} `{rec.name}`, {rec.frames} frames at "
        f"{rate:g} Hz; {sources}" + (f"; model `{args.model}`" if model else "")
    )
    page = ViewPage(args.host, args.port, title, names, rec.frames, lift_m(tracks[0].pos), seekable=feed is None)
    streamer = None
    if feed is not None:
        streamer = DeviceStreamer(
            lambda: open_client(args),
            rec.world,
            rate,
            feed,
            model=model,
            loop=not args.once,
            reply_timeout=args.timeout,
        )
        streamer.start()
    print(page.url(), flush=True)
    print(f"view of {sources} at {page.url()} (Ctrl-C stops)", file=sys.stderr, flush=True)
    session = ViewSession(page, rec, tracks, feed, rate, args.max_fps)
    return serve(page, session, streamer)


def register(sub: argparse._SubParsersAction) -> None:
    """Add ``sparsepose view`` to the ``sparsepose`` parser."""
    v = sub.add_parser("view", help="live 3-D view in the browser: recording, host models and a device")
    v.add_argument("--data", help="dataset (.spd) with the recording (required unless --live)")
    v.add_argument("--trial", type=int, default=0, help="trial index (default 0)")
    v.add_argument("--frames", type=int, default=None, help="only the first N frames of the trial")
    v.add_argument(
        "--model",
        help="model file (.spz): show its float and fake-quantised estimates "
        "(with --device: the device must run this model)",
    )
    v.add_argument("--no-fake-quant", action="store_true", help="with --model: only the float estimate")
    v.add_argument("--rate", type=float, default=None, help="frames per second (default: the recording's rate)")
    v.add_argument("--once", action="store_true", help="with --device: stream the trial once instead of looping")
    v.add_argument(
        "--live",
        action="store_true",
        help="with --device: tap the device link and show what another client sends it; prints the page, "
        "then the URL to give that client (docs/view.md, --live)",
    )
    v.add_argument(
        "--listen",
        default=None,
        help="with --live: the client endpoint, pty (default: a new /dev/pts/N) or socket://HOST:PORT",
    )
    v.add_argument(
        "--baudrate",
        type=cliargs.positive_int(10_000_000),
        default=115200,
        help="with --live: serial port speed of the device side (default 115200)",
    )
    _link_args(v)
    add_view_args(v)
    v.set_defaults(func=_cmd_view)
