"""Training schedules: the paper's (Table II) and ndp's fast default.

``PAPER``: full batch, 20,000 epochs, Adam at a constant lr 1e-4, MSE, all train rows.

``FAST`` (the default): minibatches of 256, Adam with a linear warm-up over the first
5 % of progress to lr 3e-3 then cosine decay to 1e-5, MSE. Every 10th block of 256 train
rows (table order, so time-contiguous) is held out as a validation block; the weights
with the lowest validation MSE are kept, and training stops after ``patience_epochs``
epochs without improvement once half of the schedule has passed. Progress is the
larger of the epoch fraction and the wall-time fraction of ``max_wall_s``, so the
learning rate always completes its decay within the wall budget on a loaded machine.
"""

from __future__ import annotations

import dataclasses
import math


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
    patience_epochs: int | None = None
    max_wall_s: float | None = None  # wall budget for the training loop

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


PAPER = Schedule(name="paper", epochs=20_000, batch_size=None, lr=1e-4, lr_final=1e-4)

FAST = Schedule(
    name="fast",
    epochs=300,
    batch_size=256,
    lr=3e-3,
    lr_final=1e-5,
    warmup_fraction=0.05,
    val_block_rows=256,
    val_every=10,
    patience_epochs=40,
    max_wall_s=50.0,
)

SCHEDULES = {"paper": PAPER, "fast": FAST}
