"""60 Hz streaming over CAN (SLCAN) on the emulated devices: late, lost, latency and bus load per mode.

    python bench/bench_stream.py [--model M.spz] [--rate 60] [--seconds 30] [--window 2]
                                 [--targets host mps2-an386] [--modes raw isotp serial]
                                 [--qemu plain pinned buffered] [--breakdown] [--json]

Builds the device for the model on each target (without --model a tiny 16-8 MLP is trained on the
toy generator), starts it on TCP (host: ``--link can``; qemu: its automatic UART link, without
-icount) and streams the same frames (toy data, repeated to fill the time) once in raw CAN mode and
once as windowed ISO-TP STREAM_FRAMEs, through ``FastSlcanBus``. Reports sent / answered / late /
lost and latency p50 / p99 from the frame's scheduled time, and the bus load of the CAN frames that
really went both ways (every frame the host sent through python-can and every frame it received),
in bits from each frame's own bit string (``can_frame_bits``: with its CRC-15 and the stuff bits it
really needs) next to the spec's estimate (8 data bytes per frame, no / worst-case stuffing); the
figures go in docs/protocol.md section 7. Mode ``serial`` streams the same frames as COBS
STREAM_FRAMEs over the device's serial link (host: ``--link serial`` on TCP; qemu: the same UART),
with no bus figures. ``--qemu`` (qemu targets; one row per set-up, in turn in the same run for a
before/after): ``plain`` (the UART on a plain socket, threads left to the scheduler: before issue
12's second round), ``pinned`` (qemu's threads on one CPU, ``emulator.pin_to_one_cpu``),
``buffered`` (pinned, and the socket read through qemu's 32-byte receive buffer,
``emulator.uart_socket``: what ``emulator.start_device`` does, the default).

``--breakdown`` splits each pose's latency into phases from the times of its CAN frames (sent:
when python-can writes the line; received: the kernel's receive stamp of the line, FastSlcanBus):
raw mode *request* (the schedule to the last sensor frame written), *device in* (the last sensor
frame to the first segment frame: the UART bytes into the device, the inference) and *device out*
(the 24 reply frames); ISO-TP the request's first frame to the device's flow control, the host's
consecutive frames, the device's reply first frame, the host's flow control and the reply's
consecutive frames (meaningful with ``--window 1``: the phases are grouped in order). For a qemu
target it adds the CPU time and context switches of qemu's main-loop and vCPU threads
(/proc/PID/task) over the stream.
"""

from __future__ import annotations

import argparse
import json
import os
import tempfile
import time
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


def _crc15(bits: list[int]) -> int:
    crc = 0
    for b in bits:
        crc = ((crc << 1) ^ (0x4599 if ((crc >> 14) & 1) ^ b else 0)) & 0x7FFF
    return crc


def can_frame_bits(arbitration_id: int, data: bytes) -> int:
    """Bits on the wire of a classic 11-bit data frame, stuff bits included: SOF, ID, RTR, IDE, r0,
    DLC, data, CRC-15 (stuffed: after 5 equal bits one opposite bit), then CRC delimiter, ACK slot
    and delimiter, 7 EOF and 3 intermission bits (12, never stuffed)."""
    bits = [0] + [(arbitration_id >> i) & 1 for i in range(10, -1, -1)] + [0, 0, 0]
    bits += [(len(data) >> i) & 1 for i in range(3, -1, -1)]
    for byte in data:
        bits += [(byte >> i) & 1 for i in range(7, -1, -1)]
    crc = _crc15(bits)
    bits += [(crc >> i) & 1 for i in range(14, -1, -1)]
    stuffed, run, last = 0, 0, None
    for b in bits:
        run = run + 1 if b == last else 1
        last = b
        if run == 5:
            stuffed += 1
            last, run = 1 - b, 1  # the stuff bit starts a new run
    return len(bits) + stuffed + 1 + 2 + 7 + 3


class BusMeter:
    """Counts the CAN frames a transport's bus sends and receives, and their bits on the wire."""

    def __init__(self, transport: CanTransport) -> None:
        import can

        self.frames = {"sent": 0, "received": 0}
        self.bits = 0
        self.plain_bits = 0
        bus_send = transport.bus.send

        def send(msg: can.Message, timeout: float | None = None) -> None:
            self._count("sent", msg)
            bus_send(msg, timeout)

        transport.bus.send = send  # type: ignore[method-assign]
        transport.notifier.add_listener(lambda msg: self._count("received", msg))

    def _count(self, way: str, msg: object) -> None:
        data = bytes(msg.data)  # type: ignore[attr-defined]
        self.frames[way] += 1
        self.bits += can_frame_bits(msg.arbitration_id, data)  # type: ignore[attr-defined]
        self.plain_bits += 47 + 8 * len(data)

    def to_json(self, poses: int, seconds: float, bitrate: int = 500000) -> dict:
        n = self.frames["sent"] + self.frames["received"]
        return {
            "frames": dict(self.frames),
            "frames_per_pose": round(n / max(poses, 1), 2),
            "bits_per_pose": round(self.bits / max(poses, 1), 1),
            "bits_per_pose_unstuffed": round(self.plain_bits / max(poses, 1), 1),
            "bus_load_500k_pct": round(100.0 * self.bits / seconds / bitrate, 2),
        }


