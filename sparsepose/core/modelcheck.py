"""Structural validity of a loaded model: what a correct content hash does not prove.

The hash in a model file proves that the arrays are the ones the manifest was written with, not
that they make a model: a file built by hand (or by a buggy tool) with a transposed weight matrix,
NaN weights or a ``k`` larger than its database hashes just as well and then fails deep inside
``eval``, or — worse — ``codegen`` writes headers from it. :func:`check_model` is run by
``modelfile.load_model`` on every load, so ``eval``, ``codegen``, ``export-onnx``, ``budget`` and
``device start`` all refuse the same broken file with the same message. Per half it checks:

* references: ``input_ref`` (n_features, 4), ``output_ref`` (n_out, 4), float, finite, unit norm;
* the kind matches the arrays: an MLP half has layers and no prototypes, an NNS half prototypes
  and no layers, an ``mlp+nns`` half both (a half with no outputs has neither); a combination has
  its weight α in [0, 1], no other kind has one;
* MLP: weights ``W_i`` of shape (out_i, in_i) with ``in_0 = 4·n_features``, ``in_i = out_{i-1}``,
  ``out_last = 4·n_out``; biases (out_i,); hidden flags on all but the last layer; every hidden
  width within 1..``MAX_HIDDEN`` and at most ``MAX_LAYERS`` layers; all finite;
* motion (:mod:`.motion`): NNS and ``mlp+nns`` models only (the NNS member reads it), one motion
  feature per input sensor of a half that estimates segments;
* NNS: prototypes (P, n_features + n_motion, 4) and (P, n_out, 4) with the same P ≥ 1, components within
  [-1 - tol, 1 + tol], ``1 ≤ k ≤ P``;
* the baseline mean pose, when present: (23, 4), finite, unit norm;
* with the manifest: its declared ``shape``, ``n_inputs``, ``n_outputs`` and ``prototypes``
  agree with the arrays, and the stored quantised members equal what ``quantize_layer``
  computes from the float parameters (a C reader of the file would use those).
"""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sparsepose.core import combine, npzcheck
from sparsepose.core.body import NUM_SEGMENTS
from sparsepose.core.errors import SparseposeError
from sparsepose.core.model import COMBINED, HalfModel, PoseModel
from sparsepose.core.quantisation import quantize_layer

MAX_LAYERS = 16
MAX_HIDDEN = 8192
#: Quaternion components and norms may exceed 1 only by float rounding of what training wrote.
UNIT_TOLERANCE = 1e-3


def check_model(
    model: PoseModel,
    source: str | Path = "model",
    manifest: dict | None = None,
    arrays: dict[str, np.ndarray] | None = None,
) -> PoseModel:
    """Raise :class:`SparseposeError` naming the file, half and array at the first inconsistency."""
    if model.motion is not None and model.kind not in ("nns", COMBINED):
        raise SparseposeError(
            f"{source}: motion features are supported for nns and {COMBINED} models only, not {model.kind}"
        )
    if (model.alpha is not None) != (model.kind == COMBINED):
        raise SparseposeError(f"{source}: a combination weight α belongs to {COMBINED} models only (kind {model.kind})")
    if model.alpha is not None:
        try:
            combine.check_alpha(model.alpha)
        except SparseposeError as exc:
            raise SparseposeError(f"{source}: {exc}") from None
    for name, hm in model.halves.items():
        want = len(hm.layout.inputs) if model.motion is not None and hm.layout.outputs else 0
        if hm.n_motion != want:
            raise SparseposeError(f"{source}: {name} half has {hm.n_motion} motion features, expected {want}")
        entry = manifest.get("halves", {}).get(name) if isinstance(manifest, dict) else None
        _check_half(f"{source}: {name} half", model.kind, hm, entry if isinstance(entry, dict) else None, arrays or {})
    if model.baseline is not None:
        _unit_rows(f"{source}: baseline mean pose", model.baseline.rel, (NUM_SEGMENTS, 4))
    return model


