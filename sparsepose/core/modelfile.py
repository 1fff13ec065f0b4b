"""The versioned model file (``.spz``): a zip of ``model.json`` (the manifest) and ``.npy`` arrays.

docs/model_format.md describes the schema. The content hash is the sha256 over the canonical JSON of
the manifest without its ``content_hash`` field, followed by, for every array member in sorted name
order, the member name, its dtype string, its shape and its raw C-order bytes. It identifies the
model: codegen embeds it in the firmware and the host tool compares it with the device's.
"""

from __future__ import annotations

import hashlib
import io
import json
import zipfile
from pathlib import Path

import numpy as np

from sparsepose.core import combine, modelcheck
from sparsepose.core.body import HALVES, SEGMENTS, SensorConfiguration, sensor_configuration
from sparsepose.core.errors import SparseposeError
from sparsepose.core.features import HalfLayout
from sparsepose.core.fileio import atomic_path
from sparsepose.core.model import COMBINED, KINDS, DenseLayer, HalfModel, MeanPose, PoseModel
from sparsepose.core.motion import MotionFeatures
from sparsepose.core.quantisation import (
    ACT_MAX,
    ACT_MIN,
    Q_FRAC_BITS,
    WEIGHT_BITS,
    quantize_q14,
)

FORMAT_NAME = "sparsepose-model"
#: Version 2 added the ``baseline`` entry (the mean pose of the training data); version 1 files
#: still load, without it. Version 3 adds ``motion`` (:mod:`.motion`) and each half's
#: ``motion_segments``; it is written only for a model with motion (readers before it refuse such a
#: file by its version), every other model is still written as version 2. Version 4 adds
#: ``combination`` (the ``mlp+nns`` kind: both members in every half, :mod:`.combine`'s weight α); it
#: is written only for a combination model (with or without motion), so that readers before it
#: refuse such a file by its version.
FORMAT_VERSION = 4
COMBINED_VERSION = 4
MOTION_VERSION = 3
PLAIN_VERSION = 2
READABLE_VERSIONS = (1, 2, 3, 4)
BASELINE_MEMBER = "baseline/mean_pose.npy"
MANIFEST = "model.json"
_ZIP_DATE = (1980, 1, 1, 0, 0, 0)


def _half_manifest(name: str, hm: HalfModel, arrays: dict[str, np.ndarray]) -> dict:
    def put(key: str, arr: np.ndarray) -> str:
        member = f"{name}/{key}.npy"
        arrays[member] = np.ascontiguousarray(arr)
        return member

    entry: dict = {
        "inputs": list(hm.layout.inputs),
        "outputs": list(hm.layout.outputs),
        "feature_segments": list(hm.layout.feature_segments),
        "n_inputs": hm.n_inputs,
        "n_outputs": hm.n_outputs,
        "input_ref": put("input_ref", hm.input_ref.astype(np.float32)),
        "output_ref": put("output_ref", hm.output_ref.astype(np.float32)),
        "layers": [],
        "k": int(hm.k),
        "prototypes": None,
    }
    for i, (layer, q) in enumerate(zip(hm.layers, hm.quantized_layers(), strict=True)):
        entry["layers"].append(
            {
                "shape": list(layer.weight.shape),
                "hidden": bool(layer.hidden),
                "activation": "hardtanh" if layer.hidden else "linear",
                "weight": put(f"layer{i}/weight", layer.weight.astype(np.float32)),
                "bias": put(f"layer{i}/bias", layer.bias.astype(np.float32)),
                "weight_q": put(f"layer{i}/weight_q", q.weight),
                "bias_q": put(f"layer{i}/bias_q", q.bias),
                "multiplier": put(f"layer{i}/multiplier", q.multiplier),
                "shift": put(f"layer{i}/shift", q.shift),
            }
        )
    if hm.prototype_inputs is not None and hm.prototype_outputs is not None:
        entry["prototypes"] = int(hm.prototype_inputs.shape[0])
        entry["prototype_inputs"] = put("prototype_inputs", hm.prototype_inputs.astype(np.float32))
        entry["prototype_outputs"] = put("prototype_outputs", hm.prototype_outputs.astype(np.float32))
        entry["prototype_inputs_q14"] = put("prototype_inputs_q14", quantize_q14(hm.prototype_inputs))
        entry["prototype_outputs_q14"] = put("prototype_outputs_q14", quantize_q14(hm.prototype_outputs))
    if hm.n_motion:
        entry["motion_segments"] = list(hm.layout.inputs)
    return entry


