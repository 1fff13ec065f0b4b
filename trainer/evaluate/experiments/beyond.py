"""Beyond the paper, on the same folds: output smoother, heading-noise augmentation, pelvis inclination.

``SMOOTHER`` is the one-euro setting of the causal output smoother (``smoothing.py``, at most one
frame of latency); the heading-noise σ of the augmentation and of the test noise is
``Settings.augment_heading_deg`` (``--augment-heading-deg``, default 5°).
"""

from __future__ import annotations

from pathlib import Path

from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import Dataset

from ...data.sensors import NoiseModel
from .. import plots, report
from .lab import Lab, folds_for
from .settings import Outcome, Settings
from .tables import fold_info, headline

SMOOTHER = {"min_cutoff_hz": 1.0, "beta": 0.6}


def run(ds: Dataset, s: Settings, out: Path) -> Outcome:
    """Beyond the paper, on the same split: output smoother, heading-noise augmentation, pelvis inclination."""
    cfg = sensor_configuration(s.config)
    folds = folds_for(ds, s)
    lab = Lab(ds, s)
    sigma = s.augment_heading_deg
    noise = NoiseModel(heading_deg=sigma)
    aug = s.learn.with_(augment_heading_deg=sigma)
    incl = s.learn.with_(pelvis_inclination=True)
    cond: dict[str, dict] = {}
    variants: list[dict] = [{}, {"smooth": SMOOTHER}, {"learn": incl}, {"noise": noise}]
    plan = [t for k in s.learners for kw in variants for t in lab.plan(folds, k, cfg, **kw)]
    if "mlp" in s.learners:
        augmented: list[dict] = [{"learn": aug}, {"learn": aug, "noise": noise}]
        plan += [t for kw in augmented for t in lab.plan(folds, "mlp", cfg, **kw)]
    lab.run(plan)
    for k in s.learners:
        s.say(f"beyond: {k}")
        cond[f"{k} faithful"] = lab.pooled(folds, k, cfg)
        cond[f"{k} + smoother"] = lab.pooled(folds, k, cfg, smooth=SMOOTHER)
        cond[f"{k} + pelvis inclination"] = lab.pooled(folds, k, cfg, learn=incl)
        cond[f"{k} faithful, test noise {sigma:g}°"] = lab.pooled(folds, k, cfg, noise=noise)
    if "mlp" in s.learners:
        cond["mlp + heading augmentation"] = lab.pooled(folds, "mlp", cfg, learn=aug)
        cond[f"mlp + heading augmentation, test noise {sigma:g}°"] = lab.pooled(
            folds, "mlp", cfg, learn=aug, noise=noise
        )
    first = s.learners[0]
    results = headline(cond[f"{first} faithful"], learner=first, config=cfg.name, variant="faithful")
    results["conditions"] = cond
    results["smoother"] = {
        "filter": "one-euro exponential slerp, alpha in [0.5, 1]",
        **SMOOTHER,
        "max_latency_frames": 1,
    }
    results["augmentation_heading_deg"] = sigma
    results["folds"] = fold_info(ds, folds)
    deltas = {}
    for name, block in cond.items():
        kind = name.split(" ")[0]
        ref = cond[f"{kind} faithful, test noise {sigma:g}°"] if "test noise" in name else cond[f"{kind} faithful"]
        deltas[name] = {
            "position_cm": block["joint_position_error_cm"]["mean"] - ref["joint_position_error_cm"]["mean"],
            "angle_deg": block["joint_angle_error_deg"]["mean"] - ref["joint_angle_error_deg"]["mean"],
            "jitter_ratio": (
                block["jitter"]["estimate_m_s3"] / ref["jitter"]["estimate_m_s3"]
                if ref["jitter"]["estimate_m_s3"]
                else None
            ),
        }
    results["deltas_vs_faithful"] = deltas
    names = list(cond)
    made = [
        plots.grouped_bars(
            out / "beyond_position.png",
            names,
            {"position error (cm)": [cond[n]["joint_position_error_cm"]["mean"] for n in names]},
            "mean joint position error (cm)",
            "Beyond the paper: options vs faithful",
        ).name,
        plots.grouped_bars(
            out / "beyond_jitter.png",
            names,
            {
                "estimate": [cond[n]["jitter"]["estimate_m_s3"] for n in names],
                "truth": [cond[n]["jitter"]["truth_m_s3"] for n in names],
            },
            "mean jerk (m/s³)",
            "Jitter",
        ).name,
    ]
    rows = [[n, *report.error_row(cond[n]), deltas[n]["position_cm"], deltas[n]["jitter_ratio"]] for n in names]
    sections = [
        (
            "Options against the faithful baseline (same folds, same test frames)",
            report.table(
                ["variant", *report.ERROR_HEADERS, "Δ position vs faithful (cm)", "jitter ratio vs faithful"], rows
            ),
        ),
        (
            "Reading",
            "Deltas compare each option with the faithful learner under the same test condition "
            "(clean, or the same heading noise). Truth jitter is the recording's own jerk.",
        ),
    ]
    return Outcome(results, sections, made)
