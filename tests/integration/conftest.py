"""Fixtures for tests over real processes on loopback Zenoh (scouting off, free ports).

- `free_port()`                 a free TCP port on 127.0.0.1 (a plain function)
- `run_dir`                     tmp_path with the resolved minimal scenario and fresh credentials
- `router`                      one `swarmbed router` subprocess on a free port: (endpoint, run, run_dir)
- `start_router(...)`           more routers of the same run (a mesh): returns the endpoint
- `open_as(user, endpoint)`     a client session with that user's secret, closed at teardown
- `Inbox`                       a thread-safe sample collector with waits (no bare sleeps)
- `live_run(lr, child)`         a `LocalRun` executing on a thread, entered once `child` is up:
                                (its summary, filled when it ends; the thread)
- `on_time_share(by_s, secs)`   a realtime run's share of ticks on time over some of its seconds

Everything started here is stopped at teardown, and the teardown fails if a router
did not exit cleanly on SIGTERM or a process survives.
"""

from __future__ import annotations

import contextlib
import dataclasses
import os
import selectors
import signal
import socket
import subprocess
import sys
import threading
import time
import uuid
from collections.abc import Callable, Iterator
from pathlib import Path

import psutil
import pytest

from swarmbed.core import bus, credentials
from swarmbed.core.scenario import load

ROOT = Path(__file__).resolve().parents[2]
READY_TIMEOUT_S = 30.0  # two shared cores and other engineers' tests: generous, but bounded
STOP_TIMEOUT_S = 10.0


@contextlib.contextmanager
def live_run(lr, child: str = "router") -> Iterator[tuple[dict, threading.Thread]]:
    """`lr.execute()` on a thread, entered once its `child` process and the launcher's session are up.

    Yields (the summary, filled in when the run ends; the thread, to join). A run still going
    when the block ends is stopped as Ctrl-C stops it.
    """
    result: dict = {}
    runner = threading.Thread(target=lambda: result.update(lr.execute()), daemon=True)
    runner.start()
    try:
        deadline = time.monotonic() + 120
        while child not in lr.children or lr.children[child].popen is None or lr.session is None:
            assert time.monotonic() < deadline and runner.is_alive(), "the run did not start"
            time.sleep(0.05)  # the launcher's thread builds its children: nothing to wait on from here
        yield result, runner
    finally:
        if runner.is_alive():
            lr.stopping.set()
            runner.join(60)


def on_time_share(by_s: list[float], seconds: slice) -> float:
    """The mean of `timing.on_time_by_s` over `seconds` (a slice of the run's simulated seconds)."""
    part = by_s[seconds]
    assert part, f"no second {seconds} in a run of {len(by_s)} s"
    return sum(part) / len(part)


def free_port() -> int:
    """A TCP port on 127.0.0.1 that nothing listens on right now."""
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


@dataclasses.dataclass(frozen=True)
class RunDir:
    path: Path
    run: str
    scenario: Path
    credentials: Path

    def secret(self, user: str) -> Path:
        return credentials.secret_path(self.path, user)


def make_run_dir(path: Path, scenario_name: str = "minimal") -> RunDir:
    """A run folder as the launcher lays it out: scenario.toml (resolved), credentials, secrets."""
    path.mkdir(parents=True, exist_ok=True)
    scenario = load(scenario_name)
    scenario_path = path / "scenario.toml"
    scenario_path.write_text(scenario.to_toml())
    creds_path = credentials.write(path, credentials.generate(scenario))
    return RunDir(path, f"test-{uuid.uuid4().hex[:8]}", scenario_path, creds_path)


@pytest.fixture
def unused_endpoint() -> str:
    """An endpoint nothing listens on (for 'router unreachable' tests)."""
    return f"tcp/127.0.0.1:{free_port()}"


@pytest.fixture
def run_dir(tmp_path) -> RunDir:
    return make_run_dir(tmp_path / "run")


