"""Train a :class:`PoseModel` (MLP or NNS, one learner per body half) from a movement database.

``TrainOptions.kind`` names a learner of :mod:`.recipes` (``mlp``, ``nns``, ``mlp-aug``, ``mlp-mix``,
``nns-motion``, ``mlp+nns`` or the alias ``best``): a firmware kind plus a training recipe (and, for
``nns-motion``, motion features: :mod:`.nns_motion`). ``mlp+nns`` trains each half's MLP and NNS
on the same frames and keeps both with the weight α (:mod:`.combination`). The training frames are
expanded by the recipe (:func:`expand_frames`), then each half is trained on them. The model also
stores the mean pose of its (clean, unexpanded) training frames, the honest baseline ``sparsepose
eval`` compares it with.
"""

from __future__ import annotations

import time
from collections.abc import Callable, Iterable, Sequence
from dataclasses import asdict, dataclass, field, replace

import numpy as np

from sparsepose.core.body import HALVES, SensorConfiguration
from sparsepose.core.combine import check_alpha
from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError
from sparsepose.core.features import HalfLayout, input_quaternions, mean_pose, to_reference
from sparsepose.core.model import COMBINED, KINDS, HalfModel, MeanPose, PoseModel
from sparsepose.core.modelfile import content_hash
from sparsepose.core.motion import MotionFeatures

from ..data.sensors import NoiseModel
from . import augment, fitted_outputs, mixing, mlp, nns_motion, prototypes, recipes, tuned_prototypes
from .progress import Progress, as_progress
from .recipes import Recipe
from .samples import HalfSamples, samples_from_world, select_frames, validation_split

DEFAULT_K = 500  # the paper's Table 2, for the full database
DEFAULT_K_PRUNED = 20  # measured best on prototype-pruned databases (docs/learners.md)


@dataclass
class TrainOptions:
    kind: str = "mlp"  # a learner name or alias of recipes.LEARNERS / recipes.ALIASES
    pelvis_inclination: bool = False
    exclude_subjects: tuple[str, ...] = ()
    hidden: tuple[int, ...] = mlp.DEFAULT_HIDDEN
    max_epochs: int = 1000
    patience: int = 6
    qat: bool = True
    qat_epochs: int = 100
    batch_size: int = 256
    lr: float = 1e-3
    max_seconds: float | None = None  # per half, MLP only
    augment_heading_deg: float = 0.0
    k: int | None = None  # None: DEFAULT_K, or DEFAULT_K_PRUNED with prototypes
    prototypes: int | None = None
    prototype_method: str = "kmeans"
    prototype_output: str = "mean"
    seed: int = 0
    frame_stride: int = 1
    recipe: Recipe | None = None  # None: the learner's own recipe
    motion_delta_s: float | None = None  # None: the learner's own Δ (a learner with motion only)
    alpha: float | None = None  # mlp+nns: the MLP member's weight (None: the learner's default)
    nns_tilt_copies: int = 0  # nns / the NNS member of mlp+nns: pelvis-tilted copies in its database
    nns_fit_ridge: float | str | None = None  # pruned NNS: outputs fitted with this λ or "auto" (.fitted_outputs)
    nns_fit_smooth: float = 0.0  # ... and this weight μ on matching the recording's frame-to-frame change
    nns_fit_max_move_deg: float | None = fitted_outputs.MAX_MOVE_DEG  # ... at most this far from its cluster mean
    nns_tune_epochs: int = 0  # fitted NNS: prototype inputs tuned through eqs. 1-3 this many passes (.tuned_prototypes)
    extra_meta: dict = field(default_factory=dict)


def _references(samples: HalfSamples) -> tuple[np.ndarray, np.ndarray]:
    """The half's reference poses: the training mean of its input features and of its outputs."""
    in_ref = mean_pose(input_quaternions(samples.layout, samples.inputs)).astype(np.float32)
    return in_ref, mean_pose(samples.outputs).astype(np.float32)


def _features(samples: HalfSamples, inputs: np.ndarray, ref: np.ndarray) -> np.ndarray:
    return to_reference(input_quaternions(samples.layout, inputs), ref)


