"""Learner speed and storage, as ratios against baselines run in the same process (one core).

    python bench/bench_models.py [--n 124000] [--k 500] [--queries 200]

* NNS: one query against an N-pose database, k neighbours: the exact search of
  ``sparsepose/core/nns.py`` (the cluster index of ``nnsindex.py``, built once and timed apart)
  against a straightforward per-query implementation (float64 distances with a Python loop over
  features, full ``np.argsort``), both including eq. 3 weights and the eq. 2 average; CPU time
  (``time.thread_time``), medians; the share of neighbours the two agree on; and batches of 64.
* MLP (250, 100): one sample in numpy and in onnxruntime, and per sample in a batch of 1024.
* Storage of each model in bytes, float and quantised.

    python bench/bench_models.py --pruning [--subjects 4] [--minutes 8]

* NNS error against the number of prototypes P (k-means/mean, k-means/medoid, farthest-point
  sampling/medoid; k = 5 and 20; the full database at k = 20 and 500) and their Q14 bytes, with
  the training time (both halves).
"""

from __future__ import annotations

import os

for _var in ("OMP_NUM_THREADS", "OPENBLAS_NUM_THREADS", "MKL_NUM_THREADS"):
    os.environ.setdefault(_var, "1")

import argparse  # noqa: E402
import time  # noqa: E402

import numpy as np  # noqa: E402

from sparsepose.core import quaternion as qt  # noqa: E402
from sparsepose.core.body import sensor_configuration  # noqa: E402
from sparsepose.core.features import HalfLayout  # noqa: E402
from sparsepose.core.model import DenseLayer, HalfModel, mlp_forward  # noqa: E402
from sparsepose.trainer.models import nns  # noqa: E402


def naive_query(query: np.ndarray, feats: np.ndarray, outputs: np.ndarray, k: int) -> np.ndarray:
    """The straightforward reference: all distances in float64, loop over features, full sort."""
    d = np.zeros(feats.shape[0])
    for s in range(feats.shape[1]):
        dot = np.abs(feats[:, s].astype(np.float64) @ query[s].astype(np.float64))
        d += 2.0 * np.arccos(np.clip(dot, 0.0, 1.0))
    d /= feats.shape[1]
    order = np.argsort(d)[:k]
    sel = d[order]
    w = (sel.max() - sel) / max((sel.max() - sel).sum(), 1e-300)
    neigh = qt.align_signs(outputs[order].astype(np.float64), outputs[order[0]])
    return qt.normalize(np.einsum("k,koc->oc", w, neigh))


def _time(fn, repeat: int) -> float:
    """Median CPU seconds per call (``time.thread_time``)."""
    fn()
    times = []
    for _ in range(repeat):
        t0 = time.thread_time()
        fn()
        times.append(time.thread_time() - t0)
    return float(np.median(times))


