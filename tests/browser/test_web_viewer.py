"""`swarmbed replay RUN --web` and `swarmbed run --view web` (local and docker), watched in
headless Chromium: the served page starts the viewer, and the run's entities, timeline and
events are in the browser's own copy of the recording (see conftest.py)."""

from __future__ import annotations

import json
import queue
import signal
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path
from urllib.parse import unquote

import psutil
import pytest

from swarmbed.tools.mcap_read import read_run

ROOT = Path(__file__).resolve().parents[2]
SWARMBED = [sys.executable, "-m", "swarmbed.cli"]
URL_TIMEOUT_S = 120.0
STOP_TIMEOUT_S = 30.0


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def port_free(port: int) -> bool:
    """Nothing listens on it (a bind would still meet the browser's closed connections in TIME_WAIT)."""
    with socket.socket() as s:
        s.settimeout(2.0)
        return s.connect_ex(("127.0.0.1", port)) != 0


class Swarmbed:
    """A `swarmbed` command line in its own process; its output lines, read as they come."""

    def __init__(self, *argv: str):
        self.proc = subprocess.Popen(
            SWARMBED + list(argv),
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=subprocess.PIPE,
            stderr=subprocess.STDOUT,
            text=True,
        )
        self.lines: list[str] = []
        self._q: queue.Queue[str | None] = queue.Queue()
        threading.Thread(target=self._read, daemon=True).start()

    def _read(self) -> None:
        for line in self.proc.stdout:
            self._q.put(line.rstrip("\n"))
        self._q.put(None)

    def wait_line(self, text: str, timeout_s: float = URL_TIMEOUT_S) -> str:
        for line in self.lines:
            if text in line:
                return line
        deadline = time.monotonic() + timeout_s
        while time.monotonic() < deadline:
            try:
                line = self._q.get(timeout=max(0.01, deadline - time.monotonic()))
            except queue.Empty:
                break
            if line is None:
                break
            self.lines.append(line)
            if text in line:
                return line
        raise AssertionError(f"no line with {text!r} in {timeout_s:.0f} s; the output:\n" + "\n".join(self.lines[-30:]))

    def url(self) -> str:
        return self.wait_line("web viewer: open ").split("open ", 1)[1].strip()

    def interrupt(self) -> int:
        """Ctrl-C, as a terminal sends it; the exit code."""
        self.proc.send_signal(signal.SIGINT)
        return self.proc.wait(STOP_TIMEOUT_S)

    def descendants(self) -> list[psutil.Process]:
        try:
            return psutil.Process(self.proc.pid).children(recursive=True)
        except psutil.NoSuchProcess:
            return []

    def close(self) -> None:
        if self.proc.poll() is None:
            kids = self.descendants()
            self.proc.kill()
            self.proc.wait(STOP_TIMEOUT_S)
            psutil.wait_procs(kids, timeout=STOP_TIMEOUT_S)  # they die with their parent
        self.proc.stdout.close()


def listening(procs: list[psutil.Process]) -> list[tuple[str, int]]:
    out = []
    for p in procs:
        try:
            out += [(c.laddr.ip, c.laddr.port) for c in p.net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN]
        except psutil.NoSuchProcess:
            pass
    return out


