"""Proximity (eq. 12: N = 8 rays clockwise from the nose), the scanner, altitude."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarmbed.core import wire
from swarmbed.core.scenario import RobotSpec, Room, Scenario
from swarmbed.core.world_params import Altimeter, Proximity, Scanner, WorldParams
from swarmbed.world.world import World

BOX = (((0.0, -2.0), (6.0, -2.0), (6.0, 2.0), (0.0, 2.0)),)
R2 = math.sqrt(2.0)


def world(robots) -> World:
    params = WorldParams(
        proximity=Proximity(sd_m=0.0, sd_frac=0.0), scanner=Scanner(sd_m=0.0), altimeter=Altimeter(sd_m=0.0)
    )
    return World(Scenario(room=Room(polygons=BOX), robots=tuple(robots), world=params))


def test_ranges_towards_walls_at_known_distances():
    # at (1, 0.5) facing +x: 5 m ahead, 2.5 m to the right (-y), 1 m behind, 1.5 m to the left
    w = world([RobotSpec(id=0, x_m=1.0, y_m=0.5)])
    d = w.sense(0).proximity_m
    assert len(d) == 8
    expected = [
        3.0,  # 0 ahead: 5 m, capped at the 3 m range
        3.0,  # 1 ahead-right: min(5, 2.5)·√2 > 3
        2.5,  # 2 right
        1.0 * R2,  # 3 behind-right: the back wall first
        1.0,  # 4 behind
        1.0 * R2,  # 5 behind-left
        1.5,  # 6 left
        1.5 * R2,  # 7 ahead-left
    ]
    assert d == pytest.approx(expected)


def test_rays_turn_with_the_robot():
    # facing +y (yaw 90 deg): ahead is the left wall 1.5 m away, right is +x (5 m)
    w = world([RobotSpec(id=0, x_m=1.0, y_m=0.5, yaw_deg=90.0)])
    d = w.sense(0).proximity_m
    assert d[0] == pytest.approx(1.5)
    assert d[2] == pytest.approx(3.0)
    assert d[4] == pytest.approx(2.5)
    assert d[6] == pytest.approx(1.0)


def test_eq12_vector_points_away_from_the_nearest_wall():
    w = world([RobotSpec(id=0, x_m=3.0, y_m=1.5)])  # 0.5 m from the left wall, facing +x
    d = np.array(w.sense(0).proximity_m)
    n = len(d)
    i = np.arange(n)
    o = -((1 - d / 3.0)[:, None] * np.stack([np.cos(i * 2 * np.pi / n), -np.sin(i * 2 * np.pi / n)], 1)).sum(0)
    assert o[1] < 0  # pointing right (-y body), away from the wall on the left
    assert abs(o[0]) < 1e-9


def test_other_robots_reflect_only_in_the_same_altitude_band():
    w = world([RobotSpec(id=0, x_m=1.0, y_m=0.5), RobotSpec(id=1, x_m=3.0, y_m=0.5)])
    assert w.sense(0).proximity_m[0] == pytest.approx(2.0 - 0.25)  # centre distance minus the body radius
    w = world([RobotSpec(id=0, x_m=1.0, y_m=0.5), RobotSpec(id=1, x_m=3.0, y_m=0.5, state="perched")])
    assert w.sense(0).proximity_m[0] == pytest.approx(3.0)  # it hangs on the ceiling, above our band


def test_ray_grazing_a_body():
    # robot 1 offset 0.2 m to the left of ray 0: the ray hits its disc at 2 - sqrt(0.25^2 - 0.2^2)
    w = world([RobotSpec(id=0, x_m=1.0, y_m=0.0), RobotSpec(id=1, x_m=3.0, y_m=0.2)])
    assert w.sense(0).proximity_m[0] == pytest.approx(2.0 - math.sqrt(0.25**2 - 0.2**2))


def test_scanner_only_on_robots_that_carry_it():
    w = world([RobotSpec(id=0, role="base", x_m=1.0, y_m=0.5, scanner=True), RobotSpec(id=1, x_m=5.0, y_m=-1.0)])
    s0, s1 = w.sense(0), w.sense(1)
    assert len(s0.scanner_m) == 32 and s1.scanner_m == []
    assert s0.scanner_m[0] == pytest.approx(5.0)  # 8 m range: the far wall
    assert s0.scanner_m[8] == pytest.approx(2.5)  # ray 8 of 32: a quarter turn clockwise, to the right
    assert s0.scanner_m[24] == pytest.approx(1.5)


def test_the_scanner_scans_on_the_ceiling_and_on_the_base_only():
    # the beacons' instrument: an explorer carrying it (landed, flying) reads nothing until it perches
    robots = [
        RobotSpec(id=0, role="base", x_m=1.0, y_m=0.5, scanner=True),
        RobotSpec(id=1, x_m=5.0, y_m=-1.0, scanner=True),
    ]
    w = world(robots)
    assert len(w.sense(0).scanner_m) == 32 and w.sense(1).scanner_m == []
    w.place(1, 5.0, -1.0, 1.0)  # hovering
    assert w.sense(1).scanner_m == []
    w.place(1, 5.0, -1.0, 10.0)  # against the ceiling: perched
    assert w.state[1] == int(wire.RobotState.PERCHED)
    s1 = w.sense(1)
    assert len(s1.scanner_m) == 32
    assert s1.scanner_m[0] == pytest.approx(1.0)  # ahead (+x): the wall at x = 6
    assert s1.scanner_m[8] == pytest.approx(1.0)  # to the right (-y): the wall at y = -2
    assert s1.scanner_m[16] == pytest.approx(5.0)  # back (-x): the base on the floor is out of its band

    sc = Scenario(room=Room(polygons=BOX), robots=(RobotSpec(id=0, x_m=1.0, y_m=0.5),))
    w = World(sc)
    samples = []
    for _ in range(300):
        samples.append(w.sense(0).proximity_m)
        w.step()
    a = np.array(samples)
    assert a.max() <= 3.0 and a.min() >= 0.0
    assert np.mean(a[:, 4]) == pytest.approx(1.0, abs=0.01)
    p = Proximity()
    assert np.std(a[:, 4]) == pytest.approx(p.sd_m + p.sd_frac * 1.0, rel=0.2)


def test_altitude_and_ceiling_distance():
    w = world([RobotSpec(id=0, x_m=1.0), RobotSpec(id=1, x_m=4.0, state="perched")])
    s0, s1 = w.sense(0), w.sense(1)
    assert s0.altitude_m == pytest.approx(0.0) and s0.ceiling_m == pytest.approx(2.5 - 0.566)
    assert s1.ceiling_m == pytest.approx(0.0) and s1.altitude_m == pytest.approx(2.5 - 0.566)
    assert s0.flags == wire.FLAG_LANDED and s1.flags == wire.FLAG_PERCHED
    w.place(0, 1.0, 0.0, 1.2)
    assert w.sense(0).altitude_m == pytest.approx(1.2) and w.sense(0).flags == 0


def slow_ranges(xy, yaw, k, max_range, walls, bodies, radius):
    """One ray at a time, by bisection-free closed forms: the reference for true_ranges."""
    out = np.full((len(xy), k), max_range)
    for o in range(len(xy)):
        for i in range(k):
            a = yaw[o] - i * 2 * np.pi / k
            dx, dy = math.cos(a), math.sin(a)
            best = max_range
            for x1, y1, x2, y2 in walls:
                ex, ey = x2 - x1, y2 - y1
                den = dx * ey - dy * ex
                if abs(den) < 1e-12:
                    continue
                t = ((x1 - xy[o, 0]) * ey - (y1 - xy[o, 1]) * ex) / den
                u = ((x1 - xy[o, 0]) * dy - (y1 - xy[o, 1]) * dx) / den
                if t >= 0 and 0 <= u <= 1:
                    best = min(best, t)
            for b in bodies[o]:
                cx, cy = xy[b, 0] - xy[o, 0], xy[b, 1] - xy[o, 1]
                proj = cx * dx + cy * dy
                disc = radius**2 - (cx * cx + cy * cy - proj * proj)
                if disc >= 0 and proj + math.sqrt(disc) >= 0:
                    best = min(best, max(proj - math.sqrt(disc), 0.0))
            out[o, i] = best
    return out


@pytest.mark.parametrize("seed", range(20))
def test_vectorised_ranges_match_a_slow_reference(seed):
    from swarmbed.world import proximity

    rng = np.random.default_rng(seed)
    n = 12
    xy = rng.uniform(-4, 4, (n, 2))
    yaw = rng.uniform(-np.pi, np.pi, n)
    walls = np.concatenate([rng.uniform(-5, 5, (6, 4)), [[-5, -5, 5, -5], [5, -5, 5, 5]]])
    pairs = np.array([(i, j) for i in range(n) for j in range(n) if i != j and rng.random() < 0.5])
    bodies = {o: [j for i, j in pairs if i == o] for o in range(n)}
    fast = proximity.true_ranges(xy, yaw, 8, 3.0, walls, np.arange(n), xy, pairs, 0.25)
    assert fast == pytest.approx(slow_ranges(xy, yaw, 8, 3.0, walls, bodies, 0.25), abs=1e-9)
