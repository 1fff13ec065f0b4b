"""Budget target files (issue 16): one schema check for the bundled and the user files.

The invariant for every corrupted targets file: ``read_targets_file`` raises a
:class:`SparseposeError` naming the file (the CLI: one ``error:`` line, exit status 2), or returns
targets that satisfy the schema (finite positive numbers in range, known core, emulated board).
Corruptions: truncation, byte flips, wrong types, NaN/negative/huge numbers, unknown fields, deep
nesting; a few of each through a real ``sparsepose budget`` process.
"""

from __future__ import annotations

import json
import math
import os
import subprocess
import sys
from pathlib import Path

import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from sparsepose.codegen import budget, build
from sparsepose.core.errors import SparseposeError

EXAMPLES = int(os.environ.get("SPARSEPOSE_PROPERTY_EXAMPLES", "60"))
SETTINGS = settings(max_examples=EXAMPLES, deadline=None, suppress_health_check=[HealthCheck.function_scoped_fixture])
BUNDLED = sorted(budget.TARGETS_DIR.glob("*.json"))
VALID = json.loads((budget.TARGETS_DIR / "cortex-m4-64mhz.json").read_text())


def _check(t: budget.Target) -> None:
    """What every target that loads must satisfy."""
    assert isinstance(t.name, str) and t.name.strip()
    for value in (t.clock_hz, t.flash_bytes, t.ram_bytes):
        assert isinstance(value, int) and not isinstance(value, bool) and 1 <= value <= 10**10
    for value in (t.cycles_per_instruction, t.frame_hz):
        assert isinstance(value, float) and math.isfinite(value) and value > 0
    assert isinstance(t.simd, bool) and t.core in budget.KNOWN_CORES
    assert t.measure_board in build.boards() and t.measure_board != "host"


def _load_or_refuse(path: Path, text: bytes) -> None:
    path.write_bytes(text)
    try:
        targets = budget.read_targets_file(path)
    except SparseposeError as exc:
        assert str(path) in str(exc) and "\n" not in str(exc)
    else:
        for t in targets:
            _check(t)


@pytest.mark.parametrize("path", BUNDLED, ids=lambda p: p.stem)
def test_bundled_targets_pass_the_schema(path: Path) -> None:
    (t,) = budget.read_targets_file(path)
    _check(t)


@pytest.mark.parametrize(
    ("change", "message"),
    [
        ({"clock_hz": "64000000"}, "field 'clock_hz' must be an integer"),
        ({"clock_hz": 64e6}, "field 'clock_hz' must be an integer"),
        ({"clock_hz": True}, "field 'clock_hz' must be an integer"),
        ({"clock_hz": -1}, "field 'clock_hz' must be >= 1"),
        ({"flash_bytes": 2**40}, "field 'flash_bytes' must be >= 1 and <= 4.29497e+09"),
        ({"cycles_per_instruction": 0}, "field 'cycles_per_instruction' must be > 0"),
        ({"frame_hz": 1e9}, "field 'frame_hz' must be > 0 and <= 10000"),
        ({"simd": "yes"}, "field 'simd' must be true or false"),
        ({"core": "cortex-m9"}, "unknown core 'cortex-m9'"),
        ({"measure_board": "host"}, "unknown board 'host'"),
        ({"name": ""}, "field 'name' must be a non-empty printable text"),
        ({"name": 7}, "field 'name' must be a text"),
        ({"clock_mhz": 64}, "unknown target field 'clock_mhz' (it would be ignored)"),
        ({"name": None, "clock_hz": None}, "field 'name' must be a text"),
    ],
)
def test_schema_names_the_field(tmp_path: Path, change: dict, message: str) -> None:
    path = tmp_path / "t.json"
    path.write_text(json.dumps({**VALID, **change}))
    with pytest.raises(
        SparseposeError,
        match=f"^targets file {path}.*" + message.replace("(", r"\(").replace(")", r"\)").replace("+", r"\+"),
    ):
        budget.read_targets_file(path)


