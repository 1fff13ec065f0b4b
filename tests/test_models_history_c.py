"""firmware/src/sp_history.c against the golden history (codegen/golden_history.py), bit for bit.

A small driver streams int16 frames through the C history (reset, then per frame: motion for each
Δ, MLP motion inputs, push) and writes what it computed; built with -Wall -Wextra -Werror, under
ASan/UBSan where the compiler has them.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np

from sparsepose.codegen import golden_history as gh
from sparsepose.core import quaternion as qt
from sparsepose.core.quantisation import quantize_q14

ROOT = Path(__file__).resolve().parents[1]
SRC = ROOT / "firmware" / "src"

DRIVER = r"""
#include <stdio.h>
#include "sp_history.h"
/* stdin: n_frames n_sensors n_deltas gain_shift, the deltas, then frames as int16 text;
 * stdout: per frame, per delta, per sensor: m (4) and the motion inputs (3). A line "reset" in
 * the frame stream (frame index -1) resets the history. */
int main(void)
{
    sp_history h;
    int n, s, nd, shift, d[4], i, j, k, c, v;
    int16_t now[SP_HISTORY_MAX_SENSORS][4], m[SP_HISTORY_MAX_SENSORS][4], x[3];
    if (scanf("%d %d %d %d", &n, &s, &nd, &shift) != 4 || nd < 1 || nd > 4) return 2;
    for (j = 0; j < nd; j++)
        if (scanf("%d", &d[j]) != 1) return 2;
    if (sp_history_init(&h, (unsigned)d[nd - 1], (unsigned)s) != 0) return 3;
    for (i = 0; i < n; i++) {
        if (scanf("%d", &v) != 1) return 2;
        if (v < 0) sp_history_reset(&h);
        for (k = 0; k < s; k++)
            for (c = 0; c < 4; c++) {
                if (scanf("%d", &v) != 1) return 2;
                now[k][c] = (int16_t)v;
            }
        for (j = 0; j < nd; j++) {
            sp_history_motion(&h, (unsigned)d[j], (const int16_t(*)[4])now, m);
            for (k = 0; k < s; k++) {
                sp_motion_inputs(m[k], (unsigned)shift, x);
                printf("%d %d %d %d %d %d %d\n", m[k][0], m[k][1], m[k][2], m[k][3], x[0], x[1], x[2]);
            }
        }
        sp_history_push(&h, (const int16_t(*)[4])now);
    }
    return 0;
}
"""


def _build(tmp: Path) -> Path:
    import link_fixtures as lf

    return lf.c_driver(tmp, DRIVER, ("sp_history.c", "sp_fixed.c"))


def _frames(n: int, sensors: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    q = [qt.from_rotvec(rng.normal(scale=1.0, size=(sensors, 3)))]
    for step in qt.from_rotvec(rng.normal(scale=0.3, size=(n - 1, sensors, 3))):
        q.append(qt.normalize(qt.multiply(q[-1], step)))
    return quantize_q14(np.stack(q)).astype(np.int64)


def test_c_history_is_bit_exact_with_the_golden_history(tmp_path) -> None:
    driver = _build(tmp_path)
    n, sensors, deltas, shift = 90, 3, (1, 3, 6), 4
    frames = _frames(n, sensors, 3)
    frames[40] = [32767, -32768, 0, 0]  # saturating products
    resets = {0, 55}  # a new stream mid-way
    lines = [f"{n} {sensors} {len(deltas)} {shift}", " ".join(map(str, deltas))]
    lines += [f"{-1 if t in resets else t} " + " ".join(map(str, f.ravel())) for t, f in enumerate(frames)]
    run = subprocess.run([str(driver)], input="\n".join(lines) + "\n", capture_output=True, text=True, check=True)
    got = np.array([[int(v) for v in line.split()] for line in run.stdout.splitlines()])
    want_m = np.concatenate([gh.stream_motion(frames[:55], deltas), gh.stream_motion(frames[55:], deltas)])
    want = np.concatenate([want_m, gh.motion_inputs_q14(want_m, shift)], axis=-1).reshape(-1, 7)
    np.testing.assert_array_equal(got, want)
    assert (np.abs(want[:, 4:]) == 32767).any() or (want[:, 4:] == -32768).any()  # saturation was exercised


def test_c_history_refuses_a_depth_it_cannot_hold(tmp_path) -> None:
    driver = _build(tmp_path)
    run = subprocess.run([str(driver)], input="1 1 1 0\n99\n0 16384 0 0 0\n", capture_output=True, text=True)
    assert run.returncode == 3
