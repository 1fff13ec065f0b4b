"""The flash port (firmware/include/sp_flash.h) on the host: NOR rules and the power-cut hook.

Runs the real port code (ports/host/flash_file.c) through the small exerciser app
firmware/app/flashcheck, which prints one line per operation.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import pytest

from sparsepose.codegen import build

RC_RANGE, RC_RULE = -2, -3
PAGE, UNIT, SLOT = 4096, 8, 256 * 1024
STORE = 2 * SLOT + 4 * PAGE


@pytest.fixture(scope="module")
def flashcheck(tmp_path_factory: pytest.TempPathFactory) -> Path:
    return build.make("host", "flashcheck", tmp_path_factory.mktemp("flashcheck") / "build", options={"SANITIZE": "1"})


def run(tool: Path, *args: str | int, check: bool = True) -> subprocess.CompletedProcess[str]:
    res = subprocess.run([str(tool), *map(str, args)], capture_output=True, text=True, timeout=30)
    if check:
        assert res.returncode == 0, res.stderr
    return res


def lines(tool: Path, *args: str | int) -> list[str]:
    return run(tool, *args).stdout.splitlines()


def test_regions_tile_the_store_in_whole_pages(flashcheck: Path) -> None:
    out = run(flashcheck, "region", 0, "region", 1, "region", 2, "region", 3, "region", 4).stdout.splitlines()
    regions = [tuple(map(int, line.split())) for line in out[:4]]
    assert out[4] == "rc -1"
    end = 0
    for offset, size, page, unit in regions:
        assert offset == end and offset % page == 0 and size % page == 0 and size > 0
        assert (page, unit) == (PAGE, UNIT)
        end = offset + size
    assert end == STORE and regions[0][1] == regions[1][1] == SLOT


def test_new_file_is_erased_and_rules_hold(flashcheck: Path, tmp_path: Path) -> None:
    f = tmp_path / "store.bin"
    out = lines(
        flashcheck,
        "--flash",
        f,
        "read",
        0,
        8,
        "write",
        0,
        "0f" * 8,  # 1 -> 0 bits: allowed
        "write",
        0,
        "0e" * 8,  # clears more bits: allowed
        "write",
        0,
        "ff" * 8,  # 0 -> 1 without erase: refused
        "write",
        4,
        "00" * 8,  # misaligned offset
        "write",
        8,
        "00" * 4,  # length not a multiple of the write unit
        "write",
        STORE - 8,
        "00" * 16,  # past the end
        "read",
        0,
        8,
        "erase",
        5,  # the page containing offset 5
        "read",
        0,
        8,
    )
    assert out == [
        "ff" * 8,
        "ok",
        "ok",
        f"rc {RC_RULE}",
        f"rc {RC_RULE}",
        f"rc {RC_RULE}",
        f"rc {RC_RANGE}",
        "0e" * 8,
        "ok",
        "ff" * 8,
    ]
    assert f.stat().st_size == STORE
    assert f.stat().st_mode & 0o777 == 0o600


def test_store_persists_and_erase_is_one_page(flashcheck: Path, tmp_path: Path) -> None:
    f = tmp_path / "store.bin"
    assert lines(flashcheck, "--flash", f, "write", 0, "00" * 8, "write", PAGE, "11" * 8) == ["ok", "ok"]
    assert lines(flashcheck, "--flash", f, "read", 0, 8, "read", PAGE, 8) == ["00" * 8, "11" * 8]
    assert lines(flashcheck, "--flash", f, "erase", PAGE + 100, "read", 0, 8, "read", PAGE, 8) == [
        "ok",
        "00" * 8,
        "ff" * 8,
    ]


def test_store_of_another_size_is_refused(flashcheck: Path, tmp_path: Path) -> None:
    f = tmp_path / "store.bin"
    f.write_bytes(b"\xff" * 100)
    res = run(flashcheck, "--flash", f, "read", 0, 8)
    assert res.stdout.split() == ["rc", "-4"]
    assert "error: --flash" in res.stderr and "100 bytes" in res.stderr
    assert f.read_bytes() == b"\xff" * 100


@pytest.mark.parametrize("op", ["write", "erase"])
def test_cut_tears_the_operation_and_exits(flashcheck: Path, tmp_path: Path, op: str) -> None:
    f = tmp_path / "store.bin"
    lines(flashcheck, "--flash", f, "write", 0, "00" * 32, "write", PAGE - 16, "00" * 16)
    args = ["write", 64, "00" * 32] if op == "write" else ["erase", 0]
    res = run(flashcheck, "--flash", f, "--cut-after", 1, *args, "read", 0, 8, check=False)
    assert res.returncode == 3
    assert "power cut at flash operation 1" in res.stderr
    after = bytes.fromhex("".join(lines(flashcheck, "--flash", f, "read", 0, PAGE)))
    if op == "write":  # the first half of the 32 bytes is programmed, the rest still erased
        assert after[64:80] == b"\0" * 16 and after[80:96] == b"\xff" * 16
    else:  # the first half of the page is erased, the second half keeps its data
        assert after[:32] == b"\xff" * 32 and after[PAGE - 16 : PAGE] == b"\0" * 16


def test_cut_counts_operations_from_one(flashcheck: Path, tmp_path: Path) -> None:
    f = tmp_path / "store.bin"
    res = run(
        flashcheck,
        "--flash",
        f,
        "--cut-after",
        3,
        "write",
        0,
        "00" * 8,
        "read",
        0,
        8,
        "erase",
        0,
        "write",
        8,
        "00" * 8,
        "write",
        16,
        "00" * 8,
        check=False,
    )
    assert res.returncode == 3 and "operation 3" in res.stderr
    # op 1 wrote 0..8, op 2 erased page 0, op 3 is cut: half of its one 8-byte unit rounds down to
    # no bytes programmed, so the page is still all erased
    assert lines(flashcheck, "--flash", f, "read", 0, 24) == ["ff" * 24]


@pytest.mark.parametrize("bad", [["--cut-after", "0"], ["--cut-after", "x"], ["--flash", ""], ["--cut-after"]])
def test_bad_options(flashcheck: Path, bad: list[str]) -> None:
    res = run(flashcheck, *bad, check=False)
    assert res.returncode == 2 and "sparsepose-device:" in res.stderr
