"""``sparsepose flash``: image checks (ELF / Intel HEX / raw bin against a board's description), the
GDB path end to end on an emulated board started empty (``device start --empty`` -> ``flash`` ->
``verify``), and everything up to the probe for ``--probe`` (no probe is attached here: the error)."""

from __future__ import annotations

import argparse
import json
import selectors
import shutil
import signal
import subprocess
import sys
from pathlib import Path

import pytest

from sparsepose.cli import main
from sparsepose.codegen import build
from sparsepose.core.errors import SparseposeError
from sparsepose.host import flash
from sparsepose.host.image import load_image

# Slow: builds firmware, starts devices, browsers or clusters; `pytest -m "not slow"` is the inner loop.
pytestmark = pytest.mark.slow

needs_arm = pytest.mark.skipif(
    not build.have_arm_toolchain() or shutil.which("make") is None, reason="arm-none-eabi-gcc / qemu-system-arm missing"
)
needs_gdb = pytest.mark.skipif(shutil.which("gdb-multiarch") is None, reason="gdb-multiarch missing (.ci/setup)")


@pytest.fixture(scope="module")
def images(tmp_path_factory: pytest.TempPathFactory) -> dict[str, Path]:
    """The kernels' test app (no model needed) built for three boards and the host."""
    if not build.have_arm_toolchain():
        pytest.skip("arm-none-eabi-gcc / qemu-system-arm missing")
    root = tmp_path_factory.mktemp("images")
    out = {b: build.make(b, "tests", root / b) for b in ("stm32f405", "mps2-an386", "nrf51822")}
    out["host"] = build.make("host", "tests", root / "host")
    return out


def _cli(*args: str) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, "-m", "sparsepose.cli", *args], capture_output=True, text=True, timeout=300)


@needs_arm
def test_elf_hex_and_bin_of_one_build_agree(images: dict[str, Path]) -> None:
    board = build.board_info("stm32f405")
    elf = images["stm32f405"]
    a = load_image(elf, board)
    h = load_image(elf.with_suffix(".hex"), board)
    b = load_image(elf.with_suffix(".bin"), board)
    assert (a.format, h.format, b.format) == ("elf", "hex", "bin")
    assert a.start == h.start == b.start == board.flash_origin and a.arch == "ARMv7E-M"
    blob = b"".join(d for _, d in sorted(a.segments))
    assert b"".join(d for _, d in sorted(h.segments)) == blob == b.segments[0][1]