def _check_half(where: str, kind: str, hm: HalfModel, entry: dict | None, arrays: dict[str, np.ndarray]) -> None:
    n_feat, n_out = hm.layout.n_features, len(hm.layout.outputs)
    _unit_rows(f"{where}: input_ref", hm.input_ref, (n_feat, 4))
    _unit_rows(f"{where}: output_ref", hm.output_ref, (n_out, 4))
    has_protos = hm.prototype_inputs is not None or hm.prototype_outputs is not None
    if n_out == 0:
        if hm.layers or has_protos:
            raise SparseposeError(f"{where}: estimates no segments but carries learner parameters")
        return
    if kind == "mlp":
        if not hm.layers or has_protos:
            raise SparseposeError(f"{where}: an mlp model needs layers and no prototypes")
        _check_layers(where, hm, entry, arrays)
    elif kind == COMBINED:
        if not hm.layers or hm.prototype_inputs is None or hm.prototype_outputs is None:
            raise SparseposeError(f"{where}: an {COMBINED} model needs layers and prototypes")
        _check_layers(where, hm, entry, arrays)
        _check_prototypes(where, hm, entry)
    else:
        if hm.layers or hm.prototype_inputs is None or hm.prototype_outputs is None:
            raise SparseposeError(f"{where}: an nns model needs prototypes and no layers")
        _check_prototypes(where, hm, entry)
    if entry is not None and (entry.get("n_inputs") != hm.n_inputs or entry.get("n_outputs") != hm.n_outputs):
        raise SparseposeError(
            f"{where}: manifest declares {entry.get('n_inputs')!r} -> {entry.get('n_outputs')!r} values, "
            f"the layout has {hm.n_inputs} -> {hm.n_outputs}"
        )


def _check_layers(where: str, hm: HalfModel, entry: dict | None, arrays: dict[str, np.ndarray]) -> None:
    if len(hm.layers) > MAX_LAYERS:
        raise SparseposeError(f"{where}: {len(hm.layers)} layers, at most {MAX_LAYERS} are supported")
    width = hm.n_inputs
    last = len(hm.layers) - 1
    for i, layer in enumerate(hm.layers):
        w, b = np.asarray(layer.weight), np.asarray(layer.bias)
        what = f"{where}: layer {i}"
        if w.ndim != 2 or w.dtype.kind != "f":
            raise SparseposeError(f"{what}: weight must be a float matrix, has shape {w.shape} and dtype {w.dtype}")
        want_out = hm.n_outputs if i == last else w.shape[0]
        if w.shape[1] != width or w.shape[0] != want_out:
            raise SparseposeError(
                f"{what}: weight has shape {w.shape}, expected ({want_out if i == last else 'out'}, {width}) "
                f"(inputs must chain from the {hm.n_inputs} features to the {hm.n_outputs} outputs)"
            )
        if i != last and not 1 <= w.shape[0] <= MAX_HIDDEN:
            raise SparseposeError(f"{what}: hidden width {w.shape[0]} is outside 1..{MAX_HIDDEN}")
        if b.shape != (w.shape[0],) or b.dtype.kind != "f":
            raise SparseposeError(f"{what}: bias has shape {b.shape}, expected ({w.shape[0]},)")
        if layer.hidden != (i != last):
            raise SparseposeError(
                f"{what}: {'a hidden' if i != last else 'the output'} layer is marked "
                f"{'hidden' if layer.hidden else 'linear'}"
            )
        _finite(f"{what} weight", w)
        _finite(f"{what} bias", b)
        width = w.shape[0]
    if entry is not None:  # only once every shape is known to chain
        for i in range(len(hm.layers)):
            _check_stored_layer(f"{where}: layer {i}", hm, i, entry, arrays)


def _check_stored_layer(what: str, hm: HalfModel, i: int, entry: dict, arrays: dict[str, np.ndarray]) -> None:
    """The manifest's layer entry and stored quantised members agree with the float parameters."""
    layers = entry.get("layers")
    ly = layers[i] if isinstance(layers, list) and i < len(layers) and isinstance(layers[i], dict) else {}
    if ly.get("shape") != list(hm.layers[i].weight.shape):
        raise SparseposeError(
            f"{what}: manifest shape {ly.get('shape')!r} differs from the weight's {list(hm.layers[i].weight.shape)}"
        )
    layer = hm.layers[i]
    q = quantize_layer(layer.weight, layer.bias, layer.hidden)
    for key, want in (("weight_q", q.weight), ("bias_q", q.bias), ("multiplier", q.multiplier), ("shift", q.shift)):
        member = ly.get(key)
        if member is None:
            continue  # the quantised members are derived data, optional for a reader
        got = arrays.get(member) if isinstance(member, str) else None
        if got is None or got.shape != want.shape or got.dtype != want.dtype or not np.array_equal(got, want):
            raise SparseposeError(f"{what}: stored {key} does not match the quantised float parameters")


