"""Cross-validation of combined learners (:mod:`.ensemble`): MLP + NNS pairs and seed ensembles of MLPs.

``python3 -m sparsepose.trainer.models.ensemble_cv --data D.spd --combos mlp+nns:p768 --out R.json``
trains every member learner of the combinations on each outer fold's training subjects (leave one
subject out), predicts the held-out subject's frames (the quantised model: the integer scheme
emulated in float), and measures each member alone and each combination (:func:`.ensemble.combine`,
equal weights: α = 0.5 for a pair, fixed beforehand). For the pairs of ``--nested`` the weight α of
the first member is also chosen per outer fold from ``--alphas`` by the pooled error of the inner
folds (the outer training subjects split into ``--inner-folds`` subject groups, each held out in
turn, the members trained on the others with at most ``--inner-max-train-frames`` frames), then
measured once on the held-out subject; the outer numbers of every α are written too (for the table;
no choice reads them). Each ``--choose`` set ``A|B|C`` (members or equal-weight combinations, e.g.
the pair with each database recipe of its NNS) is a nested choice of the same kind: per outer fold
the candidate with the lowest pooled error on the inner folds is measured once on the held-out
subject (column ``chooseN``, the choice in the fold's ``chosen``). Each number is scored by the same
code as ``temporal_cv`` and ``nns_cv`` (joint position error with the test subject's own offsets,
jitter against the recording's) against the mean pose of the first member's own training data.

Members (``KIND[:OPTION...]``):

* ``mlp[:hA x B][:sN][:mΔ]`` — :func:`.temporal.train_temporal`: the paper's MLP (250-100, QAT, early
  stopping) with hidden sizes ``hAxB``, seed ``sN`` (weights and validation subject) and motion
  inputs ``mΔ`` (a ``temporal_cv.parse_spec`` text, e.g. ``m0.1``); ``mlp`` alone is the paper's MLP.
* ``nns[:pP][:kK][:i1][:r1][:tN][:xNAME...][:nN][:mΔ][:sN]`` — :func:`.weighted_nns.build` then
  :func:`.weighted_nns.prune` to P k-means prototypes per half (default 1024; ``p0``: the full
  database) with k neighbours (default 20), unweighted eq. 1 over the orientation (``i1``: plus the
  pelvis inclination, ``--pelvis-inclination``) and (with ``mΔ``) motion features, k-means seed
  ``sN``. More data for the database before pruning (:mod:`.nns_data`; orientation features only,
  the model stays a P-prototype NNS): ``r1`` adds the left/right mirror
  image of every frame, ``tN`` N pelvis-tilted copies of all of them (pitch σ 10°, roll σ 3°, the
  ``mlp-aug`` recipe's), each ``xNAME`` mixes in whole trials of another database, at most ``nN``
  frames each (default 8000, the ``mlp-mix`` recipe's): ``xsynth`` the synthetic default data at the
  recording's rate, any other NAME a file given by ``--extra NAME=PATH`` (never the ``--data`` file:
  a mixed-in database is never a test set). E.g. ``nns:p768:k20:r1``, ``nns:p768:k20:xbandai:n4000``.
* ``mix[:sN]`` — the ``mlp-mix`` learner (:mod:`.recipes`; the synthetic default data mixed in).
* ``fit[:pP][:fX][:sN]`` — the ``nns-motion-fit`` learner as ``sparsepose train`` builds it (pelvis
  inclination, two tilted copies, motion over 0.1 s, outputs fitted with λ chosen on held-out training
  subjects, or λ = X with ``fX``) with P prototypes per half (default 1024) and seed N: the NNS member
  of ``mlp+fit:p640`` is what ``train --learner mlp+nns`` builds with those options.

Combinations join members with ``+``; more than two members get equal weights. Every member's
predictions are cached per (data, configuration, member, training subjects, test subjects, frame cap)
as ``.npz`` under ``--cache``, so a new combination of trained members costs only the scoring.
"""

from __future__ import annotations

import argparse
import hashlib
import json
import sys
import time
from collections.abc import Callable, Iterator
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sparsepose.core.body import SensorConfiguration, sensor_configuration
from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError
from sparsepose.core.model import MeanPose

from ..evaluate.runner import evaluate, gather
from . import mlp, nns_data, nns_motion
from .ensemble import combine, mlp_data_bytes
from .recipe_cv import QUICK, frame_stride, load_at_rate, trials_of
from .temporal import TemporalOptions, train_temporal
from .temporal_cv import add_fold_args, parse_spec, pooled, score_trials, write_result
from .train import TrainOptions, train
from .weighted_nns import FeatureWeights, build, database_bytes, prune

