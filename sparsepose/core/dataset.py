"""The movement database: an in-memory container and its versioned on-disk format (``.spd``).

On disk a dataset is an *uncompressed* numpy ``.npz`` archive (zip with stored members) so that
:func:`load` can memory-map the big arrays instead of reading and copying them. See
docs/dataset_format.md for the schema; ``FORMAT_VERSION`` is bumped on any incompatible change.
"""

from __future__ import annotations

import json
import math
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from sparsepose.core import npzcheck
from sparsepose.core.body import NUM_SEGMENTS, SEGMENTS
from sparsepose.core.errors import SparseposeError
from sparsepose.core.fileio import atomic_path

FORMAT_NAME = "sparsepose-dataset"
FORMAT_VERSION = 1
UNIT_NORM_TOLERANCE = 1e-3


@dataclass
class Trial:
    """A contiguous run of frames ``[start, stop)`` of one subject doing one activity."""

    subject: int
    name: str
    activity: str
    start: int
    stop: int
    source: str = ""

    @property
    def frames(self) -> int:
        return self.stop - self.start


@dataclass
class Dataset:
    """Segment orientations of many trials, all at one frame rate.

    ``quat``: (F, 23, 4) float32 unit quaternions (w, x, y, z), segment-to-world, identity = N-pose
    alignment of the segment frame (x forward, y left, z up).
    ``position``: (F, 3) float32 pelvis position in metres (zeros when the source has none).
    ``offsets``/``ends``: (S, 23, 3) float32 per-subject segment offsets and leaf end points.
    ``npose``: (S, 23, 4) each subject's calibration (N-pose) orientations, identity where unknown.
    """

    quat: np.ndarray
    frame_rate: float
    subjects: list[str]
    trials: list[Trial]
    offsets: np.ndarray
    ends: np.ndarray
    position: np.ndarray | None = None
    npose: np.ndarray | None = None
    meta: dict = field(default_factory=dict)

    def __post_init__(self) -> None:
        if self.position is None:
            self.position = np.zeros((self.quat.shape[0], 3), dtype=np.float32)
        if self.npose is None:
            npose = np.zeros((len(self.subjects), NUM_SEGMENTS, 4), dtype=np.float32)
            npose[..., 0] = 1.0
            self.npose = npose

    # -- shape and bookkeeping -------------------------------------------------------------------
    @property
    def frames(self) -> int:
        return int(self.quat.shape[0])

    @property
    def minutes(self) -> float:
        return self.frames / self.frame_rate / 60.0

    def frame_subject(self) -> np.ndarray:
        """Subject index of every frame, (F,) int32."""
        out = np.full(self.frames, -1, dtype=np.int32)
        for t in self.trials:
            out[t.start : t.stop] = t.subject
        return out

    def frame_trial(self) -> np.ndarray:
        """Trial index of every frame, (F,) int32."""
        out = np.full(self.frames, -1, dtype=np.int32)
        for i, t in enumerate(self.trials):
            out[t.start : t.stop] = i
        return out

    def activities(self) -> list[str]:
        return sorted({t.activity for t in self.trials})

    def subject_index(self, name: str) -> int:
        if name in self.subjects:
            return self.subjects.index(name)
        raise SparseposeError(f"no subject {name!r} in the dataset; subjects are: {', '.join(self.subjects)}")

    def validate(self, source: str = "dataset") -> None:
        """Check shapes, trial bounds and unit norms; errors name the first offending frame."""
        if self.quat.ndim != 3 or self.quat.shape[1:] != (NUM_SEGMENTS, 4):
            raise SparseposeError(f"{source}: quat has shape {self.quat.shape}, expected (frames, 23, 4)")
        if self.offsets.shape != (len(self.subjects), NUM_SEGMENTS, 3):
            raise SparseposeError(
                f"{source}: offsets have shape {self.offsets.shape}, expected ({len(self.subjects)}, 23, 3)"
            )
        if not np.isfinite(self.frame_rate) or self.frame_rate <= 0:
            raise SparseposeError(f"{source}: frame rate {self.frame_rate} is not a positive number")
        for i, t in enumerate(self.trials):
            if not (0 <= t.start <= t.stop <= self.frames) or not 0 <= t.subject < len(self.subjects):
                raise SparseposeError(f"{source}: trial {i} ({t.name!r}) has bad bounds or subject")
        _check_unit_norms(self.quat, source)

    # -- selection -------------------------------------------------------------------------------
    def select_trials(self, keep: list[int]) -> Dataset:
        """A new dataset of the given trials (frames copied once, subjects kept as they are)."""
        parts, trials, start = [], [], 0
        for i in keep:
            t = self.trials[i]
            parts.append(slice(t.start, t.stop))
            trials.append(Trial(t.subject, t.name, t.activity, start, start + t.frames, t.source))
            start += t.frames
        idx = np.concatenate([np.arange(s.start, s.stop) for s in parts]) if parts else np.zeros(0, int)
        assert self.position is not None
        return Dataset(
            quat=np.ascontiguousarray(self.quat[idx]),
            frame_rate=self.frame_rate,
            subjects=list(self.subjects),
            trials=trials,
            offsets=self.offsets,
            ends=self.ends,
            position=np.ascontiguousarray(self.position[idx]),
            npose=self.npose,
            meta=dict(self.meta),
        )

    def trials_where(self, subject: int | None = None, activity: str | None = None) -> list[int]:
        return [
            i
            for i, t in enumerate(self.trials)
            if (subject is None or t.subject == subject) and (activity is None or t.activity == activity)
        ]


