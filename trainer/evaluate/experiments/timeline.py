"""Fig. 6: per-frame mean joint position error over one trial, its subject held out of training."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError

from .. import plots, splits
from ..runner import report_block
from .lab import Lab
from .settings import Outcome, Settings
from .tables import headline, label, learner_table


def run(ds: Dataset, s: Settings, out: Path) -> Outcome:
    """Fig. 6: per-frame mean joint position error over one trial of one subject."""
    cfg = sensor_configuration(s.config)
    if s.trial is not None:
        match = [i for i, t in enumerate(ds.trials) if t.name == s.trial]
        if not match:
            names = ", ".join(sorted({t.name for t in ds.trials})[:40])
            raise SparseposeError(f"no trial named {s.trial!r}; trials include: {names}")
        ti = match[0]
    else:
        first = ds.trials[0].subject
        ti = max((i for i, t in enumerate(ds.trials) if t.subject == first), key=lambda i: ds.trials[i].frames)
    trial = ds.trials[ti]
    train = [i for i, t in enumerate(ds.trials) if t.subject != trial.subject]
    if not train:
        raise SparseposeError("the timeline needs at least two subjects (the trial's subject never trains)")
    fold = splits.Fold(f"trial-{trial.name}", train, [ti], trial.name)
    fold.check_disjoint_subjects(ds)
    lab = Lab(ds, s)
    data = lab.test_data(fold)
    t = np.arange(data.frames) / data.frame_rate
    series, blocks = {}, {}
    lab.run([t for k in s.learners for t in lab.plan([fold], k, cfg)])
    base = lab.baseline(fold, cfg)
    for k in s.learners:
        e = lab.errors(fold, k, cfg)
        series[f"{label(k)}: {e.frame_position_error_cm().mean():.2f} ± {e.frame_position_error_cm().std():.2f} cm"] = (
            e.frame_position_error_cm()
        )
        blocks[k] = report_block(e, base)
    series["mean pose"] = base.frame_position_error_cm()
    made = [
        plots.lines(
            out / "fig6_timeline.png",
            t,
            series,
            "time (s)",
            "mean joint position error (cm)",
            f"Joint position error over trial {trial.name!r} ({trial.activity}), subject "
            f"{ds.subjects[trial.subject]} (Fig. 6)",
        ).name
    ]
    results = headline(blocks[s.learners[0]], learner=s.learners[0], config=cfg.name, trial=trial.name)
    results["trial"] = {
        "name": trial.name,
        "activity": trial.activity,
        "subject": ds.subjects[trial.subject],
        "frames": data.frames,
        "seconds": data.frames / data.frame_rate,
    }
    results["conditions"] = blocks
    results["per_frame_position_error_cm"] = {k: lab.errors(fold, k, cfg).frame_position_error_cm().round(3).tolist()
                                              for k in s.learners}  # fmt: skip
    sections = [
        (
            "Errors over the trial",
            learner_table(blocks),
        )
    ]
    return Outcome(results, sections, made)
