"""Exact nearest-neighbour search of the paper (section 2.5, eqs. 1-3), vectorised and chunked.

Eq. 1, the distance between a query's feature quaternions ``q_s`` and database pose ``n``::

    d_n = (1/S) * sum_s 2 * arccos(|w(q_s^-1 ⊗ q_n,s)|)

``w(a^-1 ⊗ b)`` of unit quaternions is their 4-D dot product, so ``|w|`` for all ``N`` poses is one
matrix product per feature on a database stored as (S, N, 4) float32; ``|.|`` folds the double cover.
The k nearest come from ``np.argpartition`` (no full sort).

Eq. 3, as we read it: the weights are computed over the k selected neighbours only::

    w_n = (max(d) - d_n) / sum_l (max(d) - d_l),   max and sum over the k selected neighbours

(the paper's sum runs to N, but only the k poses enter eq. 2, and weights that sum to one over them
make eq. 2 an average). The farthest selected neighbour gets weight 0; when all k distances are equal
(or k = 1) the weights are uniform. Eq. 2 is then the weighted average of the neighbours' output
quaternions, each sign-aligned to the nearest neighbour's, normalised to unit length.
"""

from __future__ import annotations

import numpy as np

from .. import quaternion as qt

#: Upper bound on the bytes of one (queries x database) float32 block of distances.
CHUNK_BYTES = 64 << 20


def as_database(features: np.ndarray) -> np.ndarray:
    """(N, S, 4) feature quaternions to the search layout (S, N, 4), float32, contiguous."""
    return np.ascontiguousarray(np.transpose(np.asarray(features, dtype=np.float32), (1, 0, 2)))


def angle_sums(query: np.ndarray, db: np.ndarray) -> np.ndarray:
    """``sum_s arccos(|<q_s, q_n,s>|)`` for queries (B, S, 4) against db (S, N, 4): (B, N) float32.

    Eq. 1's distance is ``2 / S`` times this; the ranking does not need the factor.
    """
    query = np.asarray(query, dtype=np.float32)
    out = None
    tmp = None
    for s in range(db.shape[0]):
        dot = np.matmul(query[:, s, :], db[s].T, out=tmp)  # (B, N)
        tmp = dot
        np.abs(dot, out=dot)
        np.minimum(dot, 1.0, out=dot)
        if out is None:
            out = np.arccos(dot)
        else:
            out += np.arccos(dot)
    assert out is not None
    return out


def eq1_distance(query: np.ndarray, db: np.ndarray) -> np.ndarray:
    """Eq. 1 distances (radians) of queries (B, S, 4) to every database pose of db (S, N, 4)."""
    return angle_sums(query, db) * np.float32(2.0 / db.shape[0])


def knn(query: np.ndarray, db: np.ndarray, k: int, chunk_bytes: int = CHUNK_BYTES) -> tuple[np.ndarray, np.ndarray]:
    """Indices (B, k) and eq. 1 distances (B, k) of the k nearest poses, nearest first."""
    query = np.asarray(query, dtype=np.float32)
    n = db.shape[1]
    k = int(min(max(k, 1), n))
    per_chunk = max(1, int(chunk_bytes // max(1, n * 4)))
    idx_out = np.empty((query.shape[0], k), dtype=np.int64)
    dist_out = np.empty((query.shape[0], k), dtype=np.float32)
    scale = np.float32(2.0 / db.shape[0])
    for b0 in range(0, query.shape[0], per_chunk):
        sums = angle_sums(query[b0 : b0 + per_chunk], db)
        if k < n:
            part = np.argpartition(sums, k - 1, axis=1)[:, :k]
        else:
            part = np.broadcast_to(np.arange(n), (sums.shape[0], n))
        d = np.take_along_axis(sums, part, axis=1)
        order = np.argsort(d, axis=1, kind="stable")
        idx_out[b0 : b0 + per_chunk] = np.take_along_axis(part, order, axis=1)
        dist_out[b0 : b0 + per_chunk] = np.take_along_axis(d, order, axis=1) * scale
    return idx_out, dist_out


def eq3_weights(d: np.ndarray) -> np.ndarray:
    """Eq. 3 over the k selected neighbours (last axis); uniform where all distances are equal."""
    d = np.asarray(d, dtype=np.float64)
    gap = d.max(axis=-1, keepdims=True) - d
    total = gap.sum(axis=-1, keepdims=True)
    uniform = np.full_like(d, 1.0 / d.shape[-1])
    with np.errstate(invalid="ignore", divide="ignore"):
        w = np.where(total > 0, gap / np.where(total > 0, total, 1.0), uniform)
    return w


def weighted_pose(outputs: np.ndarray, idx: np.ndarray, weights: np.ndarray) -> np.ndarray:
    """Eq. 2: per query, the weighted sign-aligned average of the neighbours' outputs, normalised.

    ``outputs``: (N, O, 4); ``idx``/``weights``: (B, k), nearest first. Returns (B, O, 4).
    """
    neigh = np.asarray(outputs, dtype=np.float64)[idx]  # (B, k, O, 4)
    neigh = qt.align_signs(neigh, neigh[:, :1])
    avg = np.einsum("bk,bkoc->boc", weights, neigh)
    # A degenerate (zero) average cannot happen with aligned signs unless all weights are zero.
    return qt.normalize(avg)


def predict(query: np.ndarray, db: np.ndarray, outputs: np.ndarray, k: int) -> np.ndarray:
    """Eqs. 1-3 for queries (B, S, 4): (B, O, 4) unit quaternions (in the outputs' frame)."""
    out = np.empty((query.shape[0],) + outputs.shape[1:], dtype=np.float64)
    k_eff = min(max(int(k), 1), outputs.shape[0])
    step = max(1, int(CHUNK_BYTES // (k_eff * int(np.prod(outputs.shape[1:])) * 8)))
    for b0 in range(0, query.shape[0], step):
        idx, d = knn(query[b0 : b0 + step], db, k)
        out[b0 : b0 + step] = weighted_pose(outputs, idx, eq3_weights(d))
    return out
