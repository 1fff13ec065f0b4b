"""A tiny, deterministic movement database of coupled limb motion, for tests and benchmarks.

Not a replacement for ``sparsepose data synth`` (the project's default data): a few lines of
gait-like kinematics where arm and leg segments swing with a shared phase, so the sensed segments
really do predict the unsensed ones, plus independent jitter the learners cannot predict.
"""

from __future__ import annotations

import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core.body import NUM_SEGMENTS, PARENTS, SEGMENT_INDEX, scaled_ends, scaled_offsets
from sparsepose.core.dataset import Dataset, Trial

_J = SEGMENT_INDEX


def _locals(phase: np.ndarray, amp: float, raise_: np.ndarray, rng: np.random.Generator) -> np.ndarray:
    """Joint angles (F, 23, 3) as (flexion y, abduction x, rotation z) radians per segment."""
    f = len(phase)
    ang = np.zeros((f, NUM_SEGMENTS, 3))
    s, c = np.sin(phase), np.cos(phase)
    for side, sign in (("Right", 1.0), ("Left", -1.0)):
        sp = sign * s
        ang[:, _J[f"{side}UpperLeg"], 0] = -0.5 * amp * sp
        ang[:, _J[f"{side}LowerLeg"], 0] = 0.6 * amp * (1 + np.sin(sign * phase + 1.0))
        ang[:, _J[f"{side}Foot"], 0] = -0.25 * amp * np.cos(sign * phase + 0.5)
        ang[:, _J[f"{side}Toe"], 0] = 0.2 * amp * np.maximum(0, sp)
        ang[:, _J[f"{side}UpperArm"], 0] = 0.4 * amp * sp
        ang[:, _J[f"{side}UpperArm"], 1] = sign * -1.2 * raise_
        ang[:, _J[f"{side}ForeArm"], 0] = -0.4 - 0.3 * amp * (1 + sp) - 0.6 * raise_
        ang[:, _J[f"{side}Hand"], 0] = 0.2 * sp
        ang[:, _J[f"{side}Shoulder"], 1] = sign * -0.15 * raise_
    for seg in ("L5", "L3", "T12", "T8"):
        ang[:, _J[seg], 0] = 0.05 * amp * c + 0.1 * raise_
        ang[:, _J[seg], 2] = 0.04 * amp * s
    ang[:, _J["Neck"], 0] = -0.1 * raise_
    ang[:, _J["Head"], 2] = 0.3 * np.sin(0.37 * phase)
    return ang + np.deg2rad(2.0) * rng.normal(size=ang.shape)


def generate(subjects: int = 3, frames_per_subject: int = 600, rate: float = 24.0, seed: int = 0) -> Dataset:
    """``subjects`` subjects with two trials each (walk-like and reach-like) of equal length."""
    rng = np.random.default_rng(seed)
    quats, trials, offsets, ends = [], [], [], []
    start = 0
    for subj in range(subjects):
        height = 1.6 + 0.3 * rng.uniform()
        offsets.append(scaled_offsets(height))
        ends.append(scaled_ends(height))
        for t_i, (name, amp) in enumerate((("walk", 1.0), ("reach", 0.4))):
            n = frames_per_subject // 2
            t = np.arange(n) / rate
            freq = rng.uniform(0.7, 1.3)
            phase = 2 * np.pi * freq * t + rng.uniform(0, 2 * np.pi)
            raise_ = (0.5 + 0.5 * np.sin(2 * np.pi * 0.11 * t + rng.uniform(0, 6))) * (1.0 if t_i else 0.3)
            ang = _locals(phase, amp * rng.uniform(0.8, 1.2), raise_, rng)
            local = qt.from_euler("yxz", ang)
            heading = np.cumsum(rng.normal(0, 0.02, size=n)) + rng.uniform(-np.pi, np.pi)
            tilt = 0.05 * np.sin(phase)[:, None] * np.array([0.0, 1.0, 0.0])
            local[:, 0] = qt.multiply(
                qt.from_axis_angle(np.broadcast_to([0, 0, 1.0], (n, 3)), heading), qt.from_rotvec(tilt)
            )
            world = np.empty_like(local)
            world[:, 0] = local[:, 0]
            for i in range(1, NUM_SEGMENTS):
                world[:, i] = qt.multiply(world[:, PARENTS[i]], local[:, i])
            quats.append(qt.normalize(world).astype(np.float32))
            trials.append(Trial(subj, f"s{subj}_{name}", name, start, start + n, "toy"))
            start += n
    return Dataset(
        quat=np.concatenate(quats),
        frame_rate=rate,
        subjects=[f"toy{i}" for i in range(subjects)],
        trials=trials,
        offsets=np.asarray(offsets, dtype=np.float32),
        ends=np.asarray(ends, dtype=np.float32),
        meta={"source": "sparsepose.core.toy"},
    )
