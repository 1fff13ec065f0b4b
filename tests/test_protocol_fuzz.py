"""A short libFuzzer run (ASan + UBSan) of the C frame parser, SLCAN and ISO-TP receivers."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]


def test_fuzz_protocol_short_run(tmp_path: Path) -> None:
    if shutil.which("clang") is None:
        pytest.skip("clang not installed")
    res = subprocess.run(["bash", str(ROOT / "bench" / "fuzz_protocol.sh"), "8", str(tmp_path)],
                         capture_output=True, text=True, timeout=120)
    if res.returncode != 0 and "fuzzer" in res.stderr and "unsupported" in res.stderr:
        pytest.skip("clang without libFuzzer runtime")
    assert res.returncode == 0, res.stdout[-3000:] + res.stderr[-3000:]
    assert "no crash" in res.stdout
    assert not list(tmp_path.glob("crash-*"))
