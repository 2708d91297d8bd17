"""The Gymnasium env ``ia_bench/UrbanDriving-v0``: the world behind the standard API.

Action: ``[steer, throttle, brake]`` in ``[-1, 1] x [0, 1] x [0, 1]`` (steer > 0 turns
left). Observation (until the camera exists): a small state vector, see ``OBSERVATION``.
``info`` carries the affordance ground truth, the command, the reward terms, the events of
the step and, when an episode ends, why.
"""

from __future__ import annotations

from dataclasses import asdict

import gymnasium as gym
import numpy as np

from ia_bench.sim.scenario import Scenario
from ia_bench.sim.world import StepResult, World
from ia_bench.vocab import Command

OBSERVATION = (
    "speed / max_speed", "steer", "throttle", "brake", "lateral / d_max", "rotation (rad)",
    "light present", "light green", "light distance / range", "in intersection",
    *(f"command={c.name.lower()}" for c in Command),
)

SPEED_BOUND = 3.0  # observation bounds: speeds up to 3x the maximum desired speed,
LATERAL_BOUND = 10.0  # lateral errors up to 10 D_max (evaluation mode lets the ego stray)


class UrbanDrivingEnv(gym.Env):
    metadata = {"render_modes": [], "render_fps": 10}

    def __init__(self, town="town05", traffic="default", world: dict | None = None,
                 scenario: Scenario | dict | None = None, render_mode: str | None = None):
        if render_mode is not None:
            raise ValueError(f"render_mode={render_mode!r} is not supported yet (the camera issue adds 'rgb_array')")
        self.world = World(town, traffic, world)
        self.scenario = _scenario(scenario)
        low = np.array([0, -1, 0, 0, -LATERAL_BOUND, -np.pi, 0, 0, 0, 0] + [0] * len(Command), np.float32)
        high = np.array([SPEED_BOUND, 1, 1, 1, LATERAL_BOUND, np.pi, 1, 1, 1, 1] + [1] * len(Command), np.float32)
        self.observation_space = gym.spaces.Box(low, high, dtype=np.float32)
        self.action_space = gym.spaces.Box(np.array([-1, 0, 0], np.float32), np.array([1, 1, 1], np.float32))

    @property
    def road(self):
        """highway-env's ``Road``: ``env.unwrapped.road.network`` is the town's RoadNetwork."""
        return self.world.road

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        scenario = _scenario((options or {}).get("scenario", self.scenario))
        result = self.world.reset(self.np_random, scenario)
        return self._observation(result), self._info(result)

    def step(self, action):
        action = np.asarray(action, dtype=np.float64)
        if action.shape != (3,) or not np.all(np.isfinite(action)):
            raise ValueError(f"action must be 3 finite numbers [steer, throttle, brake], got {action!r}")
        result = self.world.step(*action)
        return self._observation(result), result.reward, result.terminated, result.truncated, self._info(result)

    def _observation(self, result: StepResult) -> np.ndarray:
        w, a = self.world, result.affordances
        command = np.zeros(len(Command), np.float32)
        command[int(a.command)] = 1.0
        state = [a.speed / w.spec.max_speed, *w.ego.control_input, a.lateral_distance / w.spec.reward.d_max_m, a.rotation,
                 float(a.light_present), float(a.light_green), a.light_distance / w.spec.light_range_m, float(a.in_intersection)]
        observation = np.concatenate([np.array(state, np.float32), command])
        return np.clip(observation, self.observation_space.low, self.observation_space.high)

    @staticmethod
    def _info(result: StepResult) -> dict:
        affordances = asdict(result.affordances)
        affordances["command"] = int(result.affordances.command)
        return {"affordances": affordances, "command": affordances["command"], "reward_terms": dict(result.reward_terms),
                "desired_speed": result.desired_speed, "events": dict(result.events), "reason": result.reason}


def _scenario(scenario: Scenario | dict | None) -> Scenario | None:
    if scenario is None or isinstance(scenario, Scenario):
        return scenario
    return Scenario.from_dict(dict(scenario))
