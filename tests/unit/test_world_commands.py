"""Bad commands are rejected and counted, never reaching the physics; out-of-range ones are clamped."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarmbed.core import wire
from swarmbed.core.scenario import RobotSpec, Room, Scenario
from swarmbed.core.world_params import WorldParams
from swarmbed.world.world import World

ROOM = (((-5.0, -5.0), (5.0, -5.0), (5.0, 5.0), (-5.0, 5.0)),)
ON = wire.CMD_MOTORS_ON


def world() -> World:
    w = World(Scenario(room=Room(polygons=ROOM), robots=(RobotSpec(id=0), RobotSpec(id=1, x_m=2.0)), seed=4))
    w.place(0, 0.0, 0.0, 1.0)
    return w


def cmd(pitch=0.05, roll=0.0, yaw=0.0, thrust=1.0, flags=ON) -> wire.Cmd:
    return wire.Cmd(0, 0, pitch, roll, yaw, thrust, flags, 0)


BAD = [
    cmd(pitch=math.nan),
    cmd(roll=math.inf),
    cmd(yaw=-math.inf),
    cmd(thrust=math.nan),
    cmd(pitch=1e9),
    cmd(thrust=1e9),
    cmd(roll=-1e9),
    cmd(yaw=1e9),
    cmd(flags=-1),
    wire.Cmd(0, 0, None, 0.0, 0.0, 1.0, ON, 0),  # constructed in-process, not decoded: no type check ran
    wire.Cmd(0, 0, "0.1", 0.0, 0.0, 1.0, ON, 0),
]


def test_bad_commands_never_reach_the_physics():
    good = cmd()
    clean, dirty = world(), world()
    for t in range(200):
        clean.apply(0, good)
        dirty.apply(0, good)
        if t % 10 == 5:
            for bad in BAD:
                dirty.apply(0, bad)  # rejected: robot 0 keeps flying its last good command
        clean.step()
        dirty.step()
    assert dirty.digest() == clean.digest()
    events = [e for e in dirty.drain_events() if e.kind == "bad_cmd"]
    assert len(events) == 20 * len(BAD) == dirty.counters["bad_cmd"]
    reasons = {e.detail["reason"] for e in events}
    assert reasons == {"non-finite", "absurd", "not numbers"}
    assert all(e.robots == [0] and e.source == "world" for e in events)
    assert all(math.isfinite(v) for r in dirty.truth().robots for v in (r.x_m, r.y_m, r.z_m, r.vx_ms, r.pitch_rad))


def test_command_for_an_unknown_robot_is_counted():
    w = world()
    w.apply(99, cmd())
    (e,) = w.drain_events()
    assert e.kind == "bad_cmd" and e.detail["reason"] == "unknown robot" and e.robots == [99]


def test_out_of_range_commands_are_clamped_to_the_stabiliser_limits():
    w = world()
    w.place(0, 0.0, 0.0, 0.3)
    a = WorldParams().airframe
    for _ in range(10):
        w.apply(0, cmd(pitch=1.2, roll=-1.5, thrust=5.0))
        w.step()
    r = w.truth().robots[0]
    trim = w.s.trim_rad[0]
    reached = 1.0 - math.exp(-0.2 / a.attitude_tau_s)  # of the clamped set-point after 0.2 s
    assert r.pitch_rad == pytest.approx((a.max_tilt_rad + trim[0]) * reached, rel=1e-6)
    assert r.roll_rad == pytest.approx((-a.max_tilt_rad + trim[1]) * reached, rel=1e-6)
    assert w.s.thrust_frac[0] == pytest.approx(
        a.max_thrust_frac + (1.0 - a.max_thrust_frac) * math.exp(-0.2 / a.thrust_tau_s)
    )
    assert w.counters["clamped_cmd"] == 10 and w.counters["bad_cmd"] == 0
    assert not [e for e in w.drain_events() if e.kind == "bad_cmd"]


def test_a_robot_without_a_new_command_keeps_its_last_one():
    a, b = world(), world()
    for t in range(100):
        a.apply(0, cmd(pitch=0.1))
        if t == 0:
            b.apply(0, cmd(pitch=0.1))
        a.step()
        b.step()
    assert a.digest() == b.digest()


def test_the_body_id_is_not_trusted():
    # the key a command came in on is the identity; the process passes k, the world uses k
    a, b = world(), world()
    for _ in range(20):
        a.apply(0, wire.Cmd(1, 0, 0.1, 0.0, 0.0, 1.0, ON, 0))
        b.apply(0, wire.Cmd(0, 0, 0.1, 0.0, 0.0, 1.0, ON, 0))
        a.step()
        b.step()
    assert a.digest() == b.digest()


def test_numpy_numbers_are_numbers():
    a, b = world(), world()
    for _ in range(20):
        a.apply(0, wire.Cmd(0, 0, np.float64(0.1), np.float32(0.0), 0.0, np.float64(1.0), np.int64(ON), 0))
        b.apply(0, wire.Cmd(0, 0, 0.1, 0.0, 0.0, 1.0, ON, 0))
        a.step()
        b.step()
    assert a.counters["bad_cmd"] == 0
    assert a.digest() == b.digest()


def test_a_failed_controller_s_mark_is_one_event_and_moves_nothing():
    marked, plain = world(), world()
    events = []
    for t in range(60):
        flags = ON | (wire.CMD_CONTROLLER_FAILED if t >= 20 else 0)
        marked.apply(0, cmd(pitch=0.0, thrust=0.95, flags=flags))
        plain.apply(0, cmd(pitch=0.0, thrust=0.95))
        marked.step()
        plain.step()
        events += [e for e in marked.drain_events() if e.kind == "controller_failed"]
        if t == 40:  # robot 0's process dies and comes back: a new controller, which may fail anew
            for w in (marked, plain):
                w.remove(0, "test")
                w.restart(0)
    assert marked.digest() == plain.digest()
    assert [(e.tick, e.robots, e.source) for e in events] == [(20, [0], "world"), (41, [0], "world")]
