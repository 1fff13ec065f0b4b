"""Building blocks of the synthetic motion generator: channels, joint limits, poses, noise, curves.

A synthetic motion is a (frames, C) array of *channels* in degrees (and m/s, m):

* 66 joint-angle channels, 3 per joint of :data:`body.JOINTS`, in **anatomical** terms (see
  :data:`JOINT_DOFS`: e.g. hip flexion, abduction, internal rotation; positive = flexion,
  abduction, internal rotation on both sides). :data:`ANAT_SIGN` maps them to the convention of
  :func:`kinematics.joint_angles` (raw intrinsic y-x-z angles, left side abduction/rotation negated).
* pelvis pitch (forward tilt), roll and yaw (relative to the walking heading), degrees;
* forward, sideways and upward velocity (m/s, in the heading frame) and ``lift`` (m above the
  ground contact, for flight phases).

Everything here is vectorised numpy; the per-trial arrays are small (one trial at a time).
"""

from __future__ import annotations

import zlib
from collections.abc import Mapping

import numpy as np
from scipy.interpolate import CubicSpline, PchipInterpolator

from sparsepose.core.body import JOINTS, NUM_JOINTS

# -- joints, degrees of freedom and signs ------------------------------------------------------------
#: Joint type of each Xsens joint name (side stripped).
_TYPE = {
    "jL5S1": "spine", "jL4L3": "spine", "jL1T12": "spine", "jT9T8": "spine",
    "jT1C7": "neck", "jC1Head": "head",
    "T4Shoulder": "clav", "Shoulder": "shoulder", "Elbow": "elbow", "Wrist": "wrist",
    "Hip": "hip", "Knee": "knee", "Ankle": "ankle", "BallFoot": "toe",
}  # fmt: skip
#: Anatomical names of the three angles (y, x, z components) of each joint type.
JOINT_DOFS: dict[str, tuple[str, str, str]] = {
    "spine": ("flex", "lat", "twist"),
    "neck": ("flex", "lat", "twist"),
    "head": ("flex", "lat", "twist"),
    "clav": ("tilt", "elev", "protr"),
    "shoulder": ("flex", "abd", "rot"),
    "elbow": ("flex", "carry", "pron"),
    "wrist": ("dev", "flex", "rot"),
    "hip": ("flex", "abd", "rot"),
    "knee": ("flex", "varus", "rot"),
    "ankle": ("dorsi", "inv", "rot"),
    "toe": ("ext", "abd", "rot"),
}
#: anatomical angle * ANAT_SIGN = the angle that ``kinematics.joint_angles`` reports.
_SIGN = {
    "spine": (1, 1, 1), "neck": (1, 1, 1), "head": (1, 1, 1),
    "clav": (1, -1, 1),      # elevation lifts the lateral end: rotation about -x (right side)
    "shoulder": (-1, -1, 1),  # flexion swings the arm forward: rotation about -y
    "elbow": (-1, -1, 1),
    "wrist": (-1, 1, 1),     # palmar flexion moves the hand toward the palm (medially in the N-pose)
    "hip": (-1, -1, 1),
    "knee": (1, 1, 1),       # knee flexion swings the shank back: rotation about +y
    "ankle": (-1, 1, 1),     # dorsiflexion lifts the toes: rotation about -y
    "toe": (-1, 1, 1),
}  # fmt: skip
#: Anatomical ranges (degrees, low, high) per joint type and angle; documented in docs/synthetic_data.md.
_LIMITS_BY_TYPE = {
    "spine": ((-10, 25), (-12, 12), (-12, 12)),
    "neck": ((-35, 40), (-25, 25), (-45, 45)),
    "head": ((-30, 30), (-20, 20), (-35, 35)),
    "clav": ((-10, 10), (-10, 35), (-20, 30)),
    "shoulder": ((-60, 175), (-30, 85), (-90, 80)),
    "elbow": ((0, 150), (-10, 15), (-80, 85)),
    "wrist": ((-25, 35), (-70, 80), (-20, 20)),
    "hip": ((-20, 125), (-25, 45), (-40, 45)),
    "knee": ((0, 150), (-8, 8), (-25, 25)),
    "ankle": ((-50, 35), (-20, 30), (-25, 25)),
    "toe": ((-30, 60), (-5, 5), (-5, 5)),
}


