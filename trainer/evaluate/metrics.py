"""Error metrics of the paper (section 2.6) plus jitter and the error distribution.

All metrics compare an *estimated* and a *true* full-body pose, both given as pelvis-relative
segment orientations (..., 23, 4) (pelvis = identity):

* joint position error: Euclidean distance (cm) between the joints placed by forward kinematics
  from the pelvis with the test subject's own segment offsets (:func:`kinematics.joint_positions`);
  reported per joint (the 22 Xsens joints, i.e. the proximal ends of segments 1..22) and as the
  mean over those 22 joints; the 5 leaf end points (head top, hands, toes) are reported beside;
* joint angle error: absolute difference (deg), wrapped to [-180, 180], of the anatomical joint
  angles (:func:`kinematics.joint_angles`) per joint and axis; the mean over all joints and axes
  and the flexion/extension mean (the paper's Fig. 8);
* jitter: mean magnitude of the third finite difference of joint positions (m/s³) within each trial,
  for the estimate and the truth;
* error distribution: histogram of the per-frame mean joint position error in 3 cm bins (Fig. 9).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core.body import JOINTS, LEAVES, NUM_SEGMENTS, SEGMENTS
from sparsepose.core.errors import SparseposeError
from sparsepose.core.kinematics import ANGLE_AXES, joint_angles, joint_positions

#: Names of the leaf end points FK appends after the 23 joint positions.
END_POINTS: tuple[str, ...] = tuple(f"{SEGMENTS[i]}End" for i in LEAVES)
HISTOGRAM_BIN_CM = 3.0


def _check_pose(q: np.ndarray, what: str) -> np.ndarray:
    q = np.asarray(q, dtype=np.float64)
    if q.ndim < 2 or q.shape[-2:] != (NUM_SEGMENTS, 4):
        raise SparseposeError(f"{what} has shape {q.shape}, expected (..., {NUM_SEGMENTS}, 4)")
    return q


def wrap_deg(a: np.ndarray) -> np.ndarray:
    """Wrap angles in degrees to [-180, 180)."""
    return (np.asarray(a, dtype=np.float64) + 180.0) % 360.0 - 180.0


def quaternion_angle_deg(a: np.ndarray, b: np.ndarray) -> np.ndarray:
    """Shortest rotation angle (deg) between two orientations, double-cover aware (same shape[:-1])."""
    return np.rad2deg(qt.angle_between(qt.normalize(np.asarray(a, float)), qt.normalize(np.asarray(b, float))))


def positions(rel: np.ndarray, offsets: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """FK from the pelvis: (N, 23 + 5, 3) metres; row 0 is the pelvis origin, rows 1..22 the joints."""
    return joint_positions(_check_pose(rel, "pose"), offsets, ends)


def joint_position_errors(est: np.ndarray, true: np.ndarray, offsets: np.ndarray, ends: np.ndarray) -> np.ndarray:
    """Per-frame Euclidean errors (N, 22 + 5) in metres: the 22 joints, then the 5 end points.

    ``offsets``/``ends``: (23, 3) for one subject or (N, 23, 3) per frame.
    """
    pe = positions(est, offsets, ends)
    pt = positions(true, offsets, ends)
    return np.linalg.norm(pe - pt, axis=-1)[..., 1:]


def joint_angle_errors(est: np.ndarray, true: np.ndarray) -> np.ndarray:
    """Per-frame absolute joint angle differences (N, 22, 3) in degrees, wrapped to [0, 180]."""
    ae = np.rad2deg(joint_angles(_check_pose(est, "estimated pose")))
    at = np.rad2deg(joint_angles(_check_pose(true, "true pose")))
    return np.abs(wrap_deg(ae - at))


def third_difference(p: np.ndarray, frame_rate: float) -> np.ndarray:
    """Jerk estimate (F-3, ...) of a position sequence (F, ..., 3): third finite difference × rate³."""
    p = np.asarray(p, dtype=np.float64)
    if p.shape[0] < 4:
        return np.zeros((0,) + p.shape[1:-1])
    d3 = p[3:] - 3.0 * p[2:-1] + 3.0 * p[1:-2] - p[:-3]
    return np.linalg.norm(d3, axis=-1) * frame_rate**3


def error_histogram(values_cm: np.ndarray, bin_cm: float = HISTOGRAM_BIN_CM) -> dict:
    """Counts of values in ``bin_cm`` bins from 0 (the last bin ends past the largest value)."""
    v = np.asarray(values_cm, dtype=np.float64).ravel()
    top = max(float(v.max()) if v.size else 0.0, bin_cm)
    edges = np.arange(0.0, top + bin_cm, bin_cm)
    if edges[-1] <= top:
        edges = np.append(edges, edges[-1] + bin_cm)
    counts, _ = np.histogram(v, bins=edges)
    return {"bin_cm": bin_cm, "edges_cm": [round(float(e), 6) for e in edges], "counts": counts.tolist()}


@dataclass
class PoseErrors:
    """Per-frame errors of one evaluation; ``segments`` are (start, stop) ranges of contiguous trials."""

    position_m: np.ndarray  # (N, 27): 22 joints + 5 end points
    angle_deg: np.ndarray  # (N, 22, 3)
    jerk_estimate: list[np.ndarray]  # per trial (F-3, 22)
    jerk_truth: list[np.ndarray]
    frame_rate: float

    @property
    def frames(self) -> int:
        return int(self.position_m.shape[0])

    def frame_position_error_cm(self) -> np.ndarray:
        """Mean over the 22 joints of each frame's joint position error (cm): (N,)."""
        return 100.0 * self.position_m[:, : len(JOINTS)].mean(axis=1)

    def frame_angle_error_deg(self) -> np.ndarray:
        return self.angle_deg.mean(axis=(1, 2))

    def position_summary(self) -> dict:
        cm = 100.0 * self.position_m
        joints = cm[:, : len(JOINTS)]
        per_frame = joints.mean(axis=1)
        return {
            "mean": float(joints.mean()),
            "std_over_frames": float(per_frame.std()),
            "median_over_frames": float(np.median(per_frame)),
            "per_joint": {j: float(v) for j, v in zip(JOINTS, joints.mean(axis=0), strict=True)},
            "end_points": {e: float(v) for e, v in zip(END_POINTS, cm[:, len(JOINTS) :].mean(axis=0), strict=True)},
        }

    def angle_summary(self) -> dict:
        per_joint_axis = self.angle_deg.mean(axis=0)  # (22, 3)
        return {
            "mean": float(self.angle_deg.mean()),
            "flexion_extension_mean": float(per_joint_axis[:, 0].mean()),
            "per_axis": {a: float(v) for a, v in zip(ANGLE_AXES, per_joint_axis.mean(axis=0), strict=True)},
            "per_joint": {
                j: {**{a: float(v) for a, v in zip(ANGLE_AXES, row, strict=True)}, "mean": float(row.mean())}
                for j, row in zip(JOINTS, per_joint_axis, strict=True)
            },
        }

    def jitter_summary(self) -> dict:
        est = np.concatenate([j.ravel() for j in self.jerk_estimate]) if self.jerk_estimate else np.zeros(0)
        tru = np.concatenate([j.ravel() for j in self.jerk_truth]) if self.jerk_truth else np.zeros(0)
        e = float(est.mean()) if est.size else 0.0
        t = float(tru.mean()) if tru.size else 0.0
        return {
            "estimate_m_s3": e,
            "truth_m_s3": t,
            "ratio": e / t if t > 0 else None,
            "per_trial_estimate_m_s3": [float(j.mean()) if j.size else 0.0 for j in self.jerk_estimate],
        }

    def summary(self) -> dict:
        """The JSON block shared by ``sparsepose eval`` and every experiment's results.json."""
        return {
            "frames": self.frames,
            "joint_position_error_cm": self.position_summary(),
            "joint_angle_error_deg": self.angle_summary(),
            "jitter": self.jitter_summary(),
            "error_distribution": error_histogram(self.frame_position_error_cm()),
        }


