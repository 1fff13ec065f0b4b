"""k-means of feature-quaternion tuples under the eq. 1 distance (prototype pruning and the NNS index).

A pose is ``S`` unit quaternions (N, S, 4). The distance is eq. 1 up to its constant factor: the
angle sum ``sum_s arccos(|<a_s, b_s>|)`` (:mod:`.nns` scales by ``2 / S``). Everything runs on
matrix products: the |dot| of N poses with C centres is one (B, 4) x (4, C) product per feature in
cache-sized row blocks, so an assignment costs ``N * C * S`` multiply-adds plus one float32
``arccos`` per product (``exact``) or none (``exact=False``: the proxy ``argmax sum_s |dot_s|``,
which is the same ranking for S = 1 and nearly the same otherwise).

Centres are the per-feature chordal means of their members (sign-aligned to the previous centre,
normalised), the natural k-means update for unit quaternions.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

#: Rows x centres per block of the assignment (float32, ~2 MB: stays in cache).
BLOCK_ELEMS = 1 << 19


def feature_major(x: np.ndarray) -> np.ndarray:
    """(N, S, 4) to (S, N, 4) float32, each feature contiguous (the row operand of the products)."""
    return np.ascontiguousarray(np.transpose(np.asarray(x, dtype=np.float32), (1, 0, 2)))


def _centre_columns(centres: np.ndarray) -> np.ndarray:
    """(C, S, 4) to (S, 4, C) float32: per feature the right-hand operand of the products."""
    return np.ascontiguousarray(np.transpose(np.asarray(centres, dtype=np.float32), (1, 2, 0)))


def row_dots(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """4-D dot products along the last axis of two broadcastable (..., 4) arrays (float64)."""
    a = np.asarray(a, dtype=np.float64)
    b = np.asarray(b, dtype=np.float64)
    return a[..., 0] * b[..., 0] + a[..., 1] * b[..., 1] + a[..., 2] * b[..., 2] + a[..., 3] * b[..., 3]


def pair_sums(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Angle sums ``sum_s arccos|<a_s, b_s>|`` between matching rows of (..., S, 4) arrays (float64)."""
    return np.arccos(np.minimum(np.abs(row_dots(a, b)), 1.0)).sum(axis=-1)


