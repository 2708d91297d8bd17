"""The Gymnasium contract of ia_bench/UrbanDriving-v0."""

from __future__ import annotations

import warnings
from dataclasses import replace

import gymnasium as gym
import numpy as np
import pytest
from conftest import CROSS
from gymnasium.utils.env_checker import check_env
from highway_env.road.road import RoadNetwork

import ia_bench
from ia_bench.config import ConfigError
from ia_bench.env import EnvSpec, UrbanDrivingEnv


@pytest.fixture
def env():
    env = gym.make(ia_bench.ENV_ID, town=CROSS)
    yield env
    env.close()


def test_registered_and_passes_check_env(env):
    check_env(env.unwrapped, skip_render_check=True)
    assert isinstance(env.unwrapped.road.network, RoadNetwork)


def test_observation_and_info_contract(env):
    obs, info = env.reset(seed=0)
    assert env.observation_space.contains(obs)
    assert {"affordances", "command", "reward_terms", "events", "reason", "desired_speed"} <= set(info)
    obs, reward, _terminated, _truncated, info = env.step(np.array([0.0, 0.5, 0.0], np.float32))
    assert env.observation_space.contains(obs)
    assert reward == pytest.approx(sum(info["reward_terms"].values()))
    assert set(info["reward_terms"]) == {"speed", "position", "rotation", "terminal"}
    assert {"collision_vehicle", "red_light", "intersection_crossed", "pedestrian_passed"} <= set(info["events"])


def test_same_seed_same_episode(env):
    def rollout(seed):
        obs, _ = env.reset(seed=seed)
        out = [obs["image"]]
        for _ in range(30):
            out.append(env.step(np.array([0.05, 0.6, 0.0], np.float32))[0]["image"])
        return np.array(out)

    assert np.array_equal(rollout(3), rollout(3))
    assert not np.array_equal(rollout(3), rollout(4))


def test_observation_is_the_papers_network_input(env):
    obs, _ = env.reset(seed=1)
    assert obs["image"].shape == (4, 96, 96, 3) and obs["image"].dtype == np.uint8
    for _ in range(5):
        obs, *_ = env.step(np.array([0.2, 1.0, 0.0], np.float32))
    assert obs["speed"].shape == (4,) and np.all(np.diff(obs["speed"]) > 0)  # accelerating: oldest first
    assert np.allclose(obs["steer"], 0.2) and 0 <= obs["command"] < 6


def test_labels_travel_in_info_only_when_asked():
    plain = gym.make(ia_bench.ENV_ID, town=CROSS)
    assert "labels" not in plain.reset(seed=0)[1]
    labelled = gym.make(ia_bench.ENV_ID, town=CROSS, camera={"labels": True, "resolution": 64})
    obs, info = labelled.reset(seed=0)
    assert info["labels"].shape == (4, 64, 64) and obs["image"].shape == (4, 64, 64, 3)


def test_camera_presets():
    from ia_bench.camera.spec import camera_spec

    assert camera_spec("paper").resolution == 288 and camera_spec("paper").frame_offsets == (-10, -2, -1, 0)
    with pytest.raises(ConfigError, match="known presets"):
        camera_spec("fisheye")


def test_rgb_array_render_and_bad_camera_configs():
    env = gym.make(ia_bench.ENV_ID, town=CROSS, render_mode="rgb_array")
    env.reset(seed=0)
    frame = env.render()
    assert frame.shape == (384, 384, 3) and frame.dtype == np.uint8
    for camera, field in (
        ({"resolution": 100}, "camera.resolution"),
        ({"weathers": ["snow"]}, "camera.weathers"),
        ({"frame_offsets": [-2, -1]}, "camera.frame_offsets"),
        ({"lateral_augment_m": 9}, "camera.lateral_augment_m"),
        ({"supersample": 0}, "camera.supersample"),
        ({"supersample": 2.5}, "camera.supersample"),
    ):
        with pytest.raises(ConfigError, match=field):
            gym.make(ia_bench.ENV_ID, town=CROSS, camera=camera)


