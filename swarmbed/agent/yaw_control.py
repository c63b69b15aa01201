"""Yaw control: eq. 10 of the paper, a PD on the heading difference with the reference beacon.

The explorer keeps a common heading with its reference beacon, so its body axes stay
aligned with the beacon frame in which the other controllers work. The error is δ itself
(eq. 1: δ = α - β - 180°, the explorer's heading relative to the beacon's, counter-
clockwise), and a relative yaw command Δψ > 0 turns the explorer clockwise, which
lowers δ:

    Δψ(n) = K_pψ e_ψ(n) + K_dψ (e_ψ(n) - e_ψ(n-1)),   e_ψ(n) = δ(n)
"""

from __future__ import annotations

from swarmbed.agent.frames import wrap_rad
from swarmbed.core.agent_params import YawGains


class YawController:
    def __init__(self, gains: YawGains):
        self.kp = gains.kp
        self.kd = gains.kd
        self.e_prev: float | None = None

    def reset(self) -> None:
        """Forget the previous error (a new reference beacon: no derivative kick)."""
        self.e_prev = None

    def step(self, delta_rad: float) -> float:
        """Δψ (radians, clockwise positive) for this cycle's δ."""
        e = wrap_rad(delta_rad)
        de = 0.0 if self.e_prev is None else wrap_rad(e - self.e_prev)
        self.e_prev = e
        return self.kp * e + self.kd * de
