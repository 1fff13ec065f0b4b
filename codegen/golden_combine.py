"""The combination rule of an ``mlp+nns`` model in integers: the golden twin of firmware/src/sp_combine.c.

The rule and the reason are in :mod:`sparsepose.core.combine`; here it is operation for operation,
on the Q14 raw outputs ``q_m`` (the MLP's last layer) and ``q_n`` (the NNS's eq. 2 blend) of one
output quaternion, with ``α`` in Q14 (``a`` = 0..16384 = ``Q_ONE``):

1. ``u_m = normalize(q_m)``, ``u_n = normalize(q_n)`` (:func:`.golden.normalize`, the firmware's
   ``sp_normalize``: components within ±2^14);
2. ``a = Q_ONE`` → ``u_m``; ``a = 0`` → ``u_n`` (exactly the member's output stage);
3. ``d = Σ u_m·u_n`` (exact, |d| ≤ 2^30); ``u_n ← −u_n`` when ``d < 0``;
4. ``s = a·u_m + (Q_ONE − a)·u_n`` (exact int32: |s| ≤ 2^14 · 2^14 = 2^28);
5. ``t = (s + 2^13) >> 14`` (round half up to Q14, |t| ≤ 2^14: int16 without saturation);
6. ``normalize(t)`` — a unit Q14 quaternion; the output stage then only rotates it by the output
   reference (no second normalisation).
"""

from __future__ import annotations

import numpy as np

from sparsepose.core.errors import SparseposeError
from sparsepose.core.quantisation import Q_FRAC_BITS, Q_ONE, round_shift

from . import golden  # normalize, read at call time (golden imports this module)


def combine_q14(q_m: np.ndarray, q_n: np.ndarray, alpha_q14: int) -> np.ndarray:
    """(..., 4) Q14 raw outputs of the two members → (..., 4) unit Q14 (module doc, steps 1-6)."""
    a = int(alpha_q14)
    if not 0 <= a <= Q_ONE:
        raise SparseposeError(f"the combination weight α = {a} / 2^14 is outside 0..{Q_ONE}")
    u_m = golden.normalize(q_m)
    u_n = golden.normalize(q_n)
    if a == Q_ONE:
        return u_m
    if a == 0:
        return u_n
    dot = np.sum(u_m * u_n, axis=-1, keepdims=True)
    u_n = np.where(dot < 0, -u_n, u_n)
    s = np.int64(a) * u_m + np.int64(Q_ONE - a) * u_n
    return golden.normalize(round_shift(s, Q_FRAC_BITS))
