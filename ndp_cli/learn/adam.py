"""Adam and AdamW for the downwash MLP: the same arithmetic as torch's single-tensor optimizers, fewer calls.

The update per parameter (Kingma & Ba 2015; decoupled weight decay, Loshchilov & Hutter 2019), with step k:

    p <- p (1 - lr wd)                                  (AdamW only)
    m <- m + (1 - b1) (g - m)
    s <- b2 s + (1 - b2) g^2
    p <- p - lr / (1 - b1^k) * m / (sqrt(s) / sqrt(1 - b2^k) + eps)

Each line is one tensor operation in torch's order, with the scalar factors computed in Python floats as
torch computes them (k read from a float32 step counter), so the weights are those of ``torch.optim.Adam`` /
``AdamW`` (``foreach=False``, as torch picks on the CPU) to the last bit (``tests/learn/test_adam.py``). It
runs each operation over every parameter at once (``torch._foreach_*``) and skips torch's per-step dispatch;
it needs no ``torch._dynamo``, which ``torch.optim`` imports on a process's first optimizer.
"""

from __future__ import annotations

import numpy as np
import torch


class Adam:
    """Adam (``weight_decay`` = 0) or AdamW (``weight_decay`` > 0, decoupled) over ``params``; set ``lr`` freely
    between steps. Gradients of None are not allowed: every parameter of the MLP gets one each step."""

    def __init__(self, params, lr: float, betas: tuple[float, float] = (0.9, 0.999), eps: float = 1e-8,
                 weight_decay: float = 0.0) -> None:
        self.params = [p for p in params]
        self.lr = float(lr)
        self.beta1, self.beta2 = float(betas[0]), float(betas[1])
        self.eps = float(eps)
        self.weight_decay = float(weight_decay)
        self.steps = 0
        self.exp_avg = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params]
        self.exp_avg_sq = [torch.zeros_like(p, memory_format=torch.preserve_format) for p in self.params]

    def zero_grad(self) -> None:
        for p in self.params:
            p.grad = None

    @torch.no_grad()
    def step(self) -> None:
        params = self.params
        grads = [p.grad for p in params]
        self.steps += 1
        k = float(np.float32(self.steps))  # torch keeps the step count in a float32 tensor
        lr, b1, b2 = self.lr, self.beta1, self.beta2
        if self.weight_decay != 0.0:
            torch._foreach_mul_(params, 1 - lr * self.weight_decay)
        torch._foreach_lerp_(self.exp_avg, grads, 1 - b1)
        torch._foreach_mul_(self.exp_avg_sq, b2)
        torch._foreach_addcmul_(self.exp_avg_sq, grads, grads, 1 - b2)
        step_size = lr / (1 - b1**k)
        denom = torch._foreach_sqrt(self.exp_avg_sq)
        torch._foreach_div_(denom, (1 - b2**k) ** 0.5)
        torch._foreach_add_(denom, self.eps)
        torch._foreach_addcdiv_(params, self.exp_avg, denom, -step_size)