def to_manifest(model: PoseModel) -> tuple[dict, dict[str, np.ndarray]]:
    """The manifest (without ``content_hash``) and the array members of a model."""
    if model.kind not in KINDS:
        raise SparseposeError(f"unknown model kind {model.kind!r}; kinds are {', '.join(KINDS)}")
    arrays: dict[str, np.ndarray] = {}
    manifest = {
        "format": FORMAT_NAME,
        "version": _version(model),
        "kind": model.kind,
        "config": model.config.to_json(),
        "pelvis_inclination": bool(model.pelvis_inclination),
        "segments": list(SEGMENTS),
        "quaternion": {
            "order": "wxyz",
            "frame": "pelvis-relative, then relative to the half's reference",
            "canonical": "w >= 0",
        },
        "quantisation": {
            "scheme": "docs/quantisation.md",
            "q_frac_bits": Q_FRAC_BITS,
            "input": "int16 Q14",
            "weight_bits": WEIGHT_BITS,
            "weight_scales": "per output channel, symmetric",
            "bias": "int32 at 2^-14 * s_w",
            "accumulator": "int32",
            "hidden_activation": {"type": "hardtanh", "min": ACT_MIN, "max": ACT_MAX},
            "output": "int16 Q14 (unnormalised quaternion components)",
        },
        "halves": {h: _half_manifest(h, model.halves[h], arrays) for h in HALVES},
        "baseline": _baseline_manifest(model.baseline, arrays),
        "meta": _jsonable(model.meta),
    }
    if model.motion is not None:
        manifest["motion"] = model.motion.to_json()
    if model.kind == COMBINED:
        if model.alpha is None:
            raise SparseposeError(f"an {COMBINED} model needs its combination weight α")
        manifest["combination"] = {
            "members": list(combine.MEMBERS),
            "alpha": combine.check_alpha(model.alpha),
            "rule": "sign-aligned weighted average of the members' raw outputs, normalised (docs/learners.md)",
        }
    return manifest, arrays


def _version(model: PoseModel) -> int:
    """The oldest format version that holds the model (module constants)."""
    if model.kind == COMBINED:
        return COMBINED_VERSION
    return MOTION_VERSION if model.motion is not None else PLAIN_VERSION


def _baseline_manifest(base: MeanPose | None, arrays: dict[str, np.ndarray]) -> dict | None:
    if base is None:
        return None
    arrays[BASELINE_MEMBER] = np.ascontiguousarray(base.rel, dtype=np.float32)
    return {
        "kind": "mean-pose",
        "mean_pose": BASELINE_MEMBER,
        "fitted_on": list(base.fitted_on),
        "frames": int(base.frames),
    }


def _jsonable(obj: object) -> object:
    return json.loads(json.dumps(obj, default=lambda o: o.item() if hasattr(o, "item") else str(o)))


def hash_content(manifest: dict, arrays: dict[str, np.ndarray]) -> str:
    h = hashlib.sha256()
    body = {k: v for k, v in manifest.items() if k != "content_hash"}
    h.update(json.dumps(body, sort_keys=True, separators=(",", ":")).encode())
    for name in sorted(arrays):
        a = np.ascontiguousarray(arrays[name])
        h.update(name.encode())
        h.update(a.dtype.str.encode())
        h.update(repr(tuple(a.shape)).encode())
        h.update(a.tobytes())
    return h.hexdigest()


def content_hash(model: PoseModel) -> str:
    """The hash the model would carry in its file."""
    return hash_content(*to_manifest(model))


def _npy_bytes(a: np.ndarray) -> bytes:
    buf = io.BytesIO()
    np.save(buf, a, allow_pickle=False)
    return buf.getvalue()