def assign(xf: np.ndarray, centres: np.ndarray, exact: bool = True) -> tuple[np.ndarray, np.ndarray]:
    """Nearest centre of every pose: labels (N,) int64 and angle sums (N,) float32.

    ``xf``: poses in :func:`feature_major` layout (S, N, 4); ``centres``: (C, S, 4). With
    ``exact=False`` the labels maximise ``sum_s |dot_s|`` and the sums are those of the chosen centre.
    """
    n_feat, n = xf.shape[0], xf.shape[1]
    cols = _centre_columns(centres)
    c = cols.shape[2]
    labels = np.empty(n, dtype=np.int64)
    best = np.empty(n, dtype=np.float32)
    step = max(1, BLOCK_ELEMS // max(c, 1))
    acc = np.empty((step, c), dtype=np.float32)
    tmp = np.empty((step, c), dtype=np.float32)
    for b0 in range(0, n, step):
        b1 = min(n, b0 + step)
        a, t = acc[: b1 - b0], tmp[: b1 - b0]
        for s in range(n_feat):
            dst = a if s == 0 else t
            np.matmul(xf[s, b0:b1], cols[s], out=dst)
            np.abs(dst, out=dst)
            if exact:
                np.minimum(dst, 1.0, out=dst)
                np.arccos(dst, out=dst)
            if s:
                a += t
        lab = np.argmin(a, axis=1) if exact else np.argmax(a, axis=1)
        labels[b0:b1] = lab
        if exact:
            best[b0:b1] = a[np.arange(b1 - b0), lab]
    if not exact:
        best = pair_sums(np.transpose(xf, (1, 0, 2)), np.asarray(centres)[labels]).astype(np.float32)
    return labels, best


def cluster_means(xf: np.ndarray, labels: np.ndarray, previous: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Per cluster and feature the normalised mean of its members, each sign-aligned to the previous
    centre; returns (centres (C, S, 4) float64, member counts (C,)). Empty clusters keep their centre."""
    c = previous.shape[0]
    counts = np.bincount(labels, minlength=c)
    out = np.array(previous, dtype=np.float64, copy=True)
    for s in range(xf.shape[0]):
        x = xf[s]
        sign = np.where(row_dots(x, previous[labels, s]) < 0, -1.0, 1.0)
        acc = np.stack([np.bincount(labels, weights=sign * x[:, j], minlength=c) for j in range(4)], axis=1)
        norm = np.sqrt(row_dots(acc, acc))
        ok = norm > 1e-12
        out[ok, s] = acc[ok] / norm[ok, None]
    return out, counts


def kmeanspp(
    xf: np.ndarray, c: int, rng: np.random.Generator, progress: Callable[[int], None] | None = None
) -> np.ndarray:
    """k-means++ seeding (probability proportional to the squared angle sum): indices (c,) of poses."""
    n = xf.shape[1]
    chosen = np.empty(c, dtype=np.int64)
    chosen[0] = rng.integers(n)
    mind = sums_to(xf, xf[:, chosen[0]]).astype(np.float64)
    for i in range(1, c):
        cum = np.cumsum(mind * mind)
        total = cum[-1]
        nxt = int(np.searchsorted(cum, rng.random() * total, side="right")) if total > 0 else int(rng.integers(n))
        chosen[i] = min(nxt, n - 1)
        np.minimum(mind, sums_to(xf, xf[:, chosen[i]]), out=mind)
        if progress is not None and (i % 64 == 0 or i == c - 1):
            progress(i + 1)
    return chosen


def sums_to(xf: np.ndarray, pose: np.ndarray) -> np.ndarray:
    """Angle sums (N,) float32 of all poses (S, N, 4) to one pose (S, 4)."""
    out = None
    for s in range(xf.shape[0]):
        d = np.abs(xf[s] @ pose[s].astype(np.float32))
        np.minimum(d, 1.0, out=d)
        np.arccos(d, out=d)
        out = d if out is None else out + d
    assert out is not None
    return out


def centre_neighbours(centres: np.ndarray, m: int) -> tuple[np.ndarray, np.ndarray]:
    """Per centre its ``m`` nearest centres, itself first (C, m), and the angle sum to the nearest
    centre left out of that list (C,) (infinite when the list holds every centre)."""
    c = centres.shape[0]
    m = min(m, c)
    cf = feature_major(centres)
    cols = _centre_columns(centres)
    d = np.zeros((c, c), dtype=np.float32)
    for s in range(cf.shape[0]):
        t = np.abs(cf[s] @ cols[s])
        np.minimum(t, 1.0, out=t)
        d += np.arccos(t)
    np.fill_diagonal(d, -1.0)  # itself first
    if m < c:
        part = np.argpartition(d, m, axis=1)
        near, beyond = part[:, :m], part[:, m]
        left_out = d[np.arange(c), beyond].astype(np.float64)
    else:
        near, left_out = np.broadcast_to(np.arange(c), (c, c)).copy(), np.full(c, np.inf)
    order = np.argsort(np.take_along_axis(d, near, axis=1), axis=1)
    return np.take_along_axis(near, order, axis=1), left_out


def reassign(
    xf: np.ndarray,
    centres: np.ndarray,
    labels: np.ndarray,
    m: int = 32,
    exact: bool = True,
    neighbours: tuple[np.ndarray, np.ndarray] | None = None,
) -> tuple[np.ndarray, np.ndarray]:
    """Nearest centres given each pose's previous label, comparing with the ``m`` centres nearest it.

    Each pose is compared with the ``m`` centres nearest its previous centre ``a`` only. That is exact
    when ``2 u < R_a``, ``u`` the pose's angle sum to ``a`` and ``R_a`` the angle sum from ``a`` to the
    nearest centre not in its list: by the triangle inequality any such centre ``c`` is farther,
    ``d(x, c) >= d(a, c) - u >= R_a - u > u``. With ``exact`` the poses for which it is not are
    assigned in full (with many clusters that is a third of them); without, they keep the best of
    their list (a Lloyd step all the same: no pose moves to a farther centre). ``neighbours``: the
    :func:`centre_neighbours` of these centres if the caller has them (without ``exact``, those of
    slightly different centres will do).
    """
    n_feat, n = xf.shape[0], xf.shape[1]
    c = centres.shape[0]
    near, left_out = centre_neighbours(centres, m) if neighbours is None else neighbours
    mm = near.shape[1]
    # per cluster one block-diagonal (4 S, S m) operand: all features' products in one matmul
    cand = np.asarray(centres, np.float32)[near]  # (C, m, S, 4)
    wide = np.zeros((c, n_feat * 4, n_feat * mm), dtype=np.float32)
    for s in range(n_feat):
        wide[:, 4 * s : 4 * s + 4, s * mm : (s + 1) * mm] = np.transpose(cand[:, :, s], (0, 2, 1))
    order = np.argsort(labels, kind="stable")
    bounds = np.searchsorted(labels[order], np.arange(c + 1))
    xs = np.ascontiguousarray(np.transpose(xf[:, order], (1, 0, 2)).reshape(n, n_feat * 4))
    lab_sorted = np.empty(n, dtype=np.int64)
    sum_sorted = np.empty(n, dtype=np.float32)
    first = np.empty(n, dtype=np.float32)
    for a in np.flatnonzero(bounds[1:] > bounds[:-1]):
        lo, hi = bounds[a], bounds[a + 1]
        t = xs[lo:hi] @ wide[a]
        np.abs(t, out=t)
        np.minimum(t, 1.0, out=t)
        np.arccos(t, out=t)
        sums = t[:, :mm]
        for s in range(1, n_feat):
            sums = sums + t[:, s * mm : (s + 1) * mm]
        j = np.argmin(sums, axis=1)
        lab_sorted[lo:hi] = near[a, j]
        sum_sorted[lo:hi] = sums[np.arange(hi - lo), j]
        first[lo:hi] = sums[:, 0]
    full = 2.0 * first.astype(np.float64) + 1e-5 >= left_out[labels[order]]
    out_lab = np.empty(n, dtype=np.int64)
    out_sum = np.empty(n, dtype=np.float32)
    out_lab[order], out_sum[order] = lab_sorted, sum_sorted
    if exact and full.any():
        rows = order[full]
        out_lab[rows], out_sum[rows] = assign(np.ascontiguousarray(xf[:, rows]), centres)
    return out_lab, out_sum


@dataclass
class KMeansResult:
    centres: np.ndarray  # (C, S, 4) float32, unit quaternions
    labels: np.ndarray  # (N,) nearest centre of every pose
    sums: np.ndarray  # (N,) float32 angle sum to its centre
    info: dict = field(default_factory=dict)


def kmeans(
    x: np.ndarray,
    c: int,
    iters: int = 20,
    tol: float = 1e-3,
    seed: int = 0,
    sample: int | None = None,
    seed_sample: int | None = 10_000,
    exact: bool = True,
    progress: Callable[[str, int, int], None] | None = None,
) -> KMeansResult:
    """k-means under eq. 1 of poses (N, S, 4) into ``c`` clusters, with exact eq. 1 assignments.

    k-means++ seeds from a random subsample of ``max(seed_sample, 4 c)`` poses; Lloyd iterations on a
    subsample of ``sample`` poses (None: all) until fewer than ``tol`` of them change cluster, at most
    ``iters``; the assignments after the first compare each pose with the centres near its
    previous one (:func:`reassign`, the cost of 32 centres instead of ``c``); a final exact assignment
    of all poses (``exact=False``: the first and the final assignment maximise ``sum_s |dot_s|``
    instead, about twice as fast, for uses that need good clusters, not the nearest centres).
    ``progress(stage, done, total)`` reports seeding and iterations. Empty clusters are re-seeded
    with the poses farthest from their centres.
    """
    x = np.asarray(x, dtype=np.float32)
    n = x.shape[0]
    c = int(min(c, n))
    rng = np.random.default_rng(seed)
    xf_all = feature_major(x)
    n_seed = None if seed_sample is None else max(int(seed_sample), 4 * c)
    seed_rows = np.sort(rng.choice(n, n_seed, replace=False)) if n_seed is not None and n_seed < n else None
    xs = xf_all if seed_rows is None else np.ascontiguousarray(xf_all[:, seed_rows])
    seeds = kmeanspp(xs, c, rng, None if progress is None else (lambda i: progress("seeding", i, c)))
    centres = np.transpose(xs[:, seeds], (1, 0, 2)).astype(np.float64)
    fit_rows = np.sort(rng.choice(n, sample, replace=False)) if sample and sample < n else None
    xf = xf_all if fit_rows is None else np.ascontiguousarray(xf_all[:, fit_rows])
    labels = np.full(xf.shape[1], -1, dtype=np.int64)
    changed_history: list[float] = []
    it = 0
    neighbours = None
    for it in range(1, iters + 1):
        if it == 1:
            new, sums = assign(xf, centres, exact)
        else:
            if it % 4 == 2:  # centres move less and less: refresh their neighbour lists now and then
                neighbours = centre_neighbours(centres, 32)
            new, sums = reassign(xf, centres, labels, exact=False, neighbours=neighbours)
        changed = float(np.mean(new != labels))
        labels = new
        changed_history.append(changed)
        centres, counts = cluster_means(xf, labels, centres)
        empty = np.flatnonzero(counts == 0)
        if len(empty):
            far = np.argsort(sums)[::-1][: len(empty)]
            centres[empty] = np.transpose(xf[:, far], (1, 0, 2))
        if progress is not None:
            progress("iterations", it, iters)
        if changed < tol and not len(empty):
            break
    labels, sums = assign(xf_all, centres, exact)
    info = {
        "clusters": c,
        "iterations": it,
        "changed": changed_history,
        "fit_poses": int(xf.shape[1]),
        "seed_poses": int(xs.shape[1]),
    }
    return KMeansResult(centres.astype(np.float32), labels, sums, info)
