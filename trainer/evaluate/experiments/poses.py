"""Fig. 2: true and estimated skeletons side by side for a few frames of a held-out subject."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import Dataset
from sparsepose.core.kinematics import joint_positions

from ...data.preprocess import relative_to_pelvis
from .. import report
from ..learners import train_baseline
from ..runner import report_block
from .lab import Lab, folds_for
from .settings import Outcome, Settings
from .tables import headline, label, learner_table


def run(ds: Dataset, s: Settings, out: Path) -> Outcome:
    """Fig. 2: true and estimated skeletons side by side for a few frames of a held-out subject.

    One PNG per frame, drawn with ``trainer/data/view.py``'s ``draw_poses`` (front and side views,
    shared axes): the measured pose, then each learner's estimate with that frame's mean joint
    position error, then the mean-pose baseline.
    """
    from ...data.view import draw_poses

    cfg = sensor_configuration(s.config)
    fold = folds_for(ds, s)[0]
    lab = Lab(ds, s)
    lab.run([t for k in s.learners for t in lab.plan([fold], k, cfg)])
    data = lab.test_data(fold)
    base = lab.baseline(fold, cfg)
    n_draw = 1 if s.quick else 3
    frames = np.linspace(0, data.frames - 1, n_draw + 2)[1:-1].round().astype(int)
    truth = relative_to_pelvis(data.world[frames])
    offs, ends = data.offsets[frames], data.ends[frames]
    blocks, per_frame = {}, {}
    rows = {"measured": joint_positions(truth, offs, ends)}
    for k in s.learners:
        m = lab.model(fold, k, cfg)
        est = m.model.predict(data.world[frames][:, list(cfg.indices)])
        rows[label(k)] = joint_positions(est, offs, ends)
        e = lab.errors(fold, k, cfg)
        per_frame[label(k)] = e.frame_position_error_cm()[frames]
        blocks[k] = report_block(e, base)
    bmodel = train_baseline(lab.train_ds(fold), cfg)
    rows["mean pose"] = joint_positions(bmodel.predict(data.world[frames][:, list(cfg.indices)]), offs, ends)
    per_frame["mean pose"] = base.frame_position_error_cm()[frames]
    trial_of = {}
    for ti, (a, b) in zip(data.trials, data.segments, strict=True):
        for f in frames:
            if a <= f < b:
                trial_of[int(f)] = (ds.trials[ti], (f - a) / data.frame_rate)
    made = []
    for n, f in enumerate(frames):
        trial, t = trial_of[int(f)]
        titles = [f"measured ({trial.activity}, {t:.1f} s)"] + [
            f"{name}: {per_frame[name][n]:.1f} cm" for name in list(rows)[1:]
        ]
        path = out / f"fig2_poses_{n + 1}.png"
        draw_poses([rows[name][n] for name in rows], titles, path, overwrite=True)
        made.append(path.name)
    results = headline(blocks[s.learners[0]], learner=s.learners[0], config=cfg.name, fold=fold.name)
    results["frames_drawn"] = [
        {"test_frame": int(f), "trial": trial_of[int(f)][0].name, "activity": trial_of[int(f)][0].activity,
         "time_s": float(trial_of[int(f)][1]),
         "position_error_cm": {name: float(per_frame[name][n]) for name in per_frame}}
        for n, f in enumerate(frames)
    ]  # fmt: skip
    results["conditions"] = blocks
    frows = [[d["trial"], d["activity"], round(d["time_s"], 2), *d["position_error_cm"].values()]
             for d in results["frames_drawn"]]  # fmt: skip
    sections = [
        (
            "Errors on the held-out data",
            learner_table(blocks),
        ),
        (
            f"Frames drawn (held out {fold.held_out})",
            report.table(["trial", "activity", "time (s)", *[f"{n} error (cm)" for n in per_frame]], frows),
        ),
    ]
    return Outcome(results, sections, made)
