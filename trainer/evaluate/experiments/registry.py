"""The experiments: one record each (name, title, the options it takes, the function that runs it).

The command line (``sparsepose experiment NAME``, its choices, help and per-experiment options) and
:func:`.driver.run` are both built from :data:`EXPERIMENTS`, so an experiment is added by writing its
module in this package and one record here. The function is found from the record's name on first
use (``run`` in the module of that name): importing this module does not import torch or
matplotlib, which keeps ``sparsepose --help`` fast.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from sparsepose.core import cliargs
from sparsepose.core.errors import SparseposeError

if TYPE_CHECKING:
    from sparsepose.core.dataset import Dataset

    from .settings import Outcome, Settings


@dataclass(frozen=True)
class Option:
    """A command-line option some experiments take; ``--a-b`` sets the :class:`.settings.Settings` field ``a_b``."""

    flag: str
    help: str
    parse: Callable[[str], object] = str
    metavar: str | None = None

    @property
    def setting(self) -> str:
        return self.flag.lstrip("-").replace("-", "_")


#: The options that only some experiments take, by Settings field. Those every experiment takes
#: (data, output, learner and test-set settings) are the command's own (``evaluate/cli.py``).
OPTIONS: dict[str, Option] = {
    o.setting: o
    for o in (
        Option(
            "--split",
            "subject (leave-one-subject-out, default) or a trial attribute for "
            "leave-one-group-out: style, activity, name, source",
            metavar="ATTR",
        ),  # fmt: skip
        Option("--max-folds", "use only the first N folds", cliargs.positive_int(), "N"),
        Option(
            "--configs",
            "comma-separated configurations to compare (default A,B,C,D,E,F; quick A,D)",
            cliargs.name_list(),
            "A,B,...",
        ),  # fmt: skip
        Option("--trial", "the trial to plot (default: the longest trial of the first subject)", metavar="NAME"),
        Option(
            "--augment-heading-deg",
            "heading-noise σ in degrees of the MLP's training augmentation and of the test noise (default 5)",
            cliargs.non_negative(180.0),
            "X",
        ),  # fmt: skip
    )
}

#: Experiments that train and test on the folds of a split (leave one subject or group out).
_FOLDS = ("split", "max_folds")
#: Experiments that use only the first fold of the split.
_FIRST_FOLD = ("split",)


@dataclass(frozen=True)
class Experiment:
    """One experiment: ``sparsepose experiment NAME``, its report title and the options of :data:`OPTIONS` it takes."""

    name: str
    title: str
    options: tuple[str, ...]

    @property
    def function(self) -> Callable[[Dataset, Settings, Path], Outcome]:
        """``run(ds, settings, out_folder) -> Outcome`` of the module named like the experiment."""
        return importlib.import_module(f"{__package__}.{self.name}").run


EXPERIMENTS: dict[str, Experiment] = {
    e.name: e
    for e in (
        Experiment("configs", "Sensor configurations A–F (Fig. 4–5)", (*_FOLDS, "configs")),
        Experiment("activities", "Activity test cases of Table 3 (Fig. 7–8)", ("max_folds",)),
        Experiment("timeline", "Error over time for one trial (Fig. 6)", ("trial",)),
        Experiment("subjects", "Per-subject error distributions (Fig. 9)", _FOLDS),
        Experiment("noise", "Heading noise on the test inputs (Fig. 11–12)", _FOLDS),
        Experiment("cost", "Computational cost (Table 4)", _FIRST_FOLD),
        Experiment("poses", "True vs estimated poses (Fig. 2)", _FIRST_FOLD),
        Experiment("cv", "Cross-validation of k and the layer sizes (Table 2)", _FIRST_FOLD),
        Experiment(
            "beyond",
            "Beyond the paper: smoother, heading-noise augmentation, pelvis inclination",
            (*_FOLDS, "augment_heading_deg"),
        ),  # fmt: skip
    )
}


def experiment(name: str) -> Experiment:
    """The record of ``name``; an unknown name is an error that lists the experiments."""
    if name not in EXPERIMENTS:
        raise SparseposeError(f"unknown experiment {name!r}; experiments are: {', '.join(EXPERIMENTS)}")
    return EXPERIMENTS[name]
