"""The Gymnasium contract of ia_bench/UrbanDriving-v0."""

from __future__ import annotations

import gymnasium as gym
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env
from highway_env.road.road import RoadNetwork

import ia_bench
from conftest import CROSS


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
    obs, reward, terminated, truncated, info = env.step(np.array([0.0, 0.5, 0.0], np.float32))
    assert env.observation_space.contains(obs)
    assert reward == pytest.approx(sum(info["reward_terms"].values()))
    assert set(info["reward_terms"]) == {"speed", "position", "rotation", "terminal"}
    assert {"collision_vehicle", "red_light", "intersection_crossed", "pedestrian_passed"} <= set(info["events"])


def test_same_seed_same_episode(env):
    def rollout(seed):
        obs, _ = env.reset(seed=seed)
        out = [obs]
        for _ in range(30):
            out.append(env.step(np.array([0.05, 0.6, 0.0], np.float32))[0])
        return np.array(out)
    assert np.array_equal(rollout(3), rollout(3))


def test_bad_actions_are_refused_with_a_message(env):
    env.reset(seed=0)
    with pytest.raises(ValueError, match="steer, throttle, brake"):
        env.step(np.array([0.0, 1.0]))
    with pytest.raises(ValueError, match="finite"):
        env.step(np.array([np.nan, 1.0, 0.0]))


def test_scenario_through_reset_options(env):
    _, info = env.reset(seed=0, options={"scenario": {"start": "r1c1:N", "lane": 0, "s": 12.0, "orders": ["left"]}})
    world = env.unwrapped.world
    assert world.route.n_orders == 1 and world.town.lanes[world.route.leg.lane].key[0] == "r1c1.No"
