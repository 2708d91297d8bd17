"""What the actors store and the network's torso reads: the frozen encoder's features, its
heads' affordances (the CAL-like control), the ground-truth affordances (the oracle control),
or the pixels of the Figure 7 baselines (DQN at
84x84 grayscale, DQN and ResNet-18 at full size)."""

from __future__ import annotations

import numpy as np
import pytest
import torch

from ia_bench.affordance.encoder import ResNet18Encoder
from ia_bench.affordance.features import FrozenEncoder
from ia_bench.affordance.model import (
    LIGHT_RANGE_M,
    ROTATION_SCALE,
    AffordanceModel,
    EncoderVariant,
    frames_tensor,
)
from ia_bench.env import AFFORDANCE_STATE, UrbanDrivingEnv
from ia_bench.rl import inputs
from ia_bench.sim.spec import WorldSpec
from ia_bench.vocab import RL_TORSOS, Command


@pytest.mark.parametrize("torso", RL_TORSOS)
def test_each_torso_reads_its_stored_state_into_the_iqn_state(torso):
    resolution, rng = 64, np.random.default_rng(0)
    observations = [
        {
            "image": rng.integers(0, 256, (4, resolution, resolution, 3), dtype=np.uint8),
            "command": int(Command.FOLLOW_LANE),
            "affordances": rng.uniform(-1, 1, len(AFFORDANCE_STATE)).astype(np.float32),
        }
        for _ in range(2)
    ]
    encoder = FrozenEncoder(AffordanceModel(resolution, EncoderVariant.preset("all")))
    stored = inputs.make_observer(torso, encoder, WorldSpec())(observations)
    assert stored.shape == (2, *inputs.state_shape(torso, resolution)) and stored.dtype == inputs.state_dtype(torso)
    state = inputs.make_torso(torso, resolution).eval()(torch.from_numpy(stored))
    assert state.shape == (2, inputs.state_size(torso)) and state.dtype == torch.float32


def test_the_resnet_torso_runs_channels_last_and_reads_what_the_encoder_reads():
    """The RL-trained ResNet-18 keeps its weights and frames channels last (for speed): its
    state is the ResNet-18 encoder's on the same frames, in the encoder's order, and its
    weights load into a fresh torso (a snapshot, an actor's copy) as they are."""
    torch.manual_seed(0)
    torso = inputs.make_torso("resnet18", 64).eval()
    assert torso.encoder.stem[0].weight.is_contiguous(memory_format=torch.channels_last)
    plain = ResNet18Encoder(64, 4).eval()
    plain.load_state_dict(torso.encoder.state_dict())
    pixels = torch.randint(0, 256, (3, 12, 64, 64), dtype=torch.uint8)
    with torch.no_grad():
        state = torso(pixels)
        torch.testing.assert_close(state, plain(pixels.float() / 255.0).flatten(1), rtol=1e-4, atol=1e-5)
        copy = inputs.make_torso("resnet18", 64).eval()
        copy.load_state_dict(torso.state_dict())
        assert torch.equal(copy(pixels), state)


def test_the_explicit_torso_reads_the_envs_ground_truth_affordances():
    env = UrbanDrivingEnv("town05", traffic="empty", camera={"resolution": 64}, affordance_state=True)
    observation, info = env.reset(seed=4)
    for _ in range(5):
        observation, *_, info = env.step(np.array([0.3, 1.0, 0.0]))  # steering off the lane centre
    state = inputs.make_observer("explicit")([observation])[0]
    assert env.observation_space["affordances"].contains(state)
    named = dict(zip(AFFORDANCE_STATE, state.tolist()))
    truth = info["affordances"]
    assert named["lateral_distance"] == pytest.approx(
        truth["lateral_distance"] / env.world.spec.reward.d_max_m, abs=1e-6
    )
    assert named["lateral_distance"] > 0.01 and named["rotation"] > 0.01  # steered left: left of the route, turned left
    assert named["light_present"] == float(truth["light_present"])
    assert named["light_red"] + named["light_yellow"] + named["light_green"] == float(truth["light_present"])
    with pytest.raises(ValueError, match="affordance_state=True"):
        inputs.make_observer("explicit")(
            [UrbanDrivingEnv("town05", traffic="empty", camera={"resolution": 64}).reset(seed=4)[0]]
        )


def test_dqn84_frames_are_luminance_at_84x84():
    stacks = np.zeros((1, 4, 96, 96, 3), np.uint8)
    stacks[0, 1] = (200, 100, 50)  # frame 1 a flat colour: 0.299 * 200 + 0.587 * 100 + 0.114 * 50 = 124.2
    frames = inputs.grayscale_84(stacks)
    assert frames.shape == (1, 4, 84, 84) and frames.dtype == np.uint8
    assert np.all(frames[0, 1] == 124) and np.all(frames[0, [0, 2, 3]] == 0)


def test_full_size_pixels_keep_the_encoders_channel_order():
    stacks = np.random.default_rng(2).integers(0, 256, (3, 4, 64, 64, 3), dtype=np.uint8)
    torch.testing.assert_close(torch.from_numpy(inputs.channels_first(stacks)).float() / 255, frames_tensor(stacks, 4))


