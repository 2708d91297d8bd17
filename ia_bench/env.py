"""The Gymnasium env ``ia_bench/UrbanDriving-v0``: the world and its camera behind the standard API.

Action: ``[steer, throttle, brake]`` in ``[-1, 1] x [0, 1] x [0, 1]`` (steer > 0 turns left).
Observation, the paper's network input: ``image`` the frame stack (K, H, W, 3) uint8,
``speed`` and ``steer`` the last 4 speeds (m/s) and steering commands, ``command`` the
navigation command; with ``affordance_state`` also ``affordances``, the ground-truth
affordances as a vector (``AFFORDANCE_STATE``), which only the oracle ``explicit`` RL torso
reads (the ``predicted`` torso builds the same vector from an encoder's heads); with
``pixels=False`` no ``image`` (the camera draws its weather and viewpoint, renders nothing:
a third of an oracle actor's step). ``info`` carries the affordance ground truth (for the
camera's viewpoint), the command, the reward terms, the events of the step, why an episode
ended, and with ``camera.labels`` the label stack (K, H, W).

``EnvSpec`` is the same set of arguments typed: the RL actors and the test protocol build
their envs from one, and cache what they produce by its ``key``.
"""

from __future__ import annotations

import json
import warnings
from collections import deque
from dataclasses import asdict, dataclass, fields
from typing import Any, ClassVar

import gymnasium as gym
import numpy as np

from ia_bench.camera.overlay import HumanView
from ia_bench.camera.renderer import Camera
from ia_bench.camera.spec import CameraSpec, camera_spec, viewpoint_affordances
from ia_bench.camera.stack import FrameStack
from ia_bench.config import ConfigError, identity_fields
from ia_bench.sim.scenario import Scenario
from ia_bench.sim.spec import TownSpec, TrafficSpec, WorldSpec, town_spec, traffic_spec
from ia_bench.sim.world import PATH_HORIZON_M, StepResult, World
from ia_bench.vocab import Command, LightState

HISTORY = 4  # the last 4 speeds and steering values, as the paper's network takes them
MAX_SPEED = 30.0  # m/s, observation bound
# The ``affordances`` vector: the paper's affordances (CAL's, Sauer et al. 2018) as a
# perfect perception would give them, each scaled to about [-1, 1]; the speed is in ``speed``.
AFFORDANCE_STATE = (
    "lateral_distance",
    "rotation",
    "light_present",
    "light_red",
    "light_yellow",
    "light_green",
    "light_distance",
    "in_intersection",
    "obstacle_distance",
)


# The camera's fields that the config files leave to their defaults: in an env's key only where
# changed, so the keys of the agents and evaluations made before the typed spec are unchanged.
CAMERA_KEYED_WHEN_CHANGED = ("ego_row", "lateral_augment_m", "yaw_augment_deg", "labels", "noise", "supersample")
OBSERVATION_OPTIONS = ("affordance_state", "affordance_noise", "pixels")  # EnvSpec's fields beside the world's


