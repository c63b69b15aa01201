"""Docker Swarm mode: the stack file is what `docker stack deploy` takes, and whole runs go
through a swarm — the corridor to the local launcher's digest, a two-zone hall whose killed
beacon is refilled, robots frozen, restarted and killed on their tasks — each leaving no
stack, service, secret, config, network or swarm behind that it made.

A run makes a one-node swarm when the engine is in none (and leaves it); the hall runs on a
swarm that was there before it (this file's own, made and left by a fixture, when the
machine has none), which it must leave as it found it."""

from __future__ import annotations

import json
import os
import socket
import subprocess
import sys
import threading
import time
from pathlib import Path

import numpy as np
import pytest
import yaml
from mcap.reader import make_reader

from swarmbed.core.scenario import Fault, load
from swarmbed.tools.deploy import host, layout, stack
from swarmbed.tools.inprocess import run_inprocess
from swarmbed.world.world import digest_platform

DIGESTS = Path(__file__).resolve().parent.parent / "scenarios" / "digests.json"


@pytest.fixture(scope="module")
def stack_image(built) -> str:
    """The session's image under a tag of this file's own: other work on the machine rebuilds
    `swarmbed:<version>` from its own tree, and a task resolves its tag when it starts."""
    tag = f"swarmbed-stack-test:{host.version()}"
    subprocess.run(["docker", "tag", built.tag, tag], check=True, capture_output=True)
    return tag


def _engine() -> dict:
    """What a run must leave as it found it: the swarm's state and node, the swarm networks."""
    info = json.loads(
        subprocess.run(
            ["docker", "info", "--format", "{{json .Swarm}}"], capture_output=True, text=True, check=True
        ).stdout
    )
    nets = subprocess.run(["docker", "network", "ls", "--format", "{{.Name}}"], capture_output=True, text=True).stdout
    return {
        "state": info.get("LocalNodeState"),
        "node": info.get("NodeID"),
        "gwbridge": "docker_gwbridge" in nets.split(),
        "ingress": "ingress" in nets.split(),
    }


@pytest.fixture
def swarm_run(tmp_path, stack_image):
    """write_stack(...) for a test; afterwards, whatever the test did, nothing of its runs is
    left (stack.remove_stack), and the engine's swarm is as it was before the test."""
    before = _engine()
    made = []

    def make(scenario, **kw):
        rd, path = stack.write_stack(scenario, tmp_path / f"run{len(made)}", image=stack_image, **kw)
        made.append(rd.run)
        return rd, path

    yield make
    left = {run: stack.remove_stack(run) for run in made}
    after = _engine()
    if after["state"] == "active" and before["state"] != "active":  # a failed run left its swarm: cleaned up here
        subprocess.run(["docker", "swarm", "leave", "--force"], capture_output=True)
    assert all(not v for v in left.values()), left
    if before["state"] == "active":
        # the engine makes docker_gwbridge when the node first runs a task, and attaches the
        # swarm's ingress sandbox to it: the swarm's, not the run's, it stays with the swarm
        before, after = dict(before, gwbridge=None), dict(after, gwbridge=None)
    assert after == before, (before, after)


@pytest.fixture
def existing_swarm():
    """A swarm that is there before the run: the machine's own, or one made here and left at the end."""
    if _engine()["state"] == "active":
        yield False
        return
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        addr = f"127.0.0.1:{s.getsockname()[1]}"
    had_gwbridge = _engine()["gwbridge"]
    subprocess.run(
        ["docker", "swarm", "init", "--advertise-addr", addr, "--listen-addr", addr], check=True, capture_output=True
    )
    try:
        yield True
    finally:
        subprocess.run(["docker", "swarm", "leave", "--force"], capture_output=True)
        if not had_gwbridge:
            subprocess.run(["docker", "network", "rm", "docker_gwbridge"], capture_output=True)


def _stack_config(path: Path) -> subprocess.CompletedProcess:
    """`docker stack config`: the client's own reading of a stack file, no swarm needed."""
    return subprocess.run(["docker", "stack", "config", "-c", str(path)], capture_output=True, text=True, timeout=60)


