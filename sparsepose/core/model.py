"""The model API shared by the learners, the evaluation, codegen and the host tool.

A :class:`PoseModel` holds one :class:`HalfModel` per body half. Each half maps its feature
quaternions (see :mod:`.features`: pelvis-relative sensed segments, optionally the pelvis
inclination, expressed relative to ``input_ref`` and sign-canonicalised) to its output segments
(relative to ``output_ref``), either with an MLP (``layers``) or with the paper's NNS over a
database of prototypes, or (kind ``mlp+nns``) with both, their outputs combined by
:mod:`.combine` with the model's weight ``alpha``. :meth:`PoseModel.predict` combines both halves
into a full 23-segment, pelvis-relative pose.
"""

from __future__ import annotations

from dataclasses import dataclass, field

import numpy as np

from sparsepose.core import combine, fakequant, nns
from sparsepose.core import quaternion as qt
from sparsepose.core.body import HALVES, NUM_SEGMENTS, SEGMENT_INDEX, SensorConfiguration
from sparsepose.core.errors import SparseposeError
from sparsepose.core.features import (
    HalfLayout,
    from_reference,
    input_quaternions,
    mean_pose,
    motion_quaternions,
    to_reference,
)
from sparsepose.core.motion import MotionFeatures
from sparsepose.core.nnsindex import MIN_INDEXED
from sparsepose.core.quantisation import QuantizedLayer, quantize_layer

KINDS = ("mlp", "nns", "mlp+nns")
#: The combination kind: both members per half (:mod:`.combine`).
COMBINED = "mlp+nns"
#: Queries to a large NNS database before its cluster index is built (see HalfModel._database).
INDEX_AFTER_QUERIES = 1000


@dataclass
class DenseLayer:
    """``y = W x + b``; hidden layers apply hardtanh (clamp to [-1, 1])."""

    weight: np.ndarray  # (out, in) float32
    bias: np.ndarray  # (out,) float32
    hidden: bool


def mlp_forward(layers: list[DenseLayer], x: np.ndarray) -> np.ndarray:
    """Float forward pass (float64 arithmetic) of (N, in) inputs: (N, out)."""
    h = np.asarray(x, dtype=np.float64)
    for layer in layers:
        h = h @ layer.weight.astype(np.float64).T + layer.bias.astype(np.float64)
        if layer.hidden:
            h = np.clip(h, -1.0, 1.0)
    return h


def mlp_forward_fake_quant(layers: list[DenseLayer], x: np.ndarray) -> np.ndarray:
    """The integer scheme emulated in float: Q14 inputs/activations, int8 per-channel weights."""
    h = fakequant.fake_quant_input(x)
    for layer in layers:
        w = fakequant.fake_quant_weight(layer.weight)
        b = fakequant.fake_quant_bias(layer.bias, layer.weight)
        h = fakequant.requantize_real(h @ w.T + b, layer.hidden)
    return h


