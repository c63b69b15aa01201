"""Eq. 10 (yaw PD), eqs. 12-13 (potential field, PD), the altitude PID and eqs. 4-6 (the sum)."""

import math

import numpy as np
import pytest

from swarmbed.agent.altitude_control import AltitudeController
from swarmbed.agent.flight import combine, to_body
from swarmbed.agent.obstacle_avoidance import AvoidanceController, potential_vector, yield_to_robots
from swarmbed.agent.yaw_control import YawController
from swarmbed.core import scenario
from swarmbed.core.agent_params import AltitudeGains, AvoidanceGains, YawGains

TS = 0.02


# -- eq. 10 ---------------------------------------------------------------------------


def test_yaw_pd_by_hand_and_sign():
    c = YawController(YawGains(kp=0.5, kd=2.0))
    # δ > 0: the explorer is turned counter-clockwise of the beacon; Δψ > 0 turns it clockwise back
    assert c.step(0.2) == pytest.approx(0.5 * 0.2)  # no derivative on the first cycle
    assert c.step(0.1) == pytest.approx(0.5 * 0.1 + 2.0 * (0.1 - 0.2))
    assert c.step(-0.1) == pytest.approx(0.5 * -0.1 + 2.0 * (-0.2))


def test_yaw_error_wraps_across_pi():
    c = YawController(YawGains(kp=1.0, kd=1.0))
    c.step(math.pi - 0.05)
    # -π + 0.05 is 0.1 rad further on, not 2π - 0.1 back
    assert c.step(-math.pi + 0.05) == pytest.approx((-math.pi + 0.05) + 0.1)


# -- eq. 12 ---------------------------------------------------------------------------


def test_potential_of_a_wall_on_the_left():
    # A wall 1 m to the left (reading 6 at 270° clockwise = +y): o^e = -(1 - 1/3)(cos 270°, -sin 270°)
    #   = -(2/3)(0, 1) = (0, -2/3): away from the wall, to the right.
    d = [3.0] * 8
    d[6] = 1.0
    o = potential_vector(d, 3.0)
    assert o == pytest.approx([0.0, -2.0 / 3.0, 0.0], abs=1e-12)


def test_potential_of_a_wall_ahead_with_its_diagonals():
    # Wall 1 m ahead, seen at 0° (1 m) and ±45° (√2 m): pushes straight back, by hand
    d = [3.0] * 8
    d[0], d[1], d[7] = 1.0, math.sqrt(2), math.sqrt(2)
    w_diag = 1 - math.sqrt(2) / 3
    expect_x = -((1 - 1 / 3) + 2 * w_diag * math.cos(math.pi / 4))
    o = potential_vector(d, 3.0)
    assert o == pytest.approx([expect_x, 0.0, 0.0], abs=1e-12)


def test_centred_in_a_corridor_the_walls_cancel_and_off_centre_they_push_back():
    def corridor(offset_left_m, half_width=1.7):
        left, right = half_width - offset_left_m, half_width + offset_left_m
        d = [3.0] * 8
        d[6], d[2] = left, right
        d[5] = d[7] = min(3.0, left * math.sqrt(2))
        d[1] = d[3] = min(3.0, right * math.sqrt(2))
        return d

    assert potential_vector(corridor(0.0), 3.0)[:2] == pytest.approx([0, 0], abs=1e-12)
    assert potential_vector(corridor(0.3), 3.0)[1] < 0  # left of centre: pushed right
    assert potential_vector(corridor(-0.3), 3.0)[1] > 0


def test_far_readings_do_not_attract():
    assert potential_vector([5.0] * 8, 3.0) == pytest.approx([0, 0, 0])
    assert potential_vector([float("inf")] * 8, 3.0) == pytest.approx([0, 0, 0])


