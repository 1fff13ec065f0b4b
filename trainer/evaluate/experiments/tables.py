"""Result blocks and report tables the experiments share (headline keys, fold descriptions, error tables)."""

from __future__ import annotations

from sparsepose.core.dataset import Dataset

from .. import report, splits


def headline(block: dict, **what: object) -> dict:
    """The top-level keys every results.json carries, copied from one condition's block."""
    out = {k: block[k] for k in ("frames", "joint_position_error_cm", "joint_angle_error_deg", "jitter",
                                 "error_distribution", "baseline") if k in block}  # fmt: skip
    out["headline"] = dict(what)
    return out


def fold_info(ds: Dataset, folds: list[splits.Fold]) -> list[dict]:
    """One description per fold (name, what it holds out, its trials and subjects) for results.json."""
    return [{"name": f.name, "held_out": f.held_out, "train_trials": len(f.train), "test_trials": len(f.test),
             "train_subjects": sorted(ds.subjects[i] for i in f.subjects(ds, "train")),
             "test_subjects": sorted(ds.subjects[i] for i in f.subjects(ds, "test")), **f.info}
            for f in folds]  # fmt: skip


def condition_rows(conditions: dict[str, dict]) -> list[list[object]]:
    """One report row per condition: its name, then :func:`report.error_row`."""
    rows: list[list[object]] = []
    for name, block in conditions.items():
        rows.append([name, *report.error_row(block)])
    return rows


def with_baseline(conditions: dict[str, dict]) -> dict[str, dict]:
    """Conditions plus one mean-pose row (from the first condition's baseline)."""
    first = next(iter(conditions.values()))
    if "baseline" not in first:
        return conditions
    b = first["baseline"]
    base = {k: b[k] for k in ("joint_position_error_cm", "joint_angle_error_deg", "jitter") if k in b}
    return {**conditions, "mean-pose baseline": base}


def learner_table(blocks: dict[str, dict]) -> str:
    """The standard error table: one row per learner, then the mean-pose baseline."""
    rows = condition_rows(with_baseline({label(k): b for k, b in blocks.items()}))
    return report.table(["learner", *report.ERROR_HEADERS], rows)


def label(kind: str) -> str:
    """The learner names of the paper's figures."""
    return {"mlp": "MLP (ANN)", "nns": "NNS"}.get(kind, kind)
