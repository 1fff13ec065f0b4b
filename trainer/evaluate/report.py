"""Writing an experiment's outputs: the output folder, ``results.json`` and ``report.md``."""

from __future__ import annotations

import json
import math
from collections.abc import Sequence
from pathlib import Path

import numpy as np

from sparsepose.core.errors import SparseposeError
from sparsepose.core.fileio import atomic_path


def prepare_out_dir(out: str | Path, force: bool) -> Path:
    """Create the output folder; an existing non-empty one is refused unless ``force``."""
    path = Path(out)
    if path.exists() and not path.is_dir():
        raise SparseposeError(f"{path} exists and is not a folder; choose another --out")
    if path.is_dir() and any(path.iterdir()) and not force:
        raise SparseposeError(f"output folder {path} is not empty; pass --force to write into it")
    path.mkdir(parents=True, exist_ok=True)
    return path


def _clean(obj: object) -> object:
    """JSON-safe copy: numpy scalars/arrays to Python, NaN/inf to None."""
    if isinstance(obj, dict):
        return {str(k): _clean(v) for k, v in obj.items()}
    if isinstance(obj, list | tuple):
        return [_clean(v) for v in obj]
    if isinstance(obj, np.ndarray):
        return _clean(obj.tolist())
    if isinstance(obj, np.generic):
        return _clean(obj.item())
    if isinstance(obj, float) and not math.isfinite(obj):
        return None
    return obj


def write_json(path: Path, data: dict) -> Path:
    with atomic_path(path, overwrite=True) as tmp:
        tmp.write_text(json.dumps(_clean(data), indent=2) + "\n")
    return path


def write_text(path: Path, text: str) -> Path:
    with atomic_path(path, overwrite=True) as tmp:
        tmp.write_text(text)
    return path


def fmt(v: object, digits: int = 2) -> str:
    if v is None:
        return "–"
    if isinstance(v, float | np.floating):
        return f"{float(v):.{digits}f}"
    return str(v)


def table(headers: list[str], rows: Sequence[Sequence[object]], digits: int = 2) -> str:
    """A GitHub-flavoured markdown table."""
    lines = ["| " + " | ".join(headers) + " |", "|" + "|".join("---" for _ in headers) + "|"]
    lines += ["| " + " | ".join(fmt(c, digits) for c in row) + " |" for row in rows]
    return "\n".join(lines)


def error_row(block: dict) -> list[object]:
    """Mean joint position (cm), joint angle (deg), flexion/extension (deg) and jitter of a block."""
    pos = block["joint_position_error_cm"]
    ang = block["joint_angle_error_deg"]
    return [pos["mean"], ang["mean"], ang["flexion_extension_mean"], block.get("jitter", {}).get("estimate_m_s3")]


ERROR_HEADERS = ["joint position error (cm)", "joint angle error (deg)", "flex/ext error (deg)", "jitter (m/s³)"]


def describe_dataset(meta: dict) -> str:
    """One sentence on where a dataset came from, from its ``meta`` (synthetic settings, import source)."""
    if meta.get("source") == "synth":
        import inspect

        from ..data import synth

        default = inspect.signature(synth.generate).parameters["minutes"].default
        minutes = meta.get("minutes_per_subject")
        text = f"Synthetic (`sparsepose data synth`, seed {meta.get('seed', '?')}), {minutes:g} minutes per subject"
        if isinstance(minutes, int | float) and minutes != default:
            text += f" (the generator's default is {default:g})"
        if meta.get("resampled_from_hz"):
            text += f", generated at {meta['resampled_from_hz']:g} Hz and down-sampled"
        return text + "."
    src = meta.get("source")
    if src:
        srcs = ", ".join(f"`{x}`" for x in (src if isinstance(src, list) else [src]))
        rig = f" (rig `{meta['rig']}`)" if meta.get("rig") else ""
        return f"Imported from {srcs}{rig}."
    return ""


def report_markdown(title: str, command: str, dataset: dict, sections: list[tuple[str, str]], plots: list[str]) -> str:
    parts = [f"# {title}", "", "Reproduce with:", "", "```", command, "```", ""]
    parts += [
        f"Dataset: `{dataset.get('path', '?')}` — {dataset.get('frames', '?')} frames at "
        f"{dataset.get('frame_rate', '?')} Hz, {len(dataset.get('subjects', []))} subjects "
        f"({', '.join(dataset.get('subjects', []))}). {dataset.get('description', '')}".rstrip(),
        "",
    ]
    for heading, body in sections:
        parts += [f"## {heading}", "", body.rstrip(), ""]
    if plots:
        parts += ["## Plots", ""] + [f"![{p}]({p})" for p in plots] + [""]
    return "\n".join(parts)