def compare(
    est: np.ndarray,
    true: np.ndarray,
    offsets: np.ndarray,
    ends: np.ndarray,
    frame_rate: float,
    segments: list[tuple[int, int]] | None = None,
) -> PoseErrors:
    """All per-frame errors of an estimate against the truth (both (N, 23, 4) pelvis-relative).

    ``offsets``/``ends``: (23, 3) or per frame (N, 23, 3); ``segments``: the contiguous trials
    as (start, stop) ranges for jitter (default: one trial of all frames).
    """
    est = _check_pose(est, "estimated pose")
    true = _check_pose(true, "true pose")
    if est.shape != true.shape:
        raise SparseposeError(f"estimate has shape {est.shape} but the truth has {true.shape}")
    n = est.shape[0]
    if segments is None:
        segments = [(0, n)]
    pe = positions(est, offsets, ends)
    pt = positions(true, offsets, ends)
    pos_err = np.linalg.norm(pe - pt, axis=-1)[:, 1:]
    ang_err = joint_angle_errors(est, true)
    joints = slice(1, len(JOINTS) + 1)
    jerk_e = [third_difference(pe[a:b, joints], frame_rate) for a, b in segments]
    jerk_t = [third_difference(pt[a:b, joints], frame_rate) for a, b in segments]
    return PoseErrors(pos_err, ang_err, jerk_e, jerk_t, float(frame_rate))


def concat_errors(parts: list[PoseErrors]) -> PoseErrors:
    """Pool the frames of several evaluations (e.g. all leave-one-subject-out folds)."""
    if not parts:
        raise SparseposeError("no evaluations to pool")
    return PoseErrors(
        np.concatenate([p.position_m for p in parts]),
        np.concatenate([p.angle_deg for p in parts]),
        [j for p in parts for j in p.jerk_estimate],
        [j for p in parts for j in p.jerk_truth],
        parts[0].frame_rate,
    )
