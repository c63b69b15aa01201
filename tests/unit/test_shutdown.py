"""swarmbed.core.shutdown: a burst of SIGTERM/SIGINT stops a waiting process, never deadlocks it.

The old pattern, `signal.signal(sig, lambda *_: event.set())` on a `threading.Event`, hangs
this child for good (the handler waits for the Event's lock, held by the main thread it
interrupted inside `wait()`); `Stop` takes no lock in the handler.
"""

from __future__ import annotations

import os
import signal
import subprocess
import sys
import threading
import time
from pathlib import Path

import pytest

from swarmbed.core import shutdown

REPO = Path(__file__).resolve().parents[2]

# Waits as the servers' loops do, and keeps waiting for a second after the first signal,
# in short waits, so that the rest of the burst lands while the main thread is inside wait()
CHILD = """
import sys, time
from swarmbed.core import shutdown
stop = shutdown.on_signals()
print("ready", flush=True)
stop.wait()
t_end = time.monotonic() + 1.0
while time.monotonic() < t_end:
    stop.wait(0.001)
# the rest of a burst that outlasts the second must not kill the interpreter as it exits
# (Python puts the default handlers back then): what is tested is the waiting above
import signal
for sig in shutdown.SIGNALS:
    signal.signal(sig, signal.SIG_IGN)
print("stopped", flush=True)
"""


@pytest.mark.parametrize("sigs", [(signal.SIGTERM,), (signal.SIGTERM, signal.SIGINT)], ids=["term", "term+int"])
def test_a_burst_of_signals_stops_a_waiting_process_within_seconds(sigs):
    proc = subprocess.Popen(
        [sys.executable, "-c", CHILD], cwd=REPO, stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True
    )
    try:
        assert proc.stdout.readline().strip() == "ready", proc.stderr.read()
        t0 = time.monotonic()
        for i in range(3000):  # spread over about half a second, most of the child's waiting second
            try:
                os.kill(proc.pid, sigs[i % len(sigs)])
            except ProcessLookupError:
                break
            if i % 100 == 0:
                time.sleep(0.015)
        stdout, stderr = proc.communicate(timeout=5)
        elapsed = time.monotonic() - t0
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, stderr
    assert "stopped" in stdout
    assert elapsed < 5


def test_wait_times_out_false_then_set_from_another_thread_wakes_every_waiter():
    stop = shutdown.Stop()
    t0 = time.monotonic()
    assert stop.wait(0.05) is False and not stop.is_set()
    assert time.monotonic() - t0 >= 0.04
    woken = []
    waiters = [threading.Thread(target=lambda: woken.append(stop.wait(10))) for _ in range(3)]
    for w in waiters:
        w.start()
    stop.set()
    for w in waiters:
        w.join(5)
    assert woken == [True, True, True]
    assert stop.is_set() and stop.wait() is True and stop.wait(0) is True


def test_many_sets_never_block_on_a_full_pipe():
    stop = shutdown.Stop()
    for _ in range(200_000):  # far past a pipe's 64 KiB
        stop.set()
    assert stop.wait(0)
