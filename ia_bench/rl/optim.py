"""RAdam (Liu et al. 2020, the paper's optimiser) on torch's fused Adam kernel.

Once its variance is tractable (rho_t > 5), an RAdam step is an Adam step with a rescaled
learning rate and epsilon:

    RAdam:  p -= lr r_t m_hat sqrt(1 - b2^t) / (sqrt(v) + eps)
    Adam:   p -= lr'    m_hat / (sqrt(v) / sqrt(1 - b2^t) + eps')
    equal for  lr' = lr r_t,  eps' = eps / sqrt(1 - b2^t)

with r_t the variance rectification; the first steps (rho_t <= 5) are momentum SGD,
``p -= lr m_hat``. torch's own RAdam has no fused CPU kernel: its foreach form runs op by op
over the tensors on a CPU (8 of the 48 ms of a mini-scale learner update on one AVX2 core).
The state (``step``, ``exp_avg``, ``exp_avg_sq``) is torch's RAdam's: checkpoints of either
load into the other.

The gradients' global L2 norm is clipped in the same pass: the kernel divides each gradient by
``max(1, |g| / max_grad_norm)`` (its ``grad_scale``), where ``clip_grad_norm_`` would first
rescale them in a pass of its own (0.7-1.1 ms of a mini learner update on one AVX2 core).
"""

from __future__ import annotations

import math
from collections import defaultdict

import torch
from torch.optim.adam import adam


class FusedRAdam(torch.optim.Optimizer):
    """RAdam, or Adam with ``rectified=False``, on the fused kernel, clipping the gradients'
    global norm to ``max_grad_norm`` (none by default)."""

    def __init__(
        self,
        params,
        lr: float,
        betas: tuple[float, float] = (0.9, 0.999),
        eps: float = 1e-8,
        max_grad_norm: float = math.inf,
        rectified: bool = True,
    ):
        super().__init__(params, {"lr": lr, "betas": betas, "eps": eps})
        # not in the groups: a checkpoint's groups replace them on load
        self.max_grad_norm, self.rectified = max_grad_norm, rectified

    @torch.no_grad()
    def step(self, closure=None):
        assert closure is None, "FusedRAdam takes no closure"
        scale = self._grad_scale([p.grad for g in self.param_groups for p in g["params"] if p.grad is not None])
        for group in self.param_groups:
            # a parameter without a gradient skips the step (an unused branch): steps differ
            by_step = defaultdict(list)
            for p in group["params"]:
                if p.grad is None:
                    continue
                state = self.state[p]
                if not state:
                    state.update(step=torch.tensor(0.0), exp_avg=torch.zeros_like(p), exp_avg_sq=torch.zeros_like(p))
                by_step[int(state["step"])].append(p)
            for done, params in by_step.items():
                self._step(group, params, done + 1, scale)

    def _grad_scale(self, grads: list[torch.Tensor]) -> torch.Tensor | None:
        """max(1, (|g| + 1e-6) / max_grad_norm), |g| the L2 norm of all the gradients together:
        the divisor that ``clip_grad_norm_``'s coefficient is the inverse of; None without a clip."""
        if math.isinf(self.max_grad_norm) or not grads:
            return None
        norm = torch.linalg.vector_norm(torch.stack(torch._foreach_norm(grads)))
        return torch.clamp((norm + 1e-6) / self.max_grad_norm, min=1.0)

    def _step(self, group: dict, params: list[torch.Tensor], t: int, scale: torch.Tensor | None) -> None:
        (beta1, beta2), lr, eps = group["betas"], group["lr"], group["eps"]
        states = [self.state[p] for p in params]
        grads, exp_avgs, exp_avg_sqs, steps = (
            [p.grad for p in params],
            [s["exp_avg"] for s in states],
            [s["exp_avg_sq"] for s in states],
            [s["step"] for s in states],
        )
        bias1, bias2 = 1.0 - beta1**t, 1.0 - beta2**t
        rho_inf = 2.0 / (1.0 - beta2) - 1.0
        rho_t = rho_inf - 2.0 * t * beta2**t / bias2
        if not self.rectified or rho_t > 5.0:
            if self.rectified:
                rect = math.sqrt((rho_t - 4) * (rho_t - 2) * rho_inf / ((rho_inf - 4) * (rho_inf - 2) * rho_t))
                lr, eps = lr * rect, eps / math.sqrt(bias2)
            adam(
                params,
                grads,
                exp_avgs,
                exp_avg_sqs,
                [],
                steps,
                fused=True,
                grad_scale=scale,
                amsgrad=False,
                beta1=beta1,
                beta2=beta2,
                lr=lr,
                weight_decay=0.0,
                eps=eps,
                maximize=False,
            )  # increments the steps
            return
        if scale is not None:
            torch._foreach_div_(grads, scale)
        torch._foreach_lerp_(exp_avgs, grads, 1.0 - beta1)
        torch._foreach_mul_(exp_avg_sqs, beta2)
        torch._foreach_addcmul_(exp_avg_sqs, grads, grads, 1.0 - beta2)
        torch._foreach_add_(params, exp_avgs, alpha=-lr / bias1)
        torch._foreach_add_(steps, 1.0)
