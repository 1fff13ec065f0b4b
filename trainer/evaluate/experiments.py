"""The experiments of the paper's section 3 and the "beyond the paper" options, one function each.

Every experiment takes a dataset and :class:`Settings`, trains what it needs per fold, and returns an
:class:`Outcome`: the ``results.json`` content (always with the headline keys
``joint_position_error_cm``, ``joint_angle_error_deg``, ``jitter``, ``frames`` and ``baseline``),
markdown sections for ``report.md`` and the plots it drew. :func:`run` writes them into the output
folder. docs/evaluation.md describes each experiment and the schema.
"""

from __future__ import annotations

import io
import tempfile
import time
from collections.abc import Callable
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from sparsepose.core.body import CONFIGURATION_SITES, SensorConfiguration, sensor_configuration
from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError
from sparsepose.core.kinematics import joint_positions

from ..data.preprocess import relative_to_pelvis
from ..data.sensors import PAPER_MEASURED_NOISE, NoiseModel
from . import plots, report, splits
from .cache import ModelCache
from .learners import LearnSettings, Trained, train_baseline, train_kind, training_data
from .metrics import PoseErrors, concat_errors
from .runner import TestData, evaluate, gather, report_block

#: Joints shown in the per-joint bars (Fig. 4-5 select joints the same way).
FIGURE_JOINTS = ("jT9T8", "jC1Head", "jRightShoulder", "jRightElbow", "jRightWrist", "jLeftShoulder",
                 "jLeftElbow", "jLeftWrist", "jRightHip", "jRightKnee", "jRightAnkle", "jLeftHip",
                 "jLeftKnee", "jLeftAnkle")  # fmt: skip
NOISE_SIGMAS = tuple(float(s) for s in range(0, 11))
QUICK_NOISE_SIGMAS = (0.0, 5.0, 10.0)
SMOOTHER = {"min_cutoff_hz": 1.0, "beta": 0.6}


@dataclass
class Settings:
    quick: bool = False
    config: str = "D"
    configs: tuple[str, ...] | None = None  # configs experiment: which of A-F (default all; quick A, D)
    learners: tuple[str, ...] = ("mlp", "nns")
    split: str = "subject"  # or a trial attribute for leave-one-group-out (e.g. "style")
    max_folds: int | None = None
    max_test_frames: int | None = 6000
    learn: LearnSettings = field(default_factory=LearnSettings)
    seed: int = 0
    trial: str | None = None  # timeline: the trial to plot
    augment_heading_deg: float = 5.0  # beyond
    cv_k: tuple[int, ...] = (50, 200, 500)
    cv_hidden: tuple[tuple[int, ...], ...] = ((100, 50), (250, 100))
    cache_dir: str | None = None  # trained models shared between experiments (cache.ModelCache)
    progress: Callable[[str], None] | None = None

    @classmethod
    def make(cls, quick: bool = False, **overrides: object) -> Settings:
        """Defaults, or the ``--quick`` ones (CI: 2 folds, few epochs, small nets and k)."""
        s = cls(quick=quick)
        if quick:
            s.max_folds = 2
            s.max_test_frames = 300
            s.learn = LearnSettings(epochs=30, qat_epochs=2, hidden=(48, 24), k=20, max_train_frames=1200)
            s.cv_k = (5, 20)
            s.cv_hidden = ((24, 12), (48, 24))
        learn_keys = set(LearnSettings.__dataclass_fields__)
        learn_changes = {k: v for k, v in overrides.items() if k in learn_keys and v is not None}
        if learn_changes:
            s.learn = s.learn.with_(**learn_changes)
        for k, v in overrides.items():
            if k not in learn_keys and v is not None:
                if not hasattr(s, k):
                    raise SparseposeError(f"unknown experiment setting {k!r}")
                setattr(s, k, v)
        return s

    def to_json(self) -> dict:
        d = {k: v for k, v in asdict(self).items() if k != "progress"}
        return d

    def say(self, msg: str) -> None:
        if self.progress is not None:
            self.progress(msg)


@dataclass
class Outcome:
    results: dict
    sections: list[tuple[str, str]]
    plots: list[str]


# -- shared machinery --------------------------------------------------------------------------------
def folds_for(ds: Dataset, s: Settings) -> list[splits.Fold]:
    if s.split == "subject":
        folds = splits.leave_one_subject_out(ds)
    else:
        folds = splits.leave_one_group_out(ds, s.split)
    return folds[: s.max_folds] if s.max_folds else folds


