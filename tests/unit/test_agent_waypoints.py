"""Eq. 11: linear subdivision of d^b, arrival within ε, loiter 1-2 s, R_t filtering, the P term."""

import numpy as np
import pytest

from swarmbed.agent.waypoints import WaypointController, subdivide
from swarmbed.core.agent_params import WaypointGains

TS = 0.02


def test_linear_subdivision():
    w = subdivide((6.0, 0.0, 1.0), 3.0)
    assert [x.xyz_b for x in w] == [(3.0, 0.0, 1.0), (6.0, 0.0, 1.0)]
    assert [x.final for x in w] == [False, True]
    w = subdivide((6.0, 0.0, 1.0), 1.5)
    assert [x.xyz_b[0] for x in w] == pytest.approx([1.5, 3.0, 4.5, 6.0])
    assert sum(np.diff([0.0] + [x.xyz_b[0] for x in w])) == pytest.approx(6.0)  # Σ steps = d^b
    w = subdivide((3.0, 4.0, 0.0), 2.0)  # |d| = 5 → k = 3
    assert np.array([x.xyz_b[:2] for x in w]) == pytest.approx(np.array([(1.0, 4 / 3), (2.0, 8 / 3), (3.0, 4.0)]))
    assert len(subdivide((0.0, 0.0, 1.0), 2.0)) == 1  # a vertical signal is one waypoint


def test_perch_leg_holds_the_height_until_its_tip():
    w = subdivide((4.0, 0.0, 0.0), 2.0, perch=True)
    assert [x.hold_z for x in w] == [True, False]
    assert [x.perch for x in w] == [False, True]


def controller(**kw):
    g = WaypointGains(**{"kp": 0.2, "max_error_m": 1.0, "spacing_m": 3.0, **kw})
    return WaypointController(g, TS, np.random.default_rng(0))


def test_p_term_and_the_error_clamp():
    c = controller()
    c.adopt((6.0, 0.0, 1.0), False, np.array([0.5, 0.0, 0.0]))
    assert c.index == 0
    u, z, terms = c.step(np.array([2.5, 0.2, 1.0]), 0.0)  # 0.5 m short, 0.2 m left of the line
    assert u == pytest.approx([0.2 * 0.5, 0.2 * -0.2])  # eq. 11 on both axes
    assert z == 1.0
    u, _, _ = c.step(np.array([0.0, 0.0, 1.0]), 0.0)  # 3 m short: the error is clamped to 1 m
    assert u == pytest.approx([0.2, 0.0])


def test_adopt_skips_waypoints_behind():
    c = controller()
    c.adopt((6.0, 0.0, 1.0), False, np.array([3.5, 0.0, 1.0]))
    assert c.index == 1


def test_arrival_within_epsilon_then_loiter_then_next():
    c = controller()
    c.adopt((6.0, 0.0, 1.0), False, np.array([0.5, 0.0, 1.0]))
    c.step(np.array([2.75, 0.0, 1.0]), 0.0)  # 25 cm away: not arrived
    assert c.loiter_until_s is None
    c.step(np.array([2.85, 0.05, 1.0]), 1.0)  # 15.8 cm: arrived, loiter drawn in [1, 2] s
    until = c.loiter_until_s
    assert 2.0 <= until <= 3.0
    c.step(np.array([2.9, 0.0, 1.0]), until - 0.01)
    assert c.index == 0  # still loitering on waypoint 1
    c.step(np.array([2.9, 0.0, 1.0]), until)
    assert c.index == 1


def test_loiter_times_come_from_the_generator():
    def loiter(seed):
        g = WaypointGains(spacing_m=3.0)
        c = WaypointController(g, TS, np.random.default_rng(seed))
        c.adopt((6.0, 0.0, 1.0), False, np.zeros(3))
        c.step(np.array([3.0, 0.0, 1.0]), 0.0)
        return c.loiter_until_s

    assert loiter(1) == loiter(1)
    assert loiter(1) != loiter(2)


def test_height_error_counts_for_arrival():
    c = controller()
    c.adopt((6.0, 0.0, 1.0), False, np.zeros(3))
    c.step(np.array([3.0, 0.0, 0.7]), 0.0)  # on the spot, 30 cm low
    assert c.loiter_until_s is None


def test_final_waypoint_of_an_ordinary_leg_is_passed_through():
    c = controller()
    c.adopt((6.0, 0.0, 1.0), False, np.array([4.0, 0.0, 1.0]))
    assert c.index == 1
    u, _, _ = c.step(np.array([5.85, 0.0, 1.0]), 0.0)  # within ε of the tip under the next beacon
    assert c.passed and c.loiter_until_s is None
    assert c.target_b()[:2] == pytest.approx([9.0, 0.0])  # and on along d^b
    assert u[0] == pytest.approx(0.2 * 1.0)  # still pulling forwards at full error


def test_rt_filtering_mixes_the_waypoint_into_the_sample():
    c = controller(rt_m=0.3, rt_filter=0.25)
    c.adopt((6.0, 0.0, 1.0), False, np.zeros(3))
    c.step(np.array([2.5, 0.0, 1.0]), 0.0)  # 50 cm away: outside R_t
    s = np.array([2.6, 0.1, 1.0])
    assert c.blend_sample(s) == pytest.approx(s)
    c.step(np.array([2.8, 0.0, 1.0]), 0.0)  # 20 cm: inside R_t (not yet within ε... 20 cm is not < 20 cm)
    out = c.blend_sample(s)
    assert out[:2] == pytest.approx(0.75 * s[:2] + 0.25 * np.array([3.0, 0.0]))
    assert out[2] == s[2]


def test_perch_tip_returns_no_height_target_and_is_held():
    c = controller()
    c.adopt((2.0, 0.0, 0.0), True, np.array([0.3, 0.0, -1.0]))
    assert c.current.perch
    u, z, _ = c.step(np.array([1.9, 0.1, -1.0]), 0.0)
    assert z is None  # its height is the ceiling: the brain climbs slowly, not this P controller
    assert c.loiter_until_s is None and c.index == 0  # no arrival, no loiter: held until perched
    assert u == pytest.approx([0.2 * 0.1, 0.2 * -0.1])
    assert c.horizontal_error_m(np.array([1.9, 0.1, -1.0])) == pytest.approx(np.hypot(0.1, 0.1))
