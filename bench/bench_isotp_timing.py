"""Does the device keep ISO-TP's times on wall time? STmin between its consecutive frames, and the
N_Bs / N_Cr timeouts (1000 ms), measured from the host over SLCAN on the host build and on the
Cortex-M4 under qemu (without -icount, codegen/build.py ``wall_clock``).

ISO-TP is driven by hand here (python-can frames, no can-isotp) so that the host controls exactly
when its flow control and consecutive frames leave:

* STmin: the host asks PING (68-byte raw frame, a multi-frame request), answers the device's first
  frame with flow control ``30 00 STmin`` and timestamps each consecutive frame as it arrives;
  the gaps between them are the device's STmin.
  Each frame is timed twice: by its kernel receive stamp (``FastSlcanBus`` on a socket:// channel:
  when the end of its SLCAN line reached the host's socket, an upper bound) and when the reader
  took it. The first gives the device's pace (its own timer, and under qemu the host's scheduling
  of the emulator); the difference, the *reader lag*, is what the host's scheduling of the reading
  Python thread adds. The median gap, and the mean gap of a reply (its first to its last CF,
  8 gaps), are reported for both.
* N_Bs: the host holds its flow control back for 1000 ms − δ (the reply must still come) and for
  1000 ms + δ (the device must have given up: no consecutive frame, one ISO-TP timeout counted).
* N_Cr: the host stops after its first frame for 1000 ms ∓ δ before its consecutive frames.

    python bench/bench_isotp_timing.py [--stmin 1 5 10 20] [--delta-ms 25] [--targets host mps2-an386]
                                       [--table]
"""

from __future__ import annotations

import argparse
import json
import os
import statistics
import sys
import time
from pathlib import Path

import can

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "tests"))

RX, TX = 0x6A0, 0x6A8  # the device receives on RX and sends on TX
TIMEOUT_MS = 1000


def open_bus(serial_url: str) -> can.BusABC:
    from sparsepose.host.transports.serial import set_nodelay
    from sparsepose.host.transports.slcan import FastSlcanBus

    bus = FastSlcanBus(channel=serial_url, bitrate=500000, sleep_after_open=0)
    set_nodelay(getattr(bus, "serialPortOrig", None))
    return bus


def _next(bus: can.BusABC, pci: int, timeout: float) -> tuple[can.Message, float] | None:
    """The device's next frame on TX whose PCI type is ``pci`` (1 FF, 2 CF, 3 FC) and when it was
    read (``time.time()``; ``msg.timestamp`` is when it came)."""
    deadline = time.perf_counter() + timeout
    while (left := deadline - time.perf_counter()) > 0:
        msg = bus.recv(left)
        if msg is not None and msg.arbitration_id == TX and msg.data and msg.data[0] >> 4 == pci:
            return msg, time.time()
    return None


def _send(bus: can.BusABC, data: bytes) -> float:
    bus.send(can.Message(arbitration_id=RX, data=data, is_extended_id=False))
    return time.perf_counter()


def ping_raw(seq: int, payload: bytes = bytes(range(1, 61))) -> bytes:
    """A PING request as a raw frame (60 payload bytes: 68 raw bytes, first frame + 9 CFs)."""
    from sparsepose.host import protocol as P

    return P.build_raw(P.MsgType.PING, seq, payload)


def send_first_frame(bus: can.BusABC, raw: bytes) -> None:
    _send(bus, bytes([0x10 | (len(raw) >> 8), len(raw) & 0xFF]) + raw[:6])


def send_consecutive_frames(bus: can.BusABC, raw: bytes) -> None:
    off, sn = 6, 1
    while off < len(raw):
        _send(bus, bytes([0x20 | sn]) + raw[off : off + 7])
        off, sn = off + 7, (sn + 1) & 0xF


def _request(bus: can.BusABC, seq: int, cf_delay: float = 0.0) -> int:
    """Send a 68-byte PING as FF + CFs (after the device's FC, then ``cf_delay`` s); its raw size."""
    raw = ping_raw(seq)
    send_first_frame(bus, raw)
    if _next(bus, 3, 2.0) is None:
        raise RuntimeError("the device sent no flow control for the request")
    time.sleep(cf_delay)
    send_consecutive_frames(bus, raw)
    return len(raw)


def stmin_gaps(bus: can.BusABC, stmin_ms: int, seq: int) -> list[float]:
    """Gaps (ms) between the consecutive frames of one reply sent under flow control STmin (the
    first frame follows the flow control at once, so the gaps are those between CFs), by the
    frames' receive stamps."""
    return stmin_timing(bus, stmin_ms, seq)[0]