@dataclass(frozen=True)
class EnvSpec:
    """One env, typed: its town, traffic, world (reward and mode included) and camera, and what
    the observation holds. The RL actors, the test protocol and the tools build their envs from
    it (``make``); what it keys (``key``) fixes what those envs produce for a given seed."""

    town: TownSpec
    traffic: TrafficSpec
    world: WorldSpec
    camera: CameraSpec
    affordance_state: bool = False  # the ground-truth affordances in the observation (the oracle's state)
    affordance_noise: tuple[float, float] = (0.0, 0.0)  # (lateral m, rotation deg) std on those affordances
    pixels: bool = True  # False: no frames drawn, no ``image`` (a state without pixels)

    def __post_init__(self):
        if any(self.affordance_noise) and not self.affordance_state:
            raise ConfigError("env.affordance_noise: perturbs the affordances observation; set affordance_state too")

    @classmethod
    def from_dict(cls, data: dict[str, Any], where: str = "env") -> EnvSpec:
        """From ``UrbanDrivingEnv``'s keyword arguments (presets by name, specs as dicts or
        specs), each missing one at the env's default."""
        known = {f.name for f in fields(cls)}
        unknown = sorted(set(data) - known)
        if unknown:
            raise ConfigError(f"{where}: unknown field(s) {unknown}; known fields: {sorted(known)}")
        world = data.get("world")
        try:
            noise = check_affordance_noise(data.get("affordance_noise", (0.0, 0.0)))
        except ValueError as err:
            raise ConfigError(f"{where}.affordance_noise: {err}") from None
        return cls(
            town=town_spec(data.get("town", "town05")),
            traffic=traffic_spec(data.get("traffic", "default")),
            world=world if isinstance(world, WorldSpec) else WorldSpec.from_dict(world or {}, f"{where}.world"),
            camera=camera_spec(data.get("camera")),
            affordance_state=bool(data.get("affordance_state", False)),
            affordance_noise=noise,
            pixels=bool(data.get("pixels", True)),
        )

    def as_dict(self) -> dict[str, Any]:
        """Every field, as JSON would hold it (an agent's ``config.json``)."""
        return json.loads(json.dumps(asdict(self)))

    def key(self) -> dict[str, Any]:
        """What fixes the envs' episodes, for a cache key: the town, traffic and world whole;
        the camera's resolution, view, frames and weathers, its other fields where changed; the
        observation options where set."""
        default = EnvSpec.__dataclass_fields__
        options = {k: getattr(self, k) for k in OBSERVATION_OPTIONS if getattr(self, k) != default[k].default}
        return json.loads(
            json.dumps(
                {
                    "town": self.town.key(),
                    "traffic": self.traffic.key(),
                    "world": asdict(self.world),
                    "camera": identity_fields(self.camera, CAMERA_KEYED_WHEN_CHANGED),
                    **options,
                }
            )
        )

    def make(self, scenario: Scenario | dict | None = None, render_mode: str | None = None) -> UrbanDrivingEnv:
        return UrbanDrivingEnv(
            self.town,
            self.traffic,
            self.world,
            self.camera,
            scenario,
            render_mode,
            self.affordance_state,
            self.affordance_noise,
            self.pixels,
        )


