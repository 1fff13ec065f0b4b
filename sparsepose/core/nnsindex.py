"""An exact k-nearest-neighbour index for the eq. 1 distance: clusters and the triangle inequality.

Eq. 1 (up to its factor ``2 / S``) is the angle sum ``d(a, b) = sum_s arccos|<a_s, b_s>|``: each term
is the angle metric of the quaternion projective space (half the geodesic angle of SO(3)), so the
sum is a metric on the product space and the triangle inequality holds.

Build (once per database, ~2 s for 124 000 poses): k-means of the poses under eq. 1
(:mod:`.quatcluster`, on a subsample, then every pose assigned to a near centre; which one only
affects the speed, the radii below make any assignment exact). The poses are stored cluster by cluster, each
cluster sorted by the pose's distance to its centre ``d(p, c)``; each cluster keeps its radius
``r_c = max d(p, c)``.

Query ``q`` with ``k`` neighbours:

1. distances to all centres ``d(q, c)`` (one (S, 4 S) x (4 S, C) product, float32);
2. *estimate*: the clusters with the nearest centres until they hold ``3 k`` poses; exact
   distances of those poses; ``tau`` = their k-th smallest, an upper bound of the true k-th
   distance (typically within a few percent of it);
3. *prune*: a pose ``p`` of cluster ``c`` satisfies ``d(q, p) >= |d(q, c) - d(p, c)|``; so only the
   clusters with ``d(q, c) - r_c <= tau`` are visited, and in each only the contiguous run of poses
   with ``d(q, c) - tau <= d(p, c) <= d(q, c) + tau`` (read from a table of 16 distance bins per
   cluster): a few percent of the database;
4. exact distances of the poses in those runs; the k smallest of those within ``tau`` and of
   step 2's.

Every pose skipped has a distance above ``tau`` (with a slack that covers float32 rounding of the
pose and centre distances), and ``tau`` is already reached by k poses, so the result is the exact k
nearest — the same neighbours as a full scan, up to ties. Pose and centre distances are float32
(as the full scan), the member-to-centre distances of the bounds float64.

Single queries cost a few dozen numpy calls (their overhead, not arithmetic, dominates: the
layouts are chosen so that each step is one call on contiguous data); a batch shares step 1.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field
from typing import Any

import numpy as np

from sparsepose.core import quatcluster

#: Databases smaller than this are searched by a full scan (the index would not pay off).
MIN_INDEXED = 16_384
#: Poses per cluster on average.
POSES_PER_CLUSTER = 64
#: Step 2 gathers this many times k poses from the nearest clusters.
ESTIMATE_FACTOR = 3
#: Distance bins per cluster (the runs of step 3 are read from a table, not binary searches, which
#: touch ~17 cache lines each).
BINS = 16
#: Upper bound on the float32 error of one term ``arccos|dot|`` (a dot product of float32 unit
#: quaternions is off by a few 1e-7, which arccos turns into at most ~8e-4 next to |dot| = 1).
TERM_SLACK = 1e-3


def _ranges(lo: np.ndarray, n: np.ndarray, iota: np.ndarray | None = None) -> np.ndarray:
    """Concatenation of ``arange(lo[i], lo[i] + n[i])`` for all i, without a Python loop (``iota``:
    a long enough ``arange`` to slice instead of making one)."""
    ends = n.cumsum()
    out = (lo - ends + n).repeat(n)
    out += np.arange(len(out)) if iota is None else iota[: len(out)]
    return out


def _row_sums(blocks: tuple[np.ndarray, ...], rows: np.ndarray, qv: np.ndarray) -> np.ndarray:
    """Angle sums (M,) float32 of the stored rows ``rows`` to the query with vectors qv (S, 4 S).

    The rows are stored in blocks of two features (8 floats) and, for odd S, a last block of one
    (4 floats): gathers and matrix-vector products are 2-3x faster on rows of 4 or 8 floats than on
    12 or 16 (numpy's row copy and OpenBLAS's kernels). One product per feature into a (S, M) block,
    then the elementwise steps on it.
    """
    n_feat = qv.shape[0]
    d = np.empty((n_feat, len(rows)), dtype=np.float32)
    s = 0
    for j, block in enumerate(blocks):
        x = block.take(rows, axis=0)
        width = block.shape[1]
        for _ in range(width // 4):
            np.matmul(x, qv[s, 8 * j : 8 * j + width], out=d[s])
            s += 1
    np.abs(d, out=d)
    np.minimum(d, 1.0, out=d)
    np.arccos(d, out=d)
    if n_feat == 2:
        return d[0] + d[1]
    return d[0] if n_feat == 1 else d.sum(axis=0)


def _rows_within(
    blocks: tuple[np.ndarray, ...], rows: np.ndarray, qv: np.ndarray, limit: float
) -> tuple[np.ndarray, np.ndarray]:
    """The stored rows of ``rows`` whose angle sum to the query is at most ``limit``, and those sums.

    Block by block: the sum over the features seen so far only grows, so rows past ``limit`` after a
    block are dropped before the next block is gathered (with three features, two thirds of the
    rows never get their third)."""
    n_feat = qv.shape[0]
    lim = np.float32(limit)
    total = None
    s = 0
    for j, block in enumerate(blocks):
        x = block.take(rows, axis=0)
        width = block.shape[1]
        d = np.empty((width // 4, len(rows)), dtype=np.float32)
        for i in range(width // 4):
            np.matmul(x, qv[s, 8 * j : 8 * j + width], out=d[i])
            s += 1
        np.abs(d, out=d)
        np.minimum(d, 1.0, out=d)
        np.arccos(d, out=d)
        part = d[0] + d[1] if width == 8 else d[0]
        total = part if total is None else total + part
        keep = (total <= lim).nonzero()[0]
        if len(keep) < len(rows):
            rows, total = rows.take(keep), total.take(keep)
    assert total is not None and s == n_feat
    return rows, total


@dataclass
class ClusterIndex:
    """The database (N poses of S feature quaternions) arranged for exact k-NN under eq. 1."""

    rows: tuple[np.ndarray, ...]  # poses in cluster order, float32, in feature blocks: (N, 8) per two
    #                               features (w,x,y,z each), (N, 4) for the last one of an odd S
    order: np.ndarray  # (N,) int64, database index of each stored row
    centres: np.ndarray  # (4 S, C) float32, centre c's unit quaternions feature-major in column c
    centre_rows: np.ndarray  # (C, 4 S) float32, the centres row by row
    start: np.ndarray  # (C + 1,) int64, rows of cluster c are start[c]:start[c + 1]
    counts: np.ndarray  # (C,) int64, start[c + 1] - start[c]
    radius: np.ndarray  # (C,) float64, largest angle sum of a member to its centre
    bins: np.ndarray  # (C * (BINS + 1),) int64: rows of cluster c whose angle sum to the centre lies
    #                   in [b w_c, (b + 1) w_c) are bins[c (BINS + 1) + b]:bins[c (BINS + 1) + b + 1]
    inv_width: np.ndarray  # (C,) float32, 1 / w_c with w_c = radius / BINS
    bin_base: np.ndarray  # (C,) int64, c (BINS + 1): cluster c's first entry in bins
    info: dict = field(default_factory=dict)
    _estimate: dict = field(default_factory=dict, repr=False, compare=False)
    iota: np.ndarray | None = field(default=None, repr=False, compare=False)  # arange(N), for _ranges
    _in_order: list = field(default_factory=list, repr=False, compare=False)

    def __post_init__(self) -> None:
        if self.iota is None:
            self.iota = np.arange(self.size, dtype=np.int64)

    @property
    def n_features(self) -> int:
        return int(self.centre_rows.shape[1] // 4)

    @property
    def size(self) -> int:
        return int(self.rows[0].shape[0])

    @property
    def n_clusters(self) -> int:
        return int(self.centres.shape[1])

    @classmethod
    def build(cls, features: np.ndarray, clusters: int | None = None, seed: int = 0) -> ClusterIndex:
        """Index poses (N, S, 4); ``clusters`` defaults to N / 64."""
        feats = np.asarray(features, dtype=np.float32)
        n, n_feat = feats.shape[0], feats.shape[1]
        c = int(clusters if clusters is not None else max(1, n // POSES_PER_CLUSTER))
        c = max(1, min(c, n))
        km = quatcluster.kmeans(
            feats, c, iters=8, tol=0.01, seed=seed, sample=min(n, 32 * c), seed_sample=min(n, 4 * c), exact=False
        )
        centres64 = km.centres.astype(np.float64)
        labels = km.labels
        # member distances in float64 (the bounds), from the float32-stored poses
        dpc = quatcluster.pair_sums(feats, centres64[labels])
        order = np.lexsort((dpc, labels))
        counts = np.bincount(labels, minlength=c)
        start = np.zeros(c + 1, dtype=np.int64)
        np.cumsum(counts, out=start[1:])
        radius = np.zeros(c)
        np.maximum.at(radius, labels, dpc)
        width = np.maximum(radius, 1e-9) / BINS
        lab_sorted = labels[order]
        b = np.minimum((dpc[order] / width[lab_sorted]).astype(np.int64), BINS - 1)
        bins = np.searchsorted(lab_sorted * BINS + b, np.arange(c)[:, None] * BINS + np.arange(BINS + 1))
        flat = feats[order].reshape(n, 4 * n_feat)
        rows = tuple(np.ascontiguousarray(flat[:, j : j + 8]) for j in range(0, 4 * n_feat, 8))
        info = {"clusters": c, "kmeans_iterations": km.info["iterations"], "mean_radius": float(radius.mean())}
        crow = np.ascontiguousarray(km.centres.reshape(c, 4 * n_feat), dtype=np.float32)
        return cls(
            rows,
            order.astype(np.int64),
            np.ascontiguousarray(crow.T),
            crow,
            start,
            counts.astype(np.int64),
            radius,
            bins.reshape(-1).astype(np.int64),
            (1.0 / width).astype(np.float32),
            np.arange(c, dtype=np.int64) * (BINS + 1),
            info,
        )

    def query_vectors(self, queries: np.ndarray) -> np.ndarray:
        """Queries (..., S, 4) to (..., S, 4 S) float32: row s holds feature s in its block, zeros
        elsewhere, so ``rows @ v[s]`` is the dot of feature s for every stored row (one BLAS
        matrix-vector product, faster than a (M, 4 S) x (4 S, S) product or a strided layout), and
        ``v @ centres`` all the centre dots at once."""
        q = np.asarray(queries, dtype=np.float32)
        n_feat = self.n_features
        out = np.zeros(q.shape[:-2] + (n_feat, 4 * n_feat), dtype=np.float32)
        out.reshape(q.shape[:-2] + (n_feat * n_feat, 4))[..., :: n_feat + 1, :] = q
        return out

    def centre_sums(self, queries: np.ndarray) -> np.ndarray:
        """Angle sums (B, C) float32 of queries (B, S, 4) to every centre (float32 error: at most
        ``S * TERM_SLACK``)."""
        return self._centre_sums(self.query_vectors(queries))

    def _centre_sums(self, qv: np.ndarray) -> np.ndarray:
        d = np.matmul(qv, self.centres)  # (..., S, C)
        np.abs(d, out=d)
        np.minimum(d, 1.0, out=d)
        np.arccos(d, out=d)
        return d.sum(axis=-2)

    def estimate_clusters(self, k: int) -> int:
        """How many nearest clusters step 2 sorts: twice as many as hold ``ESTIMATE_FACTOR * k``
        poses on average, and enough that any that many clusters hold more than ``ESTIMATE_FACTOR * k``."""
        g = self._estimate.get(k)
        if g is None:
            c, want = self.n_clusters, ESTIMATE_FACTOR * k
            g = int(min(c, np.ceil(2 * want * c / self.size)))
            smallest = np.cumsum(np.sort(self.counts))
            g = max(g, min(c, int(np.searchsorted(smallest, want, side="right")) + 1))
            self._estimate[k] = g
        return g

    def query(self, q: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray, int]:
        """The k nearest of one query (S, 4): database indices (k,), angle sums (k,) float32
        (unordered), and the number of poses whose distance was computed."""
        rows, sums, computed = self.query_rows(q, k)
        return self.order.take(rows), sums, computed

    def query_rows(
        self, q: np.ndarray | None, k: int, qv: np.ndarray | None = None, dqc: np.ndarray | None = None
    ) -> tuple[np.ndarray, np.ndarray, int]:
        """As :meth:`query`, with stored-row numbers (``order`` maps them to database indices).
        ``qv`` and ``dqc`` are the query's :meth:`query_vectors` and :meth:`centre_sums` when the
        caller has them."""
        n, c, n_feat = self.rows[0].shape[0], self.radius.shape[0], self.centre_rows.shape[1] // 4
        k = min(max(int(k), 1), n)
        if qv is None:
            if q is None:
                raise ValueError("query_rows needs the query q or its query vectors qv")
            qv = self.query_vectors(q)
        if dqc is None:
            dqc = self._centre_sums(qv)
        # step 2: exact distances of the poses of the nearest clusters; tau = their k-th smallest
        g = self.estimate_clusters(k)
        if g < c:
            near = dqc.argpartition(g - 1)[:g]
            near = near.take(dqc.take(near).argsort())
            m = int(self.counts.take(near).cumsum().searchsorted(ESTIMATE_FACTOR * k)) + 1
            first = near[:m]
        else:
            first = np.arange(c)
        rows1 = _ranges(self.start.take(first), self.counts.take(first), self.iota)
        d1 = _row_sums(self.rows, rows1, qv)
        if len(first) == c:  # every pose is in rows1
            rows_all, d_all = rows1, d1
        else:
            kth = d1.copy()
            kth.partition(k - 1)
            tau = float(kth[k - 1])
            # step 3: prune with the triangle inequality; the centre distances are float32 too
            lim = tau + n_feat * TERM_SLACK
            lim_c = lim + n_feat * TERM_SLACK
            visit = dqc - self.radius
            visit = visit <= lim_c
            visit[first] = False
            cl = visit.nonzero()[0]
            # the bins of d(p, c) in [d(q, c) - lim_c, d(q, c) + lim_c]: floor((d(q, c) -+ lim_c) / w_c)
            # (the lower one is at most BINS, as d(q, c) - r_c <= lim_c); float32 is exact enough:
            # the slack in lim_c is 1e4 times its rounding
            iw = self.inv_width.take(cl)
            at = dqc.take(cl)
            at *= iw
            iw *= lim_c
            b = np.empty((2, len(cl)), dtype=np.float32)
            np.subtract(at, iw, out=b[0])
            np.maximum(b[0], 0.0, out=b[0])
            np.add(at, iw, out=b[1])
            b[1] += 1.0
            np.minimum(b[1], BINS, out=b[1])
            bi = b.astype(np.int64)
            bi += self.bin_base.take(cl)
            lo, hi = self.bins.take(bi)
            rows2 = _ranges(lo, hi - lo, self.iota)
            rows2, d2 = _rows_within(self.rows, rows2, qv, tau)
            rows_all = np.concatenate((rows1, rows2))
            d_all = np.concatenate((d1, d2))
        part = d_all.argpartition(k - 1)[:k] if k < len(d_all) else np.arange(len(d_all))
        return rows_all.take(part), d_all.take(part), len(d_all)

    def knn(self, queries: np.ndarray, k: int, stored_rows: bool = False) -> tuple[np.ndarray, np.ndarray]:
        """Indices (B, k) and angle sums (B, k) float32 of the k nearest of each query, unordered;
        database indices, or with ``stored_rows`` the rows of this index (see :meth:`in_order`)."""
        queries = np.asarray(queries, dtype=np.float32)
        k = min(max(int(k), 1), self.size)
        idx = np.empty((queries.shape[0], k), dtype=np.int64)
        sums = np.empty((queries.shape[0], k), dtype=np.float32)
        step = max(1, (8 << 20) // (4 * self.n_clusters * self.n_features))
        for b0 in range(0, queries.shape[0], step):
            qv = self.query_vectors(queries[b0 : b0 + step])
            dqc = self._centre_sums(qv)
            for r in range(qv.shape[0]):
                idx[b0 + r], sums[b0 + r], _ = self.query_rows(None, k, qv[r], dqc[r])
        if not stored_rows:
            idx = self.order.take(idx)
        return idx, sums

    def in_order(self, values: np.ndarray, convert: Callable[[np.ndarray], Any] | None = None) -> Any:
        """``values`` (N, ...) per database pose, rearranged into this index's row order and passed
        through ``convert``; cached for the last array given. (NNS outputs are read per neighbour,
        and the neighbours of one query sit in a few clusters: in the stored order random reads of
        a large array become short runs.)"""
        cached = self._in_order
        if cached and cached[0] is values and cached[1] == convert:
            return cached[2]
        out = np.ascontiguousarray(np.asarray(values).take(self.order, axis=0))
        if convert is not None:
            out = convert(out)
        self._in_order[:] = [values, convert, out]
        return out
