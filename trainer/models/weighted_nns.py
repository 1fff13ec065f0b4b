"""The paper's NNS with per-feature weights in eq. 1 and, optionally, motion features (:mod:`.temporal`).

Eq. 1 averages the angles of all feature quaternions with equal weight. Here each feature ``s``
(the half's pelvis-relative orientations, then, per Δ, each sensor's rotation since t − Δ,
:func:`sparsepose.core.features.motion_quaternions`) gets a weight ``w_s ≥ 0``::

    d_n = Σ_s w_s · 2 arccos(|⟨q_s, p_n,s⟩|) / Σ_s w_s

With all weights 1 and no motion this is the paper's eq. 1; eqs. 2 and 3 are unchanged (eq. 3 is
invariant to the scale of ``d``). The weights are chosen on the training subjects (``nns_cv``), never
on a test fold. Motion rotations over 0.1 s are a few tenths of a radian, the orientations up to
about two, so a motion weight above 1 is what lets motion reorder the neighbours.

A stored database is the (strided) training frames; ``quantized`` puts queries and prototypes on the
Q14 input grid, as :meth:`sparsepose.core.model.HalfModel.predict_reference` does for the NNS.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sparsepose.core import fakequant, nns
from sparsepose.core import quaternion as qt
from sparsepose.core.body import HALVES, NUM_SEGMENTS, SEGMENT_INDEX, SensorConfiguration
from sparsepose.core.dataset import Dataset
from sparsepose.core.features import (
    HalfLayout,
    from_reference,
    input_quaternions,
    mean_pose,
    motion_quaternions,
    to_reference,
)
from sparsepose.core.model import MeanPose, PoseModel
from sparsepose.core.motion import past_index, trial_starts

from . import prototypes
from .samples import select_frames
from .temporal import MotionSpec

#: Bytes of one (queries × database) float32 block of angles.
BLOCK_BYTES = 32 << 20


@dataclass(frozen=True)
class FeatureWeights:
    """``orientation``: one weight per orientation feature of a half (missing: 1); ``motion``: the
    weight of every motion feature."""

    orientation: tuple[float, ...] = ()
    motion: float = 1.0

    def vector(self, n_orient: int, n_motion: int) -> np.ndarray:
        w = np.ones(n_orient + n_motion)
        w[: min(n_orient, len(self.orientation))] = self.orientation[:n_orient]
        w[n_orient:] = self.motion
        return w


def features(
    layout: HalfLayout, ref: np.ndarray, now: np.ndarray, pasts: list[np.ndarray], spec: MotionSpec
) -> np.ndarray:
    """(N, n_features + len(pasts) · n_motion, 4): orientation features, then each Δ's motion."""
    parts = [to_reference(input_quaternions(layout, now), ref)]
    parts += [motion_quaternions(layout, now, p, spec.frame) for p in pasts]
    return np.concatenate(parts, axis=1)


def feature_angles(query: np.ndarray, db: np.ndarray) -> np.ndarray:
    """``arccos(|⟨q_s, p_n,s⟩|)`` of queries (B, S, 4) against db (S, 4, N): (S, B, N) float32."""
    out = np.empty((db.shape[0], query.shape[0], db.shape[2]), dtype=np.float32)
    for s in range(db.shape[0]):
        dot = np.abs(np.matmul(query[:, s, :].astype(np.float32), db[s]))
        np.minimum(dot, 1.0, out=dot)
        out[s] = np.arccos(dot)
    return out


def knn_weighted(angles: np.ndarray, w: np.ndarray, k: int) -> tuple[np.ndarray, np.ndarray]:
    """Indices and weighted eq. 1 distances (B, k) of the k nearest (unordered), from
    :func:`feature_angles`."""
    w = np.asarray(w, dtype=np.float32) * np.float32(2.0 / float(np.sum(w)))
    dist = np.tensordot(w, angles, axes=(0, 0))
    k = min(k, angles.shape[2])
    idx = np.argpartition(dist, k - 1, axis=1)[:, :k]
    return idx, np.take_along_axis(dist, idx, axis=1)


