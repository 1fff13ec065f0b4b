"""Bounded-time fuzz of the file loaders through their Python entry points (issue 16).

    python bench/fuzz_loaders.py [--loader all|spd|spz|bvh|mvnx] [--seconds 60] [--runs N]
                                 [--engine atheris|mutate] [--work DIR] [--json]

Each loader gets inputs derived from small valid seed files (a dataset, an MLP and an NNS model,
a BVH and an MVNX file): with ``--engine atheris`` (the default when atheris is installed: a
coverage-guided libFuzzer over our own modules, instrumented on import) or ``--engine mutate`` (a
coverage-less loop of byte flips, interesting values, deletions, duplications, insertions,
truncations and splices). The invariant is the one of tests/test_robustness_loaders.py: every
input ends in a :class:`SparseposeError` or loads; anything else — another exception, a crash, a
hang past ``-timeout``, memory past ``-rss_limit_mb`` — is a finding, saved under ``--work`` as
``crash-*`` (atheris) or ``crash-<loader>-<n>.bin`` (mutate), and the exit status is 1.

Every loader runs in its own process (atheris owns the process it fuzzes in); the report gives the
inputs run and the inputs per second for each. ``--runs 1000000`` is the long run the issue asks
for (≥ 1 M inputs per loader); docs/robustness.md lists measured rates.
"""

from __future__ import annotations

import argparse
import json
import os
import random
import re
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable
from pathlib import Path

LOADERS = ("spd", "spz", "bvh", "mvnx")

BVH_SEED = """HIERARCHY
ROOT Hips
{
  OFFSET 0 0 0
  CHANNELS 6 Xposition Yposition Zposition Zrotation Xrotation Yrotation
  JOINT Spine
  {
    OFFSET 0 10 0
    CHANNELS 3 Zrotation Yrotation Xrotation
    End Site
    {
      OFFSET 0 5 0
    }
  }
}
MOTION
Frames: 3
Frame Time: 0.0333333
0 90 0 0 0 0 10 0 0
1 90 0 5 0 0 12 1 0
2 90 1 10 0 0 14 2 1
"""


def mvnx_seed() -> str:
    """A small MVNX: two segments with points, a calibration frame and two normal frames."""
    seg = (
        '<segment label="Pelvis" id="1"><points><point label="pHipOrigin"><pos_b>0 0 0</pos_b></point>'
        '<point label="jL5S1"><pos_b>0 0 0.1</pos_b></point></points></segment>'
        '<segment label="L5" id="2"><points><point label="jL4L3"><pos_b>0 0 0.1</pos_b></point></points></segment>'
    )
    frames = [
        '<frame time="0" type="npose"><orientation>1 0 0 0 1 0 0 0</orientation>'
        "<position>0 0 0 0 0 0.1</position></frame>"
    ]
    for i in range(2):
        frames.append(
            f'<frame time="{i}" index="{i}" type="normal"><orientation>1 0 0 0 0.7071068 0 0.7071068 0'
            f"</orientation><position>0 0 {0.9 + i / 10} 0 0 1</position></frame>"
        )
    return (
        '<?xml version="1.0" encoding="UTF-8"?>\n<mvnx version="4"><mvn version="2019.0.0"/>'
        '<subject label="s" frameRate="60" segmentCount="2"><comment>seed</comment>'
        f'<segments>{seg}</segments><sensors><sensor label="Pelvis"/></sensors>'
        f'<frames segmentCount="2">{"".join(frames)}</frames></subject></mvnx>\n'
    )


def make_seeds(folder: Path, loader: str) -> list[Path]:
    """Valid seed files of one loader's format in ``folder`` (created once)."""
    folder.mkdir(parents=True, exist_ok=True)
    paths: list[Path] = []
    if loader == "spd":
        from sparsepose.core import dataset, toy

        p = folder / "toy.spd"
        if not p.exists():
            dataset.save(toy.generate(subjects=2, frames_per_subject=6, seed=1), p)
        paths.append(p)
    elif loader == "spz":
        from sparsepose.codegen import synthetic
        from sparsepose.core.modelfile import save_model

        for kind, extra in (("mlp", {"hidden": (4,)}), ("nns", {"n_prototypes": 6, "k": 2})):
            p = folder / f"{kind}.spz"
            if not p.exists():
                save_model(synthetic.random_pose_model(kind, seed=1, **extra), p)  # type: ignore[arg-type]
            paths.append(p)
    elif loader == "bvh":
        p = folder / "seed.bvh"
        p.write_text(BVH_SEED)
        paths.append(p)
    else:
        p = folder / "seed.mvnx"
        p.write_text(mvnx_seed())
        paths.append(p)
    return paths


