"""Sector labelling and the choice of the expansion direction (Sect. III-B, Fig. 4 bottom), on hand-made readings."""

import math

import numpy as np
import pytest

from swarmbed.agent import sectors
from swarmbed.agent.sectors import BEACON, EMPTY, EXPLORED, OBSTACLE
from swarmbed.core.agent_params import SwarmParams
from swarmbed.core.geometry import ray_distances

P = SwarmParams()
DEG = math.pi / 180


def choose(ranges, beacons_rad=(), explored_rad=(), accept=None, p=P):
    labels = sectors.label_ranges(ranges, p.empty_threshold_m)
    labels = sectors.mark_sectors(labels, beacons_rad, p.beacon_sector_rad, BEACON)
    labels = sectors.mark_sectors(labels, explored_rad, p.beacon_sector_rad, EXPLORED)
    return sectors.choose_expansion(labels, p.min_empty_sector_rad, p.open_sector_rad, p.cardinal_clear_rad, accept)


def cell(angle_deg):
    return round(angle_deg) % sectors.CELLS


# 8 proximity readings, i * 45 deg clockwise from the nose, of a beacon in the middle of a
# 3.4 m corridor that runs along its nose: the side walls at 1.7 m, the diagonals hit them
# at 1.7 * sqrt(2) = 2.4 m (< the 2.5 m threshold), along the corridor nothing within 3 m.
CORRIDOR_ALONG_NOSE = [3.0, 2.4, 1.7, 2.4, 3.0, 2.4, 1.7, 2.4]
CORRIDOR_ACROSS_NOSE = [1.7, 2.4, 3.0, 2.4, 1.7, 2.4, 3.0, 2.4]


def test_labels_follow_the_nearest_reading_and_the_threshold():
    labels = sectors.label_ranges([3.0, 3.0, 1.0, 1.0, 3.0, 1.0, 1.0, 1.0], 2.5)
    assert labels.shape == (sectors.CELLS,)
    # reading 0 covers -22..22 deg, reading 1 23..67, reading 2 68..112 (nearest direction)
    assert labels[cell(-22)] == EMPTY and labels[cell(0)] == EMPTY and labels[cell(67)] == EMPTY
    assert labels[cell(68)] == OBSTACLE and labels[cell(157)] == OBSTACLE
    assert labels[cell(158)] == EMPTY and labels[cell(202)] == EMPTY and labels[cell(203)] == OBSTACLE
    assert (labels == EMPTY).sum() == 3 * 45


def test_empty_sectors_are_met_clockwise_from_the_nose():
    labels = sectors.label_ranges([3.0, 3.0, 1.0, 1.0, 3.0, 1.0, 1.0, 1.0], 2.5)
    found = sectors.empty_sectors(labels)
    assert len(found) == 2
    assert found[0].start_rad == pytest.approx(-22.5 * DEG)
    assert found[0].width_rad == pytest.approx(90 * DEG)
    assert found[0].mid_rad == pytest.approx(22.5 * DEG)
    assert found[1].mid_rad == pytest.approx(180 * DEG)
    assert found[1].width_rad == pytest.approx(45 * DEG)


def test_a_failed_reading_is_an_obstacle():
    labels = sectors.label_ranges([math.nan] + [3.0] * 7, 2.5)
    assert labels[cell(0)] == OBSTACLE and labels[cell(90)] == EMPTY


def test_beacon_sector_is_90_degrees_and_never_overrides_an_obstacle():
    labels = sectors.label_ranges([3.0] * 4 + [1.0] + [3.0] * 3, 2.5)  # obstacle behind: 158..202 deg
    marked = sectors.mark_sectors(labels, [math.pi], math.pi / 2, BEACON)
    assert marked[cell(134)] == EMPTY and marked[cell(135)] == BEACON and marked[cell(157)] == BEACON
    assert marked[cell(158)] == OBSTACLE and marked[cell(180)] == OBSTACLE and marked[cell(202)] == OBSTACLE
    assert marked[cell(203)] == BEACON and marked[cell(225)] == BEACON and marked[cell(226)] == EMPTY
    assert (marked == BEACON).sum() == 2 * 23
    assert (labels != marked).sum() == 2 * 23  # nothing else changed


