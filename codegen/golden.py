"""The golden model: the firmware's integer arithmetic in numpy, operation for operation.

The C firmware (``firmware/``) must reproduce :func:`infer` bit-exactly; :func:`infer` must match the
float ``PoseModel.predict`` within the tolerance stated in ``docs/quantisation.md``. Every value here
is an integer (numpy int64 holding the C type's range); no float enters the inference path. Floats
appear only when a model is *quantised* (:func:`integer_model`) and when the arccos table is built.

Pipeline for one frame (``docs/quantisation.md`` has the formats and rounding):

1. sensor quaternions, Q14 int16, in ``config.segments`` order (pelvis first), validated
   (:func:`validate`);
2. per half: pelvis-relative ``r_s = q_p* ⊗ q_s`` (:func:`qmul`, Q28 sums, round half up, int16
   saturation), optionally the pelvis inclination (:func:`inclination`), then the reference
   transform ``x = canonical(ref* ⊗ r)``;
3. MLP (``sparsepose.core.quantisation.run_layer`` per layer) or NNS (:func:`nns_half`), or both
   (kind ``mlp+nns``: the MLP on the orientation features, the NNS on all of them, then
   :func:`.golden_combine.combine_q14` with ``IntegerModel.alpha_q14``, already unit); an NNS with
   motion (``IntegerModel.motion_delta_us`` > 0) reads after the orientation features one more
   feature quaternion per input sensor of the half, ``m_s = canonical(past_s* ⊗ q_s)``
   (:func:`motion_q14`) with ``past`` the stream's sensor frame Δ earlier (:mod:`.golden_history`
   keeps it); a stateless call has ``past = now`` (zero motion);
4. per output quaternion: integer normalisation (:func:`normalize`; a combination's output is
   normalised by the rule), ``canonical(ref ⊗ y)``;
5. the 23-segment pose: pelvis = identity, sensed segments = their pelvis-relative inputs.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sparsepose.core.body import SEGMENT_INDEX, SEGMENTS
from sparsepose.core.combine import alpha_q14
from sparsepose.core.errors import SparseposeError
from sparsepose.core.quantisation import (
    ANGLE_DIRECT,
    ANGLE_FRAC_BITS,
    ANGLE_INTERP_BITS,
    ANGLE_KNOTS,
    ANGLE_MAX_EXP,
    ANGLE_MIN_EXP,
    ANGLE_SEG_BITS,
    ANGLE_TABLE_LEN,
    INCL_BITS,
    INCL_HALF_SHIFT,
    INCL_SIN_FRAC_BITS,
    INPUT_SENTINEL,
    INT16_MAX,
    INT16_MIN,
    MAX_NNS_FEATURES,
    NNS_WEIGHT_BITS,
    PRODUCT_ONE,
    Q_FRAC_BITS,
    Q_ONE,
    RANGE_MAX_Q14,
    SP_ERR_INPUT_NAN_LIKE,
    SP_ERR_INPUT_NOT_UNIT,
    SP_ERR_INPUT_RANGE,
    SP_OK,
    UNIT_TOL_Q28,
    QuantizedLayer,
    check_accumulator,
    quantize_q14,
    round_shift,
    run_layer,
)

from . import golden_combine  # the combination rule (it reads normalize from here at call time)

NUM_SEGMENTS = len(SEGMENTS)
#: The model kinds codegen writes: the two learners and their combination (sparsepose.core.combine).
COMBINED = "mlp+nns"
KINDS = ("mlp", "nns", COMBINED)
K_MAX_DEFAULT = 1024  # the workspace holds exactly the model's k; this only bounds it
#: The device's stream history (SP_HISTORY_MAX_DEPTH / SP_HISTORY_MAX_SENSORS of firmware/src/sp_history.h,
#: checked by tests/test_nns_motion_golden.py): frames (Δ = 0.1 s at up to 84 Hz) and sensors per frame.
HISTORY_MAX_DEPTH = 8
HISTORY_MAX_SENSORS = 8
# The scheme's constants (Q formats, input checks and sp_infer codes, the angle table's parameters,
# the NNS weight format) are defined in sparsepose.core.quantisation; they are imported above and
# re-exported for the callers of this module.


# --------------------------------------------------------------------------- integer helpers


def _i64(x: np.ndarray) -> np.ndarray:
    return np.asarray(x, dtype=np.int64)


def sat16(x: np.ndarray) -> np.ndarray:
    return np.clip(_i64(x), INT16_MIN, INT16_MAX)


def div_round_away(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """``a / b`` for ``b > 0`` rounded half away from zero, as C's ``(|a| + b/2) / b`` with sign."""
    a = _i64(a)
    b = _i64(b)
    mag = (np.abs(a) + b // 2) // b
    return np.where(a < 0, -mag, mag)


def isqrt(n: np.ndarray) -> np.ndarray:
    """Exact floor square root of non-negative integers (unique, so any exact C algorithm agrees)."""
    n = _i64(n)
    if np.any(n < 0):
        raise ValueError("isqrt of a negative number")
    r = np.floor(np.sqrt(n.astype(np.float64))).astype(np.int64)
    for _ in range(2):
        r = np.where(r * r > n, r - 1, r)
        r = np.where((r + 1) * (r + 1) <= n, r + 1, r)
    return r


def qmul(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Hamilton product of Q14 quaternions: exact Q28 sums, round half up to Q14, int16 saturation."""
    a = _i64(a)
    b = _i64(b)
    aw, ax, ay, az = (a[..., i] for i in range(4))
    bw, bx, by, bz = (b[..., i] for i in range(4))
    q = np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )
    return sat16(round_shift(q, Q_FRAC_BITS))


def conj(q: np.ndarray) -> np.ndarray:
    q = _i64(q)
    return sat16(np.concatenate([q[..., :1], -q[..., 1:]], axis=-1))


def canonical(q: np.ndarray) -> np.ndarray:
    """``w >= 0`` representative (negation saturates, as in C)."""
    q = _i64(q)
    return np.where(q[..., :1] < 0, sat16(-q), q)


def normalize(y: np.ndarray) -> np.ndarray:
    """Integer normalisation of Q14 quaternions (int16 components) to unit length in Q14.

    ``n2 = Σ y²`` (≤ 2**32: 2**32 only for four components of −32768, whose norm is exactly
    2**16; 64-bit in C), ``r = isqrt(n2)`` (the norm in Q14),
    ``out = round_half_away(y · 2**14 / r)``; an all-zero ``y`` becomes the identity.
    """
    y = _i64(y)
    n2 = np.sum(y * y, axis=-1, keepdims=True)
    r = isqrt(n2)
    safe = np.where(r == 0, 1, r)
    out = sat16(div_round_away(y << np.int64(Q_FRAC_BITS), safe))
    ident = np.zeros_like(out)
    ident[..., 0] = Q_ONE
    return np.where(r == 0, ident, out)


def bit_length(x: np.ndarray) -> np.ndarray:
    """Number of significant bits of non-negative integers (0 for 0), exact."""
    x = _i64(x)
    n = np.zeros_like(x)
    for shift in (32, 16, 8, 4, 2, 1):
        big = (x >> np.int64(shift)) > 0
        n = np.where(big, n + shift, n)
        x = np.where(big, x >> np.int64(shift), x)
    return n + (x > 0)


def inclination(p: np.ndarray) -> np.ndarray:
    """Pelvis inclination ``q_z(-yaw) ⊗ q_p`` without trigonometry (yaw from the forward axis).

    ``fx = 1 - 2(y²+z²)``, ``fy = 2(xy + wz)`` exactly in Q28, both arithmetic-shifted right by
    ``k = max(0, bits(max(|fx|, |fy|)) - 14)`` (14 significant bits, the precision is relative),
    ``h = isqrt(fx² + fy²)``, ``t = round(fy·2**16 / h)`` (sin yaw, Q16); the larger of the half-angle
    components ``b = isqrt((((h + |fx|) << 16) // h) << 11)`` (cos(yaw/2) when fx >= 0, else
    |sin(yaw/2)|, Q14) and the other from ``sin yaw = 2 c s``: ``round(|t|·2**11 / b)``; sin takes the
    sign of ``fy`` (``h == 0``: no heading, identity); then the quaternion product. 32-bit after the
    shift; rounding of the divisions half away from zero.
    """
    p = _i64(p)
    w, x, y, z = (p[..., i] for i in range(4))
    fx = np.int64(PRODUCT_ONE) - 2 * (y * y + z * z)  # exact Q28
    fy = 2 * (x * y + w * z)
    k = np.maximum(bit_length(np.maximum(np.abs(fx), np.abs(fy))) - INCL_BITS, 0)
    fx = fx >> k
    fy = fy >> k
    h = isqrt(fx * fx + fy * fy)
    safe = np.where(h == 0, 1, h)
    t = div_round_away(fy << np.int64(INCL_SIN_FRAC_BITS), safe)  # sin(yaw), Q16
    # the larger half-angle component from its square root, the other from sin(yaw) = 2 c s
    big = isqrt((((h + np.abs(fx)) << np.int64(INCL_SIN_FRAC_BITS)) // safe) << np.int64(INCL_HALF_SHIFT))
    big_safe = np.where(big == 0, 1, big)
    small = div_round_away(np.abs(t) << np.int64(INCL_HALF_SHIFT), big_safe)
    c = np.where(fx >= 0, big, small)
    s = np.where(fx >= 0, small, big)
    s = np.where(fy < 0, -s, s)
    c = np.where(h == 0, Q_ONE, c)
    s = np.where(h == 0, 0, s)
    qz = np.stack([c, np.zeros_like(c), np.zeros_like(c), -s], axis=-1)
    return qmul(qz, p)


def validate(sensors: np.ndarray) -> np.ndarray:
    """Firmware input checks per frame (N, n_sensors, 4) → (N,) error codes, first failure wins."""
    s = _i64(sensors)
    nan_like = np.any(s == INPUT_SENTINEL, axis=-1) | np.all(s == 0, axis=-1)
    rng = np.any(np.abs(s) > RANGE_MAX_Q14, axis=-1)
    n2 = np.sum(s * s, axis=-1)
    not_unit = np.abs(n2 - PRODUCT_ONE) > UNIT_TOL_Q28
    code = np.zeros(s.shape[0], dtype=np.int64)
    # Per frame the sensors are checked in order; per sensor nan-like, then range, then unit.
    per_sensor = np.where(
        nan_like,
        SP_ERR_INPUT_NAN_LIKE,
        np.where(rng, SP_ERR_INPUT_RANGE, np.where(not_unit, SP_ERR_INPUT_NOT_UNIT, SP_OK)),
    )
    for i in range(s.shape[1] - 1, -1, -1):
        code = np.where(per_sensor[:, i] != SP_OK, per_sensor[:, i], code)
    return code


# --------------------------------------------------------------------------- fixed-point angle


def _angle_of_t(t_q28: np.ndarray) -> np.ndarray:
    """Exact 2*arccos(1 - T/2**28) = 4*asin(sqrt(T / 2**29)) in radians (float, table building)."""
    t = np.clip(np.asarray(t_q28, dtype=np.float64) / float(2 * PRODUCT_ONE), 0.0, 1.0)
    return 4.0 * np.arcsin(np.sqrt(t))


def angle_table() -> np.ndarray:
    """The uint16 Q13 table: 16 direct entries for T < 16, then 17 knots per octave 2**4 .. 2**28."""
    direct = np.arange(ANGLE_DIRECT)
    knots = []
    for e in range(ANGLE_MIN_EXP, ANGLE_MAX_EXP + 1):
        j = np.arange(ANGLE_KNOTS)
        knots.append((ANGLE_DIRECT + j) << (e - ANGLE_SEG_BITS))
    t = np.concatenate([direct] + knots)
    tab = np.floor(_angle_of_t(t) * (1 << ANGLE_FRAC_BITS) + 0.5).astype(np.int64)
    assert tab.size == ANGLE_TABLE_LEN
    return tab.astype(np.uint16)


ANGLE_TABLE = angle_table()


def angle_q13(abs_dot_q28: np.ndarray, table: np.ndarray = ANGLE_TABLE) -> np.ndarray:
    """2*arccos(|dot|) in Q13 radians from |dot| in Q28 (clamped to [0, 2**28])."""
    tab = table.astype(np.int64)
    t = np.int64(PRODUCT_ONE) - np.clip(_i64(abs_dot_q28), 0, PRODUCT_ONE)
    small = t < ANGLE_DIRECT
    tt = np.where(small, ANGLE_DIRECT, t)  # keep log2 defined; masked below
    e = np.floor(np.log2(tt.astype(np.float64))).astype(np.int64)
    # exact floor(log2) for integers < 2**29 (float log2 can round up just below a power of two)
    e = np.where((np.int64(1) << e) > tt, e - 1, e)
    e = np.where((np.int64(1) << (e + 1)) <= tt, e + 1, e)
    fb = e - ANGLE_SEG_BITS
    m = (tt >> fb) - ANGLE_DIRECT
    frac = tt & ((np.int64(1) << fb) - 1)
    drop = np.maximum(fb - ANGLE_INTERP_BITS, 0)
    frac = frac >> drop
    bits = fb - drop
    base = ANGLE_DIRECT + (e - ANGLE_MIN_EXP) * ANGLE_KNOTS + m
    a = tab[base]
    b = tab[np.minimum(base + 1, len(tab) - 1)]
    interp = a + (((b - a) * frac + ((np.int64(1) << bits) >> 1)) >> bits)
    return np.where(small, tab[np.clip(t, 0, ANGLE_DIRECT - 1)], interp)


def angle_error_bound() -> float:
    """Measured max |angle_q13 - exact| in radians over a dense sweep of |dot| (documented)."""
    t = np.unique(
        np.concatenate(
            [
                np.arange(0, 1 << 16),
                np.geomspace(1, PRODUCT_ONE, 200_000).astype(np.int64),
                np.linspace(0, PRODUCT_ONE, 200_000).astype(np.int64),
            ]
        )
    )
    approx = angle_q13(PRODUCT_ONE - t).astype(np.float64) / (1 << ANGLE_FRAC_BITS)
    return float(np.max(np.abs(approx - _angle_of_t(t))))


# --------------------------------------------------------------------------- the integer model


@dataclass(frozen=True)
class IntegerHalf:
    """One half-body learner in integers: what codegen writes and the golden model runs."""

    half: str
    input_sensors: tuple[int, ...]  # indices into the sensor array, pelvis first
    input_segments: tuple[int, ...]  # body segment index of each input (pelvis first)
    output_segments: tuple[int, ...]  # body segment index of each output quaternion
    inclination: bool
    input_ref: np.ndarray  # (F, 4) int16 Q14
    output_ref: np.ndarray  # (O, 4) int16 Q14
    layers: tuple[QuantizedLayer, ...]  # MLP
    proto_in: np.ndarray | None  # NNS (P, F, 4) int16 Q14
    proto_out: np.ndarray | None  # NNS (P, O, 4) int16 Q14
    k: int
    n_motion: int = 0  # NNS with motion: one feature per input sensor after the F orientation features

    @property
    def n_features(self) -> int:
        """Orientation feature quaternions (the ``input_ref`` rows)."""
        return int(self.input_ref.shape[0])

    @property
    def n_nns_features(self) -> int:
        """Feature quaternions the NNS compares (``proto_in`` columns): orientation, then motion."""
        return self.n_features + self.n_motion

    @property
    def n_outputs(self) -> int:
        return int(self.output_ref.shape[0])

    @property
    def macs(self) -> int:
        """Multiply-accumulates of the half's learners (both members of a combination)."""
        n = int(sum(layer.weight.size for layer in self.layers))
        if self.proto_in is not None:
            # eq. 1: 4 per feature quaternion and prototype; eq. 2: 4 per output quaternion and neighbour
            n += int(self.proto_in.size + 4 * self.k * self.n_outputs)
        return n


@dataclass(frozen=True)
class IntegerModel:
    kind: str
    config: str
    sensor_segments: tuple[int, ...]  # body segment of each sensor, config order (pelvis first)
    pelvis_inclination: bool
    halves: tuple[IntegerHalf, ...]  # upper, lower
    content_hash: str
    k_max: int
    motion_delta_us: int = 0  # motion Δ in µs (sparsepose.core.motion), 0 without motion
    alpha_q14: int = 0  # mlp+nns: the MLP member's weight α in Q14 (sparsepose.core.combine), 0 otherwise

    @property
    def macs(self) -> int:
        return sum(h.macs for h in self.halves)


def _q14(x: np.ndarray | None, what: str) -> np.ndarray:
    if x is None:
        raise SparseposeError(f"model is missing {what}")
    arr = np.asarray(x, dtype=np.float64)
    if not np.all(np.isfinite(arr)):
        raise SparseposeError(f"model {what} contains non-finite values")
    if np.any(np.abs(arr) > 1.0 + 1e-3):
        raise SparseposeError(f"model {what} has quaternion components outside [-1, 1]")
    return quantize_q14(arr).astype(np.int16)


def integer_model(model, k_max: int = K_MAX_DEFAULT) -> IntegerModel:
    """Quantise a ``PoseModel`` for the firmware; refuses what the firmware cannot run."""
    kind = str(model.kind)
    if kind not in KINDS:
        raise SparseposeError(f"unknown model kind {kind!r}; codegen supports {', '.join(map(repr, KINDS))}")
    segments = tuple(model.config.segments)
    if not segments or segments[0] != "Pelvis":
        raise SparseposeError("the sensor configuration must list the pelvis first")
    sensor_of = {s: i for i, s in enumerate(segments)}
    motion = getattr(model, "motion", None)
    if motion is not None and kind == "mlp":
        raise SparseposeError(f"motion features are supported for nns and {COMBINED} models only, not {kind}")
    if motion is not None and len(segments) > HISTORY_MAX_SENSORS:
        raise SparseposeError(
            f"a model with motion features reads at most {HISTORY_MAX_SENSORS} sensors (the device's stream "
            f"history), not {len(segments)}"
        )
    halves = []
    for name in ("upper", "lower"):
        if name not in model.halves:
            raise SparseposeError(f"model has no {name!r} half")
        hm = model.halves[name]
        lay = hm.layout
        inputs = tuple(lay.inputs)
        if inputs[0] != "Pelvis" or any(s not in sensor_of for s in inputs):
            raise SparseposeError(f"{name} half: inputs {inputs} are not the configuration's sensors, pelvis first")
        n_feat = len(inputs) - 1 + (1 if lay.pelvis_inclination else 0)
        in_ref = _q14(hm.input_ref, f"{name} input_ref")
        out_ref = _q14(hm.output_ref, f"{name} output_ref")
        if in_ref.shape != (n_feat, 4) or out_ref.shape != (len(lay.outputs), 4):
            raise SparseposeError(f"{name} half: reference shapes {in_ref.shape}/{out_ref.shape} do not fit its layout")
        layers: tuple[QuantizedLayer, ...] = ()
        proto_in = proto_out = None
        k = int(getattr(hm, "k", 0) or 0)
        n_motion = len(inputs) if motion is not None and lay.outputs else 0
        if not lay.outputs:
            pass  # nothing to estimate in this half (every segment sensed)
        if lay.outputs and kind in ("mlp", COMBINED):
            layers = tuple(hm.quantized_layers())
            if not layers:
                raise SparseposeError(f"{name} half: an MLP model without layers")
            if layers[0].shape[1] != n_feat * 4 or layers[-1].shape[0] != len(lay.outputs) * 4:
                raise SparseposeError(
                    f"{name} half: layer shapes do not match {n_feat} features / {len(lay.outputs)} outputs"
                )
            for i in range(1, len(layers)):
                if layers[i].shape[1] != layers[i - 1].shape[0]:
                    raise SparseposeError(f"{name} half: layer {i} input size does not match layer {i - 1}")
            try:
                check_accumulator(list(layers), input_max=RANGE_MAX_Q14)
            except SparseposeError as exc:
                raise SparseposeError(f"{name} half: {exc}") from None
        if lay.outputs and kind in ("nns", COMBINED):
            proto_in = _q14(hm.prototype_inputs, f"{name} prototype_inputs")
            proto_out = _q14(hm.prototype_outputs, f"{name} prototype_outputs")
            n_all = n_feat + n_motion
            if proto_in.ndim != 3 or proto_in.shape[1:] != (n_all, 4) or proto_out.shape[1:] != (len(lay.outputs), 4):
                raise SparseposeError(f"{name} half: prototype shapes do not fit its layout")
            if proto_in.shape[0] != proto_out.shape[0] or proto_in.shape[0] < 1 or proto_in.shape[0] > 65535:
                raise SparseposeError(f"{name} half: need 1..65535 prototypes with matching inputs and outputs")
            if n_all > MAX_NNS_FEATURES:
                raise SparseposeError(
                    f"{name} half: {n_all} feature quaternions; the firmware NNS supports at most {MAX_NNS_FEATURES}"
                )
            k = min(k, proto_in.shape[0])
            if k < 1 or k > k_max:
                raise SparseposeError(
                    f"{name} half: k = {k} neighbours is outside 1..K_MAX = {k_max} (codegen --k-max)"
                )
        halves.append(
            IntegerHalf(
                half=name,
                input_sensors=tuple(sensor_of[s] for s in inputs),
                input_segments=tuple(SEGMENT_INDEX[s] for s in inputs),
                output_segments=tuple(SEGMENT_INDEX[s] for s in lay.outputs),
                inclination=bool(lay.pelvis_inclination),
                input_ref=in_ref,
                output_ref=out_ref,
                layers=layers,
                proto_in=proto_in,
                proto_out=proto_out,
                k=k,
                n_motion=n_motion,
            )
        )
    return IntegerModel(
        kind=kind,
        config=str(model.config.name),
        sensor_segments=tuple(SEGMENT_INDEX[s] for s in segments),
        pelvis_inclination=bool(model.pelvis_inclination),
        halves=tuple(halves),
        content_hash=str(model.content_hash),
        k_max=int(k_max),
        motion_delta_us=0 if motion is None else int(motion.delta_us),
        alpha_q14=alpha_q14(model.alpha) if kind == COMBINED else 0,
    )


def features(h: IntegerHalf, sensors: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """(pelvis-relative inputs (N, n_in-1, 4), reference-relative canonical features (N, F, 4))."""
    s = _i64(sensors)
    pelvis = s[:, h.input_sensors[0]]
    others = s[:, list(h.input_sensors[1:])]
    rel = qmul(conj(pelvis)[:, None, :], others)
    feats = rel
    if h.inclination:
        feats = np.concatenate([rel, inclination(pelvis)[:, None, :]], axis=1)
    x = canonical(qmul(conj(h.input_ref)[None], feats))
    return rel, x


def motion_q14(past: np.ndarray, now: np.ndarray) -> np.ndarray:
    """``canonical(past* ⊗ now)`` per sensor, Q14 (the integer ``features.motion_quaternions``)."""
    return canonical(qmul(conj(past), now))


def mlp_half(h: IntegerHalf, x: np.ndarray) -> np.ndarray:
    """Features (N, F, 4) → raw outputs (N, O, 4) int16 Q14 (before normalisation)."""
    a = _i64(x).reshape(x.shape[0], -1)
    for layer in h.layers:
        a = run_layer(layer, a).astype(np.int64)
    return a.reshape(x.shape[0], h.n_outputs, 4)


def nns_distances(h: IntegerHalf, x: np.ndarray) -> np.ndarray:
    """Eq. 1 without the constant 1/S: Σ_s 2*arccos(|dot|) in Q13 radians, (N, P) int64."""
    assert h.proto_in is not None
    pin = _i64(h.proto_in)
    x = _i64(x)
    d = np.zeros((x.shape[0], pin.shape[0]), dtype=np.int64)
    for s in range(pin.shape[1]):
        dot = x[:, s, :] @ pin[:, s, :].T  # exact Q28
        d += angle_q13(np.abs(dot))
    return d


def nns_weights(dsel: np.ndarray) -> np.ndarray:
    """Eq. 3 over the k selected (nearest first) in Q15: ``(u·2**15 + U/2) // U``, u = max - d."""
    dsel = _i64(dsel)
    k = dsel.shape[1]
    u = dsel[:, -1:] - dsel
    total = np.sum(u, axis=1, keepdims=True)
    safe = np.where(total == 0, 1, total)
    w = ((u << np.int64(NNS_WEIGHT_BITS)) + safe // 2) // safe
    uniform = np.full_like(w, (1 << NNS_WEIGHT_BITS) // k)
    return np.where(total == 0, uniform, w)


def nns_half(h: IntegerHalf, x: np.ndarray) -> np.ndarray:
    """Features (N, F, 4) → weighted, sign-aligned prototype average (N, O, 4) Q14 (unnormalised)."""
    assert h.proto_out is not None
    d = nns_distances(h, x)
    # the firmware selects the same set by radix select; the order of the exact sums does not matter
    order = np.argsort(d, axis=1, kind="stable")[:, : h.k]  # ties: lower prototype index first
    dsel = np.take_along_axis(d, order, axis=1)
    w = nns_weights(dsel)
    pout = _i64(h.proto_out)[order]  # (N, k, O, 4)
    dots = np.sum(pout * pout[:, :1], axis=-1, keepdims=True)
    aligned = np.where(dots < 0, -pout, pout)
    acc = np.einsum("nk,nkoc->noc", w, aligned)  # int32 range: Σw ≤ 2**15 + k, |p| ≤ 2**14
    return sat16(round_shift(acc, NNS_WEIGHT_BITS))


def infer(im: IntegerModel, sensors: np.ndarray, past: np.ndarray | None = None) -> np.ndarray:
    """(N, n_sensors, 4) Q14 sensor quaternions → (N, 23, 4) int16 Q14 pelvis-relative pose.

    ``past``: (N, n_sensors, 4) the sensor frames the motion features compare with (a model with
    motion: :func:`.golden_history.infer_stream` gives each frame its stream's), None = ``sensors``
    (zero motion: a stateless INFER, the first frame of a stream).
    """
    s = _i64(sensors)
    if s.ndim != 3 or s.shape[1:] != (len(im.sensor_segments), 4):
        raise SparseposeError(f"sensors must be (N, {len(im.sensor_segments)}, 4), got {s.shape}")
    p = s if past is None else _i64(past)
    if p.shape != s.shape:
        raise SparseposeError(f"past sensors must have the shape of the sensors {s.shape}, got {p.shape}")
    codes = validate(s)
    if np.any(codes != SP_OK):
        bad = int(np.flatnonzero(codes != SP_OK)[0])
        raise SparseposeError(f"frame {bad}: invalid sensor quaternion (firmware error {int(codes[bad])})")
    n = s.shape[0]
    pose = np.zeros((n, NUM_SEGMENTS, 4), dtype=np.int64)
    pose[:, 0, 0] = Q_ONE
    for h in im.halves:
        rel, x = features(h, s)
        for j, seg in enumerate(h.input_segments[1:]):
            pose[:, seg] = canonical(rel[:, j])
        if h.n_outputs == 0:
            continue
        if h.n_motion:
            cols = list(h.input_sensors)
            x = np.concatenate([x, motion_q14(p[:, cols], s[:, cols])], axis=1)
        if im.kind == COMBINED:
            u = golden_combine.combine_q14(mlp_half(h, x[:, : h.n_features]), nns_half(h, x), im.alpha_q14)
        else:
            u = normalize(mlp_half(h, x) if im.kind == "mlp" else nns_half(h, x))
        out = canonical(qmul(_i64(h.output_ref)[None], u))
        pose[:, list(h.output_segments)] = out
    return pose.astype(np.int16)


def sensors_from_world(im: IntegerModel, world: np.ndarray) -> np.ndarray:
    """Float world orientations (N, 23, 4) or (N, n_sensors, 4) → Q14 sensor input (N, n_sensors, 4)."""
    w = np.asarray(world, dtype=np.float64)
    if w.shape[-2] == NUM_SEGMENTS and len(im.sensor_segments) != NUM_SEGMENTS:
        w = w[:, list(im.sensor_segments)]
    norm = np.linalg.norm(w, axis=-1, keepdims=True)
    return quantize_q14(w / np.maximum(norm, 1e-12)).astype(np.int16)


def angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Rotation angle between two sets of quaternions (degrees, double-cover aware; analysis only)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    a = a / np.maximum(np.linalg.norm(a, axis=-1, keepdims=True), 1e-12)
    b = b / np.maximum(np.linalg.norm(b, axis=-1, keepdims=True), 1e-12)
    dot = np.clip(np.abs(np.sum(a * b, axis=-1)), 0.0, 1.0)
    return np.degrees(2.0 * np.arccos(dot))


__all__ = [
    "IntegerHalf",
    "IntegerModel",
    "integer_model",
    "infer",
    "validate",
    "angle_q13",
    "angle_table",
    "qmul",
    "normalize",
    "inclination",
    "isqrt",
]
