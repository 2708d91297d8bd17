"""The Intelligent Driver Model (Treiber et al. 2000), vectorised, and the path queries it needs.

A driver follows a *path*: a few lanes ahead of it, each with the distance along the path
from the driver's centre to that lane's start (``base``; ``-s`` for its current lane).
Anything on a path lane ahead - a vehicle, a pedestrian, a stop line - is an obstacle at
a gap measured bumper to bumper along the path.
"""

from __future__ import annotations

import numpy as np

from ia_bench.sim.lanes import LaneTable

FAR = 1e3  # "no obstacle" gap (m)
MOVING_SPEED = 0.3  # m/s: slower drivers count as stopped


def idm_acceleration(speed, desired_speed, gaps, obstacle_speeds, max_accel, comfort_decel, headway, min_gap):
    """IDM: a = a_max [1 - (v/v0)^4 - (s*/s)^2], s* = s0 + max(0, vT + v dv / (2 sqrt(a_max b))).

    speed, desired_speed: (N,); gaps, obstacle_speeds: (N, K) for K obstacle kinds (the
    interaction term of the most constraining one is used). Returns (N,) m/s^2.
    """
    free = np.where(desired_speed > 0.01, 1.0 - (speed / np.maximum(desired_speed, 0.01)) ** 4, -1.0)  # v0 = 0: brake
    dv = speed[:, None] - obstacle_speeds
    s_star = min_gap + np.maximum(
        0.0, speed[:, None] * headway + speed[:, None] * dv / (2.0 * np.sqrt(max_accel * comfort_decel))
    )
    interaction = (s_star / np.maximum(gaps, 0.05)) ** 2
    return max_accel * (free - interaction.max(axis=1))


def vehicle_gaps(path_lanes, path_base, own_length, lanes, s, lengths, speeds):
    """Gap to, and speed of, the nearest vehicle ahead on each driver's path.

    path_lanes, path_base: (N, M); own_length: (N,); lanes, s, lengths, speeds: (K,) for the
    candidate leaders (a vehicle may appear twice, e.g. in both lanes during a lane change).
    On each path lane the leader is the first candidate beyond the driver's centre (so a
    driver never leads itself), found by binary search in the candidates sorted by
    (lane, s). Returns (N,), (N,).
    """
    if len(lanes) == 0:
        return np.full(len(path_lanes), FAR), np.zeros(len(path_lanes))
    span = 1e4  # > any lane length: key = lane * span + s orders by lane, then s
    key = lanes * span + s
    order = np.argsort(key)
    sorted_key = key[order]
    first_s = -path_base  # the driver's centre in each path lane's coordinate: look beyond it
    query = path_lanes * span + np.maximum(first_s, -1.0) + 1e-9
    pos = np.minimum(np.searchsorted(sorted_key, query), len(key) - 1)
    leader = order[pos]  # (N, M)
    found = lanes[leader] == path_lanes
    found &= s[leader] > first_s
    gap = np.where(found, np.minimum(path_base + s[leader] - 0.5 * (own_length[:, None] + lengths[leader]), FAR), FAR)
    best = gap.argmin(axis=1)
    rows = np.arange(len(best))
    nearest = gap[rows, best]
    return nearest, np.where(nearest < FAR, speeds[leader[rows, best]], 0.0)


def pedestrian_gaps(
    table: LaneTable,
    path_lanes,
    path_base,
    own_length,
    own_speed,
    own_position,
    reach,
    points,
    motion,
    blocking_half_width,
    approach_margin,
):
    """Drivers and crossing pedestrians, in each driver's path frame.

    A pedestrian within ``blocking_half_width`` of a path lane's centre, ahead of the rear
    bumper, is an obstacle at that gap (0 beside the body: a driver does not move off with
    someone at its flank). The band is per driver: a driver off its lane's centre (a lane
    change, a corner cut) sweeps wider. One walking in blocks from ``approach_margin``
    further out: a driver may yet veer toward it (the turn-in of a corner), so nobody is
    passed at arm's length. A pedestrian outside that, beside a moving driver or within its
    stopping zone and walking in, must hold: pedestrians do not step in front of moving
    cars, and the ones that hold stand ``approach_margin`` clear of the band. One that
    blocks any of a driver's lanes never holds for that driver, and nobody holds for a
    stopped one (they walk around it, see ``Pedestrians.step``), so drivers and
    pedestrians never wait for each other in a cycle. Only pairs closer than the driver's
    ``reach`` (m) are examined.

    path_lanes, path_base: (N, M); own_length, own_speed, reach, blocking_half_width: (N,);
    own_position: (N, 2); points, motion: (P, 2) positions and walking directions;
    approach_margin: m.
    Returns gaps (N,), hold (P,).
    """
    n, p = len(path_lanes), len(points)
    gaps, hold = np.full(n, FAR), np.zeros(p, dtype=bool)
    if p == 0 or n == 0:
        return gaps, hold
    offset = points[None, :, :] - own_position[:, None, :]
    driver, ped = np.nonzero(offset[..., 0] ** 2 + offset[..., 1] ** 2 < (reach**2)[:, None])
    if len(driver) == 0:
        return gaps, hold
    lanes = path_lanes[driver]  # (K, M) for the K close pairs
    s, r, heading = table.local(lanes, np.broadcast_to(points[ped][:, None, :], (*lanes.shape, 2)), with_heading=True)
    on_lane = (s >= 0.0) & (s <= table.length[lanes])
    length = own_length[driver][:, None]
    band = blocking_half_width[driver][:, None]
    gap = path_base[driver] + s - 0.5 * length  # (K, M) front bumper to pedestrian
    walk = motion[ped][:, None, :]
    inward = (walk[..., 0] * np.sin(heading) - walk[..., 1] * np.cos(heading)) * np.sign(r) > 0
    wide = band + np.where(inward, approach_margin, 0.0)  # (K, M)
    blocking = on_lane & (np.abs(r) < wide) & (gap > -length)
    np.minimum.at(gaps, driver, np.where(blocking, np.maximum(gap, 0.0), FAR).min(axis=1))
    speed = own_speed[driver][:, None]
    beside = (np.abs(r) >= wide) & (np.abs(r) < wide + 1.8)
    near = on_lane & beside & inward & (speed > MOVING_SPEED) & (gap > -length) & (gap < 2.0 + 1.5 * speed)
    # A pedestrian already blocking one of a driver's lanes walks on (that driver waits).
    hold[ped[near.any(axis=1) & ~blocking.any(axis=1)]] = True
    return gaps, hold