KINDS = ("mlp", "nns", "mix", "fit")


@dataclass(frozen=True)
class Member:
    """One learner of a combination (see the module doc for the text form)."""

    kind: str
    hidden: tuple[int, ...] = mlp.DEFAULT_HIDDEN
    seed: int = 0
    motion: str = "none"
    prototypes: int = 1024
    k: int = 20
    mirror: bool = False
    inclination: bool = False
    tilt: int = 0
    mix: tuple[str, ...] = ()
    mix_frames: int = nns_data.MIX_FRAMES
    fit_ridge: float | None = None  # fit: the output fit's λ (None: "auto", as train chooses it)

    @property
    def more_data(self) -> bool:
        """Whether the NNS database takes more than the recording's frames (:mod:`.nns_data`)."""
        return self.mirror or self.tilt > 0 or bool(self.mix)

    @property
    def own_database(self) -> bool:
        """Whether the NNS is built by :mod:`.nns_data` (more data, or the pelvis inclination feature)."""
        return self.more_data or self.inclination

    @property
    def label(self) -> str:
        parts = [self.kind]
        if self.kind == "mlp" and tuple(self.hidden) != tuple(mlp.DEFAULT_HIDDEN):
            parts.append("h" + "x".join(str(h) for h in self.hidden))
        if self.kind == "fit" and self.prototypes != nns_motion.DEFAULT_PROTOTYPES:
            parts.append(f"p{self.prototypes}")
        if self.kind == "fit" and self.fit_ridge is not None:
            parts.append(f"f{self.fit_ridge:g}")
        if self.kind == "nns":
            parts += [f"p{self.prototypes}", f"k{self.k}"]
            parts += ["i1"] if self.inclination else []
            parts += (["r1"] if self.mirror else []) + ([f"t{self.tilt}"] if self.tilt else [])
            parts += [f"x{name}" for name in self.mix]
            if self.mix and self.mix_frames != nns_data.MIX_FRAMES:
                parts.append(f"n{self.mix_frames}")
        if self.motion != "none":
            parts.append("m" + self.motion)
        if self.seed:
            parts.append(f"s{self.seed}")
        return ":".join(parts)


def parse_member(text: str) -> Member:
    """``mlp:h160x64:s1``, ``nns:p768:k20:m0.1``, ``mix`` … → :class:`Member` (module doc)."""
    kind, *opts = text.strip().split(":")
    if kind not in KINDS:
        raise SparseposeError(f"bad member {text!r}: the kind must be one of {', '.join(KINDS)}")
    fields: dict = {"kind": kind}
    allowed = {"mlp": "hsm", "nns": "pkmsritxn", "mix": "s", "fit": "psf"}[kind]
    for opt in opts:
        key, value = opt[:1], opt[1:]
        if key not in allowed or not value:
            raise SparseposeError(f"bad member {text!r}: option {opt!r} (a {kind} takes {', '.join(allowed)})")
        try:
            if key == "h":
                fields["hidden"] = tuple(int(v) for v in value.split("x"))
                if any(h < 1 for h in fields["hidden"]):
                    raise ValueError("hidden sizes must be ≥ 1")
            elif key == "m":
                try:
                    parse_spec(value)
                except SparseposeError as exc:
                    raise ValueError(str(exc)) from None
                fields["motion"] = value
            elif key == "x":
                if not value.replace("_", "").replace("-", "").isalnum():
                    raise ValueError("a mixed-in name is letters, digits, '-' and '_'")
                fields["mix"] = fields.get("mix", ()) + (value,)
            elif key == "f":
                fields["fit_ridge"] = float(value)
                if not fields["fit_ridge"] > 0:
                    raise ValueError("the ridge λ must be > 0")
            elif key in "ri":
                if value not in ("0", "1"):
                    raise ValueError(f"{key} is {key}1 or {key}0")
                fields["mirror" if key == "r" else "inclination"] = value == "1"
            else:
                number = int(value)
                if number < (1 if key in "kn" else 0):
                    raise ValueError(f"{key} must be ≥ {1 if key in 'kn' else 0}")
                fields[{"s": "seed", "p": "prototypes", "k": "k", "t": "tilt", "n": "mix_frames"}[key]] = number
        except ValueError as exc:
            raise SparseposeError(f"bad member {text!r}: option {opt!r}: {exc}") from None
    member = Member(**fields)
    if "mix_frames" in fields and not member.mix:
        raise SparseposeError(f"bad member {text!r}: nN (frames per mixed-in database) needs an xNAME")
    if len(set(member.mix)) != len(member.mix):
        raise SparseposeError(f"bad member {text!r}: a database is mixed in twice")
    if member.own_database and member.motion != "none":
        raise SparseposeError(f"bad member {text!r}: i, r, t and x are for the orientation-only NNS (no mΔ)")
    return member


