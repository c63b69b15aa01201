"""Targets of a scenario: seen by the IR sensor like robots (range, line of sight, noise), first sightings as events."""

import math

import pytest

from swarmbed.core import scenario
from swarmbed.world.world import World

ROOM = """
name = "targets"
[room]
ceiling_z_m = 2.5
polygons = [[[0.0, 0.0], [20.0, 0.0], [20.0, 10.0], [0.0, 10.0]]]
walls = [[10.0, 0.0, 10.0, 10.0]]
[[robots]]
id = 0
role = "base"
x_m = 1.0
y_m = 1.0
[[robots]]
id = 1
role = "beacon"
x_m = 5.0
y_m = 5.0
state = "perched"
[[robots]]
id = 2
role = "explorer"
x_m = 2.0
y_m = 8.0
"""

TARGETS = """
[[targets]]
x_m = 5.0
y_m = 8.0
name = "left of the beacon"
[[targets]]
x_m = 12.0
y_m = 5.0
name = "behind the wall"
[[targets]]
x_m = 5.0
y_m = -30.0
name = "out of range"
"""


def world(extra="", room=ROOM):
    return World(scenario.loads(room + extra))


def test_a_target_in_range_and_sight_is_detected_with_eq2_bearings():
    w = world(TARGETS)
    frames = w.sense_all()
    seen = frames[1].targets  # the perched beacon at (5, 5), heading 0
    assert [d.emitter_id for d in seen] == [0]  # the one behind the wall and the far one are not
    d = seen[0]
    z_beacon = 2.5 - w.p.airframe.height_m
    true_range = math.hypot(3.0, z_beacon)
    assert d.range_m == pytest.approx(true_range, abs=0.3)
    assert d.bearing_rad == pytest.approx(-math.pi / 2, abs=0.1)  # to the left (+y) is -π/2: clockwise positive
    assert d.elevation_rad == pytest.approx(-math.atan2(z_beacon, 3.0), abs=0.1)  # below the beacon
    # The explorer on the floor at (2, 8) sees it too, 3 m ahead; the base 7.6 m away does not.
    assert [x.emitter_id for x in frames[2].targets] == [0]
    assert frames[2].targets[0].bearing_rad == pytest.approx(0.0, abs=0.1)
    assert frames[0].targets == []


def test_noise_is_drawn_and_grows_with_range():
    w = world(TARGETS)
    ranges = []
    for _ in range(200):
        ranges.append(w.sense_all()[1].targets[0].range_m)
        w.step()
    sd = float(sum((r - sum(ranges) / len(ranges)) ** 2 for r in ranges) / len(ranges)) ** 0.5
    p = w.p.ir
    expected = p.range_sd_m + p.range_sd_per_m * math.hypot(3.0, 2.5 - w.p.airframe.height_m)
    assert 0.7 * expected < sd < 1.3 * expected


def test_first_sighting_by_a_perched_robot_is_one_event():
    w = world(TARGETS)
    events = []
    for _ in range(20):
        w.sense_all()
        w.step()
        events += w.drain_events()
    seen = [e for e in events if e.kind == "target_seen"]
    assert len(seen) == 1
    assert seen[0].robots == [1] and seen[0].detail["target"] == 0 and seen[0].tick == 0
    assert seen[0].detail["name"] == "left of the beacon"


def test_a_landed_explorer_seeing_a_target_raises_no_event():
    beacon_behind_the_wall = ROOM.replace("x_m = 5.0\ny_m = 5.0", "x_m = 15.0\ny_m = 5.0")
    w = world("[[targets]]\nx_m = 2.0\ny_m = 9.5\n", beacon_behind_the_wall)  # 1.5 m from the explorer
    assert w.sense_all()[1].targets == []
    events = []
    for _ in range(5):
        assert [d.emitter_id for d in w.sense_all()[2].targets] == [0]
        w.step()
        events += w.drain_events()
    assert not [e for e in events if e.kind == "target_seen"]


def test_targets_nobody_can_see_change_nothing():
    plain, far = world(), world("[[targets]]\nx_m = 5.0\ny_m = -30.0\n")
    for _ in range(10):
        assert plain.sense_all() == far.sense_all()
        plain.step()
        far.step()
    assert plain.digest() == far.digest()
