"""ISO-TP timing follows wall time on the host build and on the Cortex-M4 under qemu (run without
-icount for the link): STmin between the device's consecutive frames, and the N_Bs / N_Cr timeouts
of 1000 ms (bench/bench_isotp_timing.py drives ISO-TP by hand over SLCAN; the bench reports the
same with a tighter window). Tolerances are for a shared, loaded 2-core machine: the median gap
within 1 ms of STmin on host and 2.5 ms under qemu (whose vCPU competes with the reader for a
core), and each timeout neither before 900 ms nor after 1100 ms."""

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


@pytest.mark.parametrize("target,slack_ms", [("host", 1.0), ("mps2-an386", 2.5)])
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
