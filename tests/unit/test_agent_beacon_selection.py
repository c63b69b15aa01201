"""The reference beacon: the closest behind the flight, never overhead, switching once passed."""

import math

import numpy as np

from swarmbed.agent.beacon_selection import Sighting, select_reference

KW = dict(switch_margin_m=0.3, max_elevation_rad=1.0)
FORWARD = np.array([1.0, 0.0])


def seen(k, x, y, z=0.0):
    """A beacon at (x, y, z) in the explorer's frame, as its sensor reports it."""
    r_h = math.hypot(x, y)
    return Sighting(k, math.hypot(r_h, z), -math.atan2(y, x), math.atan2(z, r_h))


def test_without_a_flight_direction_the_closest():
    assert select_reference(None, [seen(0, -0.7, 0.0), seen(1, 5.3, 0.0, 0.9)], None, **KW) == 0


def test_the_one_behind_not_the_closer_one_ahead():
    # base 2 m behind, ceiling beacon 1.5 m ahead: the base
    assert select_reference(0, [seen(0, -2.0, 0.0), seen(1, 1.5, 0.0, 0.9)], FORWARD, **KW) == 0


def test_never_the_one_overhead():
    # the ceiling beacon 0.2 m behind but 0.9 m above: elevation 77°, unusable
    assert select_reference(0, [seen(0, -5.8, 0.0), seen(1, -0.2, 0.0, 0.9)], FORWARD, **KW) == 0


def test_switch_once_passed_in_front_by_the_margin():
    just = [seen(0, -6.2, 0.0), seen(1, -0.2, 0.1, 0.1)]
    assert select_reference(0, just, FORWARD, **KW) == 0  # only 0.2 m past it
    past = [seen(0, -6.6, 0.0), seen(1, -0.6, 0.1, 0.9)]  # 0.6 m past, elevation 56°
    assert select_reference(0, past, FORWARD, **KW) == 1
    # once switched, the current reference needs no margin to stay
    assert select_reference(1, [seen(0, -6.3, 0.0), seen(1, -0.1, 0.0, 0.05)], FORWARD, **KW) == 1


def test_flight_direction_is_in_the_explorer_frame():
    # flying to the explorer's left (+y): a beacon at +x is beside, one at -y behind
    left = np.array([0.0, 1.0])
    assert select_reference(None, [seen(0, 1.0, 0.0), seen(1, 0.0, -2.0)], left, **KW) == 1


def test_nothing_usable():
    assert select_reference(None, [], FORWARD, **KW) is None
    assert select_reference(3, [seen(3, 0.0, 0.1, 1.0)], FORWARD, **KW) == 3  # seen but overhead: keep it
