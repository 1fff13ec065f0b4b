"""Combining learners: the averaging rule for output quaternions and the flash the members need.

Two or more learners (an MLP and an NNS, or MLPs trained with different seeds) each predict every
output segment's quaternion. Their combination, per frame and segment, is the sign-aligned weighted
average, normalised::

    s_i = sign(⟨q_1, q_i⟩)   (s_1 = 1; a zero dot product counts as +1)
    q   = Σ_i w_i s_i q_i / ‖Σ_i w_i s_i q_i‖

q and −q are the same rotation, so each member is first flipped to the hemisphere of the first
member's quaternion; for two members with weights (α, 1 − α) this is
``α·q_mlp + (1 − α)·q_nns`` with ``q_nns`` flipped towards ``q_mlp``. The normalised sum is the chordal
(L2) mean of unit quaternions, the rotation closest to the weighted average of the members' rotation
matrices; for members a few degrees apart it is within a small fraction of a degree of the geodesic
mean and needs no iteration, so a microcontroller computes it with a handful of multiply-adds and one
inverse square root per segment. Members with weight 0 are left out, so that α = 1 returns the first
member's quaternions unchanged. After the sign alignment the sum's dot product with the first
member is ``w_1 + Σ w_i |⟨q_1, q_i⟩| > 0``, so unit quaternions never cancel.

Because the models' outputs are rotated back from their reference pose by a fixed unit quaternion
(``q = r ⊗ y``, linear and norm-preserving, the same ``r`` for every member trained on the same
frames), averaging the pelvis-relative outputs equals averaging the networks' raw outputs and then
rotating: the device may average either.

Flash: :func:`mlp_data_bytes` counts an MLP's parameter arrays as ``codegen`` lays them out (int8
weights padded to multiples of 4 rows and columns, an int32 bias, an int32 multiplier and a uint8
shift per padded output row, the int16 reference quaternions); an NNS's prototype tables are
``weighted_nns.database_bytes``.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sparsepose.core.errors import SparseposeError
from sparsepose.core.model import DenseLayer


def combine(quats: Sequence[np.ndarray], weights: Sequence[float]) -> np.ndarray:
    """The sign-aligned weighted average (module doc) of equally shaped (..., 4) quaternion arrays."""
    if len(quats) == 0 or len(quats) != len(weights):
        raise SparseposeError(f"combine needs one weight per member (got {len(quats)} members, {len(weights)} weights)")
    if any(not (w >= 0 and np.isfinite(w)) for w in weights) or not sum(weights) > 0:
        raise SparseposeError(f"combination weights must be finite, ≥ 0 and not all 0, got {list(weights)}")
    shape = np.shape(quats[0])
    if shape[-1:] != (4,) or any(np.shape(q) != shape for q in quats):
        raise SparseposeError(f"combine needs equally shaped (..., 4) quaternions, got {[np.shape(q) for q in quats]}")
    first = np.asarray(quats[0], dtype=np.float64)
    used = [(np.asarray(q, dtype=np.float64), float(w)) for q, w in zip(quats, weights, strict=True) if w > 0]
    if len(used) == 1:
        return used[0][0].copy()
    total = np.zeros(shape)
    for q, w in used:
        sign = np.where(np.sum(q * first, axis=-1, keepdims=True) < 0, -1.0, 1.0)
        total += w * sign * q
    norm = np.linalg.norm(total, axis=-1, keepdims=True)
    if np.any(norm == 0):
        raise SparseposeError("combined quaternions have zero norm (a zero quaternion among the members)")
    return total / norm


def pad4(n: int) -> int:
    return (n + 3) // 4 * 4


def mlp_data_bytes(layers: Sequence[DenseLayer], n_features: int, n_outputs: int) -> int:
    """Flash of one half's MLP parameters in the firmware's layout (module doc); ``n_features`` and
    ``n_outputs`` are the half's input and output quaternions (the int16 reference poses)."""
    total = 8 * (n_features + n_outputs)
    for layer in layers:
        n_out, n_in = layer.weight.shape
        total += pad4(n_out) * pad4(n_in) + 9 * pad4(n_out)
    return total
