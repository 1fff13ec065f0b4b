"""Codegen and the golden integer model: determinism, layout, refusals, accuracy against float."""

from __future__ import annotations

import numpy as np
import pytest

from sparsepose.cli import main
from sparsepose.codegen import codegen, golden, scheme, synthetic
from sparsepose.core import quaternion as qt
from sparsepose.core.errors import SparseposeError
from sparsepose.core.modelfile import save_model


@pytest.fixture(scope="module")
def small_mlp():
    return synthetic.random_pose_model("mlp", hidden=(24, 12), seed=3)


@pytest.fixture(scope="module")
def small_nns():
    return synthetic.random_pose_model("nns", n_prototypes=64, k=6, seed=4)


@pytest.fixture(scope="module")
def trained():
    """Tiny trained models (toy data, few epochs) for the float-tolerance checks."""
    from sparsepose.core import toy
    from sparsepose.core.body import sensor_configuration
    from sparsepose.trainer.models import train as tr

    ds = toy.generate(subjects=2, frames_per_subject=400, seed=1)
    cfg = sensor_configuration("D")
    models = {}
    for kind in ("mlp", "nns"):
        opts = tr.TrainOptions(
            kind=kind,
            hidden=(32, 16),
            max_epochs=8,
            qat_epochs=4,
            pelvis_inclination=True,
            k=16,
            prototypes=128,
            seed=0,
        )
        models[kind] = tr.train(ds, cfg, opts)
    return ds, models


def test_output_is_deterministic_and_guarded(tmp_path, small_mlp, small_nns):
    for model in (small_mlp, small_nns):
        a = codegen.generate(model, tmp_path / f"a_{model.kind}", command="cmd")
        b = codegen.generate(model, tmp_path / f"b_{model.kind}", command="cmd")
        assert [p.name for p in a] == [p.name for p in b]
        for pa, pb in zip(a, b, strict=True):
            text = pa.read_text()
            assert pa.read_bytes() == pb.read_bytes()
            guard = pa.name.upper().replace(".", "_")
            assert f"#ifndef {guard}\n#define {guard}" in text and text.rstrip().endswith(f"#endif /* {guard} */")
            if pa.name == "sp_scheme.h":  # the model-independent scheme, as the firmware build writes it
                assert text == scheme.render() and "sparsepose/core/quantisation.py" in text
            else:
                assert model.content_hash in text and "Command: cmd" in text
        family = "sp_mlp.h" if model.kind == "mlp" else "sp_nns.h"
        assert {p.name for p in a} == {"sp_model.h", family, "sp_scheme.h"}


def test_refuses_existing_files_without_force(tmp_path, small_mlp):
    codegen.generate(small_mlp, tmp_path)
    with pytest.raises(SparseposeError, match="--force"):
        codegen.generate(small_mlp, tmp_path)
    codegen.generate(small_mlp, tmp_path, overwrite=True)


def test_interleave_roundtrip():
    rng = np.random.default_rng(0)
    for out, n_in in ((5, 7), (8, 12), (1, 1), (250, 12)):
        w = rng.integers(-127, 128, size=(out, n_in)).astype(np.int8)
        flat = codegen.interleave_weights(w)
        assert flat.size == codegen.pad4(out) * codegen.pad4(n_in)
        assert np.array_equal(codegen.deinterleave_weights(flat, out, n_in), w)


def test_overflowing_accumulator_is_refused_naming_the_layer(tmp_path):
    model = synthetic.random_pose_model("mlp", hidden=(1100, 8), seed=1)
    layer = model.halves["upper"].layers[1]
    layer.weight = np.where(layer.weight >= 0, 1.0, -1.0).astype(np.float32)  # every |w_q| = 127
    with pytest.raises(SparseposeError, match=r"upper half: layer 1 \(1100 -> 8\).*exceeds int32"):
        codegen.generate(model, tmp_path)


def test_nns_k_above_k_max_is_refused(tmp_path, small_nns):
    with pytest.raises(SparseposeError, match="K_MAX"):
        codegen.generate(small_nns, tmp_path, k_max=4)


