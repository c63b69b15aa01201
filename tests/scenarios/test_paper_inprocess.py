"""The paper's experiment (Sect. IV-V), 15 trials in-process: every figure within its band.

Seeds 1..15 of `scenarios/paper_corridor.toml`, each stepped by `swarmbed.tools.inprocess`
(the world, one brain per robot, the radio channel: the data flow of a lockstep run
without the messaging) until the explorer has perched. The bands are these: ±35 %
of the paper's value, ±0.1 m for the mean lateral offset, p > 0.05 for the switching
test, and 15 of 15 successes. And the harness is the lockstep run: a short run through
the real processes gives the same truth digest.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from swarmbed.core import scenario, wire
from swarmbed.tools import paper_metrics as pm
from swarmbed.tools.inprocess import Lockstep, run_inprocess

SEEDS = range(1, 16)


def explorer_trial(sc: scenario.Scenario) -> pm.Trial:
    result = run_inprocess(sc, until_settled=True)
    explorer = next(r.id for r in sc.all_robots if r.role == "explorer")
    tr = result.trajectory(explorer)
    return pm.Trial(tr["t_s"], tr["x_m"], tr["y_m"], tr["z_m"], tr["state"], sc.success.attach_point_m)


@pytest.fixture(scope="module")
def paper_metrics():
    base = scenario.load("paper_corridor")
    trials = [explorer_trial(base.replace(seed=s)) for s in SEEDS]
    return pm.metrics(trials, tolerance_m=base.success.attach_tolerance_m)


def test_fifteen_of_fifteen(paper_metrics):
    assert paper_metrics["trials"] == 15
    assert paper_metrics["success_count"] == 15


def test_every_figure_within_its_band(paper_metrics):
    rows = pm.compare(paper_metrics)
    print("\n" + pm.table_markdown(rows))
    outside = [f"{r.name} = {r.ours} (paper {r.paper}, band {r.low}..{r.high})" for r in rows if not r.ok]
    assert not outside, "outside the paper's bands: " + "; ".join(outside)


def test_switching_is_no_worse_than_a_waypoint(paper_metrics):
    assert paper_metrics["switch_p"] > 0.05


def test_inprocess_is_the_distributed_lockstep_run(tmp_path):
    """The same scenario and seed through the real processes (router, world, radio, agents,
    recorder) give the very same truth digest as the in-process baseline."""
    out = tmp_path / "run"
    proc = subprocess.run(
        [
            sys.executable,
            "-m",
            "swarmbed.cli",
            "run",
            "paper_corridor",
            "--duration",
            "4",
            "--out",
            str(out),
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=240,
    )
    summary_path = out / "summary.json"
    assert summary_path.exists(), f"the launcher wrote no summary (exit {proc.returncode}): {proc.stderr[-2000:]}"
    summary = json.loads(summary_path.read_text())
    assert summary["deterministic"] and summary["ticks"] == 200
    result = run_inprocess(scenario.load(out / "scenario.toml"), ticks=summary["ticks"])
    assert result.digest == summary["digest"]


def test_every_message_of_a_flight_goes_on_the_wire():
    """Each command, packet and telemetry frame of one flight, take-off to perch, encodes and decodes.

    A numpy scalar in the explorer's command once passed in-process and hung its process:
    msgspec refuses numpy types. This steps the lockstep tick of `run_inprocess` and encodes.
    """
    sc = scenario.load("paper_corridor")
    sim = Lockstep(sc)
    explorer = next(r.id for r in sc.all_robots if r.role == "explorer")
    sent = 0
    for _ in range(sc.ticks):
        done = sim.step()
        for k, d in done.decisions.items():
            msgs = [done.cmds[k], *(tx for j, tx in done.sent if j == k)]
            msgs += [d.telemetry] if d.telemetry is not None else []
            for m in msgs:
                back, _ = wire.decode_any(wire.encode(m, sent))  # raises on what msgspec cannot encode
                assert type(back) is type(m)
                sent += 1
        if sim.world.state[sim.ids.index(explorer)] == wire.RobotState.PERCHED:
            break
    assert sim.world.state[sim.ids.index(explorer)] == wire.RobotState.PERCHED