def synthetic_features(n: int, queries: int, incl: bool) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Config A upper-half features and outputs of the synthetic default database (6 subjects at
    24 Hz); the database is the first ``n`` frames, the queries come from the frames after it."""
    from sparsepose.core.features import input_quaternions, mean_pose, output_quaternions, to_reference
    from sparsepose.trainer.data import synth

    minutes = (n + 20 * queries) / 6 / 60 / 24 * 1.02
    ds = synth.generate(subjects=6, minutes=minutes, rate=24.0, seed=0)
    layout = HalfLayout.of(sensor_configuration("A"), "upper", incl)
    world = np.asarray(ds.quat, dtype=np.float64)
    f = input_quaternions(layout, world)
    o = output_quaternions(layout, world)
    feats = to_reference(f, mean_pose(f[:n:10])).astype(np.float32)
    outs = to_reference(o, mean_pose(o[:n:10])).astype(np.float32)
    return feats[:n], outs[:n], feats[n::20][:queries].astype(np.float64)


def _alternating(fast, slow, items: int, rounds: int = 3) -> tuple[float, float]:
    """Median CPU seconds per call (``time.thread_time``: the time this thread ran, so other
    processes on a shared machine do not inflate it) of ``fast(i)`` over ``items`` different queries
    run back to back, as a stream of queries runs, and of ``slow(i)`` over a tenth as many; the two
    blocks alternate ``rounds`` times so that both see the same machine state."""
    fast(0), slow(0)
    tf, ts = [], []
    for _ in range(rounds):
        for i in range(items):
            t0 = time.thread_time()
            fast(i)
            tf.append(time.thread_time() - t0)
        for i in range(max(1, items // 10)):
            t0 = time.thread_time()
            slow(i)
            ts.append(time.thread_time() - t0)
    return float(np.median(tf)), float(np.median(ts))


def bench_nns(n: int, k: int, incl: bool, queries: int) -> dict:
    feats, outs, qs = synthetic_features(n, queries, incl)
    s = feats.shape[1]
    queries = len(qs)
    t0 = time.perf_counter()
    db = nns.database(feats)
    t_build = time.perf_counter() - t0

    def fast(i: int) -> np.ndarray:
        return nns.predict(qs[i % queries][None], db, outs, k)[0]

    def slow(i: int) -> np.ndarray:
        return naive_query(qs[i % queries], feats, outs, k)

    diff = 0.0
    same = 0
    for i in range(min(queries, 20)):
        diff = max(diff, float(np.abs(qt.canonical(fast(i)) - qt.canonical(slow(i))).max()))
        idx, _d = nns.knn(qs[i : i + 1], db, k)
        same += int(len(set(idx[0]) & set(_naive_neighbours(qs[i], feats, k))))
    t_fast, t_slow = _alternating(fast, slow, queries)
    t_batch = _time(lambda: nns.predict(qs[:64], db, outs, k), 3) / min(64, queries)
    return {
        "S": s,
        "fast_ms": t_fast * 1e3,
        "naive_ms": t_slow * 1e3,
        "ratio": t_slow / t_fast,
        "batched_ms": t_batch * 1e3,
        "max_diff": diff,
        "same_neighbours": same / (min(queries, 20) * k),
        "build_s": t_build,
    }


def _naive_neighbours(query: np.ndarray, feats: np.ndarray, k: int) -> np.ndarray:
    d = np.zeros(feats.shape[0])
    for s in range(feats.shape[1]):
        d += np.arccos(np.clip(np.abs(feats[:, s].astype(np.float64) @ query[s].astype(np.float64)), 0.0, 1.0))
    return np.argsort(d)[:k]


def _mlp_half(rng: np.random.Generator) -> HalfModel:
    layout = HalfLayout.of(sensor_configuration("A"), "upper", False)
    sizes = (layout.n_features * 4, 250, 100, len(layout.outputs) * 4)
    layers = [
        DenseLayer(
            (rng.normal(size=(b, a)) / np.sqrt(a)).astype(np.float32),
            (0.1 * rng.normal(size=b)).astype(np.float32),
            i < len(sizes) - 2,
        )
        for i, (a, b) in enumerate(zip(sizes[:-1], sizes[1:], strict=True))
    ]
    ident = np.tile(qt.IDENTITY, (layout.n_features, 1)).astype(np.float32)
    return HalfModel(layout, ident, np.tile(qt.IDENTITY, (len(layout.outputs), 1)).astype(np.float32), layers)


def bench_mlp(rng: np.random.Generator) -> dict:
    from sparsepose.trainer.models.onnx_export import half_graph

    hm = _mlp_half(rng)
    x1 = rng.normal(size=(1, hm.n_inputs)).astype(np.float32)
    xb = rng.normal(size=(1024, hm.n_inputs)).astype(np.float32)
    layers32 = [(la.weight, la.bias, la.hidden) for la in hm.layers]

    def np32(x: np.ndarray) -> np.ndarray:
        for w, b, hidden in layers32:
            x = x @ w.T + b
            if hidden:
                np.clip(x, -1.0, 1.0, out=x)
        return x

    out = {
        "numpy64_1_us": _time(lambda: mlp_forward(hm.layers, x1), 2000) * 1e6,
        "numpy32_1_us": _time(lambda: np32(x1), 2000) * 1e6,
        "numpy32_batch_us": _time(lambda: np32(xb), 50) / 1024 * 1e6,
    }
    try:
        import onnxruntime as ort
    except ImportError:
        return out
    opts = ort.SessionOptions()
    opts.intra_op_num_threads = 1
    opts.inter_op_num_threads = 1
    sess = ort.InferenceSession(half_graph(hm, "upper").SerializeToString(), opts, providers=["CPUExecutionProvider"])
    out["onnxruntime_1_us"] = _time(lambda: sess.run(["raw"], {"features": x1}), 2000) * 1e6
    out["onnxruntime_batch_us"] = _time(lambda: sess.run(["raw"], {"features": xb}), 50) / 1024 * 1e6
    return out


def storage(n_features: int, n_out: int, hidden: tuple[int, ...], n_db: int) -> list[tuple[str, int, int]]:
    """(model, float bytes, quantised bytes) for one half."""
    sizes = (n_features * 4, *hidden, n_out * 4)
    w = sum(a * b for a, b in zip(sizes[:-1], sizes[1:], strict=True))
    b = sum(sizes[1:])
    mlp = (f"MLP {sizes}", 4 * (w + b), w + 4 * b + 8 * b)  # int8 weights, int32 bias, M and shift
    rows = [mlp]
    for p in (n_db, 4000, 1000, 300):
        per = (n_features + n_out) * 4
        rows.append((f"NNS P={p}", 4 * per * p, 2 * per * p))
    return rows


def _pose_errors(model, ds, frames: np.ndarray) -> tuple[float, float]:
    """Mean angle (deg) of the unsensed segments and mean joint position error (cm, FK with each
    frame's subject offsets) of a model on dataset frames."""
    from sparsepose.core.body import NUM_SEGMENTS
    from sparsepose.core.kinematics import joint_positions

    world = np.asarray(ds.quat[frames], dtype=np.float64)
    true = qt.canonical(qt.relative(world[:, :1], world))
    est = model.predict(world)
    unsensed = [i for i in range(NUM_SEGMENTS) if i not in set(model.config.indices)]
    ang = float(np.degrees(qt.angle_between(est[:, unsensed], true[:, unsensed])).mean())
    subj = ds.frame_subject()[frames]
    off, ends = ds.offsets[subj], ds.ends[subj]
    pos = np.linalg.norm(joint_positions(est, off, ends) - joint_positions(true, off, ends), axis=-1)[:, 1:23]
    return ang, float(pos.mean() * 100)


PRUNING_METHODS = (("kmeans", "mean"), ("kmeans", "medoid"), ("fps", "medoid"))


def bench_pruning(
    subjects: int,
    minutes: float,
    sizes: tuple[int, ...],
    ks: tuple[int, ...],
    full_ks: tuple[int, ...] = (20, 500),
    methods=PRUNING_METHODS,
) -> list[dict]:
    """Error against P and bytes: train NNS on all but the last synthetic subject, test on it."""
    from sparsepose.trainer.data import synth
    from sparsepose.trainer.models.samples import select_frames
    from sparsepose.trainer.models.train import TrainOptions, train

    ds = synth.generate(subjects=subjects, minutes=minutes, rate=24.0, seed=1)
    config = sensor_configuration("A")
    test_subject = ds.subjects[-1]
    test = select_frames(ds, subjects=[test_subject])
    rows: list[dict] = []

    def run(label: str, p: int | None, method: str, output: str, ks: tuple[int, ...]) -> None:
        t0 = time.perf_counter()
        model = train(
            ds,
            config,
            TrainOptions(
                kind="nns",
                exclude_subjects=(test_subject,),
                prototypes=p,
                prototype_method=method,
                prototype_output=output,
                k=max(ks),
            ),
        )
        seconds = time.perf_counter() - t0
        n_proto = sum(len(h.prototype_inputs) for h in model.halves.values() if h.prototype_inputs is not None)
        q14 = sum(
            2 * h.prototype_inputs.size + 2 * h.prototype_outputs.size
            for h in model.halves.values()
            if h.prototype_inputs is not None
        )
        for k in ks:
            for h in model.halves.values():
                if h.prototype_inputs is not None:
                    h.k = min(k, len(h.prototype_inputs))
            ang, cm = _pose_errors(model, ds, test)
            rows.append(
                {
                    "model": label,
                    "P": p,
                    "k": k,
                    "bytes_q14": q14,
                    "train_s": seconds,
                    "angle_deg": ang,
                    "position_cm": cm,
                    "prototypes_both_halves": n_proto,
                    "train_frames": model.meta["training_frames"],
                    "test_frames": int(len(test)),
                }
            )

    run("full database", None, "kmeans", "mean", full_ks)
    for p in sizes:
        for method, output in methods:
            run(f"{method}/{output}", p, method, output, ks)
    return rows


def print_pruning(rows: list[dict]) -> None:
    first = rows[0]
    print(
        f"NNS prototype pruning, configuration A, synthetic data: train {first['train_frames']} frames, "
        f"test {first['test_frames']} frames (last subject)"
    )
    print(f"  {'model':<16} {'P':>6} {'bytes Q14':>11} {'train s':>8} {'k':>4} {'angle deg':>10} {'joint cm':>9}")
    for r in rows:
        p = "all" if r["P"] is None else str(r["P"])
        print(
            f"  {r['model']:<16} {p:>6} {r['bytes_q14']:>11,} {r['train_s']:>8.1f} {r['k']:>4} "
            f"{r['angle_deg']:>10.2f} {r['position_cm']:>9.2f}"
        )


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--n", type=int, default=124_000)
    ap.add_argument("--k", type=int, default=500)
    ap.add_argument("--queries", type=int, default=200)
    ap.add_argument(
        "--pruning", action="store_true", help="instead: NNS error against the number of prototypes P and bytes"
    )
    ap.add_argument("--subjects", type=int, default=4, help="--pruning: synthetic subjects (the last one tests)")
    ap.add_argument("--minutes", type=float, default=8.0, help="--pruning: minutes per subject at 24 Hz")
    args = ap.parse_args()
    if args.pruning:
        print_pruning(bench_pruning(args.subjects, args.minutes, (100, 300, 1000, 3000), (5, 20)))
        return
    rng = np.random.default_rng(0)
    print(f"NNS, one query, N={args.n}, k={args.k}, one core (median); synthetic data, config A upper half,")
    print("S = 2 features (upper arms) or 3 (with the pelvis inclination)")
    print(
        f"{'S':>3} {'fast ms':>9} {'naive ms':>9} {'ratio':>7} {'batched ms/q':>13} {'max |diff|':>11} "
        f"{'same nbrs':>10} {'index s':>8}"
    )
    for incl in (False, True):
        r = bench_nns(args.n, args.k, incl, args.queries)
        print(
            f"{r['S']:>3} {r['fast_ms']:>9.3f} {r['naive_ms']:>9.3f} {r['ratio']:>6.1f}x "
            f"{r['batched_ms']:>13.3f} {r['max_diff']:>11.2e} {100 * r['same_neighbours']:>9.2f}% "
            f"{r['build_s']:>8.2f}"
        )
    print("\nMLP (250, 100), config A upper half, one core (median, microseconds per sample)")
    for key, val in bench_mlp(rng).items():
        print(f"  {key:<22} {val:>9.1f}")
    print("\nStorage per half (config A upper: 2 features, 7 outputs), bytes")
    print(f"  {'model':<34} {'float32':>12} {'quantised':>12}")
    for name, f, q in storage(2, 7, (250, 100), args.n):
        print(f"  {name:<34} {f:>12,} {q:>12,}")


if __name__ == "__main__":
    main()
