"""Fig. 4-5: sensor configurations A-F, both learners, leave-one-subject-out.

Every configuration is trained and tested on the same folds; the figures show the pooled mean
joint position and angle errors per configuration and per joint (the joints of ``FIGURE_JOINTS``,
as Fig. 4-5 select them).
"""

from __future__ import annotations

from pathlib import Path

from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import Dataset

from .. import plots, report
from .lab import Lab, folds_for
from .settings import Outcome, Settings
from .tables import fold_info, headline, label

#: Joints shown in the per-joint bars (Fig. 4-5 select joints the same way).
FIGURE_JOINTS = ("jT9T8", "jC1Head", "jRightShoulder", "jRightElbow", "jRightWrist", "jLeftShoulder",
                 "jLeftElbow", "jLeftWrist", "jRightHip", "jRightKnee", "jRightAnkle", "jLeftHip",
                 "jLeftKnee", "jLeftAnkle")  # fmt: skip


def run(ds: Dataset, s: Settings, out: Path) -> Outcome:
    """Fig. 4-5: sensor configurations A-F, both learners, leave-one-subject-out."""
    configs = s.configurations()
    folds = folds_for(ds, s)
    lab = Lab(ds, s)
    cond: dict[str, dict[str, dict]] = {}
    lab.run([t for c in configs for k in s.learners for t in lab.plan(folds, k, sensor_configuration(c))])
    for c in configs:
        cfg = sensor_configuration(c)
        s.say(f"configuration {c}")
        cond[c] = {kind: lab.pooled(folds, kind, cfg) for kind in s.learners}
    ref = s.config if s.config in cond else configs[0]
    results = headline(cond[ref][s.learners[0]], learner=s.learners[0], config=ref)
    results["conditions"] = cond
    results["folds"] = fold_info(ds, folds)
    series = {label(k): [cond[c][k]["joint_position_error_cm"]["mean"] for c in configs] for k in s.learners}
    series["mean pose"] = [cond[c][s.learners[0]]["baseline"]["joint_position_error_cm"]["mean"] for c in configs]
    made = [
        plots.grouped_bars(
            out / "fig4_position_by_config.png",
            list(configs),
            series,
            "mean joint position error (cm)",
            "Joint position error by sensor configuration (Fig. 4)",
        ).name
    ]
    aseries = {label(k): [cond[c][k]["joint_angle_error_deg"]["mean"] for c in configs] for k in s.learners}
    aseries["mean pose"] = [cond[c][s.learners[0]]["baseline"]["joint_angle_error_deg"]["mean"] for c in configs]
    made.append(
        plots.grouped_bars(
            out / "fig5_angle_by_config.png",
            list(configs),
            aseries,
            "mean joint angle error (deg)",
            "Joint angle error by sensor configuration (Fig. 5)",
        ).name
    )
    for k in s.learners:
        per = {c: [cond[c][k]["joint_position_error_cm"]["per_joint"][j] for j in FIGURE_JOINTS] for c in configs}
        made.append(
            plots.grouped_bars(
                out / f"fig4_joints_{k}.png",
                list(FIGURE_JOINTS),
                per,
                "joint position error (cm)",
                f"Per-joint position error, {label(k)}",
            ).name
        )
        per_a = {c: [cond[c][k]["joint_angle_error_deg"]["per_joint"][j]["mean"] for j in FIGURE_JOINTS]
                 for c in configs}  # fmt: skip
        made.append(
            plots.grouped_bars(
                out / f"fig5_joints_{k}.png",
                list(FIGURE_JOINTS),
                per_a,
                "joint angle error (deg)",
                f"Per-joint angle error, {label(k)}",
            ).name
        )
    rows = []
    for c in configs:
        for k in s.learners:
            rows.append([c, label(k), *report.error_row(cond[c][k])])
        b = cond[c][s.learners[0]]["baseline"]
        rows.append(
            [
                c,
                "mean pose",
                b["joint_position_error_cm"]["mean"],
                b["joint_angle_error_deg"]["mean"],
                b["joint_angle_error_deg"]["flexion_extension_mean"],
                b.get("jitter", {}).get("estimate_m_s3"),
            ]
        )
    jrows = [[j] + [cond[c][k]["joint_position_error_cm"]["per_joint"][j] for c in configs for k in s.learners]
             for j in FIGURE_JOINTS]  # fmt: skip
    sections = [
        (
            "Mean errors (pooled over the leave-one-out folds)",
            report.table(["config", "learner", *report.ERROR_HEADERS], rows),
        ),
        (
            "Per-joint position error (cm)",
            report.table(["joint"] + [f"{c} {label(k)}" for c in configs for k in s.learners], jrows),
        ),
    ]
    return Outcome(results, sections, made)
