"""The launcher over real processes: a whole run, determinism, a server killed mid-run, Ctrl-C."""

import contextlib
import json
import os
import signal
import subprocess
import sys
import time
from collections.abc import Iterator
from pathlib import Path

import psutil
import pytest

ROOT = Path(__file__).resolve().parents[2]


def swarmbed(*args, timeout=240, **kw):
    return subprocess.run(
        [sys.executable, "-m", "swarmbed.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout, **kw
    )


def descendants_of_this_test():
    """Every swarmbed process still alive that this test session started."""
    me = psutil.Process()
    return [p for p in me.children(recursive=True) if p.is_running() and p.status() != psutil.STATUS_ZOMBIE]


def no_leftovers(out: Path, timeout_s: float = 10.0):
    """No process of this run folder survives: they all name it on their command line."""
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


@pytest.mark.timeout(300)
def test_a_whole_run_leaves_its_folder_and_no_process(tmp_path):
    out = tmp_path / "run"
    r = swarmbed("run", "minimal", "--out", str(out), "--duration", "2")
    assert r.returncode == 0, r.stdout + r.stderr
    for name in ("run.mcap", "summary.json", "scenario.toml", "secrets/control.json"):
        assert (out / name).exists(), name
    # the launcher kept every other password in memory and piped each child its own
    assert not (out / "credentials.json").exists() and not (out / "zenoh-users.txt").exists()
    assert sorted(p.name for p in (out / "secrets").iterdir()) == ["control.json"]
    assert (out / "secrets" / "control.json").stat().st_mode & 0o777 == 0o600
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ticks"] == 100
    assert len(summary["digest"]) == 64
    assert no_leftovers(out) == []


@pytest.mark.timeout(400)
def test_lockstep_runs_are_deterministic_and_seeds_matter(tmp_path):
    digests = []
    for i, seed in enumerate((5, 5, 6)):
        out = tmp_path / f"run{i}"
        r = swarmbed("run", "minimal", "--out", str(out), "--duration", "2", "--seed", str(seed))
        assert r.returncode == 0, r.stdout + r.stderr
        digests.append(json.loads((out / "summary.json").read_text())["digest"])
    assert digests[0] == digests[1]
    assert digests[0] != digests[2]


@contextlib.contextmanager
def long_run(out: Path, **kw) -> Iterator[subprocess.Popen]:
    """A `swarmbed run` of the minimal scenario that would go on for ten simulated minutes;
    killed on the way out if the test left it running (its children die with it)."""
    proc = subprocess.Popen(
        [sys.executable, "-m", "swarmbed.cli", "run", "minimal", "--out", str(out), "--duration", "600"],
        cwd=ROOT,
        stdout=subprocess.PIPE,
        stderr=subprocess.PIPE,
        text=True,
        **kw,
    )
    try:
        yield proc
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.communicate()


def wait_until_ticking(proc: subprocess.Popen, out: Path, timeout_s: float = 120.0) -> dict[str, psutil.Process]:
    """The launcher's children by verb (router, record, radio, world, agent) once the world ticks."""
    deadline = time.monotonic() + timeout_s
    world_log = out / "logs" / "world.log"
    while time.monotonic() < deadline and "starting" not in (world_log.read_text() if world_log.exists() else ""):
        time.sleep(0.1)  # polling the world's log for its "starting" line: the run is ticking
    assert world_log.exists() and "starting" in world_log.read_text(), "the world never started ticking"
    children: dict[str, psutil.Process] = {}
    for p in psutil.Process(proc.pid).children(recursive=True):
        try:
            cmd = p.cmdline()
        except psutil.Error:
            continue
        verb = next((v for v in ("router", "record", "radio", "world", "agent") if v in cmd), None)
        if verb is not None and str(out) in " ".join(cmd):
            children[f"{verb}-{p.pid}" if verb == "agent" else verb] = p
    return children


# the verb on a server's command line: the recorder is `swarmbed.cli record`
VERB = {"router": "router", "recorder": "record", "radio": "radio", "world": "world"}


@pytest.mark.timeout(300)
@pytest.mark.parametrize("victim", ["world", "radio", "router", "recorder"])
def test_a_server_killed_mid_run_stops_the_run_with_a_message(tmp_path, victim):
    out = tmp_path / "run"
    with long_run(out) as proc:
        target = wait_until_ticking(proc, out).get(VERB[victim])
        assert target is not None, f"the {victim} never started"
        os.kill(target.pid, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 1, stdout + stderr
    assert f"the {victim} process died" in stderr
    assert no_leftovers(out) == []


@pytest.mark.timeout(300)
def test_ctrl_c_mid_run_exits_130_and_stops_every_child(tmp_path):
    out = tmp_path / "run"
    # a terminal of its own: Ctrl-C signals the terminal's foreground process group
    with long_run(out, start_new_session=True) as proc:
        children = wait_until_ticking(proc, out)
        assert {"router", "record", "radio", "world"} <= children.keys(), sorted(children)
        assert any(name.startswith("agent-") for name in children), sorted(children)
        # what Ctrl-C does: SIGINT to the whole group (the children are in sessions of their own)
        os.killpg(proc.pid, signal.SIGINT)
        stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stdout + stderr
    assert "interrupted" in stderr
    _, alive = psutil.wait_procs(list(children.values()), timeout=10)
    assert alive == [], [p.pid for p in alive]
    assert no_leftovers(out) == []
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True and summary["success"] is False
    assert all(code is not None for code in summary["exit_codes"].values()), summary["exit_codes"]


@pytest.mark.timeout(300)
def test_after_the_world_is_sigkilled_the_summary_is_built_from_the_log(tmp_path):
    """The world writes its counters only when it ends; killed, the summary
    says what the log holds (ticks, the digest of its truth frames) instead of 0 ticks."""
    out = tmp_path / "run"
    with long_run(out) as proc:
        world = wait_until_ticking(proc, out)["world"]
        mcap = out / "run.mcap"
        deadline = time.monotonic() + 60
        while time.monotonic() < deadline and (not mcap.exists() or mcap.stat().st_size < 200_000):
            time.sleep(0.1)  # polling the log's size: a chunk per simulated second is flushed
        os.kill(world.pid, signal.SIGKILL)
        stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 1, stdout + stderr
    summary = json.loads((out / "summary.json").read_text())
    assert summary["ticks"] >= 50, summary["ticks"]
    assert summary["from_log"]["truth_frames"] >= 50
    assert summary["success"] is False
    if summary["digest"]:  # frames 0..n all logged: the world's own digest of those ticks
        assert len(summary["digest"]) == 64
    assert no_leftovers(out) == []
