"""`swarmbed record` over a real router: what the world, the radio and the robots publish
arrives in run.mcap, read back with the plain `mcap` reader and the protobuf decoder;
a SIGKILL loses at most the last chunk."""

from __future__ import annotations

import json
import math
import os
import signal
import subprocess
import sys
import threading
import time
from collections import Counter
from pathlib import Path

import pytest
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from swarmbed.core import bus, credentials, wire
from swarmbed.core.outbox import Outbox
from swarmbed.core.scenario import TICK_S
from swarmbed.tools import mcap_read, replay

ROOT = Path(__file__).resolve().parents[2]
READY_S = 30.0


class Recorder:
    """`swarmbed record` as a subprocess, ready once its liveliness token is up."""

    def __init__(self, endpoint: str, run: str, rd, watcher):
        self.out = rd.path
        self.log_path = rd.path / "recorder.log"
        self._log = open(self.log_path, "wb")
        self.popen = subprocess.Popen(
            [
                sys.executable,
                "-m",
                "swarmbed.cli",
                "record",
                "--scenario",
                str(rd.scenario),
                "--run",
                run,
                "--connect",
                endpoint,
                "--secret",
                str(rd.secret("recorder")),
                "--out",
                str(rd.path),
            ],
            cwd=ROOT,
            stdin=subprocess.DEVNULL,
            stdout=self._log,
            stderr=self._log,
        )
        self.up = threading.Event()
        self._watch = bus.watch_alive(watcher, wire.Keys(run), self._on_alive)
        if not self.up.wait(READY_S):
            self.kill()
            raise AssertionError(f"the recorder did not declare alive/recorder in {READY_S} s:\n{self.log()}")

    def _on_alive(self, who: str, is_alive: bool) -> None:
        if who == "recorder" and is_alive:
            self.up.set()

    def log(self) -> str:
        return self.log_path.read_text(errors="replace")

    def stop(self, sig=signal.SIGTERM, timeout_s: float = 30.0) -> int:
        if self.popen.poll() is None:
            self.popen.send_signal(sig)
        try:
            code = self.popen.wait(timeout_s)
        except subprocess.TimeoutExpired:
            self.kill()
            raise AssertionError(f"the recorder ignored {sig!r}:\n{self.log()}") from None
        self._watch.undeclare()
        self._log.close()
        return code

    def kill(self) -> None:
        if self.popen.poll() is None:
            self.popen.kill()
            self.popen.wait()


@pytest.fixture
def recorder(router, open_as):
    endpoint, run, rd = router
    started = []

    def start() -> Recorder:
        r = Recorder(endpoint, run, rd, open_as("control", endpoint))
        started.append(r)
        return r

    yield start
    for r in started:
        r.kill()


PACE_S = 0.021  # between two ticks of the synthetic run: over one tick of wall time


def _publish_run(outboxes, robots: list[int], ticks: int, first_tick: int = 0, swarm: int = 0) -> Counter:
    """A lockstep-shaped run from the world, the radio and each robot's own session; the messages per key.

    `swarm` extra robots are sensed by the world only (the world may publish any robot's
    sense frame): the load of a big swarm without a session per robot.
    """
    world, radio, robot = outboxes["world"], outboxes["radio"], outboxes["robots"]
    keys = world.keys
    sent: Counter = Counter()

    def send(box, key, msg):
        box.outbox.send(key, msg)
        sent[key] += 1

    next_tick_s = time.monotonic()
    for tick in range(first_tick, first_tick + ticks):
        # a robot's key brings the recorder at most a few messages a tick of wall time
        # (recorder.ROBOT_MESSAGES_PER_TICK): one tick at a time, as a run does
        while time.monotonic() < next_tick_s:
            pass
        next_tick_s = time.monotonic() + PACE_S
        t = tick * TICK_S
        send(world, keys.clock, wire.Clock(tick, t, int(wire.ClockMode.LOCKSTEP), int(wire.RunState.RUNNING)))
        for k in list(robots) + list(range(100, 100 + swarm)):
            dets = [wire.IrDetection(j, 1.0 + 0.1 * j, 0.2 * j, 0.0) for j in robots if j != k]
            send(world, keys.sense(k), wire.Sense(k, tick, t, dets, [3.0] * 8, 1.0, 1.5, 0, 0.9, 1))
        for k in robots:
            send(robot[k], keys.cmd(k), wire.Cmd(k, tick, 0.01, 0.0, 0.0, 1.0, wire.CMD_MOTORS_ON, 1))
            send(robot[k], keys.tx(k), wire.Tx(tick, int(wire.Medium.RADIO), wire.BROADCAST, bytes([k, tick % 256])))
            send(
                robot[k],
                keys.telemetry(k),
                wire.Telemetry(
                    k, tick, int(wire.Role.EXPLORER), "waypoint", 0, [1.0, 0.0, 1.0], 1, 2, -1, {"pitch_v": 0.01}
                ),
            )
        send(radio, keys.radio_tick, wire.RadioTick(tick, list(robots)))
        for k in robots:
            send(
                radio,
                keys.rx(k),
                wire.Rx(k, tick + 1, [wire.RxPacket(j, 0, -1, tick, b"hi") for j in robots if j != k]),
            )
        send(
            world,
            keys.truth,
            wire.Truth(
                tick,
                t,
                [
                    wire.RobotTruth(k, 1.0 + k + 0.1 * math.cos(t), 0.0, 1.0, 0.0, 0, 0, 0, 0, 0, 0.9, 1.0, 1)
                    for k in robots
                ],
            ),
        )
        if tick % 20 == 5:
            send(
                radio,
                keys.events,
                wire.Event(tick, t, "radio", "dropped", [robots[0]], {"reason": "range", "count": 1}),
            )
    return sent


