"""The C firmware against the golden model: bit-exact on host (also under ASan/UBSan, clang, emulated
SIMD) and on the Cortex-M4 under qemu; the kernels' C unit tests; bad inputs; the budget tool."""

from __future__ import annotations

import json
import re
import shutil
from pathlib import Path

import numpy as np
import pytest

from sparsepose.cli import main
from sparsepose.codegen import budget, build, codegen, golden, synthetic
from sparsepose.core.errors import SparseposeError
from sparsepose.core.modelfile import save_model

# Slow: builds firmware, starts devices, browsers or clusters; `pytest -m "not slow"` is the inner loop.
pytestmark = pytest.mark.slow

needs_gcc = pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None, reason="no gcc/make")
needs_arm = pytest.mark.skipif(not build.have_arm_toolchain(), reason="arm-none-eabi-gcc / qemu-system-arm missing")


KERNEL_TESTS = Path(__file__).resolve().parents[1] / "firmware" / "tests" / "test_kernels.c"


def _kernel_test_count() -> int:
    """How many tests firmware/tests/test_kernels.c registers (its RUN(test_...) lines)."""
    n = len(re.findall(r"^\s*RUN\(\w+\);", KERNEL_TESTS.read_text(), re.M))
    assert n > 0
    return n


def _vectors(im: golden.IntegerModel, n: int = 40, seed: int = 0) -> np.ndarray:
    from sparsepose.core.body import SEGMENTS

    cfg = ",".join(SEGMENTS[i] for i in im.sensor_segments)
    s = golden.sensors_from_world(im, synthetic.random_world(cfg, n, seed=seed)).astype(np.int64)
    # bad frames the firmware must reject with the right code
    s[1, 0, 2] = -32768  # NaN-like sentinel
    s[2, 1] = 0  # all-zero quaternion
    s[3, 2] = [16384 + 300, 0, 0, 0]  # out of range
    s[4, -1] = [12000, 12000, 0, 0]  # not unit
    s[5] = [16384, 0, 0, 0]  # all identity: valid
    s[6] = -s[6]  # the other half of the double cover: valid
    return s


def _model_dir(tmp_path, model, n=40):
    im = golden.integer_model(model)
    out = tmp_path / f"model_{model.kind}"
    codegen.generate(model, out)
    codegen.write_vectors(im, _vectors(im, n), out)
    return im, out


@pytest.fixture(scope="module")
def models():
    return {
        "mlp": synthetic.random_pose_model("mlp", hidden=(40, 20), seed=5),
        "nns": synthetic.random_pose_model("nns", n_prototypes=200, k=9, seed=6),
        "nns_k1": synthetic.random_pose_model(
            "nns", config="A", n_prototypes=30, k=1, seed=7, pelvis_inclination=False
        ),
    }


def _check_golden(out: str, rc: int, n: int) -> None:
    assert rc == 0, out
    assert f"golden: vectors={n} mismatches=0" in out, out


@needs_gcc
@pytest.mark.parametrize("kind", ["mlp", "nns", "nns_k1"])
@pytest.mark.parametrize("options", [{}, {"SANITIZE": 1}, {"SIMD_EMU": 1, "SANITIZE": 1}])
def test_host_firmware_is_bit_exact(tmp_path, models, kind, options):
    _, mdir = _model_dir(tmp_path, models[kind])
    binary = build.make("host", "golden", tmp_path / "build", mdir, options)
    rc, out = build.run("host", binary)
    _check_golden(out, rc, 40)


@pytest.mark.skipif(shutil.which("clang") is None or shutil.which("make") is None, reason="no clang")
def test_host_firmware_with_clang(tmp_path, models):
    _, mdir = _model_dir(tmp_path, models["mlp"])
    binary = build.make("host", "golden", tmp_path / "build", mdir, {"HOST_CC": "clang", "SANITIZE": 1})
    rc, out = build.run("host", binary)
    _check_golden(out, rc, 40)


@needs_gcc
@pytest.mark.parametrize("options", [{}, {"SIMD_EMU": 1, "SANITIZE": 1}])
def test_kernel_unit_tests_host(tmp_path, options):
    binary = build.make("host", "tests", tmp_path / "build", None, options)
    rc, out = build.run("host", binary)
    assert rc == 0 and f"kernels: {_kernel_test_count()} passed, 0 failed" in out, out