def test_eq13_pd_in_the_beacon_frame():
    c = AvoidanceController(AvoidanceGains(kp=0.1, kd=0.5, max_r_m=3.0))
    d = [3.0] * 8
    d[6] = 1.0  # wall on the left: o^e = (0, -2/3)
    # explorer turned 90° counter-clockwise of the beacon (δ = π/2): its left is the beacon's -x
    u, o_b = c.step(d, math.pi / 2)
    assert o_b == pytest.approx([2 / 3, 0.0], abs=1e-12)  # R_b^e (0, -2/3) = (2/3, 0)
    assert u == pytest.approx(0.1 * o_b)
    d[6] = 1.5  # o^e = (0, -0.5) → o^b = (0.5, 0)
    u, o_b = c.step(d, math.pi / 2)
    assert u == pytest.approx([0.1 * 0.5 + 0.5 * (0.5 - 2 / 3), 0.0], abs=1e-12)


def test_a_robot_in_flight_nearby_pushes_and_eq12_is_unchanged_without_one():
    g = AvoidanceGains(kp=0.03, kd=0.0, max_r_m=3.0, robot_kp=0.4, robot_r_m=1.5)
    c = AvoidanceController(g)
    d = [3.0] * 8
    d[0] = 0.5  # the robot's body ahead, 0.75 m between centres
    alone, o_b = c.step(d, math.pi / 2)
    assert alone == pytest.approx(0.03 * o_b)  # no robot given: eq. 13 alone
    u, o_b2 = c.step(d, math.pi / 2, [(0.75, 0.0)])
    assert o_b2 == pytest.approx(o_b)  # o^b stays eq. 12's
    # ahead of an explorer turned 90° counter-clockwise is the beacon frame's +y: pushed to -y
    assert u - alone == pytest.approx([0.0, -0.4 * 0.5], abs=1e-12)
    assert c.step(d, math.pi / 2, [(1.6, 0.0)])[0] == pytest.approx(alone)  # beyond robot_r: nothing


def _yield(u_w, v, robots, delta=0.0, **kw):
    return yield_to_robots(np.array(u_w, dtype=float), np.array(v, dtype=float), robots, delta, AvoidanceGains(**kw))


def test_a_robot_dead_ahead_fades_the_pull_brakes_and_steps_to_the_right():
    # flying +x at 1.5 m/s, pulled +x by 0.1 rad; a robot 1.4 m dead ahead: f = (1.4 - 0.8) / 1.2 = 0.5
    u_w, u_y, f = _yield([0.1, 0.0], [1.5, 0.0], [(1.4, 0.0)])
    assert f == pytest.approx(0.5)
    assert u_w == pytest.approx([0.05, 0.0])  # half the pull along the line is gone
    # brake -0.15 * 0.5 * 1.5 along +x; a step of 0.1 * 0.5 to the right (-y)
    assert u_y == pytest.approx([-0.1125, -0.05])
    # at yield_stop_m or nearer: no pull along the line, the full brake and step
    u_w, u_y, f = _yield([0.1, 0.03], [1.5, 0.0], [(0.6, 0.0)])
    assert f == 0.0 and u_w == pytest.approx([0.0, 0.03])  # the pull across the line stays
    assert u_y == pytest.approx([-0.225, -0.1])


def test_the_step_aside_is_away_from_the_robot_and_in_the_beacon_frame():
    # explorer turned 90° counter-clockwise of the beacon (δ = π/2), flying +y in the beacon frame:
    # its nose points along the flight; a robot 0.3 rad clockwise of the nose is to its right
    ahead_right = [(1.2, 0.3)]
    _, u_y, f = _yield([0.0, 0.1], [0.0, 1.5], ahead_right, delta=math.pi / 2)
    assert 0.0 < f < 1.0
    assert u_y[1] < 0.0 and u_y[0] < 0.0  # brakes (-y) and steps left of +y: -x
    _, u_y, _ = _yield([0.0, 0.1], [0.0, 1.5], [(1.2, -0.3)], delta=math.pi / 2)
    assert u_y[0] > 0.0  # the robot to its left: it steps right, +x