def _joint_type(name: str) -> str:
    return _TYPE.get(name) or _TYPE[name.replace("jRight", "").replace("jLeft", "")]


JOINT_TYPES: tuple[str, ...] = tuple(_joint_type(j) for j in JOINTS)
ANAT_SIGN = np.array([_SIGN[t] for t in JOINT_TYPES], dtype=float)  # (22, 3)
LEFT_JOINT = np.array([j.startswith("jLeft") for j in JOINTS])
RIGHT_JOINT = np.array([j.startswith("jRight") for j in JOINTS])
#: (22, 3, 2) anatomical limits in degrees.
ANAT_LIMITS = np.array([_LIMITS_BY_TYPE[t] for t in JOINT_TYPES], dtype=float)


def joint_limits(degrees: bool = False) -> np.ndarray:
    """(22, 3, 2) low/high limits in the convention of :func:`kinematics.joint_angles` (radians)."""
    a = ANAT_LIMITS * ANAT_SIGN[..., None]
    lim = np.sort(a, axis=-1)
    return lim if degrees else np.deg2rad(lim)


# -- channels ------------------------------------------------------------------------------------------
NJ = NUM_JOINTS * 3
CH_PITCH, CH_ROLL, CH_YAW, CH_VF, CH_VS, CH_VU, CH_LIFT = range(NJ, NJ + 7)
C = NJ + 7
ANGLE_CH = np.arange(NJ + 3)  # joint angles + pelvis pitch/roll/yaw (all degrees)
_JI = {j: i for i, j in enumerate(JOINTS)}
_SHORT = {
    "l5s1": "jL5S1",
    "l4l3": "jL4L3",
    "l1t12": "jL1T12",
    "t9t8": "jT9T8",
    "t1c7": "jT1C7",
    "head": "jC1Head",
}
_SIDED = {"clav": "T4Shoulder", "shoulder": "Shoulder", "elbow": "Elbow", "wrist": "Wrist", "hip": "Hip",
          "knee": "Knee", "ankle": "Ankle", "toe": "BallFoot"}  # fmt: skip
#: Distributed groups: the trunk bends over the four lumbar/thoracic joints, the neck over two.
_GROUPS = {
    "trunk": (("jL5S1", 0.3), ("jL4L3", 0.25), ("jL1T12", 0.25), ("jT9T8", 0.2)),
    "neck": (("jT1C7", 0.55), ("jC1Head", 0.45)),
}
_SPECIAL = {"pelvis.pitch": CH_PITCH, "pelvis.roll": CH_ROLL, "pelvis.yaw": CH_YAW, "v.fwd": CH_VF,
            "v.side": CH_VS, "v.up": CH_VU, "lift": CH_LIFT}  # fmt: skip


def channel(joint: str, dof: int) -> int:
    return 3 * _JI[joint] + dof


def targets(key: str) -> list[tuple[int, float, str]]:
    """Channels addressed by a key: ``[(channel, weight, side)]``, side 'R', 'L' or 'C'.

    Keys: ``"hip.flex"`` (both sides), ``"r_hip.flex"``/``"l_hip.flex"`` (one side),
    ``"trunk.flex"``/``"neck.twist"`` (distributed over the spine), ``"t1c7.flex"``,
    ``"pelvis.pitch"``, ``"v.fwd"``, ``"lift"`` ...
    """
    if key in _SPECIAL:
        return [(_SPECIAL[key], 1.0, "C")]
    joint, dof = key.split(".")
    if joint in _GROUPS:
        t = JOINT_DOFS["spine"].index(dof)
        return [(channel(j, t), w, "C") for j, w in _GROUPS[joint]]
    if joint in _SHORT:
        name = _SHORT[joint]
        return [(channel(name, JOINT_DOFS[_joint_type(name)].index(dof)), 1.0, "C")]
    sides: tuple[str, ...] = ("R", "L")
    if joint[:2] in ("r_", "l_"):
        sides = (joint[0].upper(),)
        joint = joint[2:]
    base = _SIDED[joint]
    out = []
    for s in sides:
        name = ("jRight" if s == "R" else "jLeft") + base
        out.append((channel(name, JOINT_DOFS[_joint_type(name)].index(dof)), 1.0, s))
    return out


