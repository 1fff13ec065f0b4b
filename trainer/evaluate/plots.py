"""PNG figures of the experiments (matplotlib, headless), each written atomically.

Skeleton figures (Fig. 2) are drawn by ``trainer/data/view.py``'s ``draw_poses``.
"""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

import matplotlib

matplotlib.use("Agg")
import matplotlib.pyplot as plt  # noqa: E402
import numpy as np  # noqa: E402

from sparsepose.core.fileio import atomic_path  # noqa: E402


def _save(fig: plt.Figure, path: Path) -> Path:
    with atomic_path(path, overwrite=True) as tmp:
        fig.savefig(tmp, format="png", dpi=110, bbox_inches="tight")
    plt.close(fig)
    return path


def grouped_bars(
    path: Path,
    groups: list[str],
    series: dict[str, list[float]],
    ylabel: str,
    title: str,
    errors: dict[str, list[float]] | None = None,
) -> Path:
    """Bars per group, one colour per series (e.g. learners), optional error bars."""
    fig, ax = plt.subplots(figsize=(max(6.0, 0.6 * len(groups) * max(1, len(series))), 4.0))
    width = 0.8 / max(1, len(series))
    x = np.arange(len(groups))
    for i, (name, vals) in enumerate(series.items()):
        err = None if errors is None else errors.get(name)
        ax.bar(x + (i - (len(series) - 1) / 2) * width, vals, width, label=name, yerr=err, capsize=3)
    ax.set_xticks(x)
    ax.set_xticklabels(groups, rotation=45 if len(groups) > 8 else 0, ha="right" if len(groups) > 8 else "center")
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend()
    ax.grid(axis="y", alpha=0.3)
    return _save(fig, path)


def lines(
    path: Path,
    x: np.ndarray | list[float],
    series: Mapping[str, np.ndarray | list[float]],
    xlabel: str,
    ylabel: str,
    title: str,
    vlines: list[tuple[float, str]] | None = None,
) -> Path:
    fig, ax = plt.subplots(figsize=(9.0, 4.0))
    for name, y in series.items():
        ax.plot(x, y, label=name, linewidth=1.2, marker="o" if len(x) <= 20 else None)
    for xv, label in vlines or []:
        ax.axvline(xv, color="grey", linestyle="--", linewidth=0.8)
        ax.text(xv, ax.get_ylim()[1], label, rotation=90, va="top", ha="right", fontsize=7)
    ax.set_xlabel(xlabel)
    ax.set_ylabel(ylabel)
    ax.set_title(title)
    ax.legend()
    ax.grid(alpha=0.3)
    return _save(fig, path)


def histograms(path: Path, panels: dict[str, dict[str, dict]], title: str) -> Path:
    """One panel per key (e.g. learner), overlaid step histograms per label (e.g. subject)."""
    fig, axes = plt.subplots(1, len(panels), figsize=(5.5 * len(panels), 4.0), squeeze=False)
    for ax, (name, hists) in zip(axes[0], panels.items(), strict=True):
        for label, h in hists.items():
            edges = np.asarray(h["edges_cm"])
            counts = np.asarray(h["counts"], dtype=float)
            frac = counts / max(counts.sum(), 1.0)
            ax.stairs(frac, edges, label=label)
        ax.set_xlabel("mean joint position error (cm), 3 cm bins")
        ax.set_ylabel("fraction of frames")
        ax.set_title(name)
        ax.legend(fontsize=7)
        ax.grid(alpha=0.3)
    fig.suptitle(title)
    return _save(fig, path)