class PhaseTrace:
    """Every CAN frame of a stream with its time (see ``--breakdown``), and the phases per pose."""

    def __init__(self, transport: CanTransport) -> None:
        import can

        self.events: list[tuple[float, str, int, int]] = []  # (time.time(), "tx"/"rx", id, PCI or -1)
        bus_send = transport.bus.send

        def send(msg: can.Message, timeout: float | None = None) -> None:
            bus_send(msg, timeout)
            self._add(time.time(), "tx", msg)

        transport.bus.send = send  # type: ignore[method-assign]
        transport.notifier.add_listener(lambda msg: self._add(msg.timestamp, "rx", msg))

    def _add(self, t: float, way: str, msg: object) -> None:
        data = bytes(msg.data)  # type: ignore[attr-defined]
        self.events.append((t, way, msg.arbitration_id, data[0] >> 4 if data else -1))  # type: ignore[attr-defined]

    def raw_phases(self, n_sensors: int) -> dict:
        rows, last_in, first_out = [], None, None
        for t, way, cid, _ in self.events:
            if way == "tx" and cid == 0x100 + n_sensors - 1:
                last_in, first_out = t, None
            elif way == "rx" and cid == 0x120 and last_in is not None:
                first_out = t
            elif way == "rx" and cid == 0x140 and last_in is not None and first_out is not None:
                rows.append({"device in": first_out - last_in, "device out": t - first_out})
                last_in = None
        return _percentiles(rows)

    def isotp_phases(self) -> dict:
        steps = [("tx", 1, "request FF"), ("rx", 3, "device FC"), ("tx", 2, "host CFs"), ("rx", 1, "reply FF"),
                 ("tx", 3, "host FC"), ("rx", 2, "reply CFs")]  # fmt: skip
        rows: list[dict] = []
        cur: dict = {}
        stage = 0
        for t, way, cid, pci in [*self.events, (0.0, "tx", 0x6A0, 1)]:  # a last FF closes the last row
            if cid not in (0x6A0, 0x6A8):
                continue
            if (way, pci) == ("tx", 1):
                if len(cur) == len(steps):
                    rows.append(cur)
                cur, stage = {"request FF": t}, 1
            elif cur and stage < len(steps) and (way, pci) == steps[stage][:2]:
                cur[steps[stage][2]] = t
                stage += 1
            elif cur and steps[stage - 1][1] == 2 and (way, pci) == steps[stage - 1][:2]:
                cur[steps[stage - 1][2]] = t  # consecutive frames: the last one counts
        names = [step[2] for step in steps]
        return _percentiles(
            [{f"{a} -> {b}": r[b] - r[a] for a, b in zip(names, names[1:], strict=False)} for r in rows]
        )


def _percentiles(rows: list[dict]) -> dict:
    if not rows:
        return {}
    return {
        key: {
            q: round(float(np.percentile([r[key] for r in rows], p)) * 1e3, 2)
            for q, p in (("p50", 50), ("p90", 90), ("p99", 99))
        }
        for key in rows[0]
    } | {"poses": len(rows)}


def qemu_threads(pid: int) -> dict:
    """CPU seconds and voluntary / involuntary context switches of qemu's threads so far: the main
    loop (the thread whose id is the process id) and the vCPU (the busiest other)."""
    out = {}
    for tid in os.listdir(f"/proc/{pid}/task"):
        with open(f"/proc/{pid}/task/{tid}/stat") as fh:
            f = fh.read().rsplit(")", 1)[1].split()
        with open(f"/proc/{pid}/task/{tid}/status") as fh:
            st = dict(line.split(":", 1) for line in fh.read().splitlines() if "ctxt_switches" in line)
        out[int(tid)] = {
            "cpu_s": round((int(f[11]) + int(f[12])) / os.sysconf("SC_CLK_TCK"), 2),
            "voluntary": int(st["voluntary_ctxt_switches"]),
            "involuntary": int(st["nonvoluntary_ctxt_switches"]),
        }
    main = out.pop(pid)
    vcpu = max(out.values(), key=lambda v: v["cpu_s"]) if out else {}
    return {"main_loop": main, "vcpu": vcpu}


#: docs/protocol.md 5.4: frames per pose, bits per pose without / with worst-case stuffing
SPEC_ESTIMATE = {"raw": (29, 3219, 3915), "isotp": (38, 4218, 5130)}


#: --qemu set-ups: start_device's (pin, rx_buffer)
QEMU_SETUPS = {"plain": (False, False), "pinned": (True, False), "buffered": (True, True)}


def stream_serial(binary: Path, target: str, data: np.ndarray, args: argparse.Namespace, setup: str) -> dict:
    """The same stream as COBS STREAM_FRAMEs over the device's serial link (TCP)."""
    from sparsepose.host.transports import open_transport

    pin, buffered = QEMU_SETUPS[setup]
    with emulator.start_device(binary, target, "serial", tcp=True, pin=pin, rx_buffer=buffered) as dev:
        client = DeviceClient(open_transport(dev.url), timeout=2.0)
        try:
            client.hello()
            return run_stream(client, data, args.rate, window=args.window).to_json()
        finally:
            client.close()


