"""The eager learner: a torch MLP with hardtanh hidden layers and quantisation-aware training.

Inputs are the flattened reference-relative feature quaternions of a half, outputs the components of
its reference-relative output quaternions (the prediction is normalised per quaternion afterwards).

Loss: per output quaternion ``min(|y - t|^2, |y + t|^2)``, averaged. It is invariant to the sign of
the target (the double cover), and, unlike an angle loss, still pulls the raw output towards unit
norm, which keeps the int16 output layer well inside its range.

Training: Adam, mini-batches, early stopping after ``patience`` (6) epochs without improvement of the
validation loss (the best weights are kept), at most ``max_epochs``. With QAT, the float model is
fine-tuned with the integer scheme of :mod:`sparsepose.core.quantisation` faked in the forward
pass — per-output-channel int8 weights, int32-grid biases, Q14 inputs, requantisation to Q14 with
round half up and hardtanh/int16 saturation — with straight-through gradients, again with early
stopping on the fake-quantised validation loss.
"""

from __future__ import annotations

import time
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np
import torch
from torch import nn

from sparsepose.core.model import DenseLayer
from sparsepose.core.quantisation import (
    Q_ONE,
    ArrayOps,
    act_limits,
    bias_grid,
    input_grid,
    round_half_up,
    weight_grid,
    weight_scales,
)

from .progress import Progress, as_progress, torch_thread_limit

DEFAULT_HIDDEN = (250, 100)


#: The scheme's rules (sparsepose.core.quantisation) evaluated with torch operations (float32).
TORCH_OPS = ArrayOps(
    real=lambda x: x,
    floor=torch.floor,
    sign=torch.sign,
    abs=torch.abs,
    clip=torch.clamp,
    where=torch.where,
    row_max=lambda x: torch.amax(x, dim=1),
)


def _ste(x: torch.Tensor, q: torch.Tensor) -> torch.Tensor:
    """Forward ``q``, backward identity (straight-through estimator)."""
    return x + (q - x).detach()