@needs_arm
@pytest.mark.parametrize("options", [{}, {"NO_ASM": 1}, {"PORTABLE": 1}])
def test_kernel_unit_tests_cortex_m4(tmp_path, options):
    elf = build.make("mps2-an386", "tests", tmp_path / "build", None, options)
    assert (tmp_path / "build" / "tests.bin").exists() and (tmp_path / "build" / "tests.hex").exists()
    rc, out = build.run("mps2-an386", elf)
    assert rc == 0 and f"kernels: {_kernel_test_count()} passed, 0 failed" in out, out
    assert ("simd kernel: on" in out) == ("PORTABLE" not in options)


@needs_arm
@pytest.mark.parametrize("kind", ["mlp", "nns", "nns_k1"])
def test_cortex_m4_firmware_is_bit_exact(tmp_path, models, kind):
    _, mdir = _model_dir(tmp_path, models[kind])
    elf = build.make("mps2-an386", "golden", tmp_path / "build", mdir)
    rc, out = build.run("mps2-an386", elf)
    _check_golden(out, rc, 40)
    assert "simd=1" in out


OTHER_BOARDS = [b for b in build.boards() if b not in ("host", "mps2-an386")]
SIMD_CORES = {"cortex-m4", "cortex-m7", "cortex-m33"}  # the DSP extension (SXTB16/SMLAD)


def test_every_board_is_described():
    """Each port folder's board.mk reads back through make, with the fields the tools need."""
    assert {"host", "mps2-an386", "mps2-an385", "mps2-an500", "mps2-an505", "stm32f405", "nrf51822"} <= set(
        build.boards()
    )
    for name in build.boards():
        b = build.board_info(name)
        assert b.name == name and b.kind in ("host", "cross") and b.cycle_unit in ("us", "cpu")
        if b.kind == "cross":
            assert b.flash_size > 0 and b.ram_size > 0 and b.cpu_hz > 0 and b.core.startswith("cortex-m")
            assert "uart" in b.links and b.qemu_machine
    with pytest.raises(SparseposeError, match="unknown board 'nope'.*stm32f405"):
        build.board_info("nope")


@pytest.mark.slow
@needs_arm
@pytest.mark.parametrize("board", OTHER_BOARDS)
def test_board_kernels_and_bit_exact(tmp_path, models, board):
    """Every other emulated board: the kernels' unit tests and the golden vectors of an MLP and an NNS."""
    info = build.board_info(board)
    elf = build.make(board, "tests", tmp_path / "tests", None)
    rc, out = build.run(board, elf)
    assert rc == 0 and f"kernels: {_kernel_test_count()} passed, 0 failed" in out, out
    assert ("simd kernel: on" in out) == (info.core in SIMD_CORES), out
    for kind in ("mlp", "nns"):
        _, mdir = _model_dir(tmp_path, models[kind])
        elf = build.make(board, "golden", tmp_path / f"golden_{kind}", mdir)
        rc, out = build.run(board, elf)
        _check_golden(out, rc, 40)


@needs_arm
def test_cortex_m4_exit_code_reports_mismatches(tmp_path, models):
    """Vectors whose expectations were tampered with must fail (the check can fail)."""
    _, mdir = _model_dir(tmp_path, models["mlp"])
    path = mdir / "sp_golden_vectors.h"
    text = path.read_text()
    start = text.index("sp_gv_poses[SP_GV_COUNT * 23 * 4] = {")
    first = text.index("16384", start)  # pelvis identity of vector 0
    path.write_text(text[:first] + "16383" + text[first + 5 :])
    elf = build.make("mps2-an386", "golden", tmp_path / "build", mdir)
    rc, out = build.run("mps2-an386", elf)
    assert rc == 1 and "mismatches=1" in out and "vector=0" in out, out


def test_bad_inputs_are_expected_to_be_rejected(models):
    im = golden.integer_model(models["mlp"])
    codes = golden.validate(_vectors(im))
    assert list(codes[1:7]) == [
        golden.SP_ERR_INPUT_NAN_LIKE,
        golden.SP_ERR_INPUT_NAN_LIKE,
        golden.SP_ERR_INPUT_RANGE,
        golden.SP_ERR_INPUT_NOT_UNIT,
        0,
        0,
    ]


