"""Pose models with random parameters, for exercising the integer path (codegen, firmware, budget).

They are real :class:`~sparsepose.core.model.PoseModel` objects — only the parameters are
drawn instead of trained — so everything downstream (golden model, headers, firmware) runs exactly
as for a trained model. Accuracy figures always come from trained models (``bench/``).
"""

from __future__ import annotations

import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core.body import HALVES, sensor_configuration
from sparsepose.core.features import HalfLayout
from sparsepose.core.model import DenseLayer, HalfModel, PoseModel
from sparsepose.core.modelfile import content_hash


def _unit(rng: np.random.Generator, shape: tuple[int, ...], spread: float) -> np.ndarray:
    """Canonical unit quaternions near the identity (rotation vectors of std ``spread`` rad)."""
    q = qt.from_rotvec(rng.normal(scale=spread, size=shape + (3,)))
    return qt.canonical(qt.normalize(q)).astype(np.float32)


def random_pose_model(
    kind: str = "mlp",
    config: str = "D",
    hidden: tuple[int, ...] = (250, 100),
    n_prototypes: int = 256,
    k: int = 8,
    pelvis_inclination: bool = True,
    seed: int = 0,
    weight_gain: float = 1.0,
) -> PoseModel:
    rng = np.random.default_rng(seed)
    cfg = sensor_configuration(config)
    halves = {}
    for half in HALVES:
        lay = HalfLayout.of(cfg, half, pelvis_inclination)
        in_ref = _unit(rng, (lay.n_features,), 0.3)
        out_ref = _unit(rng, (len(lay.outputs),), 0.3)
        if not lay.outputs:
            halves[half] = HalfModel(lay, in_ref, out_ref)
            continue
        if kind == "mlp":
            dims = [lay.n_features * 4, *hidden, len(lay.outputs) * 4]
            layers = []
            for i in range(len(dims) - 1):
                w = rng.normal(scale=weight_gain / np.sqrt(dims[i]), size=(dims[i + 1], dims[i]))
                b = rng.normal(scale=0.1, size=dims[i + 1])
                if i == len(dims) - 2:  # bias the output towards the identity quaternion
                    b = b + np.tile([0.8, 0.0, 0.0, 0.0], len(lay.outputs))
                layers.append(DenseLayer(w.astype(np.float32), b.astype(np.float32), i < len(dims) - 2))
            halves[half] = HalfModel(lay, in_ref, out_ref, layers=layers)
        else:
            pin = _unit(rng, (n_prototypes, lay.n_features), 0.6)
            pout = _unit(rng, (n_prototypes, len(lay.outputs)), 0.6)
            halves[half] = HalfModel(lay, in_ref, out_ref, prototype_inputs=pin, prototype_outputs=pout, k=k)
    model = PoseModel(kind, cfg, pelvis_inclination, halves, {"synthetic": True, "seed": seed})
    model.content_hash = content_hash(model)
    return model


def random_world(config: str, n: int, seed: int = 0, spread: float = 0.7) -> np.ndarray:
    """(n, n_sensors, 4) float world orientations of the configuration's sensors (pelvis first)."""
    rng = np.random.default_rng(seed)
    cfg = sensor_configuration(config)
    pelvis = qt.multiply(
        qt.from_axis_angle(np.array([0.0, 0.0, 1.0]), rng.uniform(-np.pi, np.pi, n)),
        qt.from_rotvec(rng.normal(scale=0.15, size=(n, 3))),
    )
    rel = qt.from_rotvec(rng.normal(scale=spread, size=(n, len(cfg.segments) - 1, 3)))
    others = qt.multiply(pelvis[:, None], rel)
    return np.concatenate([pelvis[:, None], others], axis=1)
