"""Exact nearest-neighbour search of the paper (section 2.5, eqs. 1-3), vectorised and chunked.

Eq. 1, the distance between a query's feature quaternions ``q_s`` and database pose ``n``::

    d_n = (1/S) * sum_s 2 * arccos(|w(q_s^-1 ⊗ q_n,s)|)

``w(a^-1 ⊗ b)`` of unit quaternions is their 4-D dot product, and ``|.|`` folds the double cover.
Two search paths, both exact (the k smallest float32 eq. 1 distances, the same neighbours up to ties):

* a large database (at least ``nnsindex.MIN_INDEXED`` poses) is searched through a
  :class:`~.nnsindex.ClusterIndex` built once (k-means clusters, triangle-inequality pruning: only a
  few percent of the poses get a distance), see :func:`database`;
* a small one, or a raw (S, 4, N) array from :func:`as_database`, by a full scan: one matrix-vector
  product per feature on the component-major database, an arccos-free pre-filter (every 16th pose
  gives a threshold T; a pose within T has ``|dot_s| >= cos(T)`` for all s), float32 arccos on the
  candidates and ``np.argpartition``.

Eq. 3, as we read it: the weights are computed over the k selected neighbours only::

    w_n = (max(d) - d_n) / sum_l (max(d) - d_l),   max and sum over the k selected neighbours

(the paper's sum runs to N, but only the k poses enter eq. 2, and weights that sum to one over them
make eq. 2 an average). The farthest selected neighbour gets weight 0; when all k distances are equal
(or k = 1) the weights are uniform. Eq. 2 is then the weighted average of the neighbours' output
quaternions, each sign-aligned to the nearest neighbour's, normalised to unit length.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sparsepose.core.nnsindex import MIN_INDEXED, ClusterIndex

#: Upper bound on the bytes of one (queries x database) float32 block of distances.
CHUNK_BYTES = 64 << 20


def as_database(features: np.ndarray) -> np.ndarray:
    """(N, S, 4) feature quaternions to the search layout (S, 4, N), float32, contiguous."""
    return np.ascontiguousarray(np.transpose(np.asarray(features, dtype=np.float32), (1, 2, 0)))


Database = np.ndarray | ClusterIndex


def database(features: np.ndarray, min_indexed: int = MIN_INDEXED) -> Database:
    """The search structure for (N, S, 4) feature quaternions: a :class:`ClusterIndex` when N is at
    least ``min_indexed``, else the full-scan layout of :func:`as_database`."""
    features = np.asarray(features, dtype=np.float32)
    if features.shape[0] >= min_indexed:
        return ClusterIndex.build(features)
    return as_database(features)


def database_size(db: Database) -> int:
    return db.size if isinstance(db, ClusterIndex) else int(db.shape[2])


def database_features(db: Database) -> int:
    return db.n_features if isinstance(db, ClusterIndex) else int(db.shape[0])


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


def _knn_unsorted(
    query: np.ndarray, db: Database, k: int, chunk_bytes: int = CHUNK_BYTES
) -> tuple[np.ndarray, np.ndarray]:
    """Indices (B, k) and angle sums (B, k) float32 of the k nearest, in no particular order."""
    query = np.asarray(query, dtype=np.float32 if not isinstance(db, ClusterIndex) else np.float64)
    if isinstance(db, ClusterIndex):
        return db.knn(query, k)
    n_feat, n = db.shape[0], database_size(db)
    k = int(min(max(k, 1), n))
    per_chunk = max(1, int(chunk_bytes // max(1, n * 4 * n_feat)))
    idx_out = np.empty((query.shape[0], k), dtype=np.int64)
    sum_out = np.empty((query.shape[0], k), dtype=np.float32)
    for b0 in range(0, query.shape[0], per_chunk):
        qb = query[b0 : b0 + per_chunk]
        dots = []
        for s in range(n_feat):
            d = np.matmul(qb[:, s, :], db[s])  # (B, N)
            np.abs(d, out=d)
            dots.append(d)
        if n < max(32 * k, 16384):  # small database: all sums at once, one argpartition per chunk
            sums = _sum_arccos(dots)
            if k < n:
                part = np.argpartition(sums, k - 1, axis=1)[:, :k]
            else:
                part = np.broadcast_to(np.arange(n), sums.shape)
            idx_out[b0 : b0 + len(qb)] = part
            sum_out[b0 : b0 + len(qb)] = np.take_along_axis(sums, part, axis=1)
            continue
        for r in range(qb.shape[0]):
            idx_out[b0 + r], sum_out[b0 + r] = _row_knn([x[r] for x in dots], k)
    return idx_out, sum_out


def knn(query: np.ndarray, db: Database, k: int, chunk_bytes: int = CHUNK_BYTES) -> tuple[np.ndarray, np.ndarray]:
    """Indices (B, k) and eq. 1 distances (B, k) of the k nearest poses, nearest first."""
    idx, sums = _knn_unsorted(query, db, k, chunk_bytes)
    order = np.argsort(sums, axis=1, kind="stable")
    scale = np.float32(2.0 / database_features(db))
    return np.take_along_axis(idx, order, axis=1), np.take_along_axis(sums, order, axis=1) * scale


def eq3_weights(d: np.ndarray) -> np.ndarray:
    """Eq. 3 over the k selected neighbours (last axis); uniform where all distances are equal."""
    d = np.asarray(d, dtype=np.float64)
    gap = d.max(axis=-1, keepdims=True) - d
    total = gap.sum(axis=-1, keepdims=True)
    ok = total > 0
    if ok.all():
        return gap / total
    return np.where(ok, gap / np.where(ok, total, 1.0), 1.0 / d.shape[-1])


def _eq3_unnormalised(d: np.ndarray) -> np.ndarray:
    """Eq. 3 up to the positive factor per query that eq. 2's normalisation removes: max(d) - d_n
    (plus 1e-30, which makes all-equal distances uniform weights and changes nothing else)."""
    gap = d.max(axis=-1, keepdims=True) - d
    gap += 1e-30
    return gap


#: Spread sum below which no sign flips are possible (pi/2 with a margin for float32 rounding).
_SAFE_SPREAD = float(np.pi / 2 - 1e-3)


@dataclass
class OutputTable:
    """NNS outputs prepared for eq. 2: rows (N, 4 O) float32 and, per row, the largest angle on the
    unit-quaternion sphere of its outputs from the identity, ``max_o arccos(w_o)``. Two outputs
    within pi/2 together have a positive dot product, so a query whose neighbours all stay within
    pi/2 of its nearest one needs no sign alignment (outputs are relative to a reference pose, so
    that is nearly every query)."""

    rows: np.ndarray
    spread: np.ndarray
    safe: np.ndarray  # spread < pi/4 (with margin): no two such rows can have a sign flip

    @classmethod
    def of(cls, outputs: np.ndarray) -> OutputTable:
        out = np.asarray(outputs, dtype=np.float32)
        rows = np.ascontiguousarray(out.reshape(out.shape[0], -1))
        spread = np.arccos(np.clip(out[..., 0], -1.0, 1.0)).max(axis=-1) if out.shape[1] else np.zeros(len(out))
        return cls(rows, spread.astype(np.float32), spread < _SAFE_SPREAD / 2)

    @property
    def n_out(self) -> int:
        return self.rows.shape[1] // 4


def weighted_pose(
    outputs: np.ndarray | OutputTable, idx: np.ndarray, weights: np.ndarray, nearest: np.ndarray | None = None
) -> np.ndarray:
    """Eq. 2: per query, the weighted sign-aligned average of the neighbours' outputs, normalised.

    ``outputs``: (N, O, 4) or an :class:`OutputTable`; ``idx``/``weights``: (B, k); the signs are
    aligned to the nearest neighbour's outputs, ``idx[:, 0]`` unless ``nearest`` (B,) gives its
    column. Returns (B, O, 4) float64.

    Computed (float32, summed by BLAS) as the plain weighted sum, one matrix-vector product per
    query, corrected for the neighbours whose sign flips, which are few.
    """
    table = outputs if isinstance(outputs, OutputTable) else None
    if table is None:
        out = np.asarray(outputs)
        n_out = out.shape[1]
        flat = out.reshape(out.shape[0], 4 * n_out)
    else:
        n_out, flat = table.n_out, table.rows
    idx = np.asarray(idx)
    b, k = idx.shape
    neigh = flat.take(idx, axis=0)  # (B, k, 4 O)
    col = np.zeros(b, dtype=np.int64) if nearest is None else np.asarray(nearest, dtype=np.int64)
    w = np.asarray(weights, dtype=neigh.dtype)
    if b == 1:
        avg = np.matmul(w[0], neigh[0]).astype(np.float64).reshape(1, n_out, 4)
        if table is None:
            check = True
        elif table.safe.take(idx[0]).all():
            check = False
        else:
            spread = table.spread.take(idx[0])
            check = float(spread.max()) + float(spread[col[0]]) >= _SAFE_SPREAD
    else:
        avg = np.matmul(w[:, None, :], neigh)[:, 0].astype(np.float64).reshape(b, n_out, 4)
        if table is None:
            check = True
        else:
            spread = table.spread.take(idx)
            check = bool((spread.max(axis=1) + spread[np.arange(b), col] >= _SAFE_SPREAD).any())
    if check:
        rows = np.arange(4 * n_out)
        ref = np.zeros((b, 4 * n_out, n_out), dtype=neigh.dtype)
        ref[:, rows, rows // 4] = neigh[np.arange(b), col]
        flip = np.matmul(neigh, ref) < 0  # (B, k, O): dot with the nearest neighbour's output < 0
        if flip.any():
            bb, kk, oo = np.nonzero(flip)
            np.add.at(avg, (bb, oo), -2.0 * w[bb, kk, None] * neigh.reshape(b, k, n_out, 4)[bb, kk, oo])
    # A degenerate (zero) average cannot happen with aligned signs unless all weights are zero.
    avg /= np.sqrt(np.square(avg).sum(axis=-1, keepdims=True))
    return avg


def predict(query: np.ndarray, db: Database, outputs: np.ndarray, k: int) -> np.ndarray:
    """Eqs. 1-3 for queries (B, S, 4): (B, O, 4) unit quaternions (in the outputs' frame)."""
    query = np.asarray(query)
    k_eff = min(max(int(k), 1), outputs.shape[0])
    step = max(1, CHUNK_BYTES // (k_eff * outputs[0].size * 8))
    if isinstance(db, ClusterIndex):  # neighbours as index rows, outputs in the index's order
        outputs = db.in_order(outputs, OutputTable.of)
    out = None
    for b0 in range(0, query.shape[0], step):
        qb = query[b0 : b0 + step]
        if isinstance(db, ClusterIndex) and len(qb) == 1:
            rows, sums, _ = db.query_rows(qb[0], k)
            idx, sums = rows[None], sums[None]
        elif isinstance(db, ClusterIndex):
            idx, sums = db.knn(qb, k, stored_rows=True)
        else:
            idx, sums = _knn_unsorted(qb, db, k)
        pose = weighted_pose(outputs, idx, _eq3_unnormalised(sums), sums.argmin(axis=1))
        if out is None and b0 + step >= query.shape[0]:
            return pose
        if out is None:
            out = np.empty((query.shape[0],) + pose.shape[1:])
        out[b0 : b0 + step] = pose
    assert out is not None
    return out
