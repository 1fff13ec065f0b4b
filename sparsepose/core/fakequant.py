"""Float emulation of the integer scheme of :mod:`sparsepose.core.quantisation` (numpy side).

The rules themselves (rounding, grids, saturation) are the generic functions of
:mod:`sparsepose.core.quantisation`; this module evaluates them with numpy (float64) and maps the
integer grid back to real units (``/ 2**14``). The torch trainer (``trainer/models/mlp.py``)
evaluates the same functions with torch operations and straight-through gradients. This module is
what :meth:`PoseModel.predict_fake_quant` and the tests use.

* inputs (quaternion components): Q14, round half away from zero, int16 saturation;
* weights: per-output-channel int8 (``quantize_weights``), biases int32 at ``2**-14 * s_w``;
* every layer's result is requantised to Q14 with round half up (``floor(v + 0.5)``), then hidden
  layers clamp to [-1, 1] (hardtanh) and the output layer to the int16 range.
"""

from __future__ import annotations

import numpy as np

from sparsepose.core.quantisation import Q_ONE, input_grid, quantize_bias, requant_grid, weight_grid, weight_scales


def fake_quant_input(x: np.ndarray) -> np.ndarray:
    """Real quaternion components on the Q14 grid, as the firmware receives them."""
    return input_grid(x).astype(np.int16).astype(np.float64) / Q_ONE


def fake_quant_weight(weight: np.ndarray) -> np.ndarray:
    """``w_q * s`` with the per-channel int8 grid of :func:`.quantisation.weight_grid`."""
    s = weight_scales(weight)
    return weight_grid(weight, s) * s[:, None]


def fake_quant_bias(bias: np.ndarray, weight: np.ndarray) -> np.ndarray:
    """``b_q * s / 2**14``: the int32 bias (:func:`.quantisation.bias_grid`) in real units."""
    s = weight_scales(weight)
    return quantize_bias(bias, s).astype(np.float64) * s / Q_ONE


def requantize_real(z: np.ndarray, hidden: bool) -> np.ndarray:
    """A layer's real-valued result on the Q14 grid with the scheme's rounding and saturation."""
    return requant_grid(z, hidden) / Q_ONE