class Lab:
    """Trains and evaluates per fold, caching models and baselines within one experiment.

    With ``Settings.cache_dir`` trained models are also kept on disk for later experiments
    (:class:`cache.ModelCache`); ``use_disk_cache=False`` trains afresh (timings).
    """

    #: Models trained and loaded from the disk cache by every Lab of this process (for the report).
    counts: dict[str, int] = {"trained": 0, "loaded_from_cache": 0}

    def __init__(self, ds: Dataset, s: Settings, use_disk_cache: bool = True) -> None:
        self.ds, self.s = ds, s
        self._models: dict[tuple, Trained] = {}
        self._train: dict[tuple, Dataset] = {}
        self._test: dict[tuple, TestData] = {}
        self._disk = ModelCache(s.cache_dir) if s.cache_dir and use_disk_cache else None

    def train_ds(self, fold: splits.Fold) -> Dataset:
        key = tuple(fold.train)
        if key not in self._train:
            self._train = {key: training_data(self.ds, fold.train)}  # keep one at a time (memory)
        return self._train[key]

    def test_data(self, fold: splits.Fold) -> TestData:
        key = tuple(fold.test)
        if key not in self._test:
            self._test[key] = gather(self.ds, fold.test, self.s.max_test_frames)
        return self._test[key]

    def model(
        self, fold: splits.Fold, kind: str, config: SensorConfiguration, learn: LearnSettings | None = None
    ) -> Trained:
        learn = learn or self.s.learn
        key = (tuple(fold.train), kind, config.name, learn)  # folds with the same training data share it
        if key not in self._models:
            train_ds = self.train_ds(fold)
            disk_key = self._disk.key(train_ds, kind, config, learn) if self._disk else None
            stored = self._disk.load(disk_key) if self._disk and disk_key else None
            if stored is not None:
                self.s.say(f"  {kind} ({config.name}) for {fold.name} from the model cache")
                Lab.counts["loaded_from_cache"] += 1
                self._models[key] = Trained(stored, float(stored.meta.get("training_seconds", float("nan"))))
            else:
                self.s.say(f"  training {kind} ({config.name}) for {fold.name}")
                Lab.counts["trained"] += 1
                self._models[key] = train_kind(train_ds, kind, config, learn)
                if self._disk and disk_key:
                    self._disk.store(disk_key, self._models[key].model)
        return self._models[key]

    def baseline(self, fold: splits.Fold, config: SensorConfiguration) -> PoseErrors:
        key = ("baseline", fold.name, tuple(fold.train), tuple(fold.test), config.name)
        if key not in self._models:
            base = train_baseline(self.train_ds(fold), config)
            self._models[key] = evaluate(base, self.test_data(fold))[0]  # type: ignore[assignment]
        return self._models[key]  # type: ignore[return-value]

    def errors(
        self,
        fold: splits.Fold,
        kind: str,
        config: SensorConfiguration,
        learn: LearnSettings | None = None,
        noise: NoiseModel | None = None,
        smooth: dict | None = None,
    ) -> PoseErrors:
        m = self.model(fold, kind, config, learn)
        return evaluate(m.model, self.test_data(fold), noise=noise, seed=self.s.seed, smooth=smooth)[0]

    def pooled(self, folds: list[splits.Fold], kind: str, config: SensorConfiguration, **kw: object) -> dict:
        """Pooled frames of all folds: the results block with its baseline."""
        err = concat_errors([self.errors(f, kind, config, **kw) for f in folds])  # type: ignore[arg-type]
        base = concat_errors([self.baseline(f, config) for f in folds])
        return report_block(err, base)


def _headline(block: dict, **what: object) -> dict:
    """The top-level keys every results.json carries, copied from one condition's block."""
    out = {k: block[k] for k in ("frames", "joint_position_error_cm", "joint_angle_error_deg", "jitter",
                                 "error_distribution", "baseline") if k in block}  # fmt: skip
    out["headline"] = dict(what)
    return out


