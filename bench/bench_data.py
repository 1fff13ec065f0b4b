"""Movement-database throughput: synthetic generation, dataset save and load (frames per second).

    python bench/bench_data.py --minutes 2 --subjects 2 --rate 240 [--bvh ../shared/data/cmu]

Prints one table row per case with frames/s and, for comparison across machines, the ratio to a
baseline measured in the same process: drawing the same number of float32 quaternion frames with
``numpy.random`` (the cost of merely producing an array of that size). Add cases (BVH import, ...)
to ``CASES``: each is ``name -> fn(args, workdir) -> frames``, timed by :func:`timed`.
"""

from __future__ import annotations

import argparse
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

import numpy as np

from sparsepose.core import dataset
from sparsepose.trainer.data import synth


def timed(fn: Callable[[], int], repeat: int = 1) -> tuple[float, int]:
    """Best wall time of ``repeat`` runs of ``fn`` and the frames it reports."""
    best, frames = float("inf"), 0
    for _ in range(repeat):
        t0 = time.perf_counter()
        frames = fn()
        best = min(best, time.perf_counter() - t0)
    return best, frames


def baseline(frames: int) -> int:
    """Same-size reference work: random float32 (frames, 23, 4) array, normalised."""
    rng = np.random.default_rng(0)
    q = np.empty((frames, 23, 4), dtype=np.float32)
    chunk = 65536
    for s in range(0, frames, chunk):
        a = rng.standard_normal((min(chunk, frames - s), 23, 4))
        q[s : s + chunk] = a / np.linalg.norm(a, axis=-1, keepdims=True)
    return frames


DEFAULT_BVH = Path(__file__).resolve().parents[2] / "shared" / "data" / "cmu"


class State:
    ds: dataset.Dataset | None = None
    path: Path | None = None


def case_generate(args: argparse.Namespace, work: Path) -> int:
    State.ds = synth.generate(subjects=args.subjects, minutes=args.minutes, rate=args.rate, seed=0)
    return State.ds.frames


def case_save(args: argparse.Namespace, work: Path) -> int:
    assert State.ds is not None
    State.path = dataset.save(State.ds, work / "bench.spd", overwrite=True)
    return State.ds.frames


def case_load_mmap(args: argparse.Namespace, work: Path) -> int:
    assert State.path is not None
    ds = dataset.load(State.path, mmap=True, validate=True)
    float(np.asarray(ds.quat[-1]).sum())  # touch it
    return ds.frames


def case_load_copy(args: argparse.Namespace, work: Path) -> int:
    assert State.path is not None
    ds = dataset.load(State.path, mmap=False, validate=False)
    return ds.frames


def case_import_bvh(args: argparse.Namespace, work: Path) -> int:
    """BVH import (parse, FK, rig mapping, N-pose alignment) of a folder of real recordings."""
    from sparsepose.trainer.data import importer

    ds = importer.import_paths([args.bvh], subject_rule="folder", rig="auto", progress=False)
    return ds.frames


CASES: dict[str, Callable[[argparse.Namespace, Path], int]] = {
    "synth generate": case_generate,
    "dataset save": case_save,
    "dataset load (mmap + validate)": case_load_mmap,
    "dataset load (copy, no validate)": case_load_copy,
}


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--minutes", type=float, default=2.0, help="minutes per subject (default: %(default)s)")
    ap.add_argument("--subjects", type=int, default=2, help="subjects (default: %(default)s)")
    ap.add_argument("--rate", type=float, default=240.0, help="frame rate in Hz (default: %(default)s)")
    ap.add_argument("--repeat", type=int, default=1, help="best of N runs per case (default: %(default)s)")
    ap.add_argument(
        "--bvh",
        type=Path,
        default=DEFAULT_BVH,
        help="folder of BVH files for the import case (default: %(default)s; skipped if absent)",
    )
    args = ap.parse_args(argv)
    cases = dict(CASES)
    if args.bvh.exists():
        cases[f"BVH import ({args.bvh.name})"] = case_import_bvh
    else:
        print(f"note: {args.bvh} not found, BVH import case skipped", file=sys.stderr)
    frames = int(round(args.minutes * 60 * args.rate)) * args.subjects
    t_base, _ = timed(lambda: baseline(frames), args.repeat)
    base_fps = frames / t_base
    rows = [("numpy.random baseline (same size)", frames, t_base, base_fps, 1.0)]
    with tempfile.TemporaryDirectory() as tmp:
        work = Path(tmp)
        for name, fn in cases.items():
            t, n = timed(lambda fn=fn: fn(args, work), args.repeat)
            rows.append((name, n, t, n / t, (n / t) / base_fps))
    print(
        f"{args.subjects} subjects x {args.minutes:g} min at {args.rate:g} Hz = {frames} frames "
        f"(python {sys.version.split()[0]}, numpy {np.__version__})"
    )
    print(f"{'case':<36} {'frames':>10} {'seconds':>9} {'frames/s':>12} {'vs baseline':>12}")
    for name, n, t, fps, ratio in rows:
        print(f"{name:<36} {n:>10} {t:>9.3f} {fps:>12,.0f} {ratio:>12.3f}")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
