"""Propagation per medium: ranges, walls, distance-dependent loss (swarmbed.radio.propagation)."""

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarmbed.core.radio_params import Loss, RadioParams
from swarmbed.core.wire import Medium
from swarmbed.radio import propagation as pr

P = RadioParams(radio_range_m=15.0, radio_wall_factor=0.5, ir_range_m=7.0)
WALL_AT_X5 = np.array([[5.0, -10.0, 5.0, 10.0]])


def test_ranges_per_medium_in_free_space():
    d = np.array([6.9, 7.1, 14.9, 15.1])
    assert pr.reach(Medium.IR, d, 0, P).tolist() == [
        pr.IN_REACH,
        pr.OUT_OF_RANGE,
        pr.OUT_OF_RANGE,
        pr.OUT_OF_RANGE,
    ]
    assert pr.reach(Medium.RADIO, d, 0, P).tolist() == [
        pr.IN_REACH,
        pr.IN_REACH,
        pr.IN_REACH,
        pr.OUT_OF_RANGE,
    ]


def test_each_wall_shrinks_the_radio_range_and_any_wall_stops_ir():
    assert pr.effective_range_m(Medium.RADIO, np.array([0, 1, 2, 3]), P).tolist() == [
        15.0,
        7.5,
        3.75,
        1.875,
    ]
    assert pr.effective_range_m(Medium.IR, np.array([0, 1, 2]), P).tolist() == [7.0, 0.0, 0.0]
    # within the free-space range but not through the walls: blamed on the walls
    assert pr.reach(Medium.RADIO, 8.0, 1, P) == pr.BLOCKED_BY_WALL
    assert pr.reach(Medium.RADIO, 7.0, 1, P) == pr.IN_REACH
    assert pr.reach(Medium.IR, 1.0, 1, P) == pr.BLOCKED_BY_WALL


def test_link_geometry_counts_walls_on_the_floor_plan_and_range_in_3d():
    xyz = np.array([[0.0, 0.0, 0.0], [3.0, 0.0, 4.0], [6.0, 0.0, 0.0], [30.0, 0.0, 0.0]])
    d, n = pr.link_geometry(xyz, [0, 2], WALL_AT_X5, reach_m=15.0)
    assert d[0].tolist() == pytest.approx([0.0, 5.0, 6.0, 30.0])
    assert n[0].tolist() == [0, 0, 1, 0]  # robot 3 is beyond reach: not tested, 0
    assert n[1].tolist() == [1, 1, 0, 0]


def test_link_geometry_is_symmetric_between_senders():
    rng = np.random.default_rng(3)
    xyz = np.c_[rng.uniform(0, 20, (40, 2)), np.ones(40)]
    walls = np.c_[rng.uniform(0, 20, (12, 2)), rng.uniform(0, 20, (12, 2))]
    senders = np.arange(40)
    _, n = pr.link_geometry(xyz, senders, walls, reach_m=50.0)
    assert (n == n.T).all()
    # and the mirrored half agrees with a direct computation
    from swarmbed.core.geometry import walls_crossed

    i, j = np.triu_indices(40, 1)
    assert (n[j, i] == walls_crossed(xyz[j, :2], xyz[i, :2], walls)).all()


def test_fade_is_zero_then_linear_to_certain_loss_at_the_range():
    p = pr.fade_loss_p(np.array([0.0, 8.0, 12.0, 14.0, 16.0]), 16.0, 0.5)
    assert p.tolist() == pytest.approx([0.0, 0.0, 0.5, 0.75, 1.0])
    assert pr.fade_loss_p(np.array([3.0, 100.0]), 16.0, 1.0).tolist() == [
        0.0,
        0.0,
    ]  # off by default
    assert pr.fade_loss_p(1.0, 0.0, 0.5) == 1.0  # IR behind a wall


@given(
    d1=st.floats(0.0, 30.0),
    d2=st.floats(0.0, 30.0),
    walls=st.integers(0, 4),
    medium=st.sampled_from([Medium.RADIO, Medium.IR]),
    start=st.floats(0.0, 1.0),
)
def test_reach_and_fade_never_improve_with_distance_or_walls(d1, d2, walls, medium, start):
    near, far = sorted((d1, d2))
    params = RadioParams(loss=Loss(distance_start_frac=start))
    if pr.reach(medium, far, walls, params) == pr.IN_REACH:
        assert pr.reach(medium, near, walls, params) == pr.IN_REACH
    if pr.reach(medium, near, walls + 1, params) == pr.IN_REACH:
        assert pr.reach(medium, near, walls, params) == pr.IN_REACH
    rng = pr.effective_range_m(medium, walls, params)
    assert pr.fade_loss_p(near, rng, start) <= pr.fade_loss_p(far, rng, start)
