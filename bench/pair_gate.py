"""Would an α that depends on the NNS's nearest distance beat a fixed one? (a probe, an upper bound)

    python bench/pair_gate.py --data /tmp/acc/bandai.spd --folds normal,active,sad,proud \
        [--hidden 64,32] [--prototypes 1000] [--out R.json]

Per held-out subject the paper's MLP (``--hidden``) and ``nns-motion-fit`` (``--prototypes``) of
``sparsepose train`` are trained on the others (at most 20 000 training frames, as the beyond-paper
runs) and their quantised estimates combined per half by the rule of ``sparsepose.core.combine``
(sign-aligned weighted average, the MLP's weight α):

* fixed α ∈ ``FIXED`` (what ``mlp+nns`` runs);
* gated: α = ``lo`` where the NNS's nearest prototype (eq. 1, Q14 inputs) is nearer than τ, else
  ``hi``, τ the q-quantile of the held-out frames' own nearest distances pooled over ``--folds``.

Why: an NNS can only answer with poses near its prototypes; where a query is far from all of them
(a movement the training styles do not hold) the MLP's smooth function may be the better guess.
**The gated rows are an upper bound, not a learner**: τ, lo and hi are read off the test frames, and
no inner fold chose them. A device would need the distance-gated rule in ``sp_combine`` (not built).
"""

from __future__ import annotations

import argparse
import json
import sys

import numpy as np

from sparsepose.core import fakequant, nns
from sparsepose.core.body import SEGMENT_INDEX, sensor_configuration
from sparsepose.core.combine import combine_pair
from sparsepose.core.errors import SparseposeError
from sparsepose.core.model import PoseModel
from sparsepose.trainer.evaluate.runner import evaluate, gather, past_inputs, sensed_inputs
from sparsepose.trainer.models.ensemble_cv import score
from sparsepose.trainer.models.nns_motion import DEFAULT_PROTOTYPES
from sparsepose.trainer.models.recipe_cv import frame_stride, load_at_rate, trials_of
from sparsepose.trainer.models.temporal_cv import pooled
from sparsepose.trainer.models.train import TrainOptions, train

FIXED = (0.0, 0.125, 0.25, 0.5)
GATES = ((0.5, 0.0, 0.25), (0.75, 0.0, 0.25), (0.75, 0.0, 0.5), (0.75, 0.125, 0.5), (0.9, 0.125, 0.5))


def nearest_distance(model: PoseModel, inputs: np.ndarray, past: np.ndarray | None) -> dict[str, tuple]:
    """Per half: (eq. 1 distance of each frame's nearest prototype, the half's output columns)."""
    col = {s: j for j, s in enumerate(model.config.segments)}
    out = {}
    for half, hm in model.halves.items():
        if not hm.layout.outputs or hm.prototype_inputs is None:
            continue
        cols = [col[s] for s in hm.layout.inputs]
        feats = fakequant.fake_quant_input(hm.features(inputs[:, cols], None if past is None else past[:, cols]))
        db = nns.as_database(fakequant.fake_quant_input(hm.prototype_inputs))
        _, dist = nns.knn(feats.astype(np.float32), db, 1)
        out[half] = (dist[:, 0], [SEGMENT_INDEX[s] for s in hm.layout.outputs])
    return out


def blend(e_mlp: np.ndarray, e_nns: np.ndarray, halves: dict[str, tuple], alpha_of) -> np.ndarray:  # type: ignore[no-untyped-def]
    """The pair rule (:func:`sparsepose.core.combine.combine_pair`) per half with a per-frame α
    (``alpha_of(distances, half)``); the other segments are the NNS's."""
    est = np.array(e_nns, dtype=np.float64)
    for half, (dist, cols) in halves.items():
        alpha = alpha_of(dist, half)
        for a in np.unique(alpha):
            rows = np.flatnonzero(alpha == a)[:, None]
            est[rows, cols] = combine_pair(e_mlp[rows, cols], e_nns[rows, cols], float(a))
    return est.astype(np.float32)


def main(argv: list[str] | None = None) -> int:
    p = argparse.ArgumentParser(description=__doc__, formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--data", required=True)
    p.add_argument("--folds", required=True)
    p.add_argument("--config", default="D")
    p.add_argument("--hidden", default="250,100")
    p.add_argument("--prototypes", type=int, default=DEFAULT_PROTOTYPES)
    p.add_argument("--out", default=None)
    a = p.parse_args(argv)
    try:
        ds = load_at_rate(a.data)
        cfg = sensor_configuration(a.config)
        hidden = tuple(int(v) for v in a.hidden.split(","))
        for s in a.folds.split(","):
            ds.subject_index(s)
    except (SparseposeError, OSError, ValueError) as exc:
        print(f"error: {exc}", file=sys.stderr)
        return 2
    folds = []
    for test in a.folds.split(","):
        part = ds.select_trials(trials_of(ds, set(ds.subjects) - {test}))
        stride = frame_stride(part.frames, 20_000)
        trials = trials_of(ds, {test})
        data = gather(ds, trials)
        m_mlp = train(part, cfg, TrainOptions(kind="mlp", hidden=hidden, frame_stride=stride))
        m_nns = train(part, cfg, TrainOptions(kind="nns-motion-fit", prototypes=a.prototypes, frame_stride=stride))
        e_mlp, e_nns = (evaluate(m, data, fake_quant=True)[1] for m in (m_mlp, m_nns))
        inputs = sensed_inputs(data, cfg)
        assert m_nns.baseline is not None
        halves = nearest_distance(m_nns, inputs, past_inputs(m_nns, inputs, data))
        folds.append({"test": test, "trials": trials, "e_mlp": e_mlp, "e_nns": e_nns, "halves": halves})
        print(f"[{test}] trained", file=sys.stderr, flush=True)
    mean = m_nns.baseline.rel

    def pooled_cm(alpha_of) -> dict:  # type: ignore[no-untyped-def]
        per = {
            f["test"]: score(blend(f["e_mlp"], f["e_nns"], f["halves"], alpha_of), mean, cfg, ds, f["trials"])
            for f in folds
        }
        return {"cm": pooled(list(per.values()))} | {t: round(r["cm"], 3) for t, r in per.items()}

    rows = {f"fixed α {al:g}": pooled_cm(lambda d, _h, al=al: np.full(len(d), al)) for al in FIXED}
    for q, lo, hi in GATES:
        tau = {h: float(np.quantile(np.concatenate([f["halves"][h][0] for f in folds]), q)) for h in folds[0]["halves"]}
        rows[f"gated q{q:g} α {lo:g}/{hi:g} (oracle τ)"] = pooled_cm(
            lambda d, h, tau=tau, lo=lo, hi=hi: np.where(d > tau[h], hi, lo)
        )
    for name, r in rows.items():
        print(f"{name:34s} {r['cm']:.3f}  " + "  ".join(f"{t} {v:.2f}" for t, v in r.items() if t != "cm"))
    if a.out:
        with open(a.out, "w") as fh:
            json.dump({"argv": sys.argv[1:] if argv is None else argv, "rows": rows}, fh, indent=1)
    return 0


if __name__ == "__main__":
    sys.exit(main())
