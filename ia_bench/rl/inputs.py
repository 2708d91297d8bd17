"""The RL state: what the actors store in the replay, and the torso the network reads it with.

* ``frozen`` (implicit affordances, the paper's method): actors run the frozen encoder and
  store its (512 g^2,) features in float16 (8192 at the paper's grid g = 4); the torso only
  casts them to float32 or, with ``rl.state_projection`` P (not in the paper), maps them to P
  features with a layer RL trains (``ProjectedFeatureTorso``).
* ``predicted`` (a control, not in the paper): actors run the frozen encoder and its FC heads,
  and store their affordances as the (9,) ``AFFORDANCE_STATE`` vector, as CAL (Sauer et al.
  2018) drives from explicit affordances; beside ``frozen``, it tells reading the features
  apart from what they hold (the heads predict no obstacle: its entry says none ahead).
* ``explicit`` (an oracle control, not in the paper): the env's ground-truth affordances
  (``ia_bench.env.AFFORDANCE_STATE``: lateral distance, rotation, light, obstacle), what a
  perfect perception of the encoder's affordance heads would give; it tells the RL phase's
  limits apart from the features'. Both store the (9,) affordance vector, which a small torso
  trained by RL widens (``AffordanceTorso``).
* The paper's Figure 7 baselines have no supervised phase: actors store pixels (uint8) and RL
  trains the torso with the rest of the network, which is why their replay holds images:
  - ``dqn84``: DQN's network (Mnih et al. 2015: conv 32 8x8/4, 64 4x4/2, 64 3x3/1) on the 4
    frames in grayscale at 84x84, as DQN and IQN take Atari frames;
  - ``dqn``: "a simple upgrade of the DQN network which takes 288x288x3 images": the same
    convolutions on the 4 RGB frames at the camera's resolution, the last grid average-pooled
    to DQN's 7x7 so that the head keeps DQN's 3136 inputs (the paper gives no more detail);
  - ``resnet18``: the paper's ResNet-18 encoder (the supervised phase's), from random weights.

Each torso ends in the (B, S) state that ``ConditionalIQN`` multiplies with the quantile
embedding; ``state_size`` is that S.
"""

from __future__ import annotations

from collections.abc import Callable
from dataclasses import replace

import cv2
import numpy as np
import torch
from torch import nn

from ia_bench.affordance.encoder import STATE_GRID, ResNet18Encoder
from ia_bench.affordance.encoder import state_size as encoder_state_size
from ia_bench.affordance.features import frozen_encoder
from ia_bench.env import AFFORDANCE_STATE, EnvSpec, affordance_vector, check_affordance_noise
from ia_bench.sim.spec import WorldSpec
from ia_bench.vocab import ENCODER_TORSOS, RL_TORSOS

AFFORDANCE_TORSOS = ("predicted", "explicit")  # the state is the (9,) AFFORDANCE_STATE vector
AFFORDANCE_WIDTH = 512  # the affordance torso's features: what the quantile embedding multiplies
FRAMES = 4  # the stack's frames, oldest first
DQN_SIZE = 84
DQN_GRID = 7  # DQN's last grid at 84x84: 64 x 7 x 7 = 3136 features
LUMA = np.array([0.299, 0.587, 0.114], np.float32)  # ITU-R BT.601, as Atari preprocessing's grayscale


def _check(torso: str) -> None:
    if torso not in RL_TORSOS:
        raise ValueError(f"unknown RL torso {torso!r}; known: {list(RL_TORSOS)}")


def state_shape(torso: str, resolution: int, grid: int = STATE_GRID) -> tuple[int, ...]:
    """One replay entry's state: features (512 grid^2,) or affordances (9,), or the pixels (C, H, W)."""
    _check(torso)
    if torso == "frozen":
        return (encoder_state_size(grid),)
    if torso in AFFORDANCE_TORSOS:
        return (len(AFFORDANCE_STATE),)
    if torso == "dqn84":
        return (FRAMES, DQN_SIZE, DQN_SIZE)
    return (3 * FRAMES, resolution, resolution)


def state_dtype(torso: str) -> np.dtype:
    _check(torso)
    return np.dtype(np.float16 if torso == "frozen" else np.float32 if torso in AFFORDANCE_TORSOS else np.uint8)


