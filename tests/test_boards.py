"""Every emulated board as a device: ``sparsepose device start --target BOARD`` builds the device app
for the board (firmware/ports/<board>/board.mk), starts it under the board's qemu machine with the
UART on TCP, and ``sparsepose verify`` is bit-exact against the golden model over that UART, for an
MLP and an NNS (both fit every board, the 16 KB-RAM nRF51822 included). mps2-an386 is covered in
tests/test_link_integration.py."""

from __future__ import annotations

import json
import os
import selectors
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from sparsepose.codegen import build
from sparsepose.host import emulator

# Slow: builds firmware, starts devices, browsers or clusters; `pytest -m "not slow"` is the inner loop.
pytestmark = pytest.mark.slow

BOARDS = [b for b in build.boards() if b not in ("host", "mps2-an386") and build.board_info(b).emulated]
needs_arm = pytest.mark.skipif(
    not build.have_arm_toolchain() or shutil.which("make") is None, reason="arm-none-eabi-gcc / qemu-system-arm missing"
)


@pytest.fixture(scope="module")
def tiny(tmp_path_factory: pytest.TempPathFactory) -> dict:
    import link_fixtures as testing

    root = testing.shared_folder(tmp_path_factory)
    return {
        "root": root,
        "mlp": testing.tiny_model(root, "mlp"),
        "nns": testing.tiny_model(root, "nns"),
        "data": testing.tiny_dataset(root),
    }


def _verify(url: str, model: Path, data: Path, frames: int = 12) -> dict:
    cmd = [
        sys.executable,
        "-m",
        "sparsepose.cli",
        "verify",
        url,
        "--model",
        str(model),
        "--data",
        str(data),
        "--frames",
        str(frames),
        "--json",
        "--timeout",
        "5",
    ]
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=180)
    assert res.returncode == 0, res.stderr + res.stdout
    return json.loads(res.stdout)


@pytest.mark.slow
@needs_arm
@pytest.mark.parametrize("board", BOARDS)
@pytest.mark.parametrize("kind", ["mlp", "nns"])
def test_verify_is_bit_exact_on_board(tiny: dict, board: str, kind: str) -> None:
    elf = emulator.build_device(tiny[kind], board, tiny["root"] / "build")
    with emulator.start_device(elf, board, "serial", timeout=20) as dev:
        out = _verify(dev.url, tiny[kind], tiny["data"])
    assert out["passed"] and out["bit_exact"] and out["frames"] == 12, out["failures"]
    assert out["device"]["build_target"] == board and out["device_cycles"]["unit"] == "cycles"


@pytest.mark.slow
@needs_arm
def test_device_start_cli_on_stm32f405(tiny: dict, tmp_path: Path) -> None:
    """The command a user runs: prints the UART URL, serves verify, stops on SIGTERM."""
    env = {**os.environ, "SPARSEPOSE_BUILD_DIR": str(tiny["root"] / "build")}
    proc = subprocess.Popen(
        [
            sys.executable,
            "-m",
            "sparsepose.cli",
            "device",
            "start",
            "--target",
            "stm32f405",
            "--model",
            str(tiny["mlp"]),
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        env=env,
        text=True,
    )
    try:
        sel = selectors.DefaultSelector()
        assert proc.stdout is not None
        sel.register(proc.stdout, selectors.EVENT_READ)
        assert sel.select(timeout=240), "device start printed no URL"
        url = proc.stdout.readline().strip()
        assert url.startswith("socket://127.0.0.1:"), url
        out = _verify(url, tiny["mlp"], tiny["data"], frames=8)
        assert out["bit_exact"] and out["device"]["build_target"] == "stm32f405"
    finally:
        proc.send_signal(signal.SIGTERM)
        try:
            proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0
    assert "device stopped" in (proc.stderr.read() if proc.stderr else "")


def test_device_start_rejects_a_board_without_emulator(tmp_path: Path) -> None:
    """A board description without a qemu machine cannot be started (clear error, no traceback)."""
    board = build.Board(
        name="real",
        description="",
        kind="cross",
        core="cortex-m4",
        isa="armv7em",
        cpu_flags="",
        float_abi="soft",
        fpu="",
        cycle_unit="cpu",
        cpu_hz=1,
        flash_origin=0,
        flash_size=1,
        ram_origin=0,
        ram_size=1,
        ldscript="",
        links=("uart",),
        uart="",
        qemu_machine="",
        qemu_args=(),
        probe_target="",
    )
    from sparsepose.core.errors import SparseposeError

    with pytest.raises(SparseposeError, match="no qemu machine"):
        build.qemu_command(board, tmp_path / "x.elf")
    with pytest.raises(SparseposeError, match="not emulated"):
        build.check_tools(board, run=True)