class Box:
    def __init__(self, session, run):
        self.session = session
        self.outbox = Outbox(session)
        self.keys = wire.Keys(run)


@pytest.fixture
def publishers(router, open_as):
    endpoint, run, rd = router

    def make(robots):
        return {
            "world": Box(open_as("world", endpoint), run),
            "radio": Box(open_as("radio", endpoint), run),
            "robots": {k: Box(open_as(credentials.robot_user(k), endpoint), run) for k in robots},
        }

    return make


def test_every_message_recorded_and_readable_by_plain_tools(router, recorder, publishers):
    endpoint, run, rd = router
    robots = [0, 1]  # the minimal scenario
    rec = recorder()
    boxes = publishers(robots)
    sent = _publish_run(boxes, robots, ticks=120, swarm=98)  # sense frames for 100 robots
    # one malformed message: counted, logged, never recorded
    boxes["world"].session.put(boxes["world"].keys.events, b"\x08\x01garbage")
    assert rec.stop() == 0, rec.log()

    counters = json.loads((rd.path / "parts" / "recorder.json").read_text())
    assert counters["gaps_total"] == 0, counters["gaps_by_key"]
    assert counters["malformed"] == 1
    assert counters["messages_total"] == sum(sent.values())
    assert counters["bytes_written"] == (rd.path / "run.mcap").stat().st_size

    prefix = f"swarmbed/{run}/"
    with open(rd.path / "run.mcap", "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        counts = {c.topic: summary.statistics.channel_message_counts.get(cid, 0) for cid, c in summary.channels.items()}
        assert {k.removeprefix(prefix): n for k, n in sent.items()} == {
            t: n for t, n in counts.items() if not t.startswith("/")
        }
        assert counts["/tf"] == counts["/robots/points"] == 120 and counts["/log"] == sent[prefix + "events"]
        assert counts["/room"] == 1 and counts["/robots"] >= 1
        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        assert meta["swarmbed"]["run"] == run
        assert meta["swarmbed"]["scenario_toml"] == rd.scenario.read_text()
        assert meta["swarmbed"]["seed"] == "1" and meta["swarmbed"]["version_zenoh"].startswith("1.")
        tf = [m for _, _, _, m in reader.iter_decoded_messages(topics=["/tf"])]
        assert [t.child_frame_id for t in tf[0].transforms] == ["robot/0", "robot/1"]
        assert tf[-1].transforms[1].translation.x == pytest.approx(2.0 + 0.1 * math.cos(119 * TICK_S))
        for _, _channel, message in reader.iter_messages(topics=["robot/1/sense"]):
            doc = json.loads(message.data)
            assert doc["robot_id"] == 1 and message.publish_time == doc["tick"] * 20_000_000
            assert message.log_time > 1.7e18  # receive time: wall clock, ns since the epoch

    run_log = mcap_read.read_run(rd.path / "run.mcap")
    assert not run_log.truncated and run_log.run == run
    assert len(run_log.truth[1]) == 120 and run_log.counts["sense"] == 100 * 120
    assert [e.kind for e in run_log.events] == ["dropped"] * 6


def test_sigkill_loses_at_most_the_last_chunk(router, recorder, publishers):
    endpoint, run, rd = router
    robots = [0, 1]
    rec = recorder()
    boxes = publishers(robots)
    sent = _publish_run(boxes, robots, ticks=110)  # the clock of ticks 50 and 100 closed two chunks
    path = rd.path / "run.mcap"
    deadline = time.monotonic() + 30
    got = 0
    while time.monotonic() < deadline:  # wait on the event "two seconds are on disk"
        try:
            got = len(mcap_read.read_run(path).truth.get(1, ()))
        except mcap_read.McapReadError:
            got = 0
        if got >= 100:
            break
        time.sleep(0.1)  # polling the file between checks: the recorder has no other signal
    assert got >= 100, rec.log()
    assert rec.stop(signal.SIGKILL) == -signal.SIGKILL

    run_log = mcap_read.read_run(path)
    assert run_log.truncated and run_log.warnings
    n = len(run_log.truth[1])
    assert 110 - n <= 1 / TICK_S  # at most one chunk (a second of run) lost
    assert 2 * n <= run_log.counts["sense"] <= 2 * (n + 1)  # a chunk may end inside a tick
    assert run_log.info["run"] == run and sent[wire.Keys(run).truth] == 110
    stats = replay.replay(path, rd.path / "killed.rrd")
    assert stats.pose_frames == 2 * n

    # `swarmbed report` reads the same cut file: a warning, then metrics.json from what it holds
    assert not (rd.path / "metrics.json").exists()
    res = subprocess.run(
        [sys.executable, "-m", "swarmbed.cli", "report", str(rd.path), "--no-plots"],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert res.returncode == 0, res.stderr
    assert f"warning: {rd.path}/run.mcap is cut short" in res.stderr, res.stderr
    metrics = json.loads((rd.path / "metrics.json").read_text())
    assert metrics["groups"]["."]["runs"] == [str(rd.path)]
    assert metrics["groups"]["."]["scenario"] == "minimal" and metrics["groups"]["."]["robots"] == 2  # the metadata


def _free_port() -> int:
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


# the server is stopped by SIGTERM, so the file it saved has no footer: read by stream(), as here
@pytest.mark.filterwarnings("ignore:RRD file has no footer")
def test_live_view_streams_the_run_to_a_viewer(router, publishers, tmp_path):
    """`swarmbed run --view`: a headless Rerun server saving what it receives stands in for the viewer."""
    from rerun.chunk import RrdReader

    endpoint, run, rd = router
    port = _free_port()
    saved = tmp_path / "live.rrd"
    # its own process group: the `rerun` script runs the viewer binary as a child, and both must go
    server = subprocess.Popen(
        [str(Path(sys.executable).with_name("rerun")), "--port", str(port), "--save", str(saved)],
        stdin=subprocess.DEVNULL,
        stdout=subprocess.DEVNULL,
        stderr=subprocess.DEVNULL,
        start_new_session=True,
    )
    view = None
    try:
        url = f"rerun+http://127.0.0.1:{port}/proxy"
        deadline = time.monotonic() + READY_S
        while not replay.viewer_reachable(url) and time.monotonic() < deadline:
            time.sleep(0.1)  # polling the port until the server listens
        view = replay.stream_live(rd, None, url=url, connect=[endpoint])
        assert view is not None
        boxes = publishers([0, 1])
        keys = wire.Keys(run)
        for tick in range(5):  # one frame at a time: the view keeps at most 10 a second
            before = view.frames
            deadline = time.monotonic() + 10
            while view.frames == before and time.monotonic() < deadline:
                boxes["world"].outbox.send(
                    keys.truth,
                    wire.Truth(
                        tick,
                        tick * TICK_S,
                        [wire.RobotTruth(k, 1.0 + k + tick, 0.0, 1.0, 0.0, 0, 0, 0, 0, 0, 0.9, 1.0, 1) for k in (0, 1)],
                    ),
                )
                time.sleep(0.05)  # the view's own rate limit decides; this only paces the retries
            assert view.frames > before
    finally:
        if view is not None:
            view.close()
        os.killpg(server.pid, signal.SIGTERM)
        server.wait(30)
        group_gone = time.monotonic() + 10
        while time.monotonic() < group_gone:
            try:
                os.killpg(server.pid, 0)
            except ProcessLookupError:
                break
            time.sleep(0.05)  # until the binary has exited too
        else:
            os.killpg(server.pid, signal.SIGKILL)
            raise AssertionError("the rerun server ignored SIGTERM")
    paths: dict[str, int] = {}
    for ch in RrdReader(saved).stream():
        paths[ch.entity_path] = paths.get(ch.entity_path, 0) + (0 if ch.is_static else ch.num_rows)
    assert "/world/room/walls" in paths
    assert paths.get("/world/robots/0", 0) >= 5 and paths.get("/world/robots/1", 0) >= 5