class UrbanDrivingEnv(gym.Env):
    metadata: ClassVar[dict] = {"render_modes": ["rgb_array"], "render_fps": 10}

    def __init__(
        self,
        town: str | dict | TownSpec = "town05",
        traffic: str | dict | TrafficSpec = "default",
        world: dict | WorldSpec | None = None,
        camera: dict | CameraSpec | None = None,
        scenario: Scenario | dict | None = None,
        render_mode: str | None = None,
        affordance_state: bool = False,
        affordance_noise: tuple[float, float] = (0.0, 0.0),
        pixels: bool = True,
    ):
        if render_mode not in (None, "rgb_array"):
            raise ValueError(f"render_mode={render_mode!r}: only 'rgb_array' (or None) is supported")
        self.render_mode = render_mode
        self.world = World(town, traffic, world)
        self.camera_spec = camera_spec(camera)
        self.camera = Camera(self.world, self.camera_spec)
        self.frames = FrameStack(self.camera_spec.frame_offsets)
        self.label_frames = FrameStack(self.camera_spec.frame_offsets)
        self.human_view = HumanView(self.camera) if render_mode == "rgb_array" else None
        self.scenario = _scenario(scenario)
        self.pixels = pixels
        n, k = self.camera_spec.resolution, len(self.camera_spec.frame_offsets)
        self.observation_space = gym.spaces.Dict(
            {
                **({"image": gym.spaces.Box(0, 255, (k, n, n, 3), np.uint8)} if pixels else {}),
                "speed": gym.spaces.Box(0.0, MAX_SPEED, (HISTORY,), np.float32),
                "steer": gym.spaces.Box(-1.0, 1.0, (HISTORY,), np.float32),
                "command": gym.spaces.Discrete(len(Command)),
                **(
                    {"affordances": gym.spaces.Box(-1.0, 1.0, (len(AFFORDANCE_STATE),), np.float32)}
                    if affordance_state
                    else {}
                ),
            }
        )
        self.affordance_state = affordance_state
        self.affordance_noise = check_affordance_noise(affordance_noise)
        if any(self.affordance_noise) and not affordance_state:
            raise ValueError(
                "affordance_noise perturbs the affordances observation: build the env with affordance_state=True"
            )
        self.action_space = gym.spaces.Box(np.array([-1, 0, 0], np.float32), np.array([1, 1, 1], np.float32))
        self.viewpoint = (0.0, 0.0)
        self._ready, self._warned_clip = False, False

    @property
    def road(self):
        """highway-env's ``Road``: ``env.unwrapped.road.network`` is the town's RoadNetwork."""
        return self.world.road

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        self._ready = False  # until this reset has succeeded: no step on a half-reset episode
        super().reset(seed=seed)
        unknown = sorted(set(options or {}) - {"scenario"})
        if unknown:
            raise ValueError(f"reset(options=...): unknown option(s) {unknown}; known: ['scenario']")
        scenario = _scenario((options or {}).get("scenario", self.scenario), "reset(options={'scenario': ...})")
        result = self.world.reset(self.np_random, scenario)
        rng = self.np_random.spawn(1)[0]
        self.camera.begin_episode(rng)
        spec = self.camera_spec
        # Viewpoint augmentation: the camera moved around the car for the whole episode.
        self.viewpoint = spec.draw_viewpoint(rng)
        if self.pixels:
            rgb, labels = self.camera.render(*self.viewpoint)
            self.frames.reset(rgb)
            self.label_frames.reset(labels)
        self.speeds, self.steers = deque([0.0] * HISTORY, maxlen=HISTORY), deque([0.0] * HISTORY, maxlen=HISTORY)
        if any(self.affordance_noise):
            self.noise_rng = self.np_random.spawn(1)[0]
        info = self._info(result)
        self._ready = True
        return self._observation(result, info), info

    def step(self, action):
        """``action``: [steer in [-1, 1], throttle in [0, 1], brake in [0, 1]]. Values outside the
        box are clipped to it (as gymnasium's ClipAction does: a Gaussian policy's samples), with
        one warning per env."""
        if not self._ready:
            raise RuntimeError("step() before a successful reset(): the env has no episode to go on with")
        try:
            action = np.asarray(action, dtype=np.float64)
        except (TypeError, ValueError):
            action = None
        if action is None or action.shape != (3,) or not np.all(np.isfinite(action)):
            raise ValueError(f"step(action): 3 finite numbers [steer, throttle, brake] are needed, got {action!r}")
        clipped = np.clip(action, self.action_space.low, self.action_space.high)
        if not np.array_equal(clipped, action) and not self._warned_clip:
            warnings.warn(
                f"step(action): {action.tolist()} is outside [-1, 1] x [0, 1] x [0, 1]; clipped to {clipped.tolist()} "
                "(said once per env)",
                stacklevel=2,
            )
            self._warned_clip = True
        result = self.world.step(*clipped)
        if self.pixels:
            rgb, labels = self.camera.render(*self.viewpoint)
            self.frames.push(rgb)
            self.label_frames.push(labels)
        self.speeds.append(self.world.ego.speed)
        self.steers.append(float(self.world.ego.control_input[0]))
        info = self._info(result)
        return self._observation(result, info), result.reward, result.terminated, result.truncated, info

    def render(self):
        if self.human_view is None:
            return None
        return self.human_view.render()

    def _observation(self, result: StepResult, info: dict) -> dict:
        observation = {
            **({"image": self.frames.stack()} if self.pixels else {}),
            "speed": np.clip(np.array(self.speeds, np.float32), 0.0, MAX_SPEED),
            "steer": np.array(self.steers, np.float32),
            "command": int(result.affordances.command),
        }
        if self.affordance_state:
            observation["affordances"] = self._affordance_vector(info["affordances"])
        return observation

    def _affordance_vector(self, affordances: dict) -> np.ndarray:
        """``info``'s affordances (the camera's viewpoint) as the ``AFFORDANCE_STATE`` vector.
        With ``affordance_noise`` (lateral m, rotation deg), Gaussian noise of those standard
        deviations on the two errors, drawn anew each frame: a perception as imprecise as an
        encoder's heads."""
        if any(self.affordance_noise):
            lateral_m, rotation_deg = self.affordance_noise
            affordances = {
                **affordances,
                "lateral_distance": affordances["lateral_distance"] + lateral_m * self.noise_rng.normal(),
                "rotation": affordances["rotation"] + np.deg2rad(rotation_deg) * self.noise_rng.normal(),
            }
        return affordance_vector(affordances, self.world.spec)

    def _info(self, result: StepResult) -> dict:
        affordances = dict(vars(result.affordances))  # flat scalars: asdict deep-copies each one, at 2% of a step
        affordances["command"] = int(result.affordances.command)
        affordances["lateral_distance"], affordances["rotation"] = viewpoint_affordances(
            affordances["lateral_distance"], affordances["rotation"], self.viewpoint
        )
        info = {
            "affordances": affordances,
            "command": affordances["command"],
            "reward_terms": dict(result.reward_terms),
            "desired_speed": result.desired_speed,
            "events": dict(result.events),
            "reason": result.reason,
            "weather": self.camera.weather.name,
            "viewpoint": self.viewpoint,
        }
        if self.camera_spec.labels and self.pixels:
            info["labels"] = self.label_frames.stack()
        return info