@dataclass
class HalfModel:
    layout: HalfLayout
    input_ref: np.ndarray  # (n_features, 4)
    output_ref: np.ndarray  # (n_out, 4)
    layers: list[DenseLayer] = field(default_factory=list)
    prototype_inputs: np.ndarray | None = None  # NNS: (P, n_features, 4), reference-relative canonical
    prototype_outputs: np.ndarray | None = None  # NNS: (P, n_out, 4), reference-relative canonical
    k: int = 0
    #: NNS with motion: the feature quaternions after the orientation features, one per input sensor
    #: (``motion_quaternions``, :mod:`.motion`); 0 without motion.
    n_motion: int = 0
    _db: dict = field(default_factory=dict, repr=False, compare=False)

    @property
    def n_inputs(self) -> int:
        return self.layout.n_features * 4

    @property
    def n_outputs(self) -> int:
        return len(self.layout.outputs) * 4

    def quantized_layers(self) -> list[QuantizedLayer]:
        return [quantize_layer(layer.weight, layer.bias, layer.hidden) for layer in self.layers]

    def features(self, inputs: np.ndarray, past: np.ndarray | None = None) -> np.ndarray:
        """Reference-relative canonical feature quaternions (N, n_features, 4) of world inputs, then,
        with motion, each input sensor's ``canonical(past⁻¹ ⊗ now)`` (N, n_features + n_motion, 4).

        ``inputs``/``past``: (N, 23, 4) or (N, len(layout.inputs), 4) world orientations, pelvis
        first, at t and t − Δ; ``past=None``: zero motion (a stateless prediction).
        """
        x = to_reference(input_quaternions(self.layout, inputs), self.input_ref)
        if not self.n_motion:
            return x
        m = motion_quaternions(self.layout, inputs, inputs if past is None else past)
        return np.concatenate([x, m], axis=1)

    def _database(self, quantized: bool, queries: int) -> tuple[nns.Database, np.ndarray]:
        """The NNS search structure and the prototype outputs (float, or on the Q14 grid).

        A large database (``nnsindex.MIN_INDEXED`` poses or more) gets its cluster index once
        ``INDEX_AFTER_QUERIES`` queries have been asked in all (building it costs about as much as
        that many full scans); before that, and for small databases, the full scan.
        """
        key = "q" if quantized else "f"
        entry = self._db.get(key)
        if entry is None:
            assert self.prototype_inputs is not None and self.prototype_outputs is not None
            proto, outs = self.prototype_inputs, self.prototype_outputs
            if quantized:
                proto, outs = fakequant.fake_quant_input(proto), fakequant.fake_quant_input(outs)
            entry = self._db[key] = {
                "inputs": np.asarray(proto, dtype=np.float32),
                "outputs": np.asarray(outs, dtype=np.float32),
                "asked": 0,
                "scan": None,
                "index": None,
            }
        entry["asked"] += queries
        if entry["index"] is None and len(entry["inputs"]) >= MIN_INDEXED and entry["asked"] >= INDEX_AFTER_QUERIES:
            entry["index"], entry["scan"] = nns.database(entry["inputs"]), None
        if entry["index"] is not None:
            return entry["index"], entry["outputs"]
        if entry["scan"] is None:
            entry["scan"] = nns.as_database(entry["inputs"])
        return entry["scan"], entry["outputs"]

    def _mlp_reference(self, feats: np.ndarray, quantized: bool) -> np.ndarray:
        """The MLP's raw outputs (N, n_out, 4) of the orientation features (the first n_features)."""
        n = feats.shape[0]
        x = feats[:, : self.layout.n_features].reshape(n, -1)
        fwd = mlp_forward_fake_quant if quantized else mlp_forward
        return fwd(self.layers, x).reshape(n, -1, 4)

    def _nns_reference(self, feats: np.ndarray, quantized: bool) -> np.ndarray:
        if quantized:
            feats = fakequant.fake_quant_input(feats)
        db, outs = self._database(quantized, len(feats))
        return nns.predict(feats, db, outs, self.k)

    def predict_reference(self, feats: np.ndarray, quantized: bool = False, alpha: float | None = None) -> np.ndarray:
        """Raw reference-relative outputs (N, n_out, 4) (unnormalised for the MLP).

        ``alpha``: a combination half (MLP layers and NNS prototypes, kind ``mlp+nns``) returns
        :func:`.combine.combine_pair` of both members' outputs with the MLP's weight ``alpha`` (quantised
        to the device's Q14 weight when ``quantized``); None for a single learner.
        """
        has_protos = self.prototype_inputs is not None and self.prototype_outputs is not None
        if alpha is not None:
            if not self.layers or not has_protos:
                raise SparseposeError(f"{self.layout.half} half of a combination needs MLP layers and NNS prototypes")
            a = combine.quantised_alpha(alpha) if quantized else alpha
            return combine.combine_pair(self._mlp_reference(feats, quantized), self._nns_reference(feats, quantized), a)
        if self.layers:
            return self._mlp_reference(feats, quantized)
        if not has_protos:
            raise SparseposeError(f"{self.layout.half} half has neither MLP layers nor NNS prototypes")
        return self._nns_reference(feats, quantized)

    def predict(
        self, inputs: np.ndarray, quantized: bool = False, past: np.ndarray | None = None, alpha: float | None = None
    ) -> np.ndarray:
        """Pelvis-relative unit output quaternions (N, n_out, 4), w >= 0 (``past``: :meth:`features`;
        ``alpha``: :meth:`predict_reference`)."""
        y = self.predict_reference(self.features(inputs, past), quantized, alpha)
        return from_reference(y, self.output_ref)


#: The mean-pose baseline is fitted on at most this many (evenly strided) training frames.
MEAN_POSE_MAX_FRAMES = 200_000


