"""Procedural, seeded synthetic full-body motion: the default movement database (issue 2).

``generate(subjects, minutes, rate, seed)`` makes a :class:`Dataset` of the paper's protocol
(Wouda et al. 2016, Table 1): every subject performs every activity of :data:`ACTIVITIES` three
times (fewer for very small sets), each trial starting with ~1 s of N-pose calibration standing,
then a blend into the activity and back to standing. Motions are joint-angle curves — phase-based
harmonics for cyclic activities, shape-preserving keyframe splines for discrete ones — with
per-subject style and speed, per-repetition variation, correlated-but-independent upper/lower-body
noise, clamped to anatomical joint limits and composed down the tree
(``q_child = q_parent ⊗ q_joint``). The pelvis yaws in the world (heading turns), tilts (bending,
sitting, crawling, lying) and moves (integrated speed; height from ground contact and flight).

How it works, the activity table and the joint limits: docs/synthetic_data.md.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core.body import NUM_SEGMENTS, PARENTS, SEGMENT_INDEX, SEGMENTS, scaled_ends, scaled_offsets
from sparsepose.core.dataset import Dataset, Trial
from sparsepose.core.errors import SparseposeError

from . import synth_model as sm
from .synth_activities import GENERATORS, LOCOMOTION, STAND, Ctx

GENERATOR_VERSION = 1


@dataclass(frozen=True)
class Activity:
    """An activity label: its trial number (1-16) and class in the paper's Table 1."""

    trial: int
    cls: str  # "gait", "sport" or "adl"
    description: str
    seconds: float  # duration of one repetition in the default 25-minute protocol


#: Activity label -> paper trial (Table 1) and class. The evaluation's Table 3 test cases use
#: trials 1 (walk/jog/sprint), 2 (walk carrying), 12 (drink seated), 11 (tray pick up),
#: 4 (jumps/hops) and 5 (lunges/squats/jumping jacks).
ACTIVITIES: dict[str, Activity] = {
    "walk": Activity(1, "gait", "walk 10 m (twice)", 22.0),
    "jog": Activity(1, "gait", "jog 10 m", 14.0),
    "sprint": Activity(1, "gait", "sprint 10 m and walk back", 14.0),
    "walk_carry": Activity(2, "gait", "walk with a glass of water (dominant, other, both hands)", 30.0),
    "walk_slow": Activity(3, "gait", "walk slowly 10 m", 20.0),
    "walk_backwards": Activity(3, "gait", "walk backwards 10 m", 18.0),
    "side_steps": Activity(3, "gait", "side-step six steps left and right", 14.0),
    "jumps": Activity(4, "sport", "two-legged jumps and jumps up", 16.0),
    "hops": Activity(4, "sport", "hops on one leg (left/right)", 14.0),
    "lunges": Activity(5, "sport", "lunges left/right", 18.0),
    "squats": Activity(5, "sport", "squats", 16.0),
    "jumping_jacks": Activity(5, "sport", "jumping jacks", 12.0),
    "sit_ups": Activity(6, "sport", "sit-ups and side sit-ups (incl. lying down and getting up)", 30.0),
    "kicks": Activity(7, "sport", "kick a ball left/right", 18.0),
    "throws": Activity(8, "sport", "throw a ball left/right", 18.0),
    "crawling": Activity(9, "sport", "crawling six steps (incl. getting down and up)", 20.0),
    "sit_stand": Activity(10, "adl", "take a magazine, sit down, read, stand up, put it away", 32.0),
    "pick_up": Activity(11, "adl", "take a tray, walk, put it on the floor, pick it up", 26.0),
    "drink_seated": Activity(12, "adl", "take a glass, fill it, drink it seated", 30.0),
    "coat": Activity(13, "adl", "put on a coat and take it off", 30.0),
    "arm_exercises": Activity(14, "adl", "comb hair, scratch back, touch toes, arm circles", 30.0),
    "kneeling": Activity(15, "adl", "kneel down and tie shoelaces (left/right)", 24.0),
    "stairs": Activity(16, "adl", "ascend and descend stairs", 28.0),
}
assert set(ACTIVITIES) == set(GENERATORS)

#: Paper trial number -> its activity labels.
PAPER_TRIALS: dict[int, tuple[str, ...]] = {
    t: tuple(a for a, info in ACTIVITIES.items() if info.trial == t)
    for t in sorted({i.trial for i in ACTIVITIES.values()})
}
HEIGHT_RANGE_M = (1.55, 1.95)
CALIBRATION_S = 1.0


