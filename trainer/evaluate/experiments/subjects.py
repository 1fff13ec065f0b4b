"""Fig. 9: per-subject distributions of the per-frame mean joint position error (3 cm bins)."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import Dataset

from .. import plots, report
from ..metrics import PoseErrors, concat_errors
from ..runner import report_block
from .lab import Lab, folds_for
from .settings import Outcome, Settings
from .tables import condition_rows, fold_info, headline, label, with_baseline


def run(ds: Dataset, s: Settings, out: Path) -> Outcome:
    """Fig. 9: per-subject distributions of the joint position error (3 cm bins)."""
    cfg = sensor_configuration(s.config)
    folds = folds_for(ds, s)
    lab = Lab(ds, s)
    per: dict[str, dict[str, dict]] = {k: {} for k in s.learners}
    all_err: dict[str, list[PoseErrors]] = {k: [] for k in s.learners}
    bases = []
    lab.run([t for k in s.learners for t in lab.plan(folds, k, cfg)])
    for f in folds:
        s.say(f"fold {f.name}")
        b = lab.baseline(f, cfg)
        bases.append(b)
        for k in s.learners:
            e = lab.errors(f, k, cfg)
            all_err[k].append(e)
            per[k][f.held_out] = report_block(e, b)
    pooled = report_block(concat_errors(all_err[s.learners[0]]), concat_errors(bases))
    results = headline(pooled, learner=s.learners[0], config=cfg.name)
    results["pooled"] = {k: report_block(concat_errors(all_err[k]), concat_errors(bases)) for k in s.learners}
    results["per_subject"] = per
    results["folds"] = fold_info(ds, folds)
    panels = {label(k): {g: per[k][g]["error_distribution"] for g in per[k]} for k in s.learners}
    made = [
        plots.histograms(
            out / "fig9_subject_distributions.png",
            panels,
            "Distribution of the per-frame mean joint position error per test subject (Fig. 9)",
        ).name
    ]
    rows = []
    for g in per[s.learners[0]]:
        for k in s.learners:
            block = per[k][g]
            hist = block["error_distribution"]
            mode = hist["edges_cm"][int(np.argmax(hist["counts"]))]
            rows.append(
                [
                    g,
                    label(k),
                    *report.error_row(block),
                    f"{mode:g}-{mode + hist['bin_cm']:g}",
                    block["baseline"]["joint_position_error_cm"]["mean"],
                ]
            )
    pooled_rows = condition_rows(with_baseline({label(k): results["pooled"][k] for k in s.learners}))
    sections = [
        (
            f"Pooled over the {len(folds)} folds (all test frames)",
            report.table(["learner", *report.ERROR_HEADERS], pooled_rows),
        ),
        (
            "Per held-out group",
            report.table(
                ["held out", "learner", *report.ERROR_HEADERS, "mode bin (cm)", "mean-pose position (cm)"], rows
            ),
        ),
    ]
    return Outcome(results, sections, made)
