"""ISO-TP timing follows wall time on the host build and on the Cortex-M4 under qemu (run without
-icount for the link): STmin between the device's consecutive frames, and the N_Bs / N_Cr timeouts
of 1000 ms (bench/bench_isotp_timing.py drives ISO-TP by hand over SLCAN; the bench reports the
same with a tighter window). Gaps are taken from the frames' kernel receive stamps (FastSlcanBus),
so the reading thread's own scheduling is not in them. Tolerances are for a shared, loaded 2-core
machine: the median gap within 1 ms of STmin on host and 2.5 ms under qemu (whose vCPU competes
with the reader for a core), and each timeout neither before 900 ms nor after 1100 ms."""

from __future__ import annotations

import importlib.util
import shutil
import statistics
from pathlib import Path

import pytest

from sparsepose.host import emulator

# Slow: builds firmware, starts devices, browsers or clusters; `pytest -m "not slow"` is the inner loop.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]


def _bench():
    spec = importlib.util.spec_from_file_location("bench_isotp_timing", ROOT / "bench" / "bench_isotp_timing.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


@pytest.mark.parametrize(
    "target,slack_ms",
    # every wake-up timer of the ports: CMSDK TIMER0 (AN386; AN505 at other IRQs), nRF51 TIMER0
    # COMPARE[1]; the STM32F405 polls the last stretch before a deadline (qemu's TIM2 model
    # does not wake it); AN385/AN500 share AN386's port
    [
        ("host", 1.0),
        ("mps2-an386", 2.5),
        ("mps2-an505", 2.5),
        ("nrf51822", 2.5),
        ("stm32f405", 2.5),
    ],
)
def test_stmin_and_timeouts_follow_wall_time(
    target: str, slack_ms: float, tmp_path_factory: pytest.TempPathFactory
) -> None:
    tools = ("make", "gcc") if target == "host" else ("make", "arm-none-eabi-gcc", "qemu-system-arm")
    if any(shutil.which(t) is None for t in tools):
        pytest.skip(f"missing one of {tools}")
    import link_fixtures as testing

    root = testing.shared_folder(tmp_path_factory)
    binary = testing.built_device(testing.tiny_model(root, "mlp"), target, root)
    b = _bench()
    with emulator.start_device(binary, target, "can", tcp=True) as dev:
        bus = b.open_bus(dev.serial_url)
        try:
            gaps = [g for seq in (1, 2, 3) for g in b.stmin_gaps(bus, 10, seq)]
            assert abs(statistics.median(gaps) - 10.0) <= slack_ms, sorted(gaps)
            assert b.n_bs_answered(bus, 900, 4) and not b.n_bs_answered(bus, 1100, 5)
            assert b.n_cr_answered(bus, 900, 6) and not b.n_cr_answered(bus, 1100, 7)
        finally:
            bus.shutdown()


def _frames(bus, until_pci: int | None = None, n: int = 0, timeout: float = 2.0) -> list[bytes]:
    """The device's next frames (data): up to and including the first of PCI type ``until_pci``,
    or ``n`` of them."""
    import time

    got: list[bytes] = []
    deadline = time.monotonic() + timeout
    while time.monotonic() < deadline:
        msg = bus.recv(max(0.0, deadline - time.monotonic()))
        if msg is not None and msg.arbitration_id == 0x6A8 and msg.data:
            got.append(bytes(msg.data))
            if msg.data[0] >> 4 == until_pci or len(got) == n:
                return got
    raise AssertionError(f"no frame of PCI type {until_pci} (or not {n} frames) within {timeout} s; got {got}")


@pytest.mark.parametrize("target", ["host", "mps2-an386"])
def test_a_request_during_a_reply_waits_for_it(target: str, tmp_path_factory: pytest.TempPathFactory) -> None:
    """Two requests in flight (stream --window N): the device has one transmit buffer, so the
    second request's flow control waits until the first reply is out; both replies arrive whole
    (before, the second reply replaced the first, which was lost)."""
    tools = ("make", "gcc") if target == "host" else ("make", "arm-none-eabi-gcc", "qemu-system-arm")
    if any(shutil.which(t) is None for t in tools):
        pytest.skip(f"missing one of {tools}")
    import link_fixtures as testing

    from sparsepose.host import protocol as P

    root = testing.shared_folder(tmp_path_factory)
    binary = testing.built_device(testing.tiny_model(root, "mlp"), target, root)
    b = _bench()
    first, second = b.ping_raw(1, bytes(range(1, 61))), b.ping_raw(2, bytes(range(101, 161)))
    with emulator.start_device(binary, target, "can", tcp=True) as dev:
        bus = b.open_bus(dev.serial_url)
        try:
            b.send_first_frame(bus, first)
            assert _frames(bus, until_pci=3)[-1][:1] == b"\x30"  # flow control: continue
            b.send_consecutive_frames(bus, first)
            ff1 = _frames(bus, until_pci=1)[-1]  # the first reply's first frame: it waits for our FC
            b.send_first_frame(bus, second)
            with pytest.raises(AssertionError, match="no frame"):
                _frames(bus, until_pci=3, timeout=0.3)  # no flow control for the second request yet
            b._send(bus, bytes([0x30, 0, 0]))
            rest = _frames(bus, until_pci=3)  # the first reply's CFs, then the second request's FC
            assert [f[0] >> 4 for f in rest] == [2] * 9 + [3], rest
            b.send_consecutive_frames(bus, second)
            ff2 = _frames(bus, until_pci=1)[-1]
            b._send(bus, bytes([0x30, 0, 0]))
            cfs2 = _frames(bus, n=9)
        finally:
            bus.shutdown()
    for ff, cfs, request in ((ff1, rest[:9], first), (ff2, cfs2, second)):
        raw = (ff[2:] + b"".join(cf[1:] for cf in cfs))[: (ff[0] & 0xF) << 8 | ff[1]]
        got, sent = P.parse_raw(raw), P.parse_raw(request)
        assert got.type == P.MsgType.PONG and got.seq == sent.seq and got.payload == sent.payload