def activity_trial(activity: str) -> int:
    """The paper trial number (1-16) of an activity label."""
    if activity not in ACTIVITIES:
        raise SparseposeError(f"unknown activity {activity!r}; activities are: {', '.join(ACTIVITIES)}")
    return ACTIVITIES[activity].trial


def activity_class(activity: str) -> str:
    if activity not in ACTIVITIES:
        raise SparseposeError(f"unknown activity {activity!r}; activities are: {', '.join(ACTIVITIES)}")
    return ACTIVITIES[activity].cls


# -- subjects ---------------------------------------------------------------------------------------------
@dataclass
class Subject:
    name: str
    height: float
    offsets: np.ndarray  # (23, 3)
    ends: np.ndarray  # (23, 3)
    tempo: float
    stride: float
    dominant: str
    style_offset: np.ndarray  # (C,) degrees added to every activity frame
    style_gain: np.ndarray  # (C,) gain on the deviation from standing
    npose_ch: np.ndarray  # (C,) the subject's calibration posture (small deviations from the N-pose)
    noise_scale: float


def _mirror_pairs() -> list[tuple[int, int]]:
    pairs = []
    for i, s in enumerate(SEGMENTS):
        if s.startswith("Right"):
            pairs.append((i, SEGMENT_INDEX["Left" + s[5:]]))
    return pairs


def make_subject(rng: np.random.Generator, index: int) -> Subject:
    height = float(rng.uniform(*HEIGHT_RANGE_M))
    prop = np.clip(1.0 + 0.04 * rng.standard_normal(NUM_SEGMENTS), 0.9, 1.1)
    for r, l in _mirror_pairs():  # left-right symmetric proportions
        prop[l] = prop[r] = 0.5 * (prop[l] + prop[r])
    offsets = scaled_offsets(height, prop)
    ends = scaled_ends(height) * prop[:, None]
    style_offset = np.zeros(sm.C)
    style_offset[: sm.NJ] = rng.normal(0.0, 2.0, sm.NJ)
    style_offset[sm.CH_PITCH] = rng.normal(0.0, 2.0)
    gain = np.ones(sm.C)
    gain[: sm.NJ + 3] = np.clip(rng.normal(1.0, 0.05, sm.NJ + 3), 0.9, 1.1)
    npose = np.zeros(sm.C)
    npose[: sm.NJ] = rng.normal(0.0, 0.8, sm.NJ)
    npose[sm.CH_PITCH] = rng.normal(0.0, 1.0)
    return Subject(
        name=f"synth{index + 1:02d}",
        height=height,
        offsets=offsets,
        ends=ends,
        tempo=float(rng.uniform(0.88, 1.12)),
        stride=float(rng.uniform(0.9, 1.1) * np.sqrt(height / 1.77)),
        dominant="R" if rng.random() < 0.85 else "L",
        style_offset=style_offset,
        style_gain=gain,
        npose_ch=npose,
        noise_scale=float(rng.uniform(0.8, 1.25)),
    )


# -- noise amplitudes (degrees) per joint type -------------------------------------------------------------
_NOISE_DEG = {"spine": 1.2, "neck": 3.0, "head": 3.0, "clav": 2.0, "shoulder": 6.0, "elbow": 6.0, "wrist": 6.0,
              "hip": 3.0, "knee": 3.0, "ankle": 3.0, "toe": 2.5}  # fmt: skip
_DOF_SCALE = {"knee": (1.0, 0.3, 0.5), "toe": (1.0, 0.3, 0.3), "elbow": (1.0, 0.4, 1.0)}
NOISE_AMP = np.zeros(sm.C)
for _j, _t in enumerate(sm.JOINT_TYPES):
    NOISE_AMP[3 * _j : 3 * _j + 3] = _NOISE_DEG[_t] * np.array(_DOF_SCALE.get(_t, (1.0, 0.7, 0.7)))
NOISE_AMP[[sm.CH_PITCH, sm.CH_ROLL, sm.CH_YAW]] = (1.5, 1.2, 2.0)

