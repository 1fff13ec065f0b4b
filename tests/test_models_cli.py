"""``sparsepose train`` / ``export-onnx``: exit codes, output files, refusals."""

from __future__ import annotations

from pathlib import Path

import pytest

from sparsepose.cli import main
from sparsepose.core import toy
from sparsepose.core.dataset import save
from sparsepose.core.modelfile import load_model
from sparsepose.trainer.models import recipes


@pytest.fixture(scope="module")
def dataset(tmp_path_factory) -> Path:
    path = tmp_path_factory.mktemp("data") / "toy.spd"
    save(toy.generate(subjects=3, frames_per_subject=300, seed=2), path)
    return path


def test_train_mlp_writes_model_and_refuses_overwrite(dataset: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "m.spz"
    args = [
        "train",
        "--data",
        str(dataset),
        "--learner",
        "mlp",
        "--config",
        "A",
        "--hidden",
        "16,8",
        "--epochs",
        "3",
        "--qat-epochs",
        "1",
        "--exclude-subject",
        "toy2",
        "--out",
        str(out),
    ]
    assert main(args) == 0
    model = load_model(out, expect_config="A")
    assert model.meta["training_subjects"] == ["toy0", "toy1"]
    assert model.halves["upper"].layers[0].weight.shape[0] == 16
    assert main(args) == 2
    assert "already exists" in capsys.readouterr().err
    assert main(args + ["--force"]) == 0
    assert main(["export-onnx", str(out), "--out", str(tmp_path / "onnx")]) == 0
    assert (tmp_path / "onnx" / "upper.onnx").is_file()


def test_train_nns_with_prototypes(dataset: Path, tmp_path: Path) -> None:
    out = tmp_path / "n.spz"
    assert (
        main(
            [
                "train",
                "--data",
                str(dataset),
                "--learner",
                "nns",
                "--config",
                "C",
                "--prototypes",
                "30",
                "--k",
                "50",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    model = load_model(out)
    assert model.halves["lower"].prototype_inputs.shape[0] == 30
    assert model.halves["lower"].k == 30 and model.meta["halves"]["lower"]["k_clipped_from"] == 50


@pytest.mark.parametrize(
    "extra,message",
    [
        (["--config", "Z"], "unknown sensor configuration"),
        (["--config", "A", "--exclude-subject", "nobody"], "subjects are: toy0"),
        (["--config", "A", "--hidden", "10,x"], "--hidden"),
        (["--config", "A", "--prototypes", "5"], "the nns learners only"),
    ],
)
def test_train_errors(dataset: Path, tmp_path: Path, capsys, extra: list[str], message: str) -> None:
    rc = main(["train", "--data", str(dataset), "--learner", "mlp", "--out", str(tmp_path / "x.spz"), *extra])
    assert rc == 2
    err = capsys.readouterr().err
    assert err.startswith("error: ") and message in err and "Traceback" not in err
    assert not (tmp_path / "x.spz").exists()


def test_model_is_a_deprecated_alias_of_learner(dataset: Path, tmp_path: Path, capsys) -> None:
    out = tmp_path / "n.spz"
    assert (
        main(["train", "--data", str(dataset), "--model", "nns", "--config", "A", "--k", "5", "--out", str(out)]) == 0
    )
    err = capsys.readouterr().err
    assert "warning: --model is deprecated; use --learner" in err and len(err.strip().splitlines()) == 1
    assert load_model(out).kind == "nns"
    assert main(["train", "--data", str(dataset), "--config", "A", "--out", str(tmp_path / "x.spz")]) == 2
    assert capsys.readouterr().err.strip() == f"error: train needs --learner {'|'.join(recipes.learner_names())}"
    assert not (tmp_path / "x.spz").exists()


def test_missing_data_and_bad_model_file(tmp_path: Path, capsys) -> None:
    assert (
        main(
            [
                "train",
                "--data",
                str(tmp_path / "no.spd"),
                "--learner",
                "nns",
                "--config",
                "A",
                "--out",
                str(tmp_path / "x.spz"),
            ]
        )
        == 2
    )
    (tmp_path / "bad.spz").write_text("garbage")
    assert main(["export-onnx", str(tmp_path / "bad.spz"), "--out", str(tmp_path / "o")]) == 2
    assert "not a zip" in capsys.readouterr().err
