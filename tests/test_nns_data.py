"""The NNS database steps of :mod:`sparsepose.trainer.models.nns_data` and their ``ensemble_cv`` member
options (toy data only, no MLP training)."""

from __future__ import annotations

import json

import numpy as np
import pytest

from sparsepose.core import quaternion as qt
from sparsepose.core import toy
from sparsepose.core.body import SEGMENT_INDEX, sensor_configuration
from sparsepose.core.dataset import save
from sparsepose.core.errors import SparseposeError
from sparsepose.core.features import input_quaternions, mean_pose, to_reference
from sparsepose.trainer.models import augment, ensemble_cv, mixing, nns_data
from sparsepose.trainer.models.recipes import Recipe
from sparsepose.trainer.models.weighted_nns import build as plain_build


def _same_rotations(a: np.ndarray, b: np.ndarray, atol: float = 1e-5) -> bool:
    return bool(np.all(np.abs(np.abs(np.sum(a * b, axis=-1)) - 1.0) < atol))


def test_mirror_appends_the_mirror_image_of_every_frame_sensors_and_targets_alike() -> None:
    ds = toy.generate(subjects=2, frames_per_subject=100, seed=1)
    config = sensor_configuration("D")
    model, facts = nns_data.build(ds, config, nns_data.nns_recipe(mirror=True), k=5)
    n = ds.frames
    assert facts == {"recording_frames": n, "mixed_in": [], "database_frames": 2 * n}
    plain = plain_build(ds, config, ensemble_cv.parse_spec("none"), 5)
    world = np.asarray(ds.quat, dtype=np.float64)
    mirrored = augment.mirror(world)
    for name, hm in model.halves.items():
        ref = plain.halves[name]
        # the recording's rows are the plain database's, with the same (clean) references
        assert np.array_equal(hm.input_ref, ref.input_ref) and np.array_equal(hm.output_ref, ref.output_ref)
        assert np.allclose(hm.prototype_inputs[:n], ref.prototype_inputs, atol=1e-6)
        assert np.allclose(hm.prototype_outputs[:n], ref.prototype_outputs, atol=1e-6)
        # the rest: the features and targets of the mirror image, in the same references
        feats = to_reference(input_quaternions(hm.layout, mirrored), hm.input_ref)
        assert _same_rotations(hm.prototype_inputs[n:], feats)
        cols = [SEGMENT_INDEX[s] for s in hm.layout.outputs]
        outs = to_reference(qt.relative(mirrored[:, :1], mirrored[:, cols]), hm.output_ref)
        assert _same_rotations(hm.prototype_outputs[n:], outs)
    # the baseline is the recording's mean pose, not the database's
    assert np.allclose(model.baseline.rel, plain.baseline.rel)


def test_tilted_copies_change_the_pelvis_only() -> None:
    ds = toy.generate(subjects=1, frames_per_subject=80, seed=2)
    world = np.asarray(ds.quat, dtype=np.float64)
    out = nns_data.database_world(world, np.zeros((0, 23, 4)), nns_data.nns_recipe(tilt_copies=2), seed=0)
    assert out.shape == (3 * len(world), 23, 4)
    pelvis = SEGMENT_INDEX["Pelvis"]
    others = [i for i in range(23) if i != pelvis]
    for c in (1, 2):
        copy = out[c * len(world) : (c + 1) * len(world)]
        assert np.array_equal(copy[:, others], world[:, others])
        angle = 2 * np.degrees(np.arccos(np.minimum(1, np.abs(np.sum(copy[:, pelvis] * world[:, pelvis], -1)))))
        assert 2 < np.median(angle) < 20  # pitch σ 10°, roll σ 3°
    assert nns_data.nns_recipe(tilt_copies=1).tilt_pitch_deg == 10.0
    with pytest.raises(SparseposeError, match="tilt copies"):
        nns_data.nns_recipe(tilt_copies=-1)


