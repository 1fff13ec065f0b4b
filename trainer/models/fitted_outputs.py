"""Prototype outputs fitted to the database by regularised least squares (the NNS's eq. 2 table).

A pruned NNS answers a query with eq. 2, the eq. 3-weighted average of its k nearest prototypes'
outputs. With each prototype's output the mean of its k-means cluster (:mod:`.prototypes`) that
average blurs: k = 20 neighbours of a pose reach into the clusters around it, so every answer is
pulled towards the poses around it, and the answer to a pose at the edge of the database towards
its centre. The answers are linear in the outputs, so the outputs that make eq. 2 reproduce the
database best are a least-squares solution. For the database frames ``x_i`` with targets ``y_i``
(per output segment a unit quaternion in the output reference, sign-aligned to the nearest
prototype's output), ``W`` the (N, P) matrix of their eq. 3 weights over their k nearest prototypes
(each row sums to one), and ``P0`` the cluster means::

    P* = argmin_P ||W P − Y||² + λ · m · ||P − P0||²,   m = trace(WᵀW) / P
       = (WᵀW + λ m I)⁻¹ (WᵀY + λ m P0)

``λ`` (``ridge``) pulls prototypes that few frames reach towards their cluster's mean (λ → ∞ gives
the cluster means back); each row is then normalised to a unit quaternion per segment, since the
model format stores unit quaternions and eq. 2 normalises the blend anyway, and rotated back to at
most ``MAX_MOVE_DEG`` from its cluster's mean: eq. 2 aligns signs to the nearest prototype, so the
outputs of prototypes that are neighbours must stay within a hemisphere of each other, or a near tie
of the two nearest (float against Q14) changes the answer by tens of degrees. ``select_ridge``
chooses λ on held-out training subjects (``--nns-fit-ridge auto``). Optionally (``smooth`` μ, research)
the fit also matches the recording's change between consecutive database frames. Only the table's values
change: the prototypes, k, eqs. 1–3 and the firmware stay as they are. **Why**: the blur is a
systematic error of every answer (the mean pose is what a wide average tends to); fitting removes
the part of it the database shows. docs/results/beyond-paper.md section 13 measures it on unseen
people, with λ chosen inside the training subjects.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence

import numpy as np

from sparsepose.core import nns
from sparsepose.core import quaternion as qt
from sparsepose.core.errors import SparseposeError


def neighbour_weights(features: np.ndarray, proto_in: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Eq. 1 k nearest prototypes of each database frame and their eq. 3 weights: (N, k) each."""
    db = nns.database(np.asarray(proto_in, dtype=np.float32))
    idx, dist = nns.knn(np.asarray(features, dtype=np.float32), db, min(int(k), len(proto_in)))
    return idx, nns.eq3_weights(dist)


def gram(idx: np.ndarray, w: np.ndarray, p: int) -> np.ndarray:
    """WᵀW (p, p) of the sparse weight matrix given as neighbour indices and weights (N, k)."""
    k = idx.shape[1]
    rows = np.repeat(idx, k, axis=1).ravel()
    cols = np.tile(idx, (1, k)).ravel()
    vals = (w[:, :, None] * w[:, None, :]).ravel()
    return np.bincount(rows * p + cols, weights=vals, minlength=p * p).reshape(p, p)


def fit(
    features: np.ndarray,
    targets: np.ndarray,
    proto_in: np.ndarray,
    proto_out: np.ndarray,
    k: int,
    ridge: float,
    pairs: np.ndarray | None = None,
    smooth: float = 0.0,
    max_move_deg: float | None = None,
) -> tuple[np.ndarray, dict]:
    """Fitted outputs (P, O, 4), unit per segment, for database ``features`` (N, S, 4) / ``targets``
    (N, O, 4) and prototypes ``proto_in`` (P, S, 4) with cluster-mean outputs ``proto_out`` (P, O, 4)."""
    if not np.isfinite(ridge) or ridge <= 0:
        raise SparseposeError(f"the output fit's ridge λ must be a positive number, not {ridge}")
    p, n_out = proto_out.shape[0], proto_out.shape[1]
    if n_out == 0 or p < 2:
        return np.asarray(proto_out, np.float32), {"note": "nothing to fit"}
    idx, w = neighbour_weights(features, proto_in, k)
    p0 = np.asarray(proto_out, dtype=np.float64)
    y = np.asarray(targets, dtype=np.float64)
    nearest = p0[idx[:, 0]]  # (N, O, 4)
    y = np.where((y * nearest).sum(axis=-1, keepdims=True) < 0, -y, y)
    a = gram(idx, w, p)
    b = np.zeros((p, n_out * 4))
    np.add.at(b, idx.ravel(), (w[:, :, None] * y.reshape(len(y), 1, -1)).reshape(-1, n_out * 4))
    if smooth > 0 and pairs is not None and len(pairs):
        # the answers' change between consecutive frames should be the recording's: + μ ||D W P − D Y||²
        i, j = pairs[:, 0], pairs[:, 1]
        d_idx = np.concatenate([idx[j], idx[i]], axis=1)
        d_w = np.concatenate([w[j], -w[i]], axis=1)
        scale = smooth * len(idx) / len(pairs)
        a += scale * gram(d_idx, d_w, p)
        dy = (y[j] - y[i]).reshape(len(pairs), 1, -1)
        np.add.at(b, d_idx.ravel(), scale * (d_w[:, :, None] * dy).reshape(-1, n_out * 4))
    m = float(np.trace(a)) / p
    a[np.diag_indices(p)] += ridge * m
    b += ridge * m * p0.reshape(p, -1)
    fitted = np.linalg.solve(a, b).reshape(p, n_out, 4)
    fitted = fitted / np.linalg.norm(fitted, axis=-1, keepdims=True)
    if max_move_deg is not None:
        fitted = _limit_move(fitted, p0, np.radians(max_move_deg))
    fitted = qt.canonical(fitted)
    moved = np.degrees(2 * np.arccos(np.clip(np.abs((fitted * p0).sum(axis=-1)), 0.0, 1.0)))
    info = {"ridge": float(ridge), "mean_moved_deg": float(moved.mean()), "max_moved_deg": float(moved.max())}
    return fitted.astype(np.float32), info


