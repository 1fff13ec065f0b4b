"""Skeleton drawings (matplotlib, Agg): one dataset frame, or several poses side by side.

Colours follow the paper's Figure 2: the left side red, the right side blue, the midline black;
joints are black dots. Positions are (23 + 5, 3) arrays from ``kinematics.joint_positions`` with the
leaf ends appended (order ``body.LEAVES``).
"""

from __future__ import annotations

from collections.abc import Sequence
from pathlib import Path

import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core.body import LEAVES, NUM_SEGMENTS, PARENTS, SEGMENTS
from sparsepose.core.errors import SparseposeError
from sparsepose.core.fileio import atomic_path, check_writable
from sparsepose.core.kinematics import joint_positions

LEFT_COLOUR = "#d62728"
RIGHT_COLOUR = "#1f5fbf"
MID_COLOUR = "#222222"
#: Bones as (from, to) point indices into a (28, 3) position array, with their colour.
BONES: tuple[tuple[int, int, str], ...] = tuple(
    [(PARENTS[i], i, SEGMENTS[i]) for i in range(1, NUM_SEGMENTS)]
    + [(leaf, NUM_SEGMENTS + k, SEGMENTS[leaf]) for k, leaf in enumerate(LEAVES)]
)
# view name -> (horizontal axis, vertical axis, horizontal sign, label)
_VIEWS = {
    "front": (1, 2, 1.0, "front (y → subject's left)"),
    "side": (0, 2, 1.0, "right side (x → forward)"),
    "top": (0, 1, 1.0, "top (x forward, y left)"),
}


FORMATS = ("png", "pdf", "svg", "jpg", "jpeg")


def _check_out(out: Path | str, overwrite: bool) -> Path:
    out = Path(out)
    fmt = out.suffix.lstrip(".").lower()
    if fmt not in FORMATS:
        raise SparseposeError(
            f"{out}: cannot draw to a {out.suffix or 'suffix-less'} file; use one of "
            f"{', '.join('.' + f for f in FORMATS)}"
        )
    check_writable(out, overwrite)
    return out


def _colour(name: str) -> str:
    if name.startswith("Left"):
        return LEFT_COLOUR
    if name.startswith("Right"):
        return RIGHT_COLOUR
    return MID_COLOUR


def _pyplot():
    import matplotlib

    matplotlib.use("Agg", force=True)
    import matplotlib.pyplot as plt

    return plt


def _check_positions(p: np.ndarray) -> np.ndarray:
    p = np.asarray(p, dtype=float)
    if p.ndim != 2 or p.shape[1] != 3 or p.shape[0] not in (NUM_SEGMENTS, NUM_SEGMENTS + len(LEAVES)):
        raise SparseposeError(
            f"joint positions must be ({NUM_SEGMENTS} or {NUM_SEGMENTS + len(LEAVES)}, 3), not {p.shape}"
        )
    return p


def _draw_2d(ax, p: np.ndarray, view: str, lims: tuple, ground: float | None = None, alpha: float = 1.0,
             linestyle: str = "-") -> None:  # fmt: skip
    h, v, sign, label = _VIEWS[view]
    for a, b, name in BONES:
        if b >= len(p):
            continue
        ax.plot([sign * p[a, h], sign * p[b, h]], [p[a, v], p[b, v]], color=_colour(name), lw=2.2,
                alpha=alpha, ls=linestyle, solid_capstyle="round")  # fmt: skip
    ax.scatter(sign * p[:NUM_SEGMENTS, h], p[:NUM_SEGMENTS, v], s=9, c="black", zorder=3, alpha=alpha)
    if ground is not None and view != "top":
        ax.axhline(ground, color="#999999", lw=0.8, zorder=0)
    ax.set_xlim(*lims[0])
    ax.set_ylim(*lims[1])
    ax.set_aspect("equal")
    ax.set_title(label, fontsize=8)
    ax.tick_params(labelsize=6)


def _draw_3d(ax, p: np.ndarray, centre: np.ndarray, half: float, ground: float | None) -> None:
    for a, b, name in BONES:
        if b >= len(p):
            continue
        ax.plot([p[a, 0], p[b, 0]], [p[a, 1], p[b, 1]], [p[a, 2], p[b, 2]], color=_colour(name), lw=2.0)
    ax.scatter(p[:NUM_SEGMENTS, 0], p[:NUM_SEGMENTS, 1], p[:NUM_SEGMENTS, 2], s=8, c="black", depthshade=False)
    ax.set_xlim(centre[0] - half, centre[0] + half)
    ax.set_ylim(centre[1] - half, centre[1] + half)
    ax.set_zlim(centre[2] - half, centre[2] + half)
    if ground is not None:
        gx = np.array([centre[0] - half, centre[0] + half])
        gy = np.array([centre[1] - half, centre[1] + half])
        xx, yy = np.meshgrid(gx, gy)
        ax.plot_surface(xx, yy, np.full_like(xx, ground), color="#dddddd", alpha=0.3)
    ax.set_box_aspect((1, 1, 1))
    ax.view_init(elev=15, azim=-60)
    ax.set_xlabel("x", fontsize=7)
    ax.set_ylabel("y", fontsize=7)
    ax.set_zlabel("z", fontsize=7)
    ax.tick_params(labelsize=5)
    ax.set_title("3-D", fontsize=8)