def test_the_predicted_torso_reads_the_encoders_heads_as_the_oracles_vector():
    model = AffordanceModel(64, EncoderVariant.preset("all"))
    heads = {
        "light_presence": [-5.0, 5.0],
        "light_state": [-5.0, 5.0],
        "intersection": [5.0, -5.0],
        "regression": [0.5, 0.7, 0.1],
    }
    # heads that ignore the image: a green light 22.5 m ahead, 0.7 m left, turned 0.05 rad, outside a box
    with torch.no_grad():
        for name, bias in heads.items():
            last = getattr(model, name)[-1]
            last.weight.zero_()
            last.bias.copy_(torch.tensor(bias))
    world = WorldSpec()
    stacks = [{"image": np.zeros((4, 64, 64, 3), np.uint8), "command": int(Command.LEFT)}] * 2
    state = dict(
        zip(AFFORDANCE_STATE, inputs.make_observer("predicted", FrozenEncoder(model), world)(stacks)[1].tolist())
    )
    assert state["lateral_distance"] == pytest.approx(0.7 / world.reward.d_max_m)
    assert state["rotation"] == pytest.approx(0.1 * ROTATION_SCALE / np.deg2rad(world.reward.angle_max_deg))
    assert (state["light_present"], state["light_red"], state["light_yellow"], state["light_green"]) == (
        1.0,
        0.0,
        0.0,
        1.0,
    )
    assert state["light_distance"] == pytest.approx(0.5 * LIGHT_RANGE_M / world.light_range_m)
    assert state["in_intersection"] == 0.0 and state["obstacle_distance"] == 1.0  # no obstacle head: none ahead
    with pytest.raises(ValueError, match="world's spec"):
        inputs.make_observer("predicted", FrozenEncoder(model))


def test_the_predicted_torso_reads_each_observations_command_pair_from_conditional_lane_heads():
    model = AffordanceModel(64, EncoderVariant.preset("predicted_conditional"))
    with torch.no_grad():  # heads that ignore the image: command c's lateral distance 0.1 * c m, its rotation -0.1 * c
        last = model.regression[-1]
        last.weight.zero_()
        last.bias.copy_(torch.tensor([0.0, *(v for c in Command for v in (0.1 * c, -0.1 * c))]))
    world = WorldSpec()
    observations = [
        {"image": np.zeros((4, 64, 64, 3), np.uint8), "command": int(c)}
        for c in (Command.LEFT, Command.RIGHT, Command.STRAIGHT)
    ]
    state = inputs.make_observer("predicted", FrozenEncoder(model), world)(observations)
    assert state[:, AFFORDANCE_STATE.index("lateral_distance")] * world.reward.d_max_m == pytest.approx([0.1, 0.2, 0.3])
    assert state[:, AFFORDANCE_STATE.index("rotation")] == pytest.approx(
        -np.array([0.1, 0.2, 0.3]) * ROTATION_SCALE / np.deg2rad(world.reward.angle_max_deg)
    )


@pytest.mark.parametrize("torso", ["frozen", "predicted"])
def test_the_encoder_torsos_need_an_encoder_and_unknown_torsos_are_named(torso):
    with pytest.raises(ValueError, match="needs the frozen encoder"):
        inputs.make_observer(torso)
    with pytest.raises(ValueError, match="unknown RL torso 'vit'"):
        inputs.state_shape("vit", 64)


def test_the_oracles_noise_perturbs_its_two_errors_alone_and_repeats_with_the_seed():
    def env(noise):
        return UrbanDrivingEnv(
            "town05", traffic="empty", camera={"resolution": 64}, affordance_state=True, affordance_noise=noise
        )

    first, again, exact = (
        e.reset(seed=4)[0]["affordances"] for e in (env((0.5, 3.0)), env((0.5, 3.0)), env((0.0, 0.0)))
    )
    assert np.array_equal(first, again)
    assert first[0] != exact[0] and first[1] != exact[1] and np.array_equal(first[2:], exact[2:])
    with pytest.raises(ValueError, match="affordance_state=True"):  # noise on no affordances is a mistake, not a no-op
        UrbanDrivingEnv("town05", traffic="empty", camera={"resolution": 64}, affordance_noise=(0.5, 3.0))


def test_the_affordance_torsos_widen_the_nine_affordances_with_weights_rl_trains():
    """The replay keeps the (9,) vector; the network sees ReLU(Linear_9->512) of it, so that no
    quantile of the IQN is blind to a single affordance (see AffordanceTorso)."""
    for torso in inputs.AFFORDANCE_TORSOS:
        assert (
            inputs.state_shape(torso, 64) == (len(AFFORDANCE_STATE),)
            and inputs.state_size(torso) == inputs.AFFORDANCE_WIDTH
        )
        module = inputs.make_torso(torso, 64)
        state = module(torch.randn(3, len(AFFORDANCE_STATE)))
        assert (
            state.shape == (3, inputs.AFFORDANCE_WIDTH)
            and (state >= 0).all()
            and sum(p.numel() for p in module.parameters()) > 0
        )


def test_the_features_projection_maps_the_stored_features_to_its_width_with_weights_rl_trains():
    """rl.state_projection P: the replay keeps the (512 g^2,) features; the IQN multiplies
    ReLU(Linear_{512 g^2}->P) of them with its quantile embedding."""
    assert inputs.state_size("frozen", 2, 256) == 256 and inputs.state_shape("frozen", 64, 2) == (2048,)
    module = inputs.make_torso("frozen", 64, 2, 256)
    state = module(torch.randn(3, 2048).half())
    assert state.shape == (3, 256) and (state >= 0).all() and state.dtype == torch.float32
    assert [p.shape for p in module.parameters()] == [(256, 2048), (256,)]
    assert not any(True for _ in inputs.make_torso("frozen", 64, 2).parameters())  # 0: the paper's features