def target(loader: str, scratch: Path) -> Callable[[bytes], None]:
    """One input → the loader; a SparseposeError is an expected answer, anything else propagates."""
    from sparsepose.core.errors import SparseposeError

    if loader == "spd":
        from sparsepose.core import dataset

        def load(p: Path) -> None:
            dataset.load(p)
    elif loader == "spz":
        from sparsepose.core.modelfile import load_model

        def load(p: Path) -> None:
            load_model(p)
    elif loader == "bvh":
        from sparsepose.trainer.data import bvh

        def load(p: Path) -> None:
            bvh.read(p)
    else:
        from sparsepose.trainer.data import mvnx

        def load(p: Path) -> None:
            mvnx.read(p)

    path = scratch / f"input.{loader}"

    def run(data: bytes) -> None:
        path.write_bytes(data)
        try:
            load(path)
        except SparseposeError as exc:
            if not str(exc).strip():
                raise AssertionError("a SparseposeError without a message") from None

    return run


def mutate(data: bytes, others: list[bytes], rng: random.Random) -> bytes:
    """1-4 random edits: flip, interesting byte, delete, duplicate, insert, truncate, splice."""
    b = bytearray(data)
    for _ in range(rng.randint(1, 4)):
        op = rng.randrange(7)
        n = len(b)
        if n == 0:
            b += bytes([rng.randrange(256)])
            continue
        i = rng.randrange(n)
        if op == 0:
            b[i] ^= 1 << rng.randrange(8)
        elif op == 1:
            b[i] = rng.choice((0, 1, 0x7F, 0x80, 0xFF, ord("9"), ord("-"), ord("e"), ord("<"), ord("{")))
        elif op == 2:
            del b[i : i + rng.randint(1, 64)]
        elif op == 3:
            j = min(n, i + rng.randint(1, 64))
            b[i:i] = b[i:j] * rng.randint(1, 8)
        elif op == 4:
            b[i:i] = bytes(rng.randrange(256) for _ in range(rng.randint(1, 16)))
        elif op == 5:
            del b[i:]
        else:
            other = rng.choice(others)
            j = rng.randrange(len(other) + 1)
            b[i:] = other[j:]
    return bytes(b)


def run_mutate(loader: str, seeds: list[Path], work: Path, seconds: float, runs: int) -> dict:
    one = target(loader, work)
    corpus = [p.read_bytes() for p in seeds]
    rng = random.Random(int.from_bytes(os.urandom(8), "little"))
    count, t0 = 0, time.perf_counter()
    deadline = t0 + seconds
    while count < runs and time.perf_counter() < deadline:
        data = mutate(rng.choice(corpus), corpus, rng)
        count += 1
        try:
            one(data)
        except Exception as exc:  # any other exception is a finding
            crash = work / f"crash-{loader}-{count}.bin"
            crash.write_bytes(data)
            return {
                "loader": loader,
                "engine": "mutate",
                "inputs": count,
                "seconds": time.perf_counter() - t0,
                "crash": str(crash),
                "error": f"{type(exc).__name__}: {exc}"[:500],
            }
    elapsed = time.perf_counter() - t0
    return {
        "loader": loader,
        "engine": "mutate",
        "inputs": count,
        "seconds": elapsed,
        "inputs_per_second": count / elapsed if elapsed else 0.0,
        "crash": None,
    }


def run_atheris(loader: str, seeds: list[Path], work: Path, seconds: float, runs: int) -> None:
    """Fuzz in this process with libFuzzer; it prints its stats and exits (never returns)."""
    import atheris

    with atheris.instrument_imports(include=["sparsepose"]):
        one = target(loader, work)
    corpus = work / f"corpus-{loader}"
    corpus.mkdir(exist_ok=True)
    for p in seeds:
        (corpus / p.name).write_bytes(p.read_bytes())
    args = [
        sys.argv[0],
        f"-max_total_time={int(seconds)}",
        f"-runs={runs}",
        "-print_final_stats=1",
        "-timeout=10",
        "-rss_limit_mb=3072",
        "-max_len=65536",
        f"-artifact_prefix={work}/",
        str(corpus),
    ]
    atheris.Setup(args, one)
    atheris.Fuzz()


