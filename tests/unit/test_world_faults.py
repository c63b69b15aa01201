"""Robots whose process dies or comes back, sensor failures, positions for the radio."""

from __future__ import annotations

import numpy as np
import pytest

from swarmbed.core import wire
from swarmbed.core.scenario import RobotSpec, Room, Scenario
from swarmbed.core.world_params import Drift, WorldParams
from swarmbed.world.world import World

CALM = Drift(imbalance_tilt_sd_rad=0.0, turbulence_accel_sd_ms2=0.0, turbulence_vertical_accel_sd_ms2=0.0)
ROOM = (((-5.0, -5.0), (5.0, -5.0), (5.0, 5.0), (-5.0, 5.0)),)
S = wire.RobotState
HOVER = wire.Cmd(0, 0, 0.0, 0.0, 0.0, 1.0, wire.CMD_MOTORS_ON, 0)


def world() -> World:
    robots = (RobotSpec(id=0), RobotSpec(id=1, x_m=2.0, state="perched"), RobotSpec(id=2, x_m=-2.0))
    return World(Scenario(room=Room(polygons=ROOM), robots=robots, world=WorldParams(drift=CALM)))


def steps(w: World, n: int) -> list[str]:
    kinds = []
    for _ in range(n):
        w.step()
        kinds += [e.kind for e in w.drain_events()]
    return kinds


def test_a_flying_robot_whose_process_dies_falls_and_comes_back_landed():
    w = world()
    w.place(0, 1.0, 1.0, 1.5)
    w.apply(0, HOVER)
    w.step()
    w.remove(0, "process gone")
    kinds = steps(w, 100)
    assert "crash" not in kinds  # a dead robot is not a crash event, it is already out
    r = w.truth().robots[0]
    assert r.state == S.DEAD and r.z_m == 0.0 and (r.x_m, r.y_m) == pytest.approx((1.0, 1.0))
    w.apply(0, HOVER)  # the process shell would not pass it on; if it does, it is ignored
    assert w.counters["ignored_cmd"] == 1
    w.restart(0)
    w.restart(0)  # idempotent
    r = w.truth().robots[0]
    assert r.state == S.LANDED and (r.x_m, r.y_m, r.z_m) == pytest.approx((1.0, 1.0, 0.0))
    w.apply(0, wire.Cmd(0, 0, 0.0, 0.0, 0.0, 1.3, wire.CMD_MOTORS_ON, 0))
    assert "took_off" in steps(w, 20)


def test_a_perched_robot_whose_process_dies_stays_and_comes_back_perched():
    w = world()
    w.remove(1, "killed")
    steps(w, 50)
    r = w.truth().robots[1]
    assert r.state == S.DEAD and r.z_m == pytest.approx(2.5 - 0.566)
    assert [d.emitter_id for d in w.sense(0).detections] == [2]  # a dead robot's sensor emits nothing
    w.restart(1)
    assert w.truth().robots[1].state == S.PERCHED
    assert 1 in [d.emitter_id for d in w.sense(0).detections]


def test_restart_of_a_live_robot_does_nothing():
    w = world()
    w.place(0, 0.0, 0.0, 1.0)
    before = w.truth()
    w.restart(0)
    assert w.truth() == before


def test_sensor_failures_stop_corrupt_and_repair():
    w = world()
    s = w.sense(0)
    assert s.detections and len(s.proximity_m) == 8 and s.flags == wire.FLAG_LANDED
    w.set_sensor_failure(0, "ir", corrupt=False, active=True)
    s = w.sense(0)
    assert s.detections == [] and len(s.proximity_m) == 8
    assert s.flags & wire.FLAG_IR_FAILED and not s.flags & wire.FLAG_PROX_FAILED
    w.set_sensor_failure(0, "proximity", corrupt=False, active=True)
    s = w.sense(0)
    assert s.proximity_m == [] and s.flags & wire.FLAG_PROX_FAILED
    w.set_sensor_failure(0, "all", corrupt=False, active=False)
    s = w.sense(0)
    assert s.detections and len(s.proximity_m) == 8 and s.flags == wire.FLAG_LANDED
    # corrupt: the readings are there, and wrong
    truth = {d.emitter_id: d.range_m for d in w.sense(0).detections}
    w.set_sensor_failure(0, "all", corrupt=True, active=True)
    errs, prox = [], []
    for _ in range(50):
        s = w.sense(0)
        assert s.flags & wire.FLAG_IR_FAILED and s.flags & wire.FLAG_PROX_FAILED
        errs += [abs(d.range_m - truth[d.emitter_id]) for d in s.detections]
        prox.append(s.proximity_m)
        w.step()
    assert np.mean(errs) > 0.5
    assert np.std(np.array(prox)[:, 0]) > 0.3
    assert len(w.sense(2).detections) == 2  # only robot 0 is affected


def test_unknown_sensor_and_robot_are_errors_that_say_what_is_expected():
    w = world()
    with pytest.raises(ValueError, match="ir, proximity, all"):
        w.set_sensor_failure(0, "camera", corrupt=False, active=True)
    with pytest.raises(KeyError, match="ids"):
        w.set_battery(42, 0.5)


def test_positions_for_the_radio():
    w = world()
    ids, xyz = w.positions()
    assert ids.tolist() == [0, 1, 2]
    assert np.allclose(xyz, [[0.0, 0.0, 0.0], [2.0, 0.0, 2.5 - 0.566], [-2.0, 0.0, 0.0]])
