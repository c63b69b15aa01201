"""A robot whose computer stops answering mid-flight fails safe: it holds, then lands,
in lockstep and on the wall clock.

The explorer of a small run is frozen (SIGSTOP) while it flies; the world declares it
hung and flies it as its firmware would: level out and hover after 0.5 s without a
command, sink to the floor after 1 s. It lands; it does not crash or fly off.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from swarmbed.core import wire
from swarmbed.tools.mcap_read import read_run

ROOT = Path(__file__).resolve().parents[2]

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