def parse_combo(text: str) -> tuple[Member, ...]:
    members = tuple(parse_member(m) for m in text.split("+"))
    if len(members) < 2 or len({m.label for m in members}) != len(members):
        raise SparseposeError(f"bad combination {text!r}: it needs two or more different members joined by '+'")
    return members


def parse_choice(text: str) -> list[tuple[Member, ...]]:
    """``A|B|C`` (members or combinations) → the candidates of one nested choice."""
    cands = [parse_combo(t) if "+" in t else (parse_member(t),) for t in text.split("|") if t.strip()]
    if len(cands) < 2 or len({combo_label(c) for c in cands}) != len(cands):
        raise SparseposeError(f"bad --choose set {text!r}: it needs two or more different candidates joined by '|'")
    return cands


def combo_label(members: tuple[Member, ...]) -> str:
    return "+".join(m.label for m in members)


@dataclass
class Prediction:
    """A member's quantised estimates of the test trials (concatenated in trial order), the mean pose
    of its own training data and its facts (training seconds, flash of its parameters)."""

    est: np.ndarray  # (N, 23, 4) float32, pelvis-relative
    mean_rel: np.ndarray  # (23, 4)
    info: dict


def fit_predict(
    member: Member, ds: Dataset, train_subjects: set[str], test: list[int], cap: int, a: argparse.Namespace
) -> Prediction:
    """Train ``member`` on ``train_subjects`` (strided to ≤ ``cap`` frames) and predict the ``test`` trials."""
    config = sensor_configuration(a.config)
    part = ds.select_trials(trials_of(ds, train_subjects))
    stride = frame_stride(part.frames, cap)
    t0 = time.perf_counter()
    if member.kind == "mlp":
        quick = dict(QUICK) if a.quick else {"hidden": member.hidden}
        opts = TemporalOptions(seed=member.seed, frame_stride=stride, **quick)
        tm = train_temporal(part, config, parse_spec(member.motion), opts)
        est = np.concatenate([tm.predict_trial(_world(ds, i), quantized=True) for i in test])
        flash = sum(mlp_data_bytes(h.layers, h.layout.n_features, len(h.layout.outputs)) for h in tm.halves.values())
        mean = tm.baseline
    elif member.kind == "nns":
        facts: dict = {}
        if member.own_database:
            names = [n for n in member.mix if n != nns_data.SYNTHETIC]
            recipe = nns_data.nns_recipe(
                member.mirror, member.tilt, nns_data.SYNTHETIC in member.mix, member.mix_frames
            )
            sets = [a.extra_sets[n] for n in names]
            nm, facts = nns_data.build(
                part, config, recipe, member.k, stride, sets, names, member.seed, member.inclination
            )
        else:
            nm = build(part, config, parse_spec(member.motion), member.k, stride)
        if member.prototypes:
            nm = prune(nm, member.prototypes, member.k, member.seed)
        est = np.concatenate([nm.predict_trial(_world(ds, i), FeatureWeights(), quantized=True) for i in test])
        flash, mean = database_bytes(nm), nm.baseline
    else:
        extra = dict(QUICK) if a.quick and member.kind == "mix" else {}
        if member.kind == "fit":
            extra = {"prototypes": member.prototypes, "nns_fit_ridge": member.fit_ridge or "auto"}
        kind = "mlp-mix" if member.kind == "mix" else "nns-motion-fit"
        topts = TrainOptions(kind=kind, seed=member.seed, frame_stride=stride, **extra)  # type: ignore[arg-type]
        pm = train(part, config, topts)
        est = evaluate(pm, gather(ds, test), fake_quant=True)[1]
        if member.kind == "fit":
            flash = database_bytes(pm)
        else:
            flash = sum(
                mlp_data_bytes(h.layers, h.layout.n_features, len(h.layout.outputs)) for h in pm.halves.values()
            )
        if pm.baseline is None:
            raise SparseposeError(f"the {kind} model has no stored mean pose")
        mean = pm.baseline
    info: dict = {"seconds": time.perf_counter() - t0, "flash_data_bytes": int(flash), "train_frames_stride": stride}
    if member.kind == "nns" and member.own_database:
        info["database"] = facts
    return Prediction(est.astype(np.float32), np.asarray(mean.rel, dtype=np.float32), info)