def save_model(model: PoseModel, path: str | Path, overwrite: bool = False) -> Path:
    """Write the model file atomically; sets and returns ``model.content_hash`` in the manifest."""
    manifest, arrays = to_manifest(model)
    manifest["content_hash"] = hash_content(manifest, arrays)
    model.content_hash = manifest["content_hash"]
    path = Path(path)
    with atomic_path(path, overwrite=overwrite) as tmp:
        with zipfile.ZipFile(tmp, "w", compression=zipfile.ZIP_DEFLATED) as zf:
            zf.writestr(zipfile.ZipInfo(MANIFEST, _ZIP_DATE), json.dumps(manifest, indent=1, sort_keys=True))
            for name in sorted(arrays):
                info = zipfile.ZipInfo(name, _ZIP_DATE)
                info.compress_type = zipfile.ZIP_DEFLATED
                zf.writestr(info, _npy_bytes(arrays[name]))
    return path


def read_manifest(path: str | Path) -> dict:
    """Only the manifest of a model file (cheap: no arrays are read)."""
    manifest, _ = _read(Path(path), arrays=False)
    return manifest


def _read(path: Path, arrays: bool = True) -> tuple[dict, dict[str, np.ndarray]]:
    if not path.is_file():
        raise SparseposeError(f"{path}: no such model file")
    out: dict[str, np.ndarray] = {}
    # npzcheck (via modelcheck) checks the archive's members, sizes and npy headers before reading.
    try:
        manifest = json.loads(modelcheck.read_manifest_bytes(path).decode())
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise SparseposeError(f"{path}: corrupt model file (the manifest is not JSON: {str(exc)[:200]})") from None
    if not isinstance(manifest, dict) or manifest.get("format") != FORMAT_NAME:
        raise SparseposeError(f"{path}: not a sparsepose model (format {_get(manifest, 'format')!r})")
    if manifest.get("version") not in READABLE_VERSIONS:
        raise SparseposeError(
            f"{path}: model format version {manifest.get('version')!r} is not supported (this "
            f"sparsepose reads versions {', '.join(map(str, READABLE_VERSIONS))}); retrain it with "
            "`sparsepose train`"
        )
    if arrays:
        out = modelcheck.read_arrays(path)
    return manifest, out


def _get(obj: object, key: str) -> object:
    return obj.get(key) if isinstance(obj, dict) else None


def _array(path: Path, arrays: dict[str, np.ndarray], member: str | None, what: str) -> np.ndarray:
    if not isinstance(member, str) or member not in arrays:
        raise SparseposeError(f"{path}: corrupt model file (missing member {member!r} for {what})")
    return arrays[member]


def _half(
    path: Path,
    name: str,
    entry: dict,
    config: SensorConfiguration,
    incl: bool,
    arrays: dict[str, np.ndarray],
    motion: MotionFeatures | None,
) -> HalfModel:
    layout = HalfLayout.of(config, name, incl)
    if list(layout.inputs) != entry.get("inputs") or list(layout.outputs) != entry.get("outputs"):
        raise SparseposeError(
            f"{path}: the {name} half's segments {entry.get('inputs')} -> {entry.get('outputs')} do not match "
            f"configuration {config.name} in this body model"
        )
    layers = [
        DenseLayer(
            weight=_array(path, arrays, ly.get("weight"), f"{name} layer {i} weight"),
            bias=_array(path, arrays, ly.get("bias"), f"{name} layer {i} bias"),
            hidden=bool(ly.get("hidden")),
        )
        for i, ly in enumerate(entry.get("layers", []))
    ]
    hm = HalfModel(
        layout=layout,
        input_ref=_array(path, arrays, entry.get("input_ref"), f"{name} input_ref"),
        output_ref=_array(path, arrays, entry.get("output_ref"), f"{name} output_ref"),
        layers=layers,
        k=int(entry.get("k", 0)),
    )
    if motion is not None and layout.outputs:
        if entry.get("motion_segments") != list(layout.inputs):
            raise SparseposeError(
                f"{path}: the {name} half's motion segments {entry.get('motion_segments')} are not its inputs "
                f"{list(layout.inputs)}"
            )
        hm.n_motion = len(layout.inputs)
    if entry.get("prototypes") is not None:
        hm.prototype_inputs = _array(path, arrays, entry.get("prototype_inputs"), f"{name} prototype inputs")
        hm.prototype_outputs = _array(path, arrays, entry.get("prototype_outputs"), f"{name} prototype outputs")
    return hm


