"""The combination learner's rule (``mlp+nns``): the sign-aligned weighted average of two members.

Per output segment of a half, with ``q_m`` the MLP's and ``q_n`` the NNS's raw output quaternion
(reference-relative, before the output stage) and the weight ``α`` of the MLP::

    u_m = q_m / ‖q_m‖,   u_n = q_n / ‖q_n‖
    u_n ← −u_n  when ⟨u_m, u_n⟩ < 0          (q and −q are the same rotation)
    y   = (α u_m + (1 − α) u_n) / ‖α u_m + (1 − α) u_n‖

and ``α = 1`` / ``α = 0`` return ``u_m`` / ``u_n`` (exactly the member). Why: the two learners err
differently (an MLP smooths, a k-NN search snaps to recorded poses), so on people the model has not
seen their average has less variance than either (docs/learners.md, trainer/models/ensemble_cv.py).
After the flip ``‖y‖² = α² + (1 − α)² + 2α(1 − α)|⟨u_m, u_n⟩| ≥ 1/2``: the sum never cancels. It is
:func:`sparsepose.trainer.models.ensemble.combine` for two members, applied to the raw outputs: the
output stage rotates by the same fixed reference for both members, so averaging before or after it
is the same.

On the device ``α`` is the Q14 integer :func:`alpha_q14` (``α · 2^14`` rounded, 0..16384) and the
rule runs in integers: ``codegen/golden_combine.py`` (the golden model) and
``firmware/src/sp_combine.c``; the fake-quantised float prediction uses the same quantised ``α``.
"""

from __future__ import annotations

import math

import numpy as np

from sparsepose.core import quaternion as qt
from sparsepose.core.errors import SparseposeError
from sparsepose.core.quantisation import Q_ONE

#: The combination's members, in the order the model file and the firmware run them.
MEMBERS = ("mlp", "nns")


def check_alpha(alpha: float) -> float:
    """``alpha`` as a float in [0, 1], refusing anything else with a clear error."""
    a = float(alpha)
    if not (math.isfinite(a) and 0.0 <= a <= 1.0):
        raise SparseposeError(f"the combination weight α must be in [0, 1], not {alpha!r}")
    return a


def alpha_q14(alpha: float) -> int:
    """The device's α: ``round(α · 2^14)`` in 0..16384 (Q14, the scheme's ``Q_ONE`` is 1)."""
    return int(math.floor(check_alpha(alpha) * Q_ONE + 0.5))


def quantised_alpha(alpha: float) -> float:
    """The device's α as a float (``alpha_q14(alpha) / 2^14``): what the fake-quantised prediction uses."""
    return alpha_q14(alpha) / Q_ONE


def combine_pair(q_m: np.ndarray, q_n: np.ndarray, alpha: float) -> np.ndarray:
    """The rule of the module doc on (..., 4) float quaternions (any norm > 0): unit (..., 4)."""
    a = check_alpha(alpha)
    u_m = qt.normalize(np.asarray(q_m, dtype=np.float64))
    u_n = qt.normalize(np.asarray(q_n, dtype=np.float64))
    if a == 1.0:
        return u_m
    if a == 0.0:
        return u_n
    sign = np.where(np.sum(u_m * u_n, axis=-1, keepdims=True) < 0, -1.0, 1.0)
    return qt.normalize(a * u_m + (1.0 - a) * sign * u_n)
