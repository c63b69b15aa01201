"""Failure injection over real local processes: every fault kind, from the scenario's
schedule and live through `swarmbed fault`, each checked in the log, the truth, the
sensor frames, the radio's deliveries and `summary.json`.

Three runs serve all the tests of this file (module fixtures, one process tree each):
  process  kills, a short freeze, a restart, a `fraction` kill, a perched beacon lost;
  sensing  blackouts of a robot and an area, a partition, sensor failures, a battery
           drain, a freeze longer than the watchdog;
  live     every kind again, sent with `swarmbed fault` to the run while it runs.
"""

from __future__ import annotations

import json
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import psutil
import pytest

from swarmbed import cli
from swarmbed.core import bus, credentials, faults, wire
from swarmbed.core.scenario import TICK_S, loads
from swarmbed.tools import rundir
from swarmbed.tools.mcap_read import read_run

ROOT = Path(__file__).resolve().parents[2]
S = wire.RobotState

ROOM = """
[room]
ceiling_z_m = 2.5
polygons = [[[0.0, -3.0], [8.0, -3.0], [8.0, 3.0], [0.0, 3.0]]]

[[robots]]
id = 0
role = "base"
x_m = 0.5
nav_m = [3.0, 0.0, 2.0]
"""
# explorers 2..6 (or 1..5) in a cluster by the base, launched every 0.5 s from t = 1 s
SWARM = """
[swarm]
explorers = 5

[agent.swarm]
launch_interval_s = 0.5
"""

PROCESS = f"""
name = "faults_process"
duration_s = 4.0
seed = 2
{ROOM}
[[robots]]
id = 1
role = "beacon"
x_m = 4.0
y_m = 1.5
state = "perched"
{SWARM}
[[faults]]
time_s = 1.0
kind = "kill"
robots = [3]

[[faults]]
time_s = 1.5
kind = "kill"
robots = [1]       # a perched beacon: a hole in the network

[[faults]]
time_s = 0.6
kind = "freeze"
robots = [4]
duration_s = 0.2   # wall-clock, well under the watchdog: nobody notices

[[faults]]
time_s = 2.0
kind = "restart"
robots = [2]       # launch slot 0: flying by then
duration_s = 0.5

[[faults]]
time_s = 3.0
kind = "kill"
fraction = 0.2     # one of the six explorers and beacons, drawn from the seed
"""

SENSING = f"""
name = "faults_sensing"
duration_s = 5.0
seed = 4
{ROOM}
{SWARM}
[world]
watchdog_s = 0.3

[[faults]]
time_s = 0.4
kind = "radio_blackout"
robots = [1]
duration_s = 1.0

[[faults]]
time_s = 0.4
kind = "area_blackout"
area_m = [1.8, -1.0, 2.2, 0.3]   # robots 4 and 5, on the floor
duration_s = 1.0

[[faults]]
time_s = 1.6
kind = "partition"
groups = [[0, 1, 2], [3, 4, 5]]
duration_s = 1.0

[[faults]]
time_s = 0.5
kind = "sensor_failure"
robots = [2]
sensor = "ir"
duration_s = 1.0

[[faults]]
time_s = 0.5
kind = "sensor_failure"
robots = [3]
sensor = "proximity"
corrupt = true
duration_s = 1.0

[[faults]]
time_s = 2.0
kind = "battery_drain"
robots = [1]       # launch slot 0: flying by then
battery_frac = 0.0

[[faults]]
time_s = 0.3
kind = "freeze"
robots = [5]
duration_s = 0.8   # wall-clock: past the watchdog (hung), short of the agents' 1 s patience
"""

LIVE = f"""
name = "faults_live"
duration_s = 14.0
seed = 5
{ROOM}
{SWARM}
[world]
watchdog_s = 0.3
"""


# -- helpers -------------------------------------------------------------------------------


def run_scenario(text: str, out: Path, *extra: str, timeout: float = 120.0) -> tuple[dict, float]:
    out.mkdir(parents=True, exist_ok=True)
    path = out.parent / f"{out.name}.toml"
    path.write_text(text)
    t0 = time.monotonic()
    r = subprocess.run(
        [sys.executable, "-m", "swarmbed.cli", "run", str(path), "--out", str(out), *extra],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )
    wall = time.monotonic() - t0
    assert r.returncode == 0, r.stdout + r.stderr
    assert leftovers(out) == []
    return json.loads((out / "summary.json").read_text()), wall


