"""Float emulation of the integer scheme of :mod:`sparsepose.core.quantisation` (numpy side).

The torch trainer (:mod:`.mlp`) fake-quantises with the same constants and the same rounding rules;
this module is what :meth:`PoseModel.predict_fake_quant` and the tests use.

* inputs (quaternion components): Q14, round half away from zero, int16 saturation;
* weights: per-output-channel int8 (``quantize_weights``), biases int32 at ``2**-14 * s_w``;
* every layer's result is requantised to Q14 with round half up (``floor(v + 0.5)``), then hidden
  layers clamp to [-1, 1] (hardtanh) and the output layer to the int16 range.
"""

from __future__ import annotations

import numpy as np

from sparsepose.core.quantisation import (
    ACT_MAX,
    ACT_MIN,
    INT16_MAX,
    INT16_MIN,
    Q_ONE,
    quantize_bias,
    quantize_q14,
    quantize_weights,
)


def fake_quant_input(x: np.ndarray) -> np.ndarray:
    """Real quaternion components on the Q14 grid, as the firmware receives them."""
    return quantize_q14(x).astype(np.float64) / Q_ONE


def fake_quant_weight(weight: np.ndarray) -> np.ndarray:
    wq, s = quantize_weights(weight)
    return wq.astype(np.float64) * s[:, None]


def fake_quant_bias(bias: np.ndarray, weight: np.ndarray) -> np.ndarray:
    _, s = quantize_weights(weight)
    return quantize_bias(bias, s).astype(np.float64) * s / Q_ONE


def requantize_real(z: np.ndarray, hidden: bool) -> np.ndarray:
    """A layer's real-valued result on the Q14 grid with the scheme's rounding and saturation."""
    lo, hi = (ACT_MIN, ACT_MAX) if hidden else (INT16_MIN, INT16_MAX)
    return np.clip(np.floor(z * Q_ONE + 0.5), lo, hi) / Q_ONE