def test_mixed_in_databases_add_whole_trials_up_to_the_cap() -> None:
    ds = toy.generate(subjects=2, frames_per_subject=100, seed=3)
    other = toy.generate(subjects=3, frames_per_subject=100, seed=4)  # trials of 50 frames
    recipe = nns_data.nns_recipe(synthetic=True, max_frames=120)
    extra, info = nns_data.mixed_in(float(ds.frame_rate), recipe, [other], ["other"], seed=0)
    assert [i["name"] for i in info] == ["other", nns_data.SYNTHETIC]
    assert info[0]["frames"] == 150  # whole trials until ≥ 120
    assert info[1]["frames"] == len(extra) - 150 > 0
    thinned = mixing.thin_trials(other, 120, 0)
    assert np.array_equal(extra[:150], np.asarray(thinned.quat, dtype=np.float64))
    model, facts = nns_data.build(ds, sensor_configuration("D"), recipe, 5, mix=[other], mix_names=["other"])
    assert facts["database_frames"] == ds.frames + len(extra)
    hm = model.halves["upper"]
    assert len(hm.prototype_inputs) == ds.frames + len(extra)
    assert np.allclose(hm.input_ref, mean_pose(input_quaternions(hm.layout, np.asarray(ds.quat))))
    with pytest.raises(SparseposeError, match="names"):
        nns_data.mixed_in(24.0, Recipe(), [other], [], 0)


def test_member_options_round_trip_and_bad_ones_are_errors() -> None:
    for text in ("nns:p768:k20:r1", "nns:p768:k20:t1", "nns:p768:k20:xbandai:n4000", "nns:p768:k20:r1:t1:xcmu:xsynth"):
        m = ensemble_cv.parse_member(text)
        assert m.label == text and m.more_data
    assert ensemble_cv.parse_member("nns:p768:k20:xsynth:n8000").label == "nns:p768:k20:xsynth"
    incl = ensemble_cv.parse_member("nns:p768:k20:i1:t1")
    assert incl.label == "nns:p768:k20:i1:t1" and incl.inclination and incl.own_database
    assert ensemble_cv.parse_member("nns:p768:k20:i1").own_database and not ensemble_cv.parse_member("nns").own_database
    assert not ensemble_cv.parse_member("nns:p768:k20:r0").more_data
    for bad, msg in (
        ("nns:n4000", "needs an xNAME"),
        ("nns:xa:xa", "twice"),
        ("nns:r1:m0.1", "orientation-only"),
        ("nns:i1:m0.1", "orientation-only"),
        ("nns:r2", "r1"),
        ("nns:x/etc", "letters"),
        ("mlp:r1", "option"),
        ("nns:t-1", "option"),
    ):
        with pytest.raises(SparseposeError, match=msg):
            ensemble_cv.parse_member(bad)


def test_extra_databases_must_be_named_and_never_the_data_file(tmp_path) -> None:
    data = save(toy.generate(subjects=2, frames_per_subject=60, seed=5), tmp_path / "d.spd")
    other = save(toy.generate(subjects=2, frames_per_subject=60, seed=6), tmp_path / "o.spd")
    labels = {"nns:p768:k20:xo"}
    with pytest.raises(SparseposeError, match="give --extra"):
        ensemble_cv.load_extras("", str(data), labels)
    with pytest.raises(SparseposeError, match="never mixed into its own folds"):
        ensemble_cv.load_extras(f"o={data}", str(data), labels)
    for bad in ("o", f"synth={other}", f"o={other},o={other}"):
        with pytest.raises(SparseposeError, match="bad --extra"):
            ensemble_cv.load_extras(bad, str(data), labels)
    paths, sets = ensemble_cv.load_extras(f"o={other}", str(data), labels)
    assert paths == {"o": str(other.resolve())} and sets["o"].frames == 120


def test_cv_tool_measures_an_nns_with_more_data(tmp_path, capsys: pytest.CaptureFixture[str]) -> None:
    ds = toy.generate(subjects=3, frames_per_subject=200, seed=6)
    data = save(ds, tmp_path / "toy.spd")
    other = save(toy.generate(subjects=2, frames_per_subject=200, seed=7), tmp_path / "other.spd")
    out, cache = tmp_path / "r.json", tmp_path / "cache"
    argv = ["--data", str(data), "--quick", "--folds", ds.subjects[0], "--reference", "nns:p64", "--cache", str(cache)]
    argv += ["--combos", "nns:p64+nns:p64:r1:xother:xsynth:n150", "--extra", f"other={other}", "--out", str(out)]
    assert ensemble_cv.main(argv) == 0
    (fold,) = json.loads(out.read_text())["folds"]
    assert {"nns:p64:k20", "nns:p64:k20:r1:xother:xsynth:n150"} <= set(fold["outer"])
    facts = [json.loads(p.read_text())["info"] for p in cache.glob("*.json")]
    (db,) = [f["database"] for f in facts if "database" in f]
    assert [m["name"] for m in db["mixed_in"]] == ["other", "synth"]
    assert db["database_frames"] == 2 * (db["recording_frames"] + sum(m["frames"] for m in db["mixed_in"]))
    # a member that mixes in a file not given is an error before any training
    bad = [a if a != f"other={other}" else "" for a in argv]
    assert ensemble_cv.main(bad) == 2
    assert "error: members mix in other" in capsys.readouterr().err


