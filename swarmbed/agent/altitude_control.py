"""Altitude control: a PID on the altitude sensor (paper, Sect. III-A: "Altitude control is
achieved with a PID controller using the altitude sensing of the relative positioning
sensor").

The output is the collective thrust as a fraction of the hover thrust of the nominal
mass, so 1.0 holds altitude and the PID adds to it:

    T(n) = 1 + K_p e(n) + K_i Σ e T_s - K_d ḣ(n),    e = h_ref - ĥ

The derivative acts on the (low-pass filtered) measured climb rate, not on the error, so
a step of the setpoint (a new waypoint height) does not kick the motors. The integral
only runs while the output is not saturated (anti-windup) and is bounded; it absorbs what
the nominal hover thrust gets wrong (a heavier robot, a weak battery).
"""

from __future__ import annotations

from swarmbed.core.agent_params import AltitudeGains


class AltitudeController:
    def __init__(self, gains: AltitudeGains, tick_s: float):
        self.g = gains
        self.tick_s = tick_s
        self.h_hat: float | None = None
        self.climb_ms = 0.0
        self.integral = 0.0

    def reset(self) -> None:
        self.h_hat = None
        self.climb_ms = 0.0
        self.integral = 0.0

    def observe(self, altitude_m: float) -> float:
        """Filter one altitude sample; the filtered altitude ĥ."""
        if self.h_hat is None:
            self.h_hat = float(altitude_m)
            return self.h_hat
        prev = self.h_hat
        self.h_hat = prev + self.g.altitude_lowpass * (float(altitude_m) - prev)
        rate = (self.h_hat - prev) / self.tick_s
        self.climb_ms += self.g.climb_lowpass * (rate - self.climb_ms)
        return self.h_hat

    def step(self, h_ref_m: float) -> tuple[float, dict[str, float]]:
        """(thrust fraction, terms) towards h_ref; call `observe` first in the same cycle."""
        if self.h_hat is None:
            raise RuntimeError("AltitudeController.step before observe: feed the altitude sensor first")
        g = self.g
        e = h_ref_m - self.h_hat
        p = g.kp * e
        d = -g.kd * self.climb_ms
        raw = 1.0 + p + g.ki * self.integral + d
        if g.min_thrust_frac < raw < g.max_thrust_frac:
            self.integral += e * self.tick_s
            lim = g.integral_limit_ms
            self.integral = min(max(self.integral, -lim), lim)
        i = g.ki * self.integral
        thrust = min(max(1.0 + p + i + d, g.min_thrust_frac), g.max_thrust_frac)
        return thrust, {"alt_p": p, "alt_i": i, "alt_d": d, "alt_err_m": e}
