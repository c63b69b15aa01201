"""Floor, ceiling, perching and crashes (contact.py through the World)."""

from __future__ import annotations

import numpy as np
import pytest

from swarmbed.core import wire
from swarmbed.core.scenario import RobotSpec, Room, Scenario
from swarmbed.core.world_params import Contact, Drift, WorldParams
from swarmbed.world import contact
from swarmbed.world.world import World

CALM = Drift(imbalance_tilt_sd_rad=0.0, turbulence_accel_sd_ms2=0.0, turbulence_vertical_accel_sd_ms2=0.0)
ROOM = (((-2.0, -4.0), (12.0, -4.0), (12.0, 4.0), (-2.0, 4.0)),)
TOP = 2.5 - 0.566
ON = wire.CMD_MOTORS_ON
S = wire.RobotState


def world(robots, perch_areas=(), walls=(), **params) -> World:
    params.setdefault("drift", CALM)
    room = Room(polygons=ROOM, perch_areas=tuple(perch_areas), walls=tuple(walls))
    return World(Scenario(room=room, robots=tuple(robots), world=WorldParams(**params)))


def cmd(k, pitch=0.0, roll=0.0, thrust=1.0, flags=ON) -> wire.Cmd:
    return wire.Cmd(k, 0, pitch, roll, 0.0, thrust, flags, 0)


def run(w: World, ticks: int, cmds: dict[int, wire.Cmd]) -> list[wire.Event]:
    events = []
    for _ in range(ticks):
        for k, c in cmds.items():
            w.apply(k, c)
        w.step()
        events += w.drain_events()
    return events


def state(w: World, k: int) -> int:
    return w.truth().robots[w.ids.index(k)].state


def test_in_areas():
    xy = np.array([[0.0, 0.0], [5.0, 0.5], [9.0, 9.0]])
    assert contact.in_areas(xy, ((4.0, -1.0, 6.0, 1.0),)).tolist() == [False, True, False]
    assert contact.in_areas(xy, ((4.0, -1.0, 6.0, 1.0), (8.0, 8.0, 10.0, 10.0))).tolist() == [False, True, True]
    assert contact.in_areas(xy, ()).all()


def test_perching_only_where_the_ceiling_allows_it():
    w = world([RobotSpec(id=0), RobotSpec(id=1, x_m=1.0)], perch_areas=[(4.0, -1.0, 6.0, 1.0)])
    w.place(0, 5.0, 0.0, 1.5)  # under the perch area
    w.place(1, 1.0, 0.0, 1.5)  # under plain ceiling
    ev = run(w, 300, {0: cmd(0, thrust=1.03), 1: cmd(1, thrust=1.03)})  # climbs at ≈ 0.37 m/s
    perched = [e for e in ev if e.kind == "perched"]
    assert [e.robots for e in perched] == [[0]]
    assert perched[0].detail["x_m"] == pytest.approx(5.0)
    assert state(w, 0) == S.PERCHED and state(w, 1) == S.FLYING
    t = w.truth().robots
    assert t[0].z_m == pytest.approx(TOP) and t[0].vz_ms == 0.0
    assert t[1].z_m == pytest.approx(TOP, abs=0.01)  # pressed under the ceiling, not attached
    assert not [e for e in ev if e.kind == "crash"]


def test_perched_robot_is_fixed_with_motors_off():
    w = world([RobotSpec(id=0)])
    w.place(0, 5.0, 0.0, 1.7)
    run(w, 100, {0: cmd(0, thrust=1.03)})
    assert state(w, 0) == S.PERCHED
    e0 = w.energy_report()[0]["energy_j"]
    run(w, 100, {0: cmd(0, pitch=0.3, thrust=1.5)})  # commands do nothing until it releases
    r = w.truth().robots[0]
    assert (r.x_m, r.y_m, r.z_m) == pytest.approx((5.0, 0.0, TOP))
    assert w.energy_report()[0]["energy_j"] - e0 == pytest.approx(2.0 * WorldParams().battery.perched_w)


def test_too_fast_into_the_ceiling_is_a_crash_and_the_wreck_falls():
    w = world([RobotSpec(id=0)])
    w.place(0, 5.0, 0.0, 0.3)
    ev = run(w, 200, {0: cmd(0, thrust=1.8)})
    crash = [e for e in ev if e.kind == "crash"]
    assert len(crash) == 1 and crash[0].detail["into"] == "ceiling"
    assert crash[0].detail["speed_ms"] > Contact().ceiling_crash_speed_ms
    r = w.truth().robots[0]
    assert r.state == S.CRASHED and r.z_m == 0.0  # it fell and lies on the floor
    assert w.sense(0).flags & wire.FLAG_CRASHED


def test_release_and_rearm():
    w = world([RobotSpec(id=0, x_m=5.0, state="perched")])
    ev = run(w, 20, {0: cmd(0, flags=ON | wire.CMD_RELEASE)})
    assert [e.kind for e in ev] == ["released"]
    ev = run(w, 100, {0: cmd(0, thrust=1.03)})  # straight back up, from 1 cm under: not armed yet
    assert state(w, 0) == S.FLYING and not ev
    run(w, 100, {0: cmd(0, thrust=0.97)})  # down well below the re-arm distance
    assert w.truth().robots[0].z_m < TOP - Contact().perch_rearm_m
    ev = run(w, 200, {0: cmd(0, thrust=1.03)})
    assert [e.kind for e in ev] == ["perched"]