def _mirror_perm() -> tuple[np.ndarray, np.ndarray]:
    perm = np.arange(C)
    sign = np.ones(C)
    for i, j in enumerate(JOINTS):
        if j.startswith("jRight") or j.startswith("jLeft"):
            other = j.replace("jRight", "jX").replace("jLeft", "jRight").replace("jX", "jLeft")
            perm[3 * i : 3 * i + 3] = np.arange(3 * _JI[other], 3 * _JI[other] + 3)
        else:  # midline joints: lateral bending and twist change sign
            sign[3 * i + 1] = sign[3 * i + 2] = -1.0
    sign[[CH_ROLL, CH_YAW, CH_VS]] = -1.0
    return perm, sign


_MIRROR_PERM, _MIRROR_SIGN = _mirror_perm()


def mirror(x: np.ndarray) -> np.ndarray:
    """Left-right mirror of channel vectors (..., C)."""
    return x[..., _MIRROR_PERM] * _MIRROR_SIGN


def pose(base: np.ndarray, spec: Mapping[str, float]) -> np.ndarray:
    """A channel vector: ``base`` with the addressed channels set (distributed keys share the value)."""
    v = np.array(base, dtype=float, copy=True)
    for key, val in spec.items():
        for ch, w, _ in targets(key):
            v[ch] = w * val
    return v


# -- smooth noise -----------------------------------------------------------------------------------------
_CR_CACHE: dict[int, np.ndarray] = {}


def _catmull_rom_basis(step: int) -> np.ndarray:
    if step not in _CR_CACHE:
        s = (np.arange(step) / step)[:, None]
        s2, s3 = s * s, s * s * s
        _CR_CACHE[step] = 0.5 * np.hstack([-s + 2 * s2 - s3, 2 - 5 * s2 + 3 * s3, s + 4 * s2 - 3 * s3, -s2 + s3])
    return _CR_CACHE[step]


