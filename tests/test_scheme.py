"""The integer scheme's one definition (sparsepose/core/quantisation.py) and its C form, sp_scheme.h.

* the emitted header carries exactly the Python values, as the C compiler evaluates them;
* it is deterministic, and the firmware build and ``sparsepose codegen`` write the same text;
* no hand-written C file under firmware/ spells a scheme constant itself;
* the command-line entry point refuses a bad ``--out`` with ``error: ...`` and exit 2.
"""

from __future__ import annotations

import re
import shutil
import subprocess
import sys
from pathlib import Path

import pytest

from sparsepose.codegen import build, codegen, scheme, synthetic
from sparsepose.core import quantisation as q
from sparsepose.host import protocol as P

FIRMWARE = Path(__file__).resolve().parents[1] / "firmware"


def expected() -> dict[str, int]:
    """The header's macros, spelled out here from the Python names (not from codegen/scheme.py)."""
    out = {
        "SP_Q_FRAC_BITS": q.Q_FRAC_BITS,
        "SP_Q_ONE": q.Q_ONE,
        "SP_Q_ROUND": q.Q_ROUND,
        "SP_PRODUCT_FRAC_BITS": q.PRODUCT_FRAC_BITS,
        "SP_PRODUCT_ONE": q.PRODUCT_ONE,
        "SP_ACT_MIN": q.ACT_MIN,
        "SP_ACT_MAX": q.ACT_MAX,
        "SP_WEIGHT_MAX": q.WEIGHT_MAX,
        "SP_MULTIPLIER_BITS": q.MULTIPLIER_BITS,
        "SP_SHIFT_MIN": q.SHIFT_MIN,
        "SP_SHIFT_MAX": q.SHIFT_MAX,
        "SP_INPUT_SENTINEL": q.INPUT_SENTINEL,
        "SP_RANGE_MAX_Q14": q.RANGE_MAX_Q14,
        "SP_UNIT_TOL_Q28": q.UNIT_TOL_Q28,
        "SP_OK": q.SP_OK,
        "SP_ERR_INPUT_NAN_LIKE": q.SP_ERR_INPUT_NAN_LIKE,
        "SP_ERR_INPUT_NOT_UNIT": q.SP_ERR_INPUT_NOT_UNIT,
        "SP_ERR_INPUT_RANGE": q.SP_ERR_INPUT_RANGE,
        "SP_ERR_NULL": q.SP_ERR_NULL,
        "SP_KIND_MLP": q.MODEL_KIND_IDS["mlp"],
        "SP_KIND_NNS": q.MODEL_KIND_IDS["nns"],
        "SP_KIND_MLP_NNS": q.MODEL_KIND_IDS["mlp+nns"],
        "SP_NUM_SEGMENTS": 23,
        "SP_INCL_BITS": q.INCL_BITS,
        "SP_INCL_SIN_FRAC_BITS": q.INCL_SIN_FRAC_BITS,
        "SP_INCL_HALF_SHIFT": q.INCL_HALF_SHIFT,
        "SP_ANGLE_FRAC_BITS": q.ANGLE_FRAC_BITS,
        "SP_ANGLE_SEG_BITS": q.ANGLE_SEG_BITS,
        "SP_ANGLE_DIRECT": q.ANGLE_DIRECT,
        "SP_ANGLE_MIN_EXP": q.ANGLE_MIN_EXP,
        "SP_ANGLE_MAX_EXP": q.ANGLE_MAX_EXP,
        "SP_ANGLE_INTERP_BITS": q.ANGLE_INTERP_BITS,
        "SP_ANGLE_KNOTS": q.ANGLE_KNOTS,
        "SP_ANGLE_TABLE_LEN": q.ANGLE_TABLE_LEN,
        "SP_NNS_WEIGHT_BITS": q.NNS_WEIGHT_BITS,
        "SP_NNS_WEIGHT_ONE": 1 << q.NNS_WEIGHT_BITS,
        "SP_NNS_WEIGHT_ROUND": 1 << (q.NNS_WEIGHT_BITS - 1),
        "SP_NNS_HIST_BITS": q.NNS_HIST_BITS,
        "SP_NNS_HIST_BINS": q.NNS_HIST_BINS,
        "SP_NNS_DIST_BITS": q.NNS_DIST_BITS,
        "SP_MAX_NNS_FEATURES": q.MAX_NNS_FEATURES,
        "SP_SMOOTH_MIN_CUTOFF_MHZ": q.SMOOTH_MIN_CUTOFF_MHZ,
        "SP_SMOOTH_BETA_MHZ": q.SMOOTH_BETA_MHZ,
        "SP_SMOOTH_SPEED_CUTOFF_MHZ": q.SMOOTH_SPEED_CUTOFF_MHZ,
        "SP_SMOOTH_ALPHA_MIN_Q14": q.SMOOTH_ALPHA_MIN_Q14,
        "SP_SMOOTH_MAX_STAGES": q.SMOOTH_MAX_STAGES,
        "SP_TWO_PI_Q16": q.TWO_PI_Q16,
        "SP_PROTO_INFO_SIZE": P.INFO_SIZE,
        "SP_INFO_MAX_DIMS": P.INFO_MAX_DIMS,
        "SP_INFO_SEGMENT_SLOTS": P.INFO_SEGMENT_SLOTS,
        "SP_INFO_FLAG_MODEL_UPDATE": P.INFO_FLAG_MODEL_UPDATE,
        "SP_UPDATE_BEGIN_SIZE": 260,
        "SP_UPDATE_DATA_HEADER": 4,
        "SP_UPDATE_MAX_CHUNK": 496,
        "SP_UPDATE_CONFIRM_SIZE": 32,
        "SP_UPDATE_SLOTS_SIZE": 4,
        "SP_UPDATE_READY_SIZE": 8,
        "SP_UPDATE_ACK_SIZE": 8,
        "SP_UPDATE_TABLE_SIZE": 132,
        "SP_UPDATE_ENTRY_SIZE": 40,
    }
    for prefix, fields in (
        ("SP_INFO", P.INFO_LAYOUT),
        ("SP_INFO_HALF", P.INFO_HALF_LAYOUT),
        ("SP_READY", P.MODEL_READY_LAYOUT),
        ("SP_ACK", P.MODEL_ACK_LAYOUT),
        ("SP_SLOTS", P.SLOT_TABLE_LAYOUT),
        ("SP_SLOT_ENTRY", P.SLOT_ENTRY_LAYOUT),
    ):
        for f in fields.values():
            out[f"{prefix}_OFF_{f.name.upper()}"] = f.offset
            out[f"{prefix}_LEN_{f.name.upper()}"] = f.size
    return out


