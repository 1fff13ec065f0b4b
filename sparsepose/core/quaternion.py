"""Vectorised unit-quaternion maths on numpy arrays.

Convention: scalar first, ``(w, x, y, z)``, Hamilton product, active rotations. A quaternion ``q``
of a segment maps segment-local coordinates to the reference frame: ``v_ref = q ⊗ v_local ⊗ q*``.
All functions broadcast over leading axes; the last axis has length 4 (or 3 for vectors).
"""

from __future__ import annotations

import numpy as np

Array = np.ndarray

IDENTITY = np.array([1.0, 0.0, 0.0, 0.0])


def multiply(a: Array, b: Array) -> Array:
    """Hamilton product ``a ⊗ b``."""
    aw, ax, ay, az = np.moveaxis(np.asarray(a), -1, 0)
    bw, bx, by, bz = np.moveaxis(np.asarray(b), -1, 0)
    return np.stack(
        [
            aw * bw - ax * bx - ay * by - az * bz,
            aw * bx + ax * bw + ay * bz - az * by,
            aw * by - ax * bz + ay * bw + az * bx,
            aw * bz + ax * by - ay * bx + az * bw,
        ],
        axis=-1,
    )


def conjugate(q: Array) -> Array:
    """Conjugate, which is the inverse of a unit quaternion."""
    q = np.asarray(q)
    return q * np.array([1.0, -1.0, -1.0, -1.0], dtype=q.dtype if q.dtype.kind == "f" else float)


def relative(a: Array, b: Array) -> Array:
    """``a⁻¹ ⊗ b``: the orientation of ``b`` expressed in the frame of ``a``."""
    return multiply(conjugate(a), b)


def normalize(q: Array, eps: float = 1e-12) -> Array:
    q = np.asarray(q, dtype=float) if np.asarray(q).dtype.kind != "f" else np.asarray(q)
    n = np.linalg.norm(q, axis=-1, keepdims=True)
    return q / np.maximum(n, eps)


def canonical(q: Array) -> Array:
    """Pick the representative with ``w >= 0`` of the double cover ``q ~ -q``."""
    q = np.asarray(q)
    return np.where(q[..., :1] < 0, -q, q)


def align_signs(q: Array, reference: Array) -> Array:
    """Flip each ``q`` so that its dot product with ``reference`` is non-negative."""
    dot = np.sum(np.asarray(q) * np.asarray(reference), axis=-1, keepdims=True)
    return np.where(dot < 0, -q, q)


def from_axis_angle(axis: Array, angle: Array) -> Array:
    axis = np.asarray(axis, dtype=float)
    angle = np.asarray(angle, dtype=float)
    axis = axis / np.maximum(np.linalg.norm(axis, axis=-1, keepdims=True), 1e-12)
    half = 0.5 * angle[..., None]
    return np.concatenate([np.cos(half), np.sin(half) * axis], axis=-1)


def from_rotvec(v: Array) -> Array:
    """Quaternion from a rotation vector (axis times angle in radians)."""
    v = np.asarray(v, dtype=float)
    angle = np.linalg.norm(v, axis=-1)
    half = 0.5 * angle
    # sin(half)/angle with a series near zero so tiny vectors stay exact.
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(angle > 1e-8, np.sin(half) / np.where(angle > 1e-8, angle, 1.0), 0.5 - angle**2 / 48)
    return np.concatenate([np.cos(half)[..., None], v * scale[..., None]], axis=-1)


def to_rotvec(q: Array) -> Array:
    q = canonical(np.asarray(q, dtype=float))
    w = np.clip(q[..., 0], -1.0, 1.0)
    s = np.linalg.norm(q[..., 1:], axis=-1)
    angle = 2.0 * np.arctan2(s, w)
    with np.errstate(invalid="ignore", divide="ignore"):
        scale = np.where(s > 1e-12, angle / np.where(s > 1e-12, s, 1.0), 2.0)
    return q[..., 1:] * scale[..., None]


_AXES = {"x": np.array([1.0, 0, 0]), "y": np.array([0, 1.0, 0]), "z": np.array([0, 0, 1.0])}


def from_euler(seq: str, angles: Array) -> Array:
    """Intrinsic rotations: ``seq='zyx'`` means rotate about z, then the new y, then the new x.

    ``angles[..., i]`` is the angle (radians) about ``seq[i]``. Intrinsic sequences compose as
    ``q = q_0 ⊗ q_1 ⊗ q_2``.
    """
    angles = np.asarray(angles, dtype=float)
    q = None
    for i, axis in enumerate(seq.lower()):
        qi = from_axis_angle(np.broadcast_to(_AXES[axis], angles.shape[:-1] + (3,)), angles[..., i])
        q = qi if q is None else multiply(q, qi)
    assert q is not None
    return q


def to_euler(seq: str, q: Array) -> Array:
    """Inverse of :func:`from_euler` for intrinsic Tait-Bryan sequences (three distinct axes).

    Returns angles in radians; the middle angle lies in [-pi/2, pi/2].
    """
    seq = seq.lower()
    if len(seq) != 3 or len(set(seq)) != 3:
        raise ValueError(f"to_euler supports Tait-Bryan sequences of three distinct axes, not {seq!r}")
    m = to_matrix(q)
    i, j, k = ("xyz".index(c) for c in seq)
    # Sign of the permutation (i, j, k): +1 for cyclic orders.
    sign = 1.0 if (j - i) % 3 == 1 else -1.0
    # For intrinsic i-j-k: R = Ri(a) Rj(b) Rk(c); R[i, k] = sign * sin(b).
    b = np.arcsin(np.clip(sign * m[..., i, k], -1.0, 1.0))
    a = np.arctan2(-sign * m[..., j, k], m[..., k, k])
    c = np.arctan2(-sign * m[..., i, j], m[..., i, i])
    return np.stack([a, b, c], axis=-1)


