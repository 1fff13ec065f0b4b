"""The stream output smoother: firmware/src/sp_smooth.c == codegen/golden_smooth.py bit for bit (slow
and fast motion, hemisphere flips, rates 1..1000 Hz, a restart), and the integer filter against the
float one (trainer/evaluate/smoothing.py) whose defaults are the device's constants.

The C driver is built with -Wall -Wextra -Werror -pedantic, under ASan/UBSan where the compiler has them.
"""

from __future__ import annotations

import subprocess
from pathlib import Path

import numpy as np
import pytest

from sparsepose.codegen import golden
from sparsepose.codegen.golden_smooth import StreamSmoother, cutoff_alpha_q14, smooth_stream
from sparsepose.core import quantisation as q
from sparsepose.core import quaternion as qt
from sparsepose.core.body import NUM_SEGMENTS
from sparsepose.core.errors import SparseposeError

DRIVER = r"""
#include <stdio.h>
#include "sp_smooth.h"
/* stdin: "rate mask frames stages" then per frame 23 x 4 ints, a frame of all 0 restarts (reset, not
 * answered); stdout: each answered frame's 92 ints on one line */
int main(void)
{
    unsigned rate, mask, n, stages;
    static sp_smooth s;
    static int16_t pose[SP_NUM_SEGMENTS][4];
    if (scanf("%u %u %u %u", &rate, &mask, &n, &stages) != 4) return 1;
    sp_smooth_init(&s, (uint16_t)rate, mask, (uint8_t)stages);
    for (unsigned f = 0; f < n; f++) {
        int any = 0;
        for (int i = 0; i < SP_NUM_SEGMENTS; i++) {
            for (int c = 0; c < 4; c++) {
                int v;
                if (scanf("%d", &v) != 1) return 1;
                pose[i][c] = (int16_t)v;
                any |= v;
            }
        }
        if (!any) {
            sp_smooth_reset(&s);
            continue;
        }
        sp_smooth_step(&s, pose);
        for (int i = 0; i < SP_NUM_SEGMENTS; i++) {
            printf("%d %d %d %d ", pose[i][0], pose[i][1], pose[i][2], pose[i][3]);
        }
        printf("\n");
    }
    return 0;
}
"""


@pytest.fixture(scope="module")
def driver(tmp_path_factory: pytest.TempPathFactory) -> Path:
    import link_fixtures as lf

    return lf.c_driver(tmp_path_factory.mktemp("smooth"), DRIVER, ("sp_smooth.c", "sp_combine.c", "sp_fixed.c"))


def run_c(driver: Path, rate: int, segments: tuple[int, ...], frames: np.ndarray, stages: int = 1) -> np.ndarray:
    mask = sum(1 << s for s in segments)
    text = f"{rate} {mask} {len(frames)} {stages}\n" + "\n".join(
        " ".join(str(int(v)) for v in f.ravel()) for f in frames
    )
    res = subprocess.run([str(driver)], input=text + "\n", capture_output=True, text=True, check=True)
    return np.array([[int(t) for t in line.split()] for line in res.stdout.splitlines()]).reshape(-1, NUM_SEGMENTS, 4)


def walk(rng: np.random.Generator, frames: int, step_rad: np.ndarray) -> np.ndarray:
    """Unit Q14 canonical poses: every segment turning by ``step_rad`` (per frame) about a random axis."""
    axes = rng.normal(size=(frames, NUM_SEGMENTS, 3))
    axes /= np.linalg.norm(axes, axis=-1, keepdims=True)
    half = (step_rad.reshape(-1, 1, 1) / 2) * np.ones((frames, NUM_SEGMENTS, 1))
    steps = np.concatenate([np.cos(half), np.sin(half) * axes], axis=-1)
    pose = qt.normalize(rng.normal(size=(NUM_SEGMENTS, 4)))
    out = []
    for t in range(frames):
        pose = qt.normalize(qt.multiply(steps[t], pose))
        out.append(pose)
    return golden.canonical(q.quantize_q14(np.asarray(out)))


def golden_answers(rate: int, segments: tuple[int, ...], frames: np.ndarray, stages: int = 1) -> np.ndarray:
    f = StreamSmoother(rate, segments, stages)
    out = []
    for p in frames:
        if not p.any():
            f.reset()
            continue
        out.append(f.step(p))
    return np.asarray(out)