def test_two_robots_head_on_step_apart():
    # A at the origin flying +x, B 1.5 m ahead, 0.1 m to A's left, flying -x: each sees the other
    # on its left (point symmetry), so each steps to its right: A to -y, B to +y, apart
    h, b = math.hypot(1.5, 0.1), math.atan2(0.1, 1.5)
    _, ua, _ = _yield([0.1, 0.0], [1.5, 0.0], [(h, -b)])  # bearing clockwise: left is negative
    _, ub, _ = _yield([-0.1, 0.0], [-1.5, 0.0], [(h, -b)], delta=math.pi)
    assert ua[1] < 0.0 < ub[1]


def test_no_yield_for_a_robot_behind_beside_beyond_or_when_hovering():
    u = [0.1, 0.0]
    for robots in ([(1.0, math.pi)], [(1.0, math.pi / 2)], [(2.1, 0.0)], []):
        u_w, u_y, f = _yield(u, [1.5, 0.0], robots)
        assert f == 1.0 and list(u_w) == u and not u_y.any(), robots
    u_w, u_y, f = _yield(u, [0.2, 0.0], [(0.9, 0.0)])  # hovering: not flying at it
    assert f == 1.0 and not u_y.any()
    u_w, u_y, f = _yield(u, [1.5, 0.0], [(0.9, 0.0)], yield_slow_m=0.0)  # off
    assert f == 1.0 and not u_y.any()
    u_w, u_y, f = _yield(u, [math.nan, 0.0], [(0.9, 0.0)])  # no velocity estimate: nothing to go by
    assert f == 1.0 and not u_y.any()


def test_a_yield_that_fades_nowhere_is_refused_with_the_fix():
    with pytest.raises(ValueError, match="expected 0 <= yield_stop_m < yield_slow_m"):
        AvoidanceGains(yield_slow_m=1.0, yield_stop_m=1.0)
    AvoidanceGains(yield_slow_m=0.0, yield_stop_m=5.0)  # off: the fade is never used


# -- altitude PID ---------------------------------------------------------------------


def test_altitude_pid_terms_by_hand():
    g = AltitudeGains(kp=0.3, ki=0.5, kd=0.4, altitude_lowpass=1.0, climb_lowpass=1.0)
    c = AltitudeController(g, TS)
    c.observe(0.0)
    thrust, t = c.step(1.0)  # e = 1: P = 0.3; integral after the step 0.02 → I = 0.01; no climb yet
    assert t["alt_p"] == pytest.approx(0.3)
    assert t["alt_i"] == pytest.approx(0.5 * 0.02)
    assert thrust == pytest.approx(1.0 + 0.3 + 0.01)
    c.observe(0.01)  # climbing at 0.5 m/s → D = -0.4·0.5
    thrust, t = c.step(1.0)
    assert t["alt_d"] == pytest.approx(-0.2)
    assert t["alt_p"] == pytest.approx(0.3 * 0.99)


def test_altitude_pid_saturates_and_does_not_wind_up():
    g = AltitudeGains(kp=10.0, ki=1.0, kd=0.0, altitude_lowpass=1.0, max_thrust_frac=1.5)
    c = AltitudeController(g, TS)
    c.observe(0.0)
    for _ in range(100):
        thrust, t = c.step(5.0)
    assert thrust == 1.5
    assert c.integral == 0.0  # never integrated while saturated


def test_altitude_hover_equilibrium():
    c = AltitudeController(AltitudeGains(), TS)
    c.observe(1.0)
    thrust, _ = c.step(1.0)
    assert thrust == pytest.approx(1.0)


def thrust_sd(gains: AltitudeGains, altimeter_sd_m: float, seed: int = 3, ticks: int = 3000) -> float:
    """S.d. of the thrust command holding 0.6 m on a noisy altimeter (the robot held still)."""
    rng = np.random.default_rng(seed)
    c = AltitudeController(gains, TS)
    out = []
    for _ in range(ticks):
        c.observe(0.6 + altimeter_sd_m * rng.standard_normal())
        out.append(c.step(0.6)[0])
    return float(np.std(out[250:]))