def _check_prototypes(where: str, hm: HalfModel, entry: dict | None) -> None:
    assert hm.prototype_inputs is not None and hm.prototype_outputs is not None
    pin, pout = np.asarray(hm.prototype_inputs), np.asarray(hm.prototype_outputs)
    n_feat, n_out = hm.layout.n_features + hm.n_motion, len(hm.layout.outputs)
    if pin.ndim != 3 or pin.shape[1:] != (n_feat, 4) or pin.shape[0] < 1:
        with_motion = f" ({hm.layout.n_features} orientation + {hm.n_motion} motion)" if hm.n_motion else ""
        raise SparseposeError(
            f"{where}: prototype inputs have shape {pin.shape}, expected (P >= 1, {n_feat}{with_motion}, 4)"
        )
    if pout.shape != (pin.shape[0], n_out, 4):
        raise SparseposeError(
            f"{where}: prototype outputs have shape {pout.shape}, expected ({pin.shape[0]}, {n_out}, 4) "
            "(one output pose per prototype)"
        )
    for what, arr in (("prototype inputs", pin), ("prototype outputs", pout)):
        if arr.dtype.kind != "f":
            raise SparseposeError(f"{where}: {what} must be float, not {arr.dtype}")
        _finite(f"{where}: {what}", arr)
        if np.abs(arr).max() > 1.0 + UNIT_TOLERANCE:
            raise SparseposeError(f"{where}: {what} hold components beyond ±1 (not unit quaternions)")
    if isinstance(hm.k, bool) or not 1 <= int(hm.k) <= pin.shape[0]:
        raise SparseposeError(f"{where}: k = {hm.k} neighbours is outside 1..{pin.shape[0]} (the prototypes)")
    if entry is not None and entry.get("prototypes") != pin.shape[0]:
        raise SparseposeError(
            f"{where}: manifest declares {entry.get('prototypes')!r} prototypes, the arrays hold {pin.shape[0]}"
        )


def _unit_rows(what: str, arr: np.ndarray, shape: tuple[int, int]) -> None:
    a = np.asarray(arr)
    if a.shape != shape or a.dtype.kind != "f":
        raise SparseposeError(f"{what} has shape {a.shape} and dtype {a.dtype}, expected float {shape}")
    _finite(what, a)
    norms = np.linalg.norm(a.astype(np.float64), axis=-1)
    if a.size and np.any(np.abs(norms - 1.0) > UNIT_TOLERANCE):
        row = int(np.argmax(np.abs(norms - 1.0)))
        raise SparseposeError(f"{what}: row {row} has norm {norms[row]:.6g}, not a unit quaternion")


def _finite(what: str, a: np.ndarray) -> None:
    if a.size and not np.isfinite(a).all():
        raise SparseposeError(f"{what} holds non-finite values (NaN or infinity)")


#: The ``.spz`` archive (docs/model_format.md): the manifest plus ``.npy`` members of the dtypes
#: the writer uses (float32 parameters and references, int8/int16/int32 quantised data), at most
#: 3 axes, float members finite. Member names come from the manifest, so shapes are checked by
#: :func:`check_model` once the model is assembled; the sizes here bound what is allocated.
MAX_MANIFEST_BYTES = 16 << 20
FILE_SCHEMA = npzcheck.Schema(
    what="sparsepose model",
    default=npzcheck.Member(("<f4", "|i1", "<i2", "<i4"), max_ndim=3, max_bytes=4 << 30),
    raw={"model.json": MAX_MANIFEST_BYTES},
)


def read_manifest_bytes(path: Path) -> bytes:
    """The manifest member after the archive's directory is checked (no arrays read)."""
    return npzcheck.read_archive(path, FILE_SCHEMA, arrays=False).raw["model.json"]


def read_arrays(path: Path) -> dict[str, np.ndarray]:
    """Every ``.npy`` member, each checked against :data:`FILE_SCHEMA` before it is allocated."""
    return npzcheck.read_archive(path, FILE_SCHEMA).arrays
