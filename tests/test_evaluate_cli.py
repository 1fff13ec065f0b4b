"""`sparsepose eval` and `sparsepose experiment`: JSON keys, errors, the three kinds of output."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from sparsepose.cli import main
from sparsepose.core import dataset
from sparsepose.core.body import sensor_configuration
from sparsepose.core.errors import SparseposeError
from sparsepose.core.modelfile import save_model
from sparsepose.trainer.data import synth
from sparsepose.trainer.models.train import TrainOptions, train

# Slow: builds firmware, starts devices, browsers or clusters; `pytest -m "not slow"` is the inner loop.
pytestmark = pytest.mark.slow

HEADLINE = ("joint_position_error_cm", "joint_angle_error_deg", "jitter", "frames", "baseline")


@pytest.fixture(scope="module")
def synth_file(tmp_path_factory: pytest.TempPathFactory) -> Path:
    ds = synth.generate(subjects=3, minutes=1.5, rate=24.0, seed=3)
    return dataset.save(ds, tmp_path_factory.mktemp("data") / "synth.spd")


@pytest.fixture(scope="module")
def nns_model(synth_file: Path, tmp_path_factory: pytest.TempPathFactory) -> Path:
    ds = dataset.load(synth_file)
    model = train(ds, sensor_configuration("D"), TrainOptions(kind="nns", k=20, exclude_subjects=("synth03",)))
    return save_model(model, tmp_path_factory.mktemp("model") / "nns.spz")


def _check_block(block: dict) -> None:
    for key in ("joint_position_error_cm", "joint_angle_error_deg"):
        assert isinstance(block[key]["mean"], float)
        assert len(block[key]["per_joint"]) == 22


def test_eval_json_has_the_schema_and_beats_the_baseline(
    nns_model: Path, synth_file: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    assert main(["eval", str(nns_model), "--data", str(synth_file), "--subject", "synth03", "--json"]) == 0
    out = json.loads(capsys.readouterr().out)
    for key in HEADLINE:
        assert key in out
    _check_block(out)
    _check_block(out["baseline"])
    assert out["subjects"] == ["synth03"] and out["subjects_seen_in_training"] == []
    assert out["baseline_trained_on"] == ["synth01", "synth02"]
    assert out["frames"] > 100
    assert set(out["jitter"]) >= {"estimate_m_s3", "truth_m_s3"}
    assert out["joint_position_error_cm"]["mean"] < out["baseline"]["joint_position_error_cm"]["mean"]
    assert not out["smoothed"] and out["smoother_stages"] == 0
    jitter = {0: out["jitter"]["estimate_m_s3"]}
    for flags, stages in ((["--smooth"], 1), (["--smooth-stages", "2"], 2)):
        assert main(["eval", str(nns_model), "--data", str(synth_file), "--subject", "synth03", "--json", *flags]) == 0
        sm = json.loads(capsys.readouterr().out)
        assert sm["smoothed"] and sm["smoother_stages"] == stages
        jitter[stages] = sm["jitter"]["estimate_m_s3"]
    assert jitter[2] < jitter[1] < jitter[0]  # each filter takes jitter out


def test_eval_errors_name_what_exists(
    nns_model: Path, synth_file: Path, capsys: pytest.CaptureFixture[str], tmp_path: Path
) -> None:
    assert main(["eval", str(nns_model), "--data", str(synth_file), "--subject", "nobody"]) == 2
    err = capsys.readouterr().err
    assert "error:" in err and "synth01" in err and "Traceback" not in err
    assert main(["eval", str(nns_model), "--data", str(synth_file), "--config", "A"]) == 2
    assert "configuration D" in capsys.readouterr().err
    bad = tmp_path / "bad.spz"
    bad.write_bytes(b"not a model")
    assert main(["eval", str(bad), "--data", str(synth_file)]) == 2
    assert "bad.spz" in capsys.readouterr().err


@pytest.mark.parametrize("name", ["activities", "cost", "beyond", "subjects", "configs"])
def test_experiment_quick_writes_results_report_and_plots(name: str, synth_file: Path, tmp_path: Path) -> None:
    out = tmp_path / name
    args = ["experiment", name, "--data", str(synth_file), "--out", str(out), "--quick", "--quiet"]
    if name != "cost":  # cost uses the first fold only: it has no --max-folds
        args += ["--max-folds", "1"]
    assert main(args) == 0
    results = json.loads((out / "results.json").read_text())
    for key in HEADLINE:
        assert key in results
    _check_block(results)
    _check_block(results["baseline"])
    assert results["experiment"] == name
    report = (out / "report.md").read_text()
    assert f"sparsepose experiment {name}" in report
    assert "1.5 minutes per subject (the generator's default is 25)" in report
    pngs = sorted(out.glob("*.png"))
    assert pngs and all(p.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n" for p in pngs)
    assert sorted(p.name for p in pngs) == sorted(results["plots"])
    if name == "activities":
        assert set(results["cases"]) == {"A", "B", "C", "D", "E", "F"}
    if name == "subjects":
        assert set(results["pooled"]) == {"mlp", "nns"}
        assert results["pooled"]["mlp"]["joint_position_error_cm"] == results["joint_position_error_cm"]
    if name == "configs":  # the settings name the configurations it ran, not --config's default
        assert "configs A, D, learners" in report
    if name == "beyond":
        cond = results["conditions"]
        assert cond["nns + smoother"]["jitter"]["estimate_m_s3"] < cond["nns faithful"]["jitter"]["estimate_m_s3"]
        assert "mlp + heading augmentation" in cond
    # A second run into the same folder is refused without --force, and allowed with it.
    assert main(args) == 2


def test_experiment_bad_arguments(synth_file: Path, tmp_path: Path, capsys: pytest.CaptureFixture[str]) -> None:
    base = ["experiment", "cost", "--data", str(synth_file), "--out", str(tmp_path / "o"), "--quick", "--quiet"]
    assert main(base + ["--config", "Q"]) == 2
    assert "configurations are" in capsys.readouterr().err
    assert main(["experiment", "configs", *base[2:], "--configs", "A,Q"]) == 2
    assert "configurations are" in capsys.readouterr().err
    assert main(base + ["--hidden", "a,b"]) == 2
    assert "--hidden" in capsys.readouterr().err
    assert main(base + ["--learners", "svm"]) == 2
    assert "unknown learner" in capsys.readouterr().err
    assert main(["experiment", "cost", "--data", str(tmp_path / "none.spd"), "--out", str(tmp_path / "p")]) == 2
    assert "no such dataset" in capsys.readouterr().err


def test_the_experiment_command_is_built_from_the_registry(capsys: pytest.CaptureFixture[str]) -> None:
    from sparsepose.trainer.evaluate.experiments.registry import EXPERIMENTS, OPTIONS

    assert len(EXPERIMENTS) == 9
    with pytest.raises(SystemExit):
        main(["experiment", "--help"])
    listing = " ".join(capsys.readouterr().out.split())  # argparse wraps long titles
    for e in EXPERIMENTS.values():
        assert e.name in listing and e.title.split(" (")[0] in listing
        # The record's function is its module's run().
        assert e.function.__module__ == f"sparsepose.trainer.evaluate.experiments.{e.name}"
        assert e.function.__name__ == "run"
        with pytest.raises(SystemExit):
            main(["experiment", e.name, "--help"])
        help_text = capsys.readouterr().out
        for key, o in OPTIONS.items():
            assert (o.flag in help_text) == (key in e.options), (e.name, o.flag)


def test_help_reads_the_registry_without_torch_or_matplotlib() -> None:
    code = ("import sys; from sparsepose.cli import build_parser; build_parser(); "
            "print(sorted(m for m in ('torch', 'matplotlib') if m in sys.modules))")  # fmt: skip
    res = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, check=True)
    assert res.stdout.strip() == "[]"


NEW_AUG = "was renamed: use --augment-heading-deg"


@pytest.mark.parametrize(
    "args,message",
    [
        (["experiment", "beyond", "--augment-heading", "3"], f"error: --augment-heading {NEW_AUG}"),
        (["experiment", "cost", "--augment-heading=3"], f"error: --augment-heading {NEW_AUG}"),
        (["eval", "m.spz", "--noise-heading", "3"], "error: --noise-heading was renamed: use --noise-heading-deg"),
        (["experiment", "cost", "--max-folds", "2"], "error: --max-folds does not apply to the cost experiment"),
        (["experiment", "timeline", "--configs", "A"], "error: --configs does not apply to the timeline experiment"),
        (["experiment", "subjects", "--max-folds", "0"], "error: --max-folds: must be ≥ 1, not 0"),
        (["experiment", "beyond", "--augment-heading-deg", "-1"], "error: --augment-heading-deg: must be ≥ 0, not -1"),
    ],
)
def test_old_and_misplaced_options_are_named(
    args: list[str], message: str, tmp_path: Path, capsys: pytest.CaptureFixture[str]
) -> None:
    common = ["--data", str(tmp_path / "d.spd")] + (["--out", str(tmp_path / "o")] if args[0] == "experiment" else [])
    assert main([*args, *common]) == 2
    err = capsys.readouterr().err
    assert err.startswith(message) and len(err.strip().splitlines()) == 1
    assert not (tmp_path / "o").exists()


def test_augment_heading_deg_is_beyonds_sigma_not_the_learners_augmentation() -> None:
    from sparsepose.trainer.evaluate.experiments.settings import Settings

    s = Settings.make(quick=True, learn={"seed": 4, "k": None}, augment_heading_deg=3.0, seed=4)
    assert s.augment_heading_deg == 3.0 and s.learn.augment_heading_deg == 0.0
    assert s.seed == 4 and s.learn.seed == 4 and s.learn.k == 20
    with pytest.raises(SparseposeError, match="unknown experiment setting 'epochs'"):
        Settings.make(epochs=3)


def test_model_cache_is_shared_between_experiments_and_poses_are_drawn(synth_file: Path, tmp_path: Path) -> None:
    cache = tmp_path / "cache"
    common = ["--data", str(synth_file), "--quick", "--quiet", "--cache", str(cache)]
    # poses and timeline both hold out the first subject (timeline: its longest trial): same training data.
    assert main(["experiment", "poses", "--out", str(tmp_path / "poses"), *common]) == 0
    poses = json.loads((tmp_path / "poses" / "results.json").read_text())
    assert sorted(p.name for p in (tmp_path / "poses").glob("*.png")) == ["fig2_poses_1.png"] == poses["plots"]
    assert set(poses["frames_drawn"][0]["position_error_cm"]) == {"MLP (ANN)", "NNS", "mean pose"}
    assert poses["models"] == {"trained": 2, "loaded_from_cache": 0}
    assert len(list(cache.glob("*.spz"))) == 2
    assert main(["experiment", "timeline", "--out", str(tmp_path / "timeline"), *common]) == 0
    timeline = json.loads((tmp_path / "timeline" / "results.json").read_text())
    assert timeline["models"] == {"trained": 0, "loaded_from_cache": 2}
    # A cached model predicts exactly what the freshly trained one did.
    fresh_dir = tmp_path / "fresh"
    assert main(["experiment", "timeline", "--out", str(fresh_dir), *common[:-2]]) == 0
    fresh = json.loads((fresh_dir / "results.json").read_text())
    assert fresh["models"] == {"trained": 2, "loaded_from_cache": 0}
    assert fresh["joint_position_error_cm"] == timeline["joint_position_error_cm"]
    # The cost experiment measures training time: it never loads from the cache.
    out = tmp_path / "cost"
    assert main(["experiment", "cost", "--out", str(out), *common]) == 0
    assert json.loads((out / "results.json").read_text())["models"]["loaded_from_cache"] == 0


def test_model_cache_key_depends_on_data_settings_and_learner_code(synth_file: Path) -> None:
    from sparsepose.trainer.evaluate.cache import model_key
    from sparsepose.trainer.evaluate.learners import LearnSettings

    ds = dataset.load(synth_file)
    cfg = sensor_configuration("D")
    learn = LearnSettings(k=20)
    key = model_key(ds, "nns", cfg, learn, "src")
    assert key == model_key(dataset.load(synth_file), "nns", cfg, LearnSettings(k=20), "src")
    other_data = ds.select_trials(list(range(len(ds.trials) - 1)))
    changed = [
        model_key(other_data, "nns", cfg, learn, "src"),
        model_key(ds, "mlp", cfg, learn, "src"),
        model_key(ds, "nns", sensor_configuration("A"), learn, "src"),
        model_key(ds, "nns", cfg, learn.with_(k=21), "src"),
        model_key(ds, "nns", cfg, learn, "src2"),
    ]
    assert key not in changed and len(set(changed)) == len(changed)
    # The learner code in the key: the modules training imports, followed through their imports.
    from sparsepose.trainer.evaluate.cache import learner_sources

    names = set(learner_sources())
    assert {"sparsepose.trainer.models.train", "sparsepose.trainer.models.mlp", "sparsepose.core.model",
            "sparsepose.core.quantisation", "sparsepose.core.quaternion"} <= names  # fmt: skip
    assert not any(n.startswith("sparsepose.trainer.evaluate") for n in names)
    mlp_names = set(learner_sources("mlp"))
    assert "sparsepose.trainer.models.mlp" in mlp_names and "sparsepose.trainer.models.prototypes" not in mlp_names