def test_corridor_two_obstacle_sides_gives_the_open_end():
    # The neighbour it came from is 4 m behind: the open end ahead is the only empty sector.
    found = choose(CORRIDOR_ALONG_NOSE, beacons_rad=[math.pi])
    assert found is not None and not found.cardinal
    assert found.direction_rad == pytest.approx(0.0, abs=1e-9)
    assert found.sector.width_rad == pytest.approx(45 * DEG)
    # The same corridor across the nose, the neighbour on the left: the open end on the right.
    found = choose(CORRIDOR_ACROSS_NOSE, beacons_rad=[270 * DEG])
    assert found.direction_rad == pytest.approx(90 * DEG)


def test_corridor_dead_end_has_no_empty_sector():
    dead_end = [1.5, 2.0, 1.7, 2.4, 3.0, 2.4, 1.7, 2.0]  # the end wall 1.5 m ahead
    assert choose(dead_end, beacons_rad=[math.pi]) is None


def test_t_junction_takes_the_first_empty_sector_clockwise():
    # At a T-junction, come up the stem from behind: a wall ahead, the arms left and right.
    t_junction = [1.7, 2.4, 3.0, 2.4, 3.0, 2.4, 3.0, 2.4]
    found = choose(t_junction, beacons_rad=[math.pi])
    assert found.direction_rad == pytest.approx(90 * DEG)  # right arm: met before the left one
    # With the right arm taken by a beacon, the left arm.
    found = choose(t_junction, beacons_rad=[math.pi, 90 * DEG])
    assert found.direction_rad == pytest.approx(270 * DEG)


def test_open_area_is_confined_to_a_cardinal_direction():
    # Nothing within the proximity range; the neighbour it came from at 200 deg. The empty
    # sector runs from 245 deg through the nose to 155 deg: its mid-angle is 20 deg, but in
    # a large open area the first cardinal direction inside it wins.
    found = choose([3.0] * 8, beacons_rad=[200 * DEG])
    assert found.cardinal
    assert found.sector.mid_rad == pytest.approx(20 * DEG, abs=0.6 * DEG)
    assert found.direction_rad == 0.0
    # A neighbour at 30 deg blocks -15..75 deg; 90 deg lies only 15 deg inside the sector's
    # edge (less than cardinal_clear_rad), so the next cardinal clockwise: 180 deg.
    found = choose([3.0] * 8, beacons_rad=[30 * DEG])
    assert found.cardinal and found.direction_rad == pytest.approx(math.pi)
    # Fully open, no neighbour: the nose.
    found = choose([3.0] * 8)
    assert found.sector.full and found.direction_rad == 0.0


def test_narrow_sector_uses_its_mid_angle_not_a_cardinal():
    # A 45-deg gap centred on 135 deg (a doorway diagonal to the beacon's axes).
    found = choose([1.0, 1.0, 1.0, 3.0, 1.0, 1.0, 1.0, 1.0])
    assert not found.cardinal and found.direction_rad == pytest.approx(135 * DEG)


def test_beacon_sector_blocks_a_direction():
    # Both ends of the corridor open; a beacon 4 m ahead takes the front: go backwards.
    found = choose(CORRIDOR_ALONG_NOSE)
    assert found.direction_rad == pytest.approx(0.0)
    found = choose(CORRIDOR_ALONG_NOSE, beacons_rad=[0.0])
    assert found.direction_rad == pytest.approx(math.pi)
    # Both ends taken: nothing left.
    assert choose(CORRIDOR_ALONG_NOSE, beacons_rad=[0.0, math.pi]) is None
    # An explored direction (a neighbour redeployed from there) blocks it the same way.
    assert choose(CORRIDOR_ALONG_NOSE, beacons_rad=[0.0], explored_rad=[math.pi]) is None


