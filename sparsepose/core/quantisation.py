"""The one definition of the integer scheme shared by training (fake quantisation), the golden model
and the C firmware. docs/quantisation.md explains it.

Every constant of the scheme is defined here and nowhere else: the golden model
(``codegen/golden.py``) and the fake quantisation (numpy: :mod:`.fakequant`, torch:
``trainer/models/mlp.py``) import them, and ``python3 -m sparsepose.codegen.scheme`` writes them into
the C header ``sp_scheme.h`` that the hand-written firmware compiles against.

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

The rounding and requantisation rules are written once, generic over the array library
(:class:`ArrayOps`): numpy (:data:`NUMPY_OPS`, float64) for the golden model's quantisers and the
numpy fake quantisation, torch (built in ``trainer/models/mlp.py``, float32) for training.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass
from typing import Any

import numpy as np

from sparsepose.core.errors import SparseposeError

# --------------------------------------------------------------------------- number formats

Q_FRAC_BITS = 14  # Q14: 1.0 == 16384
Q_ONE = 1 << Q_FRAC_BITS
Q_ROUND = 1 << (Q_FRAC_BITS - 1)  # the half LSB added before ">> Q_FRAC_BITS" (round half up)
PRODUCT_FRAC_BITS = 2 * Q_FRAC_BITS  # Q14 x Q14 products and squared norms are Q28
PRODUCT_ONE = 1 << PRODUCT_FRAC_BITS
ACT_MIN, ACT_MAX = -Q_ONE, Q_ONE  # hardtanh bounds in Q14
INT16_MIN, INT16_MAX = -(1 << 15), (1 << 15) - 1
WEIGHT_BITS = 8
WEIGHT_MAX = (1 << (WEIGHT_BITS - 1)) - 1  # symmetric int8: [-127, 127]
INT32_MIN, INT32_MAX = -(1 << 31), (1 << 31) - 1
MULTIPLIER_BITS = 31  # M in [2**30, 2**31)
SHIFT_MIN, SHIFT_MAX = 1, 62  # requantisation shifts the 64-bit product can take

# --------------------------------------------------------------------------- input checks

INPUT_SENTINEL = INT16_MIN  # a component with this value means "no value" (NaN-like)
RANGE_MAX_Q14 = Q_ONE + Q_ONE // 100  # 1.01 (a unit quaternion's components are within [-1, 1])
UNIT_TOL_Q28 = PRODUCT_ONE // 25  # |q|^2 within 1 ± 0.04 (|q| within about ± 2 %)


@dataclass(frozen=True)
class ErrorCode:
    """One ``sp_infer`` return code: its C name, value and meaning."""

    name: str
    value: int
    text: str


#: ``sp_infer`` return codes (C ``SP_<name>``); the host prints ``text`` for ERROR BAD_INPUT details.
INFER_ERRORS = (
    ErrorCode("OK", 0, "success"),
    ErrorCode("ERR_INPUT_NAN_LIKE", -1, "a NaN-like quaternion (a component is -32768, or all four are 0)"),
    ErrorCode("ERR_INPUT_NOT_UNIT", -2, "a quaternion whose norm is not 1 (within the firmware's tolerance)"),
    ErrorCode("ERR_INPUT_RANGE", -3, "a quaternion component out of range"),
    ErrorCode("ERR_NULL", -4, "a NULL pointer inside the firmware"),
)
_CODES = {e.name: e.value for e in INFER_ERRORS}
SP_OK = _CODES["OK"]
SP_ERR_INPUT_NAN_LIKE = _CODES["ERR_INPUT_NAN_LIKE"]  # INPUT_SENTINEL component or all zero
SP_ERR_INPUT_NOT_UNIT = _CODES["ERR_INPUT_NOT_UNIT"]  # |q|^2 differs from 1 by more than UNIT_TOL_Q28 / 2**28
SP_ERR_INPUT_RANGE = _CODES["ERR_INPUT_RANGE"]  # a component's magnitude exceeds RANGE_MAX_Q14
SP_ERR_NULL = _CODES["ERR_NULL"]

#: Model kinds as the firmware and the INFO message number them (``mlp+nns``: both members per half,
#: combined by :mod:`sparsepose.core.combine`; its C name is ``SP_KIND_MLP_NNS``).
MODEL_KIND_IDS = {"mlp": 0, "nns": 1, "mlp+nns": 2}

# --------------------------------------------------------------------------- pelvis inclination

INCL_BITS = 14  # the forward components are scaled to 14 significant bits before the 32-bit maths
INCL_SIN_FRAC_BITS = 16  # sin(yaw) in Q16
# cos/sin of the half angle in Q14 from a Q16 ratio: sqrt(x * 2**(2*14 - 1 - 16)) and t * 2**11 / b
INCL_HALF_SHIFT = 2 * Q_FRAC_BITS - 1 - INCL_SIN_FRAC_BITS

# --------------------------------------------------------------------------- eq. 1 angle table

# 2*arccos(|dot|) in Q13 radians (pi = 25736), from a piecewise-linear table over
# T = 2**28 - |dot|_Q28 with 2**ANGLE_SEG_BITS segments per octave of T.
ANGLE_FRAC_BITS = 13
ANGLE_SEG_BITS = 4  # 16 segments per octave
ANGLE_DIRECT = 1 << ANGLE_SEG_BITS  # T < 16 is looked up directly
ANGLE_MIN_EXP = ANGLE_SEG_BITS  # the first interpolated octave
ANGLE_MAX_EXP = PRODUCT_FRAC_BITS  # T <= 2**28
ANGLE_INTERP_BITS = 12  # fraction bits kept for the interpolation
ANGLE_KNOTS = ANGLE_DIRECT + 1  # knots per octave (both ends)
ANGLE_TABLE_LEN = ANGLE_DIRECT + (ANGLE_MAX_EXP - ANGLE_MIN_EXP + 1) * ANGLE_KNOTS

# --------------------------------------------------------------------------- NNS

NNS_WEIGHT_BITS = 15  # eq. 3 weights in Q15, summing to about 2**15
NNS_HIST_BITS = 9  # radix select: two passes over 9-bit digits of the distance
NNS_HIST_BINS = 1 << NNS_HIST_BITS
NNS_DIST_BITS = 2 * NNS_HIST_BITS  # distances must stay below 2**18 ...
MAX_NNS_FEATURES = 10  # ... which 10 feature quaternions of at most pi (25736 in Q13) guarantee

# --------------------------------------------------------------------------- stream output smoother

# The device's causal output smoother (codegen/golden_smooth.py, firmware/src/sp_smooth.c; the
# float twin is trainer/evaluate/smoothing.py, whose defaults are these): a one-euro filter per
# estimated segment, cutoff = SMOOTH_MIN_CUTOFF + SMOOTH_BETA * speed, smoothing factor
# alpha = 2*pi*cutoff / (2*pi*cutoff + rate), never below SMOOTH_ALPHA_MIN (at most one frame of lag).
SMOOTH_MIN_CUTOFF_MHZ = 1000  # 1 Hz
SMOOTH_BETA_MHZ = 600  # cutoff rise per rad/s of filtered angular speed: 0.6 Hz
SMOOTH_SPEED_CUTOFF_MHZ = 2000  # the speed estimate's own low-pass: 2 Hz
SMOOTH_ALPHA_MIN_Q14 = Q_ONE // 2  # 0.5: the one-frame latency bound
SMOOTH_MAX_STAGES = 2  # filters in series (STREAM_START flag bit 2): at most two frames of lag
TWO_PI_Q16 = 411775  # round(2*pi * 2**16)

# --------------------------------------------------------------------------- the rules, once


@dataclass(frozen=True)
class ArrayOps:
    """The element-wise operations the rounding rules need, from one array library.

    ``real`` converts an input to the float type the rules are evaluated in (numpy: float64;
    torch: the tensor itself, float32 in training); ``clip(x, lo, hi)``; ``row_max(x)`` is the maximum
    over axis 1.
    """

    real: Callable[[Any], Any]
    floor: Callable[[Any], Any]
    sign: Callable[[Any], Any]
    abs: Callable[[Any], Any]
    clip: Callable[[Any, Any, Any], Any]
    where: Callable[[Any, Any, Any], Any]
    row_max: Callable[[Any], Any]


NUMPY_OPS = ArrayOps(
    real=lambda x: np.asarray(x, dtype=np.float64),
    floor=np.floor,
    sign=np.sign,
    abs=np.abs,
    clip=np.clip,
    where=np.where,
    row_max=lambda x: np.max(x, axis=1),
)


def round_half_away(x: Any, ops: ArrayOps = NUMPY_OPS) -> Any:
    """``sign(x) * floor(|x| + 1/2)``: nearest integer, ties away from zero (real → integer)."""
    x = ops.real(x)
    return ops.sign(x) * ops.floor(ops.abs(x) + 0.5)


def round_half_up(x: Any, ops: ArrayOps = NUMPY_OPS) -> Any:
    """``floor(x + 1/2)``: the real-valued form of the requantisation ``(v + 2**(n-1)) >> n``."""
    return ops.floor(ops.real(x) + 0.5)


def act_limits(hidden: bool) -> tuple[int, int]:
    """Saturation bounds of a layer's Q14 result: hardtanh [-1, 1] (hidden) or the int16 range."""
    return (ACT_MIN, ACT_MAX) if hidden else (INT16_MIN, INT16_MAX)


