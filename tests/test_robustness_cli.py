"""CLI regression tests, one per defect class of issue 16, through a real ``sparsepose`` process:
exit status 2, one ``error:`` line on stderr, no traceback, no crash (a segfault is status -11 /
139, which only a separate process can show), nothing written."""

from __future__ import annotations

import io
import json
import os
import subprocess
import sys
import zipfile
from pathlib import Path

import pytest
from test_core_dataset import make_dataset
from test_robustness_corrupt import npy_bytes, replaced
from test_robustness_model import _nan_weight, _transpose_hidden, rehashed

from sparsepose.codegen import synthetic
from sparsepose.core import dataset
from sparsepose.core.modelfile import save_model

# Slow: builds firmware, starts devices, browsers or clusters; `pytest -m "not slow"` is the inner loop.
pytestmark = pytest.mark.slow


def run(*argv: str, cwd: Path, env: dict | None = None) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "sparsepose.cli", *argv],
        capture_output=True,
        text=True,
        cwd=cwd,
        timeout=300,
        env={**os.environ, **(env or {})},
    )


def assert_refused(proc: subprocess.CompletedProcess, *needles: str) -> None:
    assert proc.returncode == 2, (proc.returncode, proc.stderr[-2000:])
    last = proc.stderr.strip().splitlines()[-1]
    assert last.startswith("error: ") and "Traceback" not in proc.stderr, proc.stderr[-2000:]
    for n in needles:
        assert n in last, last


@pytest.fixture(scope="module")
def files(tmp_path_factory) -> dict[str, Path]:
    d = tmp_path_factory.mktemp("cli")
    spd = dataset.save(make_dataset(), d / "good.spd")
    frames = dataset.load(spd).frames
    obj = npy_bytes({"descr": "|O", "fortran_order": False, "shape": (frames, 23, 4)}, b"\x41" * (frames * 92 * 8))
    huge = npy_bytes({"descr": "<f4", "fortran_order": False, "shape": (2**40, 23, 4)}, b"")
    mlp = save_model(synthetic.random_pose_model("mlp", hidden=(16, 8), seed=3), d / "mlp.spz")
    return {
        "spd": spd,
        "object": replaced(spd, d / "object.spd", {"quat.npy": obj}),
        "huge": replaced(spd, d / "huge.spd", {"position.npy": huge}),
        "mlp": mlp,
        "nan": rehashed(mlp, d / "nan.spz", _nan_weight),
        "transposed": rehashed(mlp, d / "transposed.spz", _transpose_hidden),
    }


@pytest.mark.parametrize(
    "argv",
    [
        ("data", "info", "{f}"),
        ("data", "view", "{f}", "--out", "p.png"),
        ("train", "--data", "{f}", "--model", "nns", "--config", "D", "--out", "m.spz"),
    ],
)
def test_object_dtype_dataset_is_refused_not_a_segfault(files, tmp_path, argv):
    proc = run(*(a.format(f=files["object"]) for a in argv), cwd=tmp_path)
    assert_refused(proc, "quat.npy", "dtype")
    assert list(tmp_path.iterdir()) == []


def test_huge_declared_member_is_refused_not_a_memory_error(files, tmp_path):
    assert_refused(run("data", "info", str(files["huge"]), cwd=tmp_path), "position.npy", "declares shape")


@pytest.mark.parametrize("which", ["nan", "transposed"])
def test_valid_hash_invalid_content_is_refused_by_every_command(files, tmp_path, which):
    bad = str(files[which])
    answers = [
        run("codegen", bad, "--out", "headers", cwd=tmp_path),
        run("eval", bad, "--data", str(files["spd"]), cwd=tmp_path),
        run("export-onnx", bad, "--out", "onnx", cwd=tmp_path),
        run("budget", bad, "--target", "cortex-m4-64mhz", cwd=tmp_path),
        run("device", "start", "--target", "host", "--link", "serial", "--model", bad, cwd=tmp_path),
    ]
    lines = set()
    for proc in answers:
        assert_refused(proc)
        lines.add(proc.stderr.strip().splitlines()[-1])
    assert len(lines) == 1, lines  # the same broken file, refused the same way
    assert list(tmp_path.iterdir()) == []


def test_mvnx_billion_laughs_is_refused(tmp_path):
    laughs = (
        "<!DOCTYPE mvnx ["
        + '<!ENTITY a0 "lol">'
        + "".join(f'<!ENTITY a{i} "{("&a" + str(i - 1) + ";") * 10}">' for i in range(1, 10))
        + "]>"
    )
    p = tmp_path / "evil.mvnx"
    p.write_text(
        f'<?xml version="1.0"?>\n{laughs}\n<mvnx><subject frameRate="60"><comment>&a9;</comment></subject></mvnx>\n'
    )
    assert_refused(run("data", "import", str(p), "--out", "x.spd", cwd=tmp_path), "DTDs or entity")
    assert not (tmp_path / "x.spd").exists()


def test_truncated_and_foreign_files(files, tmp_path):
    raw = files["mlp"].read_bytes()
    (tmp_path / "cut.spz").write_bytes(raw[: len(raw) // 3])
    assert_refused(run("codegen", "cut.spz", "--out", "h", cwd=tmp_path), "cut.spz")
    buf = io.BytesIO()
    with zipfile.ZipFile(buf, "w") as zf:
        zf.writestr("model.json", json.dumps({"format": "sparsepose-model", "version": 2}))
        zf.writestr("evil.npy", b"\x93NUMPY\x01\x00" + b"\x10\x00" + b"{'descr': '|O'}".ljust(16))
    (tmp_path / "foreign.spz").write_bytes(buf.getvalue())
    assert_refused(run("eval", "foreign.spz", "--data", str(files["spd"]), cwd=tmp_path), "foreign.spz")
    assert sorted(p.name for p in tmp_path.iterdir()) == ["cut.spz", "foreign.spz"]


def test_nan_and_negative_options(files, tmp_path):
    assert_refused(
        run("data", "synth", "--out", "s.spd", "--minutes", "nan", cwd=tmp_path),
        "--minutes: must be a finite number, not nan",
    )
    assert_refused(
        run("data", "synth", "--out", "s.spd", "--subjects", "-3", cwd=tmp_path), "--subjects: must be ≥ 1, not -3"
    )
    assert_refused(run("data", "view", str(files["spd"]), "--frame", "-1", cwd=tmp_path), "--frame")
    assert list(tmp_path.iterdir()) == []


def test_memory_limit_override_is_honoured(files, tmp_path):
    # synthesis beyond a tiny limit is refused, naming the override; a malformed override is an error
    proc = run(
        "data", "synth", "--out", "s.spd", "--minutes", "100", cwd=tmp_path, env={"SPARSEPOSE_MEMORY_LIMIT": "1M"}
    )
    assert_refused(proc, "SPARSEPOSE_MEMORY_LIMIT")
    assert_refused(
        run("data", "info", str(files["spd"]), cwd=tmp_path, env={"SPARSEPOSE_MEMORY_LIMIT": "lots"}),
        "SPARSEPOSE_MEMORY_LIMIT='lots'",
    )
