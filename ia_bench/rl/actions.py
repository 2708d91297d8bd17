"""The discrete action sets of the paper's Table 2, mapped to the env's continuous control.

The released code's layout, for ``S`` steering values: action ``a`` steers by index
``a mod S``; ``a < 3S`` throttles ``(a div S) * 0.5`` in {0, 0.5, 1} with no brake;
``a >= 3S`` brakes fully with no throttle. 27 steering values give 108 actions, 9 give 36.

* absolute steering: S values evenly spaced in [-max_steer, max_steer] (0.6 in the release:
  ``steer = (a mod 27 - 13) * 0.6 / 13``);
* derivative steering: the same S values are *changes* of the previous steering command,
  spaced in [-max_step, max_step], the result clipped to [-max_steer, max_steer]. The paper
  gives no step size; ``max_step`` 0.1 per tick (full lock in 0.6 s at 10 FPS) is our choice.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np

from ia_bench.config import check_field, preset, spec_from_dict

THROTTLES = (0.0, 0.5, 1.0)  # one row of actions each, then one braking row


@dataclass(frozen=True)
class ActionSet:
    """The ``actions`` config group."""

    name: str = "steer27"
    steer_values: int = 27
    max_steer: float = 0.6
    derivative: bool = False
    max_step: float = 0.1  # derivative only: the largest change of the steering per tick

    @classmethod
    def from_dict(cls, data: dict, where: str = "actions") -> ActionSet:
        return spec_from_dict(cls, dict(data), where)

    @classmethod
    def preset(cls, name: str) -> ActionSet:
        return cls.from_dict(preset("actions", name))

    def validate(self, where: str = "actions") -> None:
        check_field(
            self.steer_values >= 3 and self.steer_values % 2 == 1,
            where,
            "steer_values",
            "must be odd and >= 3 (one value steers straight ahead)",
        )
        check_field(0 < self.max_steer <= 1, where, "max_steer", "must be in (0, 1]")
        check_field(self.max_step > 0, where, "max_step", "must be > 0")

    @property
    def n(self) -> int:
        return self.steer_values * (len(THROTTLES) + 1)

    def steering_grid(self) -> np.ndarray:
        """(S,) the steering values (absolute) or steering changes (derivative)."""
        limit = self.max_step if self.derivative else self.max_steer
        return np.linspace(-limit, limit, self.steer_values)

    def control(self, actions: np.ndarray, previous_steer: np.ndarray) -> np.ndarray:
        """actions (B,) int and the previous steering commands (B,) -> controls (B, 3):
        steer, throttle, brake, as the env takes them."""
        actions = np.asarray(actions, dtype=np.int64)
        if np.any((actions < 0) | (actions >= self.n)):
            raise ValueError(f"actions must be in [0, {self.n}) for the {self.name} set, got {actions}")
        steer = self.steering_grid()[actions % self.steer_values]
        if self.derivative:
            steer = np.clip(np.asarray(previous_steer, dtype=np.float64) + steer, -self.max_steer, self.max_steer)
        row = actions // self.steer_values  # 0, 1, 2: throttle 0 / 0.5 / 1; 3: brake
        throttle = np.asarray((*THROTTLES, 0.0))[row]
        brake = (row == len(THROTTLES)).astype(np.float64)
        return np.stack([steer, throttle, brake], axis=1)