_STATS = re.compile(r"stat::(number_of_executed_units|average_exec_per_sec):\s+(\d+)")


def child(loader: str, engine: str, seconds: float, runs: int, work: Path) -> dict:
    """Run one loader's fuzz in a subprocess and collect its result."""
    cmd = [
        sys.executable,
        __file__,
        "--loader",
        loader,
        "--engine",
        engine,
        "--seconds",
        str(seconds),
        "--runs",
        str(runs),
        "--work",
        str(work),
        "--single",
    ]
    proc = subprocess.run(cmd, capture_output=True, text=True, timeout=seconds * 2 + 300)
    if engine == "mutate":
        try:
            return json.loads(proc.stdout.strip().splitlines()[-1])
        except (IndexError, json.JSONDecodeError):
            return {"loader": loader, "engine": engine, "crash": "no result", "error": proc.stderr[-2000:]}
    stats = dict(_STATS.findall(proc.stderr))
    crashes = sorted(str(p) for p in work.glob("crash-*")) + sorted(str(p) for p in work.glob("timeout-*"))
    crashes += sorted(str(p) for p in work.glob("oom-*"))
    n = int(stats.get("number_of_executed_units", 0))
    rate = int(stats.get("average_exec_per_sec", 0))
    found = proc.returncode != 0 or bool(crashes)
    crash = crashes[0] if crashes else (f"exit status {proc.returncode}" if found else None)
    return {
        "loader": loader,
        "engine": "atheris",
        "inputs": n,
        "seconds": n / rate if rate else None,
        "inputs_per_second": rate,
        "crash": crash,
        "error": proc.stderr[-3000:] if found else None,
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--loader", default="all", choices=("all", *LOADERS))
    ap.add_argument("--seconds", type=float, default=60.0, help="time per loader (default: %(default)s)")
    ap.add_argument("--runs", type=int, default=10**9, help="inputs per loader at most (default: unbounded)")
    try:
        import atheris  # noqa: F401

        default_engine = "atheris"
    except ImportError:
        default_engine = "mutate"
    ap.add_argument("--engine", default=default_engine, choices=("atheris", "mutate"))
    ap.add_argument("--work", type=Path, default=None, help="work folder (seeds, corpus, findings)")
    ap.add_argument("--json", action="store_true", help="print the results as one JSON list")
    ap.add_argument("--single", action="store_true", help=argparse.SUPPRESS)
    args = ap.parse_args(argv)
    if not (args.seconds > 0 and args.runs > 0):
        ap.error("--seconds and --runs must be positive")
    work = args.work or Path(
        tempfile.mkdtemp(prefix="sparsepose-fuzz-loaders-", dir="/dev/shm" if os.path.isdir("/dev/shm") else None)
    )
    work.mkdir(parents=True, exist_ok=True)
    if args.single:
        seeds = make_seeds(work / "seeds", args.loader)
        if args.engine == "atheris":
            run_atheris(args.loader, seeds, work, args.seconds, args.runs)
            return 0
        print(json.dumps(run_mutate(args.loader, seeds, work, args.seconds, args.runs)))
        return 0
    loaders = LOADERS if args.loader == "all" else (args.loader,)
    results = []
    for loader in loaders:
        sub = work / loader
        sub.mkdir(exist_ok=True)
        results.append(child(loader, args.engine, args.seconds, args.runs, sub))
    if args.json:
        print(json.dumps(results, indent=1))
    else:
        print(f"{'loader':<8} {'engine':<8} {'inputs':>10} {'seconds':>8} {'inputs/s':>9}  finding")
        for r in results:
            secs = f"{r['seconds']:.0f}" if r.get("seconds") else "-"
            print(
                f"{r['loader']:<8} {r['engine']:<8} {r.get('inputs', 0):>10} {secs:>8} "
                f"{r.get('inputs_per_second', 0):>9.0f}  {r.get('crash') or 'none'}"
            )
        print(f"work folder: {work}")
    for r in results:
        if r.get("crash"):
            print(f"finding in {r['loader']}: {r.get('crash')}\n{r.get('error') or ''}", file=sys.stderr)
    return 1 if any(r.get("crash") for r in results) else 0


if __name__ == "__main__":
    sys.exit(main())