@needs_arm
def test_budget_json(tmp_path, models, capsys):
    path = save_model(models["mlp"], tmp_path / "m.spz")
    assert main(["budget", str(path), "--target", "cortex-m4-64mhz", "--json"]) == 0
    rep = json.loads(capsys.readouterr().out)
    im = golden.integer_model(models["mlp"])
    for entry in [rep["total"], rep["learners"]["upper"], rep["learners"]["lower"]]:
        assert set(entry) == {
            "flash_bytes",
            "ram_bytes",
            "macs",
            "instructions_per_inference",
            "instructions_per_mac",
            "latency_ms",
            "fits",
        }
        assert entry["fits"] is True and entry["instructions_per_inference"] > entry["macs"] > 0
    assert rep["total"]["macs"] == im.macs
    assert 39.0 < rep["instructions_per_tick"] < 41.0  # 25 MHz SysTick, 1 ns per instruction
    assert rep["flash_model_data_bytes"] > sum(layer.weight.size for h in im.halves for layer in h.layers)
    assert "instructions, not cycles" in rep["note"]
    # text output and a user target file
    (tmp_path / "t.json").write_text(
        json.dumps({"name": "tiny", "clock_hz": 1000, "flash_bytes": 1024, "ram_bytes": 512, "simd": False})
    )
    assert main(["budget", str(path), "--target", "tiny", "--targets-file", str(tmp_path / "t.json")]) == 0
    text = capsys.readouterr().out
    assert "portable C" in text and "NO" in text and "qemu counts instructions, not cycles" in text


def test_budget_target_errors(tmp_path):
    with pytest.raises(SparseposeError, match="unknown target 'nope'.*cortex-m4-64mhz"):
        budget.get_target("nope")
    (tmp_path / "bad.json").write_text('{"name": "x"}')
    with pytest.raises(SparseposeError, match="needs name, clock_hz"):
        budget.load_targets(tmp_path / "bad.json")
    assert {"cortex-m4-64mhz", "stm32l4", "cortex-m0plus-48mhz"} <= set(budget.load_targets())
    (tmp_path / "bad_board.json").write_text(
        json.dumps({"name": "x", "clock_hz": 1, "flash_bytes": 1, "ram_bytes": 1, "measure_board": "nope"})
    )
    with pytest.raises(SparseposeError, match="unknown board 'nope'"):
        budget.load_targets(tmp_path / "bad_board.json")


REAL_PARTS = ("nrf52840", "stm32f405", "stm32l476", "stm32g474", "nrf51822", "samd21", "rp2040")


def test_budget_targets_name_their_measuring_core():
    targets = budget.load_targets()
    assert set(REAL_PARTS) <= set(targets)
    for t in targets.values():
        board = build.board_info(t.measure_board)
        assert board.emulated and board.core.startswith("cortex-m")
        # ARMv6-M parts measure on the ARMv6-M board, the others on a board of their own core
        armv6m = t.core in ("cortex-m0", "cortex-m0plus")
        assert (board.core == "cortex-m0") == armv6m, t.name
        if not armv6m:
            assert board.core == t.core, t.name
    assert {build.board_info(t.measure_board).core for t in targets.values()} == {
        "cortex-m0",
        "cortex-m3",
        "cortex-m4",
        "cortex-m7",
        "cortex-m33",
    }


@pytest.mark.slow
@needs_arm
def test_budget_measures_each_core(tmp_path, models, capsys):
    """The same model measured on the M0 (nrf51822) and M4 (stm32f405) builds: each report names its
    machine and core, and ARMv6-M (no DSP, no 32x32->64 multiply) needs more instructions."""
    path = save_model(models["mlp"], tmp_path / "m.spz")
    reps = {}
    for name in ("nrf51822", "stm32f405"):
        assert main(["budget", str(path), "--target", name, "--json"]) == 0
        reps[name] = json.loads(capsys.readouterr().out)
    m0, m4 = reps["nrf51822"], reps["stm32f405"]
    assert m0["measured_core"] == "cortex-m0" and "-M microbit" in m0["measured_on"]
    assert m4["measured_core"] == "cortex-m4" and "-M netduinoplus2" in m4["measured_on"]
    assert m0["kernel"].startswith("ARMv6-M assembly") and m4["kernel"].startswith("simd")
    assert m0["total"]["instructions_per_inference"] > m4["total"]["instructions_per_inference"] > 0
    assert m0["total"]["macs"] == m4["total"]["macs"]