def _baseline(path: Path, entry: object, arrays: dict[str, np.ndarray]) -> MeanPose | None:
    """The stored mean pose (version 2), or None (version 1, or a model built without one)."""
    if entry is None:
        return None
    if not isinstance(entry, dict):
        raise SparseposeError(f"{path}: corrupt model manifest (baseline is {type(entry).__name__}, not an object)")
    rel = _array(path, arrays, entry.get("mean_pose"), "the baseline mean pose")
    if rel.shape != (len(SEGMENTS), 4):
        raise SparseposeError(f"{path}: corrupt model file (baseline mean pose has shape {rel.shape}, not (23, 4))")
    return MeanPose(rel, tuple(str(s) for s in entry.get("fitted_on", [])), int(entry.get("frames", 0)))


def _motion(path: Path, manifest: dict) -> MotionFeatures | None:
    try:
        return MotionFeatures.from_json(manifest.get("motion"))
    except SparseposeError as exc:
        raise SparseposeError(f"{path}: corrupt model manifest (motion: {exc})") from None


def _alpha(path: Path, manifest: dict, kind: str) -> float | None:
    """The combination weight of a version-4 ``mlp+nns`` file; None for every other kind."""
    entry = manifest.get("combination")
    if kind != COMBINED:
        if entry is not None:
            raise SparseposeError(f"{path}: corrupt model manifest (a combination entry in a {kind} model)")
        return None
    if manifest.get("version") != COMBINED_VERSION or not isinstance(entry, dict):
        raise SparseposeError(f"{path}: corrupt model manifest (an {COMBINED} model without a version-4 combination)")
    if entry.get("members") != list(combine.MEMBERS) or isinstance(entry.get("alpha"), bool):
        raise SparseposeError(f"{path}: corrupt model manifest (combination members {entry.get('members')!r})")
    try:
        return combine.check_alpha(entry.get("alpha"))  # type: ignore[arg-type]
    except (SparseposeError, TypeError, ValueError):
        raise SparseposeError(f"{path}: corrupt model manifest (combination α {entry.get('alpha')!r})") from None


def load_model(path: str | Path, expect_config: str | None = None) -> PoseModel:
    """Read and verify a model file; ``expect_config`` ("A".."F" or a segment list) must match."""
    path = Path(path)
    manifest, arrays = _read(path)
    stored = manifest.get("content_hash")
    if stored != hash_content(manifest, arrays):
        raise SparseposeError(f"{path}: corrupt model file (content hash does not match its contents)")
    try:
        cfg = manifest["config"]
        config = SensorConfiguration(str(cfg["name"]), tuple(cfg["segments"]))
        incl = bool(manifest["pelvis_inclination"])
        kind = manifest["kind"]
        if kind not in KINDS:
            raise SparseposeError(f"{path}: unknown model kind {kind!r}")
        if manifest.get("segments") != list(SEGMENTS):
            raise SparseposeError(f"{path}: the model's segment list differs from the 23-segment model")
        version = manifest.get("version")
        motion = _motion(path, manifest) if version in (MOTION_VERSION, COMBINED_VERSION) else None
        if version == MOTION_VERSION and motion is None:
            raise SparseposeError(f"{path}: corrupt model manifest (format version 3 without a motion entry)")
        alpha = _alpha(path, manifest, kind)
        halves = {h: _half(path, h, manifest["halves"][h], config, incl, arrays, motion) for h in HALVES}
        baseline = _baseline(path, manifest.get("baseline"), arrays)
        meta = dict(manifest.get("meta") or {})
    except (KeyError, TypeError, AttributeError, ValueError, OverflowError) as exc:
        raise SparseposeError(f"{path}: corrupt model manifest (missing or bad field {exc})") from None
    if expect_config is not None:
        want = sensor_configuration(expect_config)
        if want.segments != config.segments:
            raise SparseposeError(
                f"{path}: the model was trained for sensor configuration {config.name} "
                f"({', '.join(config.segments)}), not {want.name} ({', '.join(want.segments)})"
            )
    model = PoseModel(kind, config, incl, halves, meta, str(stored), baseline, motion, alpha)
    return modelcheck.check_model(model, path, manifest, arrays)