def _fold_info(ds: Dataset, folds: list[splits.Fold]) -> list[dict]:
    return [{"name": f.name, "held_out": f.held_out, "train_trials": len(f.train), "test_trials": len(f.test),
             "train_subjects": sorted(ds.subjects[i] for i in f.subjects(ds, "train")),
             "test_subjects": sorted(ds.subjects[i] for i in f.subjects(ds, "test")), **f.info}
            for f in folds]  # fmt: skip


def _rows(conditions: dict[str, dict]) -> list[list[object]]:
    rows: list[list[object]] = []
    for name, block in conditions.items():
        rows.append([name, *report.error_row(block)])
    return rows


def _with_baseline(conditions: dict[str, dict]) -> dict[str, dict]:
    """Conditions plus one mean-pose row (from the first condition's baseline)."""
    first = next(iter(conditions.values()))
    if "baseline" not in first:
        return conditions
    b = first["baseline"]
    base = {k: b[k] for k in ("joint_position_error_cm", "joint_angle_error_deg", "jitter") if k in b}
    return {**conditions, "mean-pose baseline": base}


def _learner_table(blocks: dict[str, dict]) -> str:
    """The standard error table: one row per learner, then the mean-pose baseline."""
    rows = _rows(_with_baseline({_label(k): b for k, b in blocks.items()}))
    return report.table(["learner", *report.ERROR_HEADERS], rows)


def _label(kind: str) -> str:
    return {"mlp": "MLP (ANN)", "nns": "NNS"}.get(kind, kind)


# -- experiments -------------------------------------------------------------------------------------
def exp_configs(ds: Dataset, s: Settings, out: Path) -> Outcome:
    """Fig. 4-5: sensor configurations A-F, both learners, leave-one-subject-out."""
    configs = s.configs or (("A", "D") if s.quick else tuple(CONFIGURATION_SITES))
    folds = folds_for(ds, s)
    lab = Lab(ds, s)
    cond: dict[str, dict[str, dict]] = {}
    for c in configs:
        cfg = sensor_configuration(c)
        s.say(f"configuration {c}")
        cond[c] = {kind: lab.pooled(folds, kind, cfg) for kind in s.learners}
    ref = s.config if s.config in cond else configs[0]
    results = _headline(cond[ref][s.learners[0]], learner=s.learners[0], config=ref)
    results["conditions"] = cond
    results["folds"] = _fold_info(ds, folds)
    series = {_label(k): [cond[c][k]["joint_position_error_cm"]["mean"] for c in configs] for k in s.learners}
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
    aseries = {_label(k): [cond[c][k]["joint_angle_error_deg"]["mean"] for c in configs] for k in s.learners}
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
                f"Per-joint position error, {_label(k)}",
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
                f"Per-joint angle error, {_label(k)}",
            ).name
        )
    rows = []
    for c in configs:
        for k in s.learners:
            rows.append([c, _label(k), *report.error_row(cond[c][k])])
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
            report.table(["joint"] + [f"{c} {_label(k)}" for c in configs for k in s.learners], jrows),
        ),
    ]
    return Outcome(results, sections, made)


def exp_activities(ds: Dataset, s: Settings, out: Path) -> Outcome:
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
    for subj in subjects:
        name = ds.subjects[subj]
        cases = splits.activity_cases(ds, name)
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
    results = _headline(pooled, learner=s.learners[0], config=cfg.name, cases="all built cases pooled")
    results["cases"] = summary
    results["missing_cases"] = missing
    results["pooled"] = {k: report_block(concat_errors(errs[k]), concat_errors(bases)) for k in s.learners}
    made = []
    for key, fname, ylabel, fig in (
        ("joint_position_error_cm", "fig7_position_by_case.png", "joint position error (cm)", 7),
        ("flexion_extension_error_deg", "fig8_flexion_by_case.png", "flexion/extension error (deg)", 8),
    ):
        series = {_label(k): [summary[c]["learners"][k][key]["mean"] for c in cases_sorted] for k in s.learners}
        errbar = {_label(k): [summary[c]["learners"][k][key]["std_between_subjects"] for c in cases_sorted]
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
                    _label(k),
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


def exp_timeline(ds: Dataset, s: Settings, out: Path) -> Outcome:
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
    base = lab.baseline(fold, cfg)
    for k in s.learners:
        e = lab.errors(fold, k, cfg)
        series[
            f"{_label(k)}: {e.frame_position_error_cm().mean():.2f} ± {e.frame_position_error_cm().std():.2f} cm"
        ] = e.frame_position_error_cm()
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
    results = _headline(blocks[s.learners[0]], learner=s.learners[0], config=cfg.name, trial=trial.name)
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
            _learner_table(blocks),
        )
    ]
    return Outcome(results, sections, made)


