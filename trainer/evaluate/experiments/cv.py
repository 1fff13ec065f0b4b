"""Table 2: subject-wise 5-fold CV on the training subjects picks k (NNS) and the layer sizes (MLP)."""

from __future__ import annotations

from pathlib import Path

from sparsepose.core.body import sensor_configuration
from sparsepose.core.dataset import Dataset

from .. import plots, report, splits
from ..metrics import concat_errors
from ..runner import report_block
from .lab import Lab, folds_for
from .settings import Outcome, Settings
from .tables import fold_info, headline, label, learner_table


def run(ds: Dataset, s: Settings, out: Path) -> Outcome:
    """Table 2: subject-wise 5-fold CV on the training subjects picks k (NNS) and the layer sizes (MLP)."""
    cfg = sensor_configuration(s.config)
    outer = folds_for(ds, s)[0]
    inner = splits.subject_kfold(ds, outer.train, k=5, seed=s.seed)
    lab = Lab(ds, s)
    grid: dict[str, list[dict]] = {"nns": [], "mlp": []}
    plan = [lab.test(f, "nns", cfg, learn=s.learn.with_(k=int(k))) for k in s.cv_k for f in inner] \
        if "nns" in s.learners else []  # fmt: skip
    if "mlp" in s.learners:
        plan += [lab.test(f, "mlp", cfg, learn=s.learn.with_(hidden=tuple(h))) for h in s.cv_hidden for f in inner]
    lab.run(plan)
    if "nns" in s.learners:
        for k in s.cv_k:
            learn = s.learn.with_(k=int(k))
            errs = [lab.errors(f, "nns", cfg, learn=learn) for f in inner]
            e = concat_errors(errs)
            grid["nns"].append(
                {
                    "k": int(k),
                    "joint_position_error_cm": e.position_summary()["mean"],
                    "joint_angle_error_deg": e.angle_summary()["mean"],
                }
            )
            s.say(f"cv nns k={k}: {grid['nns'][-1]['joint_position_error_cm']:.2f} cm")
    if "mlp" in s.learners:
        for hidden in s.cv_hidden:
            learn = s.learn.with_(hidden=tuple(hidden))
            e = concat_errors([lab.errors(f, "mlp", cfg, learn=learn) for f in inner])
            grid["mlp"].append(
                {
                    "hidden": list(hidden),
                    "joint_position_error_cm": e.position_summary()["mean"],
                    "joint_angle_error_deg": e.angle_summary()["mean"],
                }
            )
            s.say(f"cv mlp {hidden}: {grid['mlp'][-1]['joint_position_error_cm']:.2f} cm")
    chosen: dict[str, dict] = {}
    blocks: dict[str, dict] = {}
    learns = {}
    for kind in s.learners:
        best = min(grid[kind], key=lambda g: g["joint_position_error_cm"])
        learns[kind] = s.learn.with_(k=best["k"]) if kind == "nns" else s.learn.with_(hidden=tuple(best["hidden"]))
        chosen[kind] = {k: v for k, v in best.items() if k in ("k", "hidden")}
    lab.run([lab.test(outer, "baseline", cfg)] + [lab.test(outer, k, cfg, learn=learns[k]) for k in s.learners])
    base_err = lab.baseline(outer, cfg)
    for kind in s.learners:
        blocks[kind] = report_block(lab.errors(outer, kind, cfg, learn=learns[kind]), base_err)
    results = headline(
        blocks[s.learners[0]], learner=s.learners[0], config=cfg.name, fold=outer.name, selected=chosen[s.learners[0]]
    )
    results["grid"] = grid
    results["selected"] = chosen
    results["conditions"] = blocks
    results["inner_folds"] = fold_info(ds, inner)
    results["outer_fold"] = fold_info(ds, [outer])[0]
    made = []
    if grid["nns"]:
        made.append(
            plots.lines(
                out / "cv_nns_k.png",
                [g["k"] for g in grid["nns"]],
                {"NNS": [g["joint_position_error_cm"] for g in grid["nns"]]},
                "k",
                "CV mean joint position error (cm)",
                "Cross-validation of k",
            ).name
        )
    if grid["mlp"]:
        made.append(
            plots.grouped_bars(
                out / "cv_mlp_hidden.png",
                [str(tuple(g["hidden"])) for g in grid["mlp"]],
                {"MLP": [g["joint_position_error_cm"] for g in grid["mlp"]]},
                "CV mean joint position error (cm)",
                "Cross-validation of the layer sizes",
            ).name
        )
    rows = [["NNS", "k", g["k"], g["joint_position_error_cm"], g["joint_angle_error_deg"]] for g in grid["nns"]]
    rows += [
        ["MLP", "hidden", str(tuple(g["hidden"])), g["joint_position_error_cm"], g["joint_angle_error_deg"]]
        for g in grid["mlp"]
    ]
    t2 = [
        [label(k), "k" if k == "nns" else "network configuration", str(chosen[k].get("k", chosen[k].get("hidden")))]
        for k in s.learners
    ]
    sections = [
        (
            f"Cross-validation ({len(inner)} subject-wise folds of the training subjects of {outer.name})",
            report.table(["learner", "parameter", "value", "CV position error (cm)", "CV angle error (deg)"], rows),
        ),
        ("Table 2: selected settings", report.table(["learning algorithm", "parameter", "value"], t2)),
        (
            f"Held-out test ({outer.held_out}) with the selected settings",
            learner_table(blocks),
        ),
    ]
    return Outcome(results, sections, made)