def test_docker_reads_the_stack_file_and_ignores_nothing(swarm_run):
    sc = load("paper_corridor").with_robot_count(5)
    rd, path = swarm_run(sc, zones=2)
    out = _stack_config(path)
    if "unknown command" in out.stderr or "is not a docker command" in out.stderr:
        pytest.skip("this docker client has no `docker stack config` (CLI < 23)")
    # the client's loader checks the file against the compose 3.9 schema (no unknown key) and
    # keeps what the engine's API 1.41 takes: secrets' owner and mode, capabilities, init
    assert out.returncode == 0, out.stderr
    read = yaml.safe_load(out.stdout)["services"]["robot-2"]
    assert read["secrets"] == [
        {"source": "robot-2", "target": "robot-2.json", "uid": str(os.getuid()), "gid": str(os.getgid()), "mode": 0o400}
    ], read["secrets"]
    assert read["cap_drop"] == ["ALL"] and read["init"] is True and read["read_only"] is True
    spec = yaml.safe_load(path.read_text())
    services = spec["services"]
    assert set(services) == {"router", "router-1", "world", "radio", "recorder"} | {f"robot-{k}" for k in sc.robot_ids}
    # each service gets its own secret and no other; the router the credentials
    for name, svc in services.items():
        own = "credentials" if name.startswith("router") else name
        assert [s["source"] for s in svc["secrets"]] == [own], name
        assert svc["deploy"]["placement"]["constraints"] == [f"node.hostname == {stack.this_host()}"], name
        assert svc["deploy"]["endpoint_mode"] == "dnsrr" and svc["networks"] == ["swarm"]
    assert set(spec["secrets"]) == {"credentials", "world", "radio", "recorder"} | {f"robot-{k}" for k in sc.robot_ids}
    # zones meshed as in compose: router-1 connects to router; zone 1's robots to router-1
    assert services["router-1"]["command"][-2:] == ["--connect", "tcp/router:7447"]
    zone1 = layout.zones_of(sc.robot_ids, 2)[1]
    for k in sc.robot_ids:
        want = "router-1" if k in zone1 else "router"
        assert f"tcp/{want}:7447" in services[f"robot-{k}"]["command"], k
    # only the servers see the run folder, with the other processes' secrets masked
    run_binds = {n: [v for v in s["volumes"] if v["type"] == "bind"] for n, s in services.items()}
    assert {n for n, b in run_binds.items() if b} == {"world", "radio", "recorder"}
    masked = {v["target"] for v in run_binds["world"] if v["source"] == "/dev/null"}
    assert masked == {"/out/credentials.json"}
    assert {"type": "tmpfs", "target": "/out/secrets"} in services["world"]["volumes"]
    assert spec["networks"]["swarm"] == {
        "driver": "overlay",
        "attachable": True,
        "internal": True,
        "labels": {"swarmbed.run": rd.run},
    }


def _assert_valid_mcap(path, robots) -> dict[str, int]:
    """A finalised MCAP (summary, indexes), every message readable, the clock and each robot in it."""
    from swarmbed.tools.mcap_read import read_run

    with open(path, "rb") as f:
        reader = make_reader(f)
        summary = reader.get_summary()
        assert summary is not None, "no summary: the recorder did not finalise the file"
        counts = {summary.channels[cid].topic: n for cid, n in summary.statistics.channel_message_counts.items()}
        assert sum(1 for _ in reader.iter_messages()) == summary.statistics.message_count
    assert any(t.endswith("clock") for t in counts), sorted(counts)[:10]
    for k in robots:
        assert any(f"robot/{k}/" in t and n > 0 for t, n in counts.items()), k
    log = read_run(path)
    assert not log.truncated and not log.warnings, log.warnings
    return counts


def _assert_no_tracebacks(logs_dir: Path) -> None:
    failed = {
        p.name: p.read_text(errors="replace")[-800:]
        for p in sorted(logs_dir.glob("*.log"))
        if "Traceback" in p.read_text(errors="replace")
    }
    assert not failed, failed


def _fault_events(log, kind):
    return [e for e in log.events if e.kind == "fault" and e.detail.get("fault") == kind]