def state_size(torso: str, grid: int = STATE_GRID, projection: int = 0) -> int:
    """S, the torso's output size, which the IQN's quantile embedding matches (``grid``: the
    ResNet-18's state grid, frozen or trained by RL; ``projection``: the frozen features' P, 0
    for none)."""
    _check(torso)
    if torso == "frozen" and projection:
        return projection
    if torso in AFFORDANCE_TORSOS:
        return AFFORDANCE_WIDTH
    return DQN_GRID**2 * 64 if torso in ("dqn84", "dqn") else encoder_state_size(grid)


class FeatureTorso(nn.Module):
    """The frozen encoder (or its heads) ran on the actor, or the affordances came from the
    env: stored features (B, S) -> float32 (B, S)."""

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return state.float()


class OneLayerTorso(nn.Module):
    """A stored state (B, S_in) -> ReLU(layer(state)): (B, S), the one layer trained by RL (and
    stacked over the snapshots of a bag, ``StackedIQN``). Each subclass names its layer."""

    layer: nn.Linear

    def forward(self, state: torch.Tensor) -> torch.Tensor:
        return torch.relu(self.layer(state.float()))


class ProjectedFeatureTorso(OneLayerTorso):
    """The frozen features (B, S) -> ReLU(Linear_S->P): (B, P). The quantile product and the
    hidden layer after it run on B x N rows, three times an update (online, target, the
    double-Q selection); this layer runs on B rows, so the learner's trunk costs about P / S of
    the paper's, where the paper multiplies the features themselves."""

    def __init__(self, features: int, width: int):
        super().__init__()
        self.project = nn.Linear(features, width)

    @property
    def layer(self) -> nn.Linear:
        return self.project


class AffordanceTorso(OneLayerTorso):
    """The (B, 9) affordance vector -> ReLU(Linear_9->512): (B, 512). The IQN gates each state
    feature by the quantile embedding (``state * phi(tau)``); on the 9 affordances themselves a
    quantile whose embedding is 0 on a feature cannot see it (measured on an oracle after 300k
    steps: the 3 lowest of 8 quantiles blind to the red light, Q within 1 of the same value on
    either side of the stop line), as a CNN's or the frozen encoder's wide features never are."""

    def __init__(self):
        super().__init__()
        self.embed = nn.Linear(len(AFFORDANCE_STATE), AFFORDANCE_WIDTH)  # its name: the snapshots' keys

    @property
    def layer(self) -> nn.Linear:
        return self.embed


class NatureCNN(nn.Module):
    """DQN's convolutions (Mnih et al. 2015) on uint8 frames (B, C, H, W) -> (B, 3136); grids
    other than 84x84's are average-pooled to its 7x7."""

    def __init__(self, channels: int):
        super().__init__()
        self.convs = nn.Sequential(
            nn.Conv2d(channels, 32, 8, 4),
            nn.ReLU(),
            nn.Conv2d(32, 64, 4, 2),
            nn.ReLU(),
            nn.Conv2d(64, 64, 3, 1),
            nn.ReLU(),
            nn.AdaptiveAvgPool2d(DQN_GRID),
        )

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        return self.convs(pixels.float() / 255.0).flatten(1)


class ResNetTorso(nn.Module):
    """The paper's ResNet-18 encoder trained by RL: uint8 frames (B, 12, H, W) -> (B, 512 g^2).

    Channels last (NHWC), weights and frames: oneDNN's CPU convolutions are faster in that
    layout (the learner ~1.4x at the mini size, ``docs/experiments/2026-12-25-resnet-channels-last.md``);
    the DQNs' three layers gain nothing from it.
    """

    def __init__(self, resolution: int, grid: int = STATE_GRID):
        super().__init__()
        self.encoder = ResNet18Encoder(resolution, FRAMES, grid=grid).to(memory_format=torch.channels_last)

    def forward(self, pixels: torch.Tensor) -> torch.Tensor:
        frames = (pixels.float() / 255.0).contiguous(memory_format=torch.channels_last)
        return self.encoder(frames).flatten(1)