def _train_mlp_half(
    samples: HalfSamples,
    in_ref: np.ndarray,
    out_ref: np.ndarray,
    opts: TrainOptions,
    recipe: Recipe,
    n_clean: int,
    progress: Progress,
) -> tuple[HalfModel, dict]:
    """``n_clean``: the first rows are the recording itself, the rest augmented copies; early stopping
    validates on the recording's rows of the validation subjects only."""
    n = len(samples)
    y = to_reference(samples.outputs, out_ref).reshape(n, -1)
    tr, va = validation_split(samples.subject, opts.seed)
    va = va[va < n_clean]
    x_clean = _features(samples, samples.inputs, in_ref).reshape(n, -1)
    heading = max(opts.augment_heading_deg, recipe.heading_deg)
    noise = NoiseModel(heading_deg=heading) if heading > 0 else None
    perturbed = noise is not None or recipe.mount_deg > 0
    train_part = samples.subset(tr)
    rng = np.random.default_rng(opts.seed + 1)

    def x_train(_epoch: int) -> np.ndarray:
        if not perturbed:
            return x_clean[tr]
        inputs = augment.perturb_sensors(train_part.noisy_inputs(noise, rng), recipe.mount_deg, rng)
        return _features(train_part, inputs, in_ref).reshape(len(tr), -1)

    cfg = mlp.FitConfig(
        hidden=tuple(opts.hidden),
        max_epochs=opts.max_epochs,
        patience=opts.patience,
        qat=opts.qat,
        qat_epochs=opts.qat_epochs,
        lr=opts.lr,
        batch_size=opts.batch_size,
        max_seconds=opts.max_seconds,
        seed=opts.seed,
    )
    result = mlp.fit(x_train if perturbed else x_clean[tr], y[tr], x_clean[va], y[va], cfg, progress)
    info = dict(result.info)
    info["train_samples"], info["val_samples"] = int(len(tr)), int(len(va))
    info["val_subjects"] = sorted({int(s) for s in samples.subject[va]})
    return HalfModel(samples.layout, in_ref, out_ref, layers=result.layers), info


def _train_member_mlp(
    samples: HalfSamples,
    in_ref: np.ndarray,
    out_ref: np.ndarray,
    opts: TrainOptions,
    recipe: Recipe,
    n_clean: int,
    progress: Progress,
) -> tuple[HalfModel, dict]:
    """The MLP member of an ``mlp+nns`` half: it reads the orientation features only, as with motion.

    With the pelvis inclination (the half's last feature) the MLP is trained without it and its
    first layer then gets zero weights for the inclination's four inputs, so it computes exactly
    what it was trained to (int8 zeros; every row's scale, the largest |w|, is unchanged) while the
    NNS member reads the inclination. Why: the inclination helps the NNS on new people and hurts the
    MLP (docs/results/cmu-beyond: NNS −0.46, MLP +2.61 cm on CMU)."""
    if not samples.layout.pelvis_inclination:
        return _train_mlp_half(samples, in_ref, out_ref, opts, recipe, n_clean, progress)
    plain = replace(samples, layout=replace(samples.layout, pelvis_inclination=False))
    hm, info = _train_mlp_half(plain, in_ref[:-1], out_ref, opts, recipe, n_clean, progress)
    first = hm.layers[0]
    zeros = np.zeros((first.weight.shape[0], 4), dtype=first.weight.dtype)
    layers = [replace(first, weight=np.concatenate([first.weight, zeros], axis=1)), *hm.layers[1:]]
    info["inclination_weights"] = "zero (the MLP member reads the orientation features only)"
    return HalfModel(samples.layout, in_ref, out_ref, layers=layers), info