_LO = sm.ANAT_LIMITS[..., 0].reshape(-1)
_HI = sm.ANAT_LIMITS[..., 1].reshape(-1)
# Ground contact points: (segment, point in the segment frame at the reference height, metres).
_CONTACTS = [
    ("RightFoot", (-0.05, 0.0, -0.07)), ("LeftFoot", (-0.05, 0.0, -0.07)),
    ("RightToe", (0.0, 0.0, 0.0)), ("LeftToe", (0.0, 0.0, 0.0)),
    ("RightToe", (0.06, 0.0, 0.0)), ("LeftToe", (0.06, 0.0, 0.0)),
    ("RightLowerLeg", (0.05, 0.0, 0.0)), ("LeftLowerLeg", (0.05, 0.0, 0.0)),
    ("RightHand", (0.0, 0.0, -0.18)), ("LeftHand", (0.0, 0.0, -0.18)),
    ("Pelvis", (-0.10, 0.0, 0.0)), ("Pelvis", (-0.03, 0.0, -0.10)),
    ("T8", (-0.10, 0.0, 0.05)), ("Head", (-0.10, 0.0, 0.10)),
]  # fmt: skip
_CONTACT_SEG = np.array([SEGMENT_INDEX[s] for s, _ in _CONTACTS])
_CONTACT_PT = np.array([p for _, p in _CONTACTS]) / 1.77


def _zrot(q: np.ndarray, v: np.ndarray) -> np.ndarray:
    """z component of rotating the constant vector ``v`` (3,) by component-first quaternions (4, n)."""
    w, x, y, z = q
    return 2 * (x * z - w * y) * v[..., 0] + 2 * (y * z + w * x) * v[..., 1] + (1 - 2 * (x * x + y * y)) * v[..., 2]


def _yxz_quat(a: np.ndarray) -> np.ndarray:
    """Intrinsic y-x-z Euler angles (..., 3) radians -> quaternions, component first: (4, ...)."""
    h = 0.5 * a
    cy, sy = np.cos(h[..., 0]), np.sin(h[..., 0])
    cx, sx = np.cos(h[..., 1]), np.sin(h[..., 1])
    cz, sz = np.cos(h[..., 2]), np.sin(h[..., 2])
    pw, px, py, pz = cy * cx, cy * sx, sy * cx, -sy * sx  # q_y ⊗ q_x
    return np.stack([pw * cz - pz * sz, px * cz + py * sz, py * cz - px * sz, pw * sz + pz * cz])


def _mul(a: np.ndarray, b: np.ndarray, out: np.ndarray) -> None:
    """Hamilton product of component-first quaternions (4, n) into ``out`` (4, n)."""
    aw, ax, ay, az = a
    bw, bx, by, bz = b
    out[0] = aw * bw - ax * bx - ay * by - az * bz
    out[1] = aw * bx + ax * bw + ay * bz - az * by
    out[2] = aw * by - ax * bz + ay * bw + az * bx
    out[3] = aw * bz + ax * by - ay * bx + az * bw


def _angles_to_quat(x: np.ndarray, heading: np.ndarray) -> np.ndarray:
    """Channels (n, C) and world heading (n,) radians -> global orientations, component first (4, 23, n)."""
    n = x.shape[0]
    ja = x[:, : sm.NJ].reshape(n, -1, 3) * sm.ANAT_SIGN  # joint_angles convention, degrees
    raw = np.where(sm.LEFT_JOINT[:, None], ja * np.array([1.0, -1.0, -1.0]), ja)
    # float32 from here on (the output precision): halves the cost of the trig and the products.
    qj = _yxz_quat(np.deg2rad(raw).transpose(1, 0, 2).astype(np.float32))  # (4, 22, n)
    pel = np.stack([heading + np.deg2rad(x[:, sm.CH_YAW]), np.deg2rad(x[:, sm.CH_PITCH]),
                    np.deg2rad(x[:, sm.CH_ROLL])], axis=-1)  # fmt: skip
    g = np.empty((4, NUM_SEGMENTS, n), dtype=np.float32)
    g[:, 0] = np.moveaxis(qt.from_euler("zyx", pel), -1, 0)
    for i in range(1, NUM_SEGMENTS):
        _mul(g[:, PARENTS[i]], qj[:, i - 1], g[:, i])
    return g


