"""Eqs. 7-9: the low-pass position, the difference velocity and the discrete PID recursion."""

import numpy as np
import pytest

from swarmbed.agent.velocity_control import IncrementalPid, PositionFilter, VelocityController
from swarmbed.core.agent_params import VelocityGains

TS = 0.02


def test_position_filter_and_eq7_by_hand():
    f = PositionFilter(0.5, TS)
    p, v = f.update([0.0, 0.0, 0.0])
    assert v == pytest.approx([0, 0, 0])
    p, v = f.update([1.0, 0.0, 0.0])  # p̂ = 0 + 0.5 (1 - 0) = 0.5; v = 0.5 / 0.02 = 25
    assert p == pytest.approx([0.5, 0, 0])
    assert v == pytest.approx([25.0, 0, 0])
    # Over a missed frame the weight is that of two: 1 - (1 - 0.5)² = 0.75, so
    # p̂ = 0.5 + 0.75 (1 - 0.5) = 0.875 and v = 0.375 / 0.04.
    p, v = f.update([1.0, 0.0, 0.0], dt_s=0.04)
    assert p == pytest.approx([0.875, 0, 0])
    assert v == pytest.approx([9.375, 0, 0])


def test_fixes_one_tick_in_three_are_filtered_with_the_same_time_constant():
    """In a crowd the shared IR channel gives a fix every few ticks: the filter's time
    constant is in seconds, not in samples, or its estimate lags three times as far."""
    every, sparse = PositionFilter(0.1, TS, 0.15), PositionFilter(0.1, TS, 0.15)
    for f in (every, sparse):
        f.update([0.0, 0.0, 0.0])
    for _ in range(30):
        p_every, _ = every.update([1.0, 0.0, 0.0])
    for _ in range(10):
        p_sparse, _ = sparse.update([1.0, 0.0, 0.0], dt_s=3 * TS)
    assert p_sparse[0] == pytest.approx(p_every[0], rel=1e-9)  # 1 - 0.9^30 either way
    assert p_every[0] > 0.9


def test_the_tracker_with_a_fix_every_third_tick_follows_a_robot_as_one_with_every_fix():
    """The agent's α-β tracker (prediction on): a robot at rest sets off at 1 m/s. After
    0.6 s the tracker fed one fix in three is where the one fed every fix is (0.61 m,
    1.22 m/s); weighed as one fix each, its fixes left it at 0.33 m and 0.54 m/s."""
    gains = VelocityGains()
    est = {}
    for every in (1, 3):
        f = PositionFilter(gains.position_lowpass, TS, gains.velocity_lowpass, predict=True)
        f.update([0.0, 0.0, 0.0])
        for k in range(every, 31, every):
            p, v = f.update([k * TS * 1.0, 0.0, 0.0], dt_s=every * TS)
        est[every] = (p[0], v[0])
    assert est[3][0] == pytest.approx(est[1][0], abs=0.05)
    assert est[3][1] == pytest.approx(est[1][1], abs=0.1)


def test_second_velocity_filter():
    f = PositionFilter(1.0, TS, velocity_weight=0.5)
    f.update([0.0, 0.0, 0.0])
    _, v = f.update([0.02, 0.0, 0.0])  # raw 1 m/s, filtered 0.5
    assert v[0] == pytest.approx(0.5)
    _, v = f.update([0.04, 0.0, 0.0])  # raw 1, filtered 0.75
    assert v[0] == pytest.approx(0.75)


def test_eq9_recursion_by_hand():
    kp, ti, td = 0.5, 0.1, 0.04
    pid = IncrementalPid(kp, ti, td, TS, dims=1)
    b0 = 1 + TS / ti + td / TS  # 1 + 0.2 + 2 = 3.2
    b1 = -(1 + 2 * td / TS)  # -5
    b2 = td / TS  # 2
    assert (pid.b0, pid.b1, pid.b2) == pytest.approx((3.2, -5.0, 2.0))
    es = [1.0, 0.5, -0.25, 0.0]
    u_prev, e1, e2 = 0.0, 0.0, 0.0
    for e in es:
        u = pid.step(np.array([e]))[0]
        expect = u_prev + kp * (b0 * e + b1 * e1 + b2 * e2)
        assert u == pytest.approx(expect)
        u_prev, e2, e1 = expect, e1, e
    # values: u1 = 0.5·3.2 = 1.6; u2 = 1.6 + 0.5(1.6 - 5) = -0.1; u3 = -0.1 + 0.5(-0.8 - 2.5 + 2) = -0.75
    pid2 = IncrementalPid(kp, ti, td, TS, dims=1)
    assert [round(float(pid2.step(np.array([e]))[0]), 9) for e in es[:3]] == pytest.approx([1.6, -0.1, -0.75])


def test_without_integral_and_derivative_it_is_proportional():
    pid = IncrementalPid(0.3, 1e12, 0.0, TS)
    for e in ([1.0, 0.0], [0.2, -0.4], [0.0, 0.0]):
        assert pid.step(np.array(e)) == pytest.approx(0.3 * np.array(e), abs=1e-9)


def test_integral_accumulates_a_constant_error():
    pid = IncrementalPid(1.0, 1.0, 0.0, TS, dims=1)
    for _ in range(50):
        u = pid.step(np.array([1.0]))[0]
    # Kp (e + (1/Ti) Σ e Ts) = 1 + 50·0.02 = 2
    assert u == pytest.approx(2.0)


def test_velocity_controller_damps_against_motion():
    c = VelocityController(VelocityGains(kp=0.2), TS, limit_rad=0.25)
    u = c.step(np.array([0.5, -1.0, 0.0]))  # moving forwards and to the right
    assert u == pytest.approx([-0.1, 0.2])  # tilt backwards and to the left
    u = c.step(np.array([5.0, 0.0, 0.0]))
    assert np.hypot(*u) == pytest.approx(0.25)  # with a limit the accumulated output is bounded


def test_without_a_limit_saturation_leaves_no_offset():
    # Pure P in velocity form: after any excursion, the output is again Kp·e exactly.
    c = VelocityController(VelocityGains(kp=0.2), TS)
    for v in (5.0, -3.0, 0.1):
        u = c.step(np.array([v, 0.0, 0.0]))
    assert u == pytest.approx([-0.02, 0.0])


def test_a_clamped_velocity_form_would_drift():
    # Why the flight code does not clamp it: the clamp turns into a lasting offset.
    pid = IncrementalPid(0.2, 1e12, 0.0, TS, limit=0.25)
    pid.step(np.array([-5.0, 0.0]))  # Kp·e = -1, clamped to -0.25
    u = pid.step(np.array([0.0, 0.0]))  # e back to 0, but u = -0.25 + 0.2·(0 - (-5)) = +0.75 → 0.25
    assert u[0] == pytest.approx(0.25)


def test_rotating_the_state_keeps_the_world_direction():
    pid = IncrementalPid(1.0, 1.0, 0.0, TS)
    pid.step(np.array([1.0, 0.0]))
    rot90 = np.array([[0.0, -1.0], [1.0, 0.0]])
    pid.rotate(rot90)
    assert pid.u == pytest.approx([0.0, 1.02])
    assert pid.e1 == pytest.approx([0.0, 1.0])
