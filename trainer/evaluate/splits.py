"""Train/test splits of the paper's evaluation: by subject, by any trial attribute, and Table 3.

A :class:`Fold` lists trial indices of one dataset. Subject-wise splits never put a subject in both
sides (``Fold.check_disjoint_subjects``); splits by another attribute (e.g. Bandai-Namco's style,
which has no actor ids) are disjoint in that attribute instead.

Subject-wise k-fold cross-validation (Table 2) uses ``min(k, number of training subjects)`` folds:
with fewer subjects than folds every fold holds out exactly one subject (leave-one-out).
"""

from __future__ import annotations

import re
from collections.abc import Iterable
from dataclasses import dataclass, field

import numpy as np

from sparsepose.core.dataset import Dataset, Trial
from sparsepose.core.errors import SparseposeError

GROUP_ATTRIBUTES = ("subject", "activity", "name", "source", "style")


@dataclass
class Fold:
    name: str
    train: list[int]  # trial indices
    test: list[int]
    held_out: str = ""  # the subject / group / case that is tested
    info: dict = field(default_factory=dict)

    def subjects(self, ds: Dataset, side: str) -> set[int]:
        trials = self.train if side == "train" else self.test
        return {ds.trials[i].subject for i in trials}

    def check_disjoint_subjects(self, ds: Dataset) -> None:
        both = self.subjects(ds, "train") & self.subjects(ds, "test")
        if both:
            names = ", ".join(ds.subjects[s] for s in sorted(both))
            raise SparseposeError(f"fold {self.name}: subject(s) {names} in both training and test data")


def _require_subjects(ds: Dataset, n: int, what: str) -> None:
    used = sorted({t.subject for t in ds.trials})
    if len(used) < n:
        raise SparseposeError(
            f"{what} needs at least {n} subjects, the dataset has {len(used)} "
            f"({', '.join(ds.subjects[s] for s in used)})"
        )


def leave_one_subject_out(ds: Dataset, subjects: list[str] | None = None) -> list[Fold]:
    """One fold per subject (or per named subject): its trials test, all other subjects' train."""
    _require_subjects(ds, 2, "leave-one-subject-out")
    chosen = [ds.subject_index(s) for s in subjects] if subjects else sorted({t.subject for t in ds.trials})
    folds = []
    for s in chosen:
        test = [i for i, t in enumerate(ds.trials) if t.subject == s]
        train = [i for i, t in enumerate(ds.trials) if t.subject != s]
        if not test:
            raise SparseposeError(f"subject {ds.subjects[s]!r} has no trials")
        fold = Fold(f"subject-{ds.subjects[s]}", train, test, ds.subjects[s])
        fold.check_disjoint_subjects(ds)
        folds.append(fold)
    return folds


def subject_kfold(ds: Dataset, trials: list[int], k: int = 5, seed: int = 0) -> list[Fold]:
    """Subject-wise k-fold CV over the given (training) trials: ``min(k, subjects)`` folds.

    Subjects are shuffled with ``seed`` and dealt round-robin, so fold sizes differ by at most one
    subject; every subject is validated exactly once.
    """
    if k < 2:
        raise SparseposeError(f"cross-validation needs at least 2 folds, not {k}")
    subj = sorted({ds.trials[i].subject for i in trials})
    if len(subj) < 2:
        raise SparseposeError(f"subject-wise cross-validation needs at least 2 training subjects, got {len(subj)}")
    n = min(k, len(subj))
    order = np.random.default_rng(seed).permutation(subj)
    groups = [sorted(int(s) for s in order[i::n]) for i in range(n)]
    folds = []
    for i, g in enumerate(groups):
        val = [t for t in trials if ds.trials[t].subject in g]
        train = [t for t in trials if ds.trials[t].subject not in g]
        fold = Fold(f"cv-{i + 1}of{n}", train, val, ",".join(ds.subjects[s] for s in g))
        fold.check_disjoint_subjects(ds)
        folds.append(fold)
    return folds


def trial_attribute(ds: Dataset, trial: Trial, attribute: str) -> str:
    """The value of a grouping attribute of a trial (``style`` is parsed from Bandai-Namco names)."""
    if attribute == "subject":
        return ds.subjects[trial.subject]
    if attribute in ("activity", "name", "source"):
        return str(getattr(trial, attribute))
    if attribute == "style":
        for text in (trial.name, re.split(r"[\\/]", trial.source)[-1] if trial.source else ""):
            stem = re.sub(r"\.\w+$", "", text)
            parts = stem.split("_")
            if len(parts) >= 3 and parts[-1].isdigit():
                return parts[-2]
        # Imported with ``--subject style``: the subject *is* the style.
        return ds.subjects[trial.subject]
    raise SparseposeError(f"unknown grouping attribute {attribute!r}; use one of {', '.join(GROUP_ATTRIBUTES)}")