@needs_arm
def test_bad_images_are_refused_with_the_reason(images: dict[str, Path], tmp_path: Path) -> None:
    stm = build.board_info("stm32f405")
    with pytest.raises(SparseposeError, match=r"X86_64 ELF \(a host build\?\)"):
        load_image(images["host"], stm)
    with pytest.raises(SparseposeError, match=r"loads 0x00000000.*outside board stm32f405's flash 0x08000000"):
        load_image(images["mps2-an386"], stm)  # another board's build
    with pytest.raises(SparseposeError, match=r"ARMv7E-M code; board nrf51822's cortex-m0"):
        load_image(images["mps2-an386"], build.board_info("nrf51822"))
    data = images["stm32f405"].read_bytes()
    (tmp_path / "cut.elf").write_bytes(data[: len(data) // 3])
    with pytest.raises(SparseposeError, match=r"cut.elf (is truncated|is not a readable ELF)"):
        load_image(tmp_path / "cut.elf", stm)
    hexlines = images["stm32f405"].with_suffix(".hex").read_text().splitlines()
    (tmp_path / "cut.hex").write_text("\n".join(hexlines[: len(hexlines) // 2]) + "\n")
    with pytest.raises(SparseposeError, match=r"cut.hex is truncated"):
        load_image(tmp_path / "cut.hex", stm)
    (tmp_path / "big.bin").write_bytes(images["stm32f405"].with_suffix(".bin").read_bytes() + bytes(stm.flash_size))
    with pytest.raises(SparseposeError, match=r"big.bin loads .*outside board stm32f405's flash"):
        load_image(tmp_path / "big.bin", stm)
    (tmp_path / "junk.bin").write_bytes(b"\xff" * 64)
    with pytest.raises(SparseposeError, match=r"initial stack pointer 0xffffffff is outside"):
        load_image(tmp_path / "junk.bin", stm)
    (tmp_path / "empty.bin").write_bytes(b"")
    with pytest.raises(SparseposeError, match=r"empty.bin is empty"):
        load_image(tmp_path / "empty.bin", stm)


@needs_arm
def test_cli_errors_before_anything_is_written(images: dict[str, Path]) -> None:
    elf = str(images["stm32f405"])
    res = _cli("flash", str(images["host"]), "--board", "stm32f405", "--gdb", "127.0.0.1:9")
    assert res.returncode == 2 and "error: image" in res.stderr and "host build" in res.stderr
    assert "Traceback" not in res.stderr
    res = _cli("flash", elf, "--board", "stm32f405")
    assert res.returncode == 2 and "--gdb HOST:PORT or --probe" in res.stderr
    res = _cli("flash", elf, "--board", "stm32f405", "--gdb", "nowhere")
    assert res.returncode == 2 and "expected HOST:PORT" in res.stderr
    res = _cli("flash", elf, "--gdb", "127.0.0.1:9")
    assert res.returncode == 2 and "--board is required" in res.stderr


@needs_arm
def test_probe_missing_is_a_clear_error(images: dict[str, Path]) -> None:
    """Everything up to the probe: the image is checked, then pyocd finds no probe (none attached here)."""
    pytest.importorskip("pyocd")
    res = _cli("flash", str(images["stm32f405"]), "--board", "stm32f405", "--probe")
    assert res.returncode == 2, res.stdout + res.stderr
    assert "fits board stm32f405" in res.stdout
    assert "error: no debug probe found: pyocd searched USB for CMSIS-DAP" in res.stderr
    assert "Traceback" not in res.stderr
    res = _cli("flash", str(images["mps2-an386"]), "--board", "mps2-an386", "--probe")
    assert res.returncode == 2 and "names no debug-probe target" in res.stderr
    res = _cli("flash", str(images["nrf51822"]), "--board", "nrf51822", "--probe", "--dry-run")
    assert res.returncode == 0 and "would run: pyocd: target nrf51822" in res.stdout


@needs_arm
def test_dry_run_prints_the_gdb_steps(images: dict[str, Path]) -> None:
    res = _cli(
        "flash",
        str(images["stm32f405"]),
        "--board",
        "stm32f405",
        "--gdb",
        "127.0.0.1:9",
        "--gdb-server",
        "openocd",
        "--dry-run",
    )
    assert res.returncode == 0, res.stderr
    assert "would run: gdb-multiarch" in res.stdout and "target remote 127.0.0.1:9" in res.stdout
    assert "load" in res.stdout and "compare-sections" in res.stdout and "monitor reset run" in res.stdout
    hexed = flash.gdb_commands(
        load_image(images["stm32f405"].with_suffix(".hex"), build.board_info("stm32f405")),
        False,
        "qemu",
        [],
        [(Path("s.bin"), 0x08000000)],
    )
    assert "restore s.bin binary 0x8000000" in hexed and "monitor system_reset" in hexed


class _EmptyBoard:
    """``sparsepose device start --target BOARD --empty`` in the background: (gdb address, UART URL)."""

    def __init__(self, board: str) -> None:
        self.proc = subprocess.Popen(
            [sys.executable, "-m", "sparsepose.cli", "device", "start", "--target", board, "--empty"],
            stdout=subprocess.PIPE,
            stderr=subprocess.PIPE,
            text=True,
        )
        sel = selectors.DefaultSelector()
        assert self.proc.stdout is not None
        sel.register(self.proc.stdout, selectors.EVENT_READ)
        assert sel.select(timeout=60), "device start --empty printed nothing"
        self.gdb_url = self.proc.stdout.readline().strip()
        self.uart_url = self.proc.stdout.readline().strip()
        assert self.gdb_url.startswith("gdb://127.0.0.1:") and self.uart_url.startswith("socket://127.0.0.1:")

    def close(self) -> str:
        self.proc.send_signal(signal.SIGTERM)
        try:
            self.proc.wait(timeout=20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()
        return self.proc.stderr.read() if self.proc.stderr else ""


@pytest.mark.slow
@needs_arm
@needs_gdb
def test_emulated_board_empty_flash_then_verify(tmp_path: Path, tmp_path_factory: pytest.TempPathFactory) -> None:
    """The CI test of flashing: an empty stm32f405 -> `sparsepose flash --model` -> verify over its USART1."""
    import link_fixtures as testing

    root = testing.shared_folder(tmp_path_factory)
    model, data = testing.tiny_model(root, "mlp"), testing.tiny_dataset(root)
    empty = _EmptyBoard("stm32f405")
    try:
        res = _cli(
            "flash",
            "--model",
            str(model),
            "--board",
            "stm32f405",
            "--gdb",
            empty.gdb_url,
            "--build-dir",
            str(root / "build"),
            "--verify",
            empty.uart_url,
            "--data",
            str(data),
            "--frames",
            "10",
        )
        assert res.returncode == 0, res.stdout + res.stderr
        assert "matched." in res.stdout and "read back" in res.stdout and "flashed stm32f405" in res.stdout
        assert "(matches)" in res.stdout and "PASSED: 10 frames" in res.stdout
        res = _cli("verify", empty.uart_url, "--model", str(model), "--data", str(data), "--frames", "8", "--json")
        assert res.returncode == 0 and json.loads(res.stdout)["bit_exact"], res.stderr
        other = testing.tiny_model(root, "nns")
        args = argparse.Namespace(verify=empty.uart_url, timeout=3.0, data=str(data), frames=5)
        with pytest.raises(SparseposeError, match=r"carries model [0-9a-f]{16}, not [0-9a-f]{16}"):
            flash._verify_after(args, str(other))
    finally:
        err = empty.close()
    assert "device stopped" in err


@pytest.mark.slow
@needs_arm
@needs_gdb
def test_flash_intel_hex_onto_empty_nrf51822(tmp_path_factory: pytest.TempPathFactory) -> None:
    """The Cortex-M0 board, flashed from the build's .hex (restore + read back, no ELF sections)."""
    import link_fixtures as testing

    from sparsepose.host import emulator

    root = testing.shared_folder(tmp_path_factory)
    model, data = testing.tiny_model(root, "mlp"), testing.tiny_dataset(root)
    elf = emulator.build_device(model, "nrf51822", root / "build")
    empty = _EmptyBoard("nrf51822")
    try:
        assert main(["flash", str(elf.with_suffix(".hex")), "--board", "nrf51822", "--gdb", empty.gdb_url]) == 0
        res = _cli("verify", empty.uart_url, "--model", str(model), "--data", str(data), "--frames", "8", "--json")
        out = json.loads(res.stdout)
        assert res.returncode == 0 and out["bit_exact"] and out["device"]["build_target"] == "nrf51822"
    finally:
        empty.close()