def _ground_height(g: np.ndarray, offsets: np.ndarray, height: float) -> np.ndarray:
    """Lowest contact point's height relative to the pelvis origin (n,); ``g`` is (4, 23, n)."""
    n = g.shape[2]
    pz = np.zeros((NUM_SEGMENTS, n))
    for i in range(1, NUM_SEGMENTS):
        p = PARENTS[i]
        pz[i] = pz[p] + _zrot(g[:, p], offsets[i])
    pts = _CONTACT_PT * height
    cz = np.stack([pz[s] + _zrot(g[:, s], pts[k]) for k, s in enumerate(_CONTACT_SEG)])
    return cz.min(axis=0)


def _heading(rng: np.random.Generator, x: np.ndarray, rate: float, locomotion: bool) -> np.ndarray:
    """World heading (radians): a random start, slow drift, and U-turns every ~10 m when travelling."""
    n = x.shape[0]
    h = rng.uniform(-np.pi, np.pi) + np.deg2rad(8.0) * sm.smooth_noise(rng, n, 1, rate, 3.0)[:, 0]
    if locomotion and n:
        dist = np.cumsum(np.hypot(x[:, sm.CH_VF], x[:, sm.CH_VS])) / rate
        u = dist / rng.uniform(8.0, 11.0)
        frac = u - np.floor(u)
        g = np.floor(u) + sm.smoothstep((frac - 0.82) / 0.18)
        h = h + rng.choice([-1.0, 1.0]) * np.pi * g
    return h


