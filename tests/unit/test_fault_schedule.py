"""The fault schedule (swarmbed.core.faults) and the summary's account of faults (swarmbed.tools.summary): pure."""

from __future__ import annotations

import argparse
import json
from types import SimpleNamespace

import numpy as np
import pytest

from swarmbed.core import faults, wire
from swarmbed.core.errors import UserError
from swarmbed.core.scenario import Fault, RobotSpec, Scenario, Swarm
from swarmbed.core.schema import ConfigError
from swarmbed.tools import faults as fault_cli
from swarmbed.tools.mcap_read import EventRecord
from swarmbed.tools.summary import fault_report, refilled

BASE = RobotSpec(id=0, role="base")


def swarm(n_explorers: int = 10, seed: int = 1, *fs: Fault) -> Scenario:
    return Scenario(seed=seed, robots=(BASE,), swarm=Swarm(explorers=n_explorers), faults=fs)


# -- targets ---------------------------------------------------------------------------


def test_listed_robots_are_the_targets_sorted_once():
    sc = swarm(5, 1, Fault(time_s=1.0, kind="kill", robots=(4, 2, 4)))
    assert faults.targets(sc, 0) == (2, 4)


def test_a_fraction_is_drawn_from_the_seed_never_the_base_and_rounds_to_a_count():
    sc = swarm(10, 7, Fault(time_s=1.0, kind="kill", fraction=0.3))
    picked = faults.targets(sc, 0)
    assert len(picked) == 3 and 0 not in picked
    assert set(picked) <= set(range(1, 11))
    assert faults.targets(sc, 0) == picked  # the same scenario loses the same robots
    assert faults.targets(swarm(10, 7, Fault(time_s=1.0, kind="kill", fraction=0.3)), 0) == picked


def test_other_seeds_pick_other_robots_and_every_robot_gets_picked_by_some_seed():
    picks = {faults.targets(swarm(10, s, Fault(time_s=1.0, kind="kill", fraction=0.3)), 0) for s in range(40)}
    assert len(picks) > 20
    assert set().union(*picks) == set(range(1, 11))


def test_two_fraction_faults_of_one_scenario_draw_independently():
    f = Fault(time_s=1.0, kind="kill", fraction=0.2)
    sc = swarm(20, 3, f, f, f)
    assert len({faults.targets(sc, i) for i in range(3)}) > 1


def test_a_tiny_fraction_still_hits_one_robot_and_a_whole_one_hits_all_but_the_base():
    assert len(faults.targets(swarm(10, 1, Fault(time_s=0.0, kind="freeze", fraction=0.01)), 0)) == 1
    assert faults.targets(swarm(4, 1, Fault(time_s=0.0, kind="kill", fraction=1.0)), 0) == (1, 2, 3, 4)


def test_a_partition_targets_the_robots_of_its_groups():
    sc = swarm(5, 1, Fault(time_s=1.0, kind="partition", groups=((0, 3), (5, 1))))
    assert faults.targets(sc, 0) == (0, 1, 3, 5)


# -- schedule --------------------------------------------------------------------------


def test_the_schedule_is_in_ticks_in_start_order_with_ends():
    sc = swarm(
        5, 1,
        Fault(time_s=2.0, kind="radio_blackout", robots=(1,), duration_s=0.5),
        Fault(time_s=1.0, kind="restart", robots=(2,)),
        Fault(time_s=1.0, kind="freeze", robots=(3,), duration_s=0.3),
        Fault(time_s=0.5, kind="sensor_failure", robots=(4,)),
    )
    plan = faults.schedule(sc)
    assert [(p.kind, p.tick, p.end_tick) for p in plan] == [
        ("sensor_failure", 25, None),  # for good
        ("restart", 50, 50 + round(faults.RESTART_AFTER_S * 50)),
        ("freeze", 50, None),  # a freeze ends on the wall clock
        ("radio_blackout", 100, 125),
    ]
    assert plan[2].freeze_s == 0.3 and plan[1].freeze_s is None
    assert [p.index for p in faults.schedule(sc, faults.RADIO_KINDS)] == [0]


