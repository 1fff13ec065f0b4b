"""NNS: eqs. 1-3 against hand-computed cases, exact search against brute force, prototype pruning."""

from __future__ import annotations

import numpy as np
import pytest

from sparsepose.core import nns
from sparsepose.core import quaternion as qt
from sparsepose.trainer.models import prototypes

X90 = qt.from_axis_angle(np.array([1.0, 0, 0]), np.array(np.pi / 2))
Z60 = qt.from_axis_angle(np.array([0, 0, 1.0]), np.array(np.pi / 3))
I = qt.IDENTITY


def test_eq1_hand_computed() -> None:
    query = np.array([[I, I]])  # (B=1, S=2, 4)
    db = nns.as_database(np.array([[X90, I], [I, I], [-X90, Z60]]))  # 3 poses
    d = nns.eq1_distance(query, db)[0]
    # pose 0: (pi/2 + 0) / 2; pose 1: 0; pose 2: double cover |w| -> (pi/2 + pi/3) / 2
    np.testing.assert_allclose(d, [np.pi / 4, 0.0, (np.pi / 2 + np.pi / 3) / 2], atol=1e-6)


def test_eq1_uses_relative_rotation_not_components() -> None:
    q = qt.from_axis_angle(np.array([0, 1.0, 0]), np.array(0.7))
    query = np.array([[qt.multiply(q, Z60)]])
    db = nns.as_database(np.array([[q]]))
    # angle of q^-1 ⊗ (q ⊗ Z60) is 60 degrees
    np.testing.assert_allclose(nns.eq1_distance(query, db)[0], [np.pi / 3], atol=1e-6)


def test_eq3_hand_computed() -> None:
    np.testing.assert_allclose(nns.eq3_weights(np.array([0.1, 0.2, 0.4])), [0.6, 0.4, 0.0])
    np.testing.assert_allclose(nns.eq3_weights(np.array([0.3, 0.3])), [0.5, 0.5])  # all equal: uniform
    np.testing.assert_allclose(nns.eq3_weights(np.array([0.3])), [1.0])


def test_eq2_weighted_sign_aligned_average() -> None:
    outputs = np.array([[I], [-Z60], [X90]])  # the second one with the other sign
    idx = np.array([[0, 1, 2]])
    w = nns.eq3_weights(np.array([[0.1, 0.2, 0.4]]))
    got = nns.weighted_pose(outputs, idx, w)[0, 0]
    want = qt.normalize(0.6 * I + 0.4 * Z60)
    np.testing.assert_allclose(got, want, atol=1e-12)


def _brute_force(query: np.ndarray, feats: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Straightforward reference: float64 distances with a loop over features, full sort."""
    d = np.zeros(len(feats))
    for s in range(feats.shape[1]):
        dot = np.abs(np.sum(feats[:, s].astype(np.float64) * query[s], axis=-1))
        d += 2 * np.arccos(np.clip(dot, 0, 1))
    d /= feats.shape[1]
    order = np.argsort(d, kind="stable")[:k]
    return order, d[order]


@pytest.mark.parametrize("k", [1, 7, 50])
def test_knn_matches_brute_force(k: int) -> None:
    rng = np.random.default_rng(3)
    feats = qt.canonical(qt.normalize(rng.normal(size=(2000, 3, 4)))).astype(np.float32)
    queries = qt.canonical(qt.normalize(rng.normal(size=(20, 3, 4))))
    idx, dist = nns.knn(queries, nns.as_database(feats), k, chunk_bytes=2000 * 4 * 3)  # forces chunking
    for b in range(len(queries)):
        ref_idx, ref_d = _brute_force(queries[b], feats, k)
        np.testing.assert_allclose(dist[b], ref_d, atol=2e-4)
        # the same set (ties aside): every returned distance within float32 noise of the reference
        assert len(set(idx[b]) ^ set(ref_idx)) <= 2


def test_predict_k_clipped_and_exact_hit() -> None:
    rng = np.random.default_rng(0)
    feats = qt.canonical(qt.normalize(rng.normal(size=(30, 2, 4)))).astype(np.float32)
    outs = qt.canonical(qt.normalize(rng.normal(size=(30, 3, 4)))).astype(np.float32)
    # k = 2: nearest (distance 0) gets all the weight, the second weight 0 -> exact output back
    got = nns.predict(feats[5:6].astype(np.float64), nns.as_database(feats), outs, 2)
    np.testing.assert_allclose(qt.canonical(got[0]), outs[5], atol=1e-6)
    # k larger than the database is clipped, not an error
    assert nns.predict(feats[:3], nns.as_database(feats), outs, 1000).shape == (3, 3, 4)


def _clustered(n: int, seed: int) -> tuple[np.ndarray, np.ndarray]:
    rng = np.random.default_rng(seed)
    t = rng.uniform(0, 2 * np.pi, size=n)
    feats = np.stack(
        [
            qt.from_axis_angle(np.array([0, 1.0, 0]), 0.8 * np.sin(t)),
            qt.from_axis_angle(np.array([1.0, 0, 0]), 0.5 * np.cos(t)),
        ],
        axis=1,
    )
    outs = qt.from_axis_angle(np.array([0, 1.0, 0]), 0.6 * np.sin(t))[:, None]
    return qt.canonical(feats).astype(np.float32), qt.canonical(outs).astype(np.float32)


@pytest.mark.parametrize("method,output", [("kmeans", "mean"), ("kmeans", "medoid"), ("fps", "medoid")])
def test_prototypes_count_and_bounded_error(method: str, output: str) -> None:
    feats, outs = _clustered(3000, 1)
    p_in, p_out, info = prototypes.select(feats, outs, 64, method, output, seed=0)
    assert p_in.shape == (64, 2, 4) and p_out.shape == (64, 1, 4) and info["prototypes"] == 64
    np.testing.assert_allclose(np.linalg.norm(p_in, axis=-1), 1.0, atol=1e-5)
    test_in, test_out = _clustered(500, 2)
    pred = nns.predict(test_in, nns.as_database(p_in), p_out, 4)
    err = np.degrees(qt.angle_between(pred, test_out)).mean()
    full = nns.predict(test_in, nns.as_database(feats), outs, 4)
    full_err = np.degrees(qt.angle_between(full, test_out)).mean()
    assert err < 3.0, (err, full_err)  # outputs span +-34 degrees; a mean pose errs ~20 degrees


def test_prototypes_bad_arguments() -> None:
    from sparsepose.core.errors import SparseposeError

    feats, outs = _clustered(100, 0)
    with pytest.raises(SparseposeError, match="prototype method"):
        prototypes.select(feats, outs, 10, "random")
    with pytest.raises(SparseposeError, match="at least 1"):
        prototypes.select(feats, outs, 0)
    p_in, _, info = prototypes.select(feats, outs, 500)
    assert len(p_in) == 100 and info["prototypes"] == 100
