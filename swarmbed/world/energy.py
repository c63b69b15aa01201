"""Batteries: what flying costs, what perching saves, and when a robot must come down.

Power per robot (W), from its state and actual collective thrust T (1.0 = hover):

- FLYING, or LANDED with the motors spinning: landed_w (electronics) + flying_w · T^1.5
  (momentum theory: rotor power grows with thrust to the 3/2);
- PERCHED: perched_w (motors off, sensor and radio on; the paper's reason to perch,
  Roberts et al. IROS 2008);
- LANDED with the motors off: landed_w;
- DEAD or CRASHED: nothing is drawn any more.

An empty battery (energy left ≤ 0) forces a flying robot down (the World overrides its
commands with a level descent) and keeps a landed one on the floor; energy used keeps
counting (the reserve of a real pack), the battery fraction stays at 0.
"""

from __future__ import annotations

import numpy as np

from swarmbed.core.wire import RobotState
from swarmbed.core.world_params import Battery

_FLYING, _LANDED, _PERCHED = int(RobotState.FLYING), int(RobotState.LANDED), int(RobotState.PERCHED)


def power_w(state: np.ndarray, thrust_frac: np.ndarray, p: Battery) -> np.ndarray:
    """(N,) electrical power of every robot."""
    rotors = p.flying_w * np.maximum(thrust_frac, 0.0) ** 1.5
    out = np.zeros(len(state))
    flying = state == _FLYING
    landed = state == _LANDED
    out[flying | landed] = p.landed_w + rotors[flying | landed]
    out[state == _PERCHED] = p.perched_w
    return out


class Batteries:
    """Energy left and used, and flight time, per robot (robots by index)."""

    def __init__(self, n: int, p: Battery):
        self.p = p
        self.left_j = np.full(n, p.capacity_j)
        self.used_j = np.zeros(n)
        self.flight_time_s = np.zeros(n)

    def drain(self, state: np.ndarray, thrust_frac: np.ndarray, dt_s: float) -> np.ndarray:
        """Spend dt_s of power; return the indices that have just run empty."""
        was_empty = self.left_j <= 0.0
        e = power_w(state, thrust_frac, self.p) * dt_s
        self.used_j += e
        self.left_j -= e
        self.flight_time_s += dt_s * (state == _FLYING)
        return np.flatnonzero(~was_empty & (self.left_j <= 0.0))

    @property
    def empty(self) -> np.ndarray:
        return self.left_j <= 0.0

    @property
    def frac(self) -> np.ndarray:
        return np.clip(self.left_j / self.p.capacity_j, 0.0, 1.0)

    def set_frac(self, i: int, frac: float) -> None:
        self.left_j[i] = float(np.clip(frac, 0.0, 1.0)) * self.p.capacity_j