def leave_one_group_out(ds: Dataset, attribute: str) -> list[Fold]:
    """One fold per value of a trial attribute (e.g. ``style``): its trials test, the rest train."""
    values = [trial_attribute(ds, t, attribute) for t in ds.trials]
    groups = sorted(set(values))
    if len(groups) < 2:
        raise SparseposeError(f"leave-one-{attribute}-out needs at least 2 values, the dataset has {groups}")
    folds = []
    for g in groups:
        test = [i for i, v in enumerate(values) if v == g]
        train = [i for i, v in enumerate(values) if v != g]
        folds.append(Fold(f"{attribute}-{g}", train, test, g, {"attribute": attribute}))
    return folds


# -- Table 3: activity test cases ----------------------------------------------------------------
#: (case, activity class, paper test trial, whether that trial is in the training database)
PAPER_CASES: tuple[tuple[str, str, int, bool], ...] = (
    ("A", "Gait", 1, True),
    ("B", "Gait", 2, False),
    ("C", "ADL", 12, True),
    ("D", "ADL", 11, False),
    ("E", "Sport", 4, True),
    ("F", "Sport", 5, False),
)
#: Table 3's training trials (the paper's trial numbers, Table 1): all but 2, 5 and 11.
PAPER_TRAINING_TRIALS: tuple[int, ...] = (1, 3, 4, 6, 7, 8, 9, 10, 12, 13, 14, 15, 16)

#: Activity-name keywords of real recordings mapped to the paper's trial numbers (Table 1), tried in
#: order; the first keyword contained in the lower-cased activity name wins.
KEYWORD_TRIALS: tuple[tuple[str, int], ...] = (
    ("glass", 2), ("cup", 2), ("tray", 11), ("magazine", 10), ("drink", 12), ("coat", 13),
    ("comb", 14), ("kneel", 15), ("shoelace", 15), ("stair", 16), ("lunge", 5), ("squat", 5),
    ("jack", 5), ("sit-up", 6), ("situp", 6), ("kick", 7), ("throw", 8), ("crawl", 9), ("jump", 4),
    ("hop", 4), ("walk-back", 3), ("walk_back", 3), ("backward", 3), ("side", 3), ("sprint", 1),
    ("jog", 1), ("run", 1), ("dash", 1), ("walk", 1),
)  # fmt: skip


def paper_trial_of(activity: str) -> int | None:
    """The paper's trial number (1-16) of an activity name, or None when it has no counterpart.

    The synthetic generator's ``ACTIVITIES`` table (``trainer/data/synth.py``) is authoritative for
    its own activity names; other names are matched by :data:`KEYWORD_TRIALS`.
    """
    table = _synth_table()
    if activity in table:
        return table[activity]
    low = activity.lower()
    for word, trial in KEYWORD_TRIALS:
        if word in low:
            return trial
    return None


def _synth_table() -> dict[str, int]:
    try:
        from ..data import synth
    except ImportError:
        return {}
    table = getattr(synth, "ACTIVITIES", None)
    if not table:
        return {}
    return {name: trial for name, trial in _iter_activity_table(table)}


def _iter_activity_table(table: dict | Iterable) -> list[tuple[str, int]]:
    """Accept the generator's table as {name: trial}, {name: obj with .paper_trial/.trial} or pairs."""
    out: list[tuple[str, int]] = []
    items = table.items() if isinstance(table, dict) else enumerate(table)
    for key, val in items:
        name = key if isinstance(key, str) else getattr(val, "name", None)
        trial = val if isinstance(val, int) else None
        for attr in ("paper_trial", "trial", "paper"):
            if trial is None and hasattr(val, attr):
                trial = getattr(val, attr)
        if trial is None and isinstance(val, dict):
            trial = val.get("paper_trial", val.get("trial"))
        if isinstance(name, str) and isinstance(trial, int):
            out.append((name, trial))
    return out


@dataclass
class ActivityCases:
    folds: list[Fold]
    missing: dict[str, str]  # case -> why it cannot be built


def activity_cases(ds: Dataset, test_subject: str) -> ActivityCases:
    """Table 3 for one test subject: test = that subject's trials of the case's paper trial;
    train = the *other* subjects' trials of the training trials (2, 5 and 11 never train)."""
    s = ds.subject_index(test_subject)
    paper = [paper_trial_of(t.activity) for t in ds.trials]
    train = [i for i, t in enumerate(ds.trials) if t.subject != s and paper[i] in PAPER_TRAINING_TRIALS]
    folds, missing = [], {}
    for case, cls, trial, included in PAPER_CASES:
        test = [i for i, t in enumerate(ds.trials) if t.subject == s and paper[i] == trial]
        if not test:
            have = sorted({p for p in paper if p is not None})
            missing[case] = (
                f"no trial of subject {test_subject!r} maps to paper trial {trial} ({cls}); "
                f"the dataset's activities map to paper trials {have or 'none'}"
            )
            continue
        if not train:
            missing[case] = "no training trials of other subjects map to the paper's training trials"
            continue
        fold = Fold(f"case-{case}", train, test, case,
                    {"class": cls, "paper_trial": trial, "in_training": included,
                     "activities": sorted({ds.trials[i].activity for i in test})})  # fmt: skip
        fold.check_disjoint_subjects(ds)
        folds.append(fold)
    return ActivityCases(folds, missing)