def exp_subjects(ds: Dataset, s: Settings, out: Path) -> Outcome:
    """Fig. 9: per-subject distributions of the joint position error (3 cm bins)."""
    cfg = sensor_configuration(s.config)
    folds = folds_for(ds, s)
    lab = Lab(ds, s)
    per: dict[str, dict[str, dict]] = {k: {} for k in s.learners}
    all_err: dict[str, list[PoseErrors]] = {k: [] for k in s.learners}
    bases = []
    for f in folds:
        s.say(f"fold {f.name}")
        b = lab.baseline(f, cfg)
        bases.append(b)
        for k in s.learners:
            e = lab.errors(f, k, cfg)
            all_err[k].append(e)
            per[k][f.held_out] = report_block(e, b)
    pooled = report_block(concat_errors(all_err[s.learners[0]]), concat_errors(bases))
    results = _headline(pooled, learner=s.learners[0], config=cfg.name)
    results["pooled"] = {k: report_block(concat_errors(all_err[k]), concat_errors(bases)) for k in s.learners}
    results["per_subject"] = per
    results["folds"] = _fold_info(ds, folds)
    panels = {_label(k): {g: per[k][g]["error_distribution"] for g in per[k]} for k in s.learners}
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
            b = per[k][g]
            hist = b["error_distribution"]
            mode = hist["edges_cm"][int(np.argmax(hist["counts"]))]
            rows.append(
                [
                    g,
                    _label(k),
                    *report.error_row(b),
                    f"{mode:g}-{mode + hist['bin_cm']:g}",
                    b["baseline"]["joint_position_error_cm"]["mean"],
                ]
            )
    pooled_rows = _rows(_with_baseline({_label(k): results["pooled"][k] for k in s.learners}))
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
        )
    ]
    return Outcome(results, sections, made)


def exp_noise(ds: Dataset, s: Settings, out: Path) -> Outcome:
    """Fig. 11-12: heading noise on the test inputs only (training stays clean)."""
    cfg = sensor_configuration(s.config)
    folds = folds_for(ds, s)
    lab = Lab(ds, s)
    sigmas = QUICK_NOISE_SIGMAS if s.quick else NOISE_SIGMAS
    gauss: dict[str, list[dict]] = {k: [] for k in s.learners}
    for sigma in sigmas:
        s.say(f"heading noise sigma {sigma}")
        noise = NoiseModel(heading_deg=sigma) if sigma > 0 else None
        for k in s.learners:
            gauss[k].append({"sigma_deg": sigma, **lab.pooled(folds, k, cfg, noise=noise)})
    measured = {k: lab.pooled(folds, k, cfg, noise=PAPER_MEASURED_NOISE) for k in s.learners}
    clean = {k: gauss[k][0] for k in s.learners}
    results = _headline(clean[s.learners[0]], learner=s.learners[0], config=cfg.name, noise="none")
    results["gaussian_heading"] = gauss
    results["measured"] = {"noise_model": asdict(PAPER_MEASURED_NOISE), "blocks": measured}
    results["folds"] = _fold_info(ds, folds)
    made = [
        plots.lines(
            out / "fig12_noise_sweep.png",
            list(sigmas),
            {_label(k): [g["joint_position_error_cm"]["mean"] for g in gauss[k]] for k in s.learners},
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
                _label(k): [clean[k]["joint_position_error_cm"]["mean"], measured[k]["joint_position_error_cm"]["mean"]]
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
                ["σ (deg)"] + [f"{_label(k)}" for k in s.learners] + [f"{_label(k)} right toe end" for k in s.learners],
                rows,
            ),
        )
    ]
    return Outcome(results, sections, made)


