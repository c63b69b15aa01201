"""The run folder: a folder reused for a new run keeps nothing stale of the earlier one,
and nothing of the user's."""

from __future__ import annotations

from swarmbed.core import credentials
from swarmbed.core.scenario import load
from swarmbed.tools import rundir

EARLIER = [  # what an earlier run, its replay and its report left (names as they write them)
    "run.mcap",
    "summary.json",
    "run.rrd",
    "metrics.json",
    "report.md",
    "fig6_trajectories.png",
    "coverage.png",
    "network.png",
    "network_robots-20.png",
    "sweep_energy.png",
    "zenoh-router.json5",
    "zenoh-users.txt",
    "compose.yaml",
    "parts/world.json",
    "logs/robot-12.log",
    "secrets/robot-12.json",
]
USERS = ["notes.md", "my_plot.png", "run.mcap.bak", "logs/by-hand.txt", "analysis/metrics.json"]


def test_a_new_run_replaces_an_earlier_runs_outputs_and_keeps_the_users_files(tmp_path, caplog):
    out = tmp_path / "run"
    big = load("minimal").with_robot_count(13)
    first = rundir.prepare(big, out)
    assert first.secret("robot-12").exists()
    for name in EARLIER + USERS:
        (out / name).parent.mkdir(parents=True, exist_ok=True)
        (out / name).write_text("earlier\n")
    assert first.finished

    second = rundir.prepare(load("minimal"), out)
    assert second.run != first.run and not second.finished
    left = sorted(str(p.relative_to(out)) for p in out.rglob("*") if p.is_file())
    assert not [n for n in EARLIER if n in left]
    assert all((out / n).read_text() == "earlier\n" for n in USERS)
    # what prepare writes is the new run's
    assert rundir.open_run(out).run == second.run
    assert load(second.scenario).robot_ids == load("minimal").robot_ids
    # robot 12's secret went with the 13-robot run: the new run's users only
    assert sorted(p.stem for p in (out / "secrets").iterdir()) == sorted(credentials.users(load("minimal")))
    assert "held an earlier run" in caplog.text


def test_a_fresh_folder_is_prepared_without_a_word(tmp_path, caplog):
    rd = rundir.prepare(load("minimal"), tmp_path / "new")
    assert rd.scenario.exists() and not rd.finished
    assert "earlier run" not in caplog.text
