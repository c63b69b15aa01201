"""The IR relative positioning sensor against hand-computed values (paper eq. 2, Sect. III-A.3)."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarmbed.core import geometry, wire
from swarmbed.core.scenario import RobotSpec, Room, Scenario
from swarmbed.core.world_params import IrSensor, WorldParams
from swarmbed.world import ir_sensor
from swarmbed.world.world import World

QUIET_IR = IrSensor(range_sd_m=0.0, range_sd_per_m=0.0, bearing_sd_rad=0.0, bearing_sd_per_m=0.0, elevation_sd_rad=0.0)
BOX = (((-10.0, -10.0), (10.0, -10.0), (10.0, 10.0), (-10.0, 10.0)),)


def world(robots, walls=(), ir=QUIET_IR, seed=1) -> World:
    sc = Scenario(
        room=Room(polygons=BOX, walls=tuple(walls)),
        robots=tuple(robots),
        world=WorldParams(ir=ir),
        seed=seed,
    )
    return World(sc)


def det_of(sense: wire.Sense, emitter: int) -> wire.IrDetection | None:
    return next((d for d in sense.detections if d.emitter_id == emitter), None)


def test_ahead_left_has_negative_bearing_and_eq2_reconstructs_it():
    # observer at the origin facing +x; emitter 2 m ahead and 1 m to the left (+y)
    w = world([RobotSpec(id=0, x_m=0.0, y_m=0.0), RobotSpec(id=1, x_m=2.0, y_m=1.0)])
    d = det_of(w.sense(0), 1)
    assert d is not None
    assert d.bearing_rad == pytest.approx(-math.atan2(1.0, 2.0))  # clockwise positive: left is negative
    assert d.bearing_rad < 0
    assert d.range_m == pytest.approx(math.sqrt(5.0))
    assert d.elevation_rad == pytest.approx(0.0)
    x, y, z = ir_sensor.emitter_in_observer_frame(d.range_m, d.bearing_rad, d.elevation_rad)
    assert (x, y, z) == pytest.approx((2.0, 1.0, 0.0))


def test_bearing_is_in_the_observer_frame():
    # observer facing +y (yaw 90 deg): world (-1, 2) is 2 m ahead and 1 m to its left
    w = world([RobotSpec(id=0, yaw_deg=90.0), RobotSpec(id=1, x_m=-1.0, y_m=2.0)])
    d = det_of(w.sense(0), 1)
    assert d.bearing_rad == pytest.approx(-math.atan2(1.0, 2.0))
    # straight to the right of an observer facing +x: bearing +pi/2
    w = world([RobotSpec(id=0), RobotSpec(id=1, x_m=0.0, y_m=-3.0)])
    assert det_of(w.sense(0), 1).bearing_rad == pytest.approx(math.pi / 2)
    # behind: +-pi
    w = world([RobotSpec(id=0), RobotSpec(id=1, x_m=-3.0, y_m=0.0)])
    assert abs(det_of(w.sense(0), 1).bearing_rad) == pytest.approx(math.pi)


def test_eq1_delta_from_two_bearings():
    # the paper's delta = alpha - beta - 180 deg is the heading of the beacon in the explorer frame
    # explorer at origin facing +x, beacon at (3, 1) facing 40 deg (counter-clockwise)
    w = world([RobotSpec(id=0), RobotSpec(id=1, x_m=3.0, y_m=1.0, yaw_deg=40.0)])
    alpha = det_of(w.sense(0), 1).bearing_rad
    beta = det_of(w.sense(1), 0).bearing_rad
    delta = float(ir_sensor.wrap_angle(alpha - beta - math.pi))
    # clockwise positive: a beacon turned 40 deg counter-clockwise relative to us has delta = -40 deg
    assert delta == pytest.approx(-math.radians(40.0))


def test_elevation_of_a_perched_beacon():
    w = world([RobotSpec(id=0), RobotSpec(id=1, x_m=3.0, state="perched")])
    d = det_of(w.sense(0), 1)
    dz = 2.5 - 0.566  # ceiling minus airframe height: perched z; the observer is on the floor
    assert d.elevation_rad == pytest.approx(math.atan2(dz, 3.0))
    assert d.range_m == pytest.approx(math.hypot(3.0, dz))
    assert ir_sensor.emitter_in_observer_frame(d.range_m, d.bearing_rad, d.elevation_rad)[2] == pytest.approx(dz)
    assert det_of(w.sense(1), 0).elevation_rad == pytest.approx(-math.atan2(dz, 3.0))


def test_wall_occludes_and_range_gates():
    robots = [
        RobotSpec(id=0),
        RobotSpec(id=1, x_m=4.0),
        RobotSpec(id=2, x_m=0.0, y_m=6.5),
        RobotSpec(id=3, x_m=0.0, y_m=-7.5),
    ]
    w = world(robots, walls=[(2.0, -1.0, 2.0, 1.0)])
    seen = {d.emitter_id for d in w.sense(0).detections}
    assert seen == {2}  # 1 behind the wall, 3 beyond the 7 m range
    w = world(robots)
    assert {d.emitter_id for d in w.sense(0).detections} == {1, 2}
    assert [d.emitter_id for d in w.sense(1).detections] == [0]  # 2 is 7.6 m from robot 1
    assert [d.emitter_id for d in w.sense(0).detections] == [1, 2]  # sorted by emitter id


def test_dropout_straight_below():
    robots = [RobotSpec(id=0), RobotSpec(id=1, x_m=0.1, state="perched"), RobotSpec(id=2, x_m=3.0, state="perched")]
    w = world(robots, ir=IrSensor(**{**QUIET_IR.__dict__, "overhead_dropout_p": 1.0}))
    for _ in range(20):
        assert {d.emitter_id for d in w.sense(0).detections} == {2}  # 1 is overhead: always dropped
        assert 0 not in {d.emitter_id for d in w.sense(1).detections}  # and looking down, the same
        w.step()


def test_overhead_bearing_is_garbage_when_not_dropped():
    robots = [RobotSpec(id=0), RobotSpec(id=1, x_m=0.1, state="perched")]
    w = world(robots, ir=IrSensor(**{**QUIET_IR.__dict__, "overhead_dropout_p": 0.0}))
    bearings = []
    for _ in range(200):
        d = det_of(w.sense(0), 1)
        assert d is not None
        bearings.append(d.bearing_rad)
        w.step()
    # the true bearing is 0; garbage is uniform on the circle
    assert np.std(bearings) > 1.0
    assert max(bearings) > 2.0 and min(bearings) < -2.0


def test_overhead_dropout_probability():
    robots = [RobotSpec(id=0), RobotSpec(id=1, x_m=0.1, state="perched")]
    w = world(robots, ir=IrSensor(**{**QUIET_IR.__dict__, "overhead_dropout_p": 0.7}))
    seen = 0
    for _ in range(1000):
        seen += det_of(w.sense(0), 1) is not None
        w.step()
    assert 0.25 < seen / 1000 < 0.35


def test_noise_grows_with_range():
    robots = [RobotSpec(id=0), RobotSpec(id=1, x_m=1.0, y_m=0.0), RobotSpec(id=2, x_m=0.0, y_m=6.0)]
    w = world(robots, ir=IrSensor())
    near, far, near_b, far_b = [], [], [], []
    for _ in range(400):
        s = w.sense(0)
        near.append(det_of(s, 1).range_m)
        far.append(det_of(s, 2).range_m)
        near_b.append(det_of(s, 1).bearing_rad)
        far_b.append(det_of(s, 2).bearing_rad)
        w.step()
    p = IrSensor()
    assert np.mean(near) == pytest.approx(1.0, abs=0.01)
    assert np.mean(far) == pytest.approx(6.0, abs=0.03)
    assert np.std(near) == pytest.approx(p.range_sd_m + p.range_sd_per_m * 1.0, rel=0.15)
    assert np.std(far) == pytest.approx(p.range_sd_m + p.range_sd_per_m * 6.0, rel=0.15)
    assert np.std(far_b) > 2 * np.std(near_b)


def test_dead_and_crashed_robots_do_not_emit():
    w = world([RobotSpec(id=0), RobotSpec(id=1, x_m=2.0), RobotSpec(id=2, x_m=-2.0)])
    w.remove(1, "test")
    s = w.sense_all()
    assert {d.emitter_id for d in s[0].detections} == {2}
    assert s[1].detections == [] and s[1].proximity_m == []


def test_pairs_within_matches_brute_force():
    rng = np.random.default_rng(3)
    xy = rng.uniform(0, 20, (300, 2))
    got = ir_sensor.pairs_within(xy, 3.0)
    d = np.linalg.norm(xy[:, None] - xy[None], axis=-1)
    i, j = np.nonzero(np.triu(d <= 3.0, k=1))
    assert [tuple(p) for p in got.tolist()] == sorted(zip(i.tolist(), j.tolist(), strict=True))


@pytest.mark.parametrize("seed", range(20))
def test_vectorised_detection_matches_a_slow_reference(seed):
    rng = np.random.default_rng(seed)
    n = 15
    xyz = np.column_stack([rng.uniform(-5, 5, (n, 2)), rng.uniform(0, 2, n)])
    yaw = rng.uniform(-np.pi, np.pi, n)
    walls = rng.uniform(-5, 5, (5, 4))
    emitting, observing = rng.random(n) < 0.8, rng.random(n) < 0.8
    p = IrSensor(**{**QUIET_IR.__dict__, "overhead_cone_rad": 0.0})
    f = ir_sensor.detect(xyz, yaw, emitting, observing, walls, p, np.random.default_rng(0))
    ref = []
    for o in range(n):
        for e in range(n):
            if o == e or not observing[o] or not emitting[e]:
                continue
            rng_m, bearing, elevation = ir_sensor.relative(xyz[o], yaw[o], xyz[e])
            visible = not geometry.crossings(xyz[o : o + 1, :2], xyz[e : e + 1, :2], walls).any()
            if rng_m <= p.range_m and visible:
                ref.append((o, e, float(rng_m), float(bearing), float(elevation)))
    got = list(
        zip(
            f.observer.tolist(),
            f.emitter.tolist(),
            f.range_m.tolist(),
            f.bearing_rad.tolist(),
            f.elevation_rad.tolist(),
            strict=True,
        )
    )
    assert [g[:2] for g in got] == [r[:2] for r in ref]
    for g, r in zip(got, ref, strict=True):
        assert g[2:] == pytest.approx(r[2:], abs=1e-9)


# -- the shared channel: 1.5 ms pulses in a 20 ms cycle, 13 slots (ir_sensor.emitting_now) --


def all_pairs_within(xy, range_m):
    return ir_sensor.pairs_within(np.asarray(xy, dtype=float), range_m)


def test_the_paper_sensor_has_thirteen_slots_per_cycle():
    assert IrSensor().slots_per_cycle == 13  # floor(20 ms / 1.5 ms)
    assert IrSensor(pulse_ms=2.0).slots_per_cycle == 10
    assert IrSensor(pulse_ms=20.0).slots_per_cycle == 1
    with pytest.raises(ValueError, match="pulse_ms"):
        IrSensor(pulse_ms=25.0)


def test_a_line_of_fourteen_shares_the_channel_only_where_fourteen_are_in_range():
    # 14 robots 1 m apart, 7 m range: robot k has min(k, 7) + min(13 - k, 7) + 1 robots in
    # range (itself included): 8 at the ends, 13 for robot 5 and 8, 14 for robots 6 and 7 only.
    # 14 > 13 slots: robots 6 and 7 emit every other cycle, 6 at even ticks (6 mod 2 = 0), 7 at odd.
    xy = [(float(k), 0.0) for k in range(14)]
    pairs = all_pairs_within(xy, 7.0)
    on = np.ones(14, dtype=bool)
    for tick in range(4):
        now = ir_sensor.emitting_now(on, pairs, tick, IrSensor())
        expected = [k not in (6, 7) or k % 2 == tick % 2 for k in range(14)]
        assert now.tolist() == expected, tick


def test_a_crowd_of_twenty_seven_takes_three_cycles_nine_at_a_time():
    xy = [(0.3 * (k % 9), 0.3 * (k // 9)) for k in range(27)]  # all within 7 m of each other
    pairs = all_pairs_within(xy, 7.0)
    on = np.ones(27, dtype=bool)
    seen = np.zeros(27, dtype=int)
    for tick in range(3):
        now = ir_sensor.emitting_now(on, pairs, tick, IrSensor())
        assert now.sum() == 9  # ceil(27 / 13) = 3 cycles: robot i in cycle i mod 3
        assert np.flatnonzero(now).tolist() == list(range(tick, 27, 3))
        seen += now
    assert (seen == 1).all()  # each exactly once in three cycles


def test_silent_robots_take_no_slot_and_the_model_can_be_off():
    xy = [(0.3 * k, 0.0) for k in range(14)]
    pairs = all_pairs_within(xy, 7.0)
    on = np.ones(14, dtype=bool)
    on[3] = False  # dead or crashed: 13 left in range, one slot each
    assert ir_sensor.emitting_now(on, pairs, 1, IrSensor()).tolist() == on.tolist()
    on[3] = True
    assert ir_sensor.emitting_now(on, pairs, 1, IrSensor()).sum() == 7  # 14: every other cycle, odd indices
    assert ir_sensor.emitting_now(on, pairs, 1, IrSensor(shared_channel=False)).all()


def test_in_a_crowd_each_robot_sees_each_neighbour_every_other_cycle():
    robots = [RobotSpec(id=k, x_m=0.5 * (k % 5), y_m=0.5 * (k // 5)) for k in range(20)]
    w = world(robots, ir=IrSensor(**{**QUIET_IR.__dict__, "overhead_dropout_p": 0.0}))
    counts = np.zeros((20, 20), dtype=int)
    for _ in range(4):
        for k, s in w.sense_all().items():
            for d in s.detections:
                counts[k, d.emitter_id] += 1
        w.step()
    off_diagonal = ~np.eye(20, dtype=bool)
    assert (counts[off_diagonal] == 2).all()  # 20 in range > 13 slots: seen in 2 cycles of 4


def test_three_robots_see_each_other_every_cycle():
    # the paper's experiment: far fewer robots than slots, the channel changes nothing
    robots = [RobotSpec(id=0), RobotSpec(id=1, x_m=3.0), RobotSpec(id=2, x_m=6.0, state="perched")]
    w = world(robots, ir=IrSensor(**{**QUIET_IR.__dict__, "overhead_dropout_p": 0.0}))
    for _ in range(3):
        assert all(len(s.detections) == 2 for s in w.sense_all().values())
        w.step()