def fake_quant_weight(w: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
    """Per-output-channel symmetric int8 grid (scale from the current weights); returns (w_fq, scale)."""
    s = weight_scales(w.detach(), TORCH_OPS)
    return _ste(w, weight_grid(w, s, TORCH_OPS) * s[:, None]), s


def fake_quant_bias(b: torch.Tensor, s: torch.Tensor) -> torch.Tensor:
    """The int32 accumulator-scale grid ``round_half_away(b * 2**14 / s) * s / 2**14``."""
    return _ste(b, bias_grid(b, s, TORCH_OPS) * s / Q_ONE)


def fake_quant_q14(x: torch.Tensor, hidden: bool) -> torch.Tensor:
    """Requantisation to Q14 (round half up), then the layer's saturation (hardtanh or int16), in real units."""
    lo, hi = act_limits(hidden)
    return torch.clamp(_ste(x, round_half_up(x * Q_ONE, TORCH_OPS) / Q_ONE), lo / Q_ONE, hi / Q_ONE)


def quantize_input(x: torch.Tensor) -> torch.Tensor:
    """Inputs on the Q14 grid with int16 saturation (no gradient is needed through them)."""
    return input_grid(x, TORCH_OPS) / Q_ONE


class MLP(nn.Module):
    def __init__(self, n_in: int, hidden: tuple[int, ...], n_out: int) -> None:
        super().__init__()
        sizes = (n_in, *hidden, n_out)
        self.linears = nn.ModuleList(nn.Linear(a, b) for a, b in zip(sizes[:-1], sizes[1:], strict=True))
        self.qat = False

    def layers(self) -> list[nn.Linear]:
        """The dense layers in order (``nn.ModuleList`` iterates as plain ``Module``s)."""
        return [lin for lin in self.linears if isinstance(lin, nn.Linear)]

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        last = len(self.linears) - 1
        if self.qat:
            x = quantize_input(x)
        for i, lin in enumerate(self.layers()):
            hidden = i < last
            if self.qat:
                w, s = fake_quant_weight(lin.weight)
                x = x @ w.T + fake_quant_bias(lin.bias, s)
                x = fake_quant_q14(x, hidden)
            else:
                x = lin(x)
                if hidden:
                    x = torch.clamp(x, -1.0, 1.0)  # hardtanh
        return x

    def dense_layers(self) -> list[DenseLayer]:
        last = len(self.linears) - 1
        return [
            DenseLayer(
                lin.weight.detach().numpy().astype(np.float32).copy(),
                lin.bias.detach().numpy().astype(np.float32).copy(),
                i < last,
            )
            for i, lin in enumerate(self.layers())
        ]


def quaternion_loss(y: torch.Tensor, t: torch.Tensor) -> torch.Tensor:
    """Mean over quaternions of ``min(|y - t|^2, |y + t|^2)``; y, t: (B, n_out * 4)."""
    y = y.reshape(y.shape[0], -1, 4)
    t = t.reshape(t.shape[0], -1, 4)
    minus = ((y - t) ** 2).sum(-1)
    plus = ((y + t) ** 2).sum(-1)
    return torch.minimum(minus, plus).mean()


@dataclass
class FitConfig:
    hidden: tuple[int, ...] = DEFAULT_HIDDEN
    max_epochs: int = 1000
    patience: int = 6
    qat: bool = True
    qat_epochs: int = 100
    lr: float = 1e-3
    qat_lr: float = 2e-4
    batch_size: int = 256
    max_seconds: float | None = None
    seed: int = 0


@dataclass
class FitResult:
    layers: list[DenseLayer]
    info: dict = field(default_factory=dict)


def _evaluate(model: MLP, x: torch.Tensor, y: torch.Tensor) -> float:
    with torch.no_grad():
        total, n = 0.0, 0
        for b0 in range(0, x.shape[0], 8192):
            xb, yb = x[b0 : b0 + 8192], y[b0 : b0 + 8192]
            total += float(quaternion_loss(model(xb), yb)) * xb.shape[0]
            n += xb.shape[0]
    return total / max(n, 1)


def _phase(
    model: MLP,
    x_train: Callable[[int], np.ndarray],
    y: torch.Tensor,
    xv: torch.Tensor,
    yv: torch.Tensor,
    cfg: FitConfig,
    lr: float,
    max_epochs: int,
    deadline: float | None,
    rng: np.random.Generator,
    progress: Progress,
    name: str,
) -> dict:
    opt = torch.optim.Adam(model.parameters(), lr=lr)
    progress.stage(f"{name} epochs", max_epochs, "epoch")
    best = _evaluate(model, xv, yv)
    best_state = {k: v.clone() for k, v in model.state_dict().items()}
    stale, epochs, history = 0, 0, [best]
    stopped = "max_epochs"
    for epoch in range(max_epochs):
        x = torch.from_numpy(np.asarray(x_train(epoch), dtype=np.float32))
        perm = torch.from_numpy(rng.permutation(x.shape[0]))
        model.train()
        for b0 in range(0, x.shape[0], cfg.batch_size):
            rows = perm[b0 : b0 + cfg.batch_size]
            opt.zero_grad()
            loss = quaternion_loss(model(x[rows]), y[rows])
            loss.backward()
            opt.step()
        model.eval()
        epochs += 1
        val = _evaluate(model, xv, yv)
        history.append(val)
        if val < best - 1e-9:
            best, stale = val, 0
            best_state = {k: v.clone() for k, v in model.state_dict().items()}
        else:
            stale += 1
        progress.step(f"val {val:.5f} (best {best:.5f})")
        if stale >= cfg.patience:
            stopped = "early_stopping"
            break
        if deadline is not None and time.perf_counter() > deadline:
            stopped = "time_limit"
            break
    model.load_state_dict(best_state)
    return {"epochs": epochs, "best_val_loss": best, "stopped": stopped, "val_history": history}


def fit(
    x_train: np.ndarray | Callable[[int], np.ndarray],
    y_train: np.ndarray,
    x_val: np.ndarray,
    y_val: np.ndarray,
    cfg: FitConfig,
    progress: Progress | Callable[[str], None] | None = None,
) -> FitResult:
    """Train an MLP; ``x_train`` may be a function of the epoch (fresh noise augmentation per epoch).

    Runs with ``$SPARSEPOSE_TORCH_THREADS`` torch threads (default 1), restored afterwards."""
    with torch_thread_limit() as threads:
        result = _fit(x_train, y_train, x_val, y_val, cfg, as_progress(progress))
    result.info["torch_threads"] = threads
    return result


def _fit(
    x_train: np.ndarray | Callable[[int], np.ndarray],
    y_train: np.ndarray,
    x_val: np.ndarray,
    y_val: np.ndarray,
    cfg: FitConfig,
    progress: Progress,
) -> FitResult:
    torch.manual_seed(cfg.seed)
    rng = np.random.default_rng(cfg.seed)
    get_x = x_train if callable(x_train) else (lambda _epoch, _x=x_train: _x)
    n_in = int(np.asarray(get_x(0)).shape[1])
    y = torch.from_numpy(np.asarray(y_train, dtype=np.float32))
    xv = torch.from_numpy(np.asarray(x_val, dtype=np.float32))
    yv = torch.from_numpy(np.asarray(y_val, dtype=np.float32))
    model = MLP(n_in, tuple(cfg.hidden), int(y.shape[1]))
    t0 = time.perf_counter()
    deadline_float = None
    if cfg.max_seconds is not None:
        deadline_float = t0 + cfg.max_seconds * (0.7 if cfg.qat else 1.0)
    info: dict = {
        "hidden": list(cfg.hidden),
        "float": _phase(model, get_x, y, xv, yv, cfg, cfg.lr, cfg.max_epochs, deadline_float, rng, progress, "float"),
    }
    info["float_seconds"] = time.perf_counter() - t0
    model.qat = True
    info["fake_quant_val_loss_before_qat"] = _evaluate(model, xv, yv)
    if cfg.qat and cfg.qat_epochs > 0:
        t1 = time.perf_counter()
        deadline = None if cfg.max_seconds is None else t0 + cfg.max_seconds
        info["qat"] = _phase(model, get_x, y, xv, yv, cfg, cfg.qat_lr, cfg.qat_epochs, deadline, rng, progress, "qat")
        info["qat_seconds"] = time.perf_counter() - t1
    model.qat = False
    info["float_val_loss"] = _evaluate(model, xv, yv)
    model.qat = True
    info["fake_quant_val_loss"] = _evaluate(model, xv, yv)
    info["seconds"] = time.perf_counter() - t0
    return FitResult(model.dense_layers(), info)
