"""Training one network at one γ under a schedule (see :mod:`ndp_cli.learn.schedules`).

Two losses: ``neighbours="pairs"`` (the paper's: every label row is one sample, the network's
force on its features against the row's force) and ``neighbours="sum"`` (for campaigns of three
or more vehicles, as Neural-Swarm2 sums one learned term over the neighbours): every *ego sample*
(a vehicle at one time, with a row per neighbour) is one sample, the sum of the network over its
rows against its force. The network is the pairwise force either way, which NDP-NMPC sums over
the gated neighbours in flight.
"""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Callable

import numpy as np
import torch

from ndp_cli.learn.adam import Adam
from ndp_cli.learn.dataset import NEIGHBOURS, LabelData
from ndp_cli.learn.network import (
    NetworkSpec,
    PowerIterationNormalizer,
    build_mlp,
    check_gamma,
    fold_input_scaling_,
    forward_layers,
    input_scaling,
    linear_layers,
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
    input_scaling: tuple[tuple[float, ...], tuple[float, ...]] | None = None  # (mean, std) folded into layer 0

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


def ego_samples(x: np.ndarray, y: np.ndarray, group: np.ndarray,
                row_mask: np.ndarray | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """``(features (G, K, 6), mask (G, K), force (G, 3))``: the rows of each ego sample side by side.

    ``group`` numbers each row's ego sample 0..G-1; a sample with fewer than K rows is padded with zero
    features masked out. ``row_mask`` (n,) masks out rows too (a neighbour outside the network's domain
    contributes nothing to the sum; its ego sample stays, with its force).
    """
    group = np.asarray(group, dtype=np.int64)
    n_groups = int(group.max()) + 1 if len(group) else 0
    order = np.argsort(group, kind="stable")
    g = group[order]
    counts = np.bincount(g, minlength=n_groups)
    k = int(counts.max()) if n_groups else 1
    slot = np.arange(len(g)) - np.repeat(np.cumsum(counts) - counts, counts)
    feats = np.zeros((n_groups, k, x.shape[1]))
    mask = np.zeros((n_groups, k))
    feats[g, slot] = x[order]
    mask[g, slot] = 1.0 if row_mask is None else np.asarray(row_mask, dtype=float)[order]
    force = np.zeros((n_groups, y.shape[1]))
    force[g] = y[order]  # one force per ego sample
    return feats, mask, force


def sum_over_neighbours(predict: Callable[[np.ndarray], np.ndarray], x: np.ndarray, group: np.ndarray,
                        row_mask: np.ndarray | None = None) -> np.ndarray:
    """The sum of ``predict`` over each ego sample's rows (G, 3), in group order (rows of ``row_mask`` only)."""
    f = np.asarray(predict(x), dtype=float)
    if row_mask is not None:
        f = f * np.asarray(row_mask, dtype=float)[:, None]
    out = np.zeros((int(group.max()) + 1 if len(group) else 0, f.shape[1]))
    np.add.at(out, np.asarray(group, dtype=np.int64), f)
    return out


def validation_mse(pred: torch.Tensor, target: torch.Tensor, weight: torch.Tensor | None) -> torch.Tensor:
    """The validation loss (N^2): the MSE, weighted per sample (mean weight 1) as the minibatches draw them
    when the labels are weighted, so the kept weights are those best at the loss the optimizer minimizes."""
    if weight is None:
        return torch.nn.functional.mse_loss(pred, target)
    return torch.mean(weight[:, None] * (pred - target) ** 2)


def train_network(
    data: LabelData,
    gamma: float,
    schedule: Schedule,
    spec: NetworkSpec = NetworkSpec(),
    *,
    seed: int = 0,
    device: str = "auto",
    on_epoch: Callable[[int, float, torch.nn.Module], None] | None = None,
    neighbours: str = "pairs",
    row_mask: np.ndarray | None = None,
    sample_weight: np.ndarray | None = None,
    scale_inputs: bool = False,
) -> TrainResult:
    """Train from ``seed``: Adam on MSE, spectral normalization after every step (γ = 0: off).

    Steps project with power-iteration σ; the kept weights are projected with the exact σ.
    ``neighbours="sum"`` needs ``data.group_train`` (see the module). ``row_mask`` (per train row): the rows
    inside the network's domain; outside it a pair row is not trained on, and in a sum contributes nothing.
    ``schedule.weight_decay`` > 0 trains with AdamW (decoupled weight decay) instead of Adam.
    ``sample_weight`` (per train row; the rows of one ego sample share it): minibatches draw the samples in
    proportion to it (times the focus weight), which weights the loss alike in expectation; the validation
    loss that picks the kept weights is weighted by it too (:func:`validation_mse`).
    ``scale_inputs``: the network sees each feature less its mean over its std (of the train rows inside the
    domain); the map is folded into the first layer of the kept weights (see :mod:`ndp_cli.learn.network`).
    """
    gamma = check_gamma(gamma)
    if neighbours not in NEIGHBOURS:
        raise ValueError(f"neighbours must be one of {NEIGHBOURS}, got {neighbours!r}")
    device = resolve_device(device)
    torch.manual_seed(seed)
    net = build_mlp(spec, seed).to(device)
    layers = linear_layers(net)
    model = lambda xb: forward_layers(layers, xb)  # noqa: E731 - net(xb) without its module calls
    spectral_normalize_(net, gamma)  # the initial weights obey the bound too
    normalizer = PowerIterationNormalizer(net, gamma, seed=seed)
    as_t = lambda a: torch.as_tensor(a, dtype=torch.float32, device=device)  # noqa: E731
    scaling = None
    if scale_inputs:
        inside = np.ones(len(data.x_train), bool) if row_mask is None else np.asarray(row_mask, dtype=bool)
        scaling = input_scaling(data.x_train[inside])
        shift_t, scale_t = as_t(scaling[0]), as_t(scaling[1])

        def model(xb):  # noqa: F811 - the network on scaled inputs
            return forward_layers(layers, (xb - shift_t) / scale_t)
    if neighbours == "sum":
        if data.group_train is None:
            raise ValueError("neighbours='sum' needs label data loaded with groups")
        x_all, m_all, y_all = ego_samples(data.x_train, data.y_train, data.group_train, row_mask)
        val = validation_mask(len(x_all), schedule)
        x_fit, y_fit, m_fit = as_t(x_all[~val]), as_t(y_all[~val]), as_t(m_all[~val])
        x_val, y_val, m_val = as_t(x_all[val]), as_t(y_all[val]), as_t(m_all[val])
        near = focus_weights(x_all[~val].reshape(-1, x_all.shape[2]), schedule)
        weights = None if near is None else np.where(m_all[~val] > 0, near.reshape(m_all[~val].shape), 0.0).max(1)
        w_val = None
        if sample_weight is not None:
            per_sample = np.zeros(len(x_all))
            per_sample[np.asarray(data.group_train, dtype=np.int64)] = np.asarray(sample_weight, dtype=float)
            weights = per_sample[~val] * (1.0 if weights is None else weights)
            w_val = per_sample[val]

        def forward(xb, mb):
            f = model(xb.reshape(-1, xb.shape[-1])).reshape(xb.shape[0], xb.shape[1], -1)
            return (f * mb.unsqueeze(-1)).sum(dim=1)
    else:
        x_rows, y_rows = data.x_train, data.y_train
        w_rows = None if sample_weight is None else np.asarray(sample_weight, dtype=float)
        if row_mask is not None:
            keep = np.asarray(row_mask, dtype=bool)
            x_rows, y_rows = x_rows[keep], y_rows[keep]
            w_rows = None if w_rows is None else w_rows[keep]
        val = validation_mask(len(x_rows), schedule)
        x_fit, y_fit = as_t(x_rows[~val]), as_t(y_rows[~val])
        x_val, y_val = as_t(x_rows[val]), as_t(y_rows[val])
        m_fit = m_val = None
        weights = focus_weights(x_rows[~val], schedule)
        w_val = None
        if w_rows is not None:
            weights = w_rows[~val] * (1.0 if weights is None else weights)
            w_val = w_rows[val]

        def forward(xb, mb):
            return model(xb)
    n_fit = len(x_fit)
    val_w = None if w_val is None or not len(w_val) else as_t(w_val / np.mean(w_val))
    draw_w = None if weights is None else torch.as_tensor(weights, dtype=torch.float32, device=device)
    batch = n_fit if schedule.batch_size is None else min(schedule.batch_size, n_fit)
    opt = Adam(net.parameters(), lr=schedule.lr, weight_decay=schedule.weight_decay)  # AdamW where decay > 0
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
        if draw_w is not None:
            order = torch.multinomial(draw_w, n_fit, replacement=True, generator=gen)
        else:
            order = None if batch == n_fit else torch.randperm(n_fit, generator=gen, device=device)
        loss_sum = 0.0
        for start in range(0, n_fit, batch):
            if order is None:
                xb, yb, mb = x_fit, y_fit, m_fit
            else:
                idx = order[start : start + batch]
                xb, yb, mb = x_fit[idx], y_fit[idx], (None if m_fit is None else m_fit[idx])
            lr = schedule.lr_at(step / total_steps)  # the optimizer step alone sets the learning rate
            opt.lr = lr
            step += 1
            opt.zero_grad()
            loss = torch.nn.functional.mse_loss(forward(xb, mb), yb)
            loss.backward()
            opt.step()
            normalizer.step()
            loss_sum += float(loss.detach()) * len(xb)
        row = {"epoch": epoch, "wall_s": time.perf_counter() - t0, "lr": lr, "train_loss": loss_sum / n_fit}
        if len(x_val):
            with torch.no_grad():
                val_mse = float(validation_mse(forward(x_val, m_val), y_val, val_w))
            row["val_mse"] = val_mse
            if val_mse < best_val:
                best_val, best_epoch = val_mse, epoch
                if schedule.keep == "best":
                    best_state = {k: v.detach().clone() for k, v in net.state_dict().items()}
            elif patience is not None and progress >= 0.5 and epoch - best_epoch >= patience:
                history.append(row)
                stopped_by = "patience"
                break
        history.append(row)
        if on_epoch is not None:
            on_epoch(epoch, row["wall_s"], net)
    wall_s = time.perf_counter() - t0
    epochs_run = len(history)
    if best_state is not None:
        net.load_state_dict(best_state)
    elif schedule.keep == "best" or best_epoch < 0:
        best_epoch = epochs_run - 1
    spectral_normalize_(net, gamma)  # exact σ: the kept weights obey σ(W) ≤ γ (in the scaled units)
    if scaling is not None:
        fold_input_scaling_(net, *scaling)
    return TrainResult(
        weights=weights_numpy(net),
        state_dict={k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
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
        input_scaling=None if scaling is None else (tuple(map(float, scaling[0])), tuple(map(float, scaling[1]))),
    )