def _limit_move(fitted: np.ndarray, means: np.ndarray, limit_rad: float) -> np.ndarray:
    """Each fitted output rotated back towards its cluster mean until at most ``limit_rad`` from it."""
    dot = (fitted * means).sum(axis=-1, keepdims=True)
    fitted = np.where(dot < 0, -fitted, fitted)
    angle = 2 * np.arccos(np.clip(np.abs(dot), 0.0, 1.0))
    t = np.where(angle > limit_rad, limit_rad / np.maximum(angle, 1e-12), 1.0)
    return qt.slerp(means, fitted, t[..., 0])


#: How far (degrees) the learners let a fitted output move from its cluster's mean (``max_move_deg``).
MAX_MOVE_DEG = 25.0

#: The ridge values ``select_ridge`` chooses among (``--nns-fit-ridge auto``).
RIDGE_GRID = (0.1, 0.3, 1.0, 3.0)
#: Subject groups of the inner folds (each held out in turn).
INNER_GROUPS = 3


def held_out_error_deg(pred: np.ndarray, targets: np.ndarray) -> float:
    """Mean angle (degrees) between predicted and target output quaternions."""
    dots = np.abs((np.asarray(pred) * np.asarray(targets)).sum(axis=-1)).clip(0.0, 1.0)
    return float(np.degrees(2 * np.arccos(dots)).mean())


def select_ridge(
    features: np.ndarray,
    targets: np.ndarray,
    subject: np.ndarray,
    k: int,
    build: Callable[[np.ndarray, np.ndarray], tuple[np.ndarray, np.ndarray]],
    grid: Sequence[float] = RIDGE_GRID,
    max_move_deg: float | None = MAX_MOVE_DEG,
) -> tuple[float, dict]:
    """λ of ``grid`` with the lowest error on held-out subjects: the training subjects in up to
    ``INNER_GROUPS`` groups, each held out in turn; the prototypes (``build(features, targets)`` →
    inputs, cluster-mean outputs) and the fit from the others, the error of eq. 2 on the held-out
    rows (mean output angle). With one subject there is nothing to hold out: ``grid``'s middle value."""
    names = np.unique(subject)
    if len(names) < 2:
        lam = float(sorted(grid)[len(grid) // 2])
        return lam, {"chosen": lam, "note": "one training subject: no inner folds"}
    groups = [names[i::INNER_GROUPS] for i in range(min(INNER_GROUPS, len(names)))]
    errors: dict[float, list[float]] = {lam: [] for lam in grid}
    counts = []
    for g in groups:
        held = np.isin(subject, g)
        pin, pout = build(features[~held], targets[~held])
        kk = min(int(k), len(pin))
        db = nns.as_database(pin)
        for lam in grid:
            fitted, _ = fit(features[~held], targets[~held], pin, pout, kk, lam, max_move_deg=max_move_deg)
            errors[lam].append(held_out_error_deg(nns.predict(features[held], db, fitted, kk), targets[held]))
        counts.append(int(held.sum()))
    pooled = {lam: float(np.average(e, weights=counts)) for lam, e in errors.items()}
    chosen = min(pooled, key=lambda lam: pooled[lam])
    info = {"chosen": chosen, "inner_error_deg": {str(lam): round(v, 4) for lam, v in pooled.items()}}
    return float(chosen), info