def test_too_small_sector_is_skipped():
    p = SwarmParams(min_empty_sector_rad=1.2)  # two proximity bins needed
    assert choose(CORRIDOR_ALONG_NOSE, beacons_rad=[math.pi], p=p) is None


def test_vetoed_direction_falls_back_to_the_next_candidate():
    tried = []

    def accept(direction):
        tried.append(direction)
        return direction > 1.0  # refuse the nose

    found = choose([3.0] * 8, beacons_rad=[200 * DEG], accept=accept)
    assert tried[0] == 0.0
    assert found.direction_rad == pytest.approx(math.pi / 2)  # the next cardinal clockwise


def test_spot_distance_stops_short_of_a_seen_wall():
    ranges = [3.0, 3.0, 3.0, 3.0, 2.8, 3.0, 3.0, 3.0]
    assert sectors.spot_distance_m(ranges, 0.0, 4.0, 0.8, range_cap_m=3.0) == 4.0  # nothing seen that way
    assert sectors.spot_distance_m(ranges, math.pi, 4.0, 0.8, range_cap_m=3.0) == pytest.approx(2.0)
    assert sectors.spot_distance_m(ranges, 0.0, 4.0, 0.8, range_cap_m=None) == pytest.approx(2.2)  # cautious


def test_scanner_readings_label_the_same_corridor_finer():
    # 32 rays of a distance scanner (8 m) in the 3.4 m corridor, computed from the walls.
    angles = sectors.reading_angles(32)
    side = np.where(np.abs(np.sin(angles)) > 1e-9, 1.7 / np.abs(np.sin(angles) + 1e-300), np.inf)
    ranges = np.minimum(side, 8.0)
    found = choose(ranges, beacons_rad=[math.pi])
    assert found.direction_rad == pytest.approx(0.0, abs=1e-9)
    # rays within 42.8 deg of the axis see >= 2.5 m: 0, +-11.25, +-22.5, +-33.75 deg: 7 rays
    assert found.sector.width_rad == pytest.approx(7 * 11.25 * DEG, abs=1.5 * DEG)


def test_polar_helpers_follow_eq_2():
    x, y = sectors.polar_to_xy(2.0, math.pi / 2)  # clockwise 90 deg: to the right, -y
    assert (x, y) == pytest.approx((0.0, -2.0))
    assert sectors.bearing_of(0.0, -2.0) == pytest.approx(math.pi / 2)
    assert sectors.bearing_of(0.0, 2.0) == pytest.approx(3 * math.pi / 2)


# -- doors: gaps in a wall (ours) --------------------------------------------------------


def corridor_with_door(door_x0_m, door_w_m, wall_m=1.0, room_depth_m=5.0, other_wall_m=1.2, rays=32, cap_m=8.0):
    """32 scanner readings of a beacon in a corridor along its nose: a wall `wall_m` to its left
    (y > 0) with a door from x = door_x0_m, `door_w_m` wide, onto a room `room_depth_m` deep;
    the other wall `other_wall_m` to its right."""
    out = []
    for a in sectors.reading_angles(rays):
        dx, dy = math.cos(a), -math.sin(a)
        r = cap_m
        if dy > 1e-9:
            t = wall_m / dy
            through = door_x0_m <= t * dx <= door_x0_m + door_w_m
            r = min(r, (wall_m + room_depth_m) / dy if through else t)
        elif dy < -1e-9:
            r = min(r, other_wall_m / -dy)
        out.append(r)
    return np.array(out)


def door_gap(ranges, door_x0_m, door_w_m, wall_m=1.0):
    centre = np.array([door_x0_m + door_w_m / 2, wall_m])
    return min(
        sectors.gaps(ranges, P.gap_jump_m, P.gap_max_rays, reach_m=8.0),
        key=lambda g: np.hypot(*(g.middle_xy_m - centre)),
    )