@pytest.mark.parametrize(
    ("text", "message"),
    [
        ('{"name": "x", "clock_hz": NaN, "flash_bytes": 1, "ram_bytes": 1}', "NaN is not a number JSON allows"),
        (
            '{"name": "x", "clock_hz": 1, "flash_bytes": 1, "ram_bytes": 1, "frame_hz": -Infinity}',
            "-Infinity is not a number JSON allows",
        ),
        ('{"name": "x", "name": "y", "clock_hz": 1, "flash_bytes": 1, "ram_bytes": 1}', "field 'name' appears twice"),
        ("[" * 100_000 + "]" * 100_000, "nested too deeply"),
        ('{"clock_hz": ' + "9" * 5000 + "}", "not readable JSON"),
        ("[]", "must hold 1..1000 targets, not 0"),
        ("\xff\xfe", "not readable JSON"),
        ("[" + ",".join([json.dumps(VALID)] * 2) + "]", "names target 'cortex-m4-64mhz' twice"),
        ('"cortex-m4"', "each target must be a JSON object, not str"),
    ],
)
def test_file_level_refusals(tmp_path: Path, text: str, message: str) -> None:
    path = tmp_path / "t.json"
    path.write_bytes(text.encode("latin-1"))
    with pytest.raises(SparseposeError, match=message.replace("(", r"\(").replace("+", r"\+")):
        budget.read_targets_file(path)


def test_a_huge_file_is_refused_before_it_is_read(tmp_path: Path) -> None:
    path = tmp_path / "t.json"
    with open(path, "wb") as fh:
        fh.truncate(budget.MAX_TARGETS_FILE_BYTES + 1)
    with pytest.raises(SparseposeError, match="a targets file is at most"):
        budget.read_targets_file(path)


_VALUES = st.one_of(
    st.none(),
    st.booleans(),
    st.integers(-(2**70), 2**70),
    st.floats(allow_nan=True, allow_infinity=True),
    st.text(max_size=8),
    st.lists(st.integers(), max_size=2),
    st.dictionaries(st.text(max_size=3), st.integers(), max_size=2),
)


@SETTINGS
@given(key=st.sampled_from(sorted(budget.TARGET_FIELDS) + ["clock_mhz", ""]), value=_VALUES)
def test_any_field_value_loads_validly_or_is_refused(tmp_path: Path, key: str, value: object) -> None:
    # json.dumps writes NaN/Infinity for non-finite floats: the parser must refuse those too
    _load_or_refuse(tmp_path / "t.json", json.dumps({**VALID, key: value}).encode())


@SETTINGS
@given(
    cut=st.integers(0, len(json.dumps(VALID))),
    flips=st.lists(st.tuples(st.integers(0, 10_000), st.integers(1, 255)), max_size=4),
)
def test_truncated_or_flipped_files_load_validly_or_are_refused(
    tmp_path: Path, cut: int, flips: list[tuple[int, int]]
) -> None:
    data = bytearray(json.dumps(VALID).encode()[:cut] if not flips else json.dumps(VALID).encode())
    for at, xor in flips:
        if data:
            data[at % len(data)] ^= xor
    _load_or_refuse(tmp_path / "t.json", bytes(data))


@SETTINGS
@given(depth=st.integers(1, 50_000), opener=st.sampled_from(["[", '{"a":']))
def test_deep_nesting_is_refused(tmp_path: Path, depth: int, opener: str) -> None:
    closer = "]" if opener == "[" else "}"
    _load_or_refuse(tmp_path / "t.json", (opener * depth + "1" + closer * depth).encode())


@pytest.mark.parametrize(
    "change",
    [{"clock_hz": float("nan")}, {"ram_bytes": -5}, {"flash_bytes": "1M"}, {"frame_hz": 1e300}, {"typo": 1}],
)
def test_cli_budget_refuses_a_bad_target_file_with_one_error_line(tmp_path: Path, change: dict) -> None:
    """Through a real `sparsepose budget` process: `--target FILE.json` and `--targets-file`; exit 2."""
    path = tmp_path / "t.json"
    path.write_text(json.dumps({**VALID, "name": "mine", **change}))
    for how in (["--target", str(path)], ["--target", "mine", "--targets-file", str(path)]):
        res = subprocess.run(
            [sys.executable, "-m", "sparsepose.cli", "budget", str(tmp_path / "never.spz"), *how],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert res.returncode == 2 and res.stderr.startswith(f"error: targets file {path}"), res.stderr
        assert res.stderr.count("\n") == 1 and "Traceback" not in res.stderr
