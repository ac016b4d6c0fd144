"""Training schedules: the paper's (Table II) and ndp's fast default.

``PAPER``: full batch, 20,000 epochs, Adam at a constant lr 1e-4, MSE, all train rows.

``FAST`` (the default): minibatches of 256, Adam with a linear warm-up over the first
5 % of the optimizer steps to lr 1e-3 then cosine decay to 1e-5, MSE, for 300 epochs
bounded to 12,000-16,000 optimizer steps (small tables get more epochs, large ones fewer).
Every 10th block of 256 train rows (table order, so time-contiguous) is held out as a
validation block; the weights with the lowest validation MSE are kept (no early stop by
default; ``patience_fraction`` turns it on; ``keep="last"`` keeps the schedule's last weights).

The learning rate depends on the optimizer step alone, so the same labels, options and
seed give the same model on any machine load and executor. ``max_wall_s`` is only a
safety cap: a run that reaches it stops and is reported as incomplete.
"""

from __future__ import annotations

import dataclasses
import math

from ndp_cli.errors import NdpError

KEEP = ("best", "last")


@dataclasses.dataclass(frozen=True)
class Schedule:
    name: str
    epochs: int
    batch_size: int | None  # None: full batch
    lr: float  # peak learning rate
    lr_final: float  # learning rate at the end of the cosine decay (= lr: constant)
    warmup_fraction: float = 0.0
    val_block_rows: int = 0  # 0: no validation block
    val_every: int = 10  # every val_every-th block of train rows is validation
    patience_fraction: float | None = None  # of the epochs, without validation improvement
    min_steps: int = 0  # more epochs if ``epochs`` would give fewer optimizer steps
    max_steps: int | None = None  # fewer epochs if ``epochs`` would give more (never below ``min_steps``)
    max_wall_s: float | None = None  # safety cap on the training loop: reaching it marks the run incomplete
    # Minibatch balance: rows whose neighbour is above the ego (dz > 0) within ``focus_radius_m`` horizontally
    # (the interaction region, a small share of a campaign) are drawn ``focus_weight`` times as often as the
    # rest (sampling with replacement, weights by features only); 1: plain shuffling.
    focus_weight: float = 1.0
    focus_radius_m: float = 1.0
    weight_decay: float = 0.0  # > 0: AdamW's decoupled weight decay (per step, times the learning rate)
    # Which weights are kept: "best" (the epoch of the lowest validation loss) or "last" (the end of the
    # schedule; the validation loss is still measured and reported)
    keep: str = "best"

    def __post_init__(self) -> None:
        if self.keep not in KEEP:
            raise NdpError(f"expected one of {list(KEEP)}, got {self.keep!r}", field="keep")

    def steps_per_epoch(self, n_rows: int) -> int:
        batch = n_rows if self.batch_size is None else min(self.batch_size, n_rows)
        return math.ceil(n_rows / max(batch, 1))

    def total_epochs(self, n_rows: int) -> int:
        """Epochs for ``n_rows`` fitted rows: ``epochs``, or more to reach ``min_steps`` steps, or fewer to stay
        within ``max_steps``."""
        per_epoch = max(self.steps_per_epoch(n_rows), 1)
        epochs = self.epochs
        if self.max_steps is not None:
            epochs = min(epochs, max(1, self.max_steps // per_epoch))
        return max(epochs, math.ceil(self.min_steps / per_epoch))

    def lr_at(self, progress: float) -> float:
        """Learning rate at ``progress`` ∈ [0, 1]."""
        p = min(max(progress, 0.0), 1.0)
        if self.warmup_fraction > 0.0 and p < self.warmup_fraction:
            return self.lr * (0.1 + 0.9 * p / self.warmup_fraction)
        if self.lr_final == self.lr:
            return self.lr
        q = (p - self.warmup_fraction) / max(1.0 - self.warmup_fraction, 1e-12)
        return self.lr_final + 0.5 * (self.lr - self.lr_final) * (1.0 + math.cos(math.pi * q))

    def replace(self, **changes) -> Schedule:
        return dataclasses.replace(self, **changes)

    def with_epochs(self, epochs: int) -> Schedule:
        """Exactly ``epochs`` epochs (no ``min_steps`` extension)."""
        return dataclasses.replace(self, epochs=epochs, min_steps=0)


PAPER = Schedule(name="paper", epochs=20_000, batch_size=None, lr=1e-4, lr_final=1e-4)

FAST = Schedule(
    name="fast",
    epochs=300,
    batch_size=256,
    lr=1e-3,
    lr_final=1e-5,
    warmup_fraction=0.05,
    val_block_rows=256,
    val_every=10,
    patience_fraction=None,
    min_steps=12_000,
    max_steps=16_000,
    max_wall_s=300.0,
)

SCHEDULES = {"paper": PAPER, "fast": FAST}
