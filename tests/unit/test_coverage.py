"""Coverage of hand-computable layouts, and the square-lattice score."""

import math

import numpy as np
import pytest

from swarmbed.core.scenario import Room
from swarmbed.tools import coverage

SQUARE_10 = ((0.0, 0.0), (10.0, 0.0), (10.0, 10.0), (0.0, 10.0))


def test_one_beacon_in_an_empty_square_room_covers_a_disc():
    room = Room(polygons=(SQUARE_10,))
    frac = coverage.coverage_fraction(room, [(5.0, 5.0)], radius_m=3.0, cell_m=0.05)
    assert frac == pytest.approx(math.pi * 3.0**2 / 100.0, rel=0.005)


def test_a_disc_cut_by_the_room_edge_counts_only_the_floor_inside():
    # 1 m from the left wall: the circular segment beyond it (d = 1, r = 3) is not floor.
    room = Room(polygons=(SQUARE_10,))
    frac = coverage.coverage_fraction(room, [(1.0, 5.0)], radius_m=3.0, cell_m=0.05)
    outside = 9.0 * math.acos(1.0 / 3.0) - 1.0 * math.sqrt(8.0)
    assert frac == pytest.approx((math.pi * 9.0 - outside) / 100.0, rel=0.005)


def test_a_wall_hides_half_the_room():
    # A wall across the middle (x = 5) from floor edge to floor edge; the beacon in the left
    # half sees everything there and nothing behind the wall, however far it reaches.
    room = Room(polygons=(SQUARE_10,), walls=((5.0, 0.0, 5.0, 10.0),))
    frac = coverage.coverage_fraction(room, [(2.5, 5.0)], radius_m=100.0, cell_m=0.1)
    assert frac == pytest.approx(0.5, abs=0.01)
    # Without the wall, everything.
    frac = coverage.coverage_fraction(Room(polygons=(SQUARE_10,)), [(2.5, 5.0)], radius_m=100.0, cell_m=0.1)
    assert frac == 1.0


def test_a_half_wall_casts_a_shadow_of_known_area():
    # Beacon at (5, 2); a wall from (2, 4) to (8, 4). From the beacon the wall's ends are
    # at slopes +-3/2: the shadow behind it (y from 4 to 10) is a trapezoid whose width grows
    # from 6 m at y = 4 to 6 + 2 * 6 * 3/2 = 24 m at y = 10, clipped by the room (x in 0..10).
    # Its clipped area: x in [0, 10] is fully shadowed once the half-width 3 + 1.5 (y - 4) >= 5,
    # i.e. y >= 4 + 4/3; below that the width is 6 + 3 (y - 4).
    room = Room(polygons=(SQUARE_10,), walls=((2.0, 4.0, 8.0, 4.0),))
    y_full = 4 + 4 / 3
    shadow = (6 + 6 + 3 * (y_full - 4)) / 2 * (y_full - 4) + 10 * (10 - y_full)
    frac = coverage.coverage_fraction(room, [(5.0, 2.0)], radius_m=100.0, cell_m=0.05)
    assert frac == pytest.approx(1 - shadow / 100.0, abs=0.005)


def test_free_area_rectangles_set_the_floor_and_count_an_overlap_once():
    room = Room(polygons=(SQUARE_10,), free_area=((0.0, 0.0, 4.0, 4.0), (2.0, 2.0, 6.0, 6.0)))
    cmap = coverage.CoverageMap(room, radius_m=100.0, cell_m=0.1)
    assert cmap.free_area_m2 == pytest.approx(16 + 16 - 4, rel=0.01)
    assert cmap.fraction([]) == 0.0
    assert cmap.fraction([(1.0, 1.0)]) == 1.0
    # A beacon far outside the free floor still sees it when nothing is in the way.
    assert cmap.fraction([(9.0, 9.0)]) == 1.0


def test_seen_accumulates_over_frames():
    room = Room(polygons=(SQUARE_10,), walls=((5.0, 0.0, 5.0, 10.0),))
    cmap = coverage.CoverageMap(room, radius_m=100.0, cell_m=0.1)
    assert cmap.update([(2.5, 5.0)]) == pytest.approx(0.5, abs=0.01)
    assert cmap.update([(7.5, 5.0)]) == pytest.approx(0.5, abs=0.01)  # it moved across the wall
    assert cmap.seen_fraction == pytest.approx(1.0, abs=0.01)


def test_lattice_score_is_high_for_a_square_grid():
    gx, gy = np.meshgrid(np.arange(5) * 4.0, np.arange(5) * 4.0)
    grid = np.stack([gx.ravel(), gy.ravel()], axis=1)
    s = coverage.lattice_score(grid)
    assert s.psi4 == pytest.approx(1.0) and s.spacing_m == pytest.approx(4.0)
    assert s.bonds == 2 * 5 * 4 and s.score == pytest.approx(1.0)
    # Rotated and slightly perturbed, still square.
    rng = np.random.default_rng(3)
    c, si = math.cos(0.4), math.sin(0.4)
    rot = grid @ np.array([[c, si], [-si, c]]) + rng.normal(0, 0.2, grid.shape)
    assert coverage.lattice_score(rot).score > 0.8


def test_lattice_score_is_low_for_random_points_and_a_hexagonal_grid():
    scores = [coverage.lattice_score(np.random.default_rng(seed).uniform(0, 20, (25, 2))).score for seed in range(20)]
    assert max(scores) < 0.5 and np.mean(scores) < 0.3
    hexagonal = [(4.0 * (i + 0.5 * (j % 2)), 4.0 * math.sqrt(3) / 2 * j) for i in range(5) for j in range(5)]
    assert coverage.lattice_score(hexagonal).psi4 < 0.3


def test_lattice_score_of_too_few_points_is_zero():
    assert coverage.lattice_score([(0, 0), (4, 0)]).score == 0.0