def test_release_flag_holds_a_robot_off_the_ceiling():
    w = world([RobotSpec(id=0)])
    w.place(0, 5.0, 0.0, 1.7)
    ev = run(w, 150, {0: cmd(0, thrust=1.03, flags=ON | wire.CMD_RELEASE)})
    assert state(w, 0) == S.FLYING and not [e for e in ev if e.kind == "perched"]


def test_landing_and_take_off():
    w = world([RobotSpec(id=0)])
    w.place(0, 5.0, 0.0, 1.0)
    ev = run(w, 200, {0: cmd(0, thrust=0.95)})  # ≈ 0.6 m/s down
    assert [e.kind for e in ev] == ["landed"]
    assert state(w, 0) == S.LANDED and w.truth().robots[0].z_m == 0.0
    ev = run(w, 50, {0: cmd(0, thrust=1.0)})  # hover thrust does not lift it off
    assert not ev and state(w, 0) == S.LANDED
    ev = run(w, 50, {0: cmd(0, thrust=1.3)})
    assert [e.kind for e in ev] == ["took_off"]
    assert w.truth().robots[0].z_m > 0.1


def test_a_gusty_take_off_is_one_take_off_not_a_flicker_of_landings():
    gusty = Drift(imbalance_tilt_sd_rad=0.0, turbulence_accel_sd_ms2=0.0, turbulence_vertical_accel_sd_ms2=4.0)
    w = world([RobotSpec(id=0)], drift=gusty)
    ev = run(w, 60, {0: cmd(0, thrust=1.01)})  # barely above hover: gusts press it back
    assert [e.kind for e in ev] == ["took_off"] and state(w, 0) == S.FLYING
    ev = run(w, 200, {0: cmd(0, thrust=0.95)})  # up and away, it lands again as before
    assert [e.kind for e in ev] == ["landed"] and state(w, 0) == S.LANDED


def test_a_take_off_given_up_before_lift_off_lands():
    w = world([RobotSpec(id=0)])
    ev = run(w, 6, {0: cmd(0, thrust=1.3)})  # thrust passes hover in the 4th tick
    assert [e.kind for e in ev] == ["took_off"] and not w.lifted[0]
    ev += run(w, 5, {0: cmd(0, thrust=0.5)})
    assert [e.kind for e in ev] == ["took_off", "landed"] and state(w, 0) == S.LANDED


def test_motors_off_in_flight_is_a_floor_crash():
    w = world([RobotSpec(id=0)])
    w.place(0, 5.0, 0.0, 1.8)
    ev = run(w, 100, {0: cmd(0, thrust=0.0, flags=0)})
    crash = [e for e in ev if e.kind == "crash"]
    assert len(crash) == 1 and crash[0].detail["into"] == "floor"
    assert crash[0].detail["speed_ms"] > Contact().floor_crash_speed_ms
    assert state(w, 0) == S.CRASHED


def test_crash_on_a_fast_wall_hit():
    w = world([RobotSpec(id=0)], walls=[(8.0, -4.0, 8.0, 4.0)])
    w.place(0, -1.0, 0.0, 1.0)
    ev = run(w, 300, {0: cmd(0, pitch=0.35)})
    crash = [e for e in ev if e.kind == "crash"]
    assert len(crash) == 1 and crash[0].detail["into"] == "wall" and crash[0].robots == [0]
    assert crash[0].detail["speed_ms"] > Contact().crash_speed_ms
    r = w.truth().robots[0]
    assert r.state == S.CRASHED and r.z_m == 0.0 and r.x_m < 8.0
    assert w.counters["ignored_cmd"] > 0  # a wreck takes no more commands


def test_slow_wall_touch_is_a_bump():
    w = world([RobotSpec(id=0)], walls=[(8.0, -4.0, 8.0, 4.0)])
    w.place(0, 6.5, 0.0, 1.0)
    ev = run(w, 300, {0: cmd(0, pitch=0.04)})
    assert not ev
    r = w.truth().robots[0]
    assert r.state == S.FLYING and r.x_m == pytest.approx(8.0 - 0.01 - 0.25, abs=0.01)


def test_head_on_collision_wrecks_both():
    w = world([RobotSpec(id=0), RobotSpec(id=1, x_m=9.0)])
    w.place(0, -1.0, 0.0, 1.0)
    w.place(1, 11.0, 0.0, 1.0, yaw_rad=np.pi)
    ev = run(w, 200, {0: cmd(0, pitch=0.3), 1: cmd(1, pitch=0.3)})
    crash = [e for e in ev if e.kind == "crash"]
    assert len(crash) == 1 and crash[0].robots == [0, 1] and crash[0].detail["into"] == "robot"
    assert state(w, 0) == S.CRASHED and state(w, 1) == S.CRASHED
