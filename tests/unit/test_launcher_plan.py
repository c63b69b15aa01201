"""`swarmbed run`'s plan: trials and sweep points from the options, and an earlier plan's runs cleared."""

from __future__ import annotations

import argparse

import pytest

from swarmbed.tools import launcher


def parse(*argv: str) -> argparse.Namespace:
    p = argparse.ArgumentParser(exit_on_error=False)
    launcher.add_arguments(p)
    return p.parse_args(list(argv))


def test_a_sweep_plans_one_folder_per_point_and_trial(tmp_path):
    out, runs = launcher.plan_runs(
        parse("minimal", "--robots", "2,3", "--launch-interval", "5", "--trials", "2", "--out", str(tmp_path))
    )
    assert out == tmp_path
    assert [p.relative_to(tmp_path).as_posix() for p, _ in runs] == [
        "robots-2_li-5/trial-01",
        "robots-2_li-5/trial-02",
        "robots-3_li-5/trial-01",
        "robots-3_li-5/trial-02",
    ]
    assert [(len(sc.robot_ids), sc.seed) for _, sc in runs] == [(2, 1), (2, 2), (3, 1), (3, 2)]


def test_bad_sizes_are_an_argparse_error():
    with pytest.raises(argparse.ArgumentError, match="'2,x'"):
        parse("minimal", "--robots", "2,x")


def fake_run(d, *extra):
    d.mkdir(parents=True)
    for name in ("run.json", "scenario.toml", "credentials.json", "run.mcap", "summary.json", *extra):
        (d / name).write_text("x")
    (d / "logs").mkdir()
    (d / "logs" / "world.log").write_text("x")


def test_an_earlier_plans_runs_not_planned_again_are_cleared_and_the_users_files_kept(tmp_path):
    for t in (1, 2, 3):
        fake_run(tmp_path / f"trial-{t:02d}")
    (tmp_path / "trial-03" / "my-notes.txt").write_text("mine")
    (tmp_path / "report.md").write_text("old report")
    planned = [tmp_path / "trial-01", tmp_path / "trial-02"]
    launcher.clear_earlier_runs(tmp_path, planned)
    assert not (tmp_path / "report.md").exists()
    assert (tmp_path / "trial-01" / "run.mcap").exists()  # prepare() replaces the planned ones itself
    assert sorted(p.name for p in (tmp_path / "trial-03").iterdir()) == ["my-notes.txt"]
    fake_run(tmp_path / "trial-04")
    launcher.clear_earlier_runs(tmp_path, planned)
    assert not (tmp_path / "trial-04").exists()  # nothing of the user's in it: gone


def test_a_single_run_into_an_earlier_trials_folder_clears_the_trials(tmp_path):
    fake_run(tmp_path / "trial-01")
    (tmp_path / "run.mcap").write_text("the earlier single run")
    launcher.clear_earlier_runs(tmp_path, [tmp_path])
    assert not (tmp_path / "trial-01").exists()
    assert (tmp_path / "run.mcap").exists()  # left to rundir.prepare, which warns that it replaces it
