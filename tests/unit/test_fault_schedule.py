"""The fault schedule (swarmbed.core.faults) and the summary's account of faults (swarmbed.tools.summary): pure."""

from __future__ import annotations

import argparse
import json
import time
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
        5,
        1,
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
    assert d == {
        "fault": "partition",
        "active": 1,
        "live": 1,
        "index": -1,
        "end_tick": -1,
        "control_id": "ab12",
        "groups": "[[0], [1]]",
    }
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
    assert (
        fault_cli.control_message(_args("kill", "--robots", "1")).params["id"]
        != fault_cli.control_message(_args("kill", "--robots", "1")).params["id"]
    )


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
    return SimpleNamespace(
        tick=np.asarray(ticks),
        state=np.asarray(states, dtype=np.int8),
        x_m=np.asarray(x, dtype=float),
        y_m=np.asarray(y, dtype=float),
    )


def _ev(tick, source, kind, robots, **detail):
    return EventRecord(tick, tick, tick / 50, source, kind, list(robots), detail)


S = wire.RobotState


def test_a_hole_is_refilled_by_the_first_perch_near_it_after_the_loss():
    holes = [{"robot": 1, "lost_s": 10.0, "x_m": 4.0, "y_m": 0.0}, {"robot": 2, "lost_s": 12.0, "x_m": 8.0, "y_m": 0.0}]
    perches = [
        (5.0, 7, 4.0, 0.0),  # before the loss: not a refill
        (20.0, 8, 5.5, 0.5),  # 1.58 m away: refills robot 1's hole
        (15.0, 9, 6.05, 1.0),  # 2.2 m and more from both: too far
        (30.0, 10, 4.2, 0.0),
    ]  # robot 1's hole is already refilled; robot 2's is 3.8 m off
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


# -- the fault runner, on real processes ---------------------------------------------------


class Recorded:
    """`launcher.ProcessRobots` over `sleep` processes, each call it gets written down."""

    def __init__(self, tmp_path, ids, argv=("sleep", "60")):
        import subprocess

        from swarmbed.tools.launcher import Child, ProcessRobots

        self.children: dict = {}

        def spawn(name):
            c = self.children.get(name) or Child(name, list(argv), tmp_path / f"{name}.log")
            self.children[name] = c
            c.popen = subprocess.Popen(c.argv)
            return c

        for k in ids:
            spawn(f"robot-{k}")
        self.robots = ProcessRobots(self.children, spawn, {})
        self.calls: list[tuple[str, list[int]]] = []

    def __getattr__(self, action):  # kill, freeze, thaw, respawn
        def call(robots):
            self.calls.append((action, list(robots)))
            return getattr(self.robots, action)(robots)

        return call

    def proc(self, k):
        return self.children[f"robot-{k}"].popen

    def stopped(self, k, want: bool, timeout_s: float = 5.0) -> bool:
        """Whether robot k's process is stopped (SIGSTOP) as `want`, within `timeout_s`: the
        kernel stops or resumes a process when it next runs, not when the signal is sent."""
        import psutil

        p = psutil.Process(self.proc(k).pid)
        deadline = time.monotonic() + timeout_s
        while (p.status() == psutil.STATUS_STOPPED) != want and time.monotonic() < deadline:
            time.sleep(0.01)  # polling the kernel's view of the process
        return (p.status() == psutil.STATUS_STOPPED) == want

    def stop(self):
        for c in self.children.values():
            if c.alive:
                c.popen.kill()
                c.popen.wait()


class Log:
    """What the runner publishes, waited on."""

    def __init__(self):
        import threading

        self.events: list[wire.Event] = []
        self.cv = threading.Condition()

    def __call__(self, ev):
        with self.cv:
            self.events.append(ev)
            self.cv.notify_all()

    def wait(self, n, timeout_s=10.0):
        with self.cv:
            assert self.cv.wait_for(lambda: len(self.events) >= n, timeout_s), self.events
        return [(e.detail["fault"], e.tick, e.robots, e.detail["active"]) for e in self.events]


@pytest.fixture
def robots(tmp_path):
    r = Recorded(tmp_path, (1, 2, 3, 4))
    yield r
    r.stop()


def _live(kind, robots, duration=None, cid="c"):
    params = {"id": cid} | ({} if duration is None else {"duration_s": duration})
    return wire.Control(kind, list(robots), params)


