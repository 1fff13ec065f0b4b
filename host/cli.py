"""``sparsepose device start|info``, ``sparsepose verify`` and ``sparsepose stream`` (docs/protocol.md 6)."""

from __future__ import annotations

import argparse
import json
import signal
import subprocess
import sys
from pathlib import Path

from sparsepose import cliopts
from sparsepose.core import cliargs
from sparsepose.core.errors import SparseposeError


def _int_id(text: str) -> int:
    try:
        return int(text, 0)
    except ValueError as exc:
        raise argparse.ArgumentTypeError(f"{text!r} is not a CAN identifier (e.g. 0x6A0)") from exc


def _link_args(p: argparse.ArgumentParser) -> None:
    p.add_argument("url", nargs="?", help="device URL: /dev/pts/N, socket://127.0.0.1:PORT, can://slcan/CHANNEL")
    p.add_argument("--can-interface", help="python-can interface (slcan, socketcan, pcan, ...)")
    p.add_argument("--can-channel", help="python-can channel (for slcan: a serial port, pty or socket:// URL)")
    p.add_argument(
        "--can-bitrate", type=cliargs.positive_int(10_000_000), default=500000, help="CAN bit rate (default 500000)"
    )
    p.add_argument("--can-tx-id", type=_int_id, default=None, help="ISO-TP id host -> device (default 0x6A0)")
    p.add_argument("--can-rx-id", type=_int_id, default=None, help="ISO-TP id device -> host (default 0x6A8)")
    p.add_argument(
        "--timeout",
        type=cliargs.positive(3600.0),
        default=1.0,
        help="seconds to wait for each reply (default 1; stream: a frame not answered within it is lost)",
    )
    p.add_argument(
        "--retries", type=cliargs.non_negative_int(100), default=2, help="retries of an unanswered request (default 2)"
    )


def open_client(args: argparse.Namespace):
    from .client import DeviceClient
    from .transports import open_transport

    if args.timeout <= 0 or args.retries < 0:
        raise SparseposeError("--timeout must be > 0 and --retries >= 0")
    transport = open_transport(
        args.url,
        can_interface=args.can_interface,
        can_channel=args.can_channel,
        can_bitrate=args.can_bitrate,
        can_tx_id=args.can_tx_id,
        can_rx_id=args.can_rx_id,
    )
    return DeviceClient(transport, timeout=args.timeout, retries=args.retries)


# ------------------------------------------------------------------------------ device start/info
def _cmd_start(args: argparse.Namespace) -> int:
    from . import emulator

    if args.empty:
        from .flash import cmd_start_empty

        return cmd_start_empty(args)

    # Absolute: make runs inside firmware/, where a relative --build-dir would point elsewhere.
    root = Path(args.build_dir).resolve() if args.build_dir else emulator.default_build_root()
    last = root / f"last-{args.target}"
    if args.model:
        binary = emulator.build_device(args.model, args.target, root, pubkey=args.key)
        root.mkdir(parents=True, exist_ok=True)
        last.write_text(str(binary))
    elif last.exists() and Path(last.read_text().strip()).exists():
        binary = Path(last.read_text().strip())
    else:
        raise SparseposeError(f"no device built yet for {args.target}; pass --model MODEL.spz")
    if args.key and not args.model:
        raise SparseposeError("--key KEY.pub is built into the firmware: pass --model MODEL.spz with it")
    dev = emulator.start_device(
        binary, args.target, args.link, tcp=args.tcp, port=args.port, can_rx_id=args.can_rx_id, can_tx_id=args.can_tx_id
    )
    ids = ""
    if args.link == "can" and (args.can_rx_id is not None or args.can_tx_id is not None):
        ids = (
            f"; connect with --can-tx-id 0x{0x6A0 if args.can_rx_id is None else args.can_rx_id:03X} "
            f"--can-rx-id 0x{0x6A8 if args.can_tx_id is None else args.can_tx_id:03X}"
        )
    stop = {"now": False}

    def _term(*_: object) -> None:
        stop["now"] = True

    # the handlers are in place before the URL is out: a client may signal as soon as it has read it
    signal.signal(signal.SIGTERM, _term)
    try:
        print(dev.url, flush=True)
        print(f"device {args.target} ({args.link}) running{ids}; Ctrl-C stops it", file=sys.stderr, flush=True)
        while not stop["now"]:
            try:
                code = dev.process.wait(timeout=0.2)
            except subprocess.TimeoutExpired:
                continue
            raise SparseposeError(f"the device exited by itself with code {code}")
    except KeyboardInterrupt:
        pass
    finally:
        dev.stop()
        print("device stopped", file=sys.stderr)
    return 0


