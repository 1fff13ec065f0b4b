"""The machinery the experiments share: the folds of a split, and a :class:`Lab` that trains and tests on them."""

from __future__ import annotations

from sparsepose.core.body import SensorConfiguration
from sparsepose.core.dataset import Dataset

from ...data.sensors import NoiseModel
from .. import splits
from ..cache import ModelCache
from ..learners import LearnSettings, Trained, train_baseline, train_kind, training_data
from ..metrics import PoseErrors, concat_errors
from ..runner import TestData, evaluate, gather, report_block
from .settings import Settings


def folds_for(ds: Dataset, s: Settings) -> list[splits.Fold]:
    """The folds of ``s.split`` (leave one subject, or one value of a trial attribute, out), at most ``s.max_folds``."""
    if s.split == "subject":
        folds = splits.leave_one_subject_out(ds)
    else:
        folds = splits.leave_one_group_out(ds, s.split)
    return folds[: s.max_folds] if s.max_folds else folds


class Lab:
    """Trains and evaluates per fold, caching models and baselines within one experiment.

    With ``Settings.cache_dir`` trained models are also kept on disk for later experiments
    (:class:`cache.ModelCache`); ``use_disk_cache=False`` trains afresh (timings).
    """

    #: Models trained and loaded from the disk cache by every Lab of this process (for the report).
    counts: dict[str, int] = {"trained": 0, "loaded_from_cache": 0}

    def __init__(self, ds: Dataset, s: Settings, use_disk_cache: bool = True) -> None:
        self.ds, self.s = ds, s
        self._models: dict[tuple, Trained] = {}
        self._train: dict[tuple, Dataset] = {}
        self._test: dict[tuple, TestData] = {}
        self._disk = ModelCache(s.cache_dir) if s.cache_dir and use_disk_cache else None

    def train_ds(self, fold: splits.Fold) -> Dataset:
        key = tuple(fold.train)
        if key not in self._train:
            self._train = {key: training_data(self.ds, fold.train)}  # keep one at a time (memory)
        return self._train[key]

    def test_data(self, fold: splits.Fold) -> TestData:
        key = tuple(fold.test)
        if key not in self._test:
            self._test[key] = gather(self.ds, fold.test, self.s.max_test_frames)
        return self._test[key]

    def model(
        self, fold: splits.Fold, kind: str, config: SensorConfiguration, learn: LearnSettings | None = None
    ) -> Trained:
        learn = learn or self.s.learn
        key = (tuple(fold.train), kind, config.name, learn)  # folds with the same training data share it
        if key not in self._models:
            train_ds = self.train_ds(fold)
            disk_key = self._disk.key(train_ds, kind, config, learn) if self._disk else None
            stored = self._disk.load(disk_key) if self._disk and disk_key else None
            if stored is not None:
                self.s.say(f"  {kind} ({config.name}) for {fold.name} from the model cache")
                Lab.counts["loaded_from_cache"] += 1
                self._models[key] = Trained(stored, float(stored.meta.get("training_seconds", float("nan"))))
            else:
                self.s.say(f"  training {kind} ({config.name}) for {fold.name}")
                Lab.counts["trained"] += 1
                self._models[key] = train_kind(train_ds, kind, config, learn)
                if self._disk and disk_key:
                    self._disk.store(disk_key, self._models[key].model)
        return self._models[key]

    def baseline(self, fold: splits.Fold, config: SensorConfiguration) -> PoseErrors:
        key = ("baseline", fold.name, tuple(fold.train), tuple(fold.test), config.name)
        if key not in self._models:
            base = train_baseline(self.train_ds(fold), config)
            self._models[key] = evaluate(base, self.test_data(fold))[0]  # type: ignore[assignment]
        return self._models[key]  # type: ignore[return-value]

    def errors(
        self,
        fold: splits.Fold,
        kind: str,
        config: SensorConfiguration,
        learn: LearnSettings | None = None,
        noise: NoiseModel | None = None,
        smooth: dict | None = None,
    ) -> PoseErrors:
        m = self.model(fold, kind, config, learn)
        return evaluate(m.model, self.test_data(fold), noise=noise, seed=self.s.seed, smooth=smooth)[0]

    def pooled(self, folds: list[splits.Fold], kind: str, config: SensorConfiguration, **kw: object) -> dict:
        """Pooled frames of all folds: the results block with its baseline."""
        err = concat_errors([self.errors(f, kind, config, **kw) for f in folds])  # type: ignore[arg-type]
        base = concat_errors([self.baseline(f, config) for f in folds])
        return report_block(err, base)