def _train_nns_half(
    samples: HalfSamples,
    in_ref: np.ndarray,
    out_ref: np.ndarray,
    opts: TrainOptions,
    progress: Progress,
    past: np.ndarray | None = None,
    n_prototypes: int | None = None,
) -> tuple[HalfModel, dict]:
    """``past``: the half's inputs Δ earlier (motion features, :mod:`.nns_motion`), None for none;
    ``n_prototypes``: prune to that many (None: the full database)."""
    feats = _features(samples, samples.inputs, in_ref).astype(np.float32)
    n_motion = 0
    if past is not None:
        motion = nns_motion.motion_features(samples.layout, samples.inputs, past)
        feats, n_motion = np.concatenate([feats, motion], axis=1), motion.shape[1]
    outs = to_reference(samples.outputs, out_ref).astype(np.float32)
    info: dict = {"database": int(len(feats))}
    db_feats, db_outs = feats, outs
    if n_prototypes is not None:
        name = "k-means" if opts.prototype_method == "kmeans" else "farthest points"
        feats, outs, pinfo = prototypes.select(
            db_feats,
            db_outs,
            n_prototypes,
            opts.prototype_method,
            opts.prototype_output,
            opts.seed,
            progress=progress.counter(name),
        )
        info["pruning"] = pinfo
    k = int(opts.k if opts.k is not None else (DEFAULT_K if n_prototypes is None else DEFAULT_K_PRUNED))
    if k < 1:
        raise SparseposeError(f"k must be at least 1, not {k}")
    if k > len(feats):
        info["k_clipped_from"] = k
        k = len(feats)
    info["k"] = k
    if opts.nns_fit_ridge is not None:
        if n_prototypes is None:
            raise SparseposeError("the output fit (--nns-fit-ridge) is for a pruned NNS (--prototypes P)")
        ridge, choice = _fit_ridge(opts, db_feats, db_outs, samples.subject, n_prototypes, k)
        pairs = None
        if opts.nns_fit_smooth > 0:  # consecutive database rows: the next strided frame of the same subject
            step = np.diff(samples.frames)
            first = np.flatnonzero((step == opts.frame_stride) & (samples.subject[1:] == samples.subject[:-1]))
            pairs = np.stack([first, first + 1], axis=1)
        means = outs
        outs, info["output_fit"] = fitted_outputs.fit(
            db_feats, db_outs, feats, means, k, ridge, pairs, opts.nns_fit_smooth, opts.nns_fit_max_move_deg
        )
        if opts.nns_tune_epochs > 0:  # tuned inputs, then the outputs refitted to them (the fit's bound kept)
            feats, _, info["tuning"] = tuned_prototypes.tune(
                db_feats, db_outs, feats, outs, k, opts.nns_tune_epochs, opts.seed
            )
            outs, info["output_fit"] = fitted_outputs.fit(
                db_feats, db_outs, feats, means, k, ridge, pairs, opts.nns_fit_smooth, opts.nns_fit_max_move_deg
            )
        if choice:
            info["output_fit"]["selection"] = choice
    elif opts.nns_tune_epochs > 0:
        raise SparseposeError(
            "prototype tuning (nns_tune_epochs, the research step gN) refits the outputs: it needs --nns-fit-ridge"
        )
    hm = HalfModel(
        samples.layout, in_ref, out_ref, prototype_inputs=feats, prototype_outputs=outs, k=k, n_motion=n_motion
    )
    return hm, info


