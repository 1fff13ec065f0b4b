"""Numeric options (issue 16): NaN, infinities, negatives, zero and non-integers are refused at
parse time with ``error: --option: rule, not value`` and exit status 2."""

from __future__ import annotations

import argparse
import math

import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from sparsepose.cli import main
from sparsepose.core import cliargs
from sparsepose.core.errors import SparseposeError


@pytest.mark.parametrize(
    ("factory", "text", "expect"),
    [
        (cliargs.positive(), "nan", "must be a finite number, not nan"),
        (cliargs.positive(), "-inf", "must be a finite number"),
        (cliargs.positive(), "0", "must be > 0, not 0"),
        (cliargs.non_negative(), "-0.5", "must be ≥ 0, not -0.5"),
        (cliargs.probability(), "1.5", "must be ≤ 1, not 1.5"),
        (cliargs.real(lo=1, hi=2, hi_open=True), "2", "must be < 2, not 2"),
        (cliargs.positive(), "fast", "must be a number, not 'fast'"),
        (cliargs.positive_int(), "-3", "must be ≥ 1, not -3"),
        (cliargs.positive_int(), "2.5", "must be an integer, not '2.5'"),
        (cliargs.positive_int(), "1e3", "must be an integer"),
        (cliargs.non_negative_int(10), "11", "must be ≤ 10, not 11"),
        (cliargs.non_negative_int(), "9" * 5000, "must be an integer"),
        (cliargs.name_list(), " , ", "give at least one name, separated by commas, not ' , '"),
        (cliargs.size_list(), "250,0", "must be ≥ 1, not 0 in '250,0'"),
        (cliargs.size_list(), "250,1e2", "must be an integer, not '1e2'"),
        (cliargs.size_list(), "2000000", "must be ≤ 1000000"),
        (cliargs.size_list(), ",", "give sizes separated by commas"),
    ],
)
def test_factories_refuse(factory, text, expect):
    with pytest.raises(argparse.ArgumentTypeError, match=expect):
        factory(text)


def test_factories_accept():
    assert cliargs.positive()("1e-3") == 1e-3
    assert cliargs.probability()("1") == 1.0
    assert cliargs.non_negative_int()(" 0 ") == 0
    assert cliargs.integer(-5, 5)("-5") == -5
    assert cliargs.name_list()(" mlp, ,nns") == ("mlp", "nns")
    assert cliargs.size_list()("250, 100") == (250, 100)


_NUMBERS = st.one_of(
    st.floats(allow_nan=True, allow_infinity=True).map(repr),
    st.integers().map(str),
    st.text(max_size=12),
    st.sampled_from(["nan", "-inf", "1e999", "0x10", "1_000", " 3 ", "-0"]),
)


@settings(max_examples=300, deadline=None)
@given(text=_NUMBERS, lo=st.floats(-10, 10), width=st.floats(0, 10))
def test_real_returns_a_finite_value_in_range_or_refuses(text, lo, width):
    parse = cliargs.real(lo, lo + width)
    try:
        x = parse(text)
    except argparse.ArgumentTypeError as exc:
        assert str(exc).startswith("must be ")
    else:
        assert math.isfinite(x) and lo <= x <= lo + width


@settings(max_examples=300, deadline=None)
@given(text=_NUMBERS)
def test_positive_int_returns_an_int_of_at_least_one_or_refuses(text):
    try:
        n = cliargs.positive_int()(text)
    except argparse.ArgumentTypeError as exc:
        assert str(exc).startswith("must be ")
    else:
        assert isinstance(n, int) and n >= 1


def test_parser_value_errors_are_sparsepose_errors():
    p = cliargs.Parser(prog="x")
    p.add_argument("--frames", type=cliargs.positive_int())
    with pytest.raises(SparseposeError, match="^--frames: must be ≥ 1, not -3$"):
        p.parse_args(["--frames", "-3"])
    with pytest.raises(SystemExit):
        p.parse_args(["--unknown"])


