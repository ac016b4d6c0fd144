"""Training one network at one γ under a schedule (see :mod:`ndp_cli.learn.schedules`)."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
import torch

from ndp_cli.learn.dataset import LabelData
from ndp_cli.learn.network import (
    NetworkSpec,
    PowerIterationNormalizer,
    build_mlp,
    check_gamma,
    spectral_normalize_,
    weights_numpy,
)
from ndp_cli.learn.schedules import Schedule


@dataclasses.dataclass(frozen=True)
class TrainResult:
    weights: list[tuple[np.ndarray, np.ndarray]]  # exported (W out×in, b), float64, layer order
    state_dict: dict[str, torch.Tensor]  # the torch checkpoint of the kept weights
    gamma: float
    spec: NetworkSpec
    schedule: Schedule
    seed: int
    device: str
    epochs_run: int
    best_epoch: int
    n_fit: int  # train rows the optimizer saw
    n_val: int  # train rows held out as validation blocks
    wall_s: float
    stopped_by: str  # "epochs" | "patience" | "wall"
    history: list[dict[str, float]]  # per epoch: epoch, wall_s, lr, train_loss, val_mse
    steps_run: int = 0
    steps_planned: int = 0

    @property
    def complete(self) -> bool:
        """False when the wall cap stopped the run: it is not the model the schedule defines."""
        return self.stopped_by != "wall"


def resolve_device(device: str = "auto") -> str:
    if device == "auto":
        return "cuda" if torch.cuda.is_available() else "cpu"
    return device


def validation_mask(n_rows: int, schedule: Schedule) -> np.ndarray:
    """True for train rows in the held-out validation blocks (every ``val_every``-th block, table order)."""
    mask = np.zeros(n_rows, dtype=bool)
    if schedule.val_block_rows <= 0:
        return mask
    block = np.arange(n_rows) // schedule.val_block_rows
    mask = (block % schedule.val_every) == schedule.val_every - 1
    if mask.all() or not mask.any():
        return np.zeros(n_rows, dtype=bool)
    return mask


def focus_weights(x: np.ndarray, schedule: Schedule) -> np.ndarray | None:
    """Sampling weight per row (features: relative position, m, first), or None for plain shuffling."""
    if schedule.focus_weight == 1.0:
        return None
    near = (x[:, 2] > 0.0) & (np.hypot(x[:, 0], x[:, 1]) < schedule.focus_radius_m)
    return np.where(near, schedule.focus_weight, 1.0)


def train_network(
    data: LabelData,
    gamma: float,
    schedule: Schedule,
    spec: NetworkSpec = NetworkSpec(),
    *,
    seed: int = 0,
    device: str = "auto",
    on_epoch: Callable[[int, float, torch.nn.Module], None] | None = None,
) -> TrainResult:
    """Train from ``seed``: Adam on MSE, spectral normalization after every step (γ = 0: off).

    Steps project with power-iteration σ; the kept weights are projected with the exact σ.
    """
    gamma = check_gamma(gamma)
    device = resolve_device(device)
    torch.manual_seed(seed)
    model = build_mlp(spec, seed).to(device)
    spectral_normalize_(model, gamma)  # the initial weights obey the bound too
    normalizer = PowerIterationNormalizer(model, gamma, seed=seed)
    val = validation_mask(data.n_train, schedule)
    as_t = lambda a: torch.as_tensor(a, dtype=torch.float32, device=device)  # noqa: E731
    x_fit, y_fit = as_t(data.x_train[~val]), as_t(data.y_train[~val])
    x_val, y_val = as_t(data.x_train[val]), as_t(data.y_train[val])
    n_fit = len(x_fit)
    weights = focus_weights(data.x_train[~val], schedule)
    draw_w = None if weights is None else torch.as_tensor(weights, dtype=torch.float32, device=device)
    batch = n_fit if schedule.batch_size is None else min(schedule.batch_size, n_fit)
    opt = torch.optim.Adam(model.parameters(), lr=schedule.lr)
    gen = torch.Generator(device=device).manual_seed(seed)
    best_val, best_epoch, best_state = np.inf, -1, None
    history: list[dict[str, float]] = []
    stopped_by = "epochs"
    n_epochs = schedule.total_epochs(n_fit)
    steps_per_epoch = schedule.steps_per_epoch(n_fit)
    total_steps = n_epochs * steps_per_epoch
    patience = None if schedule.patience_fraction is None else max(1, int(schedule.patience_fraction * n_epochs))
    step = 0
    t0 = time.perf_counter()
    for epoch in range(n_epochs):
        if schedule.max_wall_s is not None and time.perf_counter() - t0 >= schedule.max_wall_s:
            stopped_by = "wall"  # a safety cap, not a schedule: the run is incomplete
            break
        progress = epoch / n_epochs
        model.train()
        if draw_w is not None:
            order = torch.multinomial(draw_w, n_fit, replacement=True, generator=gen)
        else:
            order = None if batch == n_fit else torch.randperm(n_fit, generator=gen, device=device)
        loss_sum = 0.0
        for start in range(0, n_fit, batch):
            if order is None:
                xb, yb = x_fit, y_fit
            else:
                idx = order[start : start + batch]
                xb, yb = x_fit[idx], y_fit[idx]
            lr = schedule.lr_at(step / total_steps)  # the optimizer step alone sets the learning rate
            for group in opt.param_groups:
                group["lr"] = lr
            step += 1
            opt.zero_grad(set_to_none=True)
            loss = torch.nn.functional.mse_loss(model(xb), yb)
            loss.backward()
            opt.step()
            normalizer.step()
            loss_sum += float(loss.detach()) * len(xb)
        row = {"epoch": epoch, "wall_s": time.perf_counter() - t0, "lr": lr, "train_loss": loss_sum / n_fit}
        if len(x_val):
            with torch.no_grad():
                val_mse = float(torch.nn.functional.mse_loss(model(x_val), y_val))
            row["val_mse"] = val_mse
            if val_mse < best_val:
                best_val, best_epoch = val_mse, epoch
                best_state = {k: v.detach().clone() for k, v in model.state_dict().items()}
            elif patience is not None and progress >= 0.5 and epoch - best_epoch >= patience:
                history.append(row)
                stopped_by = "patience"
                break
        history.append(row)
        if on_epoch is not None:
            on_epoch(epoch, row["wall_s"], model)
    wall_s = time.perf_counter() - t0
    epochs_run = len(history)
    if best_state is not None:
        model.load_state_dict(best_state)
    else:
        best_epoch = epochs_run - 1
    spectral_normalize_(model, gamma)  # exact σ: the kept weights obey σ(W) ≤ γ
    return TrainResult(
        weights=weights_numpy(model),
        state_dict={k: v.detach().cpu().clone() for k, v in model.state_dict().items()},
        gamma=gamma,
        spec=spec,
        schedule=schedule,
        seed=seed,
        device=device,
        epochs_run=epochs_run,
        best_epoch=best_epoch,
        n_fit=n_fit,
        n_val=int(val.sum()),
        wall_s=wall_s,
        stopped_by=stopped_by,
        history=history,
        steps_run=step,
        steps_planned=total_steps,
    )