def storage_bytes(model: object) -> dict:
    """Bytes of the parameters a device needs: float32, and in the integer scheme."""
    f32, quant = 0, 0
    halves = getattr(model, "halves", {})
    for hm in halves.values():
        refs = hm.input_ref.size + hm.output_ref.size
        f32 += 4 * refs
        quant += 2 * refs
        for layer, q in zip(hm.layers, hm.quantized_layers(), strict=True):
            f32 += 4 * (layer.weight.size + layer.bias.size)
            quant += q.weight.size * 1 + q.bias.size * 4 + q.multiplier.size * 4 + q.shift.size * 1
        if hm.prototype_inputs is not None and hm.prototype_outputs is not None:
            f32 += 4 * (hm.prototype_inputs.size + hm.prototype_outputs.size)
            quant += 2 * (hm.prototype_inputs.size + hm.prototype_outputs.size)
    return {"float32": int(f32), "quantised": int(quant)}


def _model_file_bytes(model: object) -> int:
    from sparsepose.core.modelfile import save_model

    with tempfile.TemporaryDirectory() as tmp:
        p = save_model(model, Path(tmp) / "m.spz")  # type: ignore[arg-type]
        return int(p.stat().st_size)


def _time_per_sample(fn: Callable[[np.ndarray], np.ndarray], inputs: np.ndarray, single: int) -> dict:
    """Wall-clock and process-CPU time per sample, one sample at a time and as one batch."""
    n1 = min(single, len(inputs))
    t0, c0 = time.perf_counter(), time.process_time()
    for i in range(n1):
        fn(inputs[i : i + 1])
    one, one_cpu = ((time.perf_counter() - t0) / max(n1, 1), (time.process_time() - c0) / max(n1, 1))
    t0, c0 = time.perf_counter(), time.process_time()
    fn(inputs)
    n = max(len(inputs), 1)
    batch, batch_cpu = (time.perf_counter() - t0) / n, (time.process_time() - c0) / n
    return {"single_ms": one * 1e3, "batched_ms": batch * 1e3, "single_cpu_ms": one_cpu * 1e3,
            "batched_cpu_ms": batch_cpu * 1e3, "single_samples": n1, "batch_samples": int(len(inputs))}  # fmt: skip


def exp_cost(ds: Dataset, s: Settings, out: Path) -> Outcome:
    """Table 4: training time, run time per sample (one at a time and batched), storage.

    Models are always trained here (never loaded from ``--cache``), so the training times are measured.
    """
    cfg = sensor_configuration(s.config)
    fold = folds_for(ds, s)[0]
    lab = Lab(ds, s, use_disk_cache=False)
    data = lab.test_data(fold)
    inputs = data.world[:, list(cfg.indices)]
    base = lab.baseline(fold, cfg)
    costs, blocks = {}, {}
    for k in s.learners:
        m = lab.model(fold, k, cfg)
        costs[k] = {
            "training_seconds": m.seconds,
            "training_cpu_seconds": m.cpu_seconds,
            "training_frames": int(m.model.meta.get("training_frames", 0)),
            "run_time": _time_per_sample(m.model.predict, inputs, 50 if s.quick else 300),
            "storage_bytes": storage_bytes(m.model),
            "model_file_bytes": _model_file_bytes(m.model),
        }
        blocks[k] = report_block(lab.errors(fold, k, cfg), base)
    results = _headline(blocks[s.learners[0]], learner=s.learners[0], config=cfg.name, fold=fold.name)
    results["cost"] = costs
    results["conditions"] = blocks
    results["folds"] = _fold_info(ds, [fold])
    rows = [
        [
            _label(k),
            c["training_seconds"],
            c["training_cpu_seconds"],
            c["training_frames"],
            c["run_time"]["single_ms"],
            c["run_time"]["single_cpu_ms"],
            c["run_time"]["batched_ms"],
            c["run_time"]["batched_cpu_ms"],
            c["storage_bytes"]["float32"],
            c["storage_bytes"]["quantised"],
            c["model_file_bytes"],
        ]
        for k, c in costs.items()
    ]
    made = [
        plots.grouped_bars(
            out / "table4_runtime.png",
            [_label(k) for k in costs],
            {
                "one sample at a time": [c["run_time"]["single_cpu_ms"] for c in costs.values()],
                "batched": [c["run_time"]["batched_cpu_ms"] for c in costs.values()],
            },
            "CPU ms per sample",
            "Run time per sample (Table 4)",
        ).name
    ]
    sections = [
        (
            "Table 4",
            report.table(
                [
                    "learner",
                    "training wall (s)",
                    "training CPU (s)",
                    "training frames",
                    "single wall (ms/sample)",
                    "single CPU (ms/sample)",
                    "batched wall (ms/sample)",
                    "batched CPU (ms/sample)",
                    "storage float32 (B)",
                    "storage quantised (B)",
                    "model file (B)",
                ],
                rows,
                digits=3,
            ),
        ),
        (
            "Reading the timings",
            "Wall-clock times depend on what else runs on the machine; CPU times are this process's CPU "
            "time (`time.process_time`; run with `OMP_NUM_THREADS=1`, so one core) and are the fairer "
            "figure on a shared machine. The run time is the Python/numpy implementation on the host, "
            "one sample at a time (a device's view) and as one batch.",
        ),
        (
            "Errors on the same fold",
            _learner_table(blocks),
        ),
    ]
    return Outcome(results, sections, made)


