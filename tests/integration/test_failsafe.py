"""A robot whose computer stops answering mid-flight fails safe: it holds, then lands,
in lockstep and on the wall clock; a realtime world that stalls paces on.

The explorer of a small run is frozen (SIGSTOP) while it flies; the world declares it
hung and flies it as its firmware would: level out and hover after 0.5 s without a
command, sink to the floor after 1 s. It lands; it does not crash or fly off.
"""

import json
import signal
import subprocess
import sys
import time
from pathlib import Path

import pytest
from conftest import live_run, on_time_share

from swarmbed.core import bus, wire
from swarmbed.core.scenario import load
from swarmbed.tools import launcher
from swarmbed.tools.mcap_read import read_run

ROOT = Path(__file__).resolve().parents[2]
STALL_S = 1.5

SCENARIO = """
name = "failsafe"
duration_s = 9.0
seed = 3
[room]
ceiling_z_m = 2.5
polygons = [[[0.0, -3.0], [10.0, -3.0], [10.0, 3.0], [0.0, 3.0]]]
[[robots]]
id = 0
role = "base"
x_m = 0.5
nav_m = [6.0, 0.0, 1.0]
[[robots]]
id = 1
role = "explorer"
x_m = 1.2
[world]
watchdog_s = 0.3
[[faults]]
time_s = 3.0
kind = "freeze"
robots = [1]
duration_s = 120.0   # wall-clock seconds: frozen for the rest of the run, whatever the load
"""


@pytest.mark.timeout(200)
def test_a_frozen_robot_in_flight_holds_then_lands(tmp_path):
    path = tmp_path / "failsafe.toml"
    path.write_text(SCENARIO)
    out = tmp_path / "run"
    r = subprocess.run(
        [sys.executable, "-m", "swarmbed.cli", "run", str(path), "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((out / "summary.json").read_text())
    log = read_run(out / "run.mcap")
    track = log.truth[1]
    at_freeze = int((track.tick < 150).sum())
    assert track.state[at_freeze] == wire.RobotState.FLYING, "the explorer was not flying when it froze"
    modes = [e.detail["mode"] for e in log.events if e.kind == "failsafe" and e.robots == [1]]
    assert modes[:2] == ["hold", "landing"], modes
    hold, landing = [e.sim_time_s for e in log.events if e.kind == "failsafe" and e.robots == [1]][:2]
    assert landing - hold == pytest.approx(0.5, abs=0.05)
    assert wire.RobotState.LANDED in set(track.state[at_freeze:].tolist())
    assert not (track.state == wire.RobotState.CRASHED).any()
    assert summary["robots_hung"] == [1] or 1 in summary.get("robots_hung", [])


@pytest.mark.timeout(200)
def test_on_the_wall_clock_a_frozen_robot_fails_safe_while_the_world_keeps_time(tmp_path):
    """`--clock realtime`: the world waits for nobody. The frozen explorer's commands stop
    coming, so the ticks from then on are not on time, and its firmware holds, then lands it;
    the world keeps ticking on the wall clock, never ahead of it, to the end of the run."""
    path = tmp_path / "failsafe.toml"
    path.write_text(SCENARIO)
    out = tmp_path / "run"
    r = subprocess.run(
        [sys.executable, "-m", "swarmbed.cli", "run", str(path), "--clock", "realtime", "--out", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=180,
    )
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["clock"] == "realtime" and summary["ticks"] == 450
    # paced by the wall clock: a loaded machine can only make it slower, never faster
    assert summary["wall_time_s"] >= 9.0 * 0.98 and summary["realtime_factor"] <= 1.02
    # from 3 s on robot 1 answers no tick: at most the first two thirds can be on time
    assert summary["timing"]["ticks_on_time_frac"] <= 0.7
    assert summary["robots_hung"] == []  # realtime has no barrier, so no watchdog to trip
    log = read_run(out / "run.mcap")
    events = [e for e in log.events if e.kind == "failsafe" and e.robots == [1] and e.sim_time_s >= 3.0]
    assert [e.detail["mode"] for e in events][:2] == ["hold", "landing"], events
    hold, landing = events[0].sim_time_s, events[1].sim_time_s
    assert landing - hold == pytest.approx(0.5, abs=0.05)
    track = log.truth[1]
    assert wire.RobotState.LANDED in set(track.state[track.tick * 0.02 > landing].tolist())
    assert not (track.state == wire.RobotState.CRASHED).any()
    assert not [e for e in log.events if e.kind == "failsafe" and e.robots == [0]]  # the base answered throughout


@pytest.mark.timeout(200)
def test_a_stalled_realtime_world_paces_on_rather_than_sprint_to_catch_up(tmp_path):
    """The world process itself stops for 1.5 s (SIGSTOP) in a realtime run. Running the ticks
    it owes back to back would close each before a robot could answer it; it drops the debt
    instead, says how much (`lag_dropped_s`), and its ticks are on time again after the stall."""
    sc = launcher.resolve(load("minimal"), clock="realtime", duration_s=8.0)
    lr = launcher.LocalRun(sc, tmp_path / "run", progress=False)
    ticks: list[int] = []
    with live_run(lr, "world") as (s, runner):
        sub = bus.subscribe(
            lr.session, wire.Keys(lr.rd.run).clock, lambda _k, p: ticks.append(wire.decode(p, wire.Clock).tick)
        )
        try:
            deadline = time.monotonic() + 120
            while not ticks or ticks[-1] < 150:
                assert time.monotonic() < deadline and runner.is_alive(), "the run never reached 3 s"
                time.sleep(0.02)
            world = lr.children["world"].popen
            world.send_signal(signal.SIGSTOP)
            time.sleep(STALL_S)
            world.send_signal(signal.SIGCONT)
            runner.join(120)
        finally:
            sub.undeclare()
    assert s["failure"] is None and s["ticks"] == sc.ticks, s["failure"]
    timing = s["timing"]
    assert STALL_S * 0.8 <= timing["lag_dropped_s"], timing
    # not paid back by a sprint: the world's ticks took the run's duration and the stall
    assert s["realtime_factor"] <= sc.duration_s / (sc.duration_s + STALL_S * 0.8), s["realtime_factor"]
    by_s = timing["on_time_by_s"]
    before, after = on_time_share(by_s, slice(1, 3)), on_time_share(by_s, slice(-3, None))
    assert after >= 0.5 * before, (before, after, by_s)