@pytest.mark.parametrize(("wall_m", "door_x0_m"), [(1.0, 0.5), (1.0, 1.0), (1.5, 1.5)])
def test_a_door_at_a_slant_is_a_gap_where_the_door_is(wall_m, door_x0_m):
    ranges = corridor_with_door(door_x0_m, 1.2, wall_m=wall_m)
    g = door_gap(ranges, door_x0_m, 1.2, wall_m=wall_m)
    assert np.hypot(*(np.array(g.middle_xy_m) - (door_x0_m + 0.6, wall_m))) < 0.5, g
    assert g.normal_xy == pytest.approx((0.0, 1.0), abs=0.1)  # square to the wall, pointing into the room
    assert g.far_m > 2.5 and 0.5 < g.width_m < 2.0
    assert g.incidence_rad > 0.3  # seen at a slant: the robot would not fit through from here


def test_a_door_square_on_is_seen_square_on():
    g = door_gap(corridor_with_door(-0.45, 0.9, wall_m=1.5), -0.45, 0.9, wall_m=1.5)
    assert g.incidence_rad < 0.2 and g.width_m >= P.min_opening_m
    assert g.direction_rad == pytest.approx(3 * math.pi / 2, abs=0.15)  # on the left


def test_a_wall_without_a_door_has_no_gap_in_it():
    ranges = corridor_with_door(0.0, 0.0)
    for g in sectors.gaps(ranges, P.gap_jump_m, P.gap_max_rays, reach_m=8.0):
        x, y = g.middle_xy_m
        assert not (y > 0.5 and abs(x) < 3.0), g  # along the corridor, perhaps; never in the wall beside


def test_a_door_far_to_the_side_is_found_though_the_wall_beside_it_reads_as_long():
    """A corridor beacon 1.4 m from its wall, a 1.1 m door 1.1-2.2 m behind it (floor 15's room-5):
    the wall beyond the door, seen along its length, reads 3.5 m, the rays through the door
    3.8 and 4.4. No rise and fall of a metre there, yet the rays pass a metre beyond the wall."""
    ranges = corridor_with_door(-2.2, 1.1, wall_m=1.37, room_depth_m=6.6, other_wall_m=0.83)
    g = door_gap(ranges, -2.2, 1.1, wall_m=1.37)
    assert np.hypot(*(np.array(g.middle_xy_m) - (-1.65, 1.37))) < 0.4, g
    assert g.normal_xy == pytest.approx((0.0, 1.0), abs=0.1)


def cast(segments, yaw_rad, rays=32, cap_m=8.0):
    """Scanner readings from the origin, the nose at `yaw_rad` (counter-clockwise) in the walls' frame."""
    angles = yaw_rad - sectors.reading_angles(rays)  # readings go clockwise from the nose
    return ray_distances(np.zeros((rays, 2)), angles, cap_m, np.array(segments, dtype=float))


@pytest.mark.parametrize("yaw_rad", np.linspace(0.0, 2 * math.pi, 24, endpoint=False))
def test_a_ray_through_a_door_that_ends_on_the_rooms_side_wall_is_no_jamb(yaw_rad):
    """Floor 13's room-4 from the corridor beacon beside its door: the wall 1.06 m away, a 1.1 m
    door behind the beacon, the room's side wall 1.3 m past the far jamb. The rays through the
    door nearest that wall end on it 1.5 m beyond the door's wall: with it as a jamb (its
    neighbour in the door is within ON_LINE_M of any line through the near jamb), the wall
    line turned 0.6 rad into the room and the doorway's middle lay 0.6 m inside it, at a
    slant that offered no spot through the door or in front of it."""
    door = (-1.37, -0.27)
    walls = [
        (-9.0, -1.06, door[0], -1.06),
        (door[1], -1.06, 9.0, -1.06),
        (-2.64, -1.06, -2.64, -8.3),  # the room's side wall
        (-9.0, 1.7, 9.0, 1.7),
        (1.03, -9.0, 1.03, 9.0),
    ]
    c, s = math.cos(yaw_rad), math.sin(yaw_rad)
    found = [
        (c * x - s * y, s * x + c * y, c * nx - s * ny, s * nx + c * ny)
        for g in sectors.gaps(cast(walls, yaw_rad), P.gap_jump_m, P.gap_max_rays, reach_m=8.0)
        for (x, y), (nx, ny) in [(g.middle_xy_m, g.normal_xy)]
    ]
    x, y, nx, ny = min(found, key=lambda f: math.hypot(f[0] + 0.82, f[1] + 1.06))
    assert math.hypot(x + 0.82, y + 1.06) < 0.3, found
    assert (nx, ny) == pytest.approx((0.0, -1.0), abs=0.1)