@dataclass
class MeanPose:
    """The mean pelvis-relative pose of a model's own training data: the floor a learner must beat.

    ``rel[i] = mean_pose(q_pelvis⁻¹ ⊗ q_i)`` over the training frames (:func:`.features.mean_pose`:
    sign-aligned arithmetic mean, normalised), the pelvis the identity. It is stored in the model
    file so that an evaluation compares the learner with the average pose of the *same* data it was
    trained on — never with one fitted on the test frames, which would have seen the answers.
    """

    rel: np.ndarray  # (23, 4) float32, w >= 0, rel[0] = identity
    fitted_on: tuple[str, ...]  # the training subjects
    frames: int  # training frames it was fitted on

    @classmethod
    def fit(
        cls, world: np.ndarray, fitted_on: tuple[str, ...] | list[str], max_frames: int = MEAN_POSE_MAX_FRAMES
    ) -> MeanPose:
        """Mean pose of (N, 23, 4) world orientations (strided evenly to at most ``max_frames``)."""
        world = np.asarray(world)
        if world.ndim != 3 or world.shape[1:] != (NUM_SEGMENTS, 4) or world.shape[0] == 0:
            raise SparseposeError(f"the mean pose needs (frames>0, 23, 4) orientations, got shape {world.shape}")
        step = max(1, -(-world.shape[0] // max_frames))
        w = np.asarray(world[::step], dtype=np.float64)
        rel = mean_pose(qt.relative(w[:, :1], w))
        rel[0] = qt.IDENTITY
        return cls(rel.astype(np.float32), tuple(fitted_on), int(world.shape[0]))


@dataclass
class PoseModel:
    kind: str
    config: SensorConfiguration
    pelvis_inclination: bool
    halves: dict[str, HalfModel]
    meta: dict = field(default_factory=dict)
    content_hash: str = ""
    baseline: MeanPose | None = None  # None: a model file from before format version 2
    motion: MotionFeatures | None = None  # None: the paper's single-frame features
    #: ``mlp+nns``: the MLP member's weight α in [0, 1] (:mod:`.combine`); None for every other kind.
    alpha: float | None = None

    def _sensed(self, world: np.ndarray) -> np.ndarray:
        """World orientations of the sensed segments, (N, len(config.segments), 4) in config order."""
        world = np.asarray(world, dtype=np.float64)
        if world.ndim == 2:
            world = world[None]
        if world.ndim != 3 or world.shape[-1] != 4:
            raise SparseposeError(f"expected (frames, segments, 4) orientations, got shape {world.shape}")
        n_sensed = len(self.config.segments)
        if world.shape[1] == NUM_SEGMENTS and n_sensed != NUM_SEGMENTS:
            return world[:, list(self.config.indices)]
        if world.shape[1] == n_sensed:
            return world
        raise SparseposeError(
            f"expected 23 segments or the {n_sensed} sensed segments of configuration {self.config.name} "
            f"({', '.join(self.config.segments)}), got {world.shape[1]} columns"
        )

    def _predict(self, world: np.ndarray, quantized: bool, past: np.ndarray | None) -> np.ndarray:
        sensed = self._sensed(world)
        sensed_past = None if past is None or self.motion is None else self._sensed(past)
        if sensed_past is not None and sensed_past.shape != sensed.shape:
            raise SparseposeError(f"past orientations have shape {sensed_past.shape}, the frames {sensed.shape}")
        n = sensed.shape[0]
        out = np.zeros((n, NUM_SEGMENTS, 4))
        out[..., 0] = 1.0
        pelvis = sensed[:, :1]
        rel = qt.canonical(qt.normalize(qt.relative(pelvis, sensed)))
        for j, seg in enumerate(self.config.segments):
            if seg != "Pelvis":
                out[:, SEGMENT_INDEX[seg]] = rel[:, j]
        col = {s: j for j, s in enumerate(self.config.segments)}
        for half in HALVES:
            hm = self.halves[half]
            if not hm.layout.outputs:
                continue
            cols = [col[s] for s in hm.layout.inputs]
            past_cols = None if sensed_past is None else sensed_past[:, cols]
            pred = hm.predict(sensed[:, cols], quantized, past_cols, self.alpha if self.kind == COMBINED else None)
            out[:, [SEGMENT_INDEX[s] for s in hm.layout.outputs]] = pred
        return out

    def predict(self, world: np.ndarray, past: np.ndarray | None = None) -> np.ndarray:
        """(N, 23, 4) or (N, len(config.segments), 4) world orientations → (N, 23, 4) pelvis-relative.

        ``past``: the same frames' orientations Δ earlier (:mod:`.motion`; a model with motion only),
        None for zero motion (each frame on its own, as a device's INFER).
        """
        return self._predict(world, quantized=False, past=past)

    def predict_fake_quant(self, world: np.ndarray, past: np.ndarray | None = None) -> np.ndarray:
        """As :meth:`predict`, with Q14 inputs and the MLP's integer scheme emulated in float."""
        return self._predict(world, quantized=True, past=past)