def _check_unit_norms(quat: np.ndarray, source: str, chunk: int = 65536) -> None:
    """Raise naming the first non-unit (or NaN) quaternion; works chunk-wise to bound memory."""
    first: tuple[int, int, float] | None = None
    count = 0
    for s in range(0, quat.shape[0], chunk):
        norms = np.linalg.norm(np.asarray(quat[s : s + chunk], dtype=np.float64), axis=-1)
        bad = ~(np.abs(norms - 1.0) <= UNIT_NORM_TOLERANCE)  # also catches NaN
        if bad.any():
            count += int(bad.sum())
            if first is None:
                f, seg = np.argwhere(bad)[0]
                first = (s + int(f), int(seg), float(norms[f, seg]))
    if first is not None:
        f, seg, norm = first
        raise SparseposeError(
            f"{source}: frame {f}, segment {SEGMENTS[seg]}: quaternion norm {norm:.6g} is not 1 "
            f"({count} bad quaternions in all)"
        )


def concatenate(parts: list[Dataset]) -> Dataset:
    """Merge datasets of the same frame rate; subjects with the same name are merged."""
    if not parts:
        raise SparseposeError("nothing to merge: no datasets given")
    rate = parts[0].frame_rate
    subjects: list[str] = []
    offsets, ends, npose = [], [], []
    trials: list[Trial] = []
    start = 0
    for d in parts:
        if abs(d.frame_rate - rate) > 1e-6:
            raise SparseposeError(f"cannot merge datasets at {rate} Hz and {d.frame_rate} Hz; resample first")
        assert d.npose is not None
        for t in d.trials:
            name = d.subjects[t.subject]
            if name not in subjects:
                subjects.append(name)
                offsets.append(d.offsets[t.subject])
                ends.append(d.ends[t.subject])
                npose.append(d.npose[t.subject])
            trials.append(Trial(subjects.index(name), t.name, t.activity, start + t.start, start + t.stop, t.source))
        start += d.frames
    return Dataset(
        quat=np.concatenate([d.quat for d in parts]).astype(np.float32, copy=False),
        frame_rate=rate,
        subjects=subjects,
        trials=trials,
        offsets=np.asarray(offsets, dtype=np.float32).reshape(len(subjects), NUM_SEGMENTS, 3),
        ends=np.asarray(ends, dtype=np.float32).reshape(len(subjects), NUM_SEGMENTS, 3),
        position=np.concatenate([d.position for d in parts if d.position is not None]).astype(np.float32),
        npose=np.asarray(npose, dtype=np.float32).reshape(len(subjects), NUM_SEGMENTS, 4),
        meta=dict(parts[0].meta),
    )


