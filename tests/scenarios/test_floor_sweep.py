"""Generated floors through the swarm in-process: the sweep's bookkeeping on a short run.

The coverage targets of generated floors (median >= 0.9 over 20 floors of 40 robots and
600 s) are a benchmark-sized run (`swarmbed scenario sweep`), not a CI test; here a short
sweep checks what it measures against the truth it measured it from.
"""

from __future__ import annotations

import json

from swarmbed.cli import main
from swarmbed.core import scenario, wire
from swarmbed.tools import floor_sweep, floorplan
from swarmbed.tools.inprocess import Lockstep


def test_a_short_run_on_a_generated_floor_measures_what_happened():
    r = floor_sweep.run_floor(seed=4, robots=6, duration_s=12.0)
    f = floorplan.generate(4)
    assert r.name == f.name and r.rooms == len(f.rooms) and r.robots == 6
    assert len(r.curve) == 12 and all(b >= a for a, b in zip(r.curve, r.curve[1:], strict=False))
    assert 0.0 < r.curve[0] <= r.coverage <= 1.0  # the base alone sees part of the lobby from the start
    assert r.crashes == {} and r.crash_log == []  # nobody hits a wall on a floor nobody tuned for
    assert r.rooms_visited + len(r.rooms_missed) == r.rooms
    assert r.t90_s is None or r.coverage >= 0.9


def test_the_sweep_verb_writes_its_table_json_and_plot(tmp_path, capsys):
    out = tmp_path / "sweep"
    assert (
        main(
            [
                "scenario",
                "sweep",
                "office",
                "--seeds",
                "2",
                "--robots",
                "4",
                "--duration",
                "3",
                "--jobs",
                "1",
                "--out",
                str(out),
            ]
        )
        == 0
    )
    data = json.loads((out / "sweep.json").read_text())
    assert data["summary"]["floors"] == 1 and data["floors"][0]["seed"] == 2
    assert (out / "coverage.png").stat().st_size > 5_000
    # each floor kept as it ended: its result, and its end drawn over the plan
    assert json.loads((out / "floor-2.json").read_text()) == data["floors"][0]
    assert (out / "floor-2.png").stat().st_size > 10_000
    assert "| 2 |" in (out / "sweep.md").read_text() and "median coverage" in capsys.readouterr().out
    assert main(["scenario", "sweep", "office", "--seeds", "x", "--out", str(out)]) == 2


def test_run_seeds_run_each_floor_anew_and_the_floors_own_seed_is_the_default(tmp_path, capsys):
    own = floor_sweep.run_floor(seed=2, robots=4, duration_s=3.0)
    again = floor_sweep.run_floor(seed=2, robots=4, duration_s=3.0, run_seed=2)
    assert own.run_seed is None and again.digest == own.digest  # the floor's seed is the scenario's
    out = tmp_path / "runs"
    args = ["scenario", "sweep", "office", "--seeds", "2", "--run-seeds", "5,6", "--robots", "4", "--duration", "3"]
    assert main([*args, "--jobs", "1", "--out", str(out)]) == 0
    data = json.loads((out / "sweep.json").read_text())
    assert (data["summary"]["floors"], data["summary"]["runs"]) == (1, 2)
    runs = {r["run_seed"]: r for r in data["floors"]}
    assert sorted(runs) == [5, 6] and len({own.digest, runs[5]["digest"], runs[6]["digest"]}) == 3
    every = sum(r["rooms_visited"] == r["rooms"] for r in runs.values())
    assert data["summary"]["runs_every_room_visited"] == every  # counted per run, not per floor
    assert json.loads((out / "floor-2-run6.json").read_text()) == runs[6]
    assert (out / "floor-2-run5.png").stat().st_size > 10_000
    md = (out / "sweep.md").read_text()
    assert "| seed | run |" in md and "| 2 | 5 |" in md and "2 runs of 1 floor:" in md
    capsys.readouterr()
    assert main([*args[:-4], "--run-seeds", "5,5", "--out", str(out)]) == 2  # the same run twice: said at once
    assert "--run-seeds '5,5'" in capsys.readouterr().err


def test_a_crash_is_logged_with_where_how_fast_and_each_robots_mode():
    sim = Lockstep(scenario.load("minimal"))
    a, b = sim.ids[:2]
    ev = wire.Event(7, 12.345, "world", "crash", [a, b], {"into": "robot", "speed_ms": 2.7712})
    entry = floor_sweep._crash_entry(ev, sim.ids, sim.world, {a: "waypoint"})
    xy, z = sim.world.s.xy_m, sim.world.s.z_m
    assert entry["t_s"] == 12.35 and entry["into"] == "robot" and entry["speed_ms"] == 2.77
    assert [r["id"] for r in entry["robots"]] == [a, b]
    assert [r["mode"] for r in entry["robots"]] == ["waypoint", "?"]  # b never reported a mode
    assert entry["robots"][1]["xyz_m"] == [round(float(xy[1, 0]), 2), round(float(xy[1, 1]), 2), round(float(z[1]), 2)]
    r = floor_sweep.run_floor(seed=4, robots=3, duration_s=1.0)
    r.crash_log = [entry]
    r.crashes = {"robot": 1}
    md = floor_sweep.table([r], floor_sweep.summarise([r]))
    assert f"- seed 4, 12.3 s: into robot at 2.77 m/s; robot {a} waypoint at (" in md
