"""Bad input to `swarmbed VERB`, through the real command line (a subprocess each): one
line `swarmbed VERB: error: ...` on stderr that says what was wrong, exit 2, no traceback."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import pytest

from swarmbed.core import bus, wire
from swarmbed.core.scenario import load

ROOT = Path(__file__).resolve().parents[2]


def swarmbed(*args: str, cwd: Path | None = None, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(
        [sys.executable, "-m", "swarmbed.cli", *map(str, args)],
        cwd=cwd or ROOT,
        capture_output=True,
        text=True,
        timeout=timeout,
    )


def assert_usage_error(res: subprocess.CompletedProcess, verb: str, *words: str) -> str:
    """Exit 2 and a last stderr line `swarmbed VERB: error: ...` holding `words`; no traceback."""
    assert res.returncode == 2, (res.returncode, res.stdout, res.stderr)
    assert "Traceback" not in res.stderr, res.stderr
    line = res.stderr.strip().splitlines()[-1]
    assert line.startswith(f"swarmbed {verb}: error: "), res.stderr
    for w in words:
        assert w in line, (w, line)
    return line


def test_replay_of_a_file_that_is_not_mcap(tmp_path):
    bogus = tmp_path / "notes.mcap"
    bogus.write_text("not a log\n")
    res = swarmbed("replay", bogus, "-o", tmp_path / "x.rrd")
    assert_usage_error(res, "replay", str(bogus), "not an MCAP file")
    assert not (tmp_path / "x.rrd").exists()


def test_report_of_a_folder_whose_run_mcap_is_not_mcap(tmp_path):
    (tmp_path / "run.mcap").write_bytes(b"\x00" * 64)
    res = swarmbed("report", tmp_path, "--no-plots")
    assert_usage_error(res, "report", "run.mcap", "not an MCAP file")


# -- swarmbed fault: checked against the run before anything is sent -----------------------


def _live_folder(run_dir, endpoint: str) -> Path:
    """The conftest's run folder (the minimal scenario's robots), with the run.json a live
    run has: its name and its router's endpoint."""
    (run_dir.path / "run.json").write_text(json.dumps({"run": run_dir.run, "endpoint": endpoint}) + "\n")
    return run_dir.path


def test_fault_to_a_robot_the_run_does_not_have_is_refused_and_not_sent(router, open_as, inbox_factory):
    endpoint, run, rd = router
    out = _live_folder(rd, endpoint)
    ids = load(rd.scenario).robot_ids
    inbox = inbox_factory()
    sub = bus.subscribe(open_as("control", endpoint), wire.Keys(run).control, inbox)
    try:
        res = swarmbed("fault", "kill", "--robots", f"{ids[-1]},99", "--run", out, "--wait", "0")
        line = assert_usage_error(res, "fault", "no robot 99", str(out))
        assert f"{ids[0]}-{ids[-1]}" in line  # the ids it has
        # the same order to a robot it has goes out: the refusal above was the check, not a broken path
        res = swarmbed("fault", "kill", "--robots", str(ids[-1]), "--run", out, "--wait", "0")
        assert res.returncode == 0, res.stdout + res.stderr
        assert inbox.wait_for(lambda ib: len(ib.samples) >= 1, 10.0)
        orders = [wire.decode(p, wire.Control) for _, p in inbox.samples]
        assert [(c.kind, c.robots) for c in orders] == [("kill", [ids[-1]])]
    finally:
        sub.undeclare()


def test_fault_to_a_run_that_is_over_says_so_at_once(run_dir, unused_endpoint):
    out = _live_folder(run_dir, unused_endpoint)
    (out / "summary.json").write_text("{}\n")
    res = swarmbed("fault", "kill", "--robots", "1", "--run", out)
    assert_usage_error(res, "fault", f"the run in {out} is over", "summary.json")


def test_fault_to_a_run_whose_router_is_gone_says_it_is_not_running(run_dir, unused_endpoint):
    out = _live_folder(run_dir, unused_endpoint)
    res = swarmbed("fault", "freeze", "--robots", "1", "--run", out)
    line = assert_usage_error(
        res, "fault", f"the run in {out} is not running", f"its router at {unused_endpoint} does not answer"
    )
    assert ".rs:" not in line and ".cargo" not in line


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["kill", "--robots", "abc"], ["argument --robots", "'abc' is not a robot id", "3,4,5"]),
        (["area_blackout", "--area", "0,0,4"], ["argument --area", "has 3 number(s), expected 4", "x_min"]),
        (["area_blackout", "--area", "4,0,0,4"], ["argument --area", "x_min 4 > x_max 0"]),
        (["partition", "--groups", "0,1/1,2"], ["argument --groups", "robot 1 is in more than one group"]),
    ],
)
def test_fault_with_a_malformed_option_is_an_argparse_error(tmp_path, args, words):
    res = swarmbed("fault", *args, "--run", tmp_path)
    assert "usage: swarmbed fault" in res.stderr
    assert_usage_error(res, "fault", *words)


