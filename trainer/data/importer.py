"""``sparsepose data import``: BVH and MVNX files or folders into one movement database.

* Files: each path is a ``.bvh``/``.mvnx`` file or a folder searched recursively (sorted order).
* Subject (``subject_rule``): ``folder`` (parent folder name, default), ``file`` (file stem),
  ``style`` (the Bandai-Namco style of ``dataset-1_{content}_{style}_{id}``, from the ``.json``
  label beside the file and ``cfg/style_label.txt`` when present, else from the name; the
  recordings carry no actor ids) or any other string, used as a fixed subject name.
* Activity: the Bandai-Namco content; for CMU ``SSS_TT`` files the description in a
  ``cmu_index.csv`` found in the file's folder or one of its parents; else the file stem.
* Rate: everything is resampled (slerp) to the first file's rate, with a message on stderr. Rates
  within 0.1 % of an integer are rounded (CMU's ``Frame Time: 0.016667`` is 60 Hz).
* BVH: one alignment reference per rig (same mapped joints) is chosen over all files (see
  :mod:`.rigs`), a prepended T-pose frame 0 is detected and dropped, offsets are averaged per subject.
"""

from __future__ import annotations

import csv
import json
import re
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from sparsepose.core.body import NUM_SEGMENTS
from sparsepose.core.dataset import Dataset, Trial, concatenate
from sparsepose.core.errors import SparseposeError

from . import bvh as bvhmod
from . import mvnx as mvnxmod
from . import retarget, rigs
from .preprocess import resample

SUFFIXES = (".bvh", ".mvnx")
_BANDAI = re.compile(r"^dataset-\d+_(?P<content>[^_]+)_(?P<style>[^_]+)_(?P<id>\d+)$")
_CMU = re.compile(r"^(?P<subject>\d+)_(?P<trial>\d+)$")


@dataclass
class _Part:
    path: Path
    quat: np.ndarray
    position: np.ndarray
    offsets: np.ndarray
    ends: np.ndarray
    rate: float
    subject: str
    activity: str
    meta: dict


def find_files(paths: list[Path]) -> list[Path]:
    files: list[Path] = []
    for p in paths:
        p = Path(p)
        if p.is_dir():
            found = sorted(f for f in p.rglob("*") if f.is_file() and f.suffix.lower() in SUFFIXES)
            if not found:
                raise SparseposeError(f"{p}: no .bvh or .mvnx files in this folder")
            files.extend(found)
        elif p.is_file():
            if p.suffix.lower() not in SUFFIXES:
                raise SparseposeError(f"{p}: not a .bvh or .mvnx file")
            files.append(p)
        else:
            raise SparseposeError(f"{p}: no such file or folder")
    seen, out = set(), []
    for f in files:
        r = f.resolve()
        if r not in seen:
            seen.add(r)
            out.append(f)
    return out


def nice_rate(rate: float) -> float:
    r = round(rate)
    return float(r) if r > 0 and abs(rate - r) <= 1e-3 * rate else float(rate)


# -- labels ----------------------------------------------------------------------------------------
_cmu_cache: dict[Path, dict[tuple[int, int], str]] = {}


def _cmu_index(folder: Path) -> dict[tuple[int, int], str] | None:
    for d in [folder, *folder.parents][:4]:
        f = d / "cmu_index.csv"
        if f.is_file():
            if f not in _cmu_cache:
                table: dict[tuple[int, int], str] = {}
                try:
                    with open(f, newline="", encoding="utf-8", errors="replace") as fh:
                        for row in csv.DictReader(fh):
                            try:
                                table[(int(row["Subject"]), int(row["Trial #"]))] = row["Motion Description"].strip()
                            except (KeyError, ValueError, TypeError, AttributeError):
                                continue  # a malformed row: no description for that trial
                except (OSError, csv.Error):  # unreadable, or a field beyond csv's size limit
                    pass
                _cmu_cache[f] = table
            return _cmu_cache[f]
    return None


def _bandai_labels(path: Path) -> tuple[str, str] | None:
    """(content, style) of a Bandai-Namco file, from its .json label or its name."""
    m = _BANDAI.match(path.stem)
    if not m:
        return None
    content, style = m.group("content"), m.group("style")
    js = path.with_suffix(".json")
    cfg = path.parent.parent / "cfg"
    if js.is_file() and cfg.is_dir():
        try:
            lab = json.loads(js.read_text())
            contents = _labels(cfg / "content_label.txt")
            styles = _labels(cfg / "style_label.txt")
            content = contents[int(lab["content"])]
            style = styles[int(lab["style"])]
        except (OSError, ValueError, KeyError, IndexError, TypeError, RecursionError):
            pass  # an unreadable or malformed label file: the file name's labels stand
    return content, style


def _labels(path: Path) -> list[str]:
    return [ln.strip().split("_", 1)[-1] for ln in path.read_text().splitlines() if ln.strip()]


def activity_of(path: Path) -> str:
    b = _bandai_labels(path)
    if b is not None:
        return b[0]
    m = _CMU.match(path.stem)
    if m:
        idx = _cmu_index(path.parent)
        if idx is not None:
            desc = idx.get((int(m.group("subject")), int(m.group("trial"))))
            if desc:
                return desc
    return path.stem


def subject_of(path: Path, rule: str) -> str:
    if rule == "folder":
        return path.parent.name or "subject"
    if rule == "file":
        return path.stem
    if rule == "style":
        b = _bandai_labels(path)
        if b is None:
            raise SparseposeError(f"{path}: --subject style needs Bandai-Namco names (dataset-1_CONTENT_STYLE_ID.bvh)")
        return b[1]
    return rule