def smooth_noise(rng: np.random.Generator, n: int, channels: int, rate: float, knot_s: float) -> np.ndarray:
    """Band-limited unit-variance-ish noise (n, channels): Catmull-Rom through random knots.

    Knots are ``knot_s`` seconds apart; blocks of frames between two knots are one small matmul.
    """
    step = max(int(round(knot_s * rate)), 1)
    blocks = -(-n // step) if n > 0 else 0
    k = rng.standard_normal((blocks + 3, channels))
    if n == 0:
        return np.zeros((0, channels))
    win = np.stack([k[0:blocks], k[1 : blocks + 1], k[2 : blocks + 2], k[3 : blocks + 3]], axis=1)  # (b, 4, C)
    out = np.einsum("sf,bfc->bsc", _catmull_rom_basis(step), win, optimize=True)
    return out.reshape(blocks * step, channels)[:n]


def smoothstep(x: np.ndarray) -> np.ndarray:
    x = np.clip(x, 0.0, 1.0)
    return x * x * (3 - 2 * x)


def ramp(x: np.ndarray, rest: np.ndarray, k_in: int, k_out: int | None = None) -> np.ndarray:
    """Blend the first ``k_in`` and last ``k_out`` frames of ``x`` towards the vector ``rest``."""
    n = x.shape[0]
    k_out = k_in if k_out is None else k_out
    w = np.ones(n)
    if k_in > 0:
        w = np.minimum(w, smoothstep(np.arange(n) / max(k_in, 1)))
    if k_out > 0:
        w = np.minimum(w, smoothstep((n - 1 - np.arange(n)) / max(k_out, 1)))
    return rest + w[:, None] * (x - rest)


# -- periodic patterns (harmonics) ---------------------------------------------------------------------------
HARMONICS = 6
_SAMPLES = 128


def _periodic_samples(keys: list[tuple[float, float]]) -> np.ndarray:
    keys = sorted(keys)
    if len(keys) == 1:
        return np.full(_SAMPLES, keys[0][1])
    x = np.array([k[0] for k in keys] + [keys[0][0] + 1.0])
    y = np.array([k[1] for k in keys] + [keys[0][1]])
    cs = CubicSpline(x, y, bc_type="periodic")
    u = keys[0][0] + np.arange(_SAMPLES) / _SAMPLES
    vals = cs(u)
    return np.roll(vals, int(round(keys[0][0] * _SAMPLES)))


class Pattern:
    """A cyclic motion: complex harmonic coefficients (HARMONICS + 1, C) over the phase 0..1.

    ``spec`` maps channel keys to keyframes ``[(phase, value), ...]`` or a constant. In
    ``alternate`` mode a two-sided key (``"hip.flex"``) describes the right side and the left side
    runs half a cycle later; in ``same`` mode both sides move together.
    """

    def __init__(self, name: str, spec: dict, mode: str = "alternate", base: np.ndarray | None = None):
        self.name = name
        self.key = zlib.crc32(name.encode())  # stable seed component
        dc = np.zeros(C) if base is None else np.array(base, dtype=float)
        coef = np.zeros((HARMONICS + 1, C), dtype=complex)
        coef[0] = dc
        k = np.arange(HARMONICS + 1)
        for key, keys in spec.items():
            if not isinstance(keys, (list, tuple)):
                keys = [(0.0, float(keys))]
            spec_f = np.fft.rfft(_periodic_samples(list(keys)))[: HARMONICS + 1] / _SAMPLES
            spec_f[1:] *= 2.0
            for ch, w, side in targets(key):
                c = spec_f * w
                if mode == "alternate" and side == "L" and not key.startswith("l_"):
                    c = c * (-1.0) ** k
                coef[:, ch] = c
        self.coef = coef

    def perturbed(self, rng: np.random.Generator, scale: float = 0.12, extra_deg: float = 1.5) -> np.ndarray:
        """Coefficients with a per-subject style: scaled/phase-shifted harmonics plus small extra ones."""
        c = self.coef.copy()
        n = c.shape
        mult = 1.0 + scale * (rng.standard_normal(n) + 1j * rng.standard_normal(n)) / np.sqrt(2)
        c[1:] *= mult[1:]
        extra = extra_deg * (rng.standard_normal(n) + 1j * rng.standard_normal(n)) / np.arange(1, n[0] + 1)[:, None]
        extra[0] = 0.0
        extra[:, NJ:] = 0.0
        return c + extra


def eval_pattern(coef: np.ndarray, phase: np.ndarray) -> np.ndarray:
    """Values (n, C) of harmonic coefficients (K+1, C) at phases (n,) in cycles."""
    k = np.arange(coef.shape[0])
    arg = 2 * np.pi * phase[:, None] * k[None, :]
    return np.cos(arg) @ coef.real - np.sin(arg) @ coef.imag


# -- keyframe sequences ---------------------------------------------------------------------------------------
def eval_keys(times: np.ndarray, values: np.ndarray, n: int, rate: float) -> np.ndarray:
    """Shape-preserving (PCHIP) interpolation of key poses (k, C) at ``times`` (s) onto n frames.

    The key times are stretched to span the n frames exactly.
    """
    times = np.asarray(times, dtype=float)
    if len(times) == 1 or n <= 1:
        return np.repeat(values[:1], n, axis=0)
    span = (n - 1) / rate
    t = (times - times[0]) * (span / max(times[-1] - times[0], 1e-9))
    f = PchipInterpolator(t, values, axis=0)
    return f(np.arange(n) / rate)
