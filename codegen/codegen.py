"""C header generation from a model (jinja2 templates in ``templates/``), one header per family.

Outputs, in the ``--out`` folder:

* ``sp_model.h`` — sizes and constants the firmware library compiles against (workspace sizes,
  K_MAX, sensor count), the family header's name;
* ``sp_mlp.h``, ``sp_nns.h`` or ``sp_mlp_nns.h`` (kind ``mlp+nns``: both members per half and the
  weight α, ``SPM_ALPHA_Q14``) — the flash constants (weights, biases, multipliers, shifts or
  prototypes, reference quaternions, segment and sensor tables, arccos table) and the descriptors
  and the binary signature (hash bytes, per-half layer widths) that ``firmware/src/sp_model.c``
  exposes;
* ``sp_scheme.h`` — the integer scheme's constants (:mod:`.scheme`), the same header the firmware
  build generates for itself, so that the folder is complete.

The text depends only on the model (and the command line named in the banner), so the same model
gives byte-identical headers.
"""

from __future__ import annotations

import os
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import jinja2
import numpy as np

from sparsepose.core.body import SEGMENTS
from sparsepose.core.errors import SparseposeError
from sparsepose.core.fileio import atomic_path
from sparsepose.core.quantisation import MODEL_KIND_IDS, NNS_HIST_BINS, SHIFT_MAX, SHIFT_MIN, QuantizedLayer

from . import golden, scheme
from .golden import IntegerHalf, IntegerModel

TEMPLATE_DIR = Path(__file__).resolve().parent / "templates"
GENERATOR = "sparsepose codegen"
PAD_MULT = 1 << 30  # multiplier / shift of padded (all-zero) output rows: 0 maps to 0
PAD_SHIFT = 40


# --------------------------------------------------------------------------- C text helpers


def c_string(s: str) -> str:
    return '"' + s.replace("\\", "\\\\").replace('"', '\\"') + '"'


def c_values(values: Iterable[int], per_line: int = 16, indent: str = "    ") -> str:
    vals = [str(int(v)) for v in values]
    if not vals:
        return indent + "0"
    lines = [indent + ", ".join(vals[i : i + per_line]) + "," for i in range(0, len(vals), per_line)]
    return "\n".join(lines)


def c_quats(q: np.ndarray, indent: str = "    ") -> str:
    q = np.asarray(q).reshape(-1, 4)
    return "\n".join(f"{indent}{{{', '.join(str(int(v)) for v in row)}}}," for row in q) or f"{indent}{{0, 0, 0, 0}},"


def pad4(n: int) -> int:
    return (n + 3) // 4 * 4


# --------------------------------------------------------------------------- layer layout