def stmin_timing(bus: can.BusABC, stmin_ms: int, seq: int) -> tuple[list[float], list[float], list[float]]:
    """One reply under STmin: the CF gaps (ms) by receive stamp and by read time, and each CF's
    reader lag (ms, read time minus receive stamp)."""
    n = _request(bus, seq)
    if _next(bus, 1, 2.0) is None:
        raise RuntimeError("no first frame of the reply")
    _send(bus, bytes([0x30, 0, stmin_ms]))
    came, read = [], []
    for _ in range(-(-(n - 6) // 7)):  # ceil: the reply (a PONG as long as the PING) in CFs of 7 bytes
        got = _next(bus, 2, 2.0)
        if got is None:
            raise RuntimeError("a consecutive frame of the reply is missing")
        came.append(got[0].timestamp)
        read.append(got[1])

    def gaps(t: list[float]) -> list[float]:
        return [(b - a) * 1000.0 for a, b in zip(t, t[1:], strict=False)]

    return gaps(came), gaps(read), [(r - c) * 1000.0 for c, r in zip(came, read, strict=True)]


def n_bs_answered(bus: can.BusABC, hold_ms: float, seq: int) -> bool:
    """Hold the flow control for the reply ``hold_ms``: does the device still send the rest?"""
    _request(bus, seq)
    if _next(bus, 1, 2.0) is None:
        raise RuntimeError("no first frame of the reply")
    time.sleep(hold_ms / 1000.0)
    _send(bus, bytes([0x30, 0, 0]))
    ok = _next(bus, 2, 0.3) is not None
    while _next(bus, 2, 0.1) is not None:
        pass
    return ok


def n_cr_answered(bus: can.BusABC, hold_ms: float, seq: int) -> bool:
    """Pause ``hold_ms`` between the request's FC and its CFs: does the device still answer?"""
    _request(bus, seq, cf_delay=hold_ms / 1000.0)
    got = _next(bus, 1, 0.5)
    if got is not None:
        _send(bus, bytes([0x30, 0, 0]))
        while _next(bus, 2, 0.1) is not None:
            pass
    return got is not None


def measure(serial_url: str, stmins: list[int], delta_ms: float) -> dict:
    bus = open_bus(serial_url)
    try:
        out: dict = {"stmin": {}}
        seq = 1
        for st in stmins:
            gaps, read_gaps, lags, means = [], [], [], []
            for _ in range(5):
                one, one_read, one_lag = stmin_timing(bus, st, seq)
                gaps += one
                read_gaps += one_read
                lags += one_lag
                means.append(sum(one) / len(one))  # first to last CF
                seq += 1
            s, r, lag = sorted(gaps), sorted(read_gaps), sorted(lags)
            out["stmin"][st] = {
                "n": len(s),
                "mean_per_reply_ms": [round(m, 3) for m in means],
                "median_ms": round(statistics.median(s), 3),
                "p10_ms": round(s[len(s) // 10], 3),
                "p90_ms": round(s[(9 * len(s)) // 10], 3),
                "min_ms": round(s[0], 3),
                "max_ms": round(s[-1], 3),
                "at_read": {
                    "median_ms": round(statistics.median(r), 3),
                    "p10_ms": round(r[len(r) // 10], 3),
                    "p90_ms": round(r[(9 * len(r)) // 10], 3),
                },
                "reader_lag_ms": {
                    "median": round(statistics.median(lag), 3),
                    "p90": round(lag[(9 * len(lag)) // 10], 3),
                    "max": round(lag[-1], 3),
                },
            }
        for name, fn in (("n_bs", n_bs_answered), ("n_cr", n_cr_answered)):
            out[name] = {
                "answered_at_%g_ms" % (TIMEOUT_MS - delta_ms): fn(bus, TIMEOUT_MS - delta_ms, seq),
                "answered_at_%g_ms" % (TIMEOUT_MS + delta_ms): fn(bus, TIMEOUT_MS + delta_ms, seq + 1),
            }
            seq += 2
        return out
    finally:
        bus.shutdown()


def main(argv: list[str] | None = None) -> int:
    import link_fixtures as testing

    from sparsepose.host import emulator

    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--stmin", type=int, nargs="+", default=[1, 5, 10, 20])
    ap.add_argument("--delta-ms", type=float, default=25.0)
    ap.add_argument("--targets", nargs="+", default=["host", "mps2-an386"])
    ap.add_argument("--work", default="/tmp/sparsepose-bench-isotp")
    ap.add_argument("--table", action="store_true", help="a markdown table instead of JSON")
    args = ap.parse_args(argv)
    root = Path(args.work)
    root.mkdir(parents=True, exist_ok=True)
    model = testing.tiny_model(root, "mlp")
    results = {}
    for target in args.targets:
        binary = testing.built_device(model, target, root)
        with emulator.start_device(binary, target, "can", tcp=True) as dev:
            results[target] = measure(dev.serial_url, args.stmin, args.delta_ms)
    load = os.getloadavg()
    if not args.table:
        print(json.dumps({"load_average_after": load, "targets": results}, indent=1))
        return 0
    print("load average after: {:.2f} {:.2f} {:.2f}".format(*load))
    print(
        "| target | STmin ms | gap by receive stamp: median (p10-p90) ms | gap at read: median (p10-p90) ms | "
        "reader lag median / p90 ms | N_Bs, N_Cr: 1000 ms -/+ delta |"
    )
    print("|---|---|---|---|---|---|")
    for target, res in results.items():
        timeouts = " ".join(
            "ok" if list(res[k].values()) == [True, False] else f"{k} {list(res[k].values())}" for k in ("n_bs", "n_cr")
        )
        for st, g in res["stmin"].items():
            a, lag = g["at_read"], g["reader_lag_ms"]
            print(
                f"| {target} | {st} | {g['median_ms']:.2f} ({g['p10_ms']:.2f}-{g['p90_ms']:.2f}) | "
                f"{a['median_ms']:.2f} ({a['p10_ms']:.2f}-{a['p90_ms']:.2f}) | "
                f"{lag['median']:.2f} / {lag['p90']:.2f} | {timeouts} |"
            )
    return 0


if __name__ == "__main__":
    sys.exit(main())