def _limits(points: list[np.ndarray], view: str, margin: float = 0.15) -> tuple:
    h, v, sign, _ = _VIEWS[view]
    allp = np.concatenate(points)
    hh, vv = sign * allp[:, h], allp[:, v]
    half = 0.5 * max(hh.max() - hh.min(), vv.max() - vv.min()) + margin
    ch, cv = 0.5 * (hh.max() + hh.min()), 0.5 * (vv.max() + vv.min())
    return (ch - half, ch + half), (cv - half, cv + half)


def frame_positions(ds, frame: int) -> tuple[np.ndarray, int]:
    """World-height joint positions of one frame in the body's heading frame, and its subject."""
    q = np.asarray(ds.quat[frame], dtype=float)
    subject = int(ds.frame_subject()[frame])
    subject = max(subject, 0)
    # Remove the pelvis heading so the front/side views look at the body from the front/side.
    yaw = qt.heading(q[0])
    qz = qt.from_axis_angle(np.array([0.0, 0.0, 1.0]), np.array(-yaw))
    q = qt.multiply(qz[None], q)
    p = joint_positions(q, ds.offsets[subject], ds.ends[subject])
    height = float(np.asarray(ds.position[frame])[2]) if ds.position is not None else 0.0
    return p + np.array([0.0, 0.0, height]), subject


def draw_frame(ds, frame: int, out: Path | str, overwrite: bool = False) -> Path:
    """Draw frame ``frame`` of a dataset: front, side and 3-D views; refuses to overwrite by default."""
    if not isinstance(frame, (int, np.integer)) or isinstance(frame, bool):
        raise SparseposeError(f"frame must be an integer, not {frame!r}")
    if not 0 <= frame < ds.frames:
        raise SparseposeError(f"frame {frame} is out of range; the dataset has frames 0..{ds.frames - 1}")
    out = _check_out(out, overwrite)
    p, subject = frame_positions(ds, int(frame))
    trial = next((t for t in ds.trials if t.start <= frame < t.stop), None)
    title = f"frame {frame}  subject {ds.subjects[subject]}"
    if trial is not None:
        title += f"  trial {trial.name}  ({trial.activity}, t = {(frame - trial.start) / ds.frame_rate:.2f} s)"
    ground = 0.0 if ds.position is not None and np.any(np.asarray(ds.position[frame]) != 0) else None
    plt = _pyplot()
    fig = plt.figure(figsize=(11, 4.4))
    for k, view in enumerate(("front", "side")):
        ax = fig.add_subplot(1, 3, k + 1)
        near = ground is not None and p[:, 2].min() - ground < 0.4
        pts = [p, np.array([[p[:, 0].mean(), p[:, 1].mean(), ground]])] if near else [p]
        _draw_2d(ax, p, view, _limits(pts, view), ground=ground)
    ax3 = fig.add_subplot(1, 3, 3, projection="3d")
    centre = 0.5 * (p.max(axis=0) + p.min(axis=0))
    half = 0.5 * float(np.max(p.max(axis=0) - p.min(axis=0))) + 0.1
    _draw_3d(ax3, p, centre, half, ground)
    fig.suptitle(title, fontsize=9)
    fig.tight_layout()
    return _save(fig, out, overwrite, plt)


def draw_poses(
    poses: Sequence[np.ndarray],
    titles: Sequence[str] | None = None,
    out: Path | str = "poses.png",
    overwrite: bool = True,
    views: Sequence[str] = ("front", "side"),
) -> Path:
    """Several skeletons side by side (one column each, one row per view), on shared axes.

    ``poses``: (23 or 28, 3) position arrays in a common frame (e.g. the pelvis frame from
    ``joint_positions`` of pelvis-relative orientations), e.g. ``[true, estimated]``.
    """
    poses = [_check_positions(p) for p in poses]
    if not poses:
        raise SparseposeError("nothing to draw: no poses given")
    if titles is not None and len(titles) != len(poses):
        raise SparseposeError(f"{len(titles)} titles for {len(poses)} poses")
    for v in views:
        if v not in _VIEWS:
            raise SparseposeError(f"unknown view {v!r}; views are: {', '.join(_VIEWS)}")
    out = _check_out(out, overwrite)
    plt = _pyplot()
    fig, axes = plt.subplots(len(views), len(poses), figsize=(2.6 * len(poses) + 0.4, 3.3 * len(views)),
                             squeeze=False)  # fmt: skip
    for r, view in enumerate(views):
        lims = _limits(poses, view, margin=0.1)
        for c, p in enumerate(poses):
            ax = axes[r][c]
            _draw_2d(ax, p, view, lims)
            if r == 0 and titles is not None:
                ax.set_title(f"{titles[c]}\n{ax.get_title()}", fontsize=8)
    fig.tight_layout()
    return _save(fig, out, overwrite, plt)


def _save(fig, out: Path, overwrite: bool, plt) -> Path:
    try:
        with atomic_path(out, overwrite=overwrite) as tmp:
            fig.savefig(tmp, dpi=110, format=out.suffix.lstrip(".").lower())
    finally:
        plt.close(fig)
    return out