def _cmd_info(args: argparse.Namespace) -> int:
    from .update import describe_table
    from .update_cli import info_slots

    client = open_client(args)
    try:
        info = client.hello()
        table = info_slots(client)  # only when INFO flags bit 0 announces model updates
    finally:
        client.close()
    if args.json:
        print(json.dumps({**info.to_json(), "slots": table.to_json() if table else None}, indent=1))
        return 0
    j = info.to_json()
    print(
        f"device at {client.url}: protocol {j['protocol_version']}, firmware {j['firmware_version']}, "
        f"target {j['build_target']}"
    )
    print(f"  model {j['model_hash']} ({j['kind']}), sensors {j['sensor_config']}: {', '.join(j['sensor_segments'])}")
    for half, h in j["halves"].items():
        shape = "-".join(map(str, h["dims"])) if h["dims"] else f"{h['n_prototypes']} prototypes, k={h['k']}"
        print(f"  {half}: {h['n_features']} feature and {h['n_outputs']} output quaternions, {shape}")
    print(
        f"  Q{j['q_frac_bits']}, pelvis inclination {'on' if j['pelvis_inclination'] else 'off'}, "
        f"cycles in {j['cycle_unit']}" + (f" at {j['cpu_hz']} Hz" if j["cpu_hz"] else "")
    )
    if table is None:
        print("  no model update support (INFO flags bit 0 clear): the model is the one built into the firmware")
    else:
        for line in describe_table(table):
            print(line)
    return 0


# ------------------------------------------------------------------------------ verify
def _cmd_verify(args: argparse.Namespace) -> int:
    from sparsepose.core.fileio import check_writable
    from sparsepose.core.modelfile import load_model

    from . import verify as V

    if args.frames < 1:
        raise SparseposeError("--frames must be at least 1")
    if args.junit:
        check_writable(Path(args.junit), args.force)
    model = load_model(args.model)
    model.meta.setdefault("path", str(args.model))
    frames = V.load_check_frames(model, args.data, args.frames)
    client = open_client(args)
    try:
        from .calibrate_cli import verify_prepare

        prepare = verify_prepare(args, client, model, frames) if args.raw_sensors else None
        result = V.verify(
            client,
            model,
            frames,
            tolerance_deg=args.tolerance_deg,
            progress=not args.json and sys.stderr.isatty(),
            prepare=prepare,
            smooth=cliopts.smoother_stages(args),
        )
    finally:
        client.close()
    if args.junit:
        V.write_junit(result, args.junit, overwrite=args.force)
    print(json.dumps(result, indent=1) if args.json else V.summary_text(result))
    return 0 if result["passed"] else 1


# ------------------------------------------------------------------------------ stream
def _cmd_stream(args: argparse.Namespace) -> int:
    import contextlib

    if args.model and not args.view:
        raise SparseposeError("--model is shown beside the device by the view: add --view")
    with contextlib.ExitStack() as closing:  # --view: the page closes however the stream ends
        return _stream(args, closing)


def _stream(args: argparse.Namespace, closing) -> int:
    import numpy as np

    from sparsepose.codegen import golden
    from sparsepose.core.dataset import load
    from sparsepose.core.fileio import atomic_path, check_writable
    from sparsepose.core.quaternion import relative

    from .stream import run_stream

    if args.out:
        check_writable(Path(args.out), args.force)
    ds = load(args.data)
    if not 0 <= args.trial < len(ds.trials):
        raise SparseposeError(f"--trial {args.trial}: {args.data} has trials 0..{len(ds.trials) - 1}")
    tr = ds.trials[args.trial]
    stop = tr.stop if args.frames is None else min(tr.stop, tr.start + args.frames)
    world = np.asarray(ds.quat[tr.start : stop], dtype=np.float64)
    view = None
    if args.view:  # served before the device is touched: a port in use fails here
        from .view.streamview import StreamView

        view = closing.enter_context(StreamView.open(args, ds, len(world)))
    client = open_client(args)
    try:
        info = client.hello()
        if view is not None:
            view.connected(client.url, info, args.rate)
        idx = [ds_seg for ds_seg in info.sensor_segments]
        from sparsepose.core.body import SEGMENT_INDEX

        sensors = world[:, [SEGMENT_INDEX[s] for s in idx]]
        sensors = golden.quantize_q14(sensors / np.linalg.norm(sensors, axis=-1, keepdims=True)).astype(np.int16)
        if args.raw_sensors:
            from .calibrate_cli import stream_sensors

            sensors = stream_sensors(args, client, world)
        reference = relative(world[:, :1], world)
        print(
            f"streaming trial {args.trial} ({tr.name}, {len(world)} frames) at {args.rate} Hz to {client.url}",
            file=sys.stderr,
        )
        res = run_stream(
            client,
            sensors,
            args.rate,
            reference=reference,
            display=not args.json,
            reply_timeout=args.timeout,
            raw=args.raw,
            window=args.window,
            on_pose=None if view is None else view.on_pose,
            smooth=cliopts.smoother_stages(args),
        )
    finally:
        client.close()
    if args.out:
        with atomic_path(args.out, overwrite=args.force) as tmp:
            with open(tmp, "wb") as fh:
                np.savez(fh, poses=res.poses.astype(np.float32), reference=reference.astype(np.float32))
    report = res.to_json()
    print(
        json.dumps(report, indent=1)
        if args.json
        else f"sent {res.sent}, answered {res.answered}, late {res.late}, lost {res.lost}, restarts {res.restarts}; "
        f"mean error vs recording {res.mean_angle_deg:.2f} deg; latency p50 {res.latency_ms_p50:.2f} ms, "
        f"p99 {res.latency_ms_p99:.2f} ms; device {res.device_stats}",
        flush=True,
    )
    status = 0 if res.lost == 0 and res.answered == res.sent else 1
    if view is not None:
        view.finished(res)
        return view.linger(status)
    return status


