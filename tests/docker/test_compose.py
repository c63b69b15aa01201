"""Compose: the generated file is what docker-compose accepts, each container sees only its
own secret, and whole runs go through it — the corridor to a valid MCAP on the host, two
routers meshed, robots killed on purpose."""

from __future__ import annotations

import dataclasses
import json
import os
import shutil
import subprocess
import sys
import threading
import time

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from swarmbed.core.scenario import load
from swarmbed.tools.deploy import compose


@pytest.fixture
def compose_run(tmp_path, image, containers):
    """write_compose(...) for a test, and everything it starts removed afterwards."""
    made = []

    def make(scenario, **kw):
        rd, path = compose.write_compose(scenario, tmp_path / "run", tmp_path / "compose.yaml", image=image, **kw)
        made.append(rd.run)
        return rd, path

    yield make
    for run in made:
        containers.remove(run)


def _compose(path, *args, timeout=120):
    spec = yaml.safe_load(path.read_text())
    argv = compose.compose_command() + ["-p", spec["x-swarmbed"]["project"], "-f", str(path), *args]
    return subprocess.run(argv, capture_output=True, text=True, timeout=timeout)


def test_docker_compose_accepts_the_file(compose_run):
    _rd, path = compose_run(load("paper_corridor"), zones=2)
    out = _compose(path, "config", "-q")
    assert out.returncode == 0, out.stderr


def test_each_container_sees_only_its_own_secret(compose_run):
    rd, path = compose_run(load("paper_corridor"))
    look = "ls -A /run /run/secrets; echo; wc -c < /run/credentials.json 2>/dev/null || echo no-credentials"
    seen = {}
    for service in ("world", "robot-2", "router"):
        out = _compose(path, "run", "--rm", "--no-deps", "-T", "--entrypoint", "sh", service, "-c", look)
        assert out.returncode == 0, out.stderr
        seen[service] = out.stdout
    world_secrets = seen["world"].split("/run/secrets:")[1].split()
    assert world_secrets[:1] == ["world.json"] and world_secrets[1] == "0"  # own secret; credentials.json empty
    assert "run.json" in seen["world"]  # the run folder itself is there
    robot = seen["robot-2"].split("/run/secrets:")[1].split()
    assert robot[0] == "robot-2.json" and "no-credentials" in seen["robot-2"]
    assert "run.json" not in seen["robot-2"]
    assert "credentials.json" in seen["router"].split("/run/secrets:")[1]
    assert rd.path.joinpath("zenoh-users.txt").exists() is False  # the router's dictionary stays in its tmpfs


def _assert_valid_mcap(path, robots):
    """A finalised MCAP (summary, indexes) with the clock and every robot in it, and every
    message readable back through its index (a record the recorder failed to write once left
    an index entry pointing into nothing: `mcap.exceptions.RecordLengthLimitExceeded`)."""
    from swarmbed.tools.mcap_read import read_run

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "no summary: the recorder did not finalise the file"
        topics = {ch.topic for ch in summary.channels.values()}
        counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        read = sum(1 for _ in reader.iter_messages())
    assert read == summary.statistics.message_count, (read, summary.statistics.message_count)
    assert any(t.endswith("clock") for t in topics), topics
    for k in robots:
        assert any(f"robot/{k}/" in t and counts.get(t, 0) > 0 for t in topics), (k, sorted(topics)[:20])
    log = read_run(path)
    assert not log.truncated and not log.warnings, log.warnings
    return counts


def _assert_no_tracebacks(logs_dir):
    """No process of the run failed inside (an exception the process caught and carried on
    from still leaves a robot silent for the world's watchdog, and the run off its course)."""
    failed = {}
    for p in sorted(logs_dir.glob("*.log")):
        text = p.read_text(errors="replace")
        if "Traceback" in text:
            lines = text.splitlines()
            last = next(ln for ln in reversed(lines) if ln and not ln.startswith(" "))
            failed[p.name] = f"{text.count('Traceback')} tracebacks, the last: {last}"
    assert not failed, failed