@pytest.mark.slow
def test_corridor_through_a_stack_gives_the_launchers_digest(swarm_run):
    """The paper's experiment on a swarm: a valid MCAP, a summary, the lockstep digest of the
    table the local launcher is held to, every service's log, and the swarm left as found
    (made for the run and left again when the engine had none)."""
    sc = load("paper_corridor")
    rd, path = swarm_run(sc)
    before = _engine()
    t0 = time.monotonic()
    code = stack.finish(sc, rd, path, t0, timeout_s=600)
    print(f"corridor through a stack: exit {code} in {time.monotonic() - t0:.0f} s; {rd.meta.get('stack_phases_s')}")
    logs = {p.name: p.read_text()[-1500:] for p in rd.logs.glob("*.log")}
    assert code == 0, logs.get("world.log", logs)
    _assert_no_tracebacks(rd.logs)
    counts = _assert_valid_mcap(rd.mcap, sc.robot_ids)
    clock = next(n for t, n in counts.items() if t.endswith("clock"))
    assert clock >= sc.ticks * 0.99, (clock, sc.ticks)  # the recorder was up before the first tick
    summary = json.loads(rd.summary.read_text())
    # the lockstep digest the local launcher gives on this host (in-process: the same truth),
    # and the table's, where it knows this kind of machine (a digest holds on one kind: World.digest)
    assert summary["digest"] == run_inprocess(sc).digest
    known = json.loads(DIGESTS.read_text())["paper_corridor"]["digests"]
    if digest_platform() in known:
        assert summary["digest"] == known[digest_platform()]
    assert summary["exit_codes"]["world"] == 0 and all(summary["exit_codes"][f"robot-{k}"] == 0 for k in sc.robot_ids)
    assert {"router.log", "world.log", "radio.log", "recorder.log"} | {f"robot-{k}.log" for k in sc.robot_ids} <= set(
        logs
    )
    meta = rd.meta
    assert meta["backend"] == "swarm" and meta["endpoint"].startswith("tcp/127.0.0.1:")
    assert meta["swarm_made"] == (before["state"] != "active")
    assert meta["stack_deploy_ignored"] == []  # `docker stack deploy` took every option of the file
    assert stack.leftovers(rd.run) == {} and _engine() == before


@pytest.mark.slow
def test_two_zone_hall_on_an_existing_swarm_refills_a_killed_beacon(existing_swarm, swarm_run):
    """A small hall in two zones (two routers meshed, half the robots on each) on a swarm
    that was there before: a second after the second explorer perches, the fault schedule
    `docker kill`s that beacon's task; the world loses it at the kill's tick, the container
    exited 137, and a later explorer perches in the hole (summary.json: refilled). The stack
    goes, the swarm stays.

    When the beacon perches comes from the same scenario stepped in-process (the lockstep
    run is the in-process run, bit for bit); in-process, with 8 robots launched 6 s apart,
    the first two perch at 10.4 s and 16.4 s, the third at 29.4 s."""
    from swarmbed.core import wire
    from swarmbed.tools.inprocess import run_inprocess
    from swarmbed.tools.mcap_read import read_run

    base = load("hall_kills").replace(faults=()).with_robot_count(8)
    ahead = run_inprocess(base, ticks=30 * 50)
    explorers = [i for i, k in enumerate(ahead.ids) if base.robot(k).role == "explorer"]
    perched = (ahead.state[:, explorers] == wire.RobotState.PERCHED).sum(axis=1)
    assert perched.max() >= 2, f"in-process, only {perched.max()} beacons perched in 30 s"
    second = int(np.argmax(perched >= 2))
    kill_tick = second + 50
    (victim,) = [
        ahead.ids[i]
        for i in explorers
        if ahead.state[second, i] == wire.RobotState.PERCHED and ahead.state[second - 1, i] != wire.RobotState.PERCHED
    ]
    sc = base.replace(
        duration_s=kill_tick / 50 + 35.0, faults=(Fault(time_s=kill_tick / 50, kind="kill", robots=(victim,)),)
    )
    rd, path = swarm_run(sc, zones=2)
    before = _engine()
    assert before["state"] == "active"
    t0 = time.monotonic()
    code = stack.finish(sc, rd, path, t0, timeout_s=900)
    print(
        f"two-zone hall through a stack: exit {code} in {time.monotonic() - t0:.0f} s, robot {victim} killed "
        f"at tick {kill_tick}; {rd.meta.get('stack_phases_s')}"
    )
    logs = {p.name: p.read_text()[-1500:] for p in rd.logs.glob("*.log")}
    assert code == 0, logs.get("world.log", logs)
    _assert_no_tracebacks(rd.logs)
    _assert_valid_mcap(rd.mcap, sc.robot_ids)
    assert "router-1.log" in logs
    summary = json.loads(rd.summary.read_text())
    log = read_run(rd.mcap)
    (kill,) = _fault_events(log, "kill")
    assert kill.robots == [victim] and kill.tick == kill_tick and kill.source == "launcher"
    action = next(a for a in summary["fault_actions"] if a["action"] == "kill")
    assert action["exit_codes"] == {str(victim): 137}  # SIGKILL, by docker kill of the task's container
    lost = [e for e in log.events if e.kind == "robot_lost"]
    assert [(e.robots, e.tick) for e in lost] == [([victim], kill_tick)]
    (hole,) = summary["holes"]
    print("hole:", hole)
    assert hole["robot"] == victim and summary["holes_refilled"] == 1, summary["holes"]
    assert hole["refilled_by"] != victim and hole["time_to_refill_s"] <= 35.0
    zone1 = layout.zones_of(sc.robot_ids, 2)[1]
    assert all(log.telemetry[k].tick.size > 0 for k in zone1)  # zone 1's robots reached the recorder across the mesh
    assert not rd.meta["swarm_made"]
    after = _engine()
    assert stack.leftovers(rd.run) == {}  # the stack gone, the swarm as it was
    assert (after["state"], after["node"], after["ingress"]) == (before["state"], before["node"], before["ingress"])