def predict_weighted(
    query: np.ndarray, db: np.ndarray, outputs: np.ndarray, k: int, weights: list[np.ndarray]
) -> list[np.ndarray]:
    """Eqs. 1 (weighted), 3 and 2 for queries (B, S, 4), once per weight vector (the angles are
    computed once): a list of (B, O, 4) unit quaternions."""
    table = nns.OutputTable.of(outputs)
    step = max(1, BLOCK_BYTES // (4 * db.shape[0] * db.shape[2]))
    parts: list[list[np.ndarray]] = [[] for _ in weights]
    for b0 in range(0, len(query), step):
        angles = feature_angles(query[b0 : b0 + step], db)
        for part, w in zip(parts, weights, strict=True):
            idx, d = knn_weighted(angles, w, k)
            part.append(nns.weighted_pose(table, idx, nns.eq3_weights(d), np.argmin(d, axis=1)))
    return [np.concatenate(p) if p else np.zeros((0, outputs.shape[1], 4)) for p in parts]


@dataclass
class WeightedNNSHalf:
    layout: HalfLayout
    input_ref: np.ndarray
    output_ref: np.ndarray
    prototype_inputs: np.ndarray  # (P, S, 4)
    prototype_outputs: np.ndarray  # (P, n_out, 4)
    _db: dict = field(default_factory=dict, repr=False)

    def database(self, quantized: bool) -> tuple[np.ndarray, np.ndarray]:
        if quantized not in self._db:
            p, o = self.prototype_inputs, self.prototype_outputs
            if quantized:
                p, o = fakequant.fake_quant_input(p), fakequant.fake_quant_input(o)
            self._db[quantized] = (nns.as_database(p), np.asarray(o, dtype=np.float32))
        return self._db[quantized]


@dataclass
class WeightedNNSModel:
    config: SensorConfiguration
    spec: MotionSpec
    frame_rate: float
    halves: dict[str, WeightedNNSHalf]
    baseline: MeanPose
    k: int = 500

    def predict_trial(self, world: np.ndarray, weights: FeatureWeights, quantized: bool = False) -> np.ndarray:
        """(N, 23, 4) world orientations of one contiguous trial → (N, 23, 4) pelvis-relative."""
        return self.predict_trial_many(world, [weights], quantized)[0]

    def predict_trial_many(
        self, world: np.ndarray, weights: list[FeatureWeights], quantized: bool = False, rows: slice = slice(None)
    ) -> list[np.ndarray]:
        """:meth:`predict_trial` for several weightings at once, at the frames ``rows`` of the trial."""
        world = np.asarray(world, dtype=np.float64)
        n = len(world)
        pasts = [world[past_index(np.arange(n), np.zeros(n), d)][rows] for d in self.spec.frames(self.frame_rate)]
        world = world[rows]
        base = np.zeros((len(world), NUM_SEGMENTS, 4))
        base[..., 0] = 1.0
        idx = list(self.config.indices)
        base[:, idx] = qt.canonical(qt.normalize(qt.relative(world[:, :1], world[:, idx])))
        outs = [base.copy() for _ in weights]
        for hm in self.halves.values():
            if not hm.layout.outputs:
                continue
            q = features(hm.layout, hm.input_ref, world, pasts, self.spec)
            if quantized:
                q = fakequant.fake_quant_input(q)
            db, table = hm.database(quantized)
            ws = [w.vector(hm.layout.n_features, q.shape[1] - hm.layout.n_features) for w in weights]
            cols = [SEGMENT_INDEX[s] for s in hm.layout.outputs]
            for out, y in zip(outs, predict_weighted(q, db, table, self.k, ws), strict=True):
                out[:, cols] = from_reference(y, hm.output_ref)
        return outs


def build(
    ds: Dataset, config: SensorConfiguration, spec: MotionSpec, k: int = 500, stride: int = 1
) -> WeightedNNSModel:
    """The database of the (strided) trial frames of ``ds``, with the history from the full recording."""
    frames = select_frames(ds, stride=stride)
    starts = trial_starts(ds)[frames]
    now = np.asarray(ds.quat[frames], dtype=np.float64)
    pasts = [np.asarray(ds.quat[past_index(frames, starts, d)], dtype=np.float64) for d in spec.frames(ds.frame_rate)]
    subject = ds.frame_subject()[frames]
    baseline = MeanPose.fit(now, sorted({ds.subjects[s] for s in np.unique(subject)}))
    halves = {}
    for half in HALVES:
        layout = HalfLayout.of(config, half, False)
        in_ref = mean_pose(input_quaternions(layout, now)).astype(np.float32)
        outs = qt.relative(now[:, :1], now[:, [SEGMENT_INDEX[s] for s in layout.outputs]])
        out_ref = mean_pose(outs).astype(np.float32) if layout.outputs else np.zeros((0, 4), np.float32)
        feats = features(layout, in_ref, now, pasts, spec).astype(np.float32)
        y = to_reference(outs, out_ref).astype(np.float32) if layout.outputs else outs.astype(np.float32)
        halves[half] = WeightedNNSHalf(layout, in_ref, out_ref, feats, y)
    return WeightedNNSModel(config, spec, float(ds.frame_rate), halves, baseline, k)


def prune(model: WeightedNNSModel, p: int, k: int, seed: int = 0) -> WeightedNNSModel:
    """The model with each half's database pruned to ``p`` k-means prototypes (eq. 1 k-means over all
    its features, motion included, :func:`.prototypes.select`; centre inputs, cluster-mean outputs)
    and ``k`` neighbours: the size a microcontroller holds."""
    halves = {}
    for name, hm in model.halves.items():
        if not hm.layout.outputs:
            halves[name] = hm
            continue
        ins, outs, _info = prototypes.select(hm.prototype_inputs, hm.prototype_outputs, p, seed=seed)
        halves[name] = WeightedNNSHalf(hm.layout, hm.input_ref, hm.output_ref, ins, outs)
    return WeightedNNSModel(model.config, model.spec, model.frame_rate, halves, model.baseline, k)


def database_bytes(model: WeightedNNSModel | PoseModel) -> int:
    """Bytes of the prototype tables as int16 (Q14) components, both halves (an NNS ``PoseModel`` too)."""
    tables = [t for h in model.halves.values() for t in (h.prototype_inputs, h.prototype_outputs) if t is not None]
    return 2 * sum(int(t.size) for t in tables)
