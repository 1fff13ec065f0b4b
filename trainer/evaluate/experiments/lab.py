"""The machinery the experiments share: the folds of a split, and a :class:`Lab` that trains and tests on them.

An experiment first lists its units of work (:meth:`Lab.test` / :meth:`Lab.plan`: one fold × one
condition × one learner, pure :class:`.tasks.TestTask` descriptions), hands them to :meth:`Lab.run`,
which runs them through the run's executor (:mod:`.runtime`), and then assembles its results from
:meth:`Lab.errors`, :meth:`Lab.baseline` and :meth:`Lab.pooled` in its own fixed order, so the
results do not depend on the order in which tasks finish, nor on where they ran.
"""

from __future__ import annotations

from sparsepose.core.body import SensorConfiguration
from sparsepose.core.dataset import Dataset

from ...data.sensors import NoiseModel
from .. import splits
from ..learners import LearnSettings, Trained, train_baseline, train_kind, training_data
from ..metrics import PoseErrors, concat_errors
from ..runner import TestData, evaluate, gather, report_block
from . import workstate
from .runtime import Runtime
from .settings import Settings
from .tasks import ModelTask, TestTask, fold_of


def folds_for(ds: Dataset, s: Settings) -> list[splits.Fold]:
    """The folds of ``s.split`` (leave one subject, or one value of a trial attribute, out), at most ``s.max_folds``."""
    if s.split == "subject":
        folds = splits.leave_one_subject_out(ds)
    else:
        folds = splits.leave_one_group_out(ds, s.split)
    return folds[: s.max_folds] if s.max_folds else folds


class Lab:
    """Trains and evaluates per fold through the run's executor, keeping every result of one experiment.

    Models go through a folder (``Settings.cache_dir``, or the run's hand-off folder) and are kept
    there for later experiments when it is the user's cache (:class:`cache.ModelCache`).
    ``use_disk_cache=False`` trains afresh in this process (timings: the ``cost`` experiment).
    """

    #: Models trained and loaded from the disk cache by every Lab of this process (for the report).
    counts: dict[str, int] = {"trained": 0, "loaded_from_cache": 0}

    def __init__(self, ds: Dataset, s: Settings, use_disk_cache: bool = True) -> None:
        self.ds, self.s = ds, s
        self.direct = not use_disk_cache
        self.runtime = s.runtime if s.runtime is not None else Runtime.in_process(ds, s)
        self._trained: dict[tuple, Trained] = {}  # direct mode
        self._keys: dict[ModelTask, str] = {}
        self._errors: dict[TestTask, PoseErrors] = {}

    # -- the units of work ---------------------------------------------------------------------
    def test(
        self,
        fold: splits.Fold,
        kind: str,
        config: SensorConfiguration,
        learn: LearnSettings | None = None,
        noise: NoiseModel | None = None,
        smooth: dict | None = None,
    ) -> TestTask:
        """The description of one unit of work: ``kind`` (or ``"baseline"``) on ``fold`` under one condition."""
        name, train, test = fold_of(fold)
        if kind == "baseline":
            return TestTask(name, train, test, kind, config, self.s.max_test_frames)
        return TestTask(name, train, test, kind, config, self.s.max_test_frames, self.s.seed,
                        learn or self.s.learn, noise if noise is not None and not noise.is_zero else None,
                        tuple(sorted(smooth.items())) if smooth is not None else None)  # fmt: skip

    def plan(self, folds: list[splits.Fold], kind: str, config: SensorConfiguration, **kw: object) -> list[TestTask]:
        """The tasks of :meth:`pooled`: ``kind`` under one condition on every fold, and the baselines."""
        return [self.test(f, kind, config, **kw) for f in folds] + [self.test(f, "baseline", config) for f in folds]  # type: ignore[arg-type]

    def run(self, tasks: list[TestTask]) -> None:
        """Run every task not yet done (and the models they need) through the executor."""
        if self.direct:
            return
        todo = list(dict.fromkeys(t for t in tasks if t not in self._errors))
        models = list(dict.fromkeys(t.model for t in todo if t.model is not None and t.model not in self._keys))
        done_models, errors = self.runtime.run(models, todo, dict(self._keys))
        for m, d in done_models.items():
            self._keys[m] = d.key
            Lab.counts["loaded_from_cache" if d.loaded_from_cache else "trained"] += 1
        self._errors.update(errors)

    # -- results -------------------------------------------------------------------------------
    def train_ds(self, fold: splits.Fold) -> Dataset:
        return workstate.train_ds(self.runtime.context.data, tuple(fold.train)) if not self.direct \
            else training_data(self.ds, fold.train)  # fmt: skip

    def test_data(self, fold: splits.Fold) -> TestData:
        if self.direct:
            return gather(self.ds, fold.test, self.s.max_test_frames)
        return workstate.test_data(self.runtime.context.data, tuple(fold.test), self.s.max_test_frames)

    def model(
        self, fold: splits.Fold, kind: str, config: SensorConfiguration, learn: LearnSettings | None = None
    ) -> Trained:
        learn = learn or self.s.learn
        if self.direct:
            key = (tuple(fold.train), kind, config.name, learn)
            if key not in self._trained:
                self.s.say(f"  training {kind} ({config.name}) for {fold.name}")
                Lab.counts["trained"] += 1
                self._trained[key] = train_kind(training_data(self.ds, fold.train), kind, config, learn)
            return self._trained[key]
        task = self.test(fold, kind, config, learn).model
        assert task is not None
        if task not in self._keys:
            done, _ = self.runtime.run([task], [], {})
            self._keys[task] = done[task].key
            Lab.counts["loaded_from_cache" if done[task].loaded_from_cache else "trained"] += 1
        stored = workstate.model(self.runtime.context.store, self._keys[task])
        assert stored is not None
        return Trained(stored, float(stored.meta.get("training_seconds", float("nan"))))

    def _result(self, task: TestTask) -> PoseErrors:
        if task not in self._errors:
            self.run([task])
        return self._errors[task]

    def baseline(self, fold: splits.Fold, config: SensorConfiguration) -> PoseErrors:
        if self.direct:
            return evaluate(train_baseline(training_data(self.ds, fold.train), config), self.test_data(fold))[0]
        return self._result(self.test(fold, "baseline", config))

    def errors(
        self,
        fold: splits.Fold,
        kind: str,
        config: SensorConfiguration,
        learn: LearnSettings | None = None,
        noise: NoiseModel | None = None,
        smooth: dict | None = None,
    ) -> PoseErrors:
        if self.direct:
            m = self.model(fold, kind, config, learn)
            return evaluate(m.model, self.test_data(fold), noise=noise, seed=self.s.seed, smooth=smooth)[0]
        return self._result(self.test(fold, kind, config, learn, noise, smooth))

    def pooled(self, folds: list[splits.Fold], kind: str, config: SensorConfiguration, **kw: object) -> dict:
        """Pooled frames of all folds: the results block with its baseline."""
        err = concat_errors([self.errors(f, kind, config, **kw) for f in folds])  # type: ignore[arg-type]
        base = concat_errors([self.baseline(f, config) for f in folds])
        return report_block(err, base)
