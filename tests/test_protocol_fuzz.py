"""Short libFuzzer runs (ASan + UBSan): the C frame parser, SLCAN and ISO-TP receivers alone, then the
whole device side (dispatcher, sp_infer, serial and CAN links) with a real tiny model linked in
(firmware/fuzz/device/fuzz_device.c checks its invariants). Bounded: about 20 s in all."""

from __future__ import annotations

import shutil
import subprocess
import time
from pathlib import Path

import pytest

# Slow: builds firmware, starts devices, browsers or clusters; `pytest -m "not slow"` is the inner loop.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
FRAME_SECONDS, DEVICE_SECONDS = 2, 6


def test_fuzz_protocol_and_device_short_run(tmp_path: Path, tmp_path_factory: pytest.TempPathFactory) -> None:
    for tool in ("clang", "make"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} not installed")
    import link_fixtures as testing

    from sparsepose.host import emulator

    root = testing.shared_folder(tmp_path_factory)
    model_dir = emulator.codegen_model(testing.tiny_model(root, "nns"), tmp_path / "model")
    work = tmp_path / "fuzz"
    t0 = time.monotonic()
    res = subprocess.run(
        [
            "bash",
            str(ROOT / "bench" / "fuzz_protocol.sh"),
            str(FRAME_SECONDS),
            str(work),
            str(model_dir),
            str(DEVICE_SECONDS),
        ],
        capture_output=True,
        text=True,
        timeout=120,
    )
    elapsed = time.monotonic() - t0
    if res.returncode != 0 and "fuzzer" in res.stderr and "unsupported" in res.stderr:
        pytest.skip("clang without libFuzzer runtime")
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "fuzz_frame: no crash" in res.stdout
    assert "fuzz_device (" in res.stdout and "5 sensors): no crash" in res.stdout
    assert not list(work.glob("crash-*")) and not list(work.glob("timeout-*"))
    runs = [int(line.split()[1]) for line in res.stdout.splitlines() if line.startswith("Done ")]
    assert len(runs) == 2 and min(runs) > 100  # both fuzzers really ran
    assert elapsed < 60