def leftovers(out: Path, timeout_s: float = 10.0) -> list:
    """Processes of this run folder still alive (they all name it on their command line)."""
    deadline = time.monotonic() + timeout_s
    while True:
        alive = []
        for p in psutil.process_iter(["cmdline"]):
            try:
                if p.info["cmdline"] and any(str(out) in a for a in p.info["cmdline"]):
                    alive.append(p)
            except psutil.Error:
                pass
        if not alive or time.monotonic() > deadline:
            return alive
        time.sleep(0.2)


def fault_events(log, kind: str, active: int = 1) -> list:
    return [
        e
        for e in log.events
        if e.kind == "fault" and e.detail.get("fault") == kind and e.detail.get("active") == active
    ]


def events(log, kind: str, robot: int | None = None) -> list:
    return [e for e in log.events if e.kind == kind and (robot is None or robot in e.robots)]


def at(track, tick: int) -> int:
    return int(np.flatnonzero(track.tick == tick)[0])


def deliveries(log, a, b, first_tick: int, last_tick: int) -> int:
    """Packets delivered between the groups a and b (either way) at ticks first..last."""
    p = log.packets
    win = (p.tick >= first_tick) & (p.tick <= last_tick)
    ab = np.isin(p.sender, a) & np.isin(p.receiver, b)
    ba = np.isin(p.sender, b) & np.isin(p.receiver, a)
    return int((win & (ab | ba)).sum())


def recorder_failures(out: Path) -> int:
    return (out / "logs" / "recorder.log").read_text(errors="replace").count("callback on")


# -- the process faults, scheduled -------------------------------------------------------


@pytest.fixture(scope="module")
def process_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("faults") / "process"
    summary, wall = run_scenario(PROCESS, out)
    print(f"process-fault run: {wall:.1f} s wall")
    return out, summary, read_run(out / "run.mcap"), loads(PROCESS)


@pytest.mark.timeout(200)
def test_scheduled_process_faults_are_logged_at_their_tick_with_their_targets(process_run):
    out, summary, log, sc = process_run
    frac = faults.targets(sc, 4)
    want = {("kill", 50, (3,)), ("kill", 75, (1,)), ("freeze", 30, (4,)), ("restart", 100, (2,)), ("kill", 150, frac)}
    got = {
        (e.detail["fault"], e.tick, tuple(e.robots))
        for e in log.events
        if e.kind == "fault" and e.detail["active"] == 1
    }
    assert got == want
    assert all(e.source == "launcher" and e.detail["live"] == 0 for e in events(log, "fault"))
    assert [e.robots for e in fault_events(log, "freeze", active=0)] == [[4]]  # thawed
    assert summary["success"] and summary["ticks"] == 200  # the run completes
    assert summary["faults_injected"] == {"total": 5, "by_kind": {"freeze": 1, "kill": 3, "restart": 1}}
    assert summary["robots_lost"] == sorted({1, 2, 3, *frac})
    assert summary["robots_restarted"] == {"2": 1} and summary["restarts"] == {"robot-2": 1}
    assert summary["robots_out_at_end"] == sorted({1, 3, *frac})
    assert not log.truncated and recorder_failures(out) == 0


@pytest.mark.timeout(200)
def test_a_killed_robot_is_lost_at_its_tick_and_its_process_is_gone(process_run):
    out, summary, log, _ = process_run
    lost = events(log, "robot_lost", 3)
    assert [(e.tick, e.detail["reason"]) for e in lost] == [(50, "fault: kill")]
    tr = log.truth[3]
    assert tr.state[at(tr, 49)] != S.DEAD and (tr.state[tr.tick >= 50] == S.DEAD).all()
    assert log.telemetry[3].tick.max() < 50  # it answered nothing from its kill on
    assert summary["exit_codes"]["robot-3"] == -9  # SIGKILL
    assert log.truth[0].tick.max() == 200  # the others went on


