"""The expert: drives the route, obeys lights, stops for pedestrians and leaders, changes
lanes when commanded. It sees the world's ground truth (like CARLA's autopilot).

Longitudinal: the target speed is the paper's adaptive desired speed, lowered before
curves (``World.curve_speed``) and before an intersection box still occupied by another
approach's traffic; a proportional controller inverts the ego's throttle/brake model.
Lateral: pure pursuit of the optimal trajectory, inverted through the kinematic bicycle.
"""

from __future__ import annotations

import numpy as np

from ia_bench.sim.lanes import clamp
from ia_bench.sim.world import World

SPEED_GAIN = 1.5  # 1/s


class Autopilot:
    def __init__(self, world: World):
        self.world = world

    def target_speed(self) -> float:
        w = self.world
        light = w.stop_gap()
        app, gap = w.light_ahead()
        if app >= 0 and gap > 0 and self._box_blocked(app):
            light = min(light, gap)
        return min(w.adaptive_desired_speed(w.obstacle, light), w.curve_speed())

    def _box_blocked(self, approach: int) -> bool:
        """Whether traffic from another approach of this intersection is still in its box."""
        topo = self.world.town.topology
        inside = topo.connector_approach[self.world.traffic.lane]
        inside = inside[(inside >= 0) & (inside != approach)]
        return bool(np.any(topo.approach_intersection[inside] == topo.approach_intersection[approach]))

    def __call__(self) -> tuple[float, float, float]:
        return self.act()

    def act(self) -> tuple[float, float, float]:
        w, ego = self.world, self.world.ego
        v = ego.speed
        accel = clamp(SPEED_GAIN * (self.target_speed() - v), -ego.MAX_BRAKE, 3.0)
        needed = accel + ego.resistance(v)
        if needed >= 0:
            throttle, brake = needed / max(ego.MAX_ACCEL * (1.0 - v / ego.TOP_SPEED), 1e-3), 0.0
        else:
            throttle, brake = 0.0, -needed / ego.MAX_BRAKE
        lookahead = clamp(3.0 + 0.5 * v, 4.0, 10.0)
        target, _ = w.route.point_ahead(w.s, lookahead)
        c, s = np.cos(ego.heading), np.sin(ego.heading)
        dx, dy = target - ego.position
        x, y = c * dx + s * dy, -s * dx + c * dy
        curvature = 2.0 * y / max(x * x + y * y, 1e-6)
        sin_beta = clamp(curvature * ego.LENGTH / 2, -0.99, 0.99)
        delta = np.arctan(2.0 * np.tan(np.arcsin(sin_beta)))
        return clamp(delta / ego.max_steer, -1, 1), clamp(throttle, 0, 1), clamp(brake, 0, 1)
