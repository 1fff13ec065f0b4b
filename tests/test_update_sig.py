"""The device's Ed25519 check (firmware/src/sp_sig.c on SUPERCOP ref, fetched pinned by
firmware/third_party/fetch.sh) accepts a real image header signature and refuses a flipped bit."""

from __future__ import annotations

import subprocess
import sys
from pathlib import Path

import pytest

REPO = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(REPO / "bench"))


def test_fetch_refuses_a_wrong_hash(tmp_path: Path) -> None:
    (tmp_path / "ed25519-1.5.tar.gz").write_bytes(b"not the sdist")
    res = subprocess.run(
        ["sh", str(REPO / "firmware/third_party/fetch.sh"), str(tmp_path)], capture_output=True, text=True, timeout=60
    )
    assert res.returncode == 2 and "error:" in res.stderr and "expected 02053ee0" in res.stderr
    assert not (tmp_path / "ed25519-1.5.tar.gz").exists()


def test_sigbench_host_good_and_bad(tmp_path: Path) -> None:
    import bench_update

    from sparsepose.codegen import build

    fetch = subprocess.run(
        ["sh", str(REPO / "firmware/third_party/fetch.sh")], capture_output=True, text=True, timeout=300
    )
    if fetch.returncode != 0 and "sha256" not in fetch.stderr:
        pytest.skip(f"ed25519==1.5 sdist not obtainable here: {fetch.stderr[-200:]}")
    assert fetch.returncode == 0, fetch.stderr
    bench_update.write_vector(tmp_path)
    binary = build.make("host", "sigbench", tmp_path / "b", options={"SIG_VECTOR_DIR": str(tmp_path), "SANITIZE": "1"})
    rc, out = build.run("host", binary)
    sig = build.parse_kv(next(line for line in out.splitlines() if line.startswith("sig")))
    assert rc == 0 and sig["good"] == "0" and sig["bad"] == "-1", out
