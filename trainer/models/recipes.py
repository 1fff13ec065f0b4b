"""The learner table: each learner is a firmware kind (``mlp`` or ``nns``) plus a training recipe.

A recipe only changes what the learner is trained on (:mod:`.augment`), never the model it yields:
every learner's model file is a standard ``mlp`` or ``nns`` model, so codegen, the golden model and
the firmware run it unchanged; ``nns-motion`` adds motion features to an ``nns`` model (format
version 3, :mod:`sparsepose.core.motion`), which they run with the per-stream history.
``sparsepose train``'s learner choices are :func:`learner_names`.

* ``mlp``, ``nns`` — the paper's learners (Wouda et al. 2016), trained on the recording as it is.
* ``mlp-aug`` — the paper's MLP (250-100, hardtanh, QAT) trained on the recording plus its left/right
  mirror image and pelvis-tilted copies, with fresh sensor calibration/mounting error every epoch:
  the steps nested cross-validation inside the training subjects kept on most CMU folds
  (docs/results/beyond-paper.md).
* ``mlp-mix`` — the paper's MLP trained on the recording plus other movement databases: the synthetic
  default data, and any passed with ``sparsepose train --mix`` (e.g. another rig's recordings),
  each up to 8000 frames (:mod:`.mixing`).
* ``nns-motion`` — the paper's NNS with each input sensor's rotation over the last Δ (0.1 s) as
  extra, unweighted feature quaternions, pruned to 1024 k-means prototypes with k = 20
  (:mod:`.nns_motion`): an ``nns`` model file with a motion spec (format version 3), which the
  firmware runs with its per-stream history (docs/learners.md).
* ``nns-tilt`` — the paper's NNS with the pelvis inclination (``q_z(−yaw) ⊗ q_pelvis``) as one more
  feature and two copies of the training frames with the pelvis tilted (pitch σ 10°, roll σ 3°, the
  ``mlp-aug`` values) in its database, pruned to 1024 k-means prototypes with k = 20: a standard
  ``nns`` model file with the inclination flag, which the firmware already runs. Chosen on every
  CMU fold by nested cross-validation inside the training subjects (:mod:`.nns_recipe_cv`).
* ``nns-fit`` — ``nns-tilt`` with the prototypes' outputs fitted to its database by ridge least squares
  (:mod:`.fitted_outputs`: eq. 2 of the database frames as close to their poses as the k-means
  prototypes allow, each output at most 25° from its cluster's mean), λ chosen on held-out training
  subjects: the same ``nns`` model file, other table values.
* ``nns-motion-fit`` — ``nns-fit`` with ``nns-motion``'s motion features (Δ = 0.1 s; in the tilted
  copies the frame Δ earlier carries its frame's tilt): an ``nns`` model file with motion.
* ``mlp+nns`` — the paper's MLP and an NNS pruned to 768 k-means prototypes (k = 20), trained on the
  same frames, their outputs averaged with the MLP's weight α (``--alpha``, default 0.5) by the rule
  of :mod:`sparsepose.core.combine` (:mod:`.combination` holds the defaults): an ``mlp+nns`` model
  file (format version 4) that the firmware runs both members of; ``--motion-delta S`` gives the NNS
  member motion features.
* ``best`` — an alias of the most accurate deployable learner measured there.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from sparsepose.core.errors import SparseposeError

from . import combination
from .mixing import MIX_MAX_FRAMES
from .nns_motion import DEFAULT_DELTA_S, DEFAULT_PROTOTYPES


@dataclass(frozen=True)
class Recipe:
    """How the training frames are expanded and perturbed (all off: the paper's training).

    ``mirror``: add the left/right mirror image of every frame. ``tilt_copies``: add that many copies
    with the pelvis tilted by pitch ~ N(0, ``tilt_pitch_deg``), roll ~ N(0, ``tilt_roll_deg``).
    ``mount_deg``: σ of the fresh per-epoch sensor rotation (MLP). ``heading_deg``: σ of the
    per-epoch heading noise (MLP; the larger of this and ``TrainOptions.augment_heading_deg``).
    ``synthetic``: mix the synthetic default data into the training frames; it and every database
    passed to ``train(mix=...)`` contribute at most ``mix_max_frames`` frames (:mod:`.mixing`).
    """

    mirror: bool = False
    tilt_copies: int = 0
    tilt_pitch_deg: float = 0.0
    tilt_roll_deg: float = 0.0
    mount_deg: float = 0.0
    heading_deg: float = 0.0
    synthetic: bool = False
    mix_max_frames: int = MIX_MAX_FRAMES

    @property
    def is_plain(self) -> bool:
        return self == Recipe()

    @property
    def copies(self) -> int:
        """How many times the training frames appear after expansion."""
        return (2 if self.mirror else 1) * (1 + self.tilt_copies)


@dataclass(frozen=True)
class Learner:
    name: str
    kind: str  # the model file's (and the firmware's) kind
    help: str
    recipe: Recipe = field(default_factory=Recipe)
    #: Motion features (:mod:`.nns_motion`): the default Δ in seconds, None for none.
    motion_delta_s: float | None = None
    #: Prototypes the database is pruned to unless ``--prototypes`` says otherwise (None: unpruned).
    default_prototypes: int | None = None
    #: Neighbours unless ``--k`` says otherwise (None: train.py's defaults for the database).
    default_k: int | None = None
    #: A combination (kind ``mlp+nns``): the MLP member's default weight α; None otherwise.
    default_alpha: float | None = None
    #: Motion features only when ``--motion-delta`` is given (``motion_delta_s`` is then None).
    optional_motion: bool = False
    #: The pelvis inclination as an input feature (as ``--pelvis-inclination``).
    pelvis_inclination: bool = False
    #: Pelvis-tilted copies of the training frames in the NNS's database (``--nns-tilt-copies``).
    nns_tilt_copies: int = 0
    #: The prototypes' outputs fitted with this ridge λ (``--nns-fit-ridge``, :mod:`.fitted_outputs`).
    nns_fit_ridge: float | str | None = None


#: The augmented MLP recipe (docs/results/beyond-paper.md has the measurements behind each value).
AUGMENTED = Recipe(mirror=True, tilt_copies=1, tilt_pitch_deg=10.0, tilt_roll_deg=3.0, mount_deg=3.0)
#: Other movement data mixed in: the step that nested CV kept on every CMU fold.
MIXED = Recipe(synthetic=True)
#: The ridge λ of the fitted-output learners: chosen on held-out training subjects (beyond-paper.md
#: section 13: the nested runs chose 0.3 on every CMU fold, 1 on every Bandai-Namco style).
FIT_RIDGE = "auto"

LEARNERS: dict[str, Learner] = {
    "mlp": Learner("mlp", "mlp", "the paper's eager learner (MLP 250-100, QAT)"),
    "nns": Learner("nns", "nns", "the paper's lazy learner (k-nearest-neighbour search)"),
    "mlp-aug": Learner(
        "mlp-aug",
        "mlp",
        "MLP trained with mirroring, pelvis-tilt and sensor-mounting augmentation (a standard mlp model file)",
        AUGMENTED,
    ),
    "mlp-mix": Learner(
        "mlp-mix",
        "mlp",
        "MLP trained with the synthetic default data and any --mix databases mixed in (a standard mlp model file)",
        MIXED,
    ),
    "nns-motion": Learner(
        "nns-motion",
        "nns",
        "NNS with each sensor's rotation over the last --motion-delta seconds (default 0.1) as extra "
        "features, 1024 k-means prototypes, k = 20 (an nns model file with motion)",
        motion_delta_s=DEFAULT_DELTA_S,
        default_prototypes=DEFAULT_PROTOTYPES,
    ),
    "nns-tilt": Learner(
        "nns-tilt",
        "nns",
        "NNS with the pelvis inclination as a feature and two pelvis-tilted copies of the training frames in "
        "its database, 1024 k-means prototypes, k = 20 (an nns model file)",
        default_prototypes=DEFAULT_PROTOTYPES,
        pelvis_inclination=True,
        nns_tilt_copies=2,
    ),
    "nns-fit": Learner(
        "nns-fit",
        "nns",
        "nns-tilt with the prototypes' outputs fitted to its database by least squares, the ridge λ chosen on "
        "held-out training subjects (an nns model file)",
        default_prototypes=DEFAULT_PROTOTYPES,
        pelvis_inclination=True,
        nns_tilt_copies=2,
        nns_fit_ridge=FIT_RIDGE,
    ),
    "nns-motion-fit": Learner(
        "nns-motion-fit",
        "nns",
        "nns-fit with each sensor's rotation over the last --motion-delta seconds (default 0.1) as extra features "
        "(an nns model file with motion)",
        motion_delta_s=DEFAULT_DELTA_S,
        default_prototypes=DEFAULT_PROTOTYPES,
        pelvis_inclination=True,
        nns_tilt_copies=2,
        nns_fit_ridge=FIT_RIDGE,
    ),
    "mlp+nns": Learner(
        "mlp+nns",
        "mlp+nns",
        f"the paper's MLP and an NNS of {combination.DEFAULT_PROTOTYPES} k-means prototypes (k = "
        f"{combination.DEFAULT_K}) on the same data, outputs averaged with the MLP's weight --alpha "
        f"(default {combination.DEFAULT_ALPHA}); --motion-delta gives the NNS motion features (an mlp+nns model file)",
        default_prototypes=combination.DEFAULT_PROTOTYPES,
        default_k=combination.DEFAULT_K,
        default_alpha=combination.DEFAULT_ALPHA,
        optional_motion=True,
    ),
}
#: ``best``: the most accurate deployable learner measured on held-out subjects (docs/results/beyond-paper.md
#: section 13): ``nns-motion-fit``, its steps chosen by nested cross-validation inside the training
#: subjects — CMU leave-one-subject-out (new people) 10.11 cm (seed 1: 9.95) against 12.10 for the paper's
#: MLP, lower on every fold; Bandai-Namco 4.09 against 4.71 for the paper's full-database NNS. ``nns-fit``
#: (no motion) is better on CMU (9.82) and worse on Bandai-Namco (4.38), and limits no stream rate (a motion
#: model needs Δ·rate ≤ 8 frames).
ALIASES: dict[str, str] = {"best": "nns-motion-fit"}


def learner_names() -> tuple[str, ...]:
    """Every name ``sparsepose train`` accepts: the learners, then the aliases."""
    return tuple(LEARNERS) + tuple(ALIASES)


def resolve(name: str) -> Learner:
    """The learner of a name or alias; a clear error lists the known names."""
    learner = LEARNERS.get(ALIASES.get(name, name))
    if learner is None:
        raise SparseposeError(f"unknown learner {name!r}; learners are {', '.join(learner_names())}")
    return learner


def describe() -> str:
    """One line per learner and alias (for ``--help``)."""
    lines = [f"{n}: {lr.help}" for n, lr in LEARNERS.items()]
    lines += [f"{a}: alias of {t}" for a, t in ALIASES.items()]
    return "; ".join(lines)
