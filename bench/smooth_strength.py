"""How much lag a smoother needs to bring a learner's jitter down to the recording's (a probe, float).

    python bench/smooth_strength.py --data /tmp/acc/bandai.spd --learner nns-motion-fit \
        --folds active,normal,sad [--out R.json]

Per held-out subject the learner of ``sparsepose train`` (at most 20 000 training frames, as the
beyond-paper runs) is trained on the others and its quantised estimates are smoothed, per estimated
segment and per trial, by an exponential moving average ``y ← nlerp(y, x, α)`` with α = ½, ⅓, ¼, ⅕
(a lag of 1, 2, 3, 4 frames; α = ½ is the device smoother's floor, which at 30–120 Hz is what it
does below fast motion), by two such averages in series (``CASCADES``), by the device smoother's
float twin (``trainer/evaluate/smoothing.py``), the same twice (the device's two filters, STREAM_START
flag bit 2), and the device smoother followed by α = ½.
Scored by ``ensemble_cv.score``: joint position error, jitter, the recording's jitter. Of these the
device runs its smoother, once or twice (docs/protocol.md 3.4).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from sparsepose.core.body import sensor_configuration
from sparsepose.trainer.evaluate.runner import estimated_columns, evaluate, gather
from sparsepose.trainer.evaluate.smoothing import smooth_sequence
from sparsepose.trainer.models.ensemble_cv import score
from sparsepose.trainer.models.recipe_cv import frame_stride, load_at_rate, trials_of
from sparsepose.trainer.models.temporal_cv import pooled
from sparsepose.trainer.models.train import TrainOptions, train

ALPHAS = {"ema 1/2": 1 / 2, "ema 1/3": 1 / 3, "ema 1/4": 1 / 4, "ema 1/5": 1 / 5}
# Two moving averages in a row, each with factor a: a lag of 2(1 − a)/a frames, and at the Nyquist
# rate a gain of (a / (2 − a))² instead of one stage's α / (2 − α) — the third difference that
# jitter measures is mostly the highest frequencies, so a cascade buys more jitter per frame of lag.
CASCADES = {"cascade 2/3 (lag 1)": 2 / 3, "cascade 3/5 (lag 1.3)": 3 / 5, "cascade 1/2 (lag 2)": 1 / 2}


def ema(est: np.ndarray, segments: list[tuple[int, int]], cols: list[int], alpha: float) -> np.ndarray:
    """``y ← normalise((1 − α) y + α x)`` per trial and column, x sign-aligned to y; the first frame passes."""
    out = np.asarray(est, dtype=np.float64).copy()
    for a, b in segments:
        y = out[a, cols].copy()
        for t in range(a, b):
            x = out[t, cols]
            x = np.where((x * y).sum(-1, keepdims=True) < 0, -x, x)
            y = (1 - alpha) * y + alpha * x
            y /= np.linalg.norm(y, axis=-1, keepdims=True)
            out[t, cols] = y
    return out


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="python bench/smooth_strength.py", description=__doc__)
    p.add_argument("--data", required=True)
    p.add_argument("--learner", default="best")
    p.add_argument("--folds", required=True, help="held-out subjects, comma-separated")
    p.add_argument("--max-train-frames", type=int, default=20000)
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    ds = load_at_rate(a.data)
    cfg = sensor_configuration("D")
    cols = estimated_columns(cfg)
    res: dict[str, list[dict]] = {}
    for test_subject in a.folds.split(","):
        part = ds.select_trials(trials_of(ds, set(ds.subjects) - {test_subject}))
        opts = TrainOptions(kind=a.learner, frame_stride=frame_stride(part.frames, a.max_train_frames))
        model = train(part, cfg, opts)
        test = trials_of(ds, {test_subject})
        data = gather(ds, test)
        est = evaluate(model, data, fake_quant=True)[1]
        variants = {"raw": est, "device smoother (float)": smooth_sequence(est, data.frame_rate, data.segments, cols)}
        variants.update({name: ema(est, data.segments, cols, al) for name, al in ALPHAS.items()})
        variants.update(
            {name: ema(ema(est, data.segments, cols, a), data.segments, cols, a) for name, a in CASCADES.items()}
        )
        dev = variants["device smoother (float)"]
        variants["device smoother twice"] = smooth_sequence(dev, data.frame_rate, data.segments, cols)
        variants["device smoother + ema 1/2"] = ema(dev, data.segments, cols, 1 / 2)
        assert model.baseline is not None
        for name, v in variants.items():
            res.setdefault(name, []).append(score(v.astype(np.float32), model.baseline.rel, cfg, ds, test))
        print(test_subject, {n: round(r[-1]["cm"], 2) for n, r in res.items()}, file=sys.stderr, flush=True)
    summary = {n: {"cm": pooled(r), "jitter_m_s3": pooled(r, "jitter_m_s3")} for n, r in res.items()}
    summary["recording"] = {"jitter_m_s3": pooled(res["raw"], "truth_jitter_m_s3")}
    text = json.dumps({"argv": argv if argv is not None else sys.argv[1:], "summary": summary}, indent=1)
    print(text)
    if a.out:
        with open(a.out, "w") as fh:
            fh.write(text)
    return 0


if __name__ == "__main__":
    sys.exit(main())
