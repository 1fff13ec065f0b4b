"""``sp_scheme.h``: the integer scheme of :mod:`sparsepose.core.quantisation` as a C header.

The firmware's hand-written C never spells a scheme constant (a Q format, a clamp limit, a rounding
term, an input-check threshold, an ``sp_infer`` error code, a parameter of the eq. 1 angle table,
the INFO field offsets): it includes this generated header. Two producers, one function
(:func:`render`):

* the firmware build, for every application, with or without a model
  (``firmware/scheme.mk``: ``python3 -m sparsepose.codegen.scheme --out $(BUILD)/generated/sp_scheme.h``);
* ``sparsepose codegen``, so that a model folder carries the same header.

The text depends on nothing but the Python definitions (no date, no path), so it is
byte-identical wherever it is produced.
"""

from __future__ import annotations

import argparse
import os
import sys
from dataclasses import dataclass
from pathlib import Path

import jinja2

from sparsepose.core import quantisation as q
from sparsepose.core.body import NUM_SEGMENTS
from sparsepose.core.errors import SparseposeError
from sparsepose.core.fileio import atomic_path
from sparsepose.host import protocol as proto

TEMPLATE_DIR = Path(__file__).resolve().parent / "templates"
HEADER_NAME = "sp_scheme.h"
SOURCE = "sparsepose/core/quantisation.py"


@dataclass(frozen=True)
class Macro:
    """One ``#define``: C name, integer value, C suffix (``u`` for unsigned) and a comment."""

    name: str
    value: int
    comment: str
    suffix: str = ""

    @property
    def text(self) -> str:
        v = f"{self.value}{self.suffix}"
        return f"({v})" if self.value < 0 else v


def kind_macro(kind: str) -> str:
    """The C name of a model kind id: ``SP_KIND_MLP``, ``SP_KIND_NNS``, ``SP_KIND_MLP_NNS`` (``mlp+nns``)."""
    return "SP_KIND_" + kind.upper().replace("+", "_")


def _group(title: str, *macros: Macro) -> tuple[str, tuple[Macro, ...]]:
    return title, macros