def _world(ds: Dataset, trial: int) -> np.ndarray:
    t = ds.trials[trial]
    return np.asarray(ds.quat[t.start : t.stop], dtype=np.float64)


class PredictionCache:
    """Members' predictions on disk, one ``.npz`` (+ its facts in ``.json``) per training run."""

    def __init__(self, ds: Dataset, args: argparse.Namespace, log: Callable[[str], None]) -> None:
        self.ds, self.args, self.log = ds, args, log
        self.root = Path(args.cache)
        self.root.mkdir(parents=True, exist_ok=True)

    def get(self, member: Member, train_subjects: set[str], test_subjects: set[str], cap: int) -> Prediction:
        a = self.args
        src = [
            str(Path(a.data).resolve()),
            a.config,
            member.label,
            sorted(train_subjects),
            sorted(test_subjects),
            cap,
            a.quick,
        ]
        if member.mix:  # the mixed-in files (only for such members: the other keys stay as they were)
            src.append([[n, a.extra_paths.get(n, n)] for n in member.mix])
        key = hashlib.sha256(json.dumps(src).encode()).hexdigest()[:24]
        npz, meta = self.root / f"{key}.npz", self.root / f"{key}.json"
        if npz.exists() and meta.exists():
            with np.load(npz) as z:
                return Prediction(z["est"], z["mean_rel"], json.loads(meta.read_text())["info"])
        pred = fit_predict(member, self.ds, train_subjects, trials_of(self.ds, test_subjects), cap, a)
        tmp = self.root / f"{key}.tmp.npz"
        np.savez(tmp, est=pred.est, mean_rel=pred.mean_rel)
        tmp.replace(npz)
        meta.write_text(json.dumps({"key": src, "info": pred.info}))
        self.log(f"  trained {member.label} on {len(train_subjects)} subjects in {pred.info['seconds']:.0f} s")
        return pred


def score(est: np.ndarray, mean_rel: np.ndarray, config: SensorConfiguration, ds: Dataset, trials: list[int]) -> dict:
    """``temporal_cv.score_trials`` of precomputed estimates (concatenated in the order of ``trials``)."""
    bounds = np.cumsum([0] + [ds.trials[i].frames for i in trials])
    if bounds[-1] != len(est):
        raise SparseposeError(f"cached estimates have {len(est)} frames, the test trials {bounds[-1]}")
    chunks: Iterator[np.ndarray] = (est[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True))
    mean = MeanPose(np.asarray(mean_rel, dtype=np.float32), (), 0)
    return score_trials(lambda _w: np.asarray(next(chunks), dtype=np.float64), config, mean, ds, trials)


def combined(preds: list[Prediction], weights: list[float]) -> Prediction:
    est = combine([p.est for p in preds], weights).astype(np.float32)
    flash = sum(p.info["flash_data_bytes"] for p, w in zip(preds, weights, strict=True) if w > 0)
    return Prediction(est, preds[0].mean_rel, {"flash_data_bytes": int(flash)})


def pair_weights(alpha: float) -> list[float]:
    return [alpha, 1.0 - alpha]