@pytest.mark.slow
def test_corridor_through_compose_gives_a_valid_mcap(compose_run, image, containers):
    sc = load("paper_corridor")
    rd, path = compose_run(sc)
    t0 = time.monotonic()
    code = compose.run_compose(path, rd.path, timeout_s=300)
    took = time.monotonic() - t0
    print(f"corridor through compose: exit {code} in {took:.0f} s")
    logs = {p.name: p.read_text()[-1500:] for p in rd.logs.glob("*.log")}
    assert code == 0, logs.get("world.log", logs)
    _assert_no_tracebacks(rd.logs)
    counts = _assert_valid_mcap(rd.mcap, sc.robot_ids)
    clock = next(n for t, n in counts.items() if t.endswith("clock"))
    assert clock >= sc.ticks * 0.99, (clock, sc.ticks)  # lockstep: every tick of the run was recorded
    assert {"world.log", "router.log", "recorder.log", "robot-2.log"} <= set(logs)
    meta = json.loads((rd.path / "run.json").read_text())
    assert meta["backend"] == "docker" and meta["endpoint"].startswith("tcp/127.0.0.1:")
    assert containers.leftovers(rd.run) == []  # run_compose took its containers and networks down
    # lockstep: the containers' ground truth is the local launcher's, bit for bit. The local
    # run is the image's own code (`swarmbed run` in one container, loopback only): this
    # tree is edited while the suite runs, and the image holds the code the compose run ran
    local = rd.path.parent / "local"
    local.mkdir()
    shutil.copy(rd.scenario, local / "scenario.in.toml")
    out = subprocess.run(
        [
            "docker",
            "run",
            "--rm",
            "--network",
            "none",
            "--user",
            f"{os.getuid()}:{os.getgid()}",
            "--label",
            f"swarmbed.run={rd.run}",
            "-v",
            f"{local}:/out",
            image,
            "run",
            "/out/scenario.in.toml",
            "--out",
            "/out/run",
            "--quiet",
        ],
        capture_output=True,
        text=True,
        timeout=300,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    digest = json.loads((rd.parts / "world.json").read_text())["digest"]
    assert digest == json.loads((local / "run" / "parts" / "world.json").read_text())["digest"]


@pytest.mark.slow
def test_two_routers_meshed_in_compose(compose_run):
    """Two zones: robot 2 reaches the world through router-1 → router; the run still completes."""
    sc = load("paper_corridor").replace(duration_s=6.0)
    rd, path = compose_run(sc, zones=2)
    spec = yaml.safe_load(path.read_text())
    assert "router-1" in spec["services"][f"robot-{sc.robot_ids[-1]}"]["command"][-3]
    code = compose.run_compose(path, rd.path, timeout_s=300)
    logs = {p.name: p.read_text()[-1500:] for p in rd.logs.glob("*.log")}
    assert code == 0, logs.get("world.log", logs)
    _assert_no_tracebacks(rd.logs)
    _assert_valid_mcap(rd.mcap, sc.robot_ids)
    assert "router-1.log" in logs


class ClockWatch:
    """The run's simulated clock, seen from the host through the router's published port."""

    def __init__(self, rd):
        self.rd = rd
        self.tick = -1
        self.cond = threading.Condition()
        self.session = None

    def wait_tick(self, tick: int, timeout_s: float) -> bool:
        from swarmbed.core import bus, credentials, wire

        deadline = time.monotonic() + timeout_s
        while self.session is None:  # run_compose publishes the endpoint once the router is up
            endpoint = json.loads((self.rd.path / "run.json").read_text()).get("endpoint")
            if endpoint:
                self.session = bus.open_session([endpoint], credentials.load_secret(self.rd.secret("control")))
                bus.subscribe(self.session, wire.Keys(self.rd.run).clock, self._on_clock)
            elif time.monotonic() > deadline:
                return False
            else:
                time.sleep(0.2)
        with self.cond:
            return self.cond.wait_for(lambda: self.tick >= tick, max(0.0, deadline - time.monotonic()))

    def _on_clock(self, _key, payload):
        from swarmbed.core import wire

        clock = wire.decode(payload, wire.Clock)
        with self.cond:
            self.tick = clock.tick
            self.cond.notify_all()

    def close(self):
        if self.session is not None:
            self.session.close()


def _fault_events(log, kind):
    return [e for e in log.events if e.kind == "fault" and e.detail.get("fault") == kind]


@pytest.mark.slow
def test_container_faults_scheduled_and_live(compose_run):
    """A freeze (thawed after 1.5 s of wall time), a restart and a freeze to the end from the
    scenario's schedule, and a live `swarmbed fault kill` from the host: each done to the
    robot's container, each an event in the log in the shape the local launcher logs it, the
    run carried to its end, and the robot still paused then stopped cleanly (thawed first)."""
    from swarmbed.core.scenario import Fault
    from swarmbed.tools.mcap_read import read_run

    base = load("minimal").with_robot_count(5)
    frozen, restarted, killed, paused = [r.id for r in base.all_robots if r.role == "explorer"][:4]
    sc = base.replace(
        duration_s=8.0,
        faults=(
            Fault(time_s=1.0, kind="freeze", robots=(frozen,), duration_s=1.5),
            Fault(time_s=2.0, kind="restart", robots=(restarted,), duration_s=1.0),
            # to the end: the world waits world.watchdog_s for it, then carries on without it
            Fault(time_s=7.6, kind="freeze", robots=(paused,)),
        ),
    )
    rd, path = compose_run(sc)
    watch = ClockWatch(rd)
    live: list[subprocess.CompletedProcess] = []

    def operator():
        if watch.wait_tick(200, timeout_s=240):  # 4 s in: after the restart's return at 3 s
            live.append(
                subprocess.run(
                    [
                        sys.executable,
                        "-m",
                        "swarmbed.cli",
                        "fault",
                        "kill",
                        "--robots",
                        str(killed),
                        "--run",
                        str(rd.path),
                    ],
                    capture_output=True,
                    text=True,
                    timeout=60,
                )
            )

    t = threading.Thread(target=operator, daemon=True)
    t.start()
    try:
        t0 = time.monotonic()
        outcome = compose.execute_compose(path, rd.path, 300)
        code, done = outcome.code, outcome.faults
        print(f"container faults run: exit {code} in {time.monotonic() - t0:.0f} s; {outcome.exit_codes}")
        t.join(10)
    finally:
        watch.close()
    logs = {p.name: p.read_text()[-1500:] for p in rd.logs.glob("*.log")}
    assert code == 0, logs.get("world.log", logs)
    _assert_no_tracebacks(rd.logs)
    assert live and live[0].returncode == 0, (live[0].stdout + live[0].stderr) if live else "never 4 s in"
    _assert_valid_mcap(rd.mcap, [k for k in sc.robot_ids if k != killed])
    log = read_run(rd.mcap)
    freeze = _fault_events(log, "freeze")
    assert [(e.robots, e.detail["active"], e.detail["index"]) for e in freeze] == [
        ([frozen], 1, 0),
        ([frozen], 0, 0),
        ([paused], 1, 2),
    ]
    assert freeze[0].tick == 50 and freeze[0].source == "launcher"
    (restart,) = _fault_events(log, "restart")
    assert restart.robots == [restarted] and restart.tick == 100 and restart.detail["end_tick"] == 150
    rejoined = [e for e in log.events if e.kind == "rejoined" and e.robots == [restarted]]
    assert rejoined and rejoined[0].tick == 150 and rejoined[0].detail["reason"] == "restarted"
    (kill,) = _fault_events(log, "kill")
    # done by the run's launcher (execute_compose), as a local run's, at the tick it had reached
    assert kill.robots == [killed] and kill.detail["live"] == 1 and kill.source == "launcher"
    assert kill.tick >= 200
    lost = {k: e.tick for e in log.events if e.kind == "robot_lost" for k in e.robots}
    assert set(lost) == {restarted, killed} and lost[restarted] == 100
    # the world's own account of the live kill: the robot's process left 4 s in or later
    assert lost[killed] >= 200
    # the restarted robot flies on to the end in a new process; the killed one stops
    assert log.telemetry[restarted].tick[-1] >= sc.ticks - 2
    assert log.telemetry[killed].tick[-1] < lost[killed] + 50
    # lockstep: the clock stood still while the world waited for the frozen robot, so the thaw
    # (1.5 s of wall time later) came before tick 100's restart
    assert [(d["action"], d.get("active", True), d["live"]) for d in done] == [
        ("freeze", True, False),
        ("freeze", False, False),
        ("restart", True, False),
        ("kill", True, True),
        ("freeze", True, False),
    ]
    # each container's own account: SIGKILL for the killed one; the restarted one and the one
    # paused at the end stopped cleanly on SIGTERM
    codes = outcome.exit_codes
    assert codes[f"robot-{killed}"] == 137 and codes["world"] == 0
    assert codes[f"robot-{restarted}"] == 0 and codes[f"robot-{paused}"] == 0, codes


def _fault_cli(rd, kind, robot, *args):
    return subprocess.run(
        [sys.executable, "-m", "swarmbed.cli", "fault", kind, "--robots", str(robot), *args, "--run", str(rd.path)],
        capture_output=True,
        text=True,
        timeout=60,
    )


@pytest.mark.slow
def test_live_container_faults_carry_the_runs_tick_and_their_duration(compose_run):
    """`swarmbed fault` from the host on a docker run, as on local processes: a freeze with
    `--duration 1.5` thawed (`docker unpause`) after it; a freeze, a second one while the
    lockstep clock stands still for the first robot, and a thaw of both; a restart with
    `--duration 1`, the container killed at once and started again after it. Each is logged
    at the tick the run had reached (the host's command logged tick 0 when no clock reached
    it while it acted, as when the clock stands still), each end an event with `active` 0,
    and the robots fly to the end."""
    from swarmbed.tools.mcap_read import read_run

    base = load("minimal").with_robot_count(6)
    frozen, paused, stalled, restarted = [r.id for r in base.all_robots if r.role == "explorer"][:4]
    # the world waits for a frozen robot this long (wall time) before it carries on without it:
    # long enough for a second `swarmbed fault` to start while the clock stands still
    sc = base.replace(duration_s=20.0, world=dataclasses.replace(base.world, watchdog_s=30.0))
    rd, path = compose_run(sc)
    watch = ClockWatch(rd)
    live: dict[str, tuple[int, subprocess.CompletedProcess]] = {}

    def operator():
        for tick, name, argv in [
            (100, "freeze", ("freeze", frozen, "--duration", "1.5")),
            (250, "pause", ("freeze", paused)),
            (250, "stalled", ("freeze", stalled)),
            (250, "thaw", ("thaw", f"{paused},{stalled}")),
            (400, "restart", ("restart", restarted, "--duration", "1.0")),
        ]:
            if not watch.wait_tick(tick, timeout_s=240):
                return
            seen = watch.tick
            live[name] = (seen, _fault_cli(rd, *argv))

    t = threading.Thread(target=operator, daemon=True)
    t.start()
    try:
        t0 = time.monotonic()
        outcome = compose.execute_compose(path, rd.path, 300)
        print(f"live container faults run: exit {outcome.code} in {time.monotonic() - t0:.0f} s; {outcome.exit_codes}")
        t.join(10)
    finally:
        watch.close()
    logs = {p.name: p.read_text()[-1500:] for p in rd.logs.glob("*.log")}
    assert outcome.code == 0, logs.get("world.log", logs)
    _assert_no_tracebacks(rd.logs)
    assert set(live) == {"freeze", "pause", "stalled", "thaw", "restart"}, live
    for _seen, cli in live.values():
        assert cli.returncode == 0, cli.stdout + cli.stderr
    _assert_valid_mcap(rd.mcap, sc.robot_ids)
    log = read_run(rd.mcap)
    for name, (seen, cli) in live.items():  # the tick the owner logged, as the command says
        assert " at tick " in cli.stdout and int(cli.stdout.split(" at tick ")[1].split()[0]) >= seen, (
            name,
            cli.stdout,
        )

    freeze, thaw, pause, stall = _fault_events(log, "freeze")
    seen = live["freeze"][0]
    assert (freeze.robots, freeze.detail["active"], thaw.robots, thaw.detail["active"]) == ([frozen], 1, [frozen], 0)
    assert freeze.source == thaw.source == "launcher" and freeze.detail["live"] == thaw.detail["live"] == 1
    assert freeze.detail["control_id"] == thaw.detail["control_id"] and freeze.detail["duration_s"] == 1.5
    assert seen <= freeze.tick <= thaw.tick  # the run's tick, not 0

    (unpause,) = _fault_events(log, "thaw")
    seen = live["pause"][0]
    assert (pause.robots, stall.robots, unpause.robots) == ([paused], [stalled], [paused, stalled])
    assert (pause.detail["active"], stall.detail["active"], unpause.detail["active"]) == (1, 1, 0)
    assert seen <= pause.tick <= stall.tick <= unpause.tick  # the clock stood still: the tick it stood at, not 0

    start, back = _fault_events(log, "restart")
    seen = live["restart"][0]
    assert (start.robots, start.detail["active"], back.robots, back.detail["active"]) == (
        [restarted],
        1,
        [restarted],
        0,
    )
    assert start.detail["control_id"] == back.detail["control_id"] and start.detail["duration_s"] == 1.0
    assert seen <= start.tick <= back.tick
    # the world's own account: the robot's process gone when it was killed, then back (landed where it fell)
    lost = [e.tick for e in log.events if e.kind == "robot_lost" and e.robots == [restarted]]
    rejoined = [e for e in log.events if e.kind == "rejoined" and e.robots == [restarted]]
    assert len(lost) == 1 and lost[0] >= seen
    assert rejoined and rejoined[0].detail["reason"] == "restarted" and rejoined[0].tick >= lost[0]
    for k in (frozen, paused, stalled, restarted):
        assert log.telemetry[k].tick[-1] >= sc.ticks - 2, k
    assert [(d["action"], d["active"], d["live"]) for d in outcome.faults] == [
        ("freeze", True, True),
        ("freeze", False, True),
        ("freeze", True, True),
        ("freeze", True, True),
        ("thaw", False, True),
        ("restart", True, True),
        ("restart", False, True),
    ]
    codes = outcome.exit_codes  # each stopped cleanly at the end: thawed, or running again
    assert all(codes[f"robot-{k}"] == 0 for k in (frozen, paused, stalled, restarted)) and codes["world"] == 0, codes


@pytest.mark.slow
def test_twelve_robot_containers_three_beacons_killed_and_refilled(tmp_path, image, containers):
    """The swarm experiment: the open hall explored by 12 agent containers; a second after
    the third explorer perches as a beacon, the fault schedule `docker kill`s the three
    beacons; the run completes, the kills are events in the log (the containers exited 137),
    and explorers launched later perch in the holes (summary.json: holes refilled).

    When the third beacon perches comes from the same scenario stepped in-process (a lockstep
    run is the in-process run, bit for bit), so no time or id written here goes stale when
    the swarm is tuned. Before the swarm refilled a hole at its place (a lost neighbour's
    spot is offered first), the third hole, the lattice's inner corner, was refilled 27-45 s
    after the kill or not at all; since, in-process with the same kills, the three holes were
    refilled 12.0, 21.1 and 35.4 s after, 0.6-0.8 m from the dead beacons (they still hang
    there). The third cannot come much sooner: the launch interval is 10 s. Hence 50 s, and three.
    """
    from swarmbed.core import wire
    from swarmbed.core.scenario import Fault
    from swarmbed.tools.inprocess import run_inprocess
    from swarmbed.tools.mcap_read import read_run

    base = load("hall").with_robot_count(12)
    ahead = run_inprocess(base, ticks=45 * 50)
    explorers = [i for i, k in enumerate(ahead.ids) if base.robot(k).role == "explorer"]
    perched = (ahead.state[:, explorers] == wire.RobotState.PERCHED).sum(axis=1)
    assert perched.max() >= 3, f"in-process, only {perched.max()} beacons perched in 45 s"
    third = int(np.argmax(perched >= 3))  # the tick the third beacon perched
    kill_tick = third + 50
    victims = tuple(ahead.ids[i] for i in explorers if ahead.state[third, i] == wire.RobotState.PERCHED)
    kill_s, duration_s = kill_tick / 50, kill_tick / 50 + 50.0
    sc = base.replace(duration_s=duration_s, faults=(Fault(time_s=kill_s, kind="kill", robots=victims),))
    out = tmp_path / "run"
    try:
        t0 = time.monotonic()
        code = compose.run_scenario_docker(sc, out)
        print(
            f"12 robot containers, {duration_s:.0f} s, {victims} killed at {kill_s} s: exit {code} "
            f"in {time.monotonic() - t0:.0f} s"
        )
    finally:
        run = json.loads((out / "run.json").read_text())["run"] if (out / "run.json").exists() else None
        if run:
            containers.remove(run)
    summary = json.loads((out / "summary.json").read_text())
    logs = {p.name: p.read_text()[-1500:] for p in (out / "logs").glob("*.log")}
    assert code == 0, logs.get("world.log", logs)
    _assert_no_tracebacks(out / "logs")
    assert len(logs) == 12 + 4  # a container per robot, router, world, radio, recorder
    log = read_run(out / "run.mcap")
    assert not log.truncated
    (kill,) = _fault_events(log, "kill")
    assert kill.robots == list(victims) and kill.tick == kill_tick and kill.source == "launcher"
    action = next(a for a in summary["fault_actions"] if a["action"] == "kill")
    assert action["exit_codes"] == {str(k): 137 for k in victims}  # SIGKILL, by docker
    lost = [e for e in log.events if e.kind == "robot_lost"]
    assert sorted(k for e in lost for k in e.robots) == list(victims) and {e.tick for e in lost} == {kill_tick}
    for k in victims:  # the world stopped serving them at the kill's tick
        assert log.telemetry[k].tick[-1] < kill_tick
    assert summary["faults_injected"] == {"total": 1, "by_kind": {"kill": 1}}
    assert sorted(h["robot"] for h in summary["holes"]) == list(victims)  # they were beacons
    print(
        "holes (robot, refilled by, after s):",
        [(h["robot"], h["refilled_by"], h["time_to_refill_s"]) for h in summary["holes"]],
    )
    assert summary["holes_refilled"] == 3, summary["holes"]
    refills = [h for h in summary["holes"] if h["refilled_by"] is not None]
    assert all(h["refilled_by"] not in victims and h["time_to_refill_s"] <= 50.0 for h in refills)
    assert summary["time_to_refill_s"]["max"] == max(h["time_to_refill_s"] for h in refills)
