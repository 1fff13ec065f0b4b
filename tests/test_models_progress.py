"""Training progress reports (stages and steps) and the torch thread count."""

from __future__ import annotations

import pytest
import torch

from sparsepose.core import toy
from sparsepose.core.body import sensor_configuration
from sparsepose.core.errors import SparseposeError
from sparsepose.trainer.models.progress import THREADS_ENV, Progress, torch_threads
from sparsepose.trainer.models.train import TrainOptions, train


class Recorder(Progress):
    def __init__(self) -> None:
        self.stages: list[tuple[str, int | None, str]] = []
        self.steps: dict[str, int] = {}
        self.postfixes: list[str] = []

    def stage(self, name: str, total: int | None = None, unit: str = "it") -> None:
        self.stages.append((name, total, unit))
        self.steps[name] = 0

    def step(self, postfix: str = "", n: int = 1) -> None:
        self.steps[self.stages[-1][0]] += n
        self.postfixes.append(postfix)


@pytest.fixture(scope="module")
def dataset():
    return toy.generate(subjects=2, frames_per_subject=300, seed=4)


def test_mlp_reports_epochs_with_validation_loss(dataset, monkeypatch) -> None:
    monkeypatch.setenv(THREADS_ENV, "2")
    before = torch.get_num_threads()
    rec = Recorder()
    model = train(
        dataset,
        sensor_configuration("A"),
        TrainOptions(kind="mlp", hidden=(8,), max_epochs=3, qat_epochs=2, patience=10),
        rec,
    )
    names = [s[0] for s in rec.stages]
    assert names == ["upper float epochs", "upper qat epochs", "lower float epochs", "lower qat epochs"]
    assert rec.stages[0][1:] == (3, "epoch")
    assert rec.steps["upper float epochs"] == 3 and rec.steps["lower qat epochs"] == 2
    assert all(p.startswith("val ") for p in rec.postfixes)
    assert model.meta["halves"]["upper"]["torch_threads"] == 2
    assert torch.get_num_threads() == before  # restored after training


def test_prototype_pruning_reports_seeding_and_iterations(dataset) -> None:
    rec = Recorder()
    train(dataset, sensor_configuration("A"), TrainOptions(kind="nns", prototypes=100, k=5), rec)
    names = [s[0] for s in rec.stages]
    assert names[:2] == ["upper k-means seeding", "upper k-means iterations"]
    assert rec.stages[0][1:] == (100, "seed") and rec.steps["upper k-means seeding"] == 100
    assert 1 <= rec.steps["upper k-means iterations"] <= rec.stages[1][1]


def test_plain_callback_and_no_progress(dataset) -> None:
    lines: list[str] = []
    opts = TrainOptions(kind="mlp", hidden=(8,), max_epochs=2, qat=False)
    train(dataset, sensor_configuration("A"), opts, lines.append)
    assert lines and lines[0].startswith("upper float epochs: val ")
    train(dataset, sensor_configuration("A"), TrainOptions(kind="nns", k=5))  # no reports, no error


def test_torch_threads_setting(monkeypatch) -> None:
    monkeypatch.delenv(THREADS_ENV, raising=False)
    assert torch_threads() == 1
    monkeypatch.setenv(THREADS_ENV, "3")
    assert torch_threads() == 3
    for bad in ("0", "two", "-1"):
        monkeypatch.setenv(THREADS_ENV, bad)
        with pytest.raises(SparseposeError, match=THREADS_ENV):
            torch_threads()
