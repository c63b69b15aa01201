"""Velocity control relative to the static reference beacon: eqs. 7-9 of the paper.

The explorer's position in its beacon's frame, p_e^b (eq. 3), is low-pass filtered (a
first-order recursive filter: the IR sensor is noisy), and its change between control
cycles is the velocity estimate (eq. 7):

    v̄^b(n) = (p̂_e^b(n) - p̂_e^b(n-1)) / T_s

The velocity error is e_v^b = v_ref^b - v̄^b (eq. 8) with v_ref = 0 here: the controller
damps the platform and brings it to rest unless the waypoint controller pulls it. The
discrete PID in velocity ("incremental") form (eq. 9), per horizontal axis of the beacon
frame:

    u(n) = u(n-1) + K_p [ (1 + T_s/T_i + T_d/T_s) e(n) - (1 + 2 T_d/T_s) e(n-1) + (T_d/T_s) e(n-2) ]

u is a tilt vector in the beacon frame (radians, pointing where the explorer should
accelerate); `flight` rotates the sum of all such vectors into the explorer's body frame.
Two additions of ours, both switchable: a second low-pass on v̄ (`velocity_lowpass`,
1 = off), because at 5 m the IR bearing noise is tens of centimetres per sample, which
eq. 7 turns into metres per second; and a constant-velocity prediction inside the
position filter (`position_predict`): the filter pulls towards the new sample from
p̂(n-1) + v̂(n-1) T_s instead of from p̂(n-1), so a heavily filtered position does not lag
a robot flying at constant speed (a plain first-order filter of weight γ lags by
(1 - γ)/γ samples, 0.4 s at γ = 0.05, enough to overshoot every waypoint). Together they
make the pair (p̂, v̂) the classic α-β tracker with α = γ_p and β = γ_p γ_v.

The weights are per control cycle. A fix that comes n cycles after the last (the shared
IR channel showed an explorer its reference one cycle in three in floor 9's crowded
lobby) weighs 1 - (1 - γ)^n, about as n fixes of it would (ours). Weighed as one, the
estimate lagged three times as far in seconds: in the crowd it trailed the robot by up to
1.2 m, the damping pushed against a velocity the robot no longer had,
and explorers flew loops at up to 2.2 m/s into each other (generated floor 9: a quarter
of the waypoint legs' time above 1.5 m/s; with the compounded weights none).
"""

from __future__ import annotations

import numpy as np

from swarmbed.core.agent_params import VelocityGains


class PositionFilter:
    """First-order recursive low-pass of a position, with the eq. 7 difference velocity."""

    def __init__(self, weight: float, tick_s: float, velocity_weight: float = 1.0, predict: bool = False):
        if not 0.0 < weight <= 1.0 or not 0.0 < velocity_weight <= 1.0:
            raise ValueError(f"low-pass weights must be in (0, 1], got {weight}, {velocity_weight}")
        self.weight = weight
        self.velocity_weight = velocity_weight
        self.predict = predict
        self.tick_s = tick_s
        self.p_hat: np.ndarray | None = None
        self.v_hat = np.zeros(3)

    @property
    def ready(self) -> bool:
        return self.p_hat is not None

    def reset(self, p: np.ndarray, v: np.ndarray | None = None) -> None:
        """Start again at p (a new reference frame), keeping a known velocity if given."""
        self.p_hat = np.array(p, dtype=float)
        self.v_hat = np.zeros(3) if v is None else np.array(v, dtype=float)

    def update(self, sample: np.ndarray, dt_s: float | None = None) -> tuple[np.ndarray, np.ndarray]:
        """Feed one sample taken dt_s (default T_s) after the last; (p̂(n), v̄(n)), v̄ from eq. 7."""
        sample = np.asarray(sample, dtype=float)
        if self.p_hat is None:
            self.reset(sample)  # the first sample is the estimate
            return sample.copy(), self.v_hat.copy()
        dt = self.tick_s if dt_s is None else dt_s
        a, b = self.weight, self.velocity_weight
        if dt != self.tick_s:  # the weights are per T_s: over n of them a sample weighs 1 - (1 - w)^n
            n = dt / self.tick_s
            a, b = 1.0 - (1.0 - a) ** n, 1.0 - (1.0 - b) ** n
        prev = self.p_hat
        centre = prev + self.v_hat * dt if self.predict else prev
        self.p_hat = centre + a * (sample - centre)
        v_raw = (self.p_hat - prev) / dt  # eq. 7
        self.v_hat = self.v_hat + b * (v_raw - self.v_hat)
        return self.p_hat.copy(), self.v_hat.copy()


class IncrementalPid:
    """Eq. 9: the discrete PID in velocity form, on vectors (one component per axis)."""

    def __init__(self, kp: float, ti_s: float, td_s: float, tick_s: float, limit: float = np.inf, dims: int = 2):
        if ti_s <= 0:
            raise ValueError(f"T_i = {ti_s} s: expected > 0 (use a huge value for no integral action)")
        self.kp, self.ti_s, self.td_s, self.tick_s, self.limit = kp, ti_s, td_s, tick_s, limit
        self.b0 = 1.0 + tick_s / ti_s + td_s / tick_s
        self.b1 = -(1.0 + 2.0 * td_s / tick_s)
        self.b2 = td_s / tick_s
        self.u = np.zeros(dims)
        self.e1 = np.zeros(dims)  # e(n-1)
        self.e2 = np.zeros(dims)  # e(n-2)

    def reset(self) -> None:
        self.u[:] = 0.0
        self.e1[:] = 0.0
        self.e2[:] = 0.0

    def rotate(self, rot2: np.ndarray) -> None:
        """Re-express the state in another frame (a 2x2 rotation): the reference beacon changed."""
        self.u = rot2 @ self.u
        self.e1 = rot2 @ self.e1
        self.e2 = rot2 @ self.e2

    def step(self, e: np.ndarray) -> np.ndarray:
        e = np.asarray(e, dtype=float)
        du = self.kp * (self.b0 * e + self.b1 * self.e1 + self.b2 * self.e2)
        u = self.u + du
        # Clamping the accumulated output is the velocity form's natural anti-windup.
        norm = float(np.hypot(*u)) if len(u) == 2 else float(np.linalg.norm(u))
        if norm > self.limit:
            u = u * (self.limit / norm)
        self.u = u
        self.e2, self.e1 = self.e1, e
        return u.copy()


class VelocityController:
    """Eqs. 8-9 with v_ref = 0: a horizontal tilt vector in the beacon frame that damps v̄^b.

    The recursion's output is not clamped here: without integral action (T_i huge, the
    default) the velocity form is exactly P (+ D), and clamping its accumulated state would
    leave a permanent offset each time it saturates (with noisy velocities, a random walk
    of the trim). The sum of all controllers is clamped in `flight`; with a finite T_i,
    pass `limit_rad` to bound the integral's wind-up.
    """

    def __init__(self, gains: VelocityGains, tick_s: float, limit_rad: float = np.inf):
        self.pid = IncrementalPid(gains.kp, gains.ti_s, gains.td_s, tick_s, limit=limit_rad)

    def reset(self) -> None:
        self.pid.reset()

    def rotate(self, rot2: np.ndarray) -> None:
        self.pid.rotate(rot2)

    def step(self, v_hat_b: np.ndarray, v_ref_b: np.ndarray | None = None) -> np.ndarray:
        v = np.asarray(v_hat_b, dtype=float)[:2]
        ref = np.zeros(2) if v_ref_b is None else np.asarray(v_ref_b, dtype=float)[:2]
        return self.pid.step(ref - v)  # eq. 8, then eq. 9
