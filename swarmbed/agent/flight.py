"""The sum of the controllers: eqs. 4-6 of the paper, and the limits of the command.

    Δθ(n) = Δθ_v(n) + Δθ_w(n) + Δθ_oa(n)      (eq. 4)
    Δφ(n) = Δφ_v(n) + Δφ_w(n) + Δφ_oa(n)      (eq. 5)
    Δψ(n) = Δψ(n)                              (eq. 6)

The velocity, waypoint and avoidance controllers each give a horizontal tilt vector in the
reference beacon's frame (where the explorer should accelerate). The paper takes the
x̂^b and ŷ^b components as pitch and roll, which is exact when the yaw controller has
aligned the two headings (δ = 0); we rotate each vector by R_e^b = Rz(-δ) into the body
frame first, so a misaligned explorer still pushes the right way. Pitch > 0 accelerates
forwards (+x body), roll > 0 to the right (-y body). The summed tilt is then limited to
`max_tilt_rad` (the magnitude, keeping the direction).
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarmbed.agent.frames import body_tilt_from_accel


@dataclass(frozen=True)
class Attitude:
    pitch_rad: float
    roll_rad: float
    yaw_rad: float
    terms: dict[str, float]


def to_body(u_b: np.ndarray, delta_rad: float) -> np.ndarray:
    """A horizontal beacon-frame vector in the explorer's body frame (R_e^b = Rz(-δ))."""
    c, s = math.cos(-delta_rad), math.sin(-delta_rad)
    x, y = float(u_b[0]), float(u_b[1])
    return np.array([c * x - s * y, s * x + c * y])


def combine(
    terms_b: dict[str, np.ndarray], yaw_rad: float, delta_rad: float, max_tilt_rad: float, max_yaw_rad: float
) -> Attitude:
    """Eqs. 4-6 over named tilt vectors (e.g. {"v": ..., "w": ..., "oa": ...}), then the limits."""
    out: dict[str, float] = {}
    c, s = math.cos(-delta_rad), math.sin(-delta_rad)
    tx = ty = 0.0
    for name, u_b in terms_b.items():
        x, y = float(u_b[0]), float(u_b[1])
        ex, ey = c * x - s * y, s * x + c * y  # R_e^b u^b
        out[f"pitch_{name}"] = ex
        out[f"roll_{name}"] = -ey
        tx += ex
        ty += ey
    norm = math.hypot(tx, ty)
    if norm > max_tilt_rad:
        tx, ty = tx * max_tilt_rad / norm, ty * max_tilt_rad / norm
    pitch, roll = body_tilt_from_accel((tx, ty))
    yaw = min(max(yaw_rad, -max_yaw_rad), max_yaw_rad)
    out["yaw"] = yaw
    return Attitude(pitch, roll, yaw, out)