@pytest.mark.timeout(200)
def test_a_short_freeze_goes_unnoticed_and_keeps_the_run_deterministic(process_run):
    _, summary, log, _ = process_run
    assert summary["robots_hung"] == [] and not events(log, "robot_hung")
    assert 4 not in summary["robots_lost"] and summary["exit_codes"]["robot-4"] == 0
    ticks = log.telemetry[4].tick
    assert ticks.min() == 0 and ticks.max() == 199 and len(np.unique(ticks)) == 200  # it answered every tick
    assert summary["deterministic"]


@pytest.mark.timeout(200)
def test_a_restarted_robot_is_a_new_process_back_landed_where_it_fell(process_run):
    _, summary, log, _ = process_run
    tr = log.truth[2]
    assert tr.state[at(tr, 99)] == S.FLYING and tr.z_m[at(tr, 99)] > 0.1  # climbing
    assert [e.tick for e in events(log, "robot_lost", 2)] == [100]
    assert [(e.tick, e.detail["reason"]) for e in events(log, "rejoined", 2)] == [(125, "restarted")]
    fell, back = at(tr, 124), at(tr, 125)
    assert tr.state[fell] == S.DEAD and tr.z_m[fell] == 0.0  # it fell to the floor
    assert tr.state[back] == S.LANDED
    assert (tr.x_m[back], tr.y_m[back], tr.z_m[back]) == (tr.x_m[fell], tr.y_m[fell], 0.0)
    tele = log.telemetry[2].tick
    assert not ((tele >= 100) & (tele < 125)).any()  # down for duration_s ...
    assert (tele >= 125).sum() == 75  # ... then the new process answers every tick
    assert summary["exit_codes"]["robot-2"] == 0  # the new process, stopped at the end


@pytest.mark.timeout(200)
def test_a_fraction_kill_takes_the_robots_the_seed_picks(process_run):
    _, summary, log, sc = process_run
    frac = faults.targets(sc, 4)
    assert len(frac) == 1 and frac[0] not in (1, 2, 3, 4)  # a robot no other fault touches (seed 2)
    (k,) = frac
    assert [e.tick for e in events(log, "robot_lost", k)] == [150]
    assert summary["exit_codes"][f"robot-{k}"] == -9


@pytest.mark.timeout(200)
def test_a_lost_perched_beacon_is_a_hole_in_the_summary(process_run):
    _, summary, log, _ = process_run
    assert [(h["robot"], h["lost_s"], h["x_m"], h["y_m"]) for h in summary["holes"]] == [(1, 1.5, 4.0, 1.5)]
    # nobody perches near (4, 1.5) within these 4 s: a hole, not refilled
    assert summary["holes_refilled"] == 0 and summary["time_to_refill_s"] is None
    assert not [e for e in events(log, "perched") if e.tick > 75]


@pytest.mark.timeout(200)
def test_scheduled_faults_keep_a_lockstep_run_reproducible(process_run, tmp_path):
    out, summary, _, _ = process_run
    again, _ = run_scenario(PROCESS, tmp_path / "again")
    assert again["digest"] == summary["digest"] and again["deterministic"]

    def started(s):
        return [(f["fault"], f["tick"], f["robots"]) for f in s["faults"] if f["active"]]

    assert started(again) == started(summary)


