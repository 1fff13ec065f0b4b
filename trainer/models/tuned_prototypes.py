"""Prototype inputs tuned by gradient descent through eqs. 1–3 (the pruned NNS's search table).

A pruned NNS's prototypes are k-means centres of its database (:mod:`.prototypes`): they cover the
feature space where frames are dense, whatever those frames' outputs. Eq. 2's answer to a query is
a function of the prototypes' *inputs* too, through the eq. 1 distances and the eq. 3 weights

    d_n = (1/S) Σ_s 2 arccos |⟨q_s, p_n,s⟩|,   w_n = (max_k d − d_n) / Σ_k (max_k d − d_l),
    ŷ = normalise(Σ_n w_n σ_n o_n)   (σ_n the sign that aligns o_n with the nearest's output)

which is differentiable in ``p`` and ``o`` for a fixed set of k nearest prototypes. ``tune`` moves
both by Adam on the database frames' output error ``1 − |⟨ŷ_o, y_o⟩|`` (per segment; ≈ angle²/8),
re-selecting the k nearest for every batch, with each prototype input renormalised to unit
quaternions after each step (the model format and the firmware store unit quaternions). It is
learning vector quantisation for a regressor: prototypes drift to where the answers need them.
The caller then refits the outputs in closed form (:func:`.fitted_outputs.fit`, with its bound),
so that the table keeps the fit's guarantees. Only table values change: P, k, eqs. 1–3, the model
file and the firmware stay as they are.

Measured (docs/results/beyond-paper.md section 15): it lowers the database's own loss and does not
carry over to an unseen style — Bandai-Namco ``active`` 2.94 cm without, 2.96 / 2.98 / 3.15 / 3.39
with 5 passes at 1e-4 / 3e-4, 3 at 2e-3 and 5 at 2e-3; ``normal`` 6.20 → 6.20. So no learner uses it
(research step ``gN`` of :mod:`.nns_recipe_cv`); ``LEARNING_RATE`` is the least harmful step measured.
"""

from __future__ import annotations

from typing import TYPE_CHECKING

import numpy as np

from sparsepose.core.errors import SparseposeError

from . import fitted_outputs

if TYPE_CHECKING:
    import torch

#: Adam's step (unit-quaternion components) and the batch of database frames per step.
LEARNING_RATE = 1e-4
BATCH = 2048


def tune(
    features: np.ndarray,
    targets: np.ndarray,
    proto_in: np.ndarray,
    proto_out: np.ndarray,
    k: int,
    epochs: int,
    seed: int = 0,
    lr: float = LEARNING_RATE,
) -> tuple[np.ndarray, np.ndarray, dict]:
    """Tuned (inputs (P, S, 4), outputs (P, O, 4), info) for the database ``features`` (N, S, 4) /
    ``targets`` (N, O, 4) from the prototypes ``proto_in`` / ``proto_out``; ``epochs`` passes."""
    import torch

    if epochs < 0:
        raise SparseposeError(f"the prototype tuning's epochs must not be negative, not {epochs}")
    p = int(proto_in.shape[0])
    k = min(int(k), p)
    if epochs == 0 or p < 2 or proto_out.shape[1] == 0:
        return np.asarray(proto_in, np.float32), np.asarray(proto_out, np.float32), {"epochs": 0}
    gen = torch.Generator().manual_seed(int(seed))
    x_all = torch.as_tensor(np.asarray(features, np.float32))
    y_all = torch.as_tensor(np.asarray(targets, np.float32))
    pin = torch.nn.Parameter(torch.as_tensor(np.asarray(proto_in, np.float32)).clone())
    pout = torch.nn.Parameter(torch.as_tensor(np.asarray(proto_out, np.float32)).clone())
    opt = torch.optim.Adam([pin, pout], lr=lr)
    n = x_all.shape[0]
    losses: list[float] = []
    for _ in range(int(epochs)):
        order = torch.randperm(n, generator=gen)
        total = 0.0
        for b0 in range(0, n, BATCH):
            rows = order[b0 : b0 + BATCH]
            loss = _loss(x_all[rows], y_all[rows], pin, pout, k)
            opt.zero_grad()
            loss.backward()
            opt.step()
            with torch.no_grad():
                pin.div_(pin.norm(dim=-1, keepdim=True))
                pout.div_(pout.norm(dim=-1, keepdim=True))
            total += float(loss.detach()) * len(rows)
        losses.append(total / n)
    info = {
        "epochs": int(epochs),
        "lr": float(lr),
        "loss_per_epoch": [round(v, 6) for v in losses],
        "mean_input_moved_deg": fitted_outputs.held_out_error_deg(pin.detach().numpy(), proto_in),
    }
    return pin.detach().numpy().astype(np.float32), pout.detach().numpy().astype(np.float32), info


def _loss(x: torch.Tensor, y: torch.Tensor, pin: torch.Tensor, pout: torch.Tensor, k: int) -> torch.Tensor:
    """Mean 1 − |⟨ŷ, y⟩| over the batch's frames and output segments (eqs. 1–3 as in the module doc)."""
    import torch

    s = x.shape[1]
    with torch.no_grad():  # which k are nearest: a selection, not differentiated
        dots = torch.einsum("bsc,psc->bps", x, pin).abs().clamp(max=1.0)
        d = (2.0 / s) * torch.arccos(dots).sum(-1)
        idx = torch.topk(d, k, dim=1, largest=False).indices  # (B, k), nearest first
    near = pin[idx]  # (B, k, S, 4)
    dk = (2.0 / s) * torch.arccos(torch.einsum("bsc,bksc->bks", x, near).abs().clamp(max=1.0 - 1e-6)).sum(-1)
    gap = dk.max(dim=1, keepdim=True).values - dk + 1e-9
    w = gap / gap.sum(dim=1, keepdim=True)  # (B, k)
    outs = pout[idx]  # (B, k, O, 4)
    sign = torch.sign((outs * outs[:, :1]).sum(-1, keepdim=True)).detach()
    sign = torch.where(sign == 0, torch.ones_like(sign), sign)
    pred = (w[:, :, None, None] * sign * outs).sum(1)
    pred = pred / pred.norm(dim=-1, keepdim=True).clamp(min=1e-12)
    return (1.0 - (pred * y).sum(-1).abs()).mean()