def scheme_groups() -> list[tuple[str, tuple[Macro, ...]]]:
    """The header's content: groups of macros, every value taken from the Python definitions."""
    return [
        _group(
            "Number formats",
            Macro("SP_Q_FRAC_BITS", q.Q_FRAC_BITS, "fraction bits of quaternions and activations (Q14)"),
            Macro("SP_Q_ONE", q.Q_ONE, "1.0 in Q14"),
            Macro("SP_Q_ROUND", q.Q_ROUND, "half an LSB of a Q28 -> Q14 shift (round half up)"),
            Macro("SP_PRODUCT_FRAC_BITS", q.PRODUCT_FRAC_BITS, "Q14 x Q14 products and squared norms (Q28)"),
            Macro("SP_PRODUCT_ONE", q.PRODUCT_ONE, "1.0 in Q28"),
            Macro("SP_ACT_MIN", q.ACT_MIN, "hardtanh lower bound of hidden activations (-1.0)"),
            Macro("SP_ACT_MAX", q.ACT_MAX, "hardtanh upper bound of hidden activations (+1.0)"),
            Macro("SP_WEIGHT_MAX", q.WEIGHT_MAX, "symmetric int8 weights: |w_q| <= SP_WEIGHT_MAX"),
            Macro("SP_MULTIPLIER_BITS", q.MULTIPLIER_BITS, "requantisation multiplier M in [2^30, 2^31)"),
            Macro("SP_SHIFT_MIN", q.SHIFT_MIN, "smallest requantisation shift"),
            Macro("SP_SHIFT_MAX", q.SHIFT_MAX, "largest requantisation shift"),
        ),
        _group(
            "Input checks (sp_check_quaternion)",
            Macro("SP_INPUT_SENTINEL", q.INPUT_SENTINEL, "a component with this value is 'no value'"),
            Macro("SP_RANGE_MAX_Q14", q.RANGE_MAX_Q14, "largest accepted |component| (1.01)"),
            Macro("SP_UNIT_TOL_Q28", q.UNIT_TOL_Q28, "accepted | |q|^2 - 1 | in Q28 (0.04)"),
        ),
        _group(
            "sp_infer return codes",
            *(Macro(f"SP_{e.name}", e.value, e.text) for e in q.INFER_ERRORS),
        ),
        _group(
            "Model kinds (sp_model_signature.kind_id, INFO kind)",
            *(Macro(kind_macro(name), v, name) for name, v in q.MODEL_KIND_IDS.items()),
        ),
        _group(
            "Body model",
            Macro("SP_NUM_SEGMENTS", NUM_SEGMENTS, "segments of the output pose"),
        ),
        _group(
            "Pelvis inclination (sp_inclination)",
            Macro("SP_INCL_BITS", q.INCL_BITS, "significant bits kept of the forward axis"),
            Macro("SP_INCL_SIN_FRAC_BITS", q.INCL_SIN_FRAC_BITS, "sin(yaw) in Q16"),
            Macro("SP_INCL_HALF_SHIFT", q.INCL_HALF_SHIFT, "Q16 ratio -> Q14 half-angle component"),
        ),
        _group(
            "Eq. 1 angle table: 2*arccos(|dot|) in Q13 from T = 2^28 - |dot|_Q28",
            Macro("SP_ANGLE_FRAC_BITS", q.ANGLE_FRAC_BITS, "angles in Q13 radians"),
            Macro("SP_ANGLE_SEG_BITS", q.ANGLE_SEG_BITS, "2^SEG_BITS segments per octave of T"),
            Macro("SP_ANGLE_DIRECT", q.ANGLE_DIRECT, "T below this is looked up directly"),
            Macro("SP_ANGLE_MIN_EXP", q.ANGLE_MIN_EXP, "first interpolated octave"),
            Macro("SP_ANGLE_MAX_EXP", q.ANGLE_MAX_EXP, "last octave (T <= 2^28)"),
            Macro("SP_ANGLE_INTERP_BITS", q.ANGLE_INTERP_BITS, "fraction bits of the interpolation"),
            Macro("SP_ANGLE_KNOTS", q.ANGLE_KNOTS, "knots per octave"),
            Macro("SP_ANGLE_TABLE_LEN", q.ANGLE_TABLE_LEN, "uint16 entries of the table"),
        ),
        _group(
            "NNS (eqs. 1-3)",
            Macro("SP_NNS_WEIGHT_BITS", q.NNS_WEIGHT_BITS, "eq. 3 weights in Q15"),
            Macro("SP_NNS_WEIGHT_ONE", 1 << q.NNS_WEIGHT_BITS, "1.0 in Q15", "u"),
            Macro("SP_NNS_WEIGHT_ROUND", 1 << (q.NNS_WEIGHT_BITS - 1), "half an LSB of the Q15 -> Q14 blend"),
            Macro("SP_NNS_HIST_BITS", q.NNS_HIST_BITS, "radix-select digit width"),
            Macro("SP_NNS_HIST_BINS", q.NNS_HIST_BINS, "radix-select histogram bins"),
            Macro("SP_NNS_DIST_BITS", q.NNS_DIST_BITS, "eq. 1 distances stay below 2^DIST_BITS"),
            Macro("SP_MAX_NNS_FEATURES", q.MAX_NNS_FEATURES, "feature quaternions the NNS supports"),
        ),
        _group(
            "Stream output smoother (sp_smooth.h; codegen/golden_smooth.py)",
            Macro("SP_SMOOTH_MIN_CUTOFF_MHZ", q.SMOOTH_MIN_CUTOFF_MHZ, "one-euro cutoff at rest (mHz)", "u"),
            Macro("SP_SMOOTH_BETA_MHZ", q.SMOOTH_BETA_MHZ, "cutoff rise per rad/s of angular speed (mHz)", "u"),
            Macro("SP_SMOOTH_SPEED_CUTOFF_MHZ", q.SMOOTH_SPEED_CUTOFF_MHZ, "the speed estimate's cutoff (mHz)", "u"),
            Macro("SP_SMOOTH_ALPHA_MIN_Q14", q.SMOOTH_ALPHA_MIN_Q14, "smallest smoothing factor (1/2)", "u"),
            Macro("SP_SMOOTH_MAX_STAGES", q.SMOOTH_MAX_STAGES, "filters in series (flag bit 2: the second)", "u"),
            Macro("SP_TWO_PI_Q16", q.TWO_PI_Q16, "2 pi in Q16", "u"),
        ),
        _group(
            "INFO payload layout (host/protocol.py INFO_FIELDS; docs/protocol.md 3.1)",
            Macro("SP_PROTO_INFO_SIZE", proto.INFO_SIZE, "bytes of the INFO payload", "u"),
            Macro("SP_INFO_MAX_DIMS", proto.INFO_MAX_DIMS, "layer widths per half shape"),
            Macro("SP_INFO_SEGMENT_SLOTS", proto.INFO_SEGMENT_SLOTS, "sensor segment index slots"),
            Macro("SP_INFO_FLAG_MODEL_UPDATE", proto.INFO_FLAG_MODEL_UPDATE, "flags bit: model updates (3.12)", "u"),
            *_field_macros("SP_INFO", proto.INFO_LAYOUT),
            *_field_macros("SP_INFO_HALF", proto.INFO_HALF_LAYOUT),
        ),
        _group(
            "Model update messages (host/protocol.py MODEL_*, SLOT_TABLE_FIELDS; docs/protocol.md 3.12)",
            Macro(
                "SP_UPDATE_BEGIN_SIZE", proto.MODEL_BEGIN_SIZE, "MODEL_BEGIN: u16 timeout, u16 0, the image header", "u"
            ),
            Macro("SP_UPDATE_DATA_HEADER", proto.MODEL_DATA_HEADER, "MODEL_DATA: the u32 offset before the data", "u"),
            Macro("SP_UPDATE_MAX_CHUNK", proto.MAX_CHUNK, "the largest MODEL_DATA data part", "u"),
            Macro(
                "SP_UPDATE_CONFIRM_SIZE", proto.MODEL_HASH_SIZE, "MODEL_CONFIRM: the hash of the model on trial", "u"
            ),
            Macro("SP_UPDATE_SLOTS_SIZE", proto.MODEL_SLOTS_SIZE, "MODEL_SLOTS: u8 op, u8 0, u16 0", "u"),
            Macro("SP_UPDATE_READY_SIZE", proto.MODEL_READY_SIZE, "bytes of MODEL_READY", "u"),
            Macro("SP_UPDATE_ACK_SIZE", proto.MODEL_ACK_SIZE, "bytes of MODEL_ACK", "u"),
            Macro("SP_UPDATE_TABLE_SIZE", proto.SLOT_TABLE_SIZE, "bytes of SLOT_TABLE", "u"),
            Macro("SP_UPDATE_ENTRY_SIZE", proto.SLOT_ENTRY_SIZE, "bytes of one slot entry", "u"),
            *_field_macros("SP_READY", proto.MODEL_READY_LAYOUT),
            *_field_macros("SP_ACK", proto.MODEL_ACK_LAYOUT),
            *_field_macros("SP_SLOTS", proto.SLOT_TABLE_LAYOUT),
            *_field_macros("SP_SLOT_ENTRY", proto.SLOT_ENTRY_LAYOUT),
        ),
    ]