def _fit_ridge(
    opts: TrainOptions, feats: np.ndarray, outs: np.ndarray, subject: np.ndarray, n_prototypes: int, k: int
) -> tuple[float, dict]:
    """The output fit's λ: ``opts.nns_fit_ridge``, or with ``"auto"`` the one of
    :data:`.fitted_outputs.RIDGE_GRID` chosen on held-out training subjects (:func:`.fitted_outputs.select_ridge`)."""
    if opts.nns_fit_ridge != "auto":
        return float(opts.nns_fit_ridge), {}  # type: ignore[arg-type]

    def build(f: np.ndarray, o: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        pin, pout, _ = prototypes.select(f, o, n_prototypes, opts.prototype_method, opts.prototype_output, opts.seed)
        return pin, pout

    return fitted_outputs.select_ridge(feats, outs, subject, k, build, max_move_deg=opts.nns_fit_max_move_deg)


def expand_frames(
    world: np.ndarray, subject: np.ndarray, frames: np.ndarray, recipe: Recipe, seed: int
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """The recipe's training set: (N, 23, 4) frames, then their mirror images (``mirror``), then
    ``tilt_copies`` pelvis-tilted copies of all of those; subject and source frame per row follow."""
    rng = np.random.default_rng(seed + 7)
    w, sub, fr = [np.asarray(world, dtype=np.float64)], [subject], [frames]
    if recipe.mirror:
        w, sub, fr = w + [augment.mirror(w[0])], sub * 2, fr * 2
    base_w, base_s, base_f = np.concatenate(w), np.concatenate(sub), np.concatenate(fr)
    w, sub, fr = [base_w], [base_s], [base_f]
    for _ in range(recipe.tilt_copies):
        w.append(augment.tilt_pelvis(base_w, recipe.tilt_pitch_deg, recipe.tilt_roll_deg, rng))
        sub.append(base_s)
        fr.append(base_f)
    return np.concatenate(w), np.concatenate(sub), np.concatenate(fr)


def _mix(
    ds: Dataset, recipe: Recipe, mix: Sequence[Dataset], mix_names: Sequence[str] | None, seed: int
) -> tuple[np.ndarray, list[dict]]:
    """The frames mixed in (``mix`` and, with ``recipe.synthetic``, the synthetic default data)."""
    sources = list(mix)
    names = list(mix_names) if mix_names is not None else [f"mix{i}" for i in range(len(sources))]
    if recipe.synthetic:
        minutes = mixing.synthetic_minutes_for(recipe.mix_max_frames, float(ds.frame_rate))
        sources.append(mixing.synthetic(minutes, float(ds.frame_rate), seed))
        names.append("synthetic default data")
    parts = [
        mixing.mixed_frames([d], [n], float(ds.frame_rate), recipe.mix_max_frames, seed)
        for d, n in zip(sources, names, strict=True)
    ]
    info = [{"name": n, "frames": int(len(p))} for n, p in zip(names, parts, strict=True)]
    return (np.concatenate(parts) if parts else np.zeros((0, 23, 4))), info


def train(
    ds: Dataset,
    config: SensorConfiguration,
    opts: TrainOptions,
    progress: Progress | Callable[[str], None] | None = None,
    mix: Sequence[Dataset] = (),
    mix_names: Sequence[str] | None = None,
) -> PoseModel:
    """Train both halves; returns a model with its content hash set. ``progress``: a
    :class:`~.progress.Progress` (``sparsepose train`` passes a progress bar), a ``callable(message)``
    or None (no reports). ``mix``: other databases whose frames join the training frames (all of
    their subjects; see :mod:`.mixing`), named in the model's metadata by ``mix_names``."""
    report = as_progress(progress)
    learner = recipes.resolve(opts.kind)
    assert learner.kind in KINDS
    recipe = opts.recipe if opts.recipe is not None else learner.recipe
    if learner.pelvis_inclination and not opts.pelvis_inclination:
        opts = replace(opts, pelvis_inclination=True)
    if learner.nns_tilt_copies and not opts.nns_tilt_copies:
        opts = replace(opts, nns_tilt_copies=learner.nns_tilt_copies)
    if learner.nns_fit_ridge is not None and opts.nns_fit_ridge is None:
        opts = replace(opts, nns_fit_ridge=learner.nns_fit_ridge)
    if opts.nns_fit_ridge is not None and learner.kind not in ("nns", COMBINED):
        raise SparseposeError(f"--nns-fit-ridge applies to the nns learners and mlp+nns, not {learner.name}")
    motion = _motion(learner, opts, recipe, mix)
    n_prototypes = opts.prototypes if opts.prototypes is not None else learner.default_prototypes
    alpha = _alpha(learner, opts)
    if opts.k is None and learner.default_k is not None:
        opts = replace(opts, k=learner.default_k)
    t0 = time.perf_counter()
    frames = select_frames(ds, exclude_subjects=opts.exclude_subjects, stride=opts.frame_stride)
    past = None if motion is None else nns_motion.past_world(ds, frames, motion)
    used = sorted({ds.subjects[s] for s in np.unique(ds.frame_subject()[frames])})
    clean = np.asarray(ds.quat[frames], dtype=np.float64)
    baseline = MeanPose.fit(clean, used)
    extra, mixed_in = _mix(ds, recipe, mix, mix_names, opts.seed)
    outside = np.full(len(extra), -1, dtype=np.int64)  # mixed-in rows: no subject of ds, no frame of ds
    world, subject, source = expand_frames(
        np.concatenate([clean, extra]),
        np.concatenate([ds.frame_subject()[frames], outside]),
        np.concatenate([frames, outside]),
        recipe,
        opts.seed,
    )
    del clean, extra
    nns_world, nns_past = _nns_database(learner, opts, world, subject, source, past)
    halves: dict[str, HalfModel] = {}
    half_info: dict[str, dict] = {}
    for half in HALVES:
        t_half = time.perf_counter()
        layout = HalfLayout.of(config, half, opts.pelvis_inclination)
        samples = samples_from_world(layout, world, subject, source)
        in_ref, out_ref = _references(samples)
        nns_samples = samples if nns_world is None else samples_from_world(layout, *nns_world)
        past_in: np.ndarray | None
        if nns_past is not None and nns_world is not None:  # the tilted copies' past, tilted alike
            past_in = samples_from_world(layout, nns_past, *nns_world[1:]).inputs
        else:
            past_in = None if past is None else samples_from_world(layout, past, subject, source).inputs
        info: dict[str, object]
        if not layout.outputs:
            hm, info = HalfModel(layout, in_ref, out_ref), {"note": "no unsensed segments"}
        elif learner.kind == "mlp":
            hm, info = _train_mlp_half(samples, in_ref, out_ref, opts, recipe, len(frames), report.prefixed(half))
        elif learner.kind == COMBINED:
            hm, info = _train_member_mlp(samples, in_ref, out_ref, opts, recipe, len(frames), report.prefixed(half))
            nn, nn_info = _train_nns_half(
                nns_samples, in_ref, out_ref, opts, report.prefixed(half), past_in, n_prototypes
            )
            hm.prototype_inputs, hm.prototype_outputs = nn.prototype_inputs, nn.prototype_outputs
            hm.k, hm.n_motion = nn.k, nn.n_motion
            info = {"mlp": info, "nns": nn_info}
        else:
            hm, info = _train_nns_half(nns_samples, in_ref, out_ref, opts, report.prefixed(half), past_in, n_prototypes)
        info["seconds"] = time.perf_counter() - t_half
        halves[half], half_info[half] = hm, info
    opt_meta = {k: v for k, v in asdict(opts).items() if k not in ("extra_meta", "recipe")}
    opt_meta["prototypes"] = n_prototypes
    meta = {
        "dataset": dict(ds.meta),
        "frame_rate": float(ds.frame_rate),
        "learner": learner.name,
        "recipe": asdict(recipe),
        "training_subjects": used,
        "training_frames": int(len(frames)),
        "training_samples": int(len(world)),
        "mixed_in": mixed_in,
        "options": opt_meta,
        "halves": half_info,
        "training_seconds": time.perf_counter() - t0,
        **opts.extra_meta,
    }
    model = PoseModel(
        learner.kind, config, opts.pelvis_inclination, halves, meta, baseline=baseline, motion=motion, alpha=alpha
    )
    model.content_hash = content_hash(model)
    return model


def _nns_database(
    learner: recipes.Learner,
    opts: TrainOptions,
    world: np.ndarray,
    subject: np.ndarray,
    source: np.ndarray,
    past: np.ndarray | None,
) -> tuple[tuple[np.ndarray, np.ndarray, np.ndarray] | None, np.ndarray | None]:
    """The NNS's own database when ``opts.nns_tilt_copies`` asks for one ((None, None): the learner's
    frames): the training frames, then that many copies of them with the pelvis tilted by pitch ~
    N(0, 10°), roll ~ N(0, 3°) (:func:`.augment.tilt_pelvis`, the ``mlp-aug`` recipe's σ), and with
    motion features the frames Δ earlier (``past``) tilted by the same rotation as their frame (the
    same draws: one seed, one shape), so that a copy's motion is that of a pelvis held at its tilt.
    Only the NNS's database grows (its prototypes are the k-means centres of it, so the model and the
    firmware stay as they are); the MLP member and the references keep the training frames. Measured
    on unseen people in docs/results/beyond-paper.md sections 10 and 13."""
    copies = opts.nns_tilt_copies
    if copies == 0:
        return None, None
    if copies < 0:
        raise SparseposeError(f"--nns-tilt-copies must not be negative, not {copies}")
    if learner.kind not in ("nns", COMBINED):
        raise SparseposeError(f"--nns-tilt-copies applies to the nns learners and mlp+nns, not {learner.name}")
    a = recipes.AUGMENTED
    tilt = Recipe(tilt_copies=copies, tilt_pitch_deg=a.tilt_pitch_deg, tilt_roll_deg=a.tilt_roll_deg)
    tilted = expand_frames(world, subject, source, tilt, opts.seed)
    tilted_past = None if past is None else expand_frames(past, subject, source, tilt, opts.seed)[0]
    return tilted, tilted_past


def _alpha(learner: recipes.Learner, opts: TrainOptions) -> float | None:
    """The combination weight α (``opts.alpha`` or the learner's default); None for a single learner."""
    if learner.default_alpha is None:
        if opts.alpha is not None:
            raise SparseposeError(f"--alpha applies to the combination learner {COMBINED}, not {learner.name}")
        return None
    return check_alpha(opts.alpha if opts.alpha is not None else learner.default_alpha)


def _motion(
    learner: recipes.Learner, opts: TrainOptions, recipe: Recipe, mix: Sequence[Dataset]
) -> MotionFeatures | None:
    """The learner's motion spec (``opts.motion_delta_s`` overriding its Δ), refusing what it cannot
    train on: frames without a trial around them (mixed-in or augmented copies)."""
    if learner.optional_motion and opts.motion_delta_s is not None:
        learner = replace(learner, motion_delta_s=opts.motion_delta_s)
    if learner.motion_delta_s is None:
        if opts.motion_delta_s is not None:
            raise SparseposeError(f"--motion-delta applies to learners with motion features, not {learner.name}")
        return None
    if not recipe.is_plain or mix:
        raise SparseposeError(f"{learner.name} trains on the recording's trials only (no --mix, no augmentation)")
    return MotionFeatures(opts.motion_delta_s if opts.motion_delta_s is not None else learner.motion_delta_s)


def training_subjects(ds: Dataset, exclude: Iterable[str]) -> list[str]:
    excl = set(exclude)
    return [s for s in ds.subjects if s not in excl]
