"""The combination rule of ``mlp+nns``: firmware/src/sp_combine.c == codegen/golden_combine.py bit for
bit (random, hemisphere flips, α = 0 / 1, near-opposite and extreme inputs), and the integer rule
against the float one (sparsepose.core.combine) and the research tool's (trainer/models/ensemble.py).

The C driver is built with -Wall -Wextra -Werror -pedantic, under ASan/UBSan where the compiler has them.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from sparsepose.codegen import golden
from sparsepose.codegen.golden_combine import combine_q14
from sparsepose.core import combine
from sparsepose.core.errors import SparseposeError
from sparsepose.core.quantisation import Q_ONE, quantize_q14

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "firmware" / "src"

DRIVER = r"""
#include <stdio.h>
#include "sp_combine.h"
/* stdin: lines "alpha qm0..qm3 qn0..qn3"; stdout: the combined quaternion per line */
int main(void)
{
    int a, v[8];
    while (scanf("%d %d %d %d %d %d %d %d %d", &a, &v[0], &v[1], &v[2], &v[3], &v[4], &v[5], &v[6], &v[7]) == 9) {
        int16_t qm[4], qn[4], out[4];
        for (int c = 0; c < 4; c++) {
            qm[c] = (int16_t)v[c];
            qn[c] = (int16_t)v[4 + c];
        }
        sp_combine(qm, qn, (uint16_t)a, out);
        printf("%d %d %d %d\n", out[0], out[1], out[2], out[3]);
    }
    return 0;
}
"""


@pytest.fixture(scope="module")
def driver(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import link_fixtures as lf

    return lf.c_driver(tmp_path_factory.mktemp("combine"), DRIVER, ("sp_combine.c", "sp_fixed.c"))


def run_c(driver: Path, alpha: np.ndarray, qm: np.ndarray, qn: np.ndarray) -> np.ndarray:
    rows = np.concatenate([np.asarray(alpha).reshape(-1, 1), qm, qn], axis=1).astype(np.int64)
    text = "\n".join(" ".join(str(int(v)) for v in r) for r in rows) + "\n"
    res = subprocess.run([str(driver)], input=text, capture_output=True, text=True, check=True)
    return np.array([[int(t) for t in line.split()] for line in res.stdout.splitlines()], dtype=np.int64)


def golden_rows(alpha: np.ndarray, qm: np.ndarray, qn: np.ndarray) -> np.ndarray:
    return np.stack([combine_q14(qm[i], qn[i], int(alpha[i])) for i in range(len(alpha))])


def _cases(rng: np.random.Generator) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    n = 400
    qm = quantize_q14(rng.normal(size=(n, 4)) / 2.0).clip(-32768, 32767)
    # NNS outputs near the MLP's, half of them in the other hemisphere (the flip)
    flip = np.where(rng.random((n, 1)) < 0.5, -1, 1)
    qn = quantize_q14((qm / Q_ONE + rng.normal(scale=0.1, size=(n, 4))) * flip).clip(-32768, 32767)
    alpha = rng.integers(0, Q_ONE + 1, size=n)
    alpha[:40] = 0
    alpha[40:80] = Q_ONE
    alpha[80:120] = Q_ONE // 2
    extreme = [
        # the largest norms sp_normalize takes: Σ y² = 2^32 for four components of -32768 (it
        # wrapped to 0 in a 32-bit sum, and the C gave the identity)
        ([32767, 32767, 32767, 32767], [-32768, -32768, -32768, 32767]),
        ([-32768, -32768, -32768, -32768], [-32768, -32768, -32768, -32768]),
        ([-32768, -32768, -32768, -32768], [16384, 0, 0, 0]),
        ([-32768, 0, 0, 0], [32767, 0, 0, 0]),
        ([0, 0, 0, 0], [0, 0, 0, 0]),  # zero outputs: identity members
        ([0, 0, 0, 0], [0, 16384, 0, 0]),
        ([16384, 0, 0, 0], [-16384, 1, 0, 0]),  # near-opposite: the flip makes them near-equal
        ([16384, 0, 0, 0], [1, 16384, 0, 0]),  # orthogonal: dot 0, no flip
        ([11585, 11585, 0, 0], [-11585, 11586, 0, 0]),  # dot just above / about 0
        ([1, 0, 0, 0], [0, 0, 0, -1]),  # tiny norms
        ([-32768, 32767, -32768, 32767], [32767, -32768, 32767, -32768]),
    ]
    em = np.array([e[0] for e in extreme for _ in (0, 1, 2, 3)])
    en = np.array([e[1] for e in extreme for _ in (0, 1, 2, 3)])
    ea = np.array([0, 1, Q_ONE // 2, Q_ONE] * len(extreme))
    return np.concatenate([alpha, ea]), np.concatenate([qm, em]), np.concatenate([qn, en])


def test_c_matches_golden_bit_exact(driver: Path) -> None:
    alpha, qm, qn = _cases(np.random.default_rng(3))
    np.testing.assert_array_equal(run_c(driver, alpha, qm, qn), golden_rows(alpha, qm, qn))


def test_alpha_ends_are_exactly_the_members() -> None:
    rng = np.random.default_rng(4)
    qm, qn = quantize_q14(rng.normal(size=(50, 4)) / 2), quantize_q14(rng.normal(size=(50, 4)) / 2)
    np.testing.assert_array_equal(combine_q14(qm, qn, Q_ONE), golden.normalize(qm))
    np.testing.assert_array_equal(combine_q14(qm, qn, 0), golden.normalize(qn))


def test_flip_and_output_unit() -> None:
    rng = np.random.default_rng(5)
    qm = quantize_q14(rng.normal(size=(200, 4)) / 4)
    same = combine_q14(qm, qm, Q_ONE // 2)
    np.testing.assert_array_equal(same, combine_q14(qm, -qm, Q_ONE // 2))  # −q is the same rotation
    assert golden.angle_deg(same, golden.normalize(qm)).max() < 0.05  # re-normalised: a few Q14 steps
    out = combine_q14(qm, quantize_q14(rng.normal(size=(200, 4)) / 2), 5000)
    n2 = np.sum(out.astype(np.int64) ** 2, axis=-1)
    assert np.all(np.abs(n2 - (1 << 28)) < 2 * 4 * (1 << 14))


def test_integer_rule_matches_float_rules() -> None:
    from sparsepose.trainer.models.ensemble import combine as research_combine

    rng = np.random.default_rng(6)
    qm = rng.normal(size=(300, 4))
    qn = qm + rng.normal(scale=0.3, size=(300, 4))
    qn[::2] *= -1
    qm, qn = qm / np.linalg.norm(qm, axis=-1, keepdims=True), qn / np.linalg.norm(qn, axis=-1, keepdims=True)
    for alpha in (0.0, 0.3, 0.5, 0.9, 1.0):
        f = combine.combine_pair(qm, qn, alpha)
        r = research_combine([qm, qn], [alpha, 1.0 - alpha])
        np.testing.assert_allclose(np.abs(np.sum(f * r, axis=-1)), 1.0, atol=1e-12)
        i = combine_q14(quantize_q14(qm), quantize_q14(qn), combine.alpha_q14(alpha)) / Q_ONE
        assert golden.angle_deg(i, f).max() < 0.05  # a few Q14 steps


def test_alpha_checks() -> None:
    assert combine.alpha_q14(0.5) == Q_ONE // 2 and combine.alpha_q14(1.0) == Q_ONE
    for bad in (-0.1, 1.5, float("nan"), float("inf")):
        with pytest.raises(SparseposeError, match="must be in"):
            combine.alpha_q14(bad)
    with pytest.raises(SparseposeError, match="outside"):
        combine_q14(np.zeros(4), np.zeros(4), Q_ONE + 1)