def test_a_restart_is_down_at_least_one_tick():
    sc = swarm(2, 1, Fault(time_s=1.0, kind="restart", robots=(1,), duration_s=0.001))
    assert faults.schedule(sc)[0].end_tick == 51


@pytest.mark.parametrize(
    ("fault", "says"),
    [
        (Fault(time_s=1.0, kind="kill"), "name the robots"),
        (Fault(time_s=-1.0, kind="kill", robots=(1,)), "time_s = -1.0"),
        (Fault(time_s=1.0, kind="kill", robots=(1,), duration_s=0.0), "duration_s = 0.0"),
        (Fault(time_s=1.0, kind="kill", fraction=1.5), "fraction = 1.5"),
        (Fault(time_s=1.0, kind="area_blackout"), "area_m = [x_min"),
        (Fault(time_s=1.0, kind="area_blackout", area_m=(3.0, 0.0, 1.0, 1.0)), "min <= max"),
        (Fault(time_s=1.0, kind="partition"), "name the groups"),
        (Fault(time_s=1.0, kind="partition", groups=((1, 2), (2, 3))), "one group only"),
        (Fault(time_s=1.0, kind="partition", groups=((1, 99),)), "unknown robots [99]"),
        (Fault(time_s=1.0, kind="battery_drain", robots=(1,), battery_frac=2.0), "battery_frac = 2.0"),
    ],
)
def test_a_bad_fault_says_which_entry_and_how_to_fix_it(fault, says):
    with pytest.raises(ConfigError, match="#2") as err:
        faults.schedule(swarm(3, 1, Fault(time_s=0.0, kind="kill", robots=(1,)), fault))
    assert says in str(err.value)


def test_the_event_detail_has_one_shape_for_every_owner():
    d = faults.detail("partition", live=True, end_tick=None, control_id="ab12", groups="[[0], [1]]", sensor=None)
    assert d == {"fault": "partition", "active": 1, "live": 1, "index": -1, "end_tick": -1,
                 "control_id": "ab12", "groups": "[[0], [1]]"}
    wire.encode(wire.Event(0, 0.0, "radio", "fault", [0, 1], d))  # fits the wire's detail type


# -- the live order --------------------------------------------------------------------


def _args(kind: str, *options: str) -> argparse.Namespace:
    """`swarmbed fault KIND OPTIONS... --run x`, parsed by the verb's own parser."""
    p = argparse.ArgumentParser()
    fault_cli.add_arguments(p)
    return p.parse_args([kind, *options, "--run", "x", "--wait", "0"])


def test_a_live_order_carries_an_id_and_what_its_owner_needs():
    c = fault_cli.control_message(_args("partition", "--groups", "0,1/2", "--duration", "2"))
    assert c.robots == [0, 1, 2] and faults.control_groups(c) == [[0, 1], [2]]
    assert faults.control_duration_ticks(c) == 100 and len(str(c.params["id"])) == 8
    a = fault_cli.control_message(_args("area_blackout", "--area", "0,1,2,3"))
    assert faults.control_area(a) == (0.0, 1.0, 2.0, 3.0) and faults.control_duration_ticks(a) is None
    s = fault_cli.control_message(_args("sensor_failure", "--robots", "4", "--sensor", "ir", "--corrupt"))
    assert (s.params["sensor"], s.params["corrupt"], s.params["active"]) == ("ir", 1, 1)
    assert wire.decode(wire.encode(s), wire.Control) == s
    assert fault_cli.control_message(_args("kill", "--robots", "1")).params["id"] != fault_cli.control_message(
        _args("kill", "--robots", "1")).params["id"]


@pytest.mark.parametrize(
    ("kind", "options", "says"),
    [
        ("kill", [], "--robots"),
        ("area_blackout", [], "--area x_min"),
        ("partition", [], "--groups"),
        ("battery_drain", ["--robots", "1", "--battery-frac", "3"], "0..1"),
        ("radio_blackout", ["--robots", "1", "--duration", "-1"], "> 0"),
    ],
)
def test_a_bad_live_order_is_refused_before_it_is_sent(kind, options, says):
    with pytest.raises(UserError, match=says):
        fault_cli.control_message(_args(kind, *options))