# -- import ----------------------------------------------------------------------------------------
def import_paths(paths: list[Path], subject_rule: str = "folder", rig: str = "auto", progress: bool = False) -> Dataset:
    from tqdm import tqdm

    subject_rule = subject_rule.strip() or "folder"
    if rig.lower() not in rigs.RIGS:
        raise SparseposeError(f"unknown rig {rig!r}; rigs are: {', '.join(rigs.RIGS)}")
    files = find_files(paths)
    # pass 1: parse everything, map BVH skeletons, find prepended T-poses
    bvhs: list[tuple[Path, bvhmod.Bvh, rigs.Mapping, int]] = []
    mvnxs: list[tuple[Path, mvnxmod.Mvnx]] = []
    order: list[tuple[str, int]] = []
    for f in tqdm(files, desc="reading", unit="file", disable=not progress, file=sys.stderr):
        if f.suffix.lower() == ".bvh":
            b = bvhmod.read(f)
            if b.frames == 0:
                raise SparseposeError(f"{f}: BVH file has no motion frames")
            m = rigs.resolve(b, rig)
            drop, _ = retarget.tpose_first_frame(b, m)
            order.append(("bvh", len(bvhs)))
            bvhs.append((f, b, m, 1 if drop else 0))
        else:
            mv = mvnxmod.read(f)
            if mv.frames == 0:
                raise SparseposeError(f"{f}: MVNX file has no motion frames")
            order.append(("mvnx", len(mvnxs)))
            mvnxs.append((f, mv))
    # one reference pose per rig group
    groups: dict[tuple, list[int]] = {}
    for i, (_f, b, m, _s) in enumerate(bvhs):
        groups.setdefault(m.key(b), []).append(i)
    refs: dict[tuple, retarget.Reference] = {}
    for key, idx in groups.items():
        refs[key] = retarget.find_reference([(bvhs[i][1], bvhs[i][2], bvhs[i][3]) for i in idx])
    # pass 2: convert
    parts: list[_Part] = []
    notes: set[str] = set()
    dropped = 0
    for kind, i in tqdm(order, desc="converting", unit="file", disable=not progress, file=sys.stderr):
        if kind == "bvh":
            f, b, m, start = bvhs[i]
            ref = refs[m.key(b)]
            c = retarget.convert(b, m, ref.align, frames=slice(start, None))
            dropped += start
            notes.update(m.notes)
            parts.append(_Part(f, c.quat, c.position, c.offsets, c.ends, nice_rate(b.frame_rate),
                               subject_of(f, subject_rule), activity_of(f),
                               {"format": "bvh", "rig": m.rig, "up": c.up, "unit": c.unit,
                                "reference": f"{ref.kind} {Path(ref.source).name}:{ref.frame}"}))  # fmt: skip
            bvhs[i] = (f, b, m, start)
        else:
            f, mv = mvnxs[i]
            q, x, off, ends, mnotes = mv.to_model()
            notes.update(mnotes)
            parts.append(_Part(f, q, x, off, ends, nice_rate(mv.frame_rate), subject_of(f, subject_rule),
                               mv.comment or activity_of(f),
                               {"format": "mvnx", "rig": "xsens-mvn", "up": "+Z", "unit": "m",
                                "mvn_version": mv.version, "calibration": sorted(mv.calibration)}))  # fmt: skip
    return _assemble(parts, [str(p) for p in paths], notes, dropped, progress)


def _assemble(parts: list[_Part], sources: list[str], notes: set[str], dropped: int, progress: bool) -> Dataset:
    rate = parts[0].rate
    other = sorted({p.rate for p in parts if abs(p.rate - rate) > 1e-9})
    if other:
        print(
            f"note: resampling {sum(abs(p.rate - rate) > 1e-9 for p in parts)} files from "
            f"{', '.join(f'{r:g}' for r in other)} Hz to {rate:g} Hz (the first file's rate)",
            file=sys.stderr,
        )
    subjects: list[str] = []
    for p in parts:
        if p.subject not in subjects:
            subjects.append(p.subject)
    offsets = np.zeros((len(subjects), NUM_SEGMENTS, 3), dtype=np.float32)
    ends = np.zeros((len(subjects), NUM_SEGMENTS, 3), dtype=np.float32)
    for s, name in enumerate(subjects):
        mine = [p for p in parts if p.subject == name]
        offsets[s] = np.mean([p.offsets for p in mine], axis=0)
        ends[s] = np.mean([p.ends for p in mine], axis=0)
    dsets = []
    for p in parts:
        s = subjects.index(p.subject)
        d = Dataset(
            quat=p.quat, frame_rate=p.rate, subjects=[p.subject],
            trials=[Trial(0, p.path.stem, p.activity, 0, p.quat.shape[0], str(p.path))],
            offsets=offsets[s : s + 1], ends=ends[s : s + 1], position=p.position,
        )  # fmt: skip
        if abs(p.rate - rate) > 1e-9:
            d = resample(d, rate)
        dsets.append(d)
    ds = concatenate(dsets)
    per_file = {str(p.path): p.meta for p in parts}
    rigs_used = sorted({m["rig"] for m in per_file.values()})
    ups = sorted({m["up"] for m in per_file.values()})
    ds.meta = {
        "source": sources,
        "rig": rigs_used[0] if len(rigs_used) == 1 else rigs_used,
        "up_axis": ups[0] if len(ups) == 1 else ups,
        "units": sorted({m["unit"] for m in per_file.values()}),
        "files": len(parts),
        "references": sorted({m["reference"] for m in per_file.values() if "reference" in m}),
        "dropped_tpose_frames": dropped,
        "resampled_to_hz": rate if other else None,
        "notes": sorted(notes),
    }
    return ds