def to_matrix(q: Array) -> Array:
    q = np.asarray(q, dtype=float)
    w, x, y, z = np.moveaxis(q, -1, 0)
    return np.stack(
        [
            np.stack([1 - 2 * (y * y + z * z), 2 * (x * y - w * z), 2 * (x * z + w * y)], -1),
            np.stack([2 * (x * y + w * z), 1 - 2 * (x * x + z * z), 2 * (y * z - w * x)], -1),
            np.stack([2 * (x * z - w * y), 2 * (y * z + w * x), 1 - 2 * (x * x + y * y)], -1),
        ],
        axis=-2,
    )


def from_matrix(m: Array) -> Array:
    """Rotation matrix to quaternion (Shepperd's method, robust for all angles)."""
    m = np.asarray(m, dtype=float)
    tr = m[..., 0, 0] + m[..., 1, 1] + m[..., 2, 2]
    cands = np.stack(
        [
            np.stack(
                [1 + tr, m[..., 2, 1] - m[..., 1, 2], m[..., 0, 2] - m[..., 2, 0], m[..., 1, 0] - m[..., 0, 1]], -1
            ),
            np.stack(
                [
                    m[..., 2, 1] - m[..., 1, 2],
                    1 + 2 * m[..., 0, 0] - tr,
                    m[..., 0, 1] + m[..., 1, 0],
                    m[..., 0, 2] + m[..., 2, 0],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 0, 2] - m[..., 2, 0],
                    m[..., 0, 1] + m[..., 1, 0],
                    1 + 2 * m[..., 1, 1] - tr,
                    m[..., 1, 2] + m[..., 2, 1],
                ],
                -1,
            ),
            np.stack(
                [
                    m[..., 1, 0] - m[..., 0, 1],
                    m[..., 0, 2] + m[..., 2, 0],
                    m[..., 1, 2] + m[..., 2, 1],
                    1 + 2 * m[..., 2, 2] - tr,
                ],
                -1,
            ),
        ],
        axis=-2,
    )
    diag = np.stack([tr, m[..., 0, 0], m[..., 1, 1], m[..., 2, 2]], -1)
    best = np.argmax(diag, axis=-1)
    q = np.take_along_axis(cands, best[..., None, None], axis=-2)[..., 0, :]
    return canonical(normalize(q))


def rotate(q: Array, v: Array) -> Array:
    """Rotate vectors ``v`` by unit quaternions ``q``."""
    q = np.asarray(q, dtype=float)
    v = np.asarray(v, dtype=float)
    u = q[..., 1:]
    w = q[..., :1]
    t = 2.0 * np.cross(u, v)
    return v + w * t + np.cross(u, t)


def angle(q: Array) -> Array:
    """Rotation angle (radians, in [0, pi]) of unit quaternions, double-cover aware."""
    q = np.asarray(q, dtype=float)
    # atan2 of the vector and scalar parts stays accurate near 0 (arccos of |w| does not) and
    # tolerates slightly non-unit inputs.
    return 2.0 * np.arctan2(np.linalg.norm(q[..., 1:], axis=-1), np.abs(q[..., 0]))


def angle_between(a: Array, b: Array) -> Array:
    """Shortest rotation angle between orientations ``a`` and ``b`` (radians)."""
    return angle(relative(np.asarray(a, dtype=float), np.asarray(b, dtype=float)))


def slerp(a: Array, b: Array, t: Array) -> Array:
    """Spherical linear interpolation along the shorter arc; ``t`` broadcasts against ``a[..., 0]``."""
    a = np.asarray(a, dtype=float)
    b = align_signs(np.asarray(b, dtype=float), a)
    t = np.asarray(t, dtype=float)[..., None]
    dot = np.clip(np.sum(a * b, axis=-1, keepdims=True), -1.0, 1.0)
    theta = np.arccos(dot)
    sin_theta = np.sin(theta)
    small = sin_theta < 1e-6
    safe = np.where(small, 1.0, sin_theta)
    wa = np.where(small, 1.0 - t, np.sin((1.0 - t) * theta) / safe)
    wb = np.where(small, t, np.sin(t * theta) / safe)
    return normalize(wa * a + wb * b)


def heading(q: Array) -> Array:
    """Heading (yaw about the vertical z axis, radians) of orientations in a z-up frame."""
    fwd = rotate(q, np.array([1.0, 0.0, 0.0]))
    return np.arctan2(fwd[..., 1], fwd[..., 0])


def remove_heading(q: Array) -> Array:
    """The inclination part: ``q`` with its heading about world z removed (``q_z(-yaw) ⊗ q``)."""
    yaw = heading(q)
    qz = from_axis_angle(np.broadcast_to(_AXES["z"], yaw.shape + (3,)), -yaw)
    return multiply(qz, q)


def mean(q: Array, weights: Array | None = None, axis: int = 0) -> Array:
    """Weighted average of nearby orientations: sign-align to the first, sum, normalise."""
    q = np.moveaxis(np.asarray(q, dtype=float), axis, 0)
    ref = q[0]
    q = align_signs(q, ref)
    if weights is None:
        s = q.sum(axis=0)
    else:
        w = np.asarray(weights, dtype=float)
        s = np.tensordot(w, q, axes=(0, 0)) if w.ndim == 1 else (w[..., None] * q).sum(axis=0)
    return normalize(s)
