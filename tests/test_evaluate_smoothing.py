"""The causal output smoother: at most one frame of latency (two with the second stage), less jitter."""

from __future__ import annotations

import numpy as np
import pytest

from sparsepose.core import quaternion as qt
from sparsepose.core.errors import SparseposeError
from sparsepose.trainer.evaluate import metrics
from sparsepose.trainer.evaluate.smoothing import OneEuroQuaternion, smooth_sequence

Z = np.array([0.0, 0.0, 1.0])


def about_z(deg: np.ndarray) -> np.ndarray:
    deg = np.asarray(deg, dtype=float)
    return qt.from_axis_angle(np.broadcast_to(Z, deg.shape + (3,)), np.deg2rad(deg))


@pytest.mark.parametrize("rate", [24.0, 60.0, 240.0])
def test_step_response_reaches_half_within_one_frame(rate: float) -> None:
    step_at = 10
    angles = np.where(np.arange(30) >= step_at, 60.0, 0.0)
    q = about_z(angles)[:, None, :]
    out = smooth_sequence(q, rate)
    reached = np.rad2deg(qt.angle(out[:, 0])) / 60.0
    assert np.all(reached[:step_at] < 1e-9)  # causal: nothing moves before the step
    first_half = int(np.argmax(reached >= 0.5))
    assert first_half - step_at <= 1
    assert reached[-1] > 0.99  # and it settles


@pytest.mark.parametrize("stages", [1, 2])
@pytest.mark.parametrize("speed_deg", [1.0, 5.0, 20.0])
def test_constant_speed_lag_is_at_most_one_frame_per_stage(speed_deg: float, stages: int) -> None:
    angles = speed_deg * np.arange(60)
    q = about_z(angles % 360.0)[:, None, :]
    out = smooth_sequence(q, 24.0, stages=stages)
    lag_deg = metrics.quaternion_angle_deg(out[20:, 0], q[20:, 0])
    assert lag_deg.max() <= stages * speed_deg + 1e-6
    if stages == 2 and speed_deg <= 5:  # slow: both filters sit at their floor, one frame of lag each
        assert lag_deg.max() > 1.5 * speed_deg


def test_smoother_reduces_jitter_of_noisy_estimates() -> None:
    rng = np.random.default_rng(0)
    rate = 30.0
    t = np.arange(300) / rate
    clean = qt.from_rotvec(
        np.stack([0.4 * np.sin(2 * np.pi * 0.5 * t), 0.2 * np.cos(2 * np.pi * 0.3 * t), np.zeros_like(t)], axis=-1)
    )[:, None, :]
    noisy = qt.normalize(qt.multiply(clean, qt.from_rotvec(rng.normal(scale=0.03, size=clean.shape[:-1] + (3,)))))
    out = smooth_sequence(noisy, rate)
    arm = np.array([0.0, 0.0, -0.3])

    def jerk(q: np.ndarray) -> float:
        return float(metrics.third_difference(qt.rotate(q, arm), rate).mean())

    assert jerk(out) < 0.5 * jerk(noisy)
    err_raw = metrics.quaternion_angle_deg(noisy, clean).mean()
    err_smooth = metrics.quaternion_angle_deg(out, clean).mean()
    assert err_smooth < err_raw
    twice = smooth_sequence(noisy, rate, stages=2)  # the second stage: less jitter again
    assert jerk(twice) < 0.6 * jerk(out)
    with pytest.raises(SparseposeError, match="stages must be 1..2"):
        smooth_sequence(noisy, rate, stages=0)


def test_columns_restart_and_passthrough() -> None:
    q = about_z(np.array([[0.0, 0.0], [40.0, 40.0], [0.0, 0.0], [40.0, 40.0]]))
    out = smooth_sequence(q, 30.0, segments=[(0, 2), (2, 4)], columns=[0])
    assert np.allclose(out[:, 1], q[:, 1])  # column 1 passes through
    assert np.allclose(out[2, 0], q[2, 0])  # a new trial starts from its own first frame
    assert not np.allclose(out[1, 0], q[1, 0])


def test_latency_guarantee_cannot_be_configured_away() -> None:
    with pytest.raises(SparseposeError, match="one frame of latency"):
        OneEuroQuaternion(30.0, alpha_min=0.3)