def input_grid(x: Any, ops: ArrayOps = NUMPY_OPS) -> Any:
    """Real quaternion components → integer-valued Q14, ``clip(round_half_away(x * 2**14), int16)``."""
    return ops.clip(round_half_away(ops.real(x) * Q_ONE, ops), INT16_MIN, INT16_MAX)


def weight_scales(weight: Any, ops: ArrayOps = NUMPY_OPS) -> Any:
    """Per-output-channel symmetric scales ``s[o] = max_i |w[o, i]| / 127`` (1/127 for a zero row)."""
    amax = ops.row_max(ops.abs(ops.real(weight)))
    return ops.where(amax > 0, amax / WEIGHT_MAX, 1.0 / WEIGHT_MAX)


def weight_grid(weight: Any, scales: Any, ops: ArrayOps = NUMPY_OPS) -> Any:
    """Integer-valued int8 weights ``clip(round_half_away(w / s[:, None]), -127, 127)``."""
    return ops.clip(round_half_away(ops.real(weight) / scales[:, None], ops), -WEIGHT_MAX, WEIGHT_MAX)


def bias_grid(bias: Any, scales: Any, ops: ArrayOps = NUMPY_OPS) -> Any:
    """Integer-valued int32 biases in the accumulator scale: ``round_half_away(b * 2**14 / s)``."""
    return round_half_away(ops.real(bias) * Q_ONE / scales, ops)


