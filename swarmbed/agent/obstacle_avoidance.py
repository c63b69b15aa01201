"""Obstacle avoidance: the potential field of eq. 12 and the PD of eq. 13.

A reactive safety net for obstacles the beacons did not see. The N proximity ranges d_i
(the IR self-reflection, direction i·2π/N clockwise from the nose) give a vector pointing
away from the closest obstacles, in the explorer frame:

    o^e = - Σ_i (1 - d_i / MAX_r) · (cos(i 2π/N), -sin(i 2π/N), 0)            (eq. 12)

A reading at or beyond MAX_r contributes nothing (the bracket is clipped at zero, or a
far wall would pull the robot towards it). o^e is rotated into the beacon frame,
o^b = R_b^e o^e (eq. 1), and a PD turns it into a tilt vector (eq. 13):

    u_oa(n) = K_p,oa o^b(n) + K_d,oa (o^b(n) - o^b(n-1))

With MAX_r wider than half the corridor, both side walls push and the pushes balance on
the centre line: the paper's "trajectories persisting within a narrow space along the
centre of the corridor".

Ours, beyond the paper: a push from robots. Eq. 12's field is soft on purpose (it centres
the robot in a corridor), far too soft to stop two explorers that meet head on at cruise
speed (1.5 m/s each: 3 m/s together wrecks both). A stronger field would also push back
from a door's jambs. But the IR sensor tells a robot from a wall: each robot it detects
within `robot_r_m`, horizontally, and in its own altitude band, pushes

    u_robot = - K_robot Σ_j (1 - h_j / robot_r) · R_b^e (cos β_j, -sin β_j)

(h_j its horizontal range, β_j its bearing, clockwise from the nose).

Ours too: yielding (`yield_to_robots`). Two explorers sent head on still meet: the push
only opposes the waypoint's pull. A robot ahead on the line of flight, nearer than
`yield_slow_m`, fades that pull along the line (to nothing at `yield_stop_m`), brakes
instead, and steps aside, away from the other robot (to the right when it is dead ahead):
both step apart, and pass.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Sequence

import numpy as np

from swarmbed.core.agent_params import AvoidanceGains

ROBOT_HEIGHT_M = 0.566  # a robot's body, bottom to top: the ARGoS eye-bot's, as the world's robot.height_m


@functools.cache
def _directions(n: int) -> tuple[tuple[float, float], ...]:
    """(cos, -sin) of i·2π/N: the unit vector of reading i in the explorer frame (y to the left)."""
    return tuple((math.cos(i * 2.0 * math.pi / n), -math.sin(i * 2.0 * math.pi / n)) for i in range(n))


def potential_vector(proximity_m: Sequence[float], max_r_m: float) -> np.ndarray:
    """Eq. 12: o^e (3-vector, explorer frame) from N ranges, index i at i·2π/N clockwise from the nose."""
    ox = oy = 0.0
    # plain floats: N is 8 and this runs every cycle of every robot
    for d, (c, s) in zip(proximity_m, _directions(len(proximity_m)), strict=True):
        if not math.isfinite(d):
            continue  # a failed reading is "nothing seen"
        w = 1.0 - d / max_r_m
        if w > 0.0:
            ox -= min(w, 1.0) * c
            oy -= min(w, 1.0) * s
    return np.array([ox, oy, 0.0])


class AvoidanceController:
    """Eq. 13 on both horizontal axes of the beacon frame."""

    def __init__(self, gains: AvoidanceGains):
        self.kp, self.kd, self.max_r_m = gains.kp, gains.kd, gains.max_r_m
        self.robot_kp, self.robot_r_m = gains.robot_kp, gains.robot_r_m
        self.o_prev: np.ndarray | None = None

    def reset(self) -> None:
        self.o_prev = None

    def rotate(self, rot2: np.ndarray) -> None:
        if self.o_prev is not None:
            self.o_prev = rot2 @ self.o_prev

    def step(
        self, proximity_m: Sequence[float], delta_rad: float, robots: Sequence[tuple[float, float]] = ()
    ) -> tuple[np.ndarray, np.ndarray]:
        """(tilt vector u_oa in the beacon frame, o^b) for this cycle's ranges, δ and robots nearby.

        `robots`: (horizontal range, bearing) of each robot the IR sensor sees in this
        robot's altitude band.
        """
        o_e = potential_vector(proximity_m, self.max_r_m)
        rx = ry = 0.0
        for h, bearing in robots:
            w = 1.0 - h / self.robot_r_m
            if w > 0.0:
                rx -= w * math.cos(bearing)
                ry += w * math.sin(bearing)
        c, s = math.cos(delta_rad), math.sin(delta_rad)
        o_b = np.array([c * o_e[0] - s * o_e[1], s * o_e[0] + c * o_e[1]])  # R_b^e o^e (eq. 1)
        do = np.zeros(2) if self.o_prev is None else o_b - self.o_prev
        self.o_prev = o_b
        u = self.kp * o_b + self.kd * do
        if rx or ry:
            u += self.robot_kp * np.array([c * rx - s * ry, s * rx + c * ry])
        return u, o_b


# Slower than this, the robot is not flying anywhere: nothing to yield for (the crash speed is 2.5 m/s).
YIELD_MIN_SPEED_MS = 0.3


def yield_to_robots(
    u_w_b: np.ndarray,
    v_b: np.ndarray,
    robots: Sequence[tuple[float, float]],
    delta_rad: float,
    gains: AvoidanceGains,
) -> tuple[np.ndarray, np.ndarray, float]:
    """(the waypoint's tilt u_w, a yield tilt, the fade f in [0, 1]) for the robots ahead, beacon frame.

    `robots`: (horizontal range, bearing clockwise from the nose), as for the push; v_b the
    estimated velocity. Of the robots ahead along v_b within `yield_width_m` of its line and
    `yield_slow_m`, the nearest sets f = (along − stop) / (slow − stop), clipped: u_w loses
    (1 − f) of its pull along the line, and the yield tilt brakes, −brake_kp (1 − f) |v|
    along it, and steps aside, side_kp (1 − f) across it, away from that robot. f = 1: no robot
    ahead, u_w as it was and no yield tilt.
    """
    g = gains
    speed = math.hypot(float(v_b[0]), float(v_b[1]))
    if g.yield_slow_m <= 0 or not robots or not math.isfinite(speed) or speed < YIELD_MIN_SPEED_MS:
        return u_w_b, np.zeros(2), 1.0
    ux, uy = float(v_b[0]) / speed, float(v_b[1]) / speed
    c, s = math.cos(delta_rad), math.sin(delta_rad)
    fade, side = 1.0, 0.0
    for h, bearing in robots:
        ex, ey = h * math.cos(bearing), -h * math.sin(bearing)  # explorer frame, y to the left
        rx, ry = c * ex - s * ey, s * ex + c * ey  # R_b^e (eq. 1)
        along, left = rx * ux + ry * uy, ux * ry - uy * rx
        if along <= 0.0 or along >= g.yield_slow_m or abs(left) >= g.yield_width_m:
            continue
        f = min(max((along - g.yield_stop_m) / (g.yield_slow_m - g.yield_stop_m), 0.0), 1.0)
        if f < fade:
            fade, side = f, (1.0 if left < 0.0 else -1.0)  # away from it: dead ahead (left 0) is to the right
    if fade >= 1.0:
        return u_w_b, np.zeros(2), 1.0
    pull = max(float(u_w_b[0]) * ux + float(u_w_b[1]) * uy, 0.0)
    k = 1.0 - fade
    u_w = np.array([float(u_w_b[0]) - k * pull * ux, float(u_w_b[1]) - k * pull * uy])
    brake = -g.yield_brake_kp * k * speed
    step = g.yield_side_kp * k * side  # along the left normal (−uy, ux)
    return u_w, np.array([brake * ux - step * uy, brake * uy + step * ux]), fade