def exp_poses(ds: Dataset, s: Settings, out: Path) -> Outcome:
    """Fig. 2: true and estimated skeletons side by side for a few frames of a held-out subject.

    One PNG per frame, drawn with ``trainer/data/view.py``'s ``draw_poses`` (front and side views,
    shared axes): the measured pose, then each learner's estimate with that frame's mean joint
    position error, then the mean-pose baseline.
    """
    from ..data.view import draw_poses

    cfg = sensor_configuration(s.config)
    fold = folds_for(ds, s)[0]
    lab = Lab(ds, s)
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
        rows[_label(k)] = joint_positions(est, offs, ends)
        e = lab.errors(fold, k, cfg)
        per_frame[_label(k)] = e.frame_position_error_cm()[frames]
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
    results = _headline(blocks[s.learners[0]], learner=s.learners[0], config=cfg.name, fold=fold.name)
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
            _learner_table(blocks),
        ),
        (
            f"Frames drawn (held out {fold.held_out})",
            report.table(["trial", "activity", "time (s)", *[f"{n} error (cm)" for n in per_frame]], frows),
        ),
    ]
    return Outcome(results, sections, made)


def exp_cv(ds: Dataset, s: Settings, out: Path) -> Outcome:
    """Table 2: subject-wise 5-fold CV on the training subjects picks k (NNS) and the layer sizes (MLP)."""
    cfg = sensor_configuration(s.config)
    outer = folds_for(ds, s)[0]
    inner = splits.subject_kfold(ds, outer.train, k=5, seed=s.seed)
    lab = Lab(ds, s)
    grid: dict[str, list[dict]] = {"nns": [], "mlp": []}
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
    base_err = lab.baseline(outer, cfg)
    for kind in s.learners:
        best = min(grid[kind], key=lambda g: g["joint_position_error_cm"])
        learn = s.learn.with_(k=best["k"]) if kind == "nns" else s.learn.with_(hidden=tuple(best["hidden"]))
        chosen[kind] = {k: v for k, v in best.items() if k in ("k", "hidden")}
        blocks[kind] = report_block(lab.errors(outer, kind, cfg, learn=learn), base_err)
    results = _headline(
        blocks[s.learners[0]], learner=s.learners[0], config=cfg.name, fold=outer.name, selected=chosen[s.learners[0]]
    )
    results["grid"] = grid
    results["selected"] = chosen
    results["conditions"] = blocks
    results["inner_folds"] = _fold_info(ds, inner)
    results["outer_fold"] = _fold_info(ds, [outer])[0]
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
        [_label(k), "k" if k == "nns" else "network configuration", str(chosen[k].get("k", chosen[k].get("hidden")))]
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
            _learner_table(blocks),
        ),
    ]
    return Outcome(results, sections, made)


def exp_beyond(ds: Dataset, s: Settings, out: Path) -> Outcome:
    """Beyond the paper, on the same split: output smoother, heading-noise augmentation, pelvis inclination."""
    cfg = sensor_configuration(s.config)
    folds = folds_for(ds, s)
    lab = Lab(ds, s)
    sigma = s.augment_heading_deg
    noise = NoiseModel(heading_deg=sigma)
    aug = s.learn.with_(augment_heading_deg=sigma)
    incl = s.learn.with_(pelvis_inclination=True)
    cond: dict[str, dict] = {}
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
    results = _headline(cond[f"{first} faithful"], learner=first, config=cfg.name, variant="faithful")
    results["conditions"] = cond
    results["smoother"] = {
        "filter": "one-euro exponential slerp, alpha in [0.5, 1]",
        **SMOOTHER,
        "max_latency_frames": 1,
    }
    results["augmentation_heading_deg"] = sigma
    results["folds"] = _fold_info(ds, folds)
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