def test_the_runner_does_the_schedule_at_its_ticks_and_thaws_on_the_wall_clock(robots):
    sc = swarm(
        4,
        1,
        Fault(time_s=0.1, kind="freeze", robots=(2,), duration_s=0.3),
        Fault(time_s=0.2, kind="kill", robots=(1,)),
        Fault(time_s=0.4, kind="restart", robots=(3,), duration_s=1.0),
    )
    log = Log()
    runner = fault_cli.FaultRunner(robots, faults.schedule(sc, fault_cli.SCHEDULED_KINDS), log).start()
    old3 = robots.proc(3).pid
    try:
        runner.on_clock(4)  # before any
        runner.on_clock(10)  # the freeze (tick 5) and the kill (tick 10), in their order
        t0 = time.monotonic()
        assert log.wait(2) == [("freeze", 5, [2], 1), ("kill", 10, [1], 1)]
        assert robots.stopped(2, True) and robots.proc(1).poll() == -9
        assert log.wait(3)[2] == ("freeze", 10, [2], 0)  # thawed, at the last tick seen
        assert 0.25 < time.monotonic() - t0 < 5.0 and robots.stopped(2, False)
        runner.on_clock(20)
        assert log.wait(4)[3] == ("restart", 20, [3], 1)
        assert robots.proc(3).pid != old3 and robots.proc(3).poll() is None  # a new process, now
    finally:
        done = runner.close()
    assert robots.calls == [("freeze", [2]), ("kill", [1]), ("thaw", [2]), ("kill", [3]), ("respawn", [3])]
    assert [(d["action"], d["tick"], d["live"], d.get("active", True)) for d in done] == [
        ("freeze", 5, False, True),
        ("kill", 10, False, True),
        ("freeze", 10, False, False),
        ("restart", 20, False, True),
    ]
    assert done[1]["exit_codes"] == {"1": -9} and done[3]["end_tick"] == 20 + 50
    assert runner.restarts == {3: 1} and runner.state == {1: "dead"}
    ev = log.events[0]
    assert (ev.source, ev.kind, ev.sim_time_s, ev.detail["index"], ev.detail["frozen_s"]) == (
        "launcher",
        "fault",
        0.1,
        0,
        0.3,
    )


def test_the_runner_does_live_orders_at_the_last_tick_and_undoes_them_after_their_duration(robots):
    log = Log()
    runner = fault_cli.FaultRunner(robots, [], log).start()
    try:
        runner.on_clock(40)
        runner.on_clock(30)  # late: the tick does not go back
        runner.on_control(_live("radio_blackout", [1]))  # the radio's, not the runner's
        runner.on_control(_live("freeze", [1, 2], 0.2, "f"))
        runner.on_control(_live("freeze", [2], None, "f2"))  # frozen already: nothing to do
        runner.on_control(_live("restart", [3], 0.2, "r"))
        assert log.wait(5) == [
            ("freeze", 40, [1, 2], 1),
            ("freeze", 40, [2], 1),
            ("restart", 40, [3], 1),
            ("freeze", 40, [1, 2], 0),
            ("restart", 40, [3], 0),
        ]
        assert robots.proc(3).poll() is None and robots.stopped(1, False)
        runner.on_control(_live("restart", [4]))  # killed and back at once
        runner.on_control(_live("kill", [4], None, "k"))
        assert log.wait(7)[5:] == [("restart", 40, [4], 1), ("kill", 40, [4], 1)]
    finally:
        done = runner.close()
    assert robots.calls == [
        ("freeze", [1, 2]),
        ("kill", [3]),
        ("thaw", [1, 2]),
        ("respawn", [3]),
        ("kill", [4]),
        ("respawn", [4]),
        ("kill", [4]),
    ]
    assert [e.detail["control_id"] for e in log.events] == ["f", "f2", "r", "f", "r", "c", "k"]
    assert all(e.detail["live"] == 1 for e in log.events) and log.events[0].detail["duration_s"] == 0.2
    assert done[-1]["exit_codes"] == {"4": -9} and runner.restarts == {3: 1, 4: 1}
    assert robots.proc(4).poll() == -9


def test_the_runner_acts_only_on_robots_in_a_state_for_the_step(robots):
    log = Log()
    runner = fault_cli.FaultRunner(robots, [], log).start()
    try:
        runner.on_control(_live("thaw", [1]))  # not frozen
        runner.on_control(_live("freeze", [2]))
        runner.on_control(_live("kill", [2]))  # a frozen robot is killed
        runner.on_control(_live("kill", [2]))  # dead already
        runner.on_control(_live("freeze", [2]))  # dead: nothing to freeze
        runner.on_control(_live("restart", [2]))  # a dead robot back
        log.wait(6)
    finally:
        runner.close()
    assert robots.calls == [("freeze", [2]), ("kill", [2]), ("respawn", [2])]
    assert robots.proc(2).poll() is None and runner.state == {}


def test_a_step_that_fails_is_said_and_the_runner_goes_on(tmp_path, caplog):
    missing = Recorded(tmp_path, (1, 2), argv=("sleep", "60"))
    try:
        missing.children["robot-1"].argv = [str(tmp_path / "no-such-program")]
        log = Log()
        runner = fault_cli.FaultRunner(missing, [], log).start()
        runner.on_control(_live("restart", [1]))  # the respawn raises: nothing logged for it
        runner.on_control(_live("kill", [2]))
        assert log.wait(1) == [("kill", 0, [2], 1)]
        runner.close()
        assert "fault runner" in caplog.text and "no-such-program" in caplog.text
        assert [c for c, _ in missing.calls] == ["kill", "respawn", "kill"]
    finally:
        missing.stop()


def test_nothing_is_done_after_the_runner_is_closed(robots):
    log = Log()
    runner = fault_cli.FaultRunner(robots, [], log).start()
    runner.on_control(_live("freeze", [1], 0.3))
    log.wait(1)
    assert runner.close() == runner.done and len(runner.done) == 1
    runner.on_control(_live("kill", [2]))
    time.sleep(0.5)  # past the freeze's duration: its thaw is not done either
    assert robots.calls == [("freeze", [1])] and len(log.events) == 1 and robots.proc(2).poll() is None


def test_the_runner_refuses_a_schedule_it_cannot_carry_out():
    sc = swarm(4, 1, Fault(time_s=0.1, kind="radio_blackout", robots=(2,), duration_s=0.3))
    with pytest.raises(ValueError, match="radio_blackout"):
        fault_cli.FaultRunner(None, faults.schedule(sc), print)