def make_torso(torso: str, resolution: int, grid: int = STATE_GRID, projection: int = 0) -> nn.Module:
    _check(torso)
    if torso == "frozen":
        return ProjectedFeatureTorso(encoder_state_size(grid), projection) if projection else FeatureTorso()
    if torso in AFFORDANCE_TORSOS:
        return AffordanceTorso()
    if torso == "resnet18":
        return ResNetTorso(resolution, grid)
    return NatureCNN(FRAMES if torso == "dqn84" else 3 * FRAMES)


def grayscale_84(stacks: np.ndarray) -> np.ndarray:
    """uint8 stacks (B, K, H, W, 3) -> (B, K, 84, 84) uint8: luminance, area-resized."""
    luma = (stacks.astype(np.float32) @ LUMA).round().clip(0, 255).astype(np.uint8)  # (B, K, H, W)
    flat = luma.reshape(-1, *luma.shape[2:])
    resized = [cv2.resize(frame, (DQN_SIZE, DQN_SIZE), interpolation=cv2.INTER_AREA) for frame in flat]
    return np.stack(resized).reshape(*luma.shape[:2], DQN_SIZE, DQN_SIZE)


def channels_first(stacks: np.ndarray) -> np.ndarray:
    """uint8 stacks (B, K, H, W, 3) -> (B, 3K, H, W) uint8, the frames' channels in the encoder's order."""
    b, k, h, w, _ = stacks.shape
    return np.ascontiguousarray(stacks.transpose(0, 1, 4, 2, 3)).reshape(b, 3 * k, h, w)


def torso_env(env: EnvSpec, torso: str, noise=(0.0, 0.0)) -> EnvSpec:
    """``env`` as a torso's actors need it: for ``explicit`` the ground-truth affordances in the
    observations, with ``noise`` (lateral m, rotation deg) on them, and no camera frames, which
    it never reads; the others' as it is (noise for them is an error, not silently dropped)."""
    _check(torso)
    noise = check_affordance_noise(noise)
    if torso != "explicit":
        if any(noise):
            raise ValueError(
                f"the noise perturbs the explicit oracle's ground-truth affordances; the {torso!r} torso reads "
                "none (use encoder=explicit, or leave the noise at [0, 0])"
            )
        return env
    return replace(env, affordance_state=True, affordance_noise=noise, pixels=False)


def make_observer(torso: str, encoder=None, world: WorldSpec | None = None) -> Callable[[list[dict]], np.ndarray]:
    """What an actor stores for a batch of B env observations: a (B, *state_shape) array of
    ``state_dtype``, from their frame stacks (B, K, H, W, 3) or, for ``explicit``, their
    affordances. ``encoder`` (a FrozenEncoder) is needed for ``frozen`` and ``predicted``, and
    ``world`` (the env's WorldSpec, which scales the affordances) for ``predicted``."""
    _check(torso)
    if torso == "explicit":
        return _affordances
    if torso in ENCODER_TORSOS and encoder is None:
        raise ValueError(f"the {torso} torso needs the frozen encoder")
    if torso == "frozen":
        return lambda observations: encoder.features(_stacks(observations)).astype(np.float16)
    if torso == "predicted":
        if world is None:
            raise ValueError("the predicted torso needs the world's spec, which scales the affordances")
        return lambda observations: np.stack(
            [
                affordance_vector(a, world)
                for a in encoder.affordances(_stacks(observations), [o["command"] for o in observations])
            ]
        )
    pixels = grayscale_84 if torso == "dqn84" else channels_first
    return lambda observations: pixels(_stacks(observations))


def observer(config) -> Callable[[list[dict]], np.ndarray]:
    """``make_observer`` for an ActorConfig: the frozen encoder (its precision, runtime and
    device as the agent's spec says) for the torsos that read one, the world's spec as the env
    builds it."""
    agent, encoder = config.agent, None
    if config.torso in ENCODER_TORSOS:
        encoder = frozen_encoder(config.encoder, agent.encoder_precision, agent.encoder_runtime, agent.torch_device)
    return make_observer(config.torso, encoder, config.env.world)


def _stacks(observations: list[dict]) -> np.ndarray:
    return np.stack([o["image"] for o in observations])  # (B, K, H, W, 3)


def _affordances(observations: list[dict]) -> np.ndarray:
    if any("affordances" not in o for o in observations):
        raise ValueError(
            "the explicit torso reads the ground-truth affordances: build the env with affordance_state=True"
        )
    return np.stack([o["affordances"] for o in observations])