@pytest.mark.parametrize(
    "argv",
    [
        ["data", "synth", "--out", "never.spd", "--minutes", "nan"],
        ["data", "synth", "--out", "never.spd", "--subjects", "-3"],
        ["data", "synth", "--out", "never.spd", "--rate", "inf"],
        ["data", "synth", "--out", "never.spd", "--seed", "-1"],
        ["data", "synth", "--out", "never.spd", "--downsample", "0"],
        ["data", "view", "never.spd", "--frame", "-1"],
        ["codegen", "never.spz", "--out", "never", "--k-max", "0"],
        # issue 16: `verify --tolerance-deg nan` printed PASSED; a negative `stream --frames` streamed the whole trial
        ["verify", "socket://127.0.0.1:9", "--model", "never.spz", "--tolerance-deg", "nan"],
        ["verify", "socket://127.0.0.1:9", "--model", "never.spz", "--frames", "0"],
        ["stream", "socket://127.0.0.1:9", "--data", "never.spd", "--frames", "-3"],
        ["stream", "socket://127.0.0.1:9", "--data", "never.spd", "--rate", "inf"],
        ["stream", "socket://127.0.0.1:9", "--data", "never.spd", "--trial", "-1"],
        ["device", "info", "socket://127.0.0.1:9", "--timeout", "nan"],
        ["device", "info", "socket://127.0.0.1:9", "--retries", "-1"],
        ["device", "start", "--port", "70000"],
        # issue 16: NaN noise meant no noise
        ["eval", "never.spz", "--data", "never.spd", "--noise-heading-deg", "nan"],
        ["eval", "never.spz", "--data", "never.spd", "--noise-heading-deg", "inf"],
        ["eval", "never.spz", "--data", "never.spd", "--max-frames", "0"],
        ["experiment", "cost", "--data", "never.spd", "--out", "never", "--seed", "-1"],
        ["experiment", "cost", "--data", "never.spd", "--out", "never", "--qat-epochs", "-2"],
        # the options that had their own types in sparsepose.cliopts, now cliargs' like every other
        ["experiment", "subjects", "--data", "never.spd", "--out", "never", "--max-folds", "0"],
        ["experiment", "beyond", "--data", "never.spd", "--out", "never", "--augment-heading-deg", "-1"],
        ["experiment", "cost", "--data", "never.spd", "--out", "never", "--hidden", "250,0"],
        ["experiment", "cost", "--data", "never.spd", "--out", "never", "--max-rate", "nan"],
        ["experiment", "cost", "--data", "never.spd", "--out", "never", "--max-seconds", "inf"],
        ["experiment", "cost", "--data", "never.spd", "--out", "never", "--epochs", "0"],
        ["experiment", "cost", "--data", "never.spd", "--out", "never", "--k", "1.5"],
        ["train", "--data", "never.spd", "--config", "D", "--out", "m.spz", "--augment-heading-deg", "nan"],
        ["train", "--data", "never.spd", "--config", "D", "--out", "m.spz", "--max-seconds", "-1"],
        ["train", "--data", "never.spd", "--config", "D", "--out", "m.spz", "--prototypes", "0"],
        ["train", "--data", "never.spd", "--config", "D", "--out", "m.spz", "--seed", "-1"],
        ["train", "--data", "never.spd", "--config", "D", "--out", "m.spz", "--qat-epochs", "-1"],
    ],
)
def test_cli_options_exit_2_with_one_error_line(argv, capsys, tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    assert main(argv) == 2
    err = capsys.readouterr().err
    assert err.startswith(f"error: {argv[-2]}: must be") and err.count("\n") == 1
    assert not list(tmp_path.iterdir())


@pytest.mark.parametrize("tol", [float("nan"), float("inf"), -1.0, 181.0])
def test_verify_refuses_a_tolerance_that_cannot_fail_or_cannot_pass(tol):
    # Issue 16: `verify ... --tolerance-deg nan` printed PASSED whatever the device answered. The
    # check comes before any device traffic, so no device (client) is needed to see it refuse.
    from sparsepose.codegen import synthetic
    from sparsepose.host import verify

    model = synthetic.random_pose_model("mlp", hidden=(4,), seed=5)
    frames = verify.load_check_frames(model, None, 3)
    with pytest.raises(SparseposeError, match="--tolerance-deg must be a number of degrees in 0..180"):
        verify.verify(None, model, frames, tolerance_deg=tol)  # type: ignore[arg-type]