def make_trial(sub: Subject, activity: str, rep: int, n: int, rate: float, seed: tuple) -> tuple:
    """One trial of ``n`` frames: (quat float32 (n, 23, 4), pelvis position float32 (n, 3))."""
    rng = np.random.default_rng(seed)
    c = int(min(round(CALIBRATION_S * rate * rng.uniform(0.9, 1.2)), n // 4))
    m = n - c
    ctx = Ctx(rng=rng, rate=rate, tempo=sub.tempo, stride=sub.stride, style_rng_seed=seed[:2] + (7,),
              rep=rep, dominant=sub.dominant, stand=STAND)  # fmt: skip
    x = GENERATORS[activity](ctx, m) if m > 0 else np.zeros((0, sm.C))
    x = x[:m]
    if len(x) < m:  # generators fill exactly; pad defensively with the last frame
        x = np.concatenate([x, np.repeat(x[-1:] if len(x) else STAND[None], m - len(x), axis=0)])
    # Per-subject style and noise (two bands), then the blend out of the calibration pose.
    x = STAND + sub.style_gain * (x - STAND) + sub.style_offset
    amp = NOISE_AMP * sub.noise_scale
    x[:, : sm.NJ + 3] += amp[: sm.NJ + 3] * (
        sm.smooth_noise(rng, m, sm.NJ + 3, rate, 1.2) + 0.35 * sm.smooth_noise(rng, m, sm.NJ + 3, rate, 0.3)
    )
    calib = sub.npose_ch + np.zeros((c, sm.C))
    calib[:, : sm.NJ + 3] += 0.3 * sm.smooth_noise(rng, c, sm.NJ + 3, rate, 1.0)
    if m:
        k = min(int(0.7 * rate), m // 3)
        x = sm.ramp(x, calib[-1] if c else sub.npose_ch, k, 0)
    x = np.concatenate([calib, x])
    x[:, : sm.NJ] = np.clip(x[:, : sm.NJ], _LO, _HI)
    x[:, sm.CH_LIFT] = np.maximum(x[:, sm.CH_LIFT], 0.0)
    # Orientations, then the pelvis path: heading-frame velocity integrated, height from contact.
    heading = _heading(rng, x, rate, activity in LOCOMOTION)
    g = _angles_to_quat(x, heading)
    ground = _ground_height(g, sub.offsets, sub.height)
    pos = np.empty((n, 3))
    ch, sh = np.cos(heading), np.sin(heading)
    vx = ch * x[:, sm.CH_VF] - sh * x[:, sm.CH_VS]
    vy = sh * x[:, sm.CH_VF] + ch * x[:, sm.CH_VS]
    start = rng.uniform(-1.0, 1.0, 2)
    pos[:, 0] = start[0] + np.cumsum(vx) / rate
    pos[:, 1] = start[1] + np.cumsum(vy) / rate
    pos[:, 2] = -ground + x[:, sm.CH_LIFT] + np.cumsum(x[:, sm.CH_VU]) / rate
    g /= np.sqrt((g * g).sum(axis=0, keepdims=True))
    q = np.ascontiguousarray(g.transpose(2, 1, 0), dtype=np.float32)
    return q, pos.astype(np.float32)


def npose_orientations(sub: Subject) -> np.ndarray:
    """(23, 4) the subject's calibration posture at zero heading."""
    return _angles_to_quat(sub.npose_ch[None], np.zeros(1))[:, :, 0].T


def _plan(rng: np.random.Generator, frames: int, reps: int) -> list[tuple[str, int, int]]:
    """The trial list of one subject: (activity, repetition, frames), in paper-trial order."""
    order = []
    for t in sorted(PAPER_TRIALS):
        for r in range(reps):
            for a in PAPER_TRIALS[t]:
                order.append((a, r))
    w = np.array([ACTIVITIES[a].seconds for a, _ in order]) * rng.uniform(0.8, 1.25, len(order))
    edges = np.round(np.concatenate([[0.0], np.cumsum(w)]) / w.sum() * frames).astype(np.int64)
    return [(a, r, int(edges[i + 1] - edges[i])) for i, (a, r) in enumerate(order)]


def _reps_for(minutes: float) -> int:
    return int(np.clip(np.ceil(minutes / 2.0), 1, 3))


def generate(
    subjects: int = 6, minutes: float = 25.0, rate: float = 240.0, seed: int = 0, progress: bool = False
) -> Dataset:
    """The synthetic movement database: ``subjects`` × ``minutes`` per subject at ``rate`` Hz."""
    if isinstance(subjects, bool) or not isinstance(subjects, (int, np.integer)) or subjects < 1:
        raise SparseposeError(f"number of subjects must be an integer >= 1, not {subjects!r}")
    for name, v in (("minutes", minutes), ("rate", rate)):
        if not isinstance(v, (int, float, np.integer, np.floating)) or not np.isfinite(v) or v <= 0:
            raise SparseposeError(f"{name} must be a positive number, not {v!r}")
    per_subject = int(round(minutes * 60.0 * rate))
    n_act = len(ACTIVITIES) * _reps_for(minutes)
    if per_subject < 2 * n_act:
        raise SparseposeError(
            f"{minutes:g} min at {rate:g} Hz is {per_subject} frames per subject, too few for "
            f"{n_act} trials; use more minutes or a higher rate"
        )
    reps = _reps_for(minutes)
    subs = [make_subject(np.random.default_rng([seed, s, 1]), s) for s in range(subjects)]
    plans = [_plan(np.random.default_rng([seed, s, 2]), per_subject, reps) for s in range(subjects)]
    total = per_subject * subjects
    quat = np.empty((total, NUM_SEGMENTS, 4), dtype=np.float32)
    position = np.empty((total, 3), dtype=np.float32)
    trials: list[Trial] = []
    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=total, unit="frame", unit_scale=True, desc="synth", leave=False)
    start = 0
    for s, (sub, plan) in enumerate(zip(subs, plans, strict=True)):
        for i, (act, rep, n) in enumerate(plan):
            q, p = make_trial(sub, act, rep, n, rate, (seed, s, 100 + i))
            quat[start : start + n] = q
            position[start : start + n] = p
            info = ACTIVITIES[act]
            trials.append(Trial(s, f"{sub.name}_t{info.trial:02d}_{act}_{rep + 1}", act, start, start + n,
                                "synth"))  # fmt: skip
            start += n
            if bar is not None:
                bar.update(n)
    if bar is not None:
        bar.close()
    meta = {
        "source": "synth",
        "generator_version": GENERATOR_VERSION,
        "seed": int(seed),
        "minutes_per_subject": float(minutes),
        "heights_m": [round(s.height, 4) for s in subs],
        "dominant": [s.dominant for s in subs],
        "activities": {a: {"trial": i.trial, "class": i.cls} for a, i in ACTIVITIES.items()},
        "calibration_s": CALIBRATION_S,
    }
    return Dataset(
        quat=quat,
        frame_rate=float(rate),
        subjects=[s.name for s in subs],
        trials=trials,
        offsets=np.array([s.offsets for s in subs], dtype=np.float32),
        ends=np.array([s.ends for s in subs], dtype=np.float32),
        position=position,
        npose=np.array([npose_orientations(s) for s in subs], dtype=np.float32),
        meta=meta,
    )