def affordance_vector(affordances: dict, world: WorldSpec) -> np.ndarray:
    """Affordances in SI units (lateral m, rotation rad, distances m, the light's state a
    ``LightState``) -> the ``AFFORDANCE_STATE`` vector (float32, in [-1, 1]): the errors over
    the reward's D_max and angle_max, distances over the light's range and the obstacle
    horizon, the light's state one-hot (all 0 without a light)."""
    state, reward = affordances["light_state"], world.reward
    vector = (
        affordances["lateral_distance"] / reward.d_max_m,
        affordances["rotation"] / np.deg2rad(reward.angle_max_deg),
        affordances["light_present"],
        state == LightState.RED,
        state == LightState.YELLOW,
        state == LightState.GREEN,
        affordances["light_distance"] / world.light_range_m,
        affordances["in_intersection"],
        min(affordances["obstacle_distance"], PATH_HORIZON_M) / PATH_HORIZON_M,
    )
    return np.clip(np.array(vector, np.float32), -1.0, 1.0)


def check_affordance_noise(noise) -> tuple[float, float]:
    """(lateral m, rotation deg) standard deviations, or a ValueError saying what is wrong."""
    if (
        not isinstance(noise, (list, tuple))
        or len(noise) != 2
        or not all(isinstance(x, (int, float)) and x >= 0 for x in noise)
    ):
        raise ValueError(f"the affordance noise is [lateral m, rotation deg], two numbers >= 0; got {noise!r}")
    return float(noise[0]), float(noise[1])


def _scenario(scenario: Scenario | dict | None, where: str = "scenario") -> Scenario | None:
    if scenario is None or isinstance(scenario, Scenario):
        return scenario
    if not isinstance(scenario, dict):
        raise TypeError(
            f"{where}: a Scenario or a dict {{'start': 'r1c0:E', 'lane': 0, 's': 10.0, 'orders': ['left', ...]}}, "
            f"got {scenario!r} ({type(scenario).__name__})"
        )
    return Scenario.from_dict(scenario, where)
