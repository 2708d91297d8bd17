"""The learner: samples the prioritised replay, takes IQN steps, returns the new priorities.

It owns the online and target networks and the optimiser; actors only ever receive copies
of the online weights (``weights``). Everything it needs to resume is in ``state_dict``.
"""

from __future__ import annotations

import copy
import time

import numpy as np
import torch

from ia_bench.rl.inputs import make_torso
from ia_bench.rl.loss import iqn_loss
from ia_bench.rl.networks import ConditionalIQN
from ia_bench.rl.optim import FusedRAdam
from ia_bench.rl.replay import PrioritizedReplay
from ia_bench.rl.spec import ActorConfig, AgentSpec

INT_KEYS = ("command", "action", "next_command")
STATE_KEYS = ("state", "next_state")  # kept as stored (float16 features or uint8 pixels): the torso casts them


def make_network(config: ActorConfig) -> ConditionalIQN:
    agent = config.agent
    return ConditionalIQN(
        config.actions.n,
        config.state_size,
        agent.hidden,
        agent.branch_hidden,
        agent.embedding,
        noisy_std=agent.noisy_std,
        torso=make_torso(config.torso, config.resolution, config.state_grid, agent.state_projection),
    )


def make_optimiser(parameters, spec: AgentSpec) -> FusedRAdam:
    """RAdam (the paper's) or Adam, each with the gradient clipping in one fused pass over the
    weights (``FusedRAdam``: torch's RAdam runs op by op over the tensors on a CPU)."""
    return FusedRAdam(
        parameters, lr=spec.lr, eps=spec.adam_eps, max_grad_norm=spec.grad_clip, rectified=spec.optimizer == "radam"
    )


def as_tensors(batch: dict[str, np.ndarray], device: str = "cpu") -> dict[str, torch.Tensor]:
    def tensor(key: str, value: np.ndarray) -> torch.Tensor:
        if key in STATE_KEYS:
            return torch.as_tensor(value, device=device)
        return torch.as_tensor(value, dtype=torch.int64 if key in INT_KEYS else torch.float32, device=device)

    return {k: tensor(k, v) for k, v in batch.items() if k != "slots"}


class Learner:
    def __init__(self, network: ConditionalIQN, replay: PrioritizedReplay, spec: AgentSpec, seed: int):
        self.spec, self.replay, self.device = spec, replay, spec.torch_device
        self.online = network.to(self.device).train()
        self.target = copy.deepcopy(network).train()  # noisy in the target too, as in the authors' code
        self.target.requires_grad_(False)
        self.optimiser = make_optimiser(self.online.parameters(), spec)
        self.generator = torch.Generator().manual_seed(seed)
        self.updates = 0

    def update(self, beta: float) -> dict[str, float]:
        """One learning step on a batch drawn with importance-sampling exponent ``beta``."""
        spec, started = self.spec, time.perf_counter()
        sample = self.replay.sample(spec.batch_size, beta)
        batch = as_tensors(sample, self.device)
        self.online.reset_noise(self.generator)
        self.target.reset_noise(self.generator)
        losses = iqn_loss(
            self.online, self.target, batch, spec.n_taus, spec.n_target_taus, spec.k_taus, spec.kappa, self.generator
        )  # (B,)
        loss = (batch["weights"] * losses).mean()  # importance-weighted (Schaul et al. 2016)
        self.optimiser.zero_grad(set_to_none=True)
        loss.backward()
        self.optimiser.step()  # clips the gradients' norm to spec.grad_clip
        losses = losses.detach().cpu().numpy()  # (B,)
        self.replay.update_priorities(sample["slots"], losses)
        self.updates += 1
        if self.updates % (spec.target_update // spec.update_every) == 0:
            self.target.load_state_dict(self.online.state_dict())
        return {
            "loss": float(loss.detach()),
            "priority": float(np.mean(losses**spec.priority_exponent)),
            "seconds": time.perf_counter() - started,
        }

    def weights(self) -> dict[str, torch.Tensor]:
        """A copy of the online weights on the CPU, for the actors."""
        return {k: v.detach().to("cpu", copy=True) for k, v in self.online.state_dict().items()}

    def state_dict(self) -> dict:
        return {
            "online": self.online.state_dict(),
            "target": self.target.state_dict(),
            "optimiser": self.optimiser.state_dict(),
            "generator": self.generator.get_state(),
            "updates": self.updates,
        }

    def load_state_dict(self, state: dict) -> None:
        self.online.load_state_dict(state["online"])
        self.target.load_state_dict(state["target"])
        self.optimiser.load_state_dict(state["optimiser"])
        self.generator.set_state(state["generator"])
        self.updates = state["updates"]
