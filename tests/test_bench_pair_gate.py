"""bench/pair_gate.py: the fixed-α rows are the combination rule, α = 0 the NNS alone, and bad folds
are a clear error."""

from __future__ import annotations

import importlib.util
import json
from pathlib import Path

import numpy as np
import pytest

from sparsepose.core import quaternion as qt
from sparsepose.core import toy
from sparsepose.core.dataset import save
from sparsepose.trainer.models.ensemble import combine

ROOT = Path(__file__).resolve().parents[1]


def _bench():  # type: ignore[no-untyped-def]
    spec = importlib.util.spec_from_file_location("pair_gate", ROOT / "bench" / "pair_gate.py")
    assert spec is not None and spec.loader is not None
    mod = importlib.util.module_from_spec(spec)
    spec.loader.exec_module(mod)
    return mod


def test_blend_is_the_pair_rule_per_half_with_a_per_frame_alpha() -> None:
    pg = _bench()
    rng = np.random.default_rng(0)
    a, b = (qt.normalize(rng.standard_normal((50, 23, 4))) for _ in range(2))
    halves = {"upper": (np.linspace(0, 1, 50), [3, 4]), "lower": (np.linspace(0, 1, 50), [15])}
    same = pg.blend(a, b, halves, lambda d, _h: np.full(len(d), 0.25))
    ref = combine([a, b], [0.25, 0.75])
    cols = [3, 4, 15]
    assert np.allclose(np.abs((same[:, cols] * ref[:, cols]).sum(-1)), 1.0, atol=1e-6)
    assert np.array_equal(same[:, 0], b[:, 0].astype(np.float32))  # not a half's output: the NNS's
    gated = pg.blend(a, b, halves, lambda d, _h: np.where(d > 0.5, 1.0, 0.0))
    assert np.allclose(np.abs((gated[-1, cols] * a[-1, cols]).sum(-1)), 1.0, atol=1e-6)
    assert np.allclose(np.abs((gated[0, cols] * b[0, cols]).sum(-1)), 1.0, atol=1e-6)


def test_probe_runs_on_toy_data_and_refuses_unknown_folds(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    pg = _bench()
    ds = toy.generate(subjects=3, frames_per_subject=150, seed=2)
    data = str(save(ds, tmp_path / "toy.spd"))
    out = tmp_path / "r.json"
    argv = ["--data", data, "--folds", ds.subjects[0], "--prototypes", "24", "--hidden", "8,4", "--out", str(out)]
    assert pg.main(argv) == 0
    rows = json.loads(out.read_text())["rows"]
    assert {"fixed α 0", "fixed α 0.5"} <= set(rows) and all(np.isfinite(r["cm"]) for r in rows.values())
    assert pg.main(["--data", data, "--folds", "nobody"]) == 2
    assert "no subject 'nobody'" in capsys.readouterr().err
