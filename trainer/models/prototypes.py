"""Prune an NNS database to P prototypes so that it fits a microcontroller's flash.

Two selections under the eq. 1 distance on the input features:

* ``kmeans`` (default): k-means++ seeding, then Lloyd iterations where the assignment uses eq. 1 and
  each centre is the per-feature sign-aligned, normalised mean of its members (the chordal mean of
  unit quaternions). A prototype's input is the centre (``output="mean"``, with the mean of its
  cluster's outputs) or the member nearest the centre, the medoid frame (``output="medoid"``, with
  that frame's outputs).
* ``fps``: farthest-point sampling (each new prototype is the frame farthest from all chosen); it
  covers rare poses but weights them like frequent ones.

docs/learners.md reports error against P and bytes for each choice; the default is the one that
measured best per byte.
"""

from __future__ import annotations

from collections.abc import Callable

import numpy as np

from sparsepose.core import quatcluster
from sparsepose.core import quaternion as qt
from sparsepose.core.errors import SparseposeError

METHODS = ("kmeans", "fps")
OUTPUTS = ("mean", "medoid")

#: progress(stage, done, total): stage "seeding", "iterations" (k-means) or "sampling" (FPS).
Progress = Callable[[str, int, int], None]


def farthest_point(features: np.ndarray, p: int, seed: int = 0, progress: Progress | None = None) -> np.ndarray:
    """Indices of ``p`` frames chosen by farthest-point sampling under eq. 1."""
    xf = quatcluster.feature_major(features)
    n = xf.shape[1]
    rng = np.random.default_rng(seed)
    chosen = np.empty(p, dtype=np.int64)
    chosen[0] = rng.integers(n)
    mind = quatcluster.sums_to(xf, xf[:, chosen[0]])
    for i in range(1, p):
        chosen[i] = int(np.argmax(mind))
        np.minimum(mind, quatcluster.sums_to(xf, xf[:, chosen[i]]), out=mind)
        if progress is not None and (i % 64 == 0 or i == p - 1):
            progress("sampling", i + 1, p)
    return chosen


def kmeans(
    features: np.ndarray, p: int, iters: int = 20, seed: int = 0, tol: float = 1e-3, progress: Progress | None = None
) -> tuple[np.ndarray, np.ndarray]:
    """Centres (p, S, 4) and labels (N,) of eq. 1 k-means on features (N, S, 4); see
    :func:`quatcluster.kmeans` (k-means++ seeds from a subsample, at most ``iters`` Lloyd
    iterations until fewer than ``tol`` of the frames change cluster, exact final assignment)."""
    res = quatcluster.kmeans(features, p, iters=iters, tol=tol, seed=seed, progress=progress)
    return res.centres, res.labels


def _cluster_mean(q: np.ndarray, labels: np.ndarray, reference: np.ndarray) -> np.ndarray:
    """Per cluster and column: sign-aligned (to ``reference``) normalised mean of (N, C, 4) quats."""
    means, _counts = quatcluster.cluster_means(quatcluster.feature_major(q), labels, reference)
    return qt.canonical(means)


def select(
    features: np.ndarray,
    outputs: np.ndarray,
    p: int,
    method: str = "kmeans",
    output: str = "mean",
    seed: int = 0,
    iters: int = 20,
    progress: Progress | None = None,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """``p`` prototypes (inputs (p, S, 4), outputs (p, O, 4), info) of a database (N, S, 4)/(N, O, 4)."""
    n = len(features)
    if method not in METHODS:
        raise SparseposeError(f"unknown prototype method {method!r}; methods are {', '.join(METHODS)}")
    if output not in OUTPUTS:
        raise SparseposeError(f"unknown prototype output rule {output!r}; rules are {', '.join(OUTPUTS)}")
    if p < 1:
        raise SparseposeError(f"the number of prototypes must be at least 1, not {p}")
    info: dict = {"method": method, "output": output, "requested": int(p), "database": int(n)}
    if p >= n:
        info["prototypes"] = int(n)
        info["note"] = "P >= database size: the whole database is kept"
        return np.asarray(features, np.float32), np.asarray(outputs, np.float32), info
    feats = np.asarray(features, dtype=np.float32)
    outputs = np.asarray(outputs, dtype=np.float64)
    if method == "fps":
        rows = farthest_point(feats, p, seed, progress)
        proto_in, proto_out = feats[rows], outputs[rows]
        if output == "mean":
            labels, _sums = quatcluster.assign(quatcluster.feature_major(feats), proto_in)
            proto_out = _cluster_mean(outputs, labels, proto_out)
    else:
        res = quatcluster.kmeans(feats, p, iters=iters, seed=seed, progress=progress)
        info["kmeans"] = {key: res.info[key] for key in ("iterations", "fit_poses", "seed_poses")}
        info["kmeans"]["changed_last"] = res.info["changed"][-1]
        centres, labels, sums = res.centres, res.labels, res.sums
        used = np.unique(labels)  # clusters left empty (duplicate frames) are dropped
        if len(used) < p:
            remap = np.full(p, -1)
            remap[used] = np.arange(len(used))
            centres, labels = centres[used], remap[labels]
            info["empty_clusters_dropped"] = int(p - len(used))
        if output == "mean":
            proto_in = centres
            proto_out = _cluster_mean(outputs, labels, _seed_outputs(outputs, labels, len(used)))
        else:
            rows = _medoids(sums, labels)
            proto_in, proto_out = feats[rows], outputs[rows]
    info["prototypes"] = int(len(proto_in))
    return np.asarray(proto_in, np.float32), np.asarray(proto_out, np.float32), info


def _seed_outputs(outputs: np.ndarray, labels: np.ndarray, p: int) -> np.ndarray:
    """One member's outputs per cluster (the sign reference for averaging); identity for empty ones."""
    ref = np.zeros((p,) + outputs.shape[1:])
    ref[..., 0] = 1.0
    first = np.full(p, -1)
    first[labels[::-1]] = np.arange(len(labels))[::-1]
    have = first >= 0
    ref[have] = outputs[first[have]]
    return ref


def _medoids(sums: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Per cluster, the member frame nearest its centre (``sums``: each frame's eq. 1 angle sum to
    its centre)."""
    order = np.lexsort((sums, labels))
    lab_sorted = labels[order]
    firsts = np.flatnonzero(np.r_[True, lab_sorted[1:] != lab_sorted[:-1]])
    return order[firsts]
