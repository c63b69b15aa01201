"""Eqs. 1-3: bearings clockwise positive, δ = α - β - 180°, and the rotation between frames."""

import math

import numpy as np
import pytest

from swarmbed.agent.frames import (
    beacon_in_explorer,
    body_tilt_from_accel,
    delta_rad,
    explorer_in_beacon,
    r_b_from_e,
    r_e_from_b,
    wrap_rad,
)


def true_bearing(obs_xy, obs_yaw, target_xy):
    """Bearing as the sensor reports it: clockwise from the observer's nose (world yaw is CCW)."""
    d = np.asarray(target_xy) - np.asarray(obs_xy)
    return wrap_rad(obs_yaw - math.atan2(d[1], d[0]))


def test_bearing_to_the_right_is_positive_and_lies_at_negative_y():
    # A beacon 2 m straight to the explorer's right: bearing +90°, so y = -r sin α = -2.
    p = beacon_in_explorer(2.0, math.pi / 2, 0.0)
    assert p == pytest.approx([0.0, -2.0, 0.0], abs=1e-12)
    # ...and one ahead-left at 45°: bearing -45°, x = y = +√2.
    p = beacon_in_explorer(2.0, -math.pi / 4, 0.0)
    assert p == pytest.approx([math.sqrt(2), math.sqrt(2), 0.0])


def test_elevation_splits_the_slant_range():
    p = beacon_in_explorer(2.0, 0.0, math.radians(30))
    assert p == pytest.approx([2 * math.cos(math.radians(30)), 0.0, 1.0])
    # the explorer in the frame of a beacon above it is below it: z_e^b = -r sin(elevation of the beacon)
    q = explorer_in_beacon(2.0, 0.0, math.radians(30))
    assert q[2] == pytest.approx(-1.0)


def test_delta_is_the_heading_of_the_explorer_relative_to_the_beacon():
    # By hand: beacon at the origin heading 0, explorer at (3, 0) heading 0 (both face +x).
    # The beacon is straight behind the explorer (α = 180°), the explorer straight ahead of
    # the beacon (β = 0): δ = 180 - 0 - 180 = 0.
    assert delta_rad(math.pi, 0.0) == pytest.approx(0.0)
    # The explorer turned 30° counter-clockwise (left): α = 180 + 30 → δ = +30°.
    alpha = true_bearing((3, 0), math.radians(30), (0, 0))
    beta = true_bearing((0, 0), 0.0, (3, 0))
    assert delta_rad(alpha, beta) == pytest.approx(math.radians(30))


@pytest.mark.parametrize("seed", range(20))
def test_eq1_rotates_explorer_vectors_into_the_beacon_frame(seed):
    rng = np.random.default_rng(seed)
    b_xy, b_yaw = rng.uniform(-5, 5, 2), rng.uniform(-math.pi, math.pi)
    e_xy, e_yaw = rng.uniform(-5, 5, 2), rng.uniform(-math.pi, math.pi)
    alpha = true_bearing(e_xy, e_yaw, b_xy)
    beta = true_bearing(b_xy, b_yaw, e_xy)
    r = float(np.hypot(*(e_xy - b_xy)))
    d = delta_rad(alpha, beta)
    assert wrap_rad(d - (e_yaw - b_yaw)) == pytest.approx(0.0, abs=1e-9)
    # eq. 3 equals the beacon-frame coordinates of the explorer computed from the world
    c, s = math.cos(-b_yaw), math.sin(-b_yaw)
    rel = e_xy - b_xy
    expect = np.array([c * rel[0] - s * rel[1], s * rel[0] + c * rel[1]])
    assert explorer_in_beacon(r, beta, 0.0)[:2] == pytest.approx(expect, abs=1e-9)
    # and p_e^b = -R_b^e p_b^e: the same vector seen from either end
    p_b_e = beacon_in_explorer(r, alpha, 0.0)
    assert (-(r_b_from_e(d) @ p_b_e))[:2] == pytest.approx(expect, abs=1e-9)
    # the explorer's nose in the beacon frame points along the explorer's world heading
    nose_b = r_b_from_e(d) @ np.array([1.0, 0.0, 0.0])
    assert math.atan2(nose_b[1], nose_b[0]) == pytest.approx(wrap_rad(e_yaw - b_yaw), abs=1e-9)
    assert r_e_from_b(d) @ r_b_from_e(d) == pytest.approx(np.eye(3))


def test_tilt_convention():
    # accelerate forwards: pitch > 0; to the right (-y): roll > 0
    assert body_tilt_from_accel(np.array([0.1, 0.0])) == (0.1, -0.0)
    assert body_tilt_from_accel(np.array([0.0, -0.1])) == (0.0, 0.1)