def _field_macros(prefix: str, fields: dict[str, proto.Field]) -> list[Macro]:
    out = []
    for f in fields.values():
        name = f.name.upper()
        out.append(Macro(f"{prefix}_OFF_{name}", f.offset, f"{f.name}: offset"))
        out.append(Macro(f"{prefix}_LEN_{name}", f.size, f"{f.name}: bytes ({f.code})"))
    return out


def macros() -> dict[str, int]:
    """Every macro of the header by name (for tests and tools)."""
    return {m.name: m.value for _, group in scheme_groups() for m in group}


def render() -> str:
    """The text of ``sp_scheme.h`` (deterministic)."""
    env = jinja2.Environment(
        loader=jinja2.FileSystemLoader(str(TEMPLATE_DIR)),
        undefined=jinja2.StrictUndefined,
        keep_trailing_newline=True,
        trim_blocks=True,
        lstrip_blocks=True,
        autoescape=False,
    )
    groups = scheme_groups()
    width = max(len(m.name) for _, group in groups for m in group)
    return env.get_template("sp_scheme.h.j2").render(source=SOURCE, groups=groups, width=width)


def write(path: str | Path) -> Path:
    """Write the header to ``path`` (atomically; a derived file, so an existing one is replaced)."""
    path = Path(path)
    if path.exists() and path.is_dir():
        raise SparseposeError(f"--out {path} is a folder; name the header file (e.g. {path / HEADER_NAME})")
    if not path.parent.is_dir():
        raise SparseposeError(f"--out {path}: the folder {path.parent} does not exist")
    text = render()
    with atomic_path(path, overwrite=True) as tmp:
        tmp.write_text(text, encoding="utf-8")
        os.chmod(tmp, 0o644)
    return path


def main(argv: list[str] | None = None) -> int:
    parser = argparse.ArgumentParser(
        prog="python3 -m sparsepose.codegen.scheme",
        description="Write sp_scheme.h from sparsepose/core/quantisation.py",
    )
    parser.add_argument("--out", required=True, help="the header file to write (its folder must exist)")
    args = parser.parse_args(argv)
    try:
        write(args.out)
    except (SparseposeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
