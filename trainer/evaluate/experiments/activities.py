"""Fig. 7-8: the activity test cases of Table 3 (``splits.activity_cases``), averaged over test subjects."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError

from .. import plots, report, splits
from ..metrics import PoseErrors, concat_errors
from ..runner import report_block
from .lab import Lab
from .settings import Outcome, Settings
from .tables import headline, label


def run(ds: Dataset, s: Settings, out: Path) -> Outcome:
    """Fig. 7-8: the activity test cases of Table 3, averaged over test subjects."""
    cfg = sensor_configuration(s.config)
    subjects = sorted({t.subject for t in ds.trials})
    if s.max_folds:
        subjects = subjects[: s.max_folds]
    lab = Lab(ds, s)
    per_case: dict[str, dict[str, list[dict]]] = {}
    errs: dict[str, list[PoseErrors]] = {k: [] for k in s.learners}
    bases: list[PoseErrors] = []
    missing: dict[str, dict[str, str]] = {}
    info: dict[str, dict] = {}
    by_subject = {ds.subjects[subj]: splits.activity_cases(ds, ds.subjects[subj]) for subj in subjects}
    lab.run([t for cases in by_subject.values() for k in s.learners for t in lab.plan(cases.folds, k, cfg)])
    for name, cases in by_subject.items():
        missing[name] = cases.missing
        for fold in cases.folds:
            s.say(f"subject {name} case {fold.held_out}")
            info[fold.held_out] = fold.info
            b = lab.baseline(fold, cfg)
            bases.append(b)
            for k in s.learners:
                e = lab.errors(fold, k, cfg)
                errs[k].append(e)
                per_case.setdefault(fold.held_out, {}).setdefault(k, []).append(report_block(e, b))
    if not per_case:
        reasons = "; ".join(f"{c}: {r}" for m in missing.values() for c, r in m.items())
        raise SparseposeError(f"no Table 3 activity case can be built from this dataset ({reasons})")
    cases_sorted = sorted(per_case)
    summary: dict[str, dict] = {}
    for c in cases_sorted:
        summary[c] = {"info": info[c], "learners": {}}
        for k in s.learners:
            blocks = per_case[c][k]
            pos = np.array([b["joint_position_error_cm"]["mean"] for b in blocks])
            flex = np.array([b["joint_angle_error_deg"]["flexion_extension_mean"] for b in blocks])
            summary[c]["learners"][k] = {
                "subjects": len(blocks),
                "joint_position_error_cm": {"mean": float(pos.mean()), "std_between_subjects": float(pos.std())},
                "flexion_extension_error_deg": {"mean": float(flex.mean()), "std_between_subjects": float(flex.std())},
                "baseline_joint_position_error_cm": float(
                    np.mean([b["baseline"]["joint_position_error_cm"]["mean"] for b in blocks])
                ),
            }
    pooled = report_block(concat_errors(errs[s.learners[0]]), concat_errors(bases))
    results = headline(pooled, learner=s.learners[0], config=cfg.name, cases="all built cases pooled")
    results["cases"] = summary
    results["missing_cases"] = missing
    results["pooled"] = {k: report_block(concat_errors(errs[k]), concat_errors(bases)) for k in s.learners}
    made = []
    for key, fname, ylabel, fig in (
        ("joint_position_error_cm", "fig7_position_by_case.png", "joint position error (cm)", 7),
        ("flexion_extension_error_deg", "fig8_flexion_by_case.png", "flexion/extension error (deg)", 8),
    ):
        series = {label(k): [summary[c]["learners"][k][key]["mean"] for c in cases_sorted] for k in s.learners}
        errbar = {label(k): [summary[c]["learners"][k][key]["std_between_subjects"] for c in cases_sorted]
                  for k in s.learners}  # fmt: skip
        made.append(
            plots.grouped_bars(
                out / fname,
                cases_sorted,
                series,
                ylabel,
                f"Table 3 test cases (Fig. {fig}), mean ± std over subjects",
                errbar,
            ).name
        )
    rows = []
    for c in cases_sorted:
        inf = summary[c]["info"]
        for k in s.learners:
            L = summary[c]["learners"][k]
            rows.append(
                [
                    c,
                    inf["class"],
                    inf["paper_trial"],
                    "yes" if inf["in_training"] else "no",
                    label(k),
                    L["joint_position_error_cm"]["mean"],
                    L["joint_position_error_cm"]["std_between_subjects"],
                    L["flexion_extension_error_deg"]["mean"],
                    L["baseline_joint_position_error_cm"],
                ]
            )
    miss = sorted({f"{c}: {r}" for m in missing.values() for c, r in m.items()})
    sections = [
        (
            "Table 3 cases",
            report.table(
                [
                    "case",
                    "class",
                    "paper trial",
                    "trial in training",
                    "learner",
                    "position error (cm)",
                    "std (cm)",
                    "flex/ext error (deg)",
                    "mean-pose position error (cm)",
                ],
                rows,
            ),
        )
    ]
    sections.append(("Cases that cannot be built", "\n".join(f"- {m}" for m in miss) if miss else "none"))
    return Outcome(results, sections, made)