def outer_fold(
    cache: PredictionCache,
    test: str,
    combos: list[tuple[Member, ...]],
    nested: list[tuple[Member, ...]],
    args: argparse.Namespace,
    log: Callable[[str], None],
    choices: list[list[tuple[Member, ...]]] | None = None,
) -> dict:
    ds, config = cache.ds, sensor_configuration(args.config)
    rest = [s for s in ds.subjects if s != test]
    test_trials = trials_of(ds, {test})
    choices = choices or []
    members = {m.label: m for c in combos + nested + [c for cs in choices for c in cs] for m in c}
    preds = {lab: cache.get(m, set(rest), {test}, args.max_train_frames) for lab, m in members.items()}
    outer: dict[str, dict] = {}

    def put(col: str, p: Prediction, first: str | None = None) -> None:
        outer[col] = {
            **score(p.est, p.mean_rel, config, ds, test_trials),
            "flash_data_bytes": p.info["flash_data_bytes"],
        }
        if first is not None:
            outer[col]["first_member"] = first

    for lab, p in preds.items():
        put(lab, p)
    for c in [c for cs in choices for c in cs if len(c) > 1 and c not in combos + nested]:
        put(combo_label(c), combined([preds[m.label] for m in c], [1.0 / len(c)] * len(c)), c[0].label)
    for c in combos + nested:
        w = [1.0 / len(c)] * len(c)
        put(combo_label(c), combined([preds[m.label] for m in c], w), c[0].label)
    inner: dict[str, dict[str, float]] = {}
    chosen: dict[str, float] = {}
    groups = [rest[i :: args.inner_folds] for i in range(min(args.inner_folds, len(rest)))]
    if nested:
        for c in nested:
            name = combo_label(c)
            rows: dict[str, list[dict]] = {}
            for g in groups:
                held = trials_of(ds, set(g))
                ps = [cache.get(m, set(rest) - set(g), set(g), args.inner_max_train_frames) for m in c]
                for m, p in zip(c, ps, strict=True):
                    rows.setdefault(m.label, []).append(score(p.est, p.mean_rel, config, ds, held))
                for alpha in args.alphas:
                    p = combined(ps, pair_weights(alpha))
                    rows.setdefault(f"@{alpha:g}", []).append(score(p.est, p.mean_rel, config, ds, held))
            inner[name] = {k: pooled(v) for k, v in rows.items()}
            chosen[name] = min(args.alphas, key=lambda al: inner[name][f"@{al:g}"])
            for alpha in args.alphas:
                put(f"{name} @{alpha:g}", combined([preds[m.label] for m in c], pair_weights(alpha)), c[0].label)
            outer[f"{name} nested"] = {**outer[f"{name} @{chosen[name]:g}"], "alpha": chosen[name]}
            log(
                f"[{test}] inner {name}: "
                + ", ".join(f"{k} {v:.2f}" for k, v in inner[name].items())
                + f"; chosen α = {chosen[name]:g}"
            )
    picked: dict[str, str] = {}
    for i, cands in enumerate(choices):
        name = choice_label(i)
        rows = {}
        for g in groups:
            held = trials_of(ds, set(g))
            for c in cands:
                ps = [cache.get(m, set(rest) - set(g), set(g), args.inner_max_train_frames) for m in c]
                p = combined(ps, [1.0 / len(c)] * len(c))
                rows.setdefault(combo_label(c), []).append(score(p.est, p.mean_rel, config, ds, held))
        inner[name] = {k: pooled(v) for k, v in rows.items()}
        picked[name] = min(inner[name], key=lambda lab: inner[name][lab])
        outer[name] = {**outer[picked[name]], "chosen": picked[name]}
        log(
            f"[{test}] inner {name}: "
            + ", ".join(f"{k} {v:.2f}" for k, v in inner[name].items())
            + f"; chosen {picked[name]}"
        )
    log(f"[{test}] outer " + ", ".join(f"{k} {v['cm']:.2f}" for k, v in outer.items() if "@" not in k))
    return {"test": test, "inner_cm": inner, "chosen_alpha": chosen, "chosen": picked, "outer": outer}


def choice_label(i: int) -> str:
    """The column of the ``i``-th ``--choose`` set (0-based): ``choose1``, ``choose2``, …."""
    return f"choose{i + 1}"


def summarise(folds: list[dict], reference: str) -> dict:
    """Pooled error and jitter per column, the folds where a column beats ``reference`` and where a
    combination beats its own first member (the same MLP alone), the largest flash of its parameters
    over the folds."""
    cols = [k for k in folds[0]["outer"] if all(k in f["outer"] for f in folds)]
    firsts = {k: folds[0]["outer"][k]["first_member"] for k in cols if "first_member" in folds[0]["outer"][k]}
    return {
        "folds_lower_than_first_member": {
            k: sum(f["outer"][k]["cm"] < f["outer"][m]["cm"] for f in folds) for k, m in firsts.items()
        },
        "pooled_cm": {k: pooled([f["outer"][k] for f in folds]) for k in cols},
        "pooled_jitter_m_s3": {k: pooled([f["outer"][k] for f in folds], "jitter_m_s3") for k in cols},
        "folds_lower_than_reference": {
            k: sum(f["outer"][k]["cm"] < f["outer"][reference]["cm"] for f in folds) for k in cols if k != reference
        },
        "reference": reference,
        "flash_data_bytes": {k: max(f["outer"][k]["flash_data_bytes"] for f in folds) for k in cols},
        "pooled_baseline_cm": pooled([f["outer"][reference] for f in folds], "baseline_cm"),
        "pooled_truth_jitter_m_s3": pooled([f["outer"][reference] for f in folds], "truth_jitter_m_s3"),
        "folds_n": len(folds),
    }