def stream_can(binary: Path, target: str, data: np.ndarray, args: argparse.Namespace, mode: str, setup: str) -> dict:
    """The stream over SLCAN in raw CAN mode or as windowed ISO-TP STREAM_FRAMEs, with its bus load."""
    pin, buffered = QEMU_SETUPS[setup]
    with emulator.start_device(binary, target, "can", tcp=True, pin=pin, rx_buffer=buffered) as dev:
        tr = CanTransport("slcan", dev.serial_url)
        client = DeviceClient(tr, timeout=2.0)
        try:
            client.hello()
            meter = BusMeter(tr)
            trace = PhaseTrace(tr) if args.breakdown else None
            res = run_stream(client, data, args.rate, raw=mode == "raw", window=args.window)
            threads = qemu_threads(dev.process.pid) if args.breakdown and target != "host" else None
        finally:
            client.close()
    spec = dict(zip(("frames_per_pose", "bits_plain", "bits_worst"), SPEC_ESTIMATE[mode], strict=True))
    out = {**res.to_json(), "bus": meter.to_json(res.answered, len(data) / args.rate), "spec_estimate": spec}
    if trace is not None:
        out["phases_ms"] = trace.raw_phases(data.shape[1]) if mode == "raw" else trace.isotp_phases()
        out["qemu_threads"] = threads
    return out


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--model")
    ap.add_argument("--rate", type=int, default=60)
    ap.add_argument("--seconds", type=float, default=30.0)
    ap.add_argument("--window", type=int, default=2)
    ap.add_argument("--targets", nargs="+", default=["host", "mps2-an386"])
    ap.add_argument("--modes", nargs="+", choices=("raw", "isotp", "serial"), default=["raw", "isotp"])
    ap.add_argument("--qemu", nargs="+", choices=tuple(QEMU_SETUPS), default=["buffered"])
    ap.add_argument("--breakdown", action="store_true", help="latency phases per pose, qemu thread times")
    ap.add_argument("--json", action="store_true")
    args = ap.parse_args()
    work = Path(tempfile.mkdtemp(prefix="sparsepose-bench-stream-"))
    model = Path(args.model) if args.model else tiny_model(work)
    data = frames(model, int(args.rate * args.seconds))
    load_before = os.getloadavg()
    rows = []
    for target in args.targets:
        binary = emulator.build_device(model, target, work / "build")
        setups = args.qemu if target != "host" else ["buffered"]  # the host build runs without qemu
        for mode, setup in ((m, q) for m in args.modes for q in setups):
            row = {"target": target, "mode": mode, "qemu": setup if target != "host" else ""}
            if mode == "serial":
                rows.append({**row, **stream_serial(binary, target, data, args, setup)})
            else:
                rows.append({**row, **stream_can(binary, target, data, args, mode, setup)})
    load = {"before": load_before, "after": os.getloadavg()}  # 1, 5, 15 min, as uptime prints them
    if args.json:
        print(json.dumps({"load_average": load, "rows": rows}, indent=1))
        return
    print(f"{args.rate} Hz for {args.seconds:g} s, window {args.window}, over SLCAN/TCP")
    print(
        "load average before: {:.2f} {:.2f} {:.2f}, after: {:.2f} {:.2f} {:.2f}".format(*load["before"], *load["after"])
    )
    print("| target | qemu | mode | sent | answered | late | lost | latency p50 / p99 ms | device dropped |")
    print("|---|---|---|---|---|---|---|---|---|")
    for r in rows:
        print(
            f"| {r['target']} | {r['qemu']} | {r['mode']} | {r['sent']} | {r['answered']} | {r['late']} | "
            f"{r['lost']} | {r['latency_ms_p50']:.2f} / {r['latency_ms_p99']:.2f} | "
            f"{r['device_stats'].get('dropped')} |"
        )
    print(
        "\n| target | qemu | mode | frames per pose (spec) | bits per pose, stuffed (spec: plain / worst) | "
        "bus load at 500 kbit/s |"
    )
    print("|---|---|---|---|---|---|")
    for r in rows:
        if "bus" not in r:
            continue
        b, e = r["bus"], r["spec_estimate"]
        print(
            f"| {r['target']} | {r['qemu']} | {r['mode']} | {b['frames_per_pose']} ({e['frames_per_pose']}) | "
            f"{b['bits_per_pose']} ({e['bits_plain']} / {e['bits_worst']}) | {b['bus_load_500k_pct']} % |"
        )
    for r in rows:
        if r.get("phases_ms"):
            print(f"\n{r['target']} {r['qemu']} {r['mode']}: phases ms (p50 / p90 / p99), qemu threads")
            for name, q in r["phases_ms"].items():
                if isinstance(q, dict):
                    print(f"  {name}: {q['p50']} / {q['p90']} / {q['p99']}")
            if r.get("qemu_threads"):
                print(f"  {r['qemu_threads']}")


if __name__ == "__main__":
    main()
