"""The one definition of the integer scheme shared by training (fake quantisation), the golden model
and the C firmware. docs/quantisation.md explains it; change both together.

Summary:

* Quaternion components and hidden activations are int16 in Q14 (value = int / 2**14); hidden
  activations are hardtanh-bounded to [-1, 1], i.e. [-16384, 16384].
* Weights are int8, symmetric, one scale per output channel: ``w ≈ w_q * s_w[o]``, ``|w_q| <= 127``.
* Biases are int32 in the accumulator's scale ``2**-14 * s_w[o]``.
* Accumulation in int32: ``acc = sum(x_q * w_q) + b_q``; codegen proves no overflow per layer.
* Requantisation to Q14 by an integer multiplier and shift: ``y = (acc * M + 2**(n-1)) >> n`` with
  ``M`` in [2**30, 2**31) and ``n = 31 + exponent`` — a 64-bit product, an arithmetic shift right,
  i.e. round half up (towards +infinity). Then saturation: hidden layers clamp to [-16384, 16384]
  (the hardtanh), the output layer to the int16 range.
* Rounding of real values to integers (weights, biases, inputs) is round half away from zero.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sparsepose.core.errors import SparseposeError

Q_FRAC_BITS = 14  # Q14: 1.0 == 16384
Q_ONE = 1 << Q_FRAC_BITS
ACT_MIN, ACT_MAX = -Q_ONE, Q_ONE  # hardtanh bounds in Q14
INT16_MIN, INT16_MAX = -(1 << 15), (1 << 15) - 1
WEIGHT_BITS = 8
WEIGHT_MAX = (1 << (WEIGHT_BITS - 1)) - 1  # symmetric int8: [-127, 127]
INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1
MULTIPLIER_BITS = 31  # M in [2**30, 2**31)


def round_half_away(x: np.ndarray) -> np.ndarray:
    """Round to nearest integer, ties away from zero (the scheme's real-to-integer rounding)."""
    x = np.asarray(x, dtype=np.float64)
    return np.sign(x) * np.floor(np.abs(x) + 0.5)


def quantize_q14(x: np.ndarray) -> np.ndarray:
    """Real values (quaternion components, activations) to int16 Q14 with saturation."""
    return np.clip(round_half_away(np.asarray(x) * Q_ONE), INT16_MIN, INT16_MAX).astype(np.int16)


def dequantize_q14(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.float64) / Q_ONE


def weight_scales(weight: np.ndarray) -> np.ndarray:
    """Per-output-channel symmetric scales of a (out, in) weight matrix; never zero."""
    amax = np.max(np.abs(np.asarray(weight, dtype=np.float64)), axis=1)
    return np.where(amax > 0, amax / WEIGHT_MAX, 1.0 / WEIGHT_MAX).astype(np.float64)


def quantize_weights(weight: np.ndarray, scales: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """int8 weights and their per-output-channel scales: ``w ≈ w_q * s[:, None]``."""
    weight = np.asarray(weight, dtype=np.float64)
    s = weight_scales(weight) if scales is None else np.asarray(scales, dtype=np.float64)
    wq = np.clip(round_half_away(weight / s[:, None]), -WEIGHT_MAX, WEIGHT_MAX).astype(np.int8)
    return wq, s


def quantize_bias(bias: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """int32 biases in the accumulator scale ``2**-14 * s_w`` (the layer input is Q14)."""
    b = round_half_away(np.asarray(bias, dtype=np.float64) * Q_ONE / np.asarray(scales, dtype=np.float64))
    if np.any(b > INT32_MAX) or np.any(b < INT32_MIN):
        raise SparseposeError("a bias does not fit the int32 accumulator at its weight scale")
    return b.astype(np.int32)


def quantize_multiplier(real: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Represent positive reals ``r`` as ``M * 2**-n`` with ``M`` in [2**30, 2**31): (M int32, n int32).

    The requantisation of the accumulator (scale ``2**-14 * s_w``) to Q14 multiplies by ``s_w``,
    so ``real`` is the weight scale.
    """
    real = np.asarray(real, dtype=np.float64)
    if np.any(~np.isfinite(real)) or np.any(real <= 0):
        raise SparseposeError("requantisation multipliers must be positive finite numbers")
    mant, exp = np.frexp(real)  # real = mant * 2**exp, mant in [0.5, 1)
    m = round_half_away(mant * (1 << MULTIPLIER_BITS)).astype(np.int64)
    carry = m == (1 << MULTIPLIER_BITS)  # mantissa rounded up to 1.0
    m = np.where(carry, m >> 1, m)
    exp = np.where(carry, exp + 1, exp)
    shift = MULTIPLIER_BITS - exp
    if np.any(shift < 1) or np.any(shift > 62):
        raise SparseposeError("a weight scale is outside the range the requantisation shift can express")
    return m.astype(np.int32), shift.astype(np.int32)


def requantize(acc: np.ndarray, multiplier: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """``(acc * M + 2**(n-1)) >> n`` in exact 64-bit integer arithmetic (floor shift)."""
    acc = np.asarray(acc, dtype=np.int64)
    m = np.asarray(multiplier, dtype=np.int64)
    n = np.asarray(shift, dtype=np.int64)
    # |acc| < 2**31 and M < 2**31, so the product and rounding term fit in int64.
    return (acc * m + (np.int64(1) << (n - 1))) >> n


@dataclass(frozen=True)
class QuantizedLayer:
    """One dense layer in the integer scheme, ready for the golden model and codegen."""

    weight: np.ndarray  # (out, in) int8
    bias: np.ndarray  # (out,) int32
    multiplier: np.ndarray  # (out,) int32
    shift: np.ndarray  # (out,) int32
    hidden: bool  # True: hardtanh clamp to [-1, 1]; False: output layer, int16 saturation

    @property
    def shape(self) -> tuple[int, int]:
        return tuple(self.weight.shape)  # type: ignore[return-value]


def quantize_layer(weight: np.ndarray, bias: np.ndarray, hidden: bool) -> QuantizedLayer:
    wq, s = quantize_weights(weight)
    m, n = quantize_multiplier(s)
    return QuantizedLayer(wq, quantize_bias(bias, s), m, n, hidden)


def accumulator_bound(layer: QuantizedLayer, input_max: int) -> int:
    """Largest possible |acc| for inputs bounded by ``input_max`` in magnitude."""
    w = np.abs(layer.weight.astype(np.int64)).sum(axis=1) * int(input_max)
    return int(np.max(w + np.abs(layer.bias.astype(np.int64))))


def check_accumulator(layers: list[QuantizedLayer], input_max: int = INT16_MAX) -> None:
    """Refuse layers whose worst-case accumulator would overflow int32, naming the layer."""
    bound = input_max
    for i, layer in enumerate(layers):
        worst = accumulator_bound(layer, bound)
        if worst > INT32_MAX:
            raise SparseposeError(
                f"layer {i} ({layer.shape[1]} -> {layer.shape[0]}): worst-case accumulator {worst} exceeds "
                f"int32 ({INT32_MAX}); reduce the layer width or retrain with smaller weights"
            )
        bound = ACT_MAX if layer.hidden else INT16_MAX


def run_layer(layer: QuantizedLayer, x: np.ndarray) -> np.ndarray:
    """Integer forward pass of one layer: (N, in) int16 → (N, out) int16, exactly as the firmware."""
    acc = x.astype(np.int64) @ layer.weight.astype(np.int64).T + layer.bias.astype(np.int64)
    if np.any(acc > INT32_MAX) or np.any(acc < INT32_MIN):
        raise SparseposeError("int32 accumulator overflow in the integer model")
    y = requantize(acc, layer.multiplier, layer.shift)
    lo, hi = (ACT_MIN, ACT_MAX) if layer.hidden else (INT16_MIN, INT16_MAX)
    return np.clip(y, lo, hi).astype(np.int16)
