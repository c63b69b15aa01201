"""The swarm through the real processes: router with the ACL, world server, radio emulator, agents, recorder.

A short smoke run of the open hall with a few robots (`swarmbed run hall --robots 4`):
every robot is its own OS process and knows the others only through the packets the
radio emulator let it hear. It shows the swarm side end to end: explorers launch from the
base one after another, perch where a beacon's navigation signal says, and the hop counts
they then carry (telemetry `hops_fwd`) could only have come from the base's `ir` packets,
relayed by the radio process under the ACL. A target placed near the first spot is seen
by the beacon that perches there (a world event). `swarmbed report` reads it all back.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from swarmbed.core import scenario, wire
from swarmbed.tools import mcap_read

ROOT = Path(__file__).resolve().parents[2]


def swarmbed(*args, timeout):
    return subprocess.run(
        [sys.executable, "-m", "swarmbed.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


TARGET = """
[[targets]]
x_m = 9.0
y_m = 4.5
name = "parcel"
"""


@pytest.mark.timeout(300)
def test_hall_with_four_robots_deploys_beacons_through_the_real_processes(tmp_path):
    out = tmp_path / "hall"
    # The shipped hall, with a target out of the base's IR range (7 m) but near where the first
    # beacon perches (4 m along the base's nose).
    hall = tmp_path / "hall_target.toml"
    hall.write_text((ROOT / "scenarios" / "hall.toml").read_text() + TARGET)
    r = swarmbed("run", str(hall), "--robots", "4", "--duration", "32", "--out", str(out), "--quiet", timeout=240)
    assert r.returncode in (0, 1), r.stdout + r.stderr  # 1: the run's success criteria (90 % of the hall) not met
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ticks"] == 32 * 50, summary.get("ticks")
    robots = summary["metrics"]["robots"]
    perched = sorted(int(k) for k, v in robots.items() if v["state"] == "perched")
    assert len(perched) >= 2, robots  # launched at 1 s and 11 s (hall: 10 s apart), each ~10 s to its spot
    assert summary["metrics"]["crashed"] == 0
    # every landing named, from the log: none of the three explorers had a reason to land yet
    landings = summary["landings_by_reason"]
    assert isinstance(landings, dict) and sum(landings.values()) <= 3 - len(perched), landings

    log = mcap_read.read_run(out / "run.mcap")
    # A beacon that perched computed its forwards count from what it heard: 2 next to the base.
    sc = scenario.load(out / "scenario.toml")
    first = perched[0]
    tele = log.telemetry[first]
    assert int(tele.hops_fwd[-1]) == 2 and int(tele.role[-1]) == int(wire.Role.BEACON)
    assert int(log.telemetry[sc.base.id].hops_fwd[-1]) == 1

    r = swarmbed("report", str(out), timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    metrics = json.loads((out / "metrics.json").read_text())
    run = metrics["groups"]["."]["swarm_runs"][0]
    assert run["beacons_placed"] == len(perched) and run["collisions"] == 0
    assert run["coverage_final_frac"] > 0.2
    # The world server saw the first perched beacon see the target; the recorder logged it.
    assert run["first_detection_s"] is not None and 2.0 < run["first_detection_s"] < 32.0
    seen = [e for e in log.events if e.kind == "target_seen"]
    assert len(seen) == 1 and seen[0].detail["name"] == "parcel" and seen[0].robots[0] in perched
    assert (out / "network.png").exists() and (out / "coverage.png").exists()
