"""A wandering explorer that keeps off the walls with its proximity sensors only.

Copy this folder to start your own controller. Run it:

    swarmbed run examples/wanderer/wanderer.toml --controller-path examples/wanderer

It takes off to `CRUISE_M`, flies forwards while the way ahead is clear, brakes and turns
towards the most open of its 8 proximity directions when it is not, and pushes off walls
to its sides. No beacon, no radio, no ground truth: only its own sense frame.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np

from swarmbed.agent.controller import Command, Robot
from swarmbed.core import wire

CRUISE_M = 1.0  # flight height above the floor
TAKEOFF_S = 1.0  # on the floor this long, then up
CLEAR_M = 1.6  # the way ahead is clear beyond this
SIDE_M = 0.9  # closer than this to a wall on a side: push off it
CRUISE_PITCH_RAD = 0.03  # forwards (≈ 0.8 m/s against the air's drag)
BRAKE_PITCH_RAD = -0.05
TURN_RAD = 0.3  # relative yaw asked per cycle while turning (the stabiliser closes it)
KP_ALT, KD_ALT = 0.25, 0.3  # thrust fraction per m, per m/s


class Wanderer:
    def __init__(self, robot: Robot) -> None:
        self.id = robot.robot_id
        self.rng = np.random.default_rng(robot.seed)  # its own seed: runs are repeatable
        self.last_alt: tuple[float, float] | None = None  # (sim time s, altitude m) of the last frame
        self.turn_sign = 1.0 if self.rng.random() < 0.5 else -1.0

    def step(self, sense: wire.Sense, heard: Sequence[wire.RxPacket]) -> Command:
        if sense.flags & (wire.FLAG_CRASHED | wire.FLAG_PERCHED):
            return Command(mode="done")
        if sense.sim_time_s < TAKEOFF_S:
            return Command(mode="landed")
        # altitude: a PD on the altimeter around the hover thrust (1.0)
        alt = sense.altitude_m
        # the rate from the frames' own times: a realtime run may skip cycles
        climb = 0.0
        if self.last_alt is not None and sense.sim_time_s > self.last_alt[0]:
            climb = (alt - self.last_alt[1]) / (sense.sim_time_s - self.last_alt[0])
        self.last_alt = (sense.sim_time_s, alt)
        thrust = min(max(1.0 + KP_ALT * (CRUISE_M - alt) - KD_ALT * climb, 0.6), 1.4)
        cmd = Command(thrust_frac=thrust, flags=wire.CMD_MOTORS_ON)
        if alt < 0.5 * CRUISE_M:
            cmd.mode = "takeoff"
            return cmd
        # proximity: N readings, i·2π/N clockwise from the nose (i = 0 ahead, N/4 right)
        d = list(sense.proximity_m) or [math.inf] * 8
        n = len(d)
        ahead = min(d[0], d[1], d[-1])
        right, left = d[n // 4], d[3 * n // 4]
        if ahead > CLEAR_M:
            cmd.pitch_rad, cmd.mode = CRUISE_PITCH_RAD, "cruise"
        else:
            # brake and turn towards the most open direction (ties: its own way round)
            cmd.pitch_rad, cmd.mode = BRAKE_PITCH_RAD, "turn"
            best = max(range(n), key=lambda i: (d[i], -abs(i - n / 2)))
            self.turn_sign = 1.0 if 0 < best <= n // 2 else -1.0 if best > n // 2 else self.turn_sign
            cmd.yaw_rad = self.turn_sign * TURN_RAD
        # push off the side walls: roll > 0 accelerates right
        if right < SIDE_M:
            cmd.roll_rad -= 0.04 * (SIDE_M - right) / SIDE_M
        if left < SIDE_M:
            cmd.roll_rad += 0.04 * (SIDE_M - left) / SIDE_M
        cmd.telemetry = {"ahead_m": ahead, "left_m": left, "right_m": right, "thrust": thrust}
        return cmd
