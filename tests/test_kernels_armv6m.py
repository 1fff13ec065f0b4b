"""The kernel variants against the golden model on the emulated boards: the ARMv6-M assembly
(sp_mac_armv6m.S, sp_nns_armv6m.S) and the portable C beside it on the nRF51822 (Cortex-M0, qemu
``microbit``), the ACLE-intrinsics build (``NO_ASM=1``) on the Cortex-M4; small models with
accumulators up to the int32 limit, the configuration-D sizes of bench/bench_kernels.py, and the
assembly really linked in (or not) per variant. The host builds (plain, ASan/UBSan, emulated SIMD)
are tests/test_firmware.py's: the assembly itself runs only on its own cores."""

from __future__ import annotations

import subprocess
from dataclasses import replace
from pathlib import Path

import numpy as np
import pytest

from sparsepose.codegen import build, codegen, golden, synthetic
from sparsepose.core import quantisation as qz
from sparsepose.core.body import SEGMENTS

pytestmark = [
    pytest.mark.slow,
    pytest.mark.skipif(not build.have_arm_toolchain(), reason="arm-none-eabi-gcc / qemu-system-arm missing"),
]

M0 = "nrf51822"
M4 = "mps2-an386"
#: the symbols of each ARMv6-M assembly kernel
ARMV6M_SYMBOLS = {"mlp": "sp_dense_fused_armv6m", "nns": "sp_nns_dist_armv6m"}


def wide_accumulator_mlp(seed: int) -> object:
    """An MLP whose integer biases reach up to 99 % of the int32 headroom each row leaves (the
    accumulator bound of quantisation.check_accumulator), with magnitudes spread over six decades:
    the requantisation sees accumulators from near 0 to near +-2^31, in range and clamped."""
    model = synthetic.random_pose_model("mlp", hidden=(24, 16), seed=seed, weight_gain=3.0)
    rng = np.random.default_rng(seed)
    for half in model.halves.values():
        bound = qz.INT16_MAX
        for i, layer in enumerate(half.layers):
            wq, s = qz.quantize_weights(layer.weight)
            room = qz.INT32_MAX - np.abs(wq.astype(np.int64)).sum(axis=1) * bound
            frac = rng.choice([-1.0, 1.0], size=room.shape) * 10.0 ** -rng.uniform(0.005, 6.0, size=room.shape)
            bias = (frac * room) * s * 2.0**-14  # bias_grid: b / (s_w 2^-14) in accumulator units
            half.layers[i] = replace(layer, bias=bias.astype(np.float32))
            bound = qz.act_limits(layer.hidden)[1]
    return model


MODELS = {
    "mlp": lambda: synthetic.random_pose_model("mlp", hidden=(40, 20), seed=5),
    "mlp_wide": lambda: wide_accumulator_mlp(11),
    "nns": lambda: synthetic.random_pose_model("nns", n_prototypes=200, k=9, seed=6),
    "nns_k1": lambda: synthetic.random_pose_model(
        "nns", config="A", n_prototypes=30, k=1, seed=7, pelvis_inclination=False
    ),
    "nns_all": lambda: synthetic.random_pose_model("nns", n_prototypes=24, k=24, seed=8),
}


def _model_dir(tmp_path: Path, model, n: int) -> Path:
    im = golden.integer_model(model)
    out = tmp_path / "model"
    codegen.generate(model, out)
    cfg = ",".join(SEGMENTS[i] for i in im.sensor_segments)
    sensors = golden.sensors_from_world(im, synthetic.random_world(cfg, n, seed=3))
    codegen.write_vectors(im, sensors, out)
    return out


def _golden(tmp_path: Path, board: str, mdir: Path, options: dict, n: int) -> Path:
    elf = build.make(board, "golden", tmp_path / "build", mdir, options)
    rc, out = build.run(board, elf)
    assert rc == 0, out
    assert f"golden: vectors={n} mismatches=0" in out, out
    return elf


def _symbols(elf: Path) -> set[str]:
    nm = subprocess.run(["arm-none-eabi-nm", str(elf)], capture_output=True, text=True, check=True).stdout
    return {line.split()[-1] for line in nm.splitlines() if line.strip()}


def test_wide_accumulators_reach_the_int32_limit():
    """The wide model does what it claims: accumulators beyond 2^30 in magnitude, in the golden model."""
    im = golden.integer_model(MODELS["mlp_wide"]())
    biggest = max(int(np.abs(layer.bias.astype(np.int64)).max()) for h in im.halves for layer in h.layers)
    assert biggest > 2**30


@pytest.mark.parametrize("kind", sorted(MODELS))
@pytest.mark.parametrize("variant", ["assembly", "portable"])
def test_cortex_m0_variants_are_bit_exact(tmp_path, kind, variant):
    """nRF51822: the ARMv6-M assembly (default build) and the portable C (PORTABLE=1), each linked
    as claimed, reproduce the golden model bit for bit."""
    mdir = _model_dir(tmp_path, MODELS[kind](), 24)
    elf = _golden(tmp_path, M0, mdir, {"PORTABLE": 1} if variant == "portable" else {}, 24)
    symbol = ARMV6M_SYMBOLS[kind[:3]]
    assert (symbol in _symbols(elf)) == (variant == "assembly")


@pytest.mark.parametrize("kind", ["mlp", "mlp_wide", "nns"])
def test_cortex_m4_intrinsics_are_bit_exact(tmp_path, kind):
    """mps2-an386 with NO_ASM=1 (the ACLE-intrinsics kernels, no hand-written loop linked)."""
    mdir = _model_dir(tmp_path, MODELS[kind](), 24)
    elf = _golden(tmp_path, M4, mdir, {"NO_ASM": 1}, 24)
    assert not {"sp_dense_fused_armv7em", "sp_nns_dist_armv7em"} & _symbols(elf)


@pytest.mark.parametrize("kind", ["mlp", "nns"])
def test_cortex_m0_full_size_is_bit_exact(tmp_path, kind):
    """The configuration-D sizes measured by bench/bench_kernels.py (MLP 250/100; NNS 1024
    prototypes per half, k = 500) on the nRF51822 with the assembly kernels."""
    import sys

    sys.path.insert(0, str(Path(__file__).resolve().parents[1] / "bench"))
    import bench_kernels

    mdir = _model_dir(tmp_path, bench_kernels.models()[kind], 6)
    _golden(tmp_path, M0, mdir, {}, 6)