def test_altitude_gains_keep_the_thrust_calm_on_the_papers_altimeter():
    a = scenario.load("paper_corridor").world.altimeter
    sd_m = a.sd_m + a.sd_per_m * 0.6  # at the flight height
    assert thrust_sd(AltitudeGains(), sd_m) < 0.04
    # The stiff gains of a clean altimeter turn the same noise into a shaking thrust.
    stiff = AltitudeGains(kp=0.6, ki=0.15, kd=0.5, altitude_lowpass=0.5)
    assert thrust_sd(stiff, sd_m) > 0.10


def test_altitude_pid_takes_out_a_steady_push_and_climbs_at_the_ramp():
    """A point mass under the PID: z'' = g (T - 1) + push - 0.8 z' (the world's vertical model)."""
    g = AltitudeGains()
    c = AltitudeController(g, TS)
    z, vz, push = 0.6, 0.0, -0.45  # one s.d. of the paper corridor's vertical disturbance, held
    lowest = z
    for _ in range(1500):  # 30 s
        c.observe(z)
        thrust, _ = c.step(0.6)
        vz += (9.81 * (thrust - 1.0) + push - 0.8 * vz) * TS
        z += vz * TS
        lowest = min(lowest, z)
    assert 0.3 < lowest < 0.5  # a slow loop: a held push moves it by decimetres (the paper's s.d. 0.16 m)...
    assert z == pytest.approx(0.6, abs=0.02)  # ...until the integral has taken it out
    # The perch ramp: the set-point climbs at perch_climb_ms, the robot follows at that rate.
    h_ref, v = z, []
    for _ in range(300):
        h_ref += g.perch_climb_ms * TS
        c.observe(z)
        thrust, _ = c.step(h_ref)
        vz += (9.81 * (thrust - 1.0) + push - 0.8 * vz) * TS
        z += vz * TS
        v.append(vz)
    assert np.mean(v[-100:]) == pytest.approx(g.perch_climb_ms, rel=0.1)
    assert h_ref - z < 0.4  # lagging the set-point by less than 0.4 m


# -- eqs. 4-6 -------------------------------------------------------------------------


def test_sum_aligned_frames_is_the_papers_per_axis_sum():
    terms = {"v": np.array([-0.05, 0.02]), "w": np.array([0.1, 0.0]), "oa": np.array([0.0, -0.01])}
    a = combine(terms, 0.03, 0.0, 0.25, 0.5)
    # pitch = Σ x components, roll = -Σ y components (roll > 0 goes to -y)
    assert a.pitch_rad == pytest.approx(-0.05 + 0.1 + 0.0)
    assert a.roll_rad == pytest.approx(-(0.02 + 0.0 - 0.01))
    assert a.yaw_rad == 0.03
    assert a.terms["pitch_w"] == pytest.approx(0.1)
    assert a.terms["roll_v"] == pytest.approx(-0.02)


def test_sum_rotates_into_the_body_frame_and_clamps_the_magnitude():
    # explorer turned 90° CCW of the beacon: the beacon's +x is the explorer's right (-y)
    assert to_body(np.array([1.0, 0.0]), math.pi / 2) == pytest.approx([0.0, -1.0], abs=1e-12)
    a = combine({"w": np.array([1.0, 0.0])}, 0.0, math.pi / 2, 0.25, 0.5)
    assert a.pitch_rad == pytest.approx(0.0, abs=1e-12)
    assert a.roll_rad == pytest.approx(0.25)  # to the right, limited to 0.25 rad
    a = combine({"w": np.array([0.3, 0.4])}, 2.0, 0.0, 0.25, 0.5)
    assert math.hypot(a.pitch_rad, a.roll_rad) == pytest.approx(0.25)
    assert a.pitch_rad / -a.roll_rad == pytest.approx(0.75)  # direction kept
    assert a.yaw_rad == 0.5