def parse_defines(text: str) -> dict[str, int]:
    out = {}
    for m in re.finditer(r"^#define (SP_\w+)\s+\(?(-?\d+)u?\)?\s", text, re.M):
        out[m.group(1)] = int(m.group(2))
    return out


def test_header_constants_equal_the_python_ones() -> None:
    text = scheme.render()
    assert parse_defines(text) == expected()
    assert scheme.macros() == expected()
    assert text.startswith("/* Generated from sparsepose/core/quantisation.py")
    assert "#ifndef SP_SCHEME_H\n#define SP_SCHEME_H" in text and text.rstrip().endswith("#endif /* SP_SCHEME_H */")


@pytest.mark.skipif(shutil.which("gcc") is None, reason="gcc not installed")
def test_the_c_compiler_sees_the_python_values(tmp_path: Path) -> None:
    """Each macro as C evaluates it (a negative array size fails the compile), not just as text."""
    (tmp_path / "sp_scheme.h").write_text(scheme.render())
    checks = "\n".join(
        f"typedef char check_{name}[(({name}) == ({value}LL)) ? 1 : -1];" for name, value in expected().items()
    )
    (tmp_path / "check.c").write_text(f'#include "sp_scheme.h"\n{checks}\n')
    res = subprocess.run(
        ["gcc", "-std=c99", "-Wall", "-Wextra", "-Werror", "-Wundef", "-fsyntax-only", str(tmp_path / "check.c")],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0, res.stderr
    # the check itself can fail: a wrong value is a compile error
    (tmp_path / "bad.c").write_text('#include "sp_scheme.h"\ntypedef char bad[(SP_Q_ONE == 16385) ? 1 : -1];\n')
    assert subprocess.run(["gcc", "-fsyntax-only", str(tmp_path / "bad.c")], capture_output=True).returncode != 0


def test_render_is_deterministic_and_codegen_carries_it(tmp_path: Path) -> None:
    assert scheme.render() == scheme.render()
    files = codegen.generate(synthetic.random_pose_model("mlp", hidden=(8,), seed=0), tmp_path / "m")
    by_name = {f.name: f for f in files}
    assert by_name[scheme.HEADER_NAME].read_text() == scheme.render()


def test_cli_writes_the_header_and_refuses_bad_output(tmp_path: Path) -> None:
    out = tmp_path / "sp_scheme.h"
    res = subprocess.run(
        [sys.executable, "-m", "sparsepose.codegen.scheme", "--out", str(out)],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert res.returncode == 0 and out.read_text() == scheme.render()
    for bad in (tmp_path / "missing" / "sp_scheme.h", tmp_path):
        res = subprocess.run(
            [sys.executable, "-m", "sparsepose.codegen.scheme", "--out", str(bad)],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert res.returncode == 2 and res.stderr.startswith("error: ") and "Traceback" not in res.stderr
        assert str(bad) in res.stderr


@pytest.mark.skipif(shutil.which("gcc") is None or shutil.which("make") is None, reason="no gcc/make")
def test_firmware_build_generates_the_header_without_a_model(tmp_path: Path) -> None:
    """The kernel tests need no model, yet compile against sp_scheme.h: the build writes it."""
    binary = build.make("host", "tests", tmp_path / "build")
    assert binary.exists()
    assert (tmp_path / "build" / "generated" / "sp_scheme.h").read_text() == scheme.render()


# ------------------------------------------------------------------------------------- grep

#: What a scheme constant looks like when spelled by hand (comments are stripped first).
FORBIDDEN = [
    (re.compile(r"\b(16384|16383|16547|8192|32768|268435456|10737418)\b"), "a Q14/Q15/Q28 constant or threshold"),
    (re.compile(r">>\s*(13|14|15|28)\b"), "a requantising shift by a scheme's fraction bits"),
    (
        re.compile(r"^(?!\s*#\s*define\s+(?!SP_)\w+).*\b1[uUlL]*\s*<<\s*(9|12|13|14|15|28)\b"),
        "a power of two of the scheme",
    ),  # a board's own register-bit macros (#define USART_CR1_UE ...) aside
    (
        re.compile(
            r"#\s*define\s+SP_(OK|ERR_\w+|Q_\w+|KIND_\w+|ANGLE_\w+|NNS_\w+|RANGE_\w+|UNIT_\w+|"
            r"NUM_SEGMENTS|ACT_\w+|PROTO_INFO_SIZE|INFO_\w+)\b"
        ),
        "a scheme macro defined by hand",
    ),
    (re.compile(r"\b(rc|code|err)\s*[!=<>]=?\s*\(?-[1-4]\b"), "an sp_infer error code as a number"),
]


def _strip_comments(text: str) -> str:
    text = re.sub(r"/\*.*?\*/", lambda m: "\n" * m.group(0).count("\n"), text, flags=re.S)
    return re.sub(r"//[^\n]*", "", text)


def handwritten_c_files() -> list[Path]:
    files = []
    for path in sorted(FIRMWARE.rglob("*")):
        if path.suffix not in (".c", ".h", ".S") or not path.is_file():
            continue
        rel = path.relative_to(FIRMWARE)
        if rel.parts[0] == "build" or "generated" in rel.parts:
            continue  # build outputs
        if path.read_text(errors="replace").startswith(("/* Generated", "// Generated")):
            continue
        files.append(path)
    return files


def test_no_handwritten_c_spells_a_scheme_constant() -> None:
    files = handwritten_c_files()
    assert any(f.name == "sp_fixed.c" for f in files) and any(f.name == "sp_infer.h" for f in files)
    found = []
    for path in files:
        for lineno, line in enumerate(_strip_comments(path.read_text(errors="replace")).splitlines(), 1):
            for pattern, what in FORBIDDEN:
                if pattern.search(line):
                    found.append(f"{path.relative_to(FIRMWARE)}:{lineno}: {what}: {line.strip()}")
    assert not found, "hand-written C spells scheme constants (use sp_scheme.h):\n" + "\n".join(found)


def test_the_grep_finds_what_it_looks_for() -> None:
    """The patterns are not vacuous: the pre-sp_scheme.h spellings are caught."""
    for line in (
        "if (y > 16384) y = 16384;",
        "return sp_sat16((s + (1 << 13)) >> 14);",
        "#define SP_ERR_INPUT_RANGE (-3)",
        "const uint32_t one = (uint32_t)1 << 28;",
        "w[l] = (uint16_t)((1u << 15) / k);",
        "#define SP_NNS_HIST_BITS 9",
        "if (rc == -2) {",
    ):
        assert any(p.search(_strip_comments(line)) for p, _ in FORBIDDEN), line
    for line in ("x ^= x << 13; /* 16384 */", "#define USART_CR1_UE (1u << 13)"):
        assert not any(p.search(_strip_comments(line)) for p, _ in FORBIDDEN), line
    assert any(p.search("#define SP_ROUND (1 << 13)") for p, _ in FORBIDDEN)