@pytest.fixture(scope="module")
def corridor_run(tmp_path_factory) -> Path:
    """A real run of the paper's corridor, shortened (real processes, lockstep)."""
    out = tmp_path_factory.mktemp("corridor") / "run"
    proc = subprocess.run(
        SWARMBED + ["run", "paper_corridor", "--duration", "8", "--out", str(out), "--quiet"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert proc.returncode == 0, proc.stdout + proc.stderr
    return out


def test_replay_web_serves_the_run_to_a_browser(corridor_run, page, tmp_path):
    web_port, grpc_port = free_port(), free_port()
    cli = Swarmbed("replay", str(corridor_run), "--web", "--port", str(web_port), "--grpc-port", str(grpc_port))
    try:
        url = cli.url()
        assert url.startswith(f"http://127.0.0.1:{web_port}/?url=")
        assert unquote(url.split("?url=", 1)[1]) == f"rerun+http://127.0.0.1:{grpc_port}/proxy"
        tunnel = cli.wait_line("ssh -N")
        assert f"-L {web_port}:127.0.0.1:{web_port}" in tunnel and f"-L {grpc_port}:127.0.0.1:{grpc_port}" in tunnel
        # the page and the data on loopback only: nothing of the run on the network by default
        sockets = listening(cli.descendants())
        assert {p for _, p in sockets} >= {web_port, grpc_port}
        assert {ip for ip, _ in sockets} == {"127.0.0.1"}

        run = read_run(corridor_run / "run.mcap", frames=True)
        ticks = set(run.truth[0].tick.tolist())

        def ready(c):  # the whole run: every pose of robot 0, every event
            return len(c.get("/world/robots/0", {}).get("ticks", ())) >= len(ticks) and c.get("/events", {}).get(
                "rows", 0
            ) >= len(run.events)

        page.open_viewer(url)
        got = page.wait_recording(tmp_path / "in-browser.rrd", ready)
        for k in run.robot_ids:
            assert got[f"/world/robots/{k}"]["ticks"] == set(run.truth[k].tick.tolist())
            assert got[f"/plots/altitude/{k}"]["rows"] == len(run.truth[k].tick)
        assert got["/world/room/walls"]["static"]
        assert got["/events"]["rows"] == len(run.events) > 0
        assert {"/world/ir_links", "/world/radio/delivered", "/world/beacon_net"} <= set(got)

        # drawn: the run's page looks nothing like the viewer's empty start page
        shot = page.screenshot(tmp_path / "run.png")
        page.open_viewer(f"http://127.0.0.1:{web_port}/")
        blank = page.screenshot(tmp_path / "blank.png")
        assert page.differing_fraction(shot, blank) > 0.10

        kids = cli.descendants()
        assert cli.interrupt() == 0  # Ctrl-C is how it ends: a clean stop, not an error
        psutil.wait_procs(kids, timeout=STOP_TIMEOUT_S)
        assert not [p for p in kids if p.is_running()]
        assert port_free(web_port) and port_free(grpc_port)
    finally:
        cli.close()


def test_live_run_streams_to_a_browser_and_ctrl_c_stops_everything(page, tmp_path):
    """`swarmbed run --view web`: the browser sees the robots move while the run goes on."""
    out = tmp_path / "live"
    web_port, grpc_port = free_port(), free_port()
    cli = Swarmbed(
        "run",
        "minimal",
        "--clock",
        "realtime",
        "--duration",
        "300",
        "--out",
        str(out),
        "--quiet",
        "--view",
        "web",
        "--web-port",
        str(web_port),
        "--web-grpc-port",
        str(grpc_port),
    )
    try:
        url = cli.url()
        assert url.startswith(f"http://127.0.0.1:{web_port}/")
        page.open_viewer(url)
        got = page.wait_recording(
            tmp_path / "live.rrd",
            lambda c: all(len(c.get(f"/world/robots/{k}", {}).get("ticks", ())) >= 5 for k in (0, 1)),
        )
        assert not (out / "summary.json").exists()  # live: the run is still going
        assert got["/world/room/walls"]["static"]
        kids = cli.descendants()
        assert cli.interrupt() == 130  # the run interrupted, as without --view
        psutil.wait_procs(kids, timeout=STOP_TIMEOUT_S)
        assert not [p for p in kids if p.is_running()]
        assert port_free(web_port) and port_free(grpc_port)
        assert json.loads((out / "summary.json").read_text())["interrupted"] is True
    finally:
        cli.close()


def _docker_ok() -> bool:
    try:
        return subprocess.run(["docker", "info"], capture_output=True, timeout=20).returncode == 0
    except (FileNotFoundError, subprocess.TimeoutExpired):
        return False


@pytest.mark.docker
@pytest.mark.timeout(1500)  # a cold image build (CI's first docker test) takes minutes
@pytest.mark.skipif(not _docker_ok(), reason="no Docker engine answers `docker info`")
def test_docker_run_view_web_reaches_the_host_browser(page, tmp_path):
    """`swarmbed run --backend docker --view web`: the robots in containers, the viewer on
    the host's loopback, fed through the router the compose file publishes there."""
    out = tmp_path / "docker"
    web_port, grpc_port = free_port(), free_port()
    cli = Swarmbed(
        "run",
        "minimal",
        "--backend",
        "docker",
        "--clock",
        "realtime",
        "--duration",
        "20",
        "--out",
        str(out),
        "--view",
        "web",
        "--web-port",
        str(web_port),
        "--web-grpc-port",
        str(grpc_port),
    )
    run_name = None
    try:
        url = cli.url()
        cli.wait_line("still serves", timeout_s=1200)  # the run in containers is over; the viewer stays
        run_name = json.loads((out / "run.json").read_text())["run"]
        page.open_viewer(url)

        def to_the_end(c):  # the run is over: the proxy holds it all, the page gets it in order
            ticks = [c.get(f"/world/robots/{k}", {}).get("ticks", set()) for k in (0, 1)]
            return all(len(t) >= 20 and max(t) > 900 for t in ticks)

        got = page.wait_recording(tmp_path / "docker.rrd", to_the_end)  # 1000 ticks, at most 10 frames a second
        assert got["/world/room/walls"]["static"]
        assert cli.interrupt() == 0
        assert port_free(web_port) and port_free(grpc_port)
    finally:
        cli.close()
        if run_name:
            left = subprocess.run(
                ["docker", "ps", "-aq", "--filter", f"label=swarmbed.run={run_name}"], capture_output=True, text=True
            ).stdout.split()
            if left:
                subprocess.run(["docker", "rm", "-f", *left], capture_output=True)
            assert not left, f"containers of {run_name} left behind: {left}"
