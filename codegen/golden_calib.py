"""The golden model of the device's N-pose calibration: integers only, operation for operation as C.

The firmware (``firmware/src/sp_calib_device.c``) must reproduce these functions bit-exactly; their
float twin is ``sparsepose.core.sensors`` (``npose_mean`` + ``calibrate_mounts``). For a window of
``W`` frames of raw Q14 sensor readings ``q_t,s`` (pelvis first, the model's sensor order):

1. input checks per frame, sensors in order (:func:`window_check`): a NaN-like reading (the sentinel
   or all zero) means the sensor is missing (``SENSOR_MISSING``, detail = sensor index); out of range
   or not unit is ``BAD_INPUT`` with the ``sp_infer`` code — the same conditions as ``golden.validate``;
2. stillness (:func:`motion_q14`): per sensor ``d = q_0* ⊗ q_t`` (``golden.qmul``), the sine of half
   the rotation angle since the first frame ``m = isqrt(dx² + dy² + dz²)`` (Q14, since
   ``|vec(d)| = sin(θ/2)``); the window is still when ``max m <= max_motion_q14`` (``NOT_STILL``, detail
   = that max). The first frame as the reference makes this one pass with no stored window;
3. mean (:func:`window_mean`): ``S = Σ_t sign(q_0·q_t) q_t`` (exact, int32 for W <= 32768), then
   ``round_half_away(S · 2**14 / isqrt(Σ S²))`` (64-bit) — ``qt.mean`` in integers;
4. mount (:func:`estimate_mounts`): ``canonical(normalize(r_s* ⊗ mean_s))`` with ``r_s`` the segment's
   N-pose orientation (identity by default): ``calibrate_mounts`` in integers;
5. applied before the learner (:func:`apply_mounts`): ``q_segment = q_sensor ⊗ q_mount*``
   (``golden.qmul``), after the raw readings passed the input checks; then ``golden.infer``.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sparsepose.core.errors import SparseposeError
from sparsepose.core.quantisation import (
    INPUT_SENTINEL,
    PRODUCT_ONE,
    Q_FRAC_BITS,
    Q_ONE,
    RANGE_MAX_Q14,
    SP_ERR_INPUT_NOT_UNIT,
    SP_ERR_INPUT_RANGE,
    SP_OK,
    UNIT_TOL_Q28,
)

from . import golden

#: error codes of the CALIBRATE request (host/protocol.py ErrorCode, firmware sp_protocol.h SP_PERR_*)
NOT_STILL = 16
SENSOR_MISSING = 17
NOT_CALIBRATING = 18
STORE_FAILED = 19
BAD_INPUT = 4
#: the most frames one window may hold (the int32 sums: 32768 * 16384 * 1.01 < 2**31)
MAX_WINDOW = 32768


class CalibrationRefused(SparseposeError):
    """The window cannot calibrate the device; ``code``/``detail`` are the device's ERROR fields."""

    def __init__(self, code: int, detail: int, message: str) -> None:
        super().__init__(message)
        self.code = code
        self.detail = detail


def _frames(window: np.ndarray) -> np.ndarray:
    w = np.asarray(window, dtype=np.int64)
    if w.ndim != 3 or w.shape[-1] != 4 or not 1 <= w.shape[0] <= MAX_WINDOW:
        raise SparseposeError(f"a calibration window is (1..{MAX_WINDOW} frames, sensors, 4), got {w.shape}")
    return w


def window_check(window: np.ndarray) -> tuple[int, int] | None:
    """The first failing reading as (error code, detail), frames in order, sensors in order; None if all pass."""
    w = _frames(window)
    nan_like = np.any(w == INPUT_SENTINEL, axis=-1) | np.all(w == 0, axis=-1)
    out_of_range = np.any(np.abs(w) > RANGE_MAX_Q14, axis=-1)
    not_unit = np.abs(np.sum(w * w, axis=-1) - PRODUCT_ONE) > UNIT_TOL_Q28
    bad = nan_like | out_of_range | not_unit
    if not np.any(bad):
        return None
    t, s = (int(i) for i in np.argwhere(bad)[0])  # row-major: first frame, then first sensor
    if nan_like[t, s]:
        return SENSOR_MISSING, s
    return BAD_INPUT, SP_ERR_INPUT_RANGE if out_of_range[t, s] else SP_ERR_INPUT_NOT_UNIT


def motion_q14(window: np.ndarray) -> int:
    """Largest ``sin(θ/2)`` in Q14 of any reading's rotation since the window's first frame."""
    w = _frames(window)
    d = golden.qmul(golden.conj(w[:1]), w)  # (W, S, 4)
    s2 = np.sum(d[..., 1:] * d[..., 1:], axis=-1)
    return int(np.max(golden.isqrt(s2)))


