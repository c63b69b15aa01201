"""User controllers through real processes: the examples run from their own folders, and a
controller that raises, returns garbage or hangs is reported and lands instead of ending the run.

Reported how (docs/controllers.md, "When a controller fails"): a "controller_failed" event
in the run's log (the world's, once per robot) and the summary's `controller_failed`, a log
line in the agent's log, `mode = "controller_error"` in its telemetry, and the agent's exit
code 3 in the summary's `exit_codes`. The robot flies the fail-safe: level, sinking to the floor.
"""

import json
import re
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from swarmbed.core import wire
from swarmbed.tools.mcap_read import read_run

ROOT = Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "examples"
FAULTY = Path(__file__).resolve().parent / "controllers"


def swarmbed_run(*args: str, timeout: float = 240) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "swarmbed.cli", "run", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


@pytest.mark.timeout(300)
def test_the_wanderer_runs_from_its_own_folder_and_keeps_off_the_walls(tmp_path):
    out = tmp_path / "run"
    r = swarmbed_run(
        str(EXAMPLES / "wanderer" / "wanderer.toml"),
        "--controller-path",
        str(EXAMPLES / "wanderer"),
        "--duration",
        "12",
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stdout + r.stderr
    log = read_run(out / "run.mcap")
    for k in (0, 1):
        track = log.truth[k]
        assert wire.RobotState.FLYING in set(track.state.tolist())
        assert not (track.state == wire.RobotState.CRASHED).any()
        path_m = float(np.hypot(np.diff(track.x_m), np.diff(track.y_m)).sum())
        assert path_m > 3.0, f"robot {k} hardly moved: {path_m:.1f} m"
        assert {"cruise", "turn"} <= set(log.telemetry[k].mode)
    summary = json.loads((out / "summary.json").read_text())
    assert all(rc == 0 for rc in summary["exit_codes"].values()), summary["exit_codes"]


@pytest.mark.timeout(300)
def test_the_relay_builds_its_gradient_over_the_ir_link(tmp_path):
    out = tmp_path / "run"
    # a relative --controller-path, and --controller naming what the scenario names already
    r = swarmbed_run(
        str(EXAMPLES / "relay" / "relay.toml"),
        "--controller-path",
        "examples/relay",
        "--controller",
        "relay:Relay",
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stdout + r.stderr
    log = read_run(out / "run.mcap")
    assert [int(log.telemetry[k].hops_fwd[-1]) for k in range(5)] == [0, 1, 2, 3, 4]


@pytest.mark.timeout(300)
def test_the_command_line_s_controller_is_what_the_run_folder_keeps_and_runs(tmp_path):
    out = tmp_path / "run"
    r = swarmbed_run(
        str(EXAMPLES / "relay" / "relay.toml"), "--controller", "paper", "--duration", "1", "--out", str(out)
    )
    assert r.returncode == 0, r.stdout + r.stderr
    kept = (out / "scenario.toml").read_text()
    assert 'controller = "paper"' in kept and "relay:Relay" not in kept
    modes = set(read_run(out / "run.mcap").telemetry[1].mode)
    assert modes and not modes & {"relay", "source"}, modes  # the paper's beacon, not the relay


FAULTY_SCENARIO = """
name = "faulty"
duration_s = 9.0
seed = 3
[room]
ceiling_z_m = 2.5
polygons = [[[0.0, 0.0], [12.0, 0.0], [12.0, 12.0], [0.0, 12.0]]]
[agent]
controller = "faulty:Raises"
[[robots]]
id = 0
x_m = 3.0
y_m = 3.0
[[robots]]
id = 1
x_m = 9.0
y_m = 3.0
controller = "faulty:Garbage"
[[robots]]
id = 2
x_m = 3.0
y_m = 9.0
controller = "faulty:Hangs"
[[robots]]
id = 3
x_m = 9.0
y_m = 9.0
controller = "faulty:Oversized"
[[robots]]
id = 4
x_m = 6.0
y_m = 6.0
controller = "wanderer:Wanderer"
"""
REASONS = {0: "ZeroDivisionError", 1: "pitch_rad", 2: "hung", 3: "bytes"}


@pytest.mark.parametrize(
    "pack, clock", [(1, "lockstep"), (5, "lockstep"), (1, "realtime")], ids=["one-per-process", "packed", "realtime"]
)
@pytest.mark.timeout(300)
def test_a_failing_controller_is_reported_and_its_robot_lands(tmp_path, pack, clock):
    path = tmp_path / "faulty.toml"
    path.write_text(FAULTY_SCENARIO)
    out = tmp_path / "run"
    r = swarmbed_run(
        str(path),
        "--controller-path",
        str(FAULTY),
        "--controller-path",
        str(EXAMPLES / "wanderer"),
        "--pack",
        str(pack),
        "--clock",
        clock,
        "--out",
        str(out),
    )
    assert r.returncode == 0, r.stdout + r.stderr
    summary = json.loads((out / "summary.json").read_text())
    log = read_run(out / "run.mcap")
    for k in REASONS:
        track = log.truth[k]
        fail_at = int(np.argmax(track.tick >= 150))  # FAIL_S = 3 s
        assert track.state[fail_at] == wire.RobotState.FLYING, f"robot {k} was not flying when its controller failed"
        assert track.state[-1] == wire.RobotState.LANDED, f"robot {k} did not land: {track.state[-1]}"
        assert not (track.state == wire.RobotState.CRASHED).any()
        assert "controller_error" in log.telemetry[k].mode
    # the good one flew on to the end, untouched
    assert log.truth[4].state[-1] == wire.RobotState.FLYING
    assert "controller_error" not in log.telemetry[4].mode
    logs = out / "logs"
    if pack == 1:
        assert {n: summary["exit_codes"][f"robot-{n}"] for n in range(5)} == {0: 3, 1: 3, 2: 3, 3: 3, 4: 0}
        for k, reason in REASONS.items():
            text = (logs / f"robot-{k}.log").read_text()
            assert "controller faulty:" in text and reason in text, text[-2000:]
    else:
        assert summary["exit_codes"]["pack-0"] == 3
        text = (logs / "pack-0.log").read_text()
        assert all(reason in text for reason in REASONS.values()), text[-3000:]
    assert not summary.get("robots_hung"), "the shell answered for the hung controller: the world never waited"
    # the event of the run: the world's, once per failed robot, at the tick it first flew the
    # fail-safe (lockstep: the frame the agent's log says the controller failed on; realtime:
    # that frame's answer arrives while the world has gone on, within the hang's budget)
    agent_logs = "".join(p.read_text() for p in logs.glob("*.log"))
    failed_tick = {
        int(k): int(t) for k, t in re.findall(r"robot (\d+): controller \S+ failed at tick (\d+)", agent_logs)
    }
    assert sorted(failed_tick) == sorted(REASONS), agent_logs[-3000:]
    failed = [e for e in log.events if e.kind == "controller_failed"]
    assert sorted(r for e in failed for r in e.robots) == sorted(REASONS), failed
    for e in failed:
        assert e.source == "world" and len(e.robots) == 1, e
        at = failed_tick[e.robots[0]]
        assert e.tick == at if clock == "lockstep" else at <= e.tick <= at + 3 * 50, (e, at)
    assert summary["controller_failed"] == sorted(REASONS)
    assert "controller failed: robots 0, 1, 2, 3," in r.stdout, r.stdout