@pytest.mark.parametrize(
    ("kind", "options"),
    [
        ("area_blackout", ["--area", "1,2"]),
        ("area_blackout", ["--area", "3,0,1,1"]),
        ("freeze", ["--robots", "a,b"]),
        ("partition", ["--groups", "0,1/1,2"]),
    ],
)
def test_a_malformed_option_is_an_argparse_error(kind, options):
    with pytest.raises(SystemExit) as e:
        _args(kind, *options)
    assert e.value.code == 2


@pytest.mark.parametrize(
    ("kind", "duration", "now", "later"),
    [
        ("kill", None, ("kill",), None),
        ("kill", 2.0, ("kill",), None),  # a kill is for good
        ("freeze", None, ("freeze",), None),  # until a thaw
        ("freeze", 1.5, ("freeze",), "thaw"),
        ("thaw", None, ("thaw",), None),
        ("restart", None, ("kill", "respawn"), None),  # back at once
        ("restart", 1.0, ("kill",), "respawn"),  # down for 1 s of wall time
    ],
)
def test_a_live_process_fault_is_done_now_and_undone_after_its_duration(kind, duration, now, later):
    """The steps either launcher (processes, containers) takes for `swarmbed fault KIND`."""
    c = fault_cli.control_message(_args(kind, "--robots", "3,4", *(["--duration", str(duration)] if duration else [])))
    f = fault_cli.LiveProcessFault.of(wire.decode(wire.encode(c), wire.Control))
    assert (f.robots, f.now, f.later, f.duration_s) == ((3, 4), now, later, duration)
    start = faults.detail(kind, **f.start_detail())
    assert start["live"] == 1 and start["active"] == int(kind != "thaw") and start["control_id"] == c.params["id"]
    assert start.get("duration_s") == duration
    end = faults.detail(kind, **f.end_detail())
    assert (end["active"], end["live"], end["control_id"]) == (0, 1, c.params["id"])


def test_only_process_faults_are_the_launchers():
    with pytest.raises(ValueError, match="not a process fault"):
        fault_cli.LiveProcessFault.of(fault_cli.control_message(_args("radio_blackout", "--robots", "1")))


# -- the summary: faults, losses, restarts, holes ----------------------------------------


def _track(ticks, states, x, y):
    return SimpleNamespace(tick=np.asarray(ticks), state=np.asarray(states, dtype=np.int8),
                           x_m=np.asarray(x, dtype=float), y_m=np.asarray(y, dtype=float))


def _ev(tick, source, kind, robots, **detail):
    return EventRecord(tick, tick, tick / 50, source, kind, list(robots), detail)


S = wire.RobotState


def test_a_hole_is_refilled_by_the_first_perch_near_it_after_the_loss():
    holes = [{"robot": 1, "lost_s": 10.0, "x_m": 4.0, "y_m": 0.0}, {"robot": 2, "lost_s": 12.0, "x_m": 8.0, "y_m": 0.0}]
    perches = [(5.0, 7, 4.0, 0.0),  # before the loss: not a refill
               (20.0, 8, 5.5, 0.5),  # 1.58 m away: refills robot 1's hole
               (15.0, 9, 6.05, 1.0),  # 2.2 m and more from both: too far
               (30.0, 10, 4.2, 0.0)]  # robot 1's hole is already refilled; robot 2's is 3.8 m off
    out = refilled(holes, perches, radius_m=2.0)
    assert [(h["robot"], h["refilled_by"], h["time_to_refill_s"]) for h in out] == [(1, 8, 10.0), (2, None, None)]


def test_one_perch_fills_one_hole_the_earliest_lost_first():
    holes = [{"robot": 2, "lost_s": 6.0, "x_m": 1.0, "y_m": 0.0}, {"robot": 1, "lost_s": 5.0, "x_m": 0.0, "y_m": 0.0}]
    out = refilled(holes, [(9.0, 5, 0.5, 0.0)], radius_m=1.0)
    assert [(h["robot"], h["refilled_by"]) for h in out] == [(1, 5), (2, None)]