def _isqrt_exact(n: np.ndarray) -> np.ndarray:
    """Exact floor square root of int64 values up to 2**62 (Python integers: no float rounding)."""
    import math

    return np.array([math.isqrt(int(v)) for v in np.asarray(n).ravel()], dtype=np.int64).reshape(np.shape(n))


def window_mean(window: np.ndarray) -> np.ndarray:
    """Per sensor the sign-aligned sum of the window's readings, normalised to Q14: (S, 4) int16."""
    w = _frames(window)
    dot = np.sum(w[:1] * w, axis=-1, keepdims=True)  # exact Q28
    total = np.sum(np.where(dot < 0, -w, w), axis=0)  # (S, 4), |.| < 2**31
    n2 = np.sum(total * total, axis=-1, keepdims=True)  # < 2**64 / 4
    r = _isqrt_exact(n2)
    safe = np.where(r == 0, 1, r)
    out = golden.sat16(golden.div_round_away(total << np.int64(Q_FRAC_BITS), safe))
    ident = np.zeros_like(out)
    ident[..., 0] = Q_ONE
    return np.where(r == 0, ident, out).astype(np.int16)


def estimate_mounts(mean: np.ndarray, reference: np.ndarray | None = None) -> np.ndarray:
    """``canonical(normalize(r* ⊗ mean))`` per sensor: (S, 4) int16 Q14 mounting offsets."""
    m = np.asarray(mean, dtype=np.int64)
    if reference is None:
        reference = np.zeros_like(m)
        reference[..., 0] = Q_ONE
    rel = golden.qmul(golden.conj(np.asarray(reference, dtype=np.int64)), m)
    return golden.canonical(golden.normalize(rel)).astype(np.int16)


@dataclass(frozen=True)
class Calibration:
    mounts: np.ndarray  # (S, 4) int16 Q14
    motion_q14: int  # the window's largest sin(θ/2) since its first frame
    frames: int


def golden_calibrate(window: np.ndarray, max_motion_q14: int, reference: np.ndarray | None = None) -> Calibration:
    """What the device answers to a calibration window: its mounts, or :class:`CalibrationRefused`."""
    w = _frames(window)
    bad = window_check(w)
    if bad is not None:
        code, detail = bad
        what = (
            f"sensor {detail} is missing (a NaN-like reading)"
            if code == SENSOR_MISSING
            else f"a reading was refused by the input checks (sp_infer code {detail})"
        )
        raise CalibrationRefused(code, detail, what)
    motion = motion_q14(w)
    if motion > int(max_motion_q14):
        raise CalibrationRefused(NOT_STILL, motion, f"the window moved: sin(θ/2) {motion} > {max_motion_q14} (Q14)")
    return Calibration(estimate_mounts(window_mean(w), reference), motion, int(w.shape[0]))


def apply_mounts(raw: np.ndarray, mounts: np.ndarray) -> np.ndarray:
    """``q_segment = q_sensor ⊗ q_mount*`` per frame and sensor: (N, S, 4) int16 Q14."""
    r = np.asarray(raw, dtype=np.int64)
    return golden.qmul(r, golden.conj(np.asarray(mounts, dtype=np.int64))[None]).astype(np.int16)


def raw_codes(raw: np.ndarray, mounts: np.ndarray) -> np.ndarray:
    """The device's sp_infer code per raw frame: the raw checks first, then those of the calibrated input."""
    r = np.asarray(raw, dtype=np.int64)
    code = golden.validate(r)
    after = golden.validate(apply_mounts(r, mounts).astype(np.int64))
    return np.where(code != SP_OK, code, after)


def infer_raw(im: golden.IntegerModel, mounts: np.ndarray, raw: np.ndarray) -> np.ndarray:
    """The calibrated device's pose for raw sensor readings (N, S, 4): (N, 23, 4) int16 Q14."""
    codes = raw_codes(raw, mounts)
    if np.any(codes != SP_OK):
        bad = int(np.flatnonzero(codes != SP_OK)[0])
        raise SparseposeError(f"frame {bad}: invalid raw sensor quaternion (firmware error {int(codes[bad])})")
    return golden.infer(im, apply_mounts(raw, mounts))


def motion_q14_of_deg(deg: float) -> int:
    """The stillness threshold for a largest rotation of ``deg`` degrees: round(sin(deg/2) · 2**14)."""
    if not (np.isfinite(deg) and 0.0 <= deg <= 180.0):
        raise SparseposeError(f"the stillness limit must be 0..180 degrees, not {deg}")
    return int(round(np.sin(np.deg2rad(deg) / 2.0) * Q_ONE))


def deg_of_motion_q14(m: int) -> float:
    """Degrees of rotation for a ``sin(θ/2)`` in Q14 (reports only)."""
    return float(np.rad2deg(2.0 * np.arcsin(min(max(m, 0), Q_ONE) / Q_ONE)))
