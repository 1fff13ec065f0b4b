"""The golden per-stream history against the float motion features of the temporal learners."""

from __future__ import annotations

import numpy as np
import pytest

from sparsepose.codegen import golden_history as gh
from sparsepose.core import quaternion as qt
from sparsepose.core.body import sensor_configuration
from sparsepose.core.features import HalfLayout, motion_quaternions
from sparsepose.core.quantisation import Q_ONE, quantize_q14
from sparsepose.trainer.models.temporal import INPUT_MAX, MotionSpec, motion_inputs, past_index


def _stream(n: int, seed: int) -> np.ndarray:
    """A smooth random stream of 3 sensors (N, 3, 4): a random walk of small rotations."""
    rng = np.random.default_rng(seed)
    q = qt.from_rotvec(rng.normal(scale=1.0, size=(1, 3, 3)))
    steps = qt.from_rotvec(rng.normal(scale=0.15, size=(n, 3, 3)))
    out = [q[0]]
    for s in steps[1:]:
        out.append(qt.normalize(qt.multiply(out[-1], s)))
    return np.stack(out)


def test_history_returns_the_frame_delta_back_or_the_first_frame() -> None:
    h = gh.History(3, 1)
    frames = [np.full((1, 4), i) for i in range(6)]
    np.testing.assert_array_equal(h.past(2, frames[0]), frames[0])  # empty: the frame itself
    for t, f in enumerate(frames):
        for d in (1, 2, 3):
            expect = frames[max(t - d, 0)]
            np.testing.assert_array_equal(h.past(d, f), expect, err_msg=f"t={t} d={d}")
        h.push(f)
    h.reset()
    np.testing.assert_array_equal(h.past(3, frames[5]), frames[5])
    with pytest.raises(ValueError):
        h.past(4, frames[0])


def test_stream_motion_is_the_float_feature_on_the_integer_grid() -> None:
    world = _stream(120, 1)
    q14 = quantize_q14(world).astype(np.int64)
    deltas = MotionSpec((1 / 30, 0.1)).frames(30.0)
    got = gh.stream_motion(q14, deltas)
    layout = HalfLayout.of(sensor_configuration("D"), "lower", False)  # 3 inputs: pelvis and two legs
    t = np.arange(len(world))
    for j, d in enumerate(deltas):
        want = motion_quaternions(layout, world, world[past_index(t, np.zeros_like(t), d)])
        assert np.abs(got[:, j] / Q_ONE - want).max() < 3 / Q_ONE  # input rounding and the product's
    # the first frame of a stream has no past: q* ⊗ q, the identity up to the norm of the Q14 input
    np.testing.assert_array_equal(got[0][..., 1:], 0)
    assert np.abs(got[0][..., 0] - Q_ONE).max() <= 1


def test_motion_inputs_match_the_learners_gain_and_saturation() -> None:
    world = _stream(60, 2)
    spec = MotionSpec((0.1,))
    (d,) = spec.frames(30.0)
    (gain,) = spec.gains()
    shift = int(np.log2(gain))
    m = gh.stream_motion(quantize_q14(world).astype(np.int64), (d,))[:, 0]
    got = gh.motion_inputs_q14(m, shift) / Q_ONE
    layout = HalfLayout.of(sensor_configuration("D"), "lower", False)
    t = np.arange(len(world))
    want = motion_inputs(layout, world, [world[past_index(t, np.zeros_like(t), d)]], spec).reshape(got.shape)
    assert np.abs(got - want).max() < 3 * gain / Q_ONE
    big = gh.motion_inputs_q14(np.array([[Q_ONE, 9000, -9000, 10]]), 4)
    np.testing.assert_array_equal(big, [[32767, -32768, 160]])
    assert 32767 / Q_ONE == pytest.approx(INPUT_MAX)