def test_the_fault_report_counts_from_the_log():
    sc = Scenario(robots=(BASE, RobotSpec(id=1, role="beacon", state="perched"), RobotSpec(id=2), RobotSpec(id=3)))
    run = SimpleNamespace(
        truth={
            0: _track([0, 1, 2, 3], [S.LANDED] * 4, [0.0] * 4, [0.0] * 4),
            1: _track([0, 1, 2, 3], [S.PERCHED, S.PERCHED, S.DEAD, S.DEAD], [4.0] * 4, [1.0] * 4),
            2: _track([0, 1, 2, 3], [S.FLYING, S.FLYING, S.DEAD, S.LANDED], [1.0] * 4, [0.0] * 4),
            3: _track([0, 1, 2, 3], [S.FLYING] * 4, [2.0] * 4, [0.0] * 4),
        },
        events=[
            _ev(2, "launcher", "fault", [1, 2], fault="kill", active=1, live=0),
            _ev(2, "world", "robot_lost", [1], reason="fault: kill"),
            _ev(2, "world", "robot_lost", [2], reason="fault: restart"),
            _ev(3, "world", "rejoined", [2], reason="restarted"),
            _ev(3, "world", "rejoined", [3], reason="answered again"),
            _ev(3, "radio", "fault", [], fault="area_blackout", active=1, live=1),
            _ev(4, "radio", "fault", [], fault="area_blackout", active=0, live=1),
            _ev(100, "world", "perched", [3], x_m=4.5, y_m=1.0),
        ],
    )
    r = fault_report(run, sc)
    assert r["faults_injected"] == {"total": 2, "by_kind": {"area_blackout": 1, "kill": 1}}
    assert len(r["faults"]) == 3 and r["faults"][0]["robots"] == [1, 2] and r["faults"][0]["source"] == "launcher"
    assert [e["robots"] for e in r["robots_lost_events"]] == [[1], [2]]
    assert r["robots_restarted"] == {"2": 1}  # robot 3 was hung, not restarted
    # robot 1 was perched when lost: a hole; robot 2 was flying: none
    assert [(h["robot"], h["x_m"], h["refilled_by"]) for h in r["holes"]] == [(1, 4.0, 3)]
    assert r["holes_refilled"] == 1 and r["time_to_refill_s"] == {"mean": 1.96, "max": 1.96}
    assert r["refill_radius_m"] == sc.agent.swarm.beacon_spacing_m / 2
    json.dumps(r)


def test_no_faults_no_holes():
    r = fault_report(SimpleNamespace(truth={}, events=[]), Scenario())
    assert r["faults_injected"]["total"] == 0 and r["holes_refilled"] == 0 and r["time_to_refill_s"] is None


def test_pop_due_takes_out_what_is_due_and_leaves_the_rest_in_order():
    def step(due, action):
        return fault_cli.Later(due, action, [1], "freeze" if action == "thaw" else "restart", {})

    later = [step(3.0, "thaw"), step(1.0, "respawn"), step(2.0, "thaw"), step(5.0, "respawn")]
    assert fault_cli.pop_due(later, 2.0) == [step(1.0, "respawn"), step(2.0, "thaw")]
    assert later == [step(3.0, "thaw"), step(5.0, "respawn")]
    assert fault_cli.pop_due(later, 0.5) == [] and len(later) == 2


def test_a_live_freeze_thaws_later_and_a_live_kill_has_nothing_later():
    freeze = fault_cli.LiveProcessFault("freeze", (2, 3), "c1", 1.5)
    assert freeze.later_step([3], 10.0) == fault_cli.Later(11.5, "thaw", [3], "freeze", freeze.end_detail())
    assert fault_cli.LiveProcessFault("kill", (2,), "c2", None).later_step([2], 10.0) is None
    assert fault_cli.LiveProcessFault("restart", (2,), "c3", None).later_step([2], 10.0) is None  # back at once
