"""Exact nearest-neighbour search of the paper (section 2.5, eqs. 1-3), vectorised and chunked.

Eq. 1, the distance between a query's feature quaternions ``q_s`` and database pose ``n``::

    d_n = (1/S) * sum_s 2 * arccos(|w(q_s^-1 ⊗ q_n,s)|)

``w(a^-1 ⊗ b)`` of unit quaternions is their 4-D dot product, so ``|w|`` for all ``N`` poses is one
matrix-vector product per feature on a database stored component-major as (S, 4, N) float32 (each
component a contiguous row, which BLAS streams fastest); ``|.|`` folds the double cover. The k
nearest, exactly, without arccos on the whole database: the eq. 1 sums of every 16th pose give a
threshold T; every pose within T passes the per-feature test ``|dot_s| >= cos(T)``; arccos runs (in
float32) on those candidates only and ``np.argpartition`` picks the k nearest among them (see
:func:`_row_knn` for why this is exact); no full sort anywhere.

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
    """(N, S, 4) feature quaternions to the search layout (S, 4, N), float32, contiguous."""
    return np.ascontiguousarray(np.transpose(np.asarray(features, dtype=np.float32), (1, 2, 0)))


def database_size(db: np.ndarray) -> int:
    return int(db.shape[2])


def angle_sums(query: np.ndarray, db: np.ndarray) -> np.ndarray:
    """``sum_s arccos(|<q_s, q_n,s>|)`` for queries (B, S, 4) against db (S, 4, N): (B, N) float32.

    Eq. 1's distance is ``2 / S`` times this; the ranking does not need the factor.
    """
    query = np.asarray(query, dtype=np.float32)
    out = None
    tmp = None
    for s in range(db.shape[0]):
        dot = np.matmul(query[:, s, :], db[s], out=tmp)  # (B, N)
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
    """Eq. 1 distances (radians) of queries (B, S, 4) to every database pose of db (S, 4, N)."""
    return angle_sums(query, db) * np.float32(2.0 / db.shape[0])


SUBSAMPLE = 16


def smallest(values: np.ndarray, k: int) -> np.ndarray:
    """Indices of the k smallest entries of a 1-D array (unordered), exactly.

    A threshold is taken from every 16th entry (its ``2k/16``-th smallest, so about 2k entries fall
    below it); if at least k entries are at or below it, the k smallest are all among them and one
    small ``argpartition`` finishes. Otherwise a full ``argpartition``.
    """
    n = values.shape[0]
    if k >= n:
        return np.arange(n)
    if n >= 32 * k:
        sub = values[::SUBSAMPLE]
        rank = min(len(sub) - 1, (2 * k) // SUBSAMPLE + 1)
        threshold = np.partition(sub, rank)[rank]
        cand = np.flatnonzero(values <= threshold)
        if len(cand) >= k:
            return cand[np.argpartition(values[cand], k - 1)[:k]]
    return np.argpartition(values, k - 1)[:k]


def _sum_arccos(dots: list[np.ndarray]) -> np.ndarray:
    out = np.arccos(np.minimum(dots[0], 1.0))
    for d in dots[1:]:
        out += np.arccos(np.minimum(d, 1.0))
    return out


def _row_knn(dots: list[np.ndarray], k: int) -> tuple[np.ndarray, np.ndarray]:
    """k smallest angle sums of one query given its per-feature |dot| rows (each (N,) float32).

    Exact, with arccos on a small candidate set: the angle sums of every 16th pose give a threshold
    T (about 1.5k poses fall below it). A pose whose sum is at most T has every single term at most T,
    so ``|dot_s| >= cos(T)`` for all s — a test without arccos. The candidates passing it contain
    every pose with sum <= T; if at least k of them are <= T, the k nearest are among them.
    """
    n = dots[0].shape[0]
    if n >= 32 * k:
        sub = _sum_arccos([d[::SUBSAMPLE] for d in dots])
        rank = min(len(sub) - 1, (3 * k) // (2 * SUBSAMPLE) + 1)
        threshold = float(np.partition(sub, rank)[rank])
        if threshold < np.pi / 2:
            # a little slack so that float32 rounding can only add candidates, never drop one
            c = np.float32(np.cos(threshold * (1 + 1e-5) + 1e-5))
            mask = dots[0] >= c
            for d in dots[1:]:
                mask &= d >= c
            cand = np.flatnonzero(mask)
            sums = _sum_arccos([d[cand] for d in dots]) if len(cand) <= n // 4 else None
            if sums is not None and np.count_nonzero(sums <= threshold) >= k:
                part = np.argpartition(sums, k - 1)[:k]
                return cand[part], sums[part]
    sums = _sum_arccos(dots)
    part = smallest(sums, k)
    return part, sums[part]


def knn(query: np.ndarray, db: np.ndarray, k: int, chunk_bytes: int = CHUNK_BYTES) -> tuple[np.ndarray, np.ndarray]:
    """Indices (B, k) and eq. 1 distances (B, k) of the k nearest poses, nearest first."""
    query = np.asarray(query, dtype=np.float32)
    n_feat, n = db.shape[0], database_size(db)
    k = int(min(max(k, 1), n))
    per_chunk = max(1, int(chunk_bytes // max(1, n * 4 * n_feat)))
    idx_out = np.empty((query.shape[0], k), dtype=np.int64)
    dist_out = np.empty((query.shape[0], k), dtype=np.float32)
    scale = np.float32(2.0 / n_feat)
    for b0 in range(0, query.shape[0], per_chunk):
        qb = query[b0 : b0 + per_chunk]
        dots = []
        for s in range(n_feat):
            d = np.matmul(qb[:, s, :], db[s])  # (B, N)
            np.abs(d, out=d)
            dots.append(d)
        if n < max(32 * k, 16384):  # small database: all sums at once, one argpartition per chunk
            sums = _sum_arccos(dots)
            part = np.argpartition(sums, k - 1, axis=1)[:, :k] if k < n else np.broadcast_to(np.arange(n), sums.shape)
            d = np.take_along_axis(sums, part, axis=1)
            order = np.argsort(d, axis=1, kind="stable")
            idx_out[b0 : b0 + len(qb)] = np.take_along_axis(part, order, axis=1)
            dist_out[b0 : b0 + len(qb)] = np.take_along_axis(d, order, axis=1) * scale
            continue
        for r in range(qb.shape[0]):
            part, d = _row_knn([x[r] for x in dots], k)
            order = np.argsort(d, kind="stable")
            idx_out[b0 + r] = part[order]
            dist_out[b0 + r] = d[order] * scale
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
    neigh = np.asarray(outputs)[idx].astype(np.float64)  # (B, k, O, 4)
    signs = np.where(np.einsum("bkoc,boc->bko", neigh, neigh[:, 0]) < 0, -1.0, 1.0)
    avg = np.einsum("bko,bkoc->boc", signs * weights[:, :, None], neigh)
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
