"""The policies the protocol evaluates: the trained agent (a bag of snapshots), and the
reference rows, the autopilot (the expert, an upper bound) and a random policy (a lower bound).

**Snapshot bagging** (the paper, Section 4.4): the agent at step S is the average of its
snapshots at S - 2D, S - D and S (D = ``rl.snapshot_every``), which share the frozen encoder,
so a bag costs three small heads more than one agent. Two ways to average, by ``bagging``:

* ``q_mean``: the mean of the snapshots' Q-values (each the mean over K quantiles), then the
  argmax, one action;
* ``release`` (the authors' code): each snapshot's argmax gives a control; steer and throttle
  are averaged, and the brake is 0 if fewer than half of them brake, else the fraction that do;
* ``none``: the snapshot at S alone.
"""

from __future__ import annotations

import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np
import torch

from ia_bench.config import ConfigError
from ia_bench.env import UrbanDrivingEnv
from ia_bench.rl.actions import ActionSet
from ia_bench.rl.inputs import observer
from ia_bench.rl.learner import make_network
from ia_bench.rl.networks import StackedIQN
from ia_bench.rl.snapshots import (
    load_config,
    load_snapshot,
    snapshot_path,
    snapshot_steps,
)
from ia_bench.sim.autopilot import Autopilot
from ia_bench.vocab import PIXEL_TORSOS

BAGGING = ("q_mean", "release", "none")
BAG_SIZE = 3
POLICIES = ("agent", "autopilot", "random")


