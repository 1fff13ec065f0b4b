"""What every experiment is given (:class:`Settings`) and what it returns (:class:`Outcome`)."""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import asdict, dataclass, field, replace
from typing import TYPE_CHECKING

from sparsepose.core.body import CONFIGURATION_SITES
from sparsepose.core.errors import SparseposeError

from ..learners import LearnSettings

if TYPE_CHECKING:
    from .runtime import Runtime


@dataclass
class Settings:
    """The settings of one experiment run; ``learn`` holds those of the learners it trains.

    ``to_json`` goes into ``results.json`` as ``settings``, so a result states what produced it.
    """

    quick: bool = False
    config: str = "D"
    configs: tuple[str, ...] | None = None  # configs experiment: which of A-F (default all; quick A, D)
    learners: tuple[str, ...] = ("mlp", "nns")
    split: str = "subject"  # or a trial attribute for leave-one-group-out (e.g. "style")
    max_folds: int | None = None
    max_test_frames: int | None = 6000
    learn: LearnSettings = field(default_factory=LearnSettings)
    seed: int = 0
    trial: str | None = None  # timeline: the trial to plot
    augment_heading_deg: float = 5.0  # beyond: heading augmentation and test-noise sigma (deg)
    cv_k: tuple[int, ...] = (50, 200, 500)
    cv_hidden: tuple[tuple[int, ...], ...] = ((100, 50), (250, 100))
    cache_dir: str | None = None  # trained models shared between experiments (cache.ModelCache)
    progress: Callable[[str], None] | None = None
    runtime: Runtime | None = None  # where the tasks run (the driver's executor); not a result setting

    @classmethod
    def make(cls, quick: bool = False, learn: dict[str, object] | None = None, **overrides: object) -> Settings:
        """Defaults, or the ``--quick`` ones (CI: 2 folds, few epochs, small nets and k), then the changes.

        ``learn`` changes :class:`LearnSettings` fields, ``overrides`` this class's fields; ``None``
        values keep the default. The two are separate because both have an ``augment_heading_deg``:
        the experiment's (``beyond``'s σ) is not the learners' training augmentation.
        """
        s = cls(quick=quick)
        if quick:
            s.max_folds = 2
            s.max_test_frames = 300
            s.learn = LearnSettings(epochs=30, qat_epochs=2, hidden=(48, 24), k=20, max_train_frames=1200)
            s.cv_k = (5, 20)
            s.cv_hidden = ((24, 12), (48, 24))
        learn_changes = {k: v for k, v in (learn or {}).items() if v is not None}
        for k in learn_changes:
            if k not in LearnSettings.__dataclass_fields__:
                raise SparseposeError(f"unknown learner setting {k!r}")
        if learn_changes:
            s.learn = s.learn.with_(**learn_changes)
        for k, v in overrides.items():
            if v is not None:
                if k not in cls.__dataclass_fields__ or k in ("learn", "quick"):
                    raise SparseposeError(f"unknown experiment setting {k!r}")
                setattr(s, k, v)
        return s

    def configurations(self) -> tuple[str, ...]:
        """The configs experiment's configurations: ``configs``, else A–F (``--quick``: A and D)."""
        return self.configs or (("A", "D") if self.quick else tuple(CONFIGURATION_SITES))

    def to_json(self) -> dict:
        return {k: v for k, v in asdict(replace(self, progress=None, runtime=None)).items()
                if k not in ("progress", "runtime")}  # fmt: skip

    def say(self, msg: str) -> None:
        if self.progress is not None:
            self.progress(msg)


@dataclass
class Outcome:
    """An experiment's result: ``results.json`` content, ``report.md`` sections (title, markdown), plot files."""

    results: dict
    sections: list[tuple[str, str]]
    plots: list[str]