@pytest.mark.parametrize("stages", [1, 2])
@pytest.mark.parametrize("rate", [1, 30, 60, 240, 1000])
def test_c_matches_golden_bit_exact(driver: Path, rate: int, stages: int) -> None:
    rng = np.random.default_rng(rate)
    # rest, slow, fast (up to 2 rad per frame: far beyond any body segment), then a restart
    speed = np.concatenate([np.zeros(10), rng.uniform(0, 0.05, 40), rng.uniform(0.3, 2.0, 20), rng.uniform(0, 0.2, 30)])
    frames = walk(rng, len(speed), speed)
    frames[::7, 5] = -frames[::7, 5]  # −q is the same rotation: the filter must take the near hemisphere
    frames = np.concatenate([frames[:60], np.zeros((1, NUM_SEGMENTS, 4), dtype=np.int64), frames[60:]])
    segments = tuple(sorted(set(rng.choice(NUM_SEGMENTS, 14, replace=False).tolist()) - {0}))
    want = golden_answers(rate, segments, frames, stages)
    np.testing.assert_array_equal(run_c(driver, rate, segments, frames, stages), want)
    if stages == 2:  # the second filter smooths the first one's answers: not the one-stage answers
        assert np.any(want != golden_answers(rate, segments, frames, 1))


def test_second_stage_is_the_filter_applied_to_the_first_ones_answers() -> None:
    frames = walk(np.random.default_rng(3), 50, np.full(50, 0.08))
    segs = (2, 7, 11)
    once = smooth_stream(frames, 30, segs)
    np.testing.assert_array_equal(smooth_stream(frames, 30, segs, 2), smooth_stream(once, 30, segs))
    with pytest.raises(SparseposeError, match="stages must be 1..2"):
        StreamSmoother(30, segs, 3)


def test_first_frame_and_other_rows_pass_through() -> None:
    rng = np.random.default_rng(1)
    frames = walk(rng, 20, np.full(20, 0.1))
    out = smooth_stream(frames, 30, (3, 4))
    np.testing.assert_array_equal(out[0], frames[0])
    keep = [s for s in range(NUM_SEGMENTS) if s not in (3, 4)]
    np.testing.assert_array_equal(out[:, keep], frames[:, keep])
    assert np.any(out[1:, 3] != frames[1:, 3])


def test_alpha_rises_with_speed_and_is_bounded() -> None:
    a = cutoff_alpha_q14(np.array([1000, 5000, 20000, 10**7]), 30)
    assert list(a) == sorted(a) and a[-1] <= q.Q_ONE
    assert abs(int(cutoff_alpha_q14(1000, 30)) / q.Q_ONE - 1 / (1 + 30 / (2 * np.pi))) < 1e-4
    # a constant pose stays put: the answers settle on its normalised value (a few LSB) and stay there
    still = np.repeat(walk(np.random.default_rng(2), 1, np.zeros(1)), 10, axis=0)
    out = smooth_stream(still, 60, tuple(range(1, NUM_SEGMENTS)))
    assert np.abs(out - still).max() <= 4
    np.testing.assert_array_equal(out[3:], np.repeat(out[2:3], 7, axis=0))


@pytest.mark.parametrize("stages", [1, 2])
def test_integer_filter_follows_the_float_one(stages: int) -> None:
    from sparsepose.trainer.evaluate.smoothing import smooth_sequence

    rng = np.random.default_rng(7)
    frames = walk(rng, 120, np.abs(np.sin(np.arange(120) / 9.0)) * 0.15)
    segs = tuple(range(1, NUM_SEGMENTS))
    ints = smooth_stream(frames, 60, segs, stages)[:, 1:] / q.Q_ONE
    ref = smooth_sequence(frames[:, 1:] / q.Q_ONE, 60.0, stages=stages)
    assert float(np.max(qt.angle_between(ints, ref))) < np.radians(0.5)
    raw = float(np.max(qt.angle_between(frames[:, 1:] / q.Q_ONE, ref)))
    assert raw > np.radians(2)  # the filter does something the check above would see


def test_bad_rate_is_refused() -> None:
    with pytest.raises(SparseposeError, match="1..1000"):
        StreamSmoother(0, (1,))
