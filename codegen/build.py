"""Build and run the firmware from Python (tests, budget, bench): one place that knows the commands."""

from __future__ import annotations

import shutil
import subprocess
from pathlib import Path

from sparsepose.core.errors import SparseposeError

FIRMWARE_DIR = Path(__file__).resolve().parents[1] / "firmware"
QEMU = "qemu-system-arm"
ARM_GCC = "arm-none-eabi-gcc"


def have_arm_toolchain() -> bool:
    return shutil.which(ARM_GCC) is not None and shutil.which(QEMU) is not None


def firmware_dir() -> Path:
    if not (FIRMWARE_DIR / "Makefile").exists():
        raise SparseposeError(f"firmware sources not found at {FIRMWARE_DIR} (run from a source checkout)")
    return FIRMWARE_DIR


def make(target: str, app: str, build_dir: Path, model_dir: Path | None = None, options: dict | None = None,
         timeout: float = 600) -> Path:
    """``make -C firmware TARGET=.. APP=.. MODEL_DIR=.. BUILD=..``; returns the binary/ELF path."""
    if target == "mps2-an386" and shutil.which(ARM_GCC) is None:
        raise SparseposeError(f"{ARM_GCC} is not installed (apt-get install gcc-arm-none-eabi libnewlib-arm-none-eabi)")
    if shutil.which("make") is None:
        raise SparseposeError("make is not installed")
    cmd = ["make", "-s", "-C", str(firmware_dir()), f"TARGET={target}", f"APP={app}", f"BUILD={build_dir}"]
    if model_dir is not None:
        cmd.append(f"MODEL_DIR={model_dir}")
    for key, value in (options or {}).items():
        cmd.append(f"{key}={value}")
    res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout)
    if res.returncode != 0:
        raise SparseposeError(f"firmware build failed ({' '.join(cmd)}):\n{res.stdout}{res.stderr}")
    return Path(build_dir) / (app if target == "host" else f"{app}.elf")


def qemu_command(elf: Path) -> list[str]:
    return [QEMU, "-M", "mps2-an386", "-display", "none", "-monitor", "none", "-serial", "stdio",
            "-semihosting-config", "enable=on,target=native", "-icount", "shift=0", "-kernel", str(elf)]


def run(target: str, binary: Path, timeout: float = 300) -> tuple[int, str]:
    """Run a host binary or a board ELF under qemu; (exit code, stdout)."""
    if target == "host":
        cmd = [str(binary)]
    else:
        if shutil.which(QEMU) is None:
            raise SparseposeError(f"{QEMU} is not installed (apt-get install qemu-system-arm)")
        cmd = qemu_command(binary)
    try:
        res = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, stdin=subprocess.DEVNULL)
    except subprocess.TimeoutExpired as exc:
        raise SparseposeError(f"{' '.join(cmd)} did not finish within {timeout:.0f} s") from exc
    return res.returncode, res.stdout + res.stderr


def parse_kv(line: str) -> dict[str, str]:
    """``name k1=v1 k2=v2`` → {'k1': 'v1', ...}."""
    return dict(part.split("=", 1) for part in line.split()[1:] if "=" in part)