# -- on-disk format ------------------------------------------------------------------------------
def save(ds: Dataset, path: str | Path, overwrite: bool = False) -> Path:
    """Write ``ds`` to ``path`` atomically (temporary file, then rename)."""
    ds.validate(str(path))
    header = {
        "format": FORMAT_NAME,
        "version": FORMAT_VERSION,
        "segments": list(SEGMENTS),
        "frame_rate": float(ds.frame_rate),
        "subjects": list(ds.subjects),
        "trials": [t.__dict__ for t in ds.trials],
        "meta": ds.meta,
    }
    path = Path(path)
    with atomic_path(path, overwrite=overwrite) as tmp:
        with open(tmp, "wb") as fh:
            np.savez(
                fh,
                header=np.frombuffer(json.dumps(header).encode(), dtype=np.uint8),
                quat=np.asarray(ds.quat, dtype=np.float32),
                position=np.asarray(ds.position, dtype=np.float32),
                offsets=np.asarray(ds.offsets, dtype=np.float32),
                ends=np.asarray(ds.ends, dtype=np.float32),
                npose=np.asarray(ds.npose, dtype=np.float32),
            )
    return path


#: Largest header JSON (subjects, trials, meta); a real one is a few kB per thousand trials.
MAX_HEADER_BYTES = 64 << 20
#: Bounds that only a damaged or crafted file exceeds: pelvis positions within 100 km, segment
#: offsets and end points within 10 m.
MAX_POSITION_M = 1e5
MAX_OFFSET_M = 10.0
_MEMBERS = ("header.npy", "quat.npy", "position.npy", "offsets.npy", "ends.npy", "npose.npy")


def file_schema(validate: bool = True) -> npzcheck.Schema:
    """The ``.spd`` archive schema (docs/dataset_format.md); ``validate`` adds the value checks."""
    f4 = ("<f4",)
    return npzcheck.Schema(
        what="sparsepose dataset",
        stored=True,
        members={
            "header.npy": npzcheck.Member(("|u1",), ("H",), max_bytes=MAX_HEADER_BYTES),
            # quaternion norms (which also catch NaN) are checked by Dataset.validate
            "quat.npy": npzcheck.Member(f4, ("F", NUM_SEGMENTS, 4), finite=False),
            "position.npy": npzcheck.Member(
                f4,
                ("F", 3),
                finite=validate,
                lo=-MAX_POSITION_M if validate else None,
                hi=MAX_POSITION_M if validate else None,
            ),
            "offsets.npy": npzcheck.Member(f4, ("S", NUM_SEGMENTS, 3), lo=-MAX_OFFSET_M, hi=MAX_OFFSET_M),
            "ends.npy": npzcheck.Member(f4, ("S", NUM_SEGMENTS, 3), lo=-MAX_OFFSET_M, hi=MAX_OFFSET_M),
            "npose.npy": npzcheck.Member(
                f4, ("S", NUM_SEGMENTS, 4), lo=-1.0 - UNIT_NORM_TOLERANCE, hi=1.0 + UNIT_NORM_TOLERANCE
            ),
        },
    )


def load(path: str | Path, mmap: bool = True, validate: bool = True) -> Dataset:
    """Read a dataset; with ``mmap`` the big arrays are memory-mapped read-only, not copied.

    Every member's dtype, shape and size is checked against :func:`file_schema` before anything is
    mapped or read (:mod:`.npzcheck`), the header JSON is type-checked field by field, and with
    ``validate`` the contents are checked too (finite, in range, unit quaternions).
    """
    path = Path(path)
    if not path.is_file():
        raise SparseposeError(f"{path}: no such dataset file")
    schema = file_schema(validate)
    head = npzcheck.read_archive(path, schema, only=("header.npy",))
    header = parse_header(path, head.arrays["header.npy"])
    archive = npzcheck.read_archive(path, schema, mmap=mmap, dims={"S": len(header["subjects"])})
    frames = archive.dims["F"]
    trials = [_trial(path, i, t, frames, len(header["subjects"])) for i, t in enumerate(header["trials"])]
    a = {n[:-4]: v for n, v in archive.arrays.items()}
    ds = Dataset(
        quat=a["quat"],
        frame_rate=header["frame_rate"],
        subjects=header["subjects"],
        trials=trials,
        offsets=np.asarray(a["offsets"]),
        ends=np.asarray(a["ends"]),
        position=a["position"],
        npose=np.asarray(a["npose"]),
        meta=header["meta"],
    )
    if validate:
        ds.validate(str(path))
        _check_unit_norms(ds.npose, f"{path}: npose")  # type: ignore[arg-type]
    return ds


def _refuse_constant(name: str) -> object:
    raise ValueError(f"{name} is not a number JSON allows")