def requant_grid(z: Any, hidden: bool, ops: ArrayOps = NUMPY_OPS) -> Any:
    """A layer's real result on the integer Q14 grid: ``clip(floor(z * 2**14 + 1/2), limits)``.

    The same value as the integer ``(acc * M + 2**(n-1)) >> n`` for ``z = acc * M * 2**-n / 2**14``
    (up to the rounding of the multiplier), then the layer's saturation."""
    lo, hi = act_limits(hidden)
    return ops.clip(round_half_up(ops.real(z) * Q_ONE, ops), lo, hi)


def round_shift(v: Any, n: Any) -> np.ndarray:
    """``(v + 2**(n-1)) >> n`` on int64: round half up and arithmetic shift (the integer requantisation)."""
    v = np.asarray(v, dtype=np.int64)
    n = np.asarray(n, dtype=np.int64)
    return (v + (np.int64(1) << (n - 1))) >> n


# --------------------------------------------------------------------------- numpy quantisers


def quantize_q14(x: np.ndarray) -> np.ndarray:
    """Real values (quaternion components, activations) to int16 Q14 with saturation."""
    return input_grid(x).astype(np.int16)


def quantize_weights(weight: np.ndarray, scales: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray]:
    """int8 weights and their per-output-channel scales: ``w ≈ w_q * s[:, None]``."""
    s = weight_scales(weight) if scales is None else np.asarray(scales, dtype=np.float64)
    return weight_grid(weight, s).astype(np.int8), np.asarray(s, dtype=np.float64)


def quantize_bias(bias: np.ndarray, scales: np.ndarray) -> np.ndarray:
    """int32 biases in the accumulator scale ``2**-14 * s_w`` (the layer input is Q14)."""
    b = bias_grid(bias, np.asarray(scales, dtype=np.float64))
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
    if np.any(shift < SHIFT_MIN) or np.any(shift > SHIFT_MAX):
        raise SparseposeError("a weight scale is outside the range the requantisation shift can express")
    return m.astype(np.int32), shift.astype(np.int32)


def requantize(acc: np.ndarray, multiplier: np.ndarray, shift: np.ndarray) -> np.ndarray:
    """``(acc * M + 2**(n-1)) >> n`` in exact 64-bit integer arithmetic (floor shift)."""
    # |acc| < 2**31 and M < 2**31, so the product and rounding term fit in int64.
    return round_shift(np.asarray(acc, dtype=np.int64) * np.asarray(multiplier, dtype=np.int64), shift)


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
        rows, cols = self.weight.shape
        return int(rows), int(cols)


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
        bound = act_limits(layer.hidden)[1]


def run_layer(layer: QuantizedLayer, x: np.ndarray) -> np.ndarray:
    """Integer forward pass of one layer: (N, in) int16 → (N, out) int16, exactly as the firmware."""
    acc = x.astype(np.int64) @ layer.weight.astype(np.int64).T + layer.bias.astype(np.int64)
    if np.any(acc > INT32_MAX) or np.any(acc < INT32_MIN):
        raise SparseposeError("int32 accumulator overflow in the integer model")
    y = requantize(acc, layer.multiplier, layer.shift)
    lo, hi = act_limits(layer.hidden)
    return np.clip(y, lo, hi).astype(np.int16)