@pytest.mark.slow
def test_robot_tasks_frozen_restarted_and_killed(swarm_run):
    """The stack's task faults through the one container-fault runner: a freeze (docker pause,
    thawed after 1.5 s of wall time) and a restart (the task's container killed, a new task)
    from the scenario's schedule, and a live `swarmbed fault kill` from the host through the
    run's relay; each an event in the log in the launcher's shape, the run carried to its end."""
    from swarmbed.core import bus, credentials, wire
    from swarmbed.tools.mcap_read import read_run

    base = load("minimal").with_robot_count(5)
    frozen, restarted, killed = [r.id for r in base.all_robots if r.role == "explorer"][:3]
    sc = base.replace(
        duration_s=16.0,
        faults=(
            Fault(time_s=1.0, kind="freeze", robots=(frozen,), duration_s=1.5),
            Fault(time_s=2.0, kind="restart", robots=(restarted,), duration_s=1.0),
        ),
    )
    rd, path = swarm_run(sc)
    seen = threading.Event()
    live: list[subprocess.CompletedProcess] = []

    def operator():
        deadline = time.monotonic() + 300
        while time.monotonic() < deadline and not rd.meta.get("endpoint"):
            time.sleep(0.2)  # execute_stack writes the relay's endpoint into run.json once it is up
        if not rd.meta.get("endpoint"):
            return
        session = bus.open_session([rd.meta["endpoint"]], credentials.load_secret(rd.secret("control")), timeout_s=60)
        bus.subscribe(
            session,
            wire.Keys(rd.run).clock,
            lambda _k, p: seen.set() if wire.decode(p, wire.Clock).tick >= 200 else None,
        )
        try:
            if seen.wait(max(1.0, deadline - time.monotonic())):  # 4 s in: after the restart's return at 3 s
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
        finally:
            session.close()

    t = threading.Thread(target=operator, daemon=True)
    t.start()
    t0 = time.monotonic()
    outcome = stack.execute_stack(path, rd.path, 600)
    print(f"task faults run: exit {outcome.code} in {time.monotonic() - t0:.0f} s; {outcome.exit_codes}")
    t.join(30)
    logs = {p.name: p.read_text()[-1500:] for p in rd.logs.glob("*.log")}
    assert outcome.code == 0, logs.get("world.log", logs)
    _assert_no_tracebacks(rd.logs)
    assert live and live[0].returncode == 0, (live[0].stdout + live[0].stderr) if live else "never 4 s in"
    _assert_valid_mcap(rd.mcap, [k for k in sc.robot_ids if k != killed])
    log = read_run(rd.mcap)
    freeze = _fault_events(log, "freeze")
    assert [(e.robots, e.detail["active"], e.source) for e in freeze] == [
        ([frozen], 1, "launcher"),
        ([frozen], 0, "launcher"),
    ]
    assert freeze[0].tick == 50
    (restart,) = _fault_events(log, "restart")
    assert restart.robots == [restarted] and restart.tick == 100 and restart.detail["end_tick"] == 150
    rejoined = [e for e in log.events if e.kind == "rejoined" and e.robots == [restarted]]
    assert rejoined and rejoined[0].tick == 150 and rejoined[0].detail["reason"] == "restarted"
    (kill,) = _fault_events(log, "kill")
    assert kill.robots == [killed] and kill.detail["live"] == 1 and kill.source == "launcher"
    assert 200 <= kill.tick < sc.ticks - 100, kill.tick  # the run's tick when it acted (the command takes a while)
    # its container gone, its process with it: the event is logged at the tick the order was
    # taken up, and `docker kill` of a task takes a moment (ticks, under load): within 1 s, as compose's
    assert log.telemetry[killed].tick[-1] < kill.tick + 50
    assert [e.tick for e in log.events if e.kind == "robot_lost" and e.robots == [killed]] != []
    for k in (frozen, restarted):
        assert log.telemetry[k].tick[-1] >= sc.ticks - 2, k  # flew to the end
    codes = outcome.exit_codes  # the restarted robot's newest task stopped cleanly at the end
    assert codes[f"robot-{restarted}"] == 0 and codes[f"robot-{frozen}"] == 0 and codes[f"robot-{killed}"] == 137, codes
