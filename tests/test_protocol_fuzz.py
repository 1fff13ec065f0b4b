"""Short libFuzzer runs (ASan + UBSan): the C frame parser, SLCAN and ISO-TP receivers alone, then the
whole device side (dispatcher, sp_infer, serial and CAN links, the model update engine on a RAM flash
store) with a real tiny model linked in (firmware/fuzz/device/fuzz_device.c checks its invariants),
seeded with signed update sessions. Bounded: about 25 s in all."""

from __future__ import annotations

import os
import shutil
import struct
import subprocess
import time
from pathlib import Path

import pytest

# Slow: builds firmware, starts devices, browsers or clusters; `pytest -m "not slow"` is the inner loop.
pytestmark = pytest.mark.slow

ROOT = Path(__file__).resolve().parents[1]
FRAME_SECONDS, DEVICE_SECONDS = 2, 8
IDENTITY_RECORD = b"\x00\x40" + bytes(6) + b"\x00"  # make_quat: w = 1.0 (Q14), then the nudge byte


def _update_seeds(folder: Path, model_dir: Path, n_sensors: int, out: Path) -> tuple[Path, int]:
    """Update sessions in fuzz_device.c's mode-5 record format (update_session) around a real signed
    image of another NNS (32 prototypes: it fits the factory's workspace): the public key to build
    in and the longest seed."""
    import link_fixtures as testing

    from sparsepose.codegen import golden
    from sparsepose.codegen import image as I
    from sparsepose.core.body import sensor_configuration
    from sparsepose.core.dataset import load
    from sparsepose.core.keys import generate, load_private
    from sparsepose.trainer.models import train

    key, pub = generate(folder / "fuzz-key")
    opts = train.TrainOptions(kind="nns", prototypes=32, k=8, seed=2, exclude_subjects=testing.HELD_OUT)
    im = golden.integer_model(train.train(load(testing.tiny_dataset(folder)), sensor_configuration("D"), opts))
    img = I.build_image(im, private_key=load_private(key))

    def rec(kind: int, payload: bytes) -> bytes:
        return bytes([kind]) + struct.pack("<H", len(payload)) + payload

    infer = b"\x05" + IDENTITY_RECORD * n_sensors
    query, factory, rollback = (rec(4, bytes([op, 0, 0, 0])) for op in (0, 1, 2))

    def upload(timeout_s: int) -> bytes:
        data = b"".join(
            rec(1, struct.pack("<I", off) + img[256 + off : 256 + off + 496]) for off in range(0, len(img) - 256, 496)
        )
        return rec(0, struct.pack("<HH", timeout_s, 0) + img[:256]) + data + rec(2, b"")

    confirm = rec(3, bytes.fromhex(im.content_hash))
    sessions = {
        "update-confirm-reboot": upload(0) + infer + confirm + infer + b"\x06" + infer + query + factory + infer,
        "update-trial-reboot": upload(0) + infer + b"\x06" + query + infer,
        "update-trial-timeout": upload(1) + b"\x07\x14\x00" + infer + query,
        "update-rollback": upload(0) + rollback + infer + upload(0) + confirm,
    }
    out.mkdir(parents=True, exist_ok=True)
    for name, body in sessions.items():
        (out / name).write_bytes(b"\x05" + body)
    return pub, max(len(b) + 1 for b in sessions.values())


def test_fuzz_protocol_and_device_short_run(tmp_path: Path, tmp_path_factory: pytest.TempPathFactory) -> None:
    for tool in ("clang", "make"):
        if shutil.which(tool) is None:
            pytest.skip(f"{tool} not installed")
    import link_fixtures as testing

    from sparsepose.host import emulator

    root = testing.shared_folder(tmp_path_factory)
    model_dir = emulator.codegen_model(testing.tiny_model(root, "nns"), tmp_path / "model")
    work = tmp_path / "fuzz"
    seeds = tmp_path / "update-seeds"
    pub, longest = _update_seeds(root, model_dir, 5, seeds)
    env = {**os.environ, "PUBKEY": str(pub), "DEVICE_SEEDS": str(seeds), "DEVICE_MAX_LEN": str(longest + 512)}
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
        env=env,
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
    # the seeds reach the whole update flow: signature check, self-test, confirm, boot fallback
    one = subprocess.run(
        [str(work / "fuzz_device"), "-runs=0", f"-max_len={longest + 512}", "-print_coverage=1", str(seeds)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert one.returncode == 0, one.stderr[-3000:]
    covered = {line.split()[-2] for line in (one.stdout + one.stderr).splitlines() if line.startswith("COVERED_FUNC")}
    for fn in ("on_commit", "on_confirm", "sp_sig_verify", "sp_image_selftest", "fall_back", "sp_update_boot"):
        assert fn in covered, f"{fn} not reached by the update seeds"