def interleave_weights(w: np.ndarray) -> np.ndarray:
    """(out, in) int8 → the kernel's flash order (see firmware/include/sp_types.h)."""
    out, n_in = w.shape
    op, ip = pad4(out), pad4(n_in)
    full = np.zeros((op, ip), dtype=np.int8)
    full[:out, :n_in] = w
    blocks = full.reshape(op // 4, 4, ip // 4, 4).transpose(0, 2, 1, 3)  # (G, C, row, 4)
    return np.ascontiguousarray(blocks[..., [0, 2, 1, 3]]).reshape(-1)


def deinterleave_weights(flat: np.ndarray, out: int, n_in: int) -> np.ndarray:
    """Inverse of :func:`interleave_weights` (for tests)."""
    op, ip = pad4(out), pad4(n_in)
    blocks = np.asarray(flat, dtype=np.int8).reshape(op // 4, ip // 4, 4, 4)[..., [0, 2, 1, 3]]
    return blocks.transpose(0, 2, 1, 3).reshape(op, ip)[:out, :n_in]


@dataclass(frozen=True)
class LayerC:
    prefix: str
    n_in: int
    n_out: int
    in_pad: int
    out_pad: int
    hidden: int
    min_shift: int
    weight: str
    bias: str
    mult: str
    shift: str


def padded_requant(layer: QuantizedLayer) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Bias, multiplier and shift of a layer padded to a multiple of 4 outputs (the kernels compute 4
    rows per pass; padded rows get bias 0 and the PAD_MULT/PAD_SHIFT requantisation)."""
    n_out = layer.shape[0]
    op = pad4(n_out)
    bias = np.zeros(op, dtype=np.int64)
    bias[:n_out] = layer.bias
    mult = np.full(op, PAD_MULT, dtype=np.int64)
    mult[:n_out] = layer.multiplier
    shift = np.full(op, PAD_SHIFT, dtype=np.int64)
    shift[:n_out] = layer.shift
    return bias, mult, shift


def _layer_c(prefix: str, layer: QuantizedLayer) -> LayerC:
    n_out, n_in = layer.shape
    op = pad4(n_out)
    bias, mult, shift = padded_requant(layer)
    if np.any(shift < SHIFT_MIN) or np.any(shift > SHIFT_MAX):
        raise SparseposeError(f"{prefix}: a requantisation shift is outside {SHIFT_MIN}..{SHIFT_MAX}")
    return LayerC(
        prefix=prefix,
        n_in=n_in,
        n_out=n_out,
        in_pad=pad4(n_in),
        out_pad=op,
        hidden=int(layer.hidden),
        min_shift=int(shift.min()),
        weight=c_values(interleave_weights(layer.weight)),
        bias=c_values(bias, per_line=8),
        mult=c_values(mult, per_line=8),
        shift=c_values(shift),
    )


# --------------------------------------------------------------------------- rendering


def _env() -> jinja2.Environment:
    return jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATE_DIR)),
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
        trim_blocks=True,
        lstrip_blocks=True,
        autoescape=False,
    )


#: The family header of each model kind.
FAMILY = {"mlp": "sp_mlp.h", "nns": "sp_nns.h", golden.COMBINED: "sp_mlp_nns.h"}


def workspace_sizes(im: IntegerModel) -> dict[str, int]:
    """What sp_workspace must hold for ``im``: a combination needs both members' sizes (the MLP's
    output stays in one activation buffer while the NNS blends into the other)."""
    act = 4
    for h in im.halves:
        act = max(act, pad4(4 * h.n_nns_features), pad4(4 * h.n_outputs))
        for layer in h.layers:
            act = max(act, pad4(layer.shape[0]), pad4(layer.shape[1]))
    return {
        "act_len": act,
        "max_inputs": max(len(h.input_sensors) for h in im.halves),
        "max_outputs": max(max(h.n_outputs for h in im.halves), 1),
        "k_max": max(h.k for h in im.halves) if im.kind != "mlp" else 1,
        "max_protos": max((h.proto_in.shape[0] for h in im.halves if h.proto_in is not None), default=1),
        "hist_len": NNS_HIST_BINS if im.kind != "mlp" else 1,
    }


def layer_dims(h: IntegerHalf) -> list[int]:
    """MLP layer widths from input to output (e.g. [16, 250, 100, 48]); empty for NNS."""
    if not h.layers:
        return []
    return [h.layers[0].shape[1]] + [layer.shape[0] for layer in h.layers]


def hash_bytes(content_hash: str) -> bytes:
    """The model's sha256 content hash (64 hex digits) as its 32 bytes, refusing anything else."""
    try:
        raw = bytes.fromhex(content_hash)
    except ValueError:
        raw = b""
    if len(raw) != 32:
        raise SparseposeError(f"model content hash {content_hash!r} is not 64 hexadecimal digits")
    return raw


def _half_context(h: IntegerHalf) -> dict:
    p = f"spm_{h.half}"
    ctx = {
        "name": h.half,
        "prefix": p,
        "n_inputs": len(h.input_sensors),
        "input_sensors": c_values(h.input_sensors),
        "input_segments": c_values(h.input_segments),
        "input_names": ", ".join(SEGMENTS[i] for i in h.input_segments),
        "n_features": h.n_features,
        "n_motion": h.n_motion,
        "inclination": int(h.inclination),
        "n_outputs": h.n_outputs,
        "output_segments": c_values(h.output_segments) if h.n_outputs else "    0",
        "output_names": ", ".join(SEGMENTS[i] for i in h.output_segments),
        "input_ref": c_quats(h.input_ref),
        "output_ref": c_quats(h.output_ref),
        "layers": [_layer_c(f"{p}_l{i}", layer) for i, layer in enumerate(h.layers)],
        "dims": layer_dims(h),
        "n_protos": 0,
        "k": h.k,
    }
    if h.proto_in is not None and h.proto_out is not None:
        ctx["n_protos"] = int(h.proto_in.shape[0])
        ctx["proto_in"] = c_values(h.proto_in.reshape(-1), per_line=12)
        ctx["proto_out"] = c_values(h.proto_out.reshape(-1), per_line=12) if h.n_outputs else "    0"
    return ctx


def render(im: IntegerModel, command: str) -> dict[str, str]:
    """The generated files' names and text (pure: no file access)."""
    env = _env()
    family = FAMILY[im.kind]
    ws = workspace_sizes(im)
    ctx = {
        "generator": GENERATOR,
        "command": command,
        "hash": im.content_hash,
        "kind": im.kind,
        "kind_id": MODEL_KIND_IDS[im.kind],
        "kind_macro": scheme.kind_macro(im.kind),
        "alpha_q14": im.alpha_q14,
        "hash_bytes": c_values(hash_bytes(im.content_hash)),
        "config": c_string(im.config),
        "config_text": im.config,
        "sensor_segments": c_values(im.sensor_segments),
        "sensor_names": ", ".join(SEGMENTS[i] for i in im.sensor_segments),
        "n_sensors": len(im.sensor_segments),
        "pelvis_inclination": int(im.pelvis_inclination),
        "family": family,
        "ws": ws,
        "macs": im.macs,
        "halves": [_half_context(h) for h in im.halves],
        "k": max(h.k for h in im.halves) if im.kind != "mlp" else 0,
        "n_prototypes": int(im.halves[0].proto_in.shape[0]) if im.halves[0].proto_in is not None else 0,
        "angle_table": c_values(golden.ANGLE_TABLE) if im.kind != "mlp" else "",
        "angle_len": len(golden.ANGLE_TABLE),
        "motion_delta_us": im.motion_delta_us,
        "segments": c_values(range(len(SEGMENTS))),
        "segment_names": [c_string(s) for s in SEGMENTS],
    }
    return {
        "sp_model.h": env.get_template("sp_model.h.j2").render(**ctx),
        family: env.get_template(f"{family}.j2").render(**ctx),
        scheme.HEADER_NAME: scheme.render(),
    }


def generate(
    model, out_dir: str | Path, overwrite: bool = False, command: str | None = None, k_max: int = golden.K_MAX_DEFAULT
) -> list[Path]:
    """Quantise ``model``, refuse what would overflow, and write its headers into ``out_dir``."""
    im = golden.integer_model(model, k_max=k_max)
    files = render(im, command or f"{GENERATOR} MODEL --out DIR")
    out = Path(out_dir)
    if out.exists() and not out.is_dir():
        raise SparseposeError(f"--out {out} exists and is not a folder")
    for name in files:
        if (out / name).exists() and not overwrite:
            raise SparseposeError(f"{out / name} already exists; pass --force to overwrite it")
    written = []
    for name, text in files.items():
        with atomic_path(out / name, overwrite=overwrite) as tmp:
            tmp.write_text(text, encoding="utf-8")
            os.chmod(tmp, 0o644)  # an ordinary source file, not the temporary file's 0600
        written.append(out / name)
    return written


# --------------------------------------------------------------------------- golden vectors


def render_vectors(im: IntegerModel, sensors: np.ndarray) -> str:
    """``sp_golden_vectors.h``: inputs, the golden model's expected codes and poses (for firmware tests)."""
    s = np.asarray(sensors, dtype=np.int64)
    if s.ndim != 3 or s.shape[1:] != (len(im.sensor_segments), 4):
        raise SparseposeError(f"vectors must be (N, {len(im.sensor_segments)}, 4)")
    codes = golden.validate(s)
    poses = np.zeros((s.shape[0], golden.NUM_SEGMENTS, 4), dtype=np.int64)
    ok = codes == golden.SP_OK
    if np.any(ok):
        poses[ok] = golden.infer(im, s[ok])
    env = _env()
    return env.get_template("sp_golden_vectors.h.j2").render(
        generator=GENERATOR,
        hash=im.content_hash,
        hash_bytes=c_values(hash_bytes(im.content_hash)),
        n=s.shape[0],
        n_sensors=s.shape[1],
        inputs=c_values(s.reshape(-1), per_line=12),
        codes=c_values(codes),
        poses=c_values(poses.reshape(-1), per_line=12),
    )


def write_vectors(im: IntegerModel, sensors: np.ndarray, out_dir: str | Path, overwrite: bool = True) -> Path:
    path = Path(out_dir) / "sp_golden_vectors.h"
    with atomic_path(path, overwrite=overwrite) as tmp:
        tmp.write_text(render_vectors(im, sensors), encoding="utf-8")
        os.chmod(tmp, 0o644)
    return path