def test_cli_codegen(tmp_path, small_mlp, capsys):
    path = save_model(small_mlp, tmp_path / "m.spz")
    assert main(["codegen", str(path), "--out", str(tmp_path / "gen")]) == 0
    text = (tmp_path / "gen" / "sp_mlp.h").read_text()
    assert "sparsepose codegen m.spz --out gen" in text
    assert main(["codegen", str(path), "--out", str(tmp_path / "gen")]) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(["codegen", str(tmp_path / "missing.spz"), "--out", str(tmp_path / "x")]) == 2


def test_isqrt_and_normalize_are_exact():
    n = np.concatenate([np.arange(0, 5000), np.random.default_rng(0).integers(0, 2**40, 5000)])
    r = golden.isqrt(n)
    assert np.all(r * r <= n) and np.all((r + 1) * (r + 1) > n)
    y = np.random.default_rng(1).integers(-32768, 32768, size=(2000, 4))
    u = golden.normalize(y).astype(np.float64) / golden.Q_ONE
    assert np.all(np.abs(np.linalg.norm(u, axis=-1) - 1) < 3e-4)
    assert np.array_equal(golden.normalize(np.zeros((1, 4))), [[16384, 0, 0, 0]])


def test_angle_table_error_is_small():
    err = golden.angle_error_bound()
    assert err < 3e-4  # radians; docs/quantisation.md states the measured value
    assert golden.angle_q13(np.array([1 << 28]))[0] == 0
    assert golden.angle_q13(np.array([0]))[0] == round(np.pi * 8192)


def test_inclination_matches_float():
    q = qt.normalize(np.random.default_rng(2).normal(size=(5000, 4)))
    qi = golden.quantize_q14(q)
    got = golden.inclination(qi).astype(np.float64) / golden.Q_ONE
    want = qt.remove_heading(qi / golden.Q_ONE)
    assert np.max(golden.angle_deg(got, want)) < 0.05


def test_validation_codes():
    good = golden.quantize_q14(qt.normalize(np.random.default_rng(3).normal(size=(4, 5, 4))))
    assert np.all(golden.validate(good) == golden.SP_OK)
    bad = good.copy()
    bad[0, 2, 1] = -32768
    bad[1, 3] = 0
    bad[2, 0] = [16384 + 400, 0, 0, 0]
    bad[3, 4] = [12000, 12000, 0, 0]
    assert list(golden.validate(bad)) == [
        golden.SP_ERR_INPUT_NAN_LIKE,
        golden.SP_ERR_INPUT_NAN_LIKE,
        golden.SP_ERR_INPUT_RANGE,
        golden.SP_ERR_INPUT_NOT_UNIT,
    ]
    im = golden.integer_model(synthetic.random_pose_model("mlp", hidden=(8,), seed=0))
    with pytest.raises(SparseposeError, match="frame 0"):
        golden.infer(im, bad)


def test_golden_matches_fake_quant_and_float(trained):
    ds, models = trained
    world = ds.quat[::7]
    for kind, model in models.items():
        im = golden.integer_model(model)
        pose = golden.infer(im, golden.sensors_from_world(im, world)).astype(np.float64) / golden.Q_ONE
        ref = model.predict(world)
        err = golden.angle_deg(pose, ref)
        assert err.mean() < 0.75, (kind, err.mean())
        assert np.percentile(err, 99) < 2.0, kind
        if kind == "mlp":  # the integer path is the scheme the trainer emulates
            fq = golden.angle_deg(pose, model.predict_fake_quant(world))
            assert fq.mean() < 0.1 and fq.max() < 1.0
        # pelvis identity, sensed segments pass through pelvis-relative
        assert np.all(pose[:, 0] == [1, 0, 0, 0])
        rel = qt.relative(world[:, :1], world[:, list(model.config.indices)])
        for j, seg in enumerate(model.config.indices[1:], start=1):
            assert golden.angle_deg(pose[:, seg], rel[:, j]).max() < 0.05