def register(sub: argparse._SubParsersAction) -> None:
    """Add this area's subcommands to the ``sparsepose`` parser."""
    from .emulator import LINKS, TARGETS

    dev = sub.add_parser("device", help="emulated devices and device information")
    dsub = dev.add_subparsers(dest="device_command", metavar="ACTION")
    start = dsub.add_parser("start", help="build (if needed) and start an emulated device; prints its URL")
    start.add_argument("--target", choices=TARGETS, default="host")
    start.add_argument("--link", choices=LINKS, default="serial")
    start.add_argument("--model", help="model file (.spz) to build the device for")
    start.add_argument("--tcp", action="store_true", help="host target: listen on TCP instead of a pty")
    start.add_argument("--port", type=cliargs.integer(1, 65535), default=None, help="TCP port (default: any free one)")
    start.add_argument("--build-dir", help="where builds go (default $TMPDIR/sparsepose-device)")
    start.add_argument(
        "--key",
        metavar="KEY.pub",
        help="build this Ed25519 public key into the firmware: model updates must be signed with its private key",
    )
    start.add_argument(
        "--can-rx-id",
        type=_int_id,
        default=None,
        help="--link can, host target: ISO-TP id the device receives on (default 0x6A0)",
    )
    start.add_argument(
        "--can-tx-id",
        type=_int_id,
        default=None,
        help="--link can, host target: ISO-TP id the device sends on (default 0x6A8)",
    )
    start.add_argument(
        "--empty",
        action="store_true",
        help="emulated board: start halted with nothing in flash; prints its gdb:// and UART URLs "
        "(then `sparsepose flash`)",
    )
    start.set_defaults(func=_cmd_start)
    info = dsub.add_parser("info", help="ask a device for its INFO (firmware, model signature)")
    _link_args(info)
    info.add_argument("--json", action="store_true")
    info.set_defaults(func=_cmd_info)
    from . import calibrate_cli

    calibrate_cli.register(dsub, _link_args)
    from . import update_cli

    update_cli.register_slots(dsub, _link_args)
    dev.set_defaults(func=lambda a: (dev.print_help(), 2)[1])

    ver = sub.add_parser("verify", help="check a device against a model: bit-exact and float tolerance")
    _link_args(ver)
    ver.add_argument("--model", required=True, help="model file (.spz)")
    ver.add_argument("--data", help="dataset (.spd) to take held-out test frames from")
    ver.add_argument("--frames", type=cliargs.positive_int(), default=200, help="number of test frames (default 200)")
    ver.add_argument(
        "--tolerance-deg",
        type=cliargs.real(0.0, 180.0),
        default=5.0,
        help="max angle to the float model in degrees, 0..180 (default 5)",
    )
    ver.add_argument("--json", action="store_true", help="print one JSON object (docs/protocol.md 6.1)")
    ver.add_argument("--junit", help="also write a JUnit XML report")
    ver.add_argument("--force", action="store_true", help="overwrite an existing --junit file")
    cliopts.smoother_options(
        ver,
        "also stream one trial with the device's output smoother on and compare it with the golden smoother bit "
        "for bit (docs/protocol.md 3.4)",
    )
    calibrate_cli.add_raw_args(ver)
    ver.set_defaults(func=_cmd_verify)

    st = sub.add_parser("stream", help="stream a recorded trial through a device at a rate")
    _link_args(st)
    st.add_argument("--data", required=True, help="dataset (.spd)")
    st.add_argument("--trial", type=cliargs.non_negative_int(), default=0, help="trial index (default 0)")
    st.add_argument("--rate", type=cliargs.positive(10_000.0), default=60.0, help="frames per second (default 60)")
    st.add_argument("--frames", type=cliargs.positive_int(), default=None, help="stop after this many frames")
    st.add_argument("--out", help="save the poses (.npz)")
    st.add_argument("--json", action="store_true")
    st.add_argument("--force", action="store_true", help="overwrite an existing --out file")
    st.add_argument("--raw", action="store_true", help="CAN links: raw streaming mode (docs/protocol.md 5.3)")
    st.add_argument("--window", type=cliargs.positive_int(1024), default=2, help="most frames in flight (default 2)")
    cliopts.smoother_options(
        st,
        "the device smooths its answers: a causal one-euro filter per estimated segment, at most one frame of "
        "lag (docs/protocol.md 3.4)",
    )
    st.add_argument(
        "--view",
        action="store_true",
        help="watch the stream in the browser: device beside the truth (docs/view.md); the page "
        "stays up after the report until Ctrl-C",
    )
    st.add_argument(
        "--model",
        help="with --view: also show this model's float and fake-quantised estimates (the device must run it)",
    )
    from .view.cli import add_view_args

    add_view_args(st)
    calibrate_cli.add_raw_args(st)
    st.set_defaults(func=_cmd_stream)
