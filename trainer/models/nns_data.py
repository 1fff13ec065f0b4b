"""More frames for the NNS's database: mirror images, pelvis-tilted copies and other rigs' recordings.

A pruned NNS stores P prototypes, the k-means centres of its database (:mod:`.prototypes`); what the
database holds decides which poses those P centres can represent. Growing the database changes only
which frames the prototypes are built from: the model (P prototypes, k neighbours, eqs. 1–3) and
hence the firmware stay as they are. The database is

    D = expand( F_rec ∪ ⋃_j thin(X_j, N) )

with ``F_rec`` the recording's training frames, ``X_j`` the mixed-in databases (another rig's
recording, the synthetic default data), each ``thin``-ned to whole trials of at most ``N`` frames
(:func:`.mixing.thin_trials`), and ``expand`` the :class:`.recipes.Recipe` steps of
:func:`.train.expand_frames`: all of it, then its left/right mirror image (``mirror``: the reflected
pose puts each segment's reflected orientation on its partner, :func:`.augment.mirror`, so sensors
and targets mirror together), then ``tilt_copies`` copies of all of that with the pelvis tilted by
pitch ~ N(0, σ_p), roll ~ N(0, σ_r) (:func:`.augment.tilt_pelvis`; inputs and targets are both
pelvis-relative, so they change together). **Why**: on unseen people the NNS can answer only with
poses its prototypes hold; a person who moves their left side as the training people moved their
right, or whose pelvis sits at another angle, or who moves like another rig's actors, finds nearer
prototypes in the larger database.

The mixed-in frames never come from the test data (the caller passes other databases only), and the
references and the mean-pose baseline stay the recording's own clean frames': an ``mlp+nns`` model
holds one input and one output reference per half, the MLP's, so the NNS's prototypes are expressed
in them (eq. 1 and eq. 2 are invariant to that choice up to the Q14 rounding: a reference is an
orthogonal map of R⁴). Motion features need each frame's own past, which mirrored copies have and
tilted or thinned ones would need too; the steps here are for the orientation-only NNS.
"""

from __future__ import annotations

from collections.abc import Sequence

import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core.body import HALVES, SEGMENT_INDEX, SensorConfiguration
from sparsepose.core.dataset import Dataset
from sparsepose.core.errors import SparseposeError
from sparsepose.core.features import HalfLayout, input_quaternions, mean_pose, to_reference
from sparsepose.core.model import MeanPose

from . import mixing
from .recipes import AUGMENTED, Recipe
from .samples import select_frames
from .temporal import MotionSpec
from .train import expand_frames
from .weighted_nns import WeightedNNSHalf, WeightedNNSModel, features

#: The name of the synthetic default data as a mixed-in source.
SYNTHETIC = "synth"
#: Frames each mixed-in database contributes at most unless told otherwise (the ``mlp-mix`` recipe's).
MIX_FRAMES = mixing.MIX_MAX_FRAMES


def nns_recipe(
    mirror: bool = False, tilt_copies: int = 0, synthetic: bool = False, max_frames: int = MIX_FRAMES
) -> Recipe:
    """The database recipe of the steps (the pelvis tilt σ are the ``mlp-aug`` recipe's, 10° / 3°)."""
    if tilt_copies < 0 or max_frames < 1:
        raise SparseposeError(f"tilt copies must be ≥ 0 and mixed-in frames ≥ 1, got {tilt_copies}, {max_frames}")
    tilt = (AUGMENTED.tilt_pitch_deg, AUGMENTED.tilt_roll_deg) if tilt_copies else (0.0, 0.0)
    return Recipe(
        mirror=mirror,
        tilt_copies=tilt_copies,
        tilt_pitch_deg=tilt[0],
        tilt_roll_deg=tilt[1],
        synthetic=synthetic,
        mix_max_frames=max_frames,
    )


def mixed_in(
    rate: float, recipe: Recipe, mix: Sequence[Dataset], names: Sequence[str], seed: int
) -> tuple[np.ndarray, list[dict]]:
    """(M, 23, 4) world frames of every mixed-in source at ``rate`` Hz (``mix``, then the synthetic
    default data when ``recipe.synthetic``), each at most ``recipe.mix_max_frames``; one info row each."""
    sources, labels = list(mix), list(names)
    if len(sources) != len(labels):
        raise SparseposeError(f"{len(sources)} mixed-in databases but {len(labels)} names")
    if recipe.synthetic:
        minutes = mixing.synthetic_minutes_for(recipe.mix_max_frames, rate)
        sources.append(mixing.synthetic(minutes, rate, seed))
        labels.append(SYNTHETIC)
    parts = [
        mixing.mixed_frames([d], [n], rate, recipe.mix_max_frames, seed) for d, n in zip(sources, labels, strict=True)
    ]
    info = [{"name": n, "frames": int(len(p))} for n, p in zip(labels, parts, strict=True)]
    return (np.concatenate(parts) if parts else np.zeros((0, 23, 4))), info


def database_world(clean: np.ndarray, extra: np.ndarray, recipe: Recipe, seed: int) -> np.ndarray:
    """``expand(clean ∪ extra)`` (module doc): (N', 23, 4) world frames, the recording's first."""
    world = np.concatenate([np.asarray(clean, dtype=np.float64), np.asarray(extra, dtype=np.float64)])
    n = len(world)
    out, _, _ = expand_frames(world, np.zeros(n, np.int64), np.arange(n), recipe, seed)
    return out


def build(
    ds: Dataset,
    config: SensorConfiguration,
    recipe: Recipe,
    k: int,
    stride: int = 1,
    mix: Sequence[Dataset] = (),
    mix_names: Sequence[str] = (),
    seed: int = 0,
    inclination: bool = False,
) -> tuple[WeightedNNSModel, dict]:
    """The orientation-only NNS (eq. 1 unweighted; ``inclination``: with the pelvis inclination as one
    more feature, as ``--pelvis-inclination``) over the recipe's database of the (strided) trial frames
    of ``ds`` plus ``mix``; references and baseline from the recording's frames. Returns the model
    (prune it with :func:`.weighted_nns.prune`) and the database's facts."""
    frames = select_frames(ds, stride=stride)
    clean = np.asarray(ds.quat[frames], dtype=np.float64)
    extra, info = mixed_in(float(ds.frame_rate), recipe, mix, mix_names, seed)
    world = database_world(clean, extra, recipe, seed)
    subjects = sorted({ds.subjects[s] for s in np.unique(ds.frame_subject()[frames])})
    spec = MotionSpec(())
    halves = {}
    for half in HALVES:
        layout = HalfLayout.of(config, half, inclination)
        in_ref = mean_pose(input_quaternions(layout, clean)).astype(np.float32)
        cols = [SEGMENT_INDEX[s] for s in layout.outputs]
        if cols:
            out_ref = mean_pose(qt.relative(clean[:, :1], clean[:, cols])).astype(np.float32)
            y = to_reference(qt.relative(world[:, :1], world[:, cols]), out_ref).astype(np.float32)
        else:
            out_ref, y = np.zeros((0, 4), np.float32), np.zeros((len(world), 0, 4), np.float32)
        feats = features(layout, in_ref, world, [], spec).astype(np.float32)
        halves[half] = WeightedNNSHalf(layout, in_ref, out_ref, feats, y)
    model = WeightedNNSModel(config, spec, float(ds.frame_rate), halves, MeanPose.fit(clean, subjects), k)
    facts = {"recording_frames": int(len(clean)), "mixed_in": info, "database_frames": int(len(world))}
    return model, facts
