"""Command line of the device calibration: ``sparsepose device calibrate`` and ``--raw-sensors``.

``device calibrate URL --data D`` simulates the sensors of a recording's still N-pose period (the
subject's calibration pose held for ``--npose-frames`` frames, or ``--npose-trial``/``--npose-start``
of a recording standing still) with seeded mounting offsets and noise, and calibrates the device with
them; ``--query`` only reports, ``--clear`` forgets. ``verify``/``stream --raw-sensors`` do the same
calibration first and then send raw readings of the same simulated sensors (the same ``--seed`` gives
the same mounts).
"""

from __future__ import annotations

import argparse
import json

import numpy as np

from sparsepose.codegen import golden_calib as gc
from sparsepose.core import cliargs
from sparsepose.core import sensors as S
from sparsepose.core.body import SEGMENT_INDEX
from sparsepose.core.errors import SparseposeError

from . import calibrate as C

NOISES = ("paper", "none")


def add_raw_args(p: argparse.ArgumentParser, with_switch: bool = True) -> None:
    """The options of the simulated sensors and their N-pose window."""
    if with_switch:
        p.add_argument(
            "--raw-sensors",
            action="store_true",
            help="send simulated raw sensor readings (random mounts + noise) after calibrating the "
            "device with their N-pose window (docs/hub.md)",
        )
    p.add_argument(
        "--seed", type=cliargs.non_negative_int(), default=0, help="seed of the mounts and noise (default 0)"
    )
    p.add_argument(
        "--noise",
        choices=NOISES,
        default="paper",
        help="sensor noise: the paper's measured MTx noise (heading 4.51, tilt 0.49 deg) or none",
    )
    p.add_argument(
        "--mount-deg",
        type=cliargs.real(0.0, 180.0),
        default=C.DEFAULT_MOUNT_DEG,
        help=f"largest random mounting offset in degrees (default {C.DEFAULT_MOUNT_DEG:g})",
    )
    p.add_argument(
        "--npose-frames",
        type=cliargs.integer(1, gc.MAX_WINDOW),
        default=C.DEFAULT_WINDOW,
        help=f"frames of the still N-pose window (default {C.DEFAULT_WINDOW})",
    )
    p.add_argument(
        "--npose-trial",
        type=cliargs.non_negative_int(),
        default=None,
        help="take the window from this trial of --data (default: the subject's N-pose held still)",
    )
    p.add_argument("--npose-start", type=cliargs.non_negative_int(), default=0, help="first frame of it in the trial")
    p.add_argument(
        "--still-deg",
        type=cliargs.real(0.0, 180.0),
        default=C.DEFAULT_STILL_DEG,
        help=f"the device refuses a window that rotated more (default {C.DEFAULT_STILL_DEG:g} deg)",
    )


def _noise(args: argparse.Namespace) -> S.NoiseModel:
    return S.PAPER_MEASURED_NOISE if args.noise == "paper" else S.NoiseModel()


def _window_world(args: argparse.Namespace, subject: int = 0) -> np.ndarray:
    if args.data:
        from sparsepose.core.dataset import load

        ds = load(args.data)
        return C.npose_window(ds, subject, args.npose_frames, args.npose_trial, args.npose_start)
    if args.npose_trial is not None:
        raise SparseposeError("--npose-trial needs --data")
    ident = np.zeros((args.npose_frames, len(SEGMENT_INDEX), 4))
    ident[..., 0] = 1.0
    return ident  # the ideal N-pose


def calibrate_from_args(
    args: argparse.Namespace, client, world: np.ndarray | None = None, subject: int = 0
) -> tuple[C.RawInputs, C.CalibrationState]:
    """Simulate the sensors (window + ``world`` frames), calibrate the device, return both."""
    info = client.hello()
    idx = [SEGMENT_INDEX[s] for s in info.sensor_segments]
    window = _window_world(args, subject)[:, idx]
    check = np.zeros((0, len(idx), 4)) if world is None else np.asarray(world, dtype=np.float64)[:, idx]
    raw = C.raw_inputs(check, window, _noise(args), args.seed, args.mount_deg)
    if getattr(args, "raw_can", False):  # device calibrate --raw-can: the window as raw-CAN sets
        from .calibrate_can import calibrate_in_raw_stream

        state = calibrate_in_raw_stream(client, raw.window_q14, gc.motion_q14_of_deg(args.still_deg))
    else:
        state = C.calibrate(client, raw.window_q14, gc.motion_q14_of_deg(args.still_deg))
    return raw, state


def _print_state(url: str, st: C.CalibrationState, as_json: bool, extra: dict | None = None) -> None:
    if as_json:
        print(json.dumps({**st.to_json(), **(extra or {}), "url": url}, indent=1))
        return
    where = (
        "stored in flash" if st.persistent else ("not stored: the board has no store" if not st.store else "not stored")
    )
    print(f"device at {url}: {st.state}" + (f", {where} (record {st.seq})" if st.calibrated else ""))
    if st.calibrated:
        print(f"  window {st.frames} frames, moved {gc.deg_of_motion_q14(st.motion_q14):.2f} deg")
        for i, m in enumerate(st.mounts):
            print(f"  sensor {i}: mount (w, x, y, z) = {tuple(int(v) for v in m)} Q14")
    for k, v in (extra or {}).items():
        print(f"  {k}: {v}")


def cmd_calibrate(args: argparse.Namespace, open_client) -> int:
    client = open_client(args)
    try:
        if args.query or args.clear:
            client.hello()
            st = C.clear(client) if args.clear else C.query(client)
            _print_state(client.url, st, args.json)
            return 0
        raw, st = calibrate_from_args(args, client)
        extra = {
            "true_mount_error_deg": round(C.mounts_deg(st.mounts, raw.true_mounts), 3),
            "float_mount_difference_deg": round(C.mounts_deg(st.mounts, raw.float_mounts), 4),
        }
        _print_state(client.url, st, args.json, extra)
        return 0
    finally:
        client.close()


def register(dsub: argparse._SubParsersAction, link_args) -> None:
    cal = dsub.add_parser("calibrate", help="N-pose calibration of a device from a recording's still period")
    link_args(cal)
    cal.add_argument("--data", help="dataset (.spd) whose N-pose (or still trial period) the sensors read")
    add_raw_args(cal, with_switch=False)
    cal.add_argument("--query", action="store_true", help="only report the device's calibration")
    cal.add_argument("--clear", action="store_true", help="forget the device's calibration")
    cal.add_argument(
        "--raw-can",
        action="store_true",
        help="send the window as the sets of a raw-CAN stream (docs/protocol.md 3.11; CAN links only)",
    )
    cal.add_argument("--json", action="store_true")
    cal.set_defaults(func=lambda a: cmd_calibrate(a, _open_client()))


def _open_client():
    from .cli import open_client

    return open_client


def verify_prepare(args: argparse.Namespace, client, model, frames):
    """``--raw-sensors`` for verify: calibrate, then the prepare hook of ``verify``."""
    raw, st = calibrate_from_args(args, client, frames.world)
    return C.prepare_raw(model, raw, st.mounts)


def stream_sensors(args: argparse.Namespace, client, world: np.ndarray) -> np.ndarray:
    """``--raw-sensors`` for stream: calibrate, then the raw readings (N, S, 4) Q14 to stream."""
    raw, _ = calibrate_from_args(args, client, world)
    return raw.readings_q14
