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

import numpy as np

from .. import quaternion as qt
from ..errors import SparseposeError
from . import nns

METHODS = ("kmeans", "fps")
OUTPUTS = ("mean", "medoid")


def _dist_to(db: np.ndarray, feats: np.ndarray) -> np.ndarray:
    """Eq. 1 distance from every database frame (db (S, N, 4)) to one pose feats (S, 4): (N,)."""
    return nns.eq1_distance(feats[None], db)[0]


def farthest_point(features: np.ndarray, p: int, seed: int = 0) -> np.ndarray:
    """Indices of ``p`` frames chosen by farthest-point sampling under eq. 1."""
    db = nns.as_database(features)
    n = nns.database_size(db)
    rng = np.random.default_rng(seed)
    chosen = [int(rng.integers(n))]
    mind = _dist_to(db, features[chosen[0]])
    for _ in range(1, p):
        nxt = int(np.argmax(mind))
        chosen.append(nxt)
        np.minimum(mind, _dist_to(db, features[nxt]), out=mind)
    return np.asarray(chosen, dtype=np.int64)


def kmeanspp_seeds(features: np.ndarray, p: int, seed: int = 0) -> np.ndarray:
    """k-means++ seeding under eq. 1 (probability proportional to squared distance)."""
    db = nns.as_database(features)
    n = nns.database_size(db)
    rng = np.random.default_rng(seed)
    chosen = [int(rng.integers(n))]
    mind = _dist_to(db, features[chosen[0]]).astype(np.float64)
    for _ in range(1, p):
        w = mind**2
        total = w.sum()
        nxt = int(rng.choice(n, p=w / total)) if total > 0 else int(rng.integers(n))
        chosen.append(nxt)
        np.minimum(mind, _dist_to(db, features[nxt]), out=mind)
    return np.asarray(chosen, dtype=np.int64)


def _cluster_mean(q: np.ndarray, labels: np.ndarray, centres: np.ndarray) -> np.ndarray:
    """Per cluster and column: sign-aligned (to the centre) normalised mean of (N, C, 4) quats."""
    aligned = qt.align_signs(q.astype(np.float64), centres[labels])
    acc = np.zeros(centres.shape, dtype=np.float64)
    np.add.at(acc, labels, aligned)
    empty = np.linalg.norm(acc, axis=-1) < 1e-12
    acc = np.where(empty[..., None], centres, acc)
    return qt.canonical(qt.normalize(acc))


def kmeans(features: np.ndarray, p: int, iters: int = 8, seed: int = 0) -> tuple[np.ndarray, np.ndarray]:
    """Centres (p, S, 4) and labels (N,) of eq. 1 k-means on features (N, S, 4)."""
    feats = np.asarray(features, dtype=np.float32)
    centres = feats[kmeanspp_seeds(feats, p, seed)].astype(np.float64)
    labels = np.zeros(len(feats), dtype=np.int64)
    for _ in range(iters):
        idx, _d = nns.knn(feats, nns.as_database(centres), 1)
        new_labels = idx[:, 0]
        centres = _cluster_mean(feats, new_labels, centres)
        if np.array_equal(new_labels, labels):
            break
        labels = new_labels
    idx, _d = nns.knn(feats, nns.as_database(centres), 1)
    return centres.astype(np.float32), idx[:, 0]


def select(features: np.ndarray, outputs: np.ndarray, p: int, method: str = "kmeans", output: str = "mean",
           seed: int = 0, iters: int = 8) -> tuple[np.ndarray, np.ndarray, dict]:
    """``p`` prototypes (inputs (p, S, 4), outputs (p, O, 4), info) of a database (N, S, 4)/(N, O, 4)."""
    n = len(features)
    if method not in METHODS:
        raise SparseposeError(f"unknown prototype method {method!r}; methods are {', '.join(METHODS)}")
    if output not in OUTPUTS:
        raise SparseposeError(f"unknown prototype output rule {output!r}; rules are {', '.join(OUTPUTS)}")
    if p < 1:
        raise SparseposeError(f"the number of prototypes must be at least 1, not {p}")
    info = {"method": method, "output": output, "requested": int(p), "database": int(n)}
    if p >= n:
        info["prototypes"] = int(n)
        info["note"] = "P >= database size: the whole database is kept"
        return np.asarray(features, np.float32), np.asarray(outputs, np.float32), info
    outputs = np.asarray(outputs, dtype=np.float64)
    if method == "fps":
        rows = farthest_point(features, p, seed)
        proto_in, proto_out = np.asarray(features)[rows], outputs[rows]
        if output == "mean":
            idx, _d = nns.knn(np.asarray(features, np.float32), nns.as_database(proto_in), 1)
            proto_out = _cluster_mean(outputs, idx[:, 0], proto_out.astype(np.float64))
    else:
        centres, labels = kmeans(features, p, iters, seed)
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
            rows = _medoids(np.asarray(features, np.float32), centres, labels)
            proto_in, proto_out = np.asarray(features)[rows], outputs[rows]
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


def _medoids(features: np.ndarray, centres: np.ndarray, labels: np.ndarray) -> np.ndarray:
    """Per cluster, the member frame nearest its centre (eq. 1)."""
    d = _pair_dist(features, centres[labels])
    order = np.lexsort((d, labels))
    lab_sorted = labels[order]
    firsts = np.flatnonzero(np.r_[True, lab_sorted[1:] != lab_sorted[:-1]])
    return order[firsts]


def _pair_dist(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Eq. 1 distance row by row between (N, S, 4) and (N, S, 4)."""
    dot = np.clip(np.abs(np.sum(a.astype(np.float64) * b, axis=-1)), 0.0, 1.0)
    return (2.0 * np.arccos(dot)).mean(axis=-1)
