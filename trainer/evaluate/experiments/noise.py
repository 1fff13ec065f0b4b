"""Fig. 11-12: heading noise on the test inputs only (training stays clean).

A sweep of Gaussian heading noise σ = 0..10° (quick: 0, 5, 10°) and the paper's measured noise model
(heading σ 4.51°, inclination σ 0.49°, ``sensors.PAPER_MEASURED_NOISE``).
"""

from __future__ import annotations

from dataclasses import asdict
from pathlib import Path

from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import Dataset

from ...data.sensors import PAPER_MEASURED_NOISE, NoiseModel
from .. import plots, report
from .lab import Lab, folds_for
from .settings import Outcome, Settings
from .tables import fold_info, headline, label

NOISE_SIGMAS = tuple(float(s) for s in range(0, 11))
QUICK_NOISE_SIGMAS = (0.0, 5.0, 10.0)


def run(ds: Dataset, s: Settings, out: Path) -> Outcome:
    """Fig. 11-12: heading noise on the test inputs only (training stays clean)."""
    cfg = sensor_configuration(s.config)
    folds = folds_for(ds, s)
    lab = Lab(ds, s)
    sigmas = QUICK_NOISE_SIGMAS if s.quick else NOISE_SIGMAS
    gauss: dict[str, list[dict]] = {k: [] for k in s.learners}
    conditions = [NoiseModel(heading_deg=sigma) if sigma > 0 else None for sigma in sigmas] + [PAPER_MEASURED_NOISE]
    lab.run([t for noise in conditions for k in s.learners for t in lab.plan(folds, k, cfg, noise=noise)])
    for sigma in sigmas:
        s.say(f"heading noise sigma {sigma}")
        noise = NoiseModel(heading_deg=sigma) if sigma > 0 else None
        for k in s.learners:
            gauss[k].append({"sigma_deg": sigma, **lab.pooled(folds, k, cfg, noise=noise)})
    measured = {k: lab.pooled(folds, k, cfg, noise=PAPER_MEASURED_NOISE) for k in s.learners}
    clean = {k: gauss[k][0] for k in s.learners}
    results = headline(clean[s.learners[0]], learner=s.learners[0], config=cfg.name, noise="none")
    results["gaussian_heading"] = gauss
    results["measured"] = {"noise_model": asdict(PAPER_MEASURED_NOISE), "blocks": measured}
    results["folds"] = fold_info(ds, folds)
    made = [
        plots.lines(
            out / "fig12_noise_sweep.png",
            list(sigmas),
            {label(k): [g["joint_position_error_cm"]["mean"] for g in gauss[k]] for k in s.learners},
            "heading noise σ (deg), test inputs only",
            "mean joint position error (cm)",
            "Heading noise sensitivity (Fig. 12)",
        ).name
    ]
    made.append(
        plots.grouped_bars(
            out / "fig11_measured_noise.png",
            ["A: clean", "B: measured noise"],
            {
                label(k): [clean[k]["joint_position_error_cm"]["mean"], measured[k]["joint_position_error_cm"]["mean"]]
                for k in s.learners
            },
            "mean joint position error (cm)",
            "Measured heading noise (σ 4.51°) and inclination noise (σ 0.49°) (Fig. 11)",
        ).name
    )
    rows = []
    for i, sigma in enumerate(sigmas):
        rows.append(
            [sigma]
            + [gauss[k][i]["joint_position_error_cm"]["mean"] for k in s.learners]
            + [gauss[k][i]["joint_position_error_cm"]["end_points"].get("RightToeEnd") for k in s.learners]
        )
    rows.append(
        ["measured"]
        + [measured[k]["joint_position_error_cm"]["mean"] for k in s.learners]
        + [measured[k]["joint_position_error_cm"]["end_points"].get("RightToeEnd") for k in s.learners]
    )
    sections = [
        (
            "Mean joint position error (cm) against heading noise",
            report.table(
                ["σ (deg)"] + [f"{label(k)}" for k in s.learners] + [f"{label(k)} right toe end" for k in s.learners],
                rows,
            ),
        )
    ]
    return Outcome(results, sections, made)