EXPERIMENTS: dict[str, Callable[[Dataset, Settings, Path], Outcome]] = {
    "configs": exp_configs,
    "activities": exp_activities,
    "timeline": exp_timeline,
    "subjects": exp_subjects,
    "noise": exp_noise,
    "cost": exp_cost,
    "poses": exp_poses,
    "cv": exp_cv,
    "beyond": exp_beyond,
}
TITLES = {
    "configs": "Sensor configurations A–F (Fig. 4–5)",
    "activities": "Activity test cases of Table 3 (Fig. 7–8)",
    "timeline": "Error over time for one trial (Fig. 6)",
    "subjects": "Per-subject error distributions (Fig. 9)",
    "noise": "Heading noise on the test inputs (Fig. 11–12)",
    "cost": "Computational cost (Table 4)",
    "poses": "True vs estimated poses (Fig. 2)",
    "cv": "Cross-validation of k and the layer sizes (Table 2)",
    "beyond": "Beyond the paper: smoother, heading-noise augmentation, pelvis inclination",
}


def run(
    name: str,
    ds: Dataset,
    out_dir: str | Path,
    s: Settings,
    force: bool = False,
    command: str = "",
    dataset_info: dict | None = None,
) -> dict:
    """Run one experiment and write results.json, report.md and its PNG plots into ``out_dir``."""
    if name not in EXPERIMENTS:
        raise SparseposeError(f"unknown experiment {name!r}; experiments are: {', '.join(EXPERIMENTS)}")
    for c in (s.config, *(s.configs or ())):
        sensor_configuration(c)  # validate early
    for k in s.learners:
        if k not in ("mlp", "nns"):
            raise SparseposeError(f"unknown learner {k!r}; use mlp and/or nns")
    out = report.prepare_out_dir(out_dir, force)
    t0 = time.perf_counter()
    Lab.counts = {"trained": 0, "loaded_from_cache": 0}
    outcome = EXPERIMENTS[name](ds, s, out)
    info = {"frames": ds.frames, "frame_rate": ds.frame_rate, "subjects": list(ds.subjects),
            "trials": len(ds.trials), "description": report.describe_dataset(dict(ds.meta)),
            **(dataset_info or {})}  # fmt: skip
    results = {"experiment": name, "command": command, "dataset": info, "settings": s.to_json(),
               **outcome.results, "seconds": time.perf_counter() - t0, "models": dict(Lab.counts),
               "plots": outcome.plots}  # fmt: skip
    report.write_json(out / "results.json", results)
    head = results["headline"]
    summary = (
        f"Headline ({', '.join(f'{k}={v}' for k, v in head.items())}): joint position error "
        f"{results['joint_position_error_cm']['mean']:.2f} cm, joint angle error "
        f"{results['joint_angle_error_deg']['mean']:.2f}° over {results['frames']} frames; mean-pose baseline "
        f"{results['baseline']['joint_position_error_cm']['mean']:.2f} cm, "
        f"{results['baseline']['joint_angle_error_deg']['mean']:.2f}°."
    )
    settings_txt = io.StringIO()
    lr = s.learn
    settings_txt.write(
        f"config {s.config}, learners {', '.join(s.learners)}, split {s.split}, quick {s.quick}, "
        f"MLP hidden {lr.hidden} max epochs {lr.epochs} (QAT {lr.qat}, {lr.qat_epochs} epochs), "
        f"NNS k {lr.k}, max train frames {lr.max_train_frames}, max test frames {s.max_test_frames}"
        + (f", MLP time cap {lr.max_seconds:g} s per half" if lr.max_seconds else "")
        + (f", {s.max_folds} folds at most" if s.max_folds else "")
        + f"; run time {results['seconds']:.1f} s; models trained {Lab.counts['trained']}, loaded from the "
        f"model cache {Lab.counts['loaded_from_cache']} (`--cache`: the same training data, settings and "
        "learner code, trained by an earlier experiment)."
    )
    text = report.report_markdown(
        TITLES[name],
        command or f"sparsepose experiment {name}",
        info,
        [("Summary", summary), ("Settings", settings_txt.getvalue())] + outcome.sections,
        outcome.plots,
    )
    report.write_text(out / "report.md", text)
    return results