def parse_header(path: Path, raw: np.ndarray) -> dict:
    """The header JSON, with every field the reader uses type-checked (errors name the field)."""
    try:
        header = json.loads(raw.tobytes().decode("utf-8"), parse_constant=_refuse_constant)
    except (UnicodeDecodeError, ValueError, RecursionError) as exc:
        raise SparseposeError(f"{path}: the dataset header is not valid JSON ({str(exc)[:200]})") from None
    if not isinstance(header, dict) or header.get("format") != FORMAT_NAME:
        fmt = header.get("format") if isinstance(header, dict) else None
        raise SparseposeError(f"{path}: not a sparsepose dataset (format {str(fmt)[:80]!r})")
    if header.get("version") != FORMAT_VERSION or isinstance(header.get("version"), bool):
        raise SparseposeError(
            f"{path}: dataset format version {str(header.get('version'))[:40]} is not supported "
            f"(this sparsepose reads version {FORMAT_VERSION}); re-create it with `sparsepose data`"
        )
    if header.get("segments") != list(SEGMENTS):
        raise SparseposeError(f"{path}: segment list differs from the 23-segment model")
    rate = header.get("frame_rate")
    if isinstance(rate, bool) or not isinstance(rate, (int, float)) or not math.isfinite(rate) or rate <= 0:
        raise SparseposeError(f"{path}: header field frame_rate must be a positive number, not {str(rate)[:40]}")
    subjects = header.get("subjects")
    if not isinstance(subjects, list) or not all(isinstance(s, str) for s in subjects):
        raise SparseposeError(f"{path}: header field subjects must be a list of names")
    if len(set(subjects)) != len(subjects):
        raise SparseposeError(f"{path}: header field subjects names a subject twice")
    if not isinstance(header.get("trials"), list):
        raise SparseposeError(f"{path}: header field trials must be a list")
    meta = header.get("meta", {})
    if not isinstance(meta, dict):
        raise SparseposeError(f"{path}: header field meta must be an object")
    return {"frame_rate": float(rate), "subjects": list(subjects), "trials": header["trials"], "meta": meta}


_TRIAL_FIELDS = {"subject": int, "name": str, "activity": str, "start": int, "stop": int, "source": str}


def _trial(path: Path, i: int, entry: object, frames: int, subjects: int) -> Trial:
    """One header trial: known fields of the right types, ``0 <= start <= stop <= F``, a valid subject."""
    if not isinstance(entry, dict):
        raise SparseposeError(f"{path}: trial {i} is not an object")
    for key, typ in _TRIAL_FIELDS.items():
        value = entry.get(key, "" if key == "source" else None)
        if isinstance(value, bool) or not isinstance(value, typ):
            kind = "an integer" if typ is int else "a string"
            raise SparseposeError(f"{path}: trial {i}: field {key!r} must be {kind}")
    if extra := set(entry) - set(_TRIAL_FIELDS):
        raise SparseposeError(f"{path}: trial {i}: unknown field(s) {', '.join(sorted(map(str, extra)))[:200]}")
    t = Trial(
        entry["subject"], entry["name"], entry["activity"], entry["start"], entry["stop"], entry.get("source", "")
    )
    if not 0 <= t.start <= t.stop <= frames:
        raise SparseposeError(
            f"{path}: trial {i} ({t.name[:80]!r}) spans frames [{t.start}, {t.stop}) outside the file's {frames} frames"
        )
    if not 0 <= t.subject < subjects:
        raise SparseposeError(
            f"{path}: trial {i} ({t.name[:80]!r}) names subject {t.subject}, but the file has {subjects} subjects"
        )
    return t


def summary(ds: Dataset) -> dict:
    """What ``sparsepose data info`` prints: subjects, trials, activities, frames, minutes, rate."""
    fs = ds.frame_subject()
    per_subject = []
    for i, s in enumerate(ds.subjects):
        n = int((fs == i).sum())
        per_subject.append(
            {"subject": s, "trials": len(ds.trials_where(subject=i)), "frames": n,
             "minutes": round(n / ds.frame_rate / 60, 3)}
        )  # fmt: skip
    acts: dict[str, int] = {}
    for t in ds.trials:
        acts[t.activity] = acts.get(t.activity, 0) + t.frames
    return {
        "frames": ds.frames,
        "minutes": round(ds.minutes, 3),
        "frame_rate": ds.frame_rate,
        "segments": list(SEGMENTS),
        "subjects": per_subject,
        "trials": len(ds.trials),
        "activities": {a: acts[a] for a in sorted(acts)},
        "meta": ds.meta,
    }
