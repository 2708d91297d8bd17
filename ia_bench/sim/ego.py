"""The ego: highway-env's kinematic bicycle model driven by steer, throttle and brake.

The world tracks the ego's lane along its route, so the per-tick scan of every lane of
the network that highway-env's ``Vehicle.on_state_update`` does is switched off.
"""

from __future__ import annotations

import numpy as np
from highway_env.road.road import Road
from highway_env.vehicle.kinematics import Vehicle

from ia_bench.sim.lanes import clamp


class EgoVehicle(Vehicle):
    LENGTH = 4.6
    WIDTH = 1.9
    MAX_ACCEL = 4.0  # at standstill, full throttle (m/s^2)
    TOP_SPEED = 25.0  # full throttle's asymptote (m/s)
    MAX_BRAKE = 8.0
    ROLLING = 0.15  # resistance (m/s^2) + DRAG * v^2
    DRAG = 0.0006

    def __init__(self, road: Road, lane_key, position: np.ndarray, heading: float, max_steer: float):
        super().__init__(None, position, heading, speed=0.0)
        self.road, self.lane_index = road, lane_key
        self.lane = road.network.get_lane(lane_key)
        self.max_steer = max_steer
        self.control_input = np.zeros(3)  # last (steer, throttle, brake)

    def resistance(self, speed: float) -> float:
        return (self.ROLLING + self.DRAG * speed**2) if speed > 0 else 0.0

    def control(self, steer: float, throttle: float, brake: float) -> None:
        """Steer in [-1, 1] (positive turns left, counter-clockwise), throttle and brake in [0, 1]."""
        steer, throttle, brake = clamp(steer, -1, 1), clamp(throttle, 0, 1), clamp(brake, 0, 1)
        self.control_input = np.array([steer, throttle, brake])
        accel = (
            throttle * self.MAX_ACCEL * max(0.0, 1.0 - self.speed / self.TOP_SPEED)
            - brake * self.MAX_BRAKE
            - self.resistance(self.speed)
        )
        self.act({"steering": steer * self.max_steer, "acceleration": accel})

    def step(self, dt: float) -> None:
        # Brakes stop the car; they do not reverse it.
        self.action["acceleration"] = max(self.action["acceleration"], -self.speed / dt)
        super().step(dt)

    def on_state_update(self) -> None:
        """No lane scan: ``World`` sets ``lane_index`` from the route."""