class RouterProcess:
    def __init__(self, rd: RunDir, port: int, connect: list[str], index: int | None, extra: list[str]):
        self.endpoint = f"tcp/127.0.0.1:{port}"
        self.log_path = rd.path / f"router-{port}.log"
        argv = [
            sys.executable,
            "-m",
            "swarmbed.cli",
            "router",
            "--scenario",
            str(rd.scenario),
            "--run",
            rd.run,
            "--credentials",
            str(rd.credentials),
            "--listen",
            self.endpoint,
            *extra,
        ]
        for ep in connect:
            argv += ["--connect", ep]
        if index is not None:
            argv += ["--index", str(index)]
        self._log = open(self.log_path, "wb")
        self.popen = subprocess.Popen(
            argv, cwd=ROOT, stdin=subprocess.DEVNULL, stdout=subprocess.PIPE, stderr=self._log
        )
        self.ready_line = self._wait_ready()

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def _wait_ready(self) -> str:
        sel = selectors.DefaultSelector()
        sel.register(self.popen.stdout, selectors.EVENT_READ)
        deadline = time.monotonic() + READY_TIMEOUT_S
        buf = b""
        try:
            while time.monotonic() < deadline:
                if not sel.select(timeout=max(0.0, deadline - time.monotonic())):
                    break
                chunk = os.read(self.popen.stdout.fileno(), 4096)
                if not chunk:
                    break
                buf += chunk
                for line in buf.decode(errors="replace").splitlines():
                    if line.startswith("READY "):
                        return line
        finally:
            sel.close()
        self.stop()
        raise AssertionError(
            f"router did not print READY within {READY_TIMEOUT_S} s; stdout {buf!r}; log:\n{self.log()}"
        )

    def stop(self) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(signal.SIGTERM)
            try:
                self.popen.wait(STOP_TIMEOUT_S)
            except subprocess.TimeoutExpired:
                self.popen.kill()
                self.popen.wait()
                raise AssertionError(f"router ignored SIGTERM for {STOP_TIMEOUT_S} s; log:\n{self.log()}") from None
        self.popen.stdout.close()
        self._log.close()
        assert not psutil.pid_exists(self.popen.pid) or psutil.Process(self.popen.pid).status() == psutil.STATUS_ZOMBIE
        return self.popen.returncode


@pytest.fixture
def start_router(run_dir):
    """start_router(port=None, connect=(), index=None, extra=()) -> RouterProcess; all stopped at teardown."""
    started: list[RouterProcess] = []

    def start(port: int | None = None, connect=(), index: int | None = None, extra=()) -> RouterProcess:
        r = RouterProcess(run_dir, port or free_port(), list(connect), index, list(extra))
        started.append(r)
        return r

    yield start
    codes = {r.endpoint: r.stop() for r in reversed(started)}
    assert all(c == 0 for c in codes.values()), f"routers did not exit cleanly: {codes}"


@pytest.fixture
def router(start_router, run_dir):
    """One router of the minimal scenario: (endpoint, run name, RunDir)."""
    r = start_router()
    return r.endpoint, run_dir.run, run_dir


@pytest.fixture
def open_as(run_dir):
    """open_as(user, endpoint, password=None) -> zenoh.Session with that user's secret; closed at teardown."""
    sessions = []

    def open_(user: str, endpoint: str, password: str | None = None, timeout_s: float = 10.0):
        secret = credentials.load_secret(run_dir.secret(user))
        if password is not None:
            secret = credentials.Secret(user, password)
        s = bus.open_session([endpoint], secret, timeout_s=timeout_s)
        sessions.append(s)
        return s

    yield open_
    for s in reversed(sessions):
        s.close()


class Inbox:
    """Collects (key, payload) from Zenoh callbacks; `wait_for` blocks on a condition, with a timeout."""

    def __init__(self):
        self._cv = threading.Condition()
        self.samples: list[tuple[str, bytes]] = []

    def __call__(self, key: str, payload: bytes) -> None:
        with self._cv:
            self.samples.append((key, payload))
            self._cv.notify_all()

    def keys(self) -> set[str]:
        with self._cv:
            return {k for k, _ in self.samples}

    def payloads(self, key: str) -> list[bytes]:
        with self._cv:
            return [p for k, p in self.samples if k == key]

    def wait_for(self, predicate: Callable[[Inbox], bool], timeout_s: float = 5.0) -> bool:
        with self._cv:
            return self._cv.wait_for(lambda: predicate(self), timeout=timeout_s)

    def wait_key(self, key: str, timeout_s: float = 5.0) -> bool:
        return self.wait_for(lambda ib: key in ib.keys(), timeout_s)

    def clear(self) -> None:
        with self._cv:
            self.samples.clear()


def until_received(publish: Callable[[], None], inbox: Inbox, key: str, timeout_s: float = 10.0) -> bool:
    """Publish again every 50 ms until `key` arrives: declarations take a moment to cross routers."""
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        publish()
        if inbox.wait_key(key, timeout_s=0.05):
            return True
    return False


@pytest.fixture
def inbox_factory():
    return Inbox


@pytest.fixture
def warm_up():
    """until_received(publish, inbox, key, timeout_s): the positive control every ACL test starts with."""
    return until_received
