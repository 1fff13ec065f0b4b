"""60 Hz streaming over CAN (SLCAN) on the emulated host device: late, lost and latency per mode.

    python bench/bench_stream.py [--model M.spz] [--rate 60] [--seconds 30] [--window 4] [--json]

Builds the host device for the model (without --model a tiny 16-8 MLP is trained on the toy
generator), starts it with ``--link can`` on TCP and streams the same frames (identity-free toy
data, repeated to fill the time) once in raw CAN mode and once as windowed ISO-TP STREAM_FRAMEs,
through ``FastSlcanBus``. Reports sent / answered / late / lost and latency p50 / p99 from the
frame's scheduled time; the figures go in docs/protocol.md section 7.
"""

from __future__ import annotations

import argparse
import json
import tempfile
from pathlib import Path

import numpy as np
from sparsepose.host import emulator
from sparsepose.host.client import DeviceClient
from sparsepose.host.stream import run_stream
from sparsepose.host.transports.can import CanTransport


def tiny_model(folder: Path) -> Path:
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))
    import link_fixtures

    return link_fixtures.tiny_model(folder, "mlp")


def frames(model: Path, n: int) -> np.ndarray:
    from sparsepose.codegen import golden

    from sparsepose.core import toy
    from sparsepose.core.modelfile import load_model

    im = golden.integer_model(load_model(model))
    world = toy.generate(subjects=1, frames_per_subject=400, seed=5).quat.astype(np.float64)
    sensors = golden.sensors_from_world(im, world).astype(np.int16)
    return np.resize(sensors, (n, *sensors.shape[1:]))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model")
    ap.add_argument("--rate", type=int, default=60)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--window", type=int, default=4)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="sparsepose-bench-stream-"))
    model = Path(args.model) if args.model else tiny_model(work)
    binary = emulator.build_device(model, "host", work / "build")
    data = frames(model, int(args.rate * args.seconds))
    rows = []
    for mode in ("raw", "isotp"):
        with emulator.start_device(binary, "host", "can", tcp=True) as dev:
            client = DeviceClient(CanTransport("slcan", dev.serial_url), timeout=2.0)
            try:
                res = run_stream(client, data, args.rate, raw=mode == "raw", window=args.window)
            finally:
                client.close()
        rows.append({"mode": mode, **res.to_json()})
    if args.json:
        print(json.dumps(rows, indent=1))
        return
    print(f"{args.rate} Hz for {args.seconds:g} s, window {args.window}, host device over SLCAN/TCP")
    print("| mode | sent | answered | late | lost | latency p50 / p99 ms | device dropped |")
    print("|---|---|---|---|---|---|---|")
    for r in rows:
        print(f"| {r['mode']} | {r['sent']} | {r['answered']} | {r['late']} | {r['lost']} | "
              f"{r['latency_ms_p50']:.2f} / {r['latency_ms_p99']:.2f} | {r['device_stats'].get('dropped')} |")


if __name__ == "__main__":
    main()
