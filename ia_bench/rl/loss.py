"""The IQN loss with double-Q n-step targets (Dabney et al. 2018, eq. 3-4; Dopamine's layout).

For a transition (s, a, R, gamma^n, s') sampled from the replay:

    a*      = argmax_a' 1/K sum_k Z_online(s', a'; tau_k)             double Q: the online net picks
    T_j     = R + gamma^n (1 - done) Z_target(s', a*; tau'_j)          j = 1..N'
    delta_ij = T_j - Z_online(s, a; tau_i)                              i = 1..N
    rho_ij  = |tau_i - 1{delta_ij < 0}| * L_kappa(delta_ij) / kappa     quantile Huber
    loss    = sum_i mean_j rho_ij                                       per sample, (B,)

Used by the learner (online and target networks) and by actors for their transitions' initial
priorities (an actor has one network: it plays both roles).
"""

from __future__ import annotations

import torch
import torch.nn.functional as F

from ia_bench.rl.networks import ConditionalIQN


def sample_taus(batch: int, n: int, generator: torch.Generator | None, device=None) -> torch.Tensor:
    """(batch, n) quantile fractions tau ~ U(0, 1), drawn on the CPU (its generator: the same
    draws on any device) and moved to ``device``."""
    return torch.rand(batch, n, generator=generator).to(device)


def quantile_huber_loss(
    quantiles: torch.Tensor, taus: torch.Tensor, targets: torch.Tensor, kappa: float = 1.0
) -> torch.Tensor:
    """quantiles (B, N) of Z(s, a) at taus (B, N), targets (B, N') -> the per-sample loss (B,)."""
    delta = targets[:, :, None] - quantiles[:, None, :]  # (B, N', N): delta_ij, target j minus quantile i
    huber = F.huber_loss(
        quantiles[:, None, :].expand_as(delta), targets[:, :, None].expand_as(delta), reduction="none", delta=kappa
    )  # (B, N', N)
    rho = (taus[:, None, :] - (delta.detach() < 0).float()).abs() * huber / kappa  # (B, N', N)
    return rho.sum(dim=2).mean(dim=1)  # (B,): sum over the N quantiles, mean over the N' targets


@torch.no_grad()
def double_q_targets(
    online: ConditionalIQN,
    target: ConditionalIQN,
    batch: dict[str, torch.Tensor],
    select_taus: torch.Tensor,
    target_taus: torch.Tensor,
) -> torch.Tensor:
    """T_j = R + gamma^n (1 - done) Z_target(s', a*; tau'_j): (B, N'), a* picked at the
    ``select_taus`` (B, K), Z_target read at the ``target_taus`` (B, N')."""
    b, n_target = target_taus.shape
    nxt = (batch["next_state"], batch["next_speed"], batch["next_steer"], batch["next_command"])
    best = online.q_values(*nxt, select_taus).argmax(dim=1)  # (B,) a*
    z_next = target(*nxt, target_taus)  # (B, N', A)
    z_best = z_next.gather(2, best[:, None, None].expand(b, n_target, 1)).squeeze(2)  # (B, N')
    return batch["returns"][:, None] + batch["discounts"][:, None] * z_best  # discounts hold gamma^n (1 - done)


def iqn_loss(
    online: ConditionalIQN,
    target: ConditionalIQN,
    batch: dict[str, torch.Tensor],
    n: int,
    n_target: int,
    k: int,
    kappa: float,
    generator: torch.Generator | None,
) -> torch.Tensor:
    """The per-sample IQN loss (B,) of a replay batch (tensors as ``PrioritizedReplay.sample`` names them)."""
    b, device = batch["returns"].shape[0], batch["returns"].device
    select_taus, target_taus, taus = (sample_taus(b, m, generator, device) for m in (k, n_target, n))
    # The gradient pass first: the selection pass then reuses the noisy weights it formed.
    z = online(batch["state"], batch["speed"], batch["steer"], batch["command"], taus)  # (B, N, A)
    targets = double_q_targets(online, target, batch, select_taus, target_taus)  # (B, N')
    chosen = z.gather(2, batch["action"][:, None, None].expand(b, n, 1)).squeeze(2)  # (B, N): Z(s, a; tau_i)
    return quantile_huber_loss(chosen, taus, targets, kappa)