def test_a_rooms_corner_is_no_door():
    """Seen from inside a room, its corners read deeper than a chord across them: no gap there,
    from anywhere in a 6 m room. (Without the check that the wall goes on past a jamb, a
    beacon near a wall, 0.5 m from it, sees a door in each corner.)"""
    w = 6.0
    for x_m in np.arange(0.5, w, 0.5):
        for y_m in np.arange(0.5, w, 0.5):
            ranges = []
            for a in sectors.reading_angles(32):
                dx, dy = math.cos(a), -math.sin(a)
                hits = [
                    (w - x_m) / dx if dx > 1e-9 else math.inf,
                    -x_m / dx if dx < -1e-9 else math.inf,
                    (w - y_m) / dy if dy > 1e-9 else math.inf,
                    -y_m / dy if dy < -1e-9 else math.inf,
                ]
                ranges.append(min(hits))
            assert sectors.gaps(ranges, P.gap_jump_m, P.gap_max_rays, reach_m=8.0) == [], (x_m, y_m)


def test_a_junction_seen_from_its_corner_is_expanded_into_along_one_of_its_corridors():
    """Floor 8's beacon 9, at the corner where a cross corridor leaves the main one: one open
    sector from the corridor ahead (its nose) round to the cross corridor (its right), with
    neither cardinal direction well inside it, and the corner between them 2.7-3.6 m away,
    too near for a spot at its mid-angle. Its deep parts, the two corridors, still are open."""
    ranges = [8.0, 8.0, 3.6, 2.7, 3.2, 4.1, 5.9, 8.0, 1.4, 1.4, 1.5, 1.7, 1.9, 2.5, 3.6, 8.0]
    ranges += [8.0, 3.0, 3.4, 3.7, 0.8, 0.7, 0.6, 0.6, 0.6, 8.0, 5.9, 4.1, 3.2, 2.7, 2.4, 3.0]
    labels = sectors.label_ranges(ranges, P.empty_threshold_m)
    deep = sectors.label_ranges(ranges, P.min_spot_gap_m + P.wall_margin_m)

    def accept(direction):
        return sectors.spot_distance_m(ranges, direction, P.beacon_spacing_m, P.wall_margin_m, 8.0) >= P.min_spot_gap_m

    args = (labels, P.min_empty_sector_rad, P.open_sector_rad, P.cardinal_clear_rad, accept)
    found = sectors.choose_expansion(*args, deep_labels=deep)
    assert found is not None
    assert min(sectors.angular_distance(found.direction_rad, c) for c in (0.0, math.pi / 2)) < 0.3, found
    assert sectors.spot_distance_m(ranges, found.direction_rad, P.beacon_spacing_m, P.wall_margin_m, 8.0) >= 3.0


# -- the floor a spot would add (new_floor_m2) -------------------------------------------


def corridor_scan(half_width_m: float, n: int = 32, reach_m: float = 8.0) -> np.ndarray:
    """A scanner in the middle of a corridor along the nose: each ray to the nearer wall, or the reach."""
    s = np.abs(np.sin(sectors.reading_angles(n)))
    return np.minimum(reach_m, np.divide(half_width_m, s, out=np.full(n, np.inf), where=s > 1e-9))


