"""3-D waypoints along a beacon's navigation signal: eq. 11 of the paper.

A beacon's navigation signal is a vector d^b in its own frame, pointing to where the
explorer should go. The explorer subdivides it linearly into k waypoints
w_1^b ... w_k^b (k = ⌈|d^b_xy| / spacing⌉, w_i = (i/k) d^b horizontally) and flies them in
turn with a P controller on the error e_wi^b = w_i^b - p_e^b:

    u_w(n) = K_θwp e_wi^b(n)                                                   (eq. 11)

The horizontal error is clamped to `max_error_m` first (a "carrot"): without it the
command would grow with the leg length, and the cruise speed with it. Once within
ε = 20 cm of a waypoint the explorer loiters 1-2 s (drawn from its own generator) to let
the system settle, then takes the next one. Within R_t = 30 cm of the waypoint, the
waypoint is filtered into the position estimate (the sample fed to the position low-pass
becomes (1 - a) p + a w): the error and the noise both shrink near the goal, the paper's
"form of gain-scheduling".

Heights: waypoints of an ordinary leg fly at the height of d^b. A leg whose tip is at the
ceiling is a perch leg: its intermediate waypoints keep the current flight height and
its final waypoint is flagged `perch`. Its height is the ceiling, so the explorer never
"arrives" at it and never loiters there: it flies towards it and climbs gradually (the
brain ramps the height at `perch_climb_ms`) until the ceiling holds it, "achieved by
gradually increasing the altitude causing it to perch". The final waypoint of an
ordinary leg lies under the next beacon and is not a place to stop: the explorer passes
through it and keeps going along d^b until it has passed the next beacon and switched
its reference to it.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from swarmbed.core.agent_params import WaypointGains


@dataclass(frozen=True)
class Waypoint:
    xyz_b: tuple[float, float, float]  # in the reference beacon's frame, z relative to the beacon
    perch: bool = False  # the tip of a perch leg: climb here until the ceiling holds the robot
    hold_z: bool = False  # keep the current flight height
    final: bool = False

    @property
    def xy(self) -> np.ndarray:
        return np.array(self.xyz_b[:2])


def subdivide(d_b: ArrayLike, spacing_m: float, perch: bool = False) -> tuple[Waypoint, ...]:
    """The linear subdivision of d^b into k = ⌈|d^b_xy| / spacing_m⌉ waypoints (at least one)."""
    if spacing_m <= 0:
        raise ValueError(f"waypoint spacing {spacing_m} m: expected > 0")
    d = np.asarray(d_b, dtype=float)
    length = float(np.hypot(d[0], d[1]))
    k = max(1, math.ceil(length / spacing_m - 1e-9))
    out: list[Waypoint] = []
    for i in range(1, k + 1):
        f = i / k
        final = i == k
        out.append(
            Waypoint(
                (float(f * d[0]), float(f * d[1]), float(d[2])),
                perch=perch and final,
                hold_z=perch and not final,
                final=final,
            )
        )
    return tuple(out)


class WaypointController:
    """Eq. 11 over one waypoint set: which waypoint, arrival, loiter, R_t filtering, the P term."""

    def __init__(self, gains: WaypointGains, tick_s: float, rng: np.random.Generator):
        self.g = gains
        self.tick_s = tick_s
        self.rng = rng
        self.waypoints: tuple[Waypoint, ...] = ()
        self.index = 0
        self.leg_b = np.zeros(3)  # d^b of the current set
        self._direction_b = np.zeros(2)
        self.loiter_until_s: float | None = None
        self.passed = False  # went through the final waypoint of an ordinary leg
        self.arrivals = 0
        self._p_hat_b: np.ndarray | None = None

    # -- the set ---------------------------------------------------------------------

    def adopt(self, d_b: ArrayLike, perch: bool, p_b: np.ndarray) -> None:
        """A new navigation signal: its waypoints, starting at the first one still ahead of p_b."""
        self.leg_b = np.asarray(d_b, dtype=float)
        n = float(np.hypot(self.leg_b[0], self.leg_b[1]))
        self._direction_b = self.leg_b[:2] / n if n > 1e-9 else np.zeros(2)
        self.waypoints = subdivide(d_b, self.g.spacing_m, perch)
        self.loiter_until_s = None
        self.passed = False
        self._p_hat_b = np.asarray(p_b, dtype=float)
        u = self.direction_b
        here = float(np.dot(u, np.asarray(p_b, dtype=float)[:2]))
        self.index = 0
        while (
            not self.waypoints[self.index].final
            and float(np.dot(u, self.waypoints[self.index].xy)) <= here + self.g.epsilon_m
        ):
            self.index += 1

    @property
    def active(self) -> bool:
        return bool(self.waypoints)

    @property
    def current(self) -> Waypoint | None:
        return self.waypoints[self.index] if self.waypoints else None

    @property
    def _wp(self) -> Waypoint:
        """The current waypoint, where the caller has checked that the set is not empty."""
        return self.waypoints[self.index]

    @property
    def direction_b(self) -> np.ndarray:
        """Unit horizontal direction of the leg in the beacon frame (zero for a vertical leg)."""
        return self._direction_b

    def target_b(self) -> np.ndarray:
        """Where the P controller pulls: the current waypoint, or beyond the tip once passed through it."""
        w = np.array(self._wp.xyz_b)
        if self.passed:
            w[:2] += self.g.spacing_m * self.direction_b
        return w

    # -- each cycle ------------------------------------------------------------------

    def blend_sample(self, sample_b: np.ndarray) -> np.ndarray:
        """The R_t recursive filtering: near the waypoint, mix it into the position sample."""
        sample_b = np.asarray(sample_b, dtype=float)
        if not self.waypoints or self._p_hat_b is None or self.passed or self._wp.perch:
            return sample_b
        w = np.array(self._wp.xyz_b)
        if float(np.hypot(*(w[:2] - self._p_hat_b[:2]))) >= self.g.rt_m:
            return sample_b
        out = sample_b.copy()
        out[:2] = (1.0 - self.g.rt_filter) * sample_b[:2] + self.g.rt_filter * w[:2]
        return out

    def step(self, p_hat_b: np.ndarray, time_s: float) -> tuple[np.ndarray, float | None, dict[str, float]]:
        """(horizontal tilt vector u_w in the beacon frame, target z in the beacon frame or None, terms)."""
        p = np.asarray(p_hat_b, dtype=float)
        self._p_hat_b = p
        if not self.waypoints:
            return np.zeros(2), None, {}
        self._advance(self._wp, p, time_s)
        wp = self._wp
        target = self.target_b()
        e = target - p
        e_xy = e[:2]
        n = float(np.hypot(*e_xy))
        if n > self.g.max_error_m:
            e_xy = e_xy * (self.g.max_error_m / n)
        u = self.g.kp * e_xy  # eq. 11, both horizontal axes
        # A perch waypoint's height is the ceiling: the brain climbs there slowly, not by this P.
        z_target = None if (wp.hold_z or wp.perch) else float(target[2])
        terms = {
            "wp_index": float(self.index),
            "wp_err_x_m": float(e[0]),
            "wp_err_y_m": float(e[1]),
            "wp_err_z_m": 0.0 if wp.hold_z else float(e[2]),
            "wp_loiter": 1.0 if self.loiter_until_s is not None else 0.0,
        }
        return u, z_target, terms

    def horizontal_error_m(self, p_hat_b: np.ndarray) -> float:
        if not self.waypoints:
            return math.inf
        return float(np.hypot(*(self._wp.xy - np.asarray(p_hat_b)[:2])))

    def _advance(self, wp: Waypoint, p: np.ndarray, time_s: float) -> None:
        if wp.perch or self.passed:
            return  # the tip of a perch leg is held until the ceiling takes the robot
        if wp.final:
            # Ordinary leg: through the tip (no stop under the next beacon) and on along d^b.
            u = self.direction_b
            if float(np.dot(u, p[:2])) >= float(np.dot(u, wp.xy)) - self.g.epsilon_m:
                self.passed = True
                self.arrivals += 1
            return
        if self.loiter_until_s is not None:
            if time_s >= self.loiter_until_s:
                self.loiter_until_s = None
                self.index += 1
            return
        e = np.array(wp.xyz_b) - p
        if wp.hold_z:
            e[2] = 0.0
        if float(np.linalg.norm(e)) < self.g.epsilon_m:
            self.arrivals += 1
            self.loiter_until_s = time_s + float(self.rng.uniform(self.g.loiter_min_s, self.g.loiter_max_s))
