"""Inferences per second and round-trip latency over each link, next to PING on the same link.

    python bench/bench_link.py [--model M.spz] [--n 300] [--json]

Builds the device app (host and, if the toolchain is there, mps2-an386 under qemu) and the
in-process device (inproc://), then per link measures PING (16-byte payload) and INFER round trips
in one process. The host SLCAN link runs twice, with python-can's stock ``slcanBus`` (one byte per
read) and with ``FastSlcanBus`` (what is waiting per read), so their ratio comes from one run.
Without --model a tiny MLP is trained on the toy generator (a few seconds). The figures go in
docs/protocol.md section 7.
"""

from __future__ import annotations

import argparse
import json
import shutil
import tempfile
import time
from pathlib import Path

import numpy as np

from sparsepose.host import emulator
from sparsepose.host.client import DeviceClient
from sparsepose.host.transports import open_transport
from sparsepose.host.transports.can import CanTransport
from sparsepose.host.transports.inproc import InprocDevice, InprocTransport, library_for


def tiny_model(folder: Path) -> Path:
    from sparsepose.core import toy
    from sparsepose.core.body import sensor_configuration
    from sparsepose.core.modelfile import save_model
    from sparsepose.trainer.models import train

    ds = toy.generate(subjects=2, frames_per_subject=200, seed=3)
    model = train.train(
        ds, sensor_configuration("D"), train.TrainOptions(hidden=(250, 100), max_epochs=3, qat_epochs=1)
    )
    return save_model(model, folder / "bench.spz", overwrite=True)


def measure(client: DeviceClient, n: int) -> dict:
    info = client.hello()
    q = np.zeros((info.n_sensors, 4), np.int16)
    q[:, 0] = 16384
    for _ in range(10):  # warm up
        client.ping(b"x" * 16)
        client.infer(q)
    ping = [client.ping(bytes(16)) for _ in range(n)]
    t0 = time.perf_counter()
    rtt, cyc = [], []
    for _ in range(n):
        t = time.perf_counter()
        pose = client.infer(q)
        rtt.append(time.perf_counter() - t)
        cyc.append(pose.cycles)
    wall = time.perf_counter() - t0
    ms = lambda x, p: float(np.percentile(x, p) * 1e3)  # noqa: E731
    return {
        "ping_p50_ms": ms(ping, 50),
        "ping_p99_ms": ms(ping, 99),
        "infer_p50_ms": ms(rtt, 50),
        "infer_p99_ms": ms(rtt, 99),
        "infer_per_s": n / wall,
        "device_cycles": float(np.median(cyc)),
        "cycle_unit": info.cycle_unit,
        "retries": client.counters.retries,
        "timeouts": client.counters.timeouts,
    }


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model")
    ap.add_argument("--n", type=int, default=300)
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="sparsepose-bench-"))
    model = Path(args.model) if args.model else tiny_model(work)
    # (target, link, tcp, variant): variant "stock" = python-can's own slcanBus
    runs = [
        ("host", "serial", False, ""),
        ("host", "serial", True, ""),
        ("host", "can", True, "stock"),
        ("host", "can", True, ""),
    ]
    if shutil.which("qemu-system-arm") and shutil.which("arm-none-eabi-gcc"):
        runs += [("mps2-an386", "serial", True, ""), ("mps2-an386", "can", True, "")]
    results = []
    lib = library_for(model, work / "build")
    client = DeviceClient(InprocTransport(InprocDevice(lib), url=f"inproc://{model}"), timeout=3.0)
    results.append({"link": "in-process (inproc://, ctypes)", **measure(client, args.n)})
    client.close()
    for target, link, tcp, variant in runs:
        binary = emulator.build_device(model, target, work / "build")
        with emulator.start_device(binary, target, link, tcp=tcp) as dev:
            if link == "can":
                transport = CanTransport("slcan", dev.serial_url, fast_slcan=variant != "stock")
            else:
                transport = open_transport(dev.url)
            client = DeviceClient(transport, timeout=3.0)
            try:
                r = measure(client, args.n if link == "serial" else max(50, args.n // 4))
            finally:
                client.close()
        where = "qemu tcp" if target != "host" else ("tcp" if tcp else "pty")
        if link == "can":
            where += ", stock python-can slcanBus" if variant == "stock" else ", FastSlcanBus"
        results.append({"link": f"{target} {link} ({where})", **r})
    if args.json:
        print(json.dumps(results, indent=1))
        return
    print("| link | PING p50 / p99 ms | INFER p50 / p99 ms | INFER/s | device cycles (median) |")
    print("|---|---|---|---|---|")
    for r in results:
        print(
            f"| {r['link']} | {r['ping_p50_ms']:.3f} / {r['ping_p99_ms']:.3f} | {r['infer_p50_ms']:.3f} / "
            f"{r['infer_p99_ms']:.3f} | {r['infer_per_s']:.0f} | {r['device_cycles']:.0f} {r['cycle_unit']} |"
        )


if __name__ == "__main__":
    main()