def test_bad_actions_are_refused_with_a_message_and_out_of_range_ones_clipped_with_one_warning(env):
    with pytest.raises(RuntimeError, match="before a successful reset"):
        env.unwrapped.step([0.0, 0.0, 0.0])
    env.reset(seed=0)
    for bad in (np.array([0.0, 1.0]), np.array([np.nan, 1.0, 0.0]), "abc", [0.0, "x", 1.0]):
        with pytest.raises(ValueError, match=r"step\(action\): 3 finite numbers \[steer, throttle, brake\]"):
            env.unwrapped.step(bad)
    with pytest.warns(UserWarning, match=r"outside \[-1, 1\] x \[0, 1\] x \[0, 1\]; clipped to \[1.0, 1.0, 1.0\]"):
        env.unwrapped.step([5, 5, 5])
    assert env.unwrapped.world.ego.control_input.tolist() == [1.0, 1.0, 1.0]  # what the car was given
    with warnings.catch_warnings():
        warnings.simplefilter("error")
        env.unwrapped.step([-3, 0, 2])  # said once per env


def test_a_failed_reset_is_named_and_leaves_the_env_refusing_to_step(env):
    env.reset(seed=0)
    with pytest.raises(
        TypeError, match=r"reset\(options=\{'scenario': ...\}\): a Scenario or a dict .* got 'r1c1:N' \(str\)"
    ):
        env.reset(options={"scenario": "r1c1:N"})
    with pytest.raises(RuntimeError, match="before a successful reset"):
        env.unwrapped.step([0.0, 0.5, 0.0])
    with pytest.raises(ValueError, match="unknown option"):
        env.reset(options={"scenari": {}})
    with pytest.raises(ConfigError, match="orders"):
        env.reset(options={"scenario": {"start": "r1c1:N", "orders": ["fly"]}})
    env.reset(seed=0)
    env.unwrapped.step([0.0, 0.5, 0.0])


def test_scenario_through_reset_options(env):
    _, _info = env.reset(seed=0, options={"scenario": {"start": "r1c1:N", "lane": 0, "s": 12.0, "orders": ["left"]}})
    world = env.unwrapped.world
    assert world.route.n_orders == 1 and world.town.lanes[world.route.leg.lane].key[0] == "r1c1.No"


def _five_steps(env) -> dict:
    env.reset(seed=3)
    for _ in range(5):
        observation = env.step([0.1, 0.6, 0.0])[0]
    return observation


def test_an_env_spec_builds_the_env_its_keyword_arguments_build_and_keys_what_fixes_its_episodes():
    arguments = {"town": CROSS, "traffic": {"vehicles": 3, "pedestrians": 2}, "camera": {"resolution": 64}}
    spec = EnvSpec.from_dict(arguments)
    assert EnvSpec.from_dict(spec.as_dict()) == spec  # what an agent's config.json holds reads back
    by_spec, by_arguments = (_five_steps(env) for env in (spec.make(), UrbanDrivingEnv(**arguments)))
    assert by_spec.keys() == by_arguments.keys()
    assert all(np.array_equal(by_spec[k], by_arguments[k]) for k in by_spec)
    key = spec.key()
    # the camera's fields the configs leave alone are keyed only where changed; so are the observation options
    assert set(key) == {"town", "traffic", "world", "camera"}
    assert set(key["camera"]) == {"resolution", "view_m", "frame_offsets", "weathers"}
    oracle = replace(spec, camera=replace(spec.camera, noise=2.0), affordance_state=True, pixels=False)
    assert oracle.key()["camera"]["noise"] == 2.0 and (oracle.key()["affordance_state"], oracle.key()["pixels"]) == (
        True,
        False,
    )
    assert spec.key() != replace(spec, world=replace(spec.world, mode="eval")).key()
    assert "image" not in oracle.make().reset(seed=0)[0]


def test_bad_env_specs_name_the_field():
    with pytest.raises(ConfigError, match=r"env: unknown field\(s\) \['towns'\]"):
        EnvSpec.from_dict({"towns": [CROSS]})
    with pytest.raises(ConfigError, match="env.affordance_noise: the affordance noise is"):
        EnvSpec.from_dict({"affordance_state": True, "affordance_noise": [1.0]})
    with pytest.raises(ConfigError, match="env.affordance_noise: perturbs the affordances observation"):
        EnvSpec.from_dict({"affordance_noise": [1.0, 2.0]})
    with pytest.raises(ConfigError, match="env.world: unknown field"):
        EnvSpec.from_dict({"world": {"mood": "eval"}})
