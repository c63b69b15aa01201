"""Frames of the explorer (e) and of its reference beacon (b): eqs. 1-3 of the paper.

Both frames are the robots' own body frames, right-handed: x forward (the nose), y to the
left, z up. Bearings are measured in the observer's frame and are *clockwise positive*
(the paper's Fig. 3), so an object at range r and bearing a lies at (r cos a, -r sin a):
a positive bearing is to the right, where y is negative.

    α  bearing of the beacon as the explorer sees it (the explorer's own IR sensor)
    β  bearing of the explorer as the beacon sees it (reaches the explorer over the radio)
    δ = α - β - π                                                   (eq. 1)

δ is the explorer's heading relative to the beacon's, counter-clockwise: with world
headings ψ_e and ψ_b (counter-clockwise), the beacon lies in the world at ψ_e - α from
the explorer and the explorer at ψ_b - β = ψ_e - α + π from the beacon, hence
δ = ψ_e - ψ_b. So R_b^e = Rz(δ) takes a vector from the explorer frame into the beacon
frame and R_e^b = Rz(-δ) the other way.

The IR range is the straight-line (slant) distance and the elevation is positive when
the other robot is above; the horizontal part of the range is what eqs. 2-3 rotate.
"""

from __future__ import annotations

import math
from collections.abc import Sequence

import numpy as np


def wrap_rad(angle_rad: float) -> float:
    """The angle in [-π, π)."""
    return (angle_rad + math.pi) % (2.0 * math.pi) - math.pi


def delta_rad(alpha_rad: float, beta_rad: float) -> float:
    """Eq. 1: δ = α - β - 180°, wrapped; the explorer's heading relative to the beacon's (CCW)."""
    return wrap_rad(alpha_rad - beta_rad - math.pi)


def rot_z(angle_rad: float) -> np.ndarray:
    """The 3x3 counter-clockwise rotation about z (eq. 1 with angle δ)."""
    c, s = math.cos(angle_rad), math.sin(angle_rad)
    return np.array([[c, -s, 0.0], [s, c, 0.0], [0.0, 0.0, 1.0]])


def r_b_from_e(delta: float) -> np.ndarray:
    """Eq. 1, R_b^e: explorer-frame vectors into the beacon frame."""
    return rot_z(delta)


def r_e_from_b(delta: float) -> np.ndarray:
    """The inverse of eq. 1, R_e^b = (R_b^e)^T: beacon-frame vectors into the explorer frame."""
    return rot_z(-delta)


def position_from_bearing(range_m: float, bearing_rad: float, elevation_rad: float) -> np.ndarray:
    """Where a detected robot is in the observer's frame: (r cos a, -r sin a, z) with r horizontal.

    Eq. 2 (the beacon in the explorer frame, a = α) and eq. 3 (the explorer in the beacon
    frame, a = β) are this one formula seen from either end.
    """
    r_h = range_m * math.cos(elevation_rad)
    return np.array([r_h * math.cos(bearing_rad), -r_h * math.sin(bearing_rad), range_m * math.sin(elevation_rad)])


def explorer_in_beacon(range_m: float, beta_rad: float, elevation_of_beacon_rad: float) -> np.ndarray:
    """Eq. 3, p_e^b: the explorer in its beacon's frame.

    The horizontal part comes from β (the beacon's measurement) and the range; the height
    from the explorer's own elevation of the beacon (the beacon sees the same angle with the
    opposite sign), so z_e^b = -r sin(elevation of the beacon).
    """
    r_h = range_m * math.cos(elevation_of_beacon_rad)
    return np.array([r_h * math.cos(beta_rad), -r_h * math.sin(beta_rad), -range_m * math.sin(elevation_of_beacon_rad)])


def beacon_in_explorer(range_m: float, alpha_rad: float, elevation_of_beacon_rad: float) -> np.ndarray:
    """Eq. 2, p_b^e: the beacon in the explorer's frame."""
    return position_from_bearing(range_m, alpha_rad, elevation_of_beacon_rad)


def body_tilt_from_accel(a_e: np.ndarray | Sequence[float]) -> tuple[float, float]:
    """(pitch_rad, roll_rad) that push the explorer along the horizontal vector a_e (explorer frame).

    Pitch > 0 accelerates forwards (+x), roll > 0 accelerates to the right (-y): the
    command convention of the world server.
    """
    return float(a_e[0]), float(-a_e[1])