def test_a_spot_in_open_floor_adds_its_disc_less_what_this_beacon_covers():
    # Two discs of 3 m, 4 m apart, overlap by 2 R^2 acos(d / 2R) - (d / 2) sqrt(4 R^2 - d^2).
    r, d = 3.0, 4.0
    lens = 2 * r**2 * math.acos(d / (2 * r)) - d / 2 * math.sqrt(4 * r**2 - d**2)
    got = sectors.new_floor_m2([8.0] * 32, (4.0, 0.0), [], r, reach_m=8.0)
    assert got == pytest.approx(math.pi * r**2 - lens, rel=0.03)


def test_a_spot_down_a_corridor_adds_the_corridor_beyond_what_this_beacon_sees():
    scan = corridor_scan(1.0)
    assert sectors.new_floor_m2(scan, (4.0, 0.0), [], 3.0, reach_m=8.0) == pytest.approx(2.0 * 4.0, rel=0.15)
    # behind, the way it came: the same, mirrored
    assert sectors.new_floor_m2(scan, (-4.0, 0.0), [], 3.0, reach_m=8.0) == pytest.approx(2.0 * 4.0, rel=0.15)


def test_a_spot_next_to_a_beacon_that_sees_it_all_adds_nothing():
    scan = corridor_scan(1.0)
    assert (
        sectors.new_floor_m2(scan, (4.0, 0.0), [(6.0, 0.0)], 3.0, reach_m=8.0) <= 1.0
    )  # the grid's cells at its walls
    # the corridor from 3 m from here to 3 m short of it: x 2.83-5.17 m at its walls
    assert sectors.new_floor_m2(scan, (4.0, 0.0), [(8.0, 0.0)], 3.0, reach_m=8.0) == pytest.approx(2.0 * 2.3, rel=0.1)


def test_floor_behind_a_wall_is_not_counted_and_a_reading_at_the_reach_is_open_beyond():
    # A round room 3.5 m in radius: a spot 2.5 m out adds the ring 3-3.5 m within 3 m of it,
    # 2 acos(0.48) / 2 pi of the ring's area (10.2 m^2), not the 14.6 m^2 the open floor would give.
    ring = math.pi * (3.5**2 - 3.0**2) * 2 * math.acos((3.25**2 + 2.5**2 - 9.0) / (2 * 3.25 * 2.5)) / (2 * math.pi)
    assert sectors.new_floor_m2([3.5] * 32, (2.5, 0.0), [], 3.0, reach_m=8.0) == pytest.approx(ring, rel=0.15)
    assert sectors.new_floor_m2([8.0] * 32, (2.5, 0.0), [], 3.0, reach_m=8.0) > 12.0
    # Proximity's 3 m reach: nothing seen ahead, so all of it is open; taken as walls, nothing is.
    prox = [3.0] * 8
    assert sectors.new_floor_m2(prox, (4.0, 0.0), [], 3.0, reach_m=3.0) > 15.0
    assert sectors.new_floor_m2(prox, (4.0, 0.0), [], 3.0) == 0.0


def test_a_failed_ray_and_too_few_readings_see_no_floor():
    walls = [2.0] * 32  # a round room 2 m in radius: a spot 1.5 m out adds nothing
    assert sectors.new_floor_m2(walls, (1.5, 0.0), [], 3.0, reach_m=8.0) == 0.0
    for bad in (0.0, math.nan, -math.inf):
        broken = list(walls)
        broken[0] = bad
        assert sectors.new_floor_m2(broken, (1.5, 0.0), [], 3.0, reach_m=8.0) == 0.0, bad
    assert sectors.new_floor_m2([0.0] * 32, (4.0, 0.0), [], 3.0, reach_m=8.0) == 0.0
    assert sectors.new_floor_m2([8.0, 8.0], (4.0, 0.0), [], 3.0, reach_m=8.0) == 0.0
    assert sectors.new_floor_m2([], (4.0, 0.0), [], 3.0) == 0.0
    # +inf saw no wall: open, as a reading at the reach
    assert sectors.new_floor_m2([math.inf] * 32, (4.0, 0.0), [], 3.0) == sectors.new_floor_m2(
        [8.0] * 32, (4.0, 0.0), [], 3.0, reach_m=8.0
    )