# --- the deployable option: ``sparsepose train --nns-tilt-copies N`` -------------------------------------


def test_tilted_nns_database_in_a_combination_model_round_trips_through_verify(tmp_path_factory, capsys) -> None:
    import link_fixtures as lf

    from sparsepose.cli import main
    from sparsepose.core.modelfile import load_model
    from sparsepose.host import verify as V

    folder = lf.shared_folder(tmp_path_factory)
    data = lf.tiny_dataset(folder)
    plain = load_model(lf.tiny_model(folder, "mlp+nns"))  # the same options without the tilted copies
    path = lf.tiny_model(folder, "mlp+nns", nns_tilt_copies=2)
    model = load_model(path)
    assert model.meta["options"]["nns_tilt_copies"] == 2
    frames = model.meta["training_frames"]
    for name, hm in model.halves.items():
        info = model.meta["halves"][name]
        if not hm.layout.outputs:
            continue
        # the NNS's database: the training frames and two tilted copies; the model: still 64 prototypes
        assert info["nns"]["database"] == 3 * frames and len(hm.prototype_inputs) == 64 and hm.k == 8
        # the MLP member and the references are the plain model's, bit for bit
        ref = plain.halves[name]
        assert np.array_equal(hm.input_ref, ref.input_ref) and np.array_equal(hm.output_ref, ref.output_ref)
        for a, b in zip(hm.layers, ref.layers, strict=True):
            assert np.array_equal(a.weight, b.weight) and np.array_equal(a.bias, b.bias)
        assert not np.array_equal(hm.prototype_inputs, ref.prototype_inputs)
    client = lf.inproc_client(path, folder)
    try:
        r = V.verify(client, load_model(path), V.load_check_frames(load_model(path), str(data), 60), pings=1)
    finally:
        client.close()
    # the device answers every frame as the golden model does, bit for bit. (Not r["passed"]: that also
    # bounds the angle to the float model, and the 3-epoch MLP member here answers 41 (frame, segment)
    # pairs about 180° from the NNS, |<u_m, u_n>| < 0.05, where the rule's sign flip may fall either way
    # in float and Q14: one such pair is 135° off. The plain tiny model has the same 41 pairs.)
    assert r["bit_exact"] and r["mismatched_frames"] == 0 and r["frames"] == 60, r["failures"]
    assert r["mean_quat_angle_deg"] < 1.0 and r["device"]["kind"] == "mlp+nns"
    # the command line: the option, and clear errors where it does not apply
    out = folder / "cli-tilt.spz"
    argv = ["train", "--data", str(data), "--config", "D", "--prototypes", "32", "--nns-tilt-copies", "1"]
    assert main([*argv, "--learner", "nns", "--out", str(out), "--force"]) == 0
    assert load_model(out).meta["halves"]["upper"]["database"] == 2 * load_model(out).meta["training_frames"]
    assert main([*argv[:-4], "--nns-tilt-copies", "1", "--learner", "mlp", "--out", str(out), "--force"]) == 2
    assert "applies to the nns learners" in capsys.readouterr().err


def test_the_inclination_is_one_more_feature_of_the_database() -> None:
    ds = toy.generate(subjects=2, frames_per_subject=80, seed=9)
    config = sensor_configuration("D")
    model, _ = nns_data.build(ds, config, nns_data.nns_recipe(tilt_copies=1), 5, inclination=True)
    plain, _ = nns_data.build(ds, config, nns_data.nns_recipe(tilt_copies=1), 5)
    for name, hm in model.halves.items():
        ref = plain.halves[name]
        assert hm.layout.pelvis_inclination and hm.layout.n_features == ref.layout.n_features + 1
        assert hm.prototype_inputs.shape == (2 * ds.frames, ref.prototype_inputs.shape[1] + 1, 4)
        assert np.allclose(hm.prototype_inputs[:, :-1], ref.prototype_inputs, atol=1e-6)
    est = model.predict_trial(np.asarray(ds.quat[:40]), ensemble_cv.FeatureWeights(), quantized=True)
    assert est.shape == (40, 23, 4) and np.all(np.isfinite(est))