@pytest.mark.timeout(200)
def test_a_live_fault_to_a_run_that_is_over_says_so(process_run):
    out, *_ = process_run
    r = subprocess.run(
        [sys.executable, "-m", "swarmbed.cli", "fault", "kill", "--robots", "2", "--run", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert r.returncode == 2 and "is over" in r.stderr, r.stdout + r.stderr


# -- sensing and radio faults, scheduled ---------------------------------------------------


@pytest.fixture(scope="module")
def sensing_run(tmp_path_factory):
    out = tmp_path_factory.mktemp("faults") / "sensing"
    summary, wall = run_scenario(SENSING, out)
    print(f"sensing-fault run: {wall:.1f} s wall")
    return out, summary, read_run(out / "run.mcap", frames=True)


@pytest.mark.timeout(200)
def test_a_radio_blackout_of_a_robot_cuts_all_it_sends_and_hears_for_its_window(sensing_run):
    _, summary, log = sensing_run
    (ev,) = fault_events(log, "radio_blackout")
    assert (ev.source, ev.tick, ev.robots, ev.detail["end_tick"]) == ("radio", 20, [1], 70)
    assert [e.tick for e in fault_events(log, "radio_blackout", active=0)] == [70]
    others = [0, 2, 3, 4, 5]
    assert deliveries(log, [1], others, 21, 70) == 0
    assert deliveries(log, [1], others, 0, 20) > 0 and deliveries(log, [1], others, 71, 250) > 0
    assert summary["counters"]["radio"]["blackout"] > 0


@pytest.mark.timeout(200)
def test_an_area_blackout_silences_the_robots_inside_it(sensing_run):
    _, _, log = sensing_run
    (ev,) = fault_events(log, "area_blackout")
    assert ev.tick == 20 and ev.robots == []
    assert [ev.detail[k] for k in ("x_min", "y_min", "x_max", "y_max")] == [1.8, -1.0, 2.2, 0.3]
    inside, outside = [4, 5], [0, 1, 2, 3]
    assert deliveries(log, inside, outside, 21, 70) == 0
    assert deliveries(log, [0], [2, 3], 21, 70) > 0  # the rest of the room still talks
    assert deliveries(log, inside, outside, 71, 250) > 0


@pytest.mark.timeout(200)
def test_a_partition_is_total_between_groups_and_nothing_within_them(sensing_run):
    _, summary, log = sensing_run
    (ev,) = fault_events(log, "partition")
    assert ev.tick == 80 and ev.robots == [0, 1, 2, 3, 4, 5]
    assert json.loads(ev.detail["groups"]) == [[0, 1, 2], [3, 4, 5]]
    a, b = [0, 1, 2], [3, 4, 5]
    assert deliveries(log, a, b, 81, 130) == 0
    assert deliveries(log, [0], [1, 2], 81, 130) > 0
    assert deliveries(log, a, b, 131, 250) > 0 and deliveries(log, a, b, 0, 80) > 0
    assert summary["counters"]["radio"]["partitioned"] > 0
    dropped = [e for e in log.events if e.kind == "dropped" and e.detail.get("reason") == "partitioned"]
    assert dropped and all(81 <= e.tick <= 130 for e in dropped)


@pytest.mark.timeout(200)
def test_a_failed_ir_sensor_flags_its_frames_and_sees_nobody(sensing_run):
    _, _, log = sensing_run
    starts = [e for e in fault_events(log, "sensor_failure") if e.robots == [2]]
    assert [(e.source, e.tick, e.detail["sensor"], e.detail["end_tick"]) for e in starts] == [("world", 25, "ir", 75)]
    s = log.sense[2]
    window = (s.tick >= 25) & (s.tick < 75)
    assert (s.flags[window] & wire.FLAG_IR_FAILED).all() and not (s.flags[~window] & wire.FLAG_IR_FAILED).any()
    assert not (s.flags & wire.FLAG_PROX_FAILED).any()
    dt = s.det_tick
    assert not ((dt >= 25) & (dt < 75)).any()  # no detections while it is out
    assert (dt < 25).any() and (dt >= 75).any()
    assert np.isfinite(s.proximity_m[window]).all() and s.proximity_m.shape[1] == 8  # proximity still there


@pytest.mark.timeout(200)
def test_a_corrupted_proximity_sensor_flags_its_frames_and_reads_noise(sensing_run):
    _, _, log = sensing_run
    starts = [e for e in fault_events(log, "sensor_failure") if e.robots == [3]]
    assert [(e.tick, e.detail["sensor"], e.detail["corrupt"]) for e in starts] == [(25, "proximity", 1)]
    s = log.sense[3]
    window = (s.tick >= 25) & (s.tick < 75)
    assert (s.flags[window] & wire.FLAG_PROX_FAILED).all() and not (s.flags[~window] & wire.FLAG_PROX_FAILED).any()
    # robot 3 sits on the floor until t = 2.9 s: its true ranges do not change; corrupt ones do
    before = s.proximity_m[s.tick < 25].std(axis=0)
    during = s.proximity_m[window].std(axis=0)
    assert during.min() > 5 * before.max()
    assert len(s.proximity_m[window][0]) == 8  # corrupt, not silent
    assert ((s.det_tick >= 25) & (s.det_tick < 75)).any()  # its IR still sees


@pytest.mark.timeout(200)
def test_a_drained_battery_lands_its_robot_for_good(sensing_run):
    _, summary, log = sensing_run
    (ev,) = fault_events(log, "battery_drain")
    assert (ev.tick, ev.robots, ev.detail["battery_frac"]) == (100, [1], 0.0)
    tr = log.truth[1]
    assert tr.state[at(tr, 99)] == S.FLYING
    assert [e.tick for e in events(log, "battery_empty", 1)] == [101]
    (landed,) = [e.tick for e in events(log, "landed", 1)]
    assert landed > 100 and (tr.state[tr.tick > landed] == S.LANDED).all()
    assert tr.battery_frac[-1] == 0.0 and tr.z_m[-1] == 0.0
    assert summary["metrics"]["robots"]["1"]["state"] == "landed"
    assert not [e for e in events(log, "took_off", 1) if e.tick > 100]


@pytest.mark.timeout(200)
def test_a_freeze_past_the_watchdog_is_hung_then_rejoins_and_marks_the_run(sensing_run):
    _, summary, log = sensing_run
    (hung,) = events(log, "robot_hung", 5)
    (back,) = events(log, "rejoined", 5)
    assert 15 <= hung.tick < back.tick and back.detail["reason"] == "answered again"
    (thaw,) = fault_events(log, "freeze", active=0)
    assert back.tick >= thaw.tick
    # It flies on with the others: a brain step for (nearly) every tick left. How many are left
    # is the machine's: the freeze is 0.8 s of wall time, and the world steps on without it
    # (a fast machine was at tick 150 of 250 when it answered again; 99 ticks, every one flown).
    left = round(5.0 / TICK_S) - 1 - back.tick
    assert left >= 25, f"rejoined at tick {back.tick}: too late to see it fly on"
    assert (log.telemetry[5].tick > back.tick).sum() >= 0.9 * left
    assert summary["robots_hung"] == [5] and summary["robots_lost"] == []
    assert summary["deterministic"] is False
    assert summary["faults_injected"]["total"] == 7 and summary["success"]


# -- every kind, live through `swarmbed fault` -------------------------------------------------


class Watch:
    """The run's clock and events, as the `control` user sees them."""

    def __init__(self, out: Path):
        rd = rundir.open_run(out)
        endpoint = json.loads((out / "run.json").read_text())["endpoint"]
        self.keys = wire.Keys(rd.run)
        self.cv = threading.Condition()
        self.tick = -1
        self.events: list[wire.Event] = []
        self.session = bus.open_session([endpoint], credentials.load_secret(rd.secret("control")), timeout_s=60)
        self.subs = [
            bus.subscribe(self.session, self.keys.clock, self._clock),
            bus.subscribe(self.session, self.keys.events, self._event),
        ]

    def _clock(self, _k, payload):
        with self.cv:
            self.tick = wire.decode(payload, wire.Clock).tick
            self.cv.notify_all()

    def _event(self, _k, payload):
        with self.cv:
            self.events.append(wire.decode(payload, wire.Event))
            self.cv.notify_all()

    def wait(self, predicate, timeout_s: float = 30.0, what: str = ""):
        with self.cv:
            assert self.cv.wait_for(predicate, timeout_s), f"not within {timeout_s} s: {what}"

    def event(self, kind: str, robot: int, after_tick: int = -1, timeout_s: float = 30.0) -> wire.Event:
        def seen():
            return [e for e in self.events if e.kind == kind and robot in e.robots and e.tick > after_tick]

        self.wait(lambda: bool(seen()), timeout_s, f"{kind} of robot {robot}")
        with self.cv:
            return seen()[0]

    def close(self):
        for s in self.subs:
            s.undeclare()
        self.session.close()


def fault(out: Path, *args: str) -> tuple[int, float]:
    """`swarmbed fault ...` in this process (the same code as the console script); rc, seconds."""
    t0 = time.monotonic()
    rc = cli.main(["fault", *args, "--run", str(out)])
    return rc, time.monotonic() - t0


@pytest.fixture(scope="module")
def live_run(tmp_path_factory):
    base = tmp_path_factory.mktemp("faults")
    out = base / "live"
    path = base / "live.toml"
    path.write_text(LIVE)
    t0 = time.monotonic()
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarmbed.cli", "run", str(path), "--out", str(out)],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
    )
    watch = None
    took: dict[str, float] = {}
    marks: dict[str, object] = {}
    try:
        deadline = time.monotonic() + 60
        while not (out / "run.json").exists() or "endpoint" not in (out / "run.json").read_text():
            assert time.monotonic() < deadline and proc.poll() is None, "the run never wrote its endpoint"
            time.sleep(0.1)
        watch = Watch(out)
        watch.wait(lambda: watch.tick >= 25, 90, "the world ticking")

        # the console script itself, once: a separate process that waits for the owner's event
        r = subprocess.run(
            [
                sys.executable,
                "-m",
                "swarmbed.cli",
                "fault",
                "sensor_failure",
                "--robots",
                "2",
                "--sensor",
                "ir",
                "--duration",
                "1",
                "--run",
                str(out),
            ],
            cwd=ROOT,
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert r.returncode == 0, r.stdout + r.stderr
        marks["cli_stdout"] = r.stdout
        for name, args in [
            ("radio_blackout", ["radio_blackout", "--robots", "1", "--duration", "1"]),
            ("area_blackout", ["area_blackout", "--area", "1.8,-1.0,2.2,0.3", "--duration", "1"]),
            ("partition", ["partition", "--groups", "0,1,2/3,4,5", "--duration", "1"]),
            ("sensor_failure_corrupt", ["sensor_failure", "--robots", "3", "--sensor", "proximity", "--corrupt"]),
            ("battery_drain", ["battery_drain", "--robots", "1", "--battery-frac", "0"]),
        ]:
            rc, took[name] = fault(out, *args)
            assert rc == 0, name
        rc, took["sensor_repair"] = fault(out, "sensor_failure", "--robots", "3", "--sensor", "proximity", "--end")
        assert rc == 0

        rc, took["freeze"] = fault(out, "freeze", "--robots", "4")
        assert rc == 0
        marks["hung"] = watch.event("robot_hung", 4)
        rc, took["thaw"] = fault(out, "thaw", "--robots", "4")
        assert rc == 0
        marks["rejoined_4"] = watch.event("rejoined", 4)

        rc, took["kill"] = fault(out, "kill", "--robots", "5")
        assert rc == 0
        marks["lost_5"] = watch.event("robot_lost", 5)

        rc, took["restart"] = fault(out, "restart", "--robots", "3")
        assert rc == 0
        marks["lost_3"] = watch.event("robot_lost", 3)
        marks["rejoined_3"] = watch.event("rejoined", 3, timeout_s=60)
        marks["tick_after_faults"] = watch.tick
        stdout, stderr = proc.communicate(timeout=180)
        assert proc.returncode == 0, stdout + stderr
    finally:
        if watch is not None:
            watch.close()
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    wall = time.monotonic() - t0
    print(
        f"live-fault run: {wall:.1f} s wall; swarmbed fault (in process): "
        + ", ".join(f"{k} {v * 1e3:.0f} ms" for k, v in took.items())
    )
    assert leftovers(out) == []
    summary = json.loads((out / "summary.json").read_text())
    return out, summary, read_run(out / "run.mcap", frames=True), marks


def live_faults(log, kind: str, active: int = 1) -> list:
    return [e for e in fault_events(log, kind, active) if e.detail["live"] == 1 and e.detail.get("control_id")]


@pytest.mark.timeout(300)
def test_every_live_fault_is_acknowledged_and_logged_by_its_owner(live_run):
    out, summary, log, marks = live_run
    owners = {
        "kill": "launcher",
        "freeze": "launcher",
        "restart": "launcher",
        "sensor_failure": "world",
        "battery_drain": "world",
        "radio_blackout": "radio",
        "area_blackout": "radio",
        "partition": "radio",
    }
    for kind, owner in owners.items():
        evs = live_faults(log, kind)
        assert evs and all(e.source == owner for e in evs), kind
    assert [e.robots for e in live_faults(log, "thaw", active=0)] == [[4]]
    assert len(live_faults(log, "sensor_failure")) == 2
    assert " → run " in marks["cli_stdout"] and "at tick" in marks["cli_stdout"]
    assert summary["faults_injected"]["total"] == 9  # thaw and the sensor repair end faults
    assert summary["deterministic"] is False and summary["success"] and summary["ticks"] == 700
    assert recorder_failures(out) == 0


@pytest.mark.timeout(300)
def test_live_radio_faults_cut_their_window(live_run):
    _, summary, log, _ = live_run
    (b,) = live_faults(log, "radio_blackout")
    assert b.detail["end_tick"] == b.tick + 50
    assert deliveries(log, [1], [0, 2, 3, 4, 5], b.tick + 1, b.tick + 50) == 0
    (a,) = live_faults(log, "area_blackout")
    assert deliveries(log, [4, 5], [0, 1, 2, 3], a.tick + 1, a.tick + 50) == 0
    (p,) = live_faults(log, "partition")
    assert deliveries(log, [0, 1, 2], [3, 4, 5], p.tick + 1, p.tick + 50) == 0
    assert deliveries(log, [0], [1, 2], p.tick + 1, p.tick + 50) > 0
    assert deliveries(log, [0, 1, 2], [3, 4], p.tick + 51, p.tick + 150) > 0  # and it heals
    c = summary["counters"]["radio"]
    assert c["blackout"] > 0 and c["partitioned"] > 0


@pytest.mark.timeout(300)
def test_live_sensor_faults_and_battery_drain_reach_the_frames_and_the_truth(live_run):
    _, _, log, _ = live_run
    ir, corrupt = sorted(live_faults(log, "sensor_failure"), key=lambda e: e.robots)
    s = log.sense[2]
    w = (s.tick >= ir.tick) & (s.tick < ir.detail["end_tick"])
    assert ir.detail["end_tick"] == ir.tick + 50 and w.sum() == 50
    assert (s.flags[w] & wire.FLAG_IR_FAILED).all() and not (s.flags[~w] & wire.FLAG_IR_FAILED).any()
    assert not ((s.det_tick >= ir.tick) & (s.det_tick < ir.detail["end_tick"])).any()
    (repair,) = [e for e in live_faults(log, "sensor_failure", active=0) if e.robots == [3]]
    s = log.sense[3]
    w = (s.tick >= corrupt.tick) & (s.tick < repair.tick)
    assert w.sum() > 0 and (s.flags[w] & wire.FLAG_PROX_FAILED).all()
    assert not (s.flags[(s.tick >= repair.tick) & (s.tick < repair.tick + 50)] & wire.FLAG_PROX_FAILED).any()
    (drain,) = live_faults(log, "battery_drain")
    tr = log.truth[1]
    assert tr.battery_frac[at(tr, drain.tick)] == 0.0 and tr.battery_frac[-1] == 0.0
    assert events(log, "battery_empty", 1)


@pytest.mark.timeout(300)
def test_live_freeze_thaw_kill_and_restart_reach_the_world(live_run):
    _, summary, log, marks = live_run
    (freeze,) = live_faults(log, "freeze")
    hung, back = marks["hung"], marks["rejoined_4"]
    assert freeze.tick <= hung.tick < back.tick and back.detail["reason"] == "answered again"
    assert summary["robots_hung"] == [4] and 4 not in summary["robots_lost"]
    lost5 = marks["lost_5"]
    assert lost5.detail["reason"] == "liveliness token gone"
    assert (log.truth[5].state[log.truth[5].tick > lost5.tick] == S.DEAD).all()
    assert summary["exit_codes"]["robot-5"] == -9
    lost3, back3 = marks["lost_3"], marks["rejoined_3"]
    assert lost3.tick < back3.tick and back3.detail["reason"] == "restarted"
    tr = log.truth[3]
    assert tr.state[at(tr, back3.tick)] in (S.LANDED, S.PERCHED)
    assert summary["restarts"] == {"robot-3": 1} and summary["robots_restarted"] == {"3": 1}
    assert summary["robots_lost"] == [3, 5]
    assert (log.telemetry[3].tick > back3.tick).sum() > 50  # the new process flies on


# -- what the agents' patience does to the log -----------------------------------------------


@pytest.mark.timeout(200)
def test_a_freeze_longer_than_the_agents_patience_leaves_a_readable_log(tmp_path):
    text = (
        LIVE.replace("duration_s = 14.0", "duration_s = 3.0")
        + """
[[faults]]
time_s = 0.5
kind = "freeze"
robots = [2]
duration_s = 1.6   # wall-clock: the frozen agent, and the others while the world waits, go failsafe
"""
    )
    out = tmp_path / "long"
    summary, _ = run_scenario(text, out)
    assert "log_error" not in summary
    assert recorder_failures(out) == 0
