"""The launcher stopped by a signal: the world exits 0 on a clean stop, and a second Ctrl-C
during the ordered stop does not abort it (every child stopped, summary.json written)."""

import json
import os
import signal
import subprocess
import time

import psutil
import pytest
from test_launcher import long_run, no_leftovers, wait_until_ticking


def _exited(p: psutil.Process, timeout_s: float) -> bool:
    """Whether `p` (the launcher's child, so a zombie until the launcher reaps it) has exited."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if p.status() == psutil.STATUS_ZOMBIE:
                return True
        except psutil.NoSuchProcess:
            return True
        time.sleep(0.05)  # polling its status: not our child, so nothing to wait on
    return False


def _all_stopped(procs: list[psutil.Process], timeout_s: float) -> bool:
    """Whether every process in `procs` is in the stopped state (SIGSTOP taken)."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        if all(p.status() == psutil.STATUS_STOPPED for p in procs):
            return True
        time.sleep(0.02)  # polling their state: nothing to wait on
    return False


@pytest.mark.timeout(300)
def test_ctrl_c_twice_with_the_agents_stalled_stops_the_world_cleanly_and_every_child(tmp_path):
    out = tmp_path / "run"
    agents: list[psutil.Process] = []
    with long_run(out, start_new_session=True) as proc:
        try:
            children = wait_until_ticking(proc, out)
            agents = [p for name, p in children.items() if name.startswith("agent-")]
            assert agents, sorted(children)
            # Stalled agents (stopped behind the launcher's back) keep the world waiting in
            # its lockstep barrier and keep the SIGTERM the launcher sends them pending: the
            # world is stopped there, and hears the radio's liveliness token go right after.
            # A stop, not a death: the world must exit 0 (it raised "the radio ... died").
            for a in agents:
                a.send_signal(signal.SIGSTOP)
            # every agent stopped: the world waits for their answers within a tick (the watchdog is 5 s)
            assert _all_stopped(agents, 10), "the agents did not stop on SIGSTOP"
            os.killpg(proc.pid, signal.SIGINT)
            assert _exited(children["world"], 30), "the world did not stop"
            # the launcher is still waiting for the stalled agents: a second Ctrl-C must not abort that
            os.killpg(proc.pid, signal.SIGINT)
            with pytest.raises(subprocess.TimeoutExpired):
                proc.wait(timeout=0.5)  # "a second Ctrl-C aborted the launcher's ordered stop" otherwise
        finally:
            for a in agents:
                try:
                    a.send_signal(signal.SIGCONT)
                except psutil.Error:
                    pass
        stdout, stderr = proc.communicate(timeout=120)
    assert proc.returncode == 130, stdout + stderr
    assert no_leftovers(out) == []
    summary = json.loads((out / "summary.json").read_text())
    assert summary["interrupted"] is True
    codes = summary["exit_codes"]
    assert codes["world"] == 0, (codes, (out / "logs" / "world.log").read_text()[-2000:])
    assert all(code is not None for code in codes.values()), codes