def load_extras(text: str, data: str, labels: set[str]) -> tuple[dict[str, str], dict[str, Dataset]]:
    """``--extra NAME=PATH,...``: the databases the members' ``xNAME`` mix in (resolved paths, loaded at
    ≤ 30 Hz); every name a member uses must be given, none may be the ``--data`` file or ``synth``."""
    paths: dict[str, str] = {}
    for item in (t.strip() for t in text.split(",") if t.strip()):
        name, eq, path = item.partition("=")
        if not eq or not name or not path:
            raise SparseposeError(f"bad --extra item {item!r}: NAME=PATH")
        if name == nns_data.SYNTHETIC or name in paths:
            raise SparseposeError(f"bad --extra item {item!r}: the name {name!r} is taken")
        resolved = str(Path(path).resolve())
        if resolved == str(Path(data).resolve()):
            raise SparseposeError(f"bad --extra item {item!r}: the --data file is never mixed into its own folds")
        paths[name] = resolved
    used = {x for lab in labels for x in parse_member(lab).mix} - {nns_data.SYNTHETIC}
    missing = sorted(used - set(paths))
    if missing:
        raise SparseposeError(f"members mix in {', '.join(missing)}: give --extra NAME=PATH for each")
    return paths, {n: load_at_rate(paths[n]) for n in sorted(used)}


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python3 -m sparsepose.trainer.models.ensemble_cv", description=__doc__)
    add_fold_args(p)
    p.add_argument("--combos", default="", help="combinations with equal weights, comma-separated (A+B,...)")
    p.add_argument("--nested", default="", help="pairs whose α is also chosen on the inner folds (A+B,...)")
    p.add_argument(
        "--choose",
        default="",
        help="sets of candidates (members or equal-weight combinations) separated by '|', sets by ','; per "
        "outer fold the candidate with the lowest pooled inner error is measured (column chooseN)",
    )
    p.add_argument("--alphas", default="0.25,0.5,0.75", help="the nested choices of α (the first member's weight)")
    p.add_argument("--reference", default="mlp", help="the member the folds are compared with")
    p.add_argument("--quick", action="store_true", help="tiny MLPs for a few epochs (tests)")
    p.add_argument("--cache", default="/tmp/acc/ens/cache", help="folder of cached member predictions")
    p.add_argument("--extra", default="", help="databases an NNS member may mix in (xNAME): NAME=PATH,...")
    p.add_argument("--out", required=True)
    args = p.parse_args(argv)

    def log(m: str) -> None:
        print(m, file=sys.stderr, flush=True)

    try:
        combos = [parse_combo(c) for c in args.combos.split(",") if c.strip()]
        nested = [parse_combo(c) for c in args.nested.split(",") if c.strip()]
        choices = [parse_choice(c) for c in args.choose.split(",") if c.strip()]
        if not combos and not nested and not choices:
            raise SparseposeError("nothing to measure: give --combos, --nested and/or --choose")
        if any(len(c) != 2 for c in nested):
            raise SparseposeError("--nested takes pairs (two members each)")
        try:
            args.alphas = [float(v) for v in args.alphas.split(",") if v.strip()]
        except ValueError as exc:
            raise SparseposeError(f"bad --alphas: {exc}") from None
        if not args.alphas or any(not 0 <= al <= 1 for al in args.alphas):
            raise SparseposeError(f"--alphas must be values in [0, 1], got {args.alphas}")
        labels = {m.label for c in combos + nested + [c for cs in choices for c in cs] for m in c}
        reference = parse_member(args.reference).label
        if reference not in labels:
            raise SparseposeError(f"--reference {reference} is not a member of any combination")
        for name, value in (("--inner-folds", args.inner_folds), ("--max-train-frames", args.max_train_frames)):
            if value < 1:
                raise SparseposeError(f"{name} must be ≥ 1, got {value}")
        ds = load_at_rate(args.data)
        args.extra_paths, args.extra_sets = load_extras(args.extra, args.data, labels)
        tests = ds.subjects if args.folds is None else [s.strip() for s in args.folds.split(",")]
        for s in tests:
            ds.subject_index(s)
        cache = PredictionCache(ds, args, log)
        t0 = time.perf_counter()
        folds = [outer_fold(cache, t, combos, nested, args, log, choices) for t in tests]
    except (SparseposeError, OSError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    write_result(p.prog, argv, args.out, folds, summarise(folds, reference), t0)
    return 0


if __name__ == "__main__":
    sys.exit(main())