# -- swarmbed deploy up ------------------------------------------------------------------------


def test_deploy_up_of_a_compose_file_that_is_not_there_names_it(tmp_path):
    missing = tmp_path / "nonexist" / "compose.yaml"
    res = swarmbed("deploy", "up", missing)
    line = assert_usage_error(res, "deploy", str(missing), "no such compose file", "swarmbed deploy compose")
    assert "Errno" not in line


def test_fault_to_a_folder_that_is_not_there_names_it(tmp_path):
    res = swarmbed("fault", "kill", "--robots", "1", "--run", tmp_path / "nonexist")
    assert_usage_error(res, "fault", str(tmp_path / "nonexist"), "no such run folder")


# -- swarmbed bench --------------------------------------------------------------------------


def test_bench_with_malformed_sizes_is_an_argparse_error():
    res = swarmbed("bench", "--robots", "abc")
    assert "usage: swarmbed bench" in res.stderr
    assert_usage_error(res, "bench", "argument --robots", "'abc' is not an integer", "10,50,100")


# -- swarmbed run: bad input refused before anything starts -------------------------------


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (["--seed", "-5"], ["--seed", "-5"]),
        (["--duration", "nan"], ["--duration", "finite"]),
        (["--duration", "inf"], ["--duration", "finite"]),
        (["--listen", "foo/bar"], ["--listen", "PROTO/HOST:PORT"]),
        (["--robots", "10000"], ["10000 robots", "--max-robots"]),
        (["--robots", "100"], ["do not fit in the room"]),
    ],
)
def test_run_with_bad_input_exits_2_and_writes_no_run_folder(tmp_path, args, words):
    out = tmp_path / "run"
    res = swarmbed("run", "minimal", "--out", out, "--quiet", *args)
    assert_usage_error(res, "run", *words)
    assert not out.exists()


def test_run_into_a_file_or_under_one_exits_2(tmp_path):
    f = tmp_path / "notes.txt"
    f.write_text("mine\n")
    assert_usage_error(swarmbed("run", "minimal", "--out", f, "--quiet"), "run", "is a file")
    assert_usage_error(swarmbed("run", "minimal", "--out", f / "run", "--quiet"), "run", "which is a file")
    assert f.read_text() == "mine\n"


@pytest.mark.parametrize(
    ("old", "new", "words"),
    [
        ('name = "minimal"', 'name = "../escape"', ["name"]),
        ('name = "minimal"', f'name = "{"x" * 300}"', ["name"]),
        ("x_m = 1.2", "x_m = 9.0", ["outside the room"]),
        ("x_m = 1.2", "x_m = 5.9", ["inside a wall"]),
    ],
)
def test_run_of_a_scenario_with_a_bad_name_or_placement_exits_2(tmp_path, old, new, words):
    text = (ROOT / "scenarios" / "minimal.toml").read_text()
    assert old in text
    scn = tmp_path / "bad.toml"
    scn.write_text(text.replace(old, new))
    res = swarmbed("run", scn, "--quiet", cwd=tmp_path)
    assert_usage_error(res, "run", *words)
    assert not (tmp_path / "runs").exists()


@pytest.mark.parametrize(
    ("args", "words"),
    [
        (("--controller", "swam"), ("controller 'swam'", "'paper', 'swarm'")),
        (("--controller", "nowhere_ctl:X"), ("cannot import 'nowhere_ctl'", "--controller-path")),
        (("--controller", "relay:Nope", "--controller-path", "examples/relay"), ("has no class 'Nope'",)),
    ],
)
def test_run_with_a_controller_that_cannot_be_loaded_stops_before_any_process(tmp_path, args, words):
    """Checked as the agents will load it, before a folder or a process exists: not robots
    that never come up and a launcher waiting for them."""
    out = tmp_path / "run"
    res = swarmbed("run", "minimal", "--out", out, *args)
    assert_usage_error(res, "run", *words)
    assert not out.exists()
