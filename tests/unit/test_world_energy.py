"""Batteries: drain by state, empty means a forced landing, energy reported per robot."""

from __future__ import annotations

import numpy as np
import pytest

from swarmbed.core import wire
from swarmbed.core.scenario import RobotSpec, Room, Scenario
from swarmbed.core.world_params import Battery, Drift, WorldParams
from swarmbed.world.energy import Batteries, power_w
from swarmbed.world.world import World

CALM = Drift(imbalance_tilt_sd_rad=0.0, turbulence_accel_sd_ms2=0.0, turbulence_vertical_accel_sd_ms2=0.0)
ROOM = (((-5.0, -5.0), (5.0, -5.0), (5.0, 5.0), (-5.0, 5.0)),)
S = wire.RobotState
HOVER = wire.Cmd(0, 0, 0.0, 0.0, 0.0, 1.0, wire.CMD_MOTORS_ON, 0)


def world(robots, battery: Battery | None = None) -> World:
    battery = battery or Battery()
    return World(
        Scenario(room=Room(polygons=ROOM), robots=tuple(robots), world=WorldParams(drift=CALM, battery=battery))
    )


def test_power_by_state():
    p = Battery()
    st = np.array([S.LANDED, S.FLYING, S.PERCHED, S.CRASHED, S.DEAD, S.LANDED], dtype=np.int8)
    thrust = np.array([0.0, 1.0, 0.0, 0.0, 0.0, 1.0])
    assert power_w(st, thrust, p).tolist() == pytest.approx(
        [p.landed_w, p.landed_w + p.flying_w, p.perched_w, 0.0, 0.0, p.landed_w + p.flying_w]
    )
    assert power_w(st[1:2], np.array([1.2]), p)[0] == pytest.approx(p.landed_w + p.flying_w * 1.2**1.5)


def test_batteries_report_the_tick_they_run_empty():
    b = Batteries(2, Battery(capacity_j=10.0, flying_w=100.0, landed_w=0.0))
    st = np.array([S.FLYING, S.LANDED], dtype=np.int8)
    thrust = np.array([1.0, 0.0])  # the landed one has its motors off: it draws landed_w = 0
    assert b.drain(st, thrust, 0.05).tolist() == []
    assert b.drain(st, thrust, 0.05).tolist() == [0]  # 10 J spent
    assert b.drain(st, thrust, 0.05).tolist() == []  # reported once
    assert b.frac.tolist() == [0.0, 1.0]


def test_flying_costs_and_perching_saves():
    w = world([RobotSpec(id=0), RobotSpec(id=1, x_m=2.0, state="perched")])
    w.place(0, 0.0, 0.0, 1.0)
    for _ in range(500):  # 10 s
        w.apply(0, HOVER)
        w.step()
    rep = w.energy_report()
    p = Battery()
    assert rep[0]["energy_j"] == pytest.approx(10.0 * (p.flying_w + p.landed_w), rel=1e-6)
    assert rep[1]["energy_j"] == pytest.approx(10.0 * p.perched_w, rel=1e-6)
    assert rep[0]["flight_time_s"] == pytest.approx(10.0) and rep[1]["flight_time_s"] == 0.0
    assert rep[0]["state"] == "flying" and rep[1]["state"] == "perched"
    assert w.truth().robots[0].battery_frac == pytest.approx(1.0 - rep[0]["energy_j"] / p.capacity_j)


def test_empty_battery_forces_a_landing_and_keeps_it_down():
    w = world([RobotSpec(id=0)])
    w.place(0, 0.0, 0.0, 1.5)
    w.apply(0, HOVER)
    w.step()
    w.set_battery(0, 0.0)
    ev = w.drain_events()
    assert [e.kind for e in ev] == ["battery_empty"]
    kinds = []
    for _ in range(300):
        w.apply(0, wire.Cmd(0, 0, 0.2, 0.0, 0.0, 1.5, wire.CMD_MOTORS_ON, 0))  # it asks to climb and go: ignored
        w.step()
        kinds += [e.kind for e in w.drain_events()]
    assert kinds == ["landed"]
    r = w.truth().robots[0]
    assert r.state == S.LANDED and r.battery_frac == 0.0
    assert abs(r.x_m) < 1e-9  # level descent
    w.set_battery(0, 0.5)  # a fresh battery: it may fly again
    for _ in range(50):
        w.apply(0, wire.Cmd(0, 0, 0.0, 0.0, 0.0, 1.3, wire.CMD_MOTORS_ON, 0))
        w.step()
    assert w.truth().robots[0].state == S.FLYING


def test_battery_runs_out_in_flight():
    w = world([RobotSpec(id=0)], battery=Battery(capacity_j=300.0))  # ≈ 5 s of hover
    w.place(0, 0.0, 0.0, 1.0)
    kinds = []
    for _ in range(600):
        w.apply(0, HOVER)
        w.step()
        kinds += [(w.tick, e.kind) for e in w.drain_events()]
    assert [k for _, k in kinds] == ["battery_empty", "landed"]
    assert kinds[0][0] == pytest.approx(300.0 / 60.8 * 50, abs=2)