def bag(steps: list[int], every: int, step: int, size: int = BAG_SIZE) -> list[int]:
    """The snapshots averaged at ``step``: it and the ``size - 1`` before it, one per ``every``
    steps (fewer at the start of training). A missing one in between is an error, not a
    smaller bag."""
    if step not in steps:
        raise ConfigError(f"evaluate.step: no snapshot at step {step}; the agent has {steps}")
    index = {s // every: s for s in steps}  # the k-th snapshot was taken once k * every steps had passed
    k = step // every
    wanted = range(max(1, k - size + 1), k + 1)
    missing = [j * every for j in wanted if j not in index]
    if missing:
        raise ConfigError(
            f"evaluate: the bag at step {step} needs the snapshots near steps {missing}, which are missing "
            f"(snapshots every {every} steps: {steps})"
        )
    return [index[j] for j in wanted]


def bag_members(folder: Path, step: int | None, bagging: str) -> list[int]:
    """The snapshots of the agent in ``folder`` that its policy averages: the bag ending at
    ``step`` (None: the last snapshot), or that snapshot alone with ``bagging="none"``."""
    steps = snapshot_steps(folder)
    if not steps:
        raise ConfigError(f"evaluate: the agent {folder} has no snapshots yet")
    step = steps[-1] if step is None else step
    return bag(steps, load_config(folder).agent.snapshot_every, step, 1 if bagging == "none" else BAG_SIZE)


def bagged_control(q: np.ndarray, actions: ActionSet, previous_steer: float, mode: str) -> np.ndarray:
    """q (M, A): each snapshot's Q-values, the last one the newest -> a control (3,)."""
    if mode == "q_mean":
        return actions.control(np.array([q.mean(axis=0).argmax()]), np.array([previous_steer]))[0]
    if mode == "none":
        return actions.control(np.array([q[-1].argmax()]), np.array([previous_steer]))[0]
    controls = actions.control(q.argmax(axis=1), np.full(len(q), previous_steer))  # (M, 3) release: one control each
    braking = float(np.mean(controls[:, 2] > 0))
    return np.array([controls[:, 0].mean(), controls[:, 1].mean(), 0.0 if braking < 0.5 else braking])


class AgentPolicy:
    """A trained agent's bag of snapshots, with K taus spread evenly over (0, 1). Greedy by
    default: the noisy layers' mean weights, so that the same observation always gives the
    same action. With ``noisy``, the authors' test (rainbow-iqn-apex's ``test_multiple_seed``
    never leaves train mode): each snapshot's noise drawn as its actors drew it, anew every
    ``rl.update_every`` decisions, from the episode's seed."""

    def __init__(self, folder: Path, step: int | None = None, bagging: str = "q_mean", noisy: bool = False):
        self.config = config = load_config(folder)
        members = bag_members(folder, step, bagging)
        self.networks = []
        for s in members:
            network = make_network(config).requires_grad_(False).train(noisy)
            network.torso.eval()  # a BatchNorm torso normalises with the learner's statistics, as on the actors
            network.load_state_dict(load_snapshot(snapshot_path(folder, s), config)[0])
            self.networks.append(network)
        self.members, self.bagging, self.actions, self.noisy = members, bagging, config.actions, noisy
        pixels = config.torso in PIXEL_TORSOS  # RL from pixels: a convolutional torso per snapshot
        # the bag's mean weights in one pass
        self.stacked = None if pixels or noisy else StackedIQN(self.networks)
        self.observe = observer(config)
        self.taus = torch.linspace(0.0, 1.0, config.agent.k_taus + 2)[1:-1][None]  # (1, K)
        self._batch_exact, self._checked_batches = True, set()  # act_together's check of a batch
        self.reset(None, 0)

    def reset(self, env: UrbanDrivingEnv, seed: int) -> None:
        self.decisions, self.generator = 0, torch.Generator().manual_seed(seed)
        self._draw_noise()

    def _draw_noise(self) -> None:
        if self.noisy:
            for network in self.networks:
                network.reset_noise(self.generator)

    @torch.no_grad()
    def q_values(self, observation: dict) -> np.ndarray:
        """(M, A): every snapshot's Q-values on one observation, the frozen encoder run once."""
        return self._q_values(self.observe([observation]), [observation])[:, 0]

    @torch.no_grad()
    def _q_values(self, states: np.ndarray, observations: list[dict]) -> np.ndarray:
        """(M, N, A) on N observations whose stored states (N, ...) are ``states``: the bag's
        stacked heads on all rows at once (each row's values its own alone, ``StackedIQN``),
        the networks of a pixel torso one row at a time."""
        rest = (
            torch.from_numpy(np.stack([o["speed"] for o in observations])),
            torch.from_numpy(np.stack([o["steer"] for o in observations])),
            torch.tensor([o["command"] for o in observations]),
            self.taus.expand(len(observations), -1),
        )
        states = torch.from_numpy(states)
        if self.stacked is not None:
            return self.stacked.q_values(states, *rest).numpy()
        rows = [[t[i : i + 1] for t in (states, *rest)] for i in range(len(observations))]
        return torch.stack([torch.cat([n.q_values(*row) for row in rows]) for n in self.networks]).numpy()

    def act(self, observation: dict) -> np.ndarray:
        return self._control(self.q_values(observation), observation)

    def _control(self, q: np.ndarray, observation: dict) -> np.ndarray:
        control = bagged_control(q, self.actions, float(observation["steer"][-1]), self.bagging)
        self.decisions += 1
        if self.decisions % self.config.agent.update_every == 0:
            self._draw_noise()
        return control

    @torch.no_grad()
    def act_together(self, observations: list[dict]) -> list[np.ndarray]:
        """The controls of several episodes' observations, each the one ``act`` gives it alone:
        the frozen encoder and the heads run once on all of them where that gives each row
        what it gets alone (checked bitwise on the first call of each batch size; else one by
        one from then on)."""
        if self.noisy:  # greedy, the weights are the only state an episode reads
            raise ValueError("a noisy agent draws each episode's noise: drive its episodes one at a time")
        q = self._batch_q_values(observations)  # (M, N, A)
        return [self._control(q[:, i], o) for i, o in enumerate(observations)]

    def _batch_q_values(self, observations: list[dict]) -> np.ndarray:
        def alone() -> np.ndarray:
            return np.stack([self.q_values(o) for o in observations], axis=1)

        if len(observations) == 1 or not self._batch_exact:
            return alone()
        together = self._q_values(self.observe(observations), observations)
        if len(observations) not in self._checked_batches:
            one_by_one = alone()
            if not np.array_equal(together, one_by_one):
                self._batch_exact = False
                print(
                    f"ia_bench: evaluate: the agent does not give a batch of {len(observations)} observations the "
                    "Q-values it gives each alone; its episodes are decided one by one",
                    file=sys.stderr,
                    flush=True,
                )
                return one_by_one
            self._checked_batches.add(len(observations))
        return together


class AutopilotPolicy:
    """The expert that collected the dataset, reading the world's ground truth."""

    def reset(self, env: UrbanDrivingEnv, seed: int) -> None:
        self.autopilot = Autopilot(env.world)

    def act(self, observation: dict) -> np.ndarray:
        return np.asarray(self.autopilot(), dtype=np.float64)


class RandomPolicy:
    """Uniform over the agent's action set, drawn from each episode's seed."""

    def __init__(self, actions: ActionSet):
        self.actions = actions

    def reset(self, env: UrbanDrivingEnv, seed: int) -> None:
        self.rng = np.random.default_rng(seed)

    def act(self, observation: dict) -> np.ndarray:
        return self.actions.control(self.rng.integers(self.actions.n, size=1), observation["steer"][-1:])[0]


@dataclass(frozen=True)
class PolicySpec:
    """A picklable recipe for a policy, so that worker processes build their own."""

    kind: str  # agent | autopilot | random
    agent: str | None = None  # the agent's folder (kind "agent")
    step: int | None = None  # the snapshot (bag) to evaluate; None: the last
    bagging: str = "q_mean"
    actions: ActionSet = field(default_factory=ActionSet)  # the random policy's
    noisy: bool = False  # the agent's noisy layers sampled (AgentPolicy)

    def __post_init__(self):
        if self.kind not in POLICIES:
            raise ConfigError(f"evaluate.policies: unknown policy {self.kind!r}; choose from {list(POLICIES)}")
        if self.bagging not in BAGGING:
            raise ConfigError(f"evaluate.bagging: {self.bagging!r}; choose one of {list(BAGGING)}")
        if self.step is not None and (isinstance(self.step, bool) or not isinstance(self.step, int) or self.step <= 0):
            raise ConfigError(
                "evaluate.step: an actor step with a snapshot (a positive integer), or null for the last; "
                f"got {self.step!r}"
            )

    def build(self):
        if self.kind == "agent":
            return AgentPolicy(Path(self.agent), self.step, self.bagging, self.noisy)
        return AutopilotPolicy() if self.kind == "autopilot" else RandomPolicy(self.actions)
