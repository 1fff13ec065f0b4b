"""The exact NNS cluster index: same neighbours as brute force (up to ties), on random and clustered data."""

from __future__ import annotations

import functools

import numpy as np
import pytest

from sparsepose.core import nns
from sparsepose.core import quaternion as qt
from sparsepose.core.nnsindex import ClusterIndex

# float32 distances (as the index and the full scan compute them) against float64: a sum of S terms,
# each off by at most ~8e-4 rad where |dot| is within 1e-6 of 1
TOL = 3e-3


def _brute_force(query: np.ndarray, feats: np.ndarray) -> np.ndarray:
    """Angle sums sum_s arccos|<q_s, p_s>| in float64 of one query (S, 4) to every pose (N, S, 4)."""
    d = np.zeros(len(feats))
    for s in range(feats.shape[1]):
        d += np.arccos(np.clip(np.abs(feats[:, s].astype(np.float64) @ query[s]), 0.0, 1.0))
    return d


def _random(n: int, s: int, seed: int) -> np.ndarray:
    rng = np.random.default_rng(seed)
    return qt.canonical(qt.normalize(rng.normal(size=(n, s, 4)))).astype(np.float32)


def _motion(n: int, s: int, seed: int) -> np.ndarray:
    """Poses on a low-dimensional manifold, like movement data: S rotations driven by two phases."""
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 2 * np.pi, size=(n, 2))
    cols = []
    for j in range(s):
        axis = qt.normalize(rng.normal(size=3))
        ang = 0.9 * np.sin(t[:, 0] + j) + 0.4 * np.cos(2 * t[:, 1] - j) + 0.05 * rng.normal(size=n)
        cols.append(qt.from_axis_angle(np.broadcast_to(axis, (n, 3)), ang))
    return qt.canonical(np.stack(cols, axis=1)).astype(np.float32)


def _check(index: ClusterIndex, feats: np.ndarray, queries: np.ndarray, k: int) -> None:
    idx, sums = index.knn(queries, k)
    assert idx.shape == (len(queries), min(k, len(feats)))
    for b, q in enumerate(queries):
        ref = _brute_force(q, feats)
        order = np.argsort(ref, kind="stable")
        kth = ref[order[len(idx[b]) - 1]]
        assert len(set(idx[b])) == len(idx[b])  # no pose twice
        np.testing.assert_allclose(np.sort(sums[b]), ref[order[: len(idx[b])]], atol=TOL)
        np.testing.assert_allclose(sums[b], ref[idx[b]], atol=TOL)  # the distances belong to the poses
        # the same neighbours, up to ties: any difference lies within float32 noise of the k-th distance
        for j in set(idx[b]) ^ set(order[: len(idx[b])]):
            assert abs(ref[j] - kth) < TOL, (b, j, ref[j], kth)


@functools.cache
def _indexed(name: str, s: int) -> tuple[np.ndarray, ClusterIndex]:
    feats = {"random": _random, "motion": _motion}[name](12_000, s, 1)
    return feats, ClusterIndex.build(feats, clusters=150)


@pytest.mark.parametrize(
    "name,s", [("random", 2), ("random", 3), ("motion", 1), ("motion", 2), ("motion", 3), ("motion", 4)]
)
@pytest.mark.parametrize("k", [1, 17, 300])
def test_index_matches_brute_force(name: str, s: int, k: int) -> None:
    feats, index = _indexed(name, s)
    data = {"random": _random, "motion": _motion}[name]
    rng = np.random.default_rng(k)
    queries = np.concatenate(
        [
            data(6, s, 2).astype(np.float64),  # unseen poses
            feats[rng.choice(len(feats), 3)].astype(np.float64),
        ]
    )  # poses of the database
    _check(index, feats, queries, k)


def test_index_ties_duplicates_and_large_k() -> None:
    base = _motion(500, 2, 3)
    feats = np.concatenate([base] * 8)  # every pose 8 times: ties everywhere
    index = ClusterIndex.build(feats, clusters=40)
    queries = base[:4].astype(np.float64)
    for k in (8, 9, 100, 3999, 4000, 5000):
        _check(index, feats, queries, k)
    idx, sums = index.knn(queries[:1], 8)
    assert np.all(sums < 1e-3) and len({int(i) % 500 for i in idx[0]}) == 1  # the 8 copies of itself


def test_index_one_cluster_and_one_per_pose() -> None:
    feats = _random(300, 2, 4)
    queries = _random(3, 2, 5).astype(np.float64)
    for clusters in (1, 300):
        _check(ClusterIndex.build(feats, clusters=clusters), feats, queries, 25)


def test_nns_search_paths_agree() -> None:
    """nns.knn / nns.predict give the same result through the index and the full scan."""
    feats, outs = _motion(20_000, 2, 6), _motion(20_000, 3, 7)
    queries = _motion(20, 2, 8).astype(np.float64)
    indexed = nns.database(feats)
    assert isinstance(indexed, ClusterIndex)
    scan = nns.as_database(feats)
    i1, d1 = nns.knn(queries, indexed, 50)
    i2, d2 = nns.knn(queries, scan, 50)
    np.testing.assert_allclose(d1, d2, atol=TOL)
    assert np.all(np.diff(d1, axis=1) >= 0)  # nearest first
    same = np.mean([len(set(a) & set(b)) / 50 for a, b in zip(i1, i2, strict=True)])
    assert same > 0.98
    p1 = nns.predict(queries, indexed, outs, 50)
    p2 = nns.predict(queries, scan, outs, 50)
    single = np.stack([nns.predict(q[None], indexed, outs, 50)[0] for q in queries])
    np.testing.assert_allclose(np.linalg.norm(p1, axis=-1), 1.0, atol=1e-6)
    assert np.degrees(qt.angle_between(p1, p2)).max() < 0.05
    np.testing.assert_allclose(single, p1, atol=1e-6)  # single-query path = batched path


def test_weighted_pose_sign_flips_with_table() -> None:
    """Outputs far from the reference (so signs can flip) through the OutputTable fast path."""
    rng = np.random.default_rng(9)
    outs = qt.normalize(rng.normal(size=(200, 3, 4)))
    idx = rng.choice(200, size=(5, 40))
    w = rng.uniform(size=(5, 40))
    nearest = rng.integers(0, 40, size=5)
    got = nns.weighted_pose(nns.OutputTable.of(outs), idx, w, nearest)
    want = np.empty_like(got)
    for b in range(5):
        neigh = outs[idx[b]]
        neigh = qt.align_signs(neigh, neigh[nearest[b]])
        want[b] = qt.normalize(np.einsum("k,koc->oc", w[b], neigh))
    np.testing.assert_allclose(got, want, atol=1e-5)


def test_half_model_builds_the_index_after_enough_queries(monkeypatch) -> None:
    from sparsepose.core import model as model_mod
    from sparsepose.core.body import sensor_configuration
    from sparsepose.core.features import HalfLayout

    monkeypatch.setattr(model_mod, "INDEX_AFTER_QUERIES", 30)
    layout = HalfLayout.of(sensor_configuration("A"), "upper", False)  # 2 features
    feats = _motion(17_000, 2, 10)
    outs = _motion(17_000, len(layout.outputs), 11)
    ident = np.tile(qt.IDENTITY, (2, 1)).astype(np.float32)
    hm = model_mod.HalfModel(
        layout,
        ident,
        np.tile(qt.IDENTITY, (len(layout.outputs), 1)).astype(np.float32),
        prototype_inputs=feats,
        prototype_outputs=outs,
        k=40,
    )
    queries = _motion(40, 2, 12).astype(np.float64)
    first = hm.predict_reference(queries[:20])  # 20 queries asked: full scan
    assert hm._db["f"]["index"] is None and hm._db["f"]["scan"] is not None
    second = hm.predict_reference(queries[:20])  # 40 asked: the index is built and used from now on
    assert isinstance(hm._db["f"]["index"], ClusterIndex) and hm._db["f"]["scan"] is None
    assert np.degrees(qt.angle_between(first, second)).max() < 0.05
    quant = hm.predict_reference(queries[:5], quantized=True)  # its own (Q14) database, still scanned
    assert hm._db["q"]["index"] is None and quant.shape == (5, len(layout.outputs), 4)
