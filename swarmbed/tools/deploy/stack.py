"""`swarmbed deploy stack`: one run on Docker Swarm mode, a stack file and the run carried through it.

    swarmbed deploy stack SCENARIO --robots N [--zones Z] [--nodes H0,H1] -o DIR    write DIR/stack.yaml
    swarmbed deploy stack SCENARIO ... -o DIR --up                               and run it to its end
    swarmbed run SCENARIO --backend swarm --out DIR                              the same, image built first

The stack file is generated from the same `Scenario` object as the compose file: one Zenoh
router per zone, meshed router to router as in compose (zone z's router connects to the
routers of the zones before it); each zone's robots connected to their zone's router; world,
radio and recorder beside zone 0's router. Placement is by constraint, `node.hostname ==
H`, one host per zone (`--nodes`, default this machine for every zone): it needs no node
labels, so deploying on a swarm that exists changes nothing of it. Each service gets only
its own credentials, as a Swarm secret (one per service, as compose does); the scenario is
a Swarm config (every node gets it from the managers); everything is on one attachable,
internal overlay network. The run folder is a bind mount of the host zone 0 runs on, in
the world, radio and recorder only, with the other processes' secrets masked.

`--up` carries the run as the local launcher does: routers first, then the recorder (its
liveliness token awaited), the radio and the agents (theirs awaited), the world last (the
stack is deployed with the world at 0 replicas, then scaled to 1); the world's task is
followed to its end; then the robots and the radio are stopped, the recorder (its SIGTERM
finalises the MCAP), every service's log saved into DIR/logs/, and the stack removed with
everything it made (services, secrets, configs, networks). A swarm that was not there
is made for the run (`docker swarm init`, loopback only) and left again after it; a swarm
that was there is touched no further than the stack.

The launcher's end of the run (its clock, the control key for `swarmbed fault`) reaches the
router through a relay container on the attachable overlay that publishes on 127.0.0.1 only
(a Swarm service can publish only on every interface). Process faults — the scenario's
`[[faults]]` kill, freeze, restart and the live `swarmbed fault` ones — are carried out by
the one fault runner (`swarmbed.tools.faults.FaultRunner`, through `deploy.faults.ContainerFaults`), with the actions of this backend
(`swarm_fault`): `docker kill` / `pause` / `unpause` of the robot's task container when it
runs on this node; a restart is the container killed and the service given a new task
(`docker service update --force`); a robot on another node is killed by scaling its service
to 0 (Docker cannot pause a container of another node from here).

What Docker Engine 20.10 (API 1.41) takes from a stack file, and so what is here: compose
format 3.9; secrets and configs with uid, gid, mode and absolute targets; `cap_drop` (new
in 20.10), `init`, `read_only`, tmpfs mounts, `deploy.placement.constraints`,
`deploy.endpoint_mode: dnsrr` (each router's name resolves to its task, no virtual IP in
front), attachable overlays. Not `security_opt` (no-new-privileges): `docker stack deploy`
ignores it, Swarm services have no such setting before API 1.44, and not `depends_on`
(hence the staged start above).
"""

from __future__ import annotations

import contextlib
import json
import os
import socket
import subprocess
import threading
import time
from collections.abc import Iterable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

from swarmbed.core import bus, credentials, wire
from swarmbed.core.scenario import Scenario, load
from swarmbed.core.schema import ConfigError
from swarmbed.tools import rundir
from swarmbed.tools.deploy import files
from swarmbed.tools.deploy.containers import fault_plan
from swarmbed.tools.deploy.faults import ContainerFaults
from swarmbed.tools.deploy.host import (
    DeployError,
    image_env,
    image_id,
    image_tag,
    run_host,
    say,
    version,
)
from swarmbed.tools.deploy.image import baked_dirs, build_image
from swarmbed.tools.deploy.layout import (
    CONTROLLER_PATH_ENV,
    MOUNTED_CONTROLLERS,
    ROUTER_PORT,
    compose_project,
    controller_folders,
    controller_path,
    private_entries,
    router_name,
    zones_of,
)
from swarmbed.tools.rundir import RunDir
from swarmbed.tools.summary import write_summary

STACK_VERSION = "3.9"  # the newest compose format Docker 20.10's `docker stack deploy` reads
CONF = "/etc/swarmbed"  # the scenario (a config) and the secrets' folder for robots
RUN_MOUNT = "/out"  # the run folder in world, radio and recorder (not /run: /run/secrets is Swarm's)
ROUTER_STATE = "/var/run/swarmbed"  # the router's tmpfs: its secret and the user dictionary it writes beside it
TERMINAL = ("complete", "failed", "shutdown", "rejected", "orphaned", "remove")
ROBOT_STOP_S = 10  # the stop grace of robots and radio at the end, then of the recorder
RECORDER_STOP_S = 30


def stack_name(run: str) -> str:
    return compose_project(run)


def service_name(run: str, name: str) -> str:
    """A stack's service is `<stack>_<name>` on the swarm (inside the stack, `name` resolves)."""
    return f"{stack_name(run)}_{name}"


def this_host() -> str:
    """This machine's name as a swarm node calls itself (Docker takes the host name)."""
    return socket.gethostname()


# -- the stack file ----------------------------------------------------------------------


def _nodes(nodes: list[str] | None, zones: int) -> list[str]:
    """The host of each zone: the ones given, or this machine for every zone."""
    nodes = list(nodes or [this_host()] * zones)
    if len(nodes) != zones or not all(nodes):
        raise ConfigError(f"--nodes {','.join(nodes)}: expected one host name per zone ({zones} zones)")
    return nodes


def stack_spec(
    scenario: Scenario,
    rd: RunDir,
    *,
    image: str | None = None,
    zones: int = 1,
    nodes: list[str] | None = None,
    user: str | None = None,
    controller_paths: Iterable[str | Path] = (),
    image_controller_path: str = "",
) -> dict:
    """The stack file of one run, as a dict (what `write_stack` writes as YAML).

    `controller_paths`: folders bind-mounted read-only in the robots' tasks (so they must be
    at the same path on every node that runs robots), first on their SWARMBED_CONTROLLER_PATH.
    """
    image = image or image_tag()
    mounted = controller_folders(controller_paths, MOUNTED_CONTROLLERS)
    uid, gid = (user or f"{os.getuid()}:{os.getgid()}").split(":")
    nodes = _nodes(nodes, zones)
    run, run_dir = rd.run, str(rd.path.resolve())
    scn = f"{CONF}/scenario.toml"
    labels = {"swarmbed.run": run}
    private_files, private_dirs = private_entries(rd.path)

    def secret(name: str, target: str) -> dict:
        # the container's user alone may read it (Swarm's default is 0444, root's)
        return {"source": name, "target": target, "uid": uid, "gid": gid, "mode": 0o400}

    def service(
        name: str,
        command: list[str],
        zone: int,
        *,
        tmpfs: Iterable[str] = ("/tmp",),
        binds: Iterable[tuple[str, str, bool]] = (),
        secrets: Iterable[dict] = (),
        **extra,
    ) -> dict:
        svc = {
            "image": image,
            "command": command,
            "user": f"{uid}:{gid}",
            "init": True,  # tini as PID 1: SIGTERM reaches the process, zombies are reaped
            "read_only": True,
            "cap_drop": ["ALL"],
            "environment": {"HOME": "/tmp", "PYTHONUNBUFFERED": "1", "RUST_LOG": "error"},
            # on the containers: what `docker ps --filter label=...` (the faults, the clean-up) finds
            "labels": {**labels, "swarmbed.service": name, **extra.pop("labels", {})},
            "networks": ["swarm"],
            "configs": [{"source": "scenario", "target": scn, "mode": 0o444}],
            "secrets": list(secrets),
            "volumes": [{"type": "tmpfs", "target": t} for t in tmpfs]
            + [{"type": "bind", "source": s, "target": t, "read_only": ro} for s, t, ro in binds],
            "stop_grace_period": "15s",
            "deploy": {
                "replicas": 1,
                "endpoint_mode": "dnsrr",
                # a process that ends stays ended, as in the launcher: a robot killed on
                # purpose must not come back unless the fault says so
                "restart_policy": {"condition": "none"},
                "placement": {"constraints": [f"node.hostname == {nodes[zone]}"]},
                "labels": {**labels, "swarmbed.zone": str(zone)},
            },
            **extra,
        }
        return svc

    def client(name: str, argv: list[str], user_name: str, zone: int, *, folder: bool) -> dict:
        connect = f"tcp/{router_name(zone)}:{ROUTER_PORT}"
        cmd = (
            argv
            + ["--scenario", scn, "--run", run, "--connect", connect, "--secret", f"/run/secrets/{user_name}.json"]
            + (["--out", RUN_MOUNT] if folder else [])
        )
        if not folder:
            return service(name, cmd, zone, secrets=[secret(user_name, f"{user_name}.json")])
        # the run folder, but for the credentials of the others: /dev/null over each private
        # file, a tmpfs over each private folder (the process's own secret is Swarm's, in /run/secrets)
        return service(
            name,
            cmd,
            zone,
            secrets=[secret(user_name, f"{user_name}.json")],
            tmpfs=["/tmp", *(f"{RUN_MOUNT}/{d}" for d in private_dirs)],
            binds=[(run_dir, RUN_MOUNT, False), *(("/dev/null", f"{RUN_MOUNT}/{f}", True) for f in private_files)],
        )

    services: dict[str, dict] = {}
    for z in range(zones):
        cmd = [
            "router",
            "--scenario",
            scn,
            "--run",
            run,
            "--credentials",
            f"{ROUTER_STATE}/credentials.json",
            "--listen",
            f"tcp/0.0.0.0:{ROUTER_PORT}",
            "--index",
            str(z),
        ]
        for other in range(z):  # the mesh as in compose: zone z reaches zone 0 in one hop
            cmd += ["--connect", f"tcp/{router_name(other)}:{ROUTER_PORT}"]
        svc = service(
            router_name(z),
            cmd,
            z,
            tmpfs=["/tmp", ROUTER_STATE],
            secrets=[secret("credentials", f"{ROUTER_STATE}/credentials.json")],
            labels={"swarmbed.zone": str(z)},
        )
        svc["healthcheck"] = {
            "test": [
                "CMD",
                "python3",
                "-c",
                f"import socket; socket.create_connection(('127.0.0.1', {ROUTER_PORT}), 1)",
            ],
            # a Python start-up takes seconds on a loaded host: 2 s timed out here
            "interval": "1s",
            "timeout": "10s",
            "retries": 60,
        }
        services[router_name(z)] = svc
    services["recorder"] = client("recorder", ["record"], "recorder", 0, folder=True)
    services["radio"] = client("radio", ["radio"], "radio", 0, folder=True)
    for z, ids in enumerate(zones_of(scenario.robot_ids, zones)):
        for k in ids:
            svc = client("robot", ["agent", "--id", str(k)], f"robot-{k}", z, folder=False)
            svc["labels"].update({"swarmbed.robot": str(k), "swarmbed.zone": str(z)})
            svc["stop_grace_period"] = f"{ROBOT_STOP_S}s"
            if mounted:
                svc["volumes"] += [
                    {"type": "bind", "source": str(h), "target": t, "read_only": True} for h, t in mounted
                ]
                svc["environment"][CONTROLLER_PATH_ENV] = controller_path(
                    (t for _h, t in mounted), image_controller_path
                )
            services[f"robot-{k}"] = svc
    services["world"] = client("world", ["world"], "world", 0, folder=True)
    users = ["world", "radio", "recorder"] + [f"robot-{k}" for k in scenario.robot_ids]
    return {
        "version": STACK_VERSION,
        "x-swarmbed": {
            "run": run,
            "run_dir": run_dir,
            "stack": stack_name(run),
            "scenario": scenario.name,
            "zones": zones,
            "nodes": nodes,
            "image": image,
            "version": version(),
        },
        "services": services,
        # internal: no way out of the overlay; attachable: the launcher's relay joins it
        "networks": {"swarm": {"driver": "overlay", "attachable": True, "internal": True, "labels": labels}},
        "secrets": {
            "credentials": {"file": str(rd.credentials.resolve()), "labels": labels},
            **{u: {"file": str(rd.secret(u).resolve()), "labels": labels} for u in users},
        },
        "configs": {"scenario": {"file": str(rd.scenario.resolve()), "labels": labels}},
    }


def write_stack(
    scenario: Scenario,
    out_dir: str | Path,
    *,
    run_name: str | None = None,
    image: str | None = None,
    zones: int = 1,
    nodes: list[str] | None = None,
    controller_paths: Iterable[str | Path] = (),
) -> tuple[RunDir, Path]:
    """Prepare the run folder OUT and write OUT/stack.yaml."""
    nodes = _nodes(nodes, zones)  # before the run folder is written
    zones_of(scenario.robot_ids, zones)
    controller_paths = list(controller_paths)
    controller_folders(controller_paths, MOUNTED_CONTROLLERS)
    image = image or image_tag()
    rd = rundir.prepare(scenario, out_dir, run_name)
    baked = image_env(image, CONTROLLER_PATH_ENV) if controller_paths else ""
    spec = stack_spec(
        scenario,
        rd,
        image=image,
        zones=zones,
        nodes=nodes,
        controller_paths=controller_paths,
        image_controller_path=baked,
    )
    path = rd.path / "stack.yaml"
    name = stack_name(rd.run)
    header = (
        f"# swarmbed {version()}: run {rd.run} of scenario {scenario.name!r}, "
        f"{len(scenario.robot_ids)} robots in {zones} zone(s).\n"
        f"# docker stack deploy --resolve-image never -c {path} {name}   (then: docker stack rm {name})\n"
        f"# or, carried to its end and cleaned up: swarmbed deploy stack --up {path}\n"
    )
    path.write_text(header + files.dump_yaml([spec]))
    rundir.update_meta(rd, backend="swarm", stack_file=str(path.resolve()), stack=name)
    return rd, path


# -- the swarm ---------------------------------------------------------------------------


def _docker(*argv: str, timeout: float = 60.0) -> subprocess.CompletedProcess:
    return subprocess.run(["docker", *argv], capture_output=True, text=True, timeout=timeout)


def swarm_state() -> tuple[str, bool]:
    """(LocalNodeState: inactive / active / pending / error / locked, whether this node is a manager)."""
    out = run_host(
        ["docker", "info", "--format", "{{.Swarm.LocalNodeState}} {{.Swarm.ControlAvailable}}"],
        what="docker info",
        fix="is the Docker engine running? (docker info)",
    )
    state, manager = (out.stdout.split() + ["", ""])[:2]
    return state, manager == "true"


def _free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _networks_named(name: str) -> list[str]:
    return _docker("network", "ls", "-q", "--filter", f"name=^{name}$").stdout.split()


@contextlib.contextmanager
def swarm_for_run() -> Iterator[bool]:
    """A swarm manager to deploy on, as long as the run needs one; yields whether it was made here.

    None there: a one-node swarm on loopback (`docker swarm init`; its control port a free
    one of 127.0.0.1, not 0.0.0.0:2377), left again afterwards (`docker swarm leave
    --force`), with the docker_gwbridge network the engine made for it. One there: used
    as it is, and nothing of it is changed but the stack itself. (The engine makes its
    docker_gwbridge network when a node first runs a task; on a swarm that was there, that
    network is the swarm's own plumbing, its ingress sandbox attached to it, and stays.)
    """
    state, manager = swarm_state()
    if state == "active" and not manager:
        raise DeployError("this node is a swarm worker: deploy from a manager (docker node ls there)")
    if state not in ("active", "inactive"):
        raise DeployError(
            f"the swarm of this node is {state!r}: fix it first (docker info; docker swarm leave --force)"
        )
    if state == "active":
        yield False
        return
    had_gwbridge = bool(_networks_named("docker_gwbridge"))
    addr = f"127.0.0.1:{_free_port()}"
    run_host(
        ["docker", "swarm", "init", "--advertise-addr", addr, "--listen-addr", addr],
        what="docker swarm init",
        fix="docker info must answer; `docker swarm leave --force` undoes a half-made one",
    )
    say(f"made a one-node swarm on {addr} for this run (left again at its end)")
    try:
        yield True
    finally:
        _docker("swarm", "leave", "--force", timeout=120)
        if not had_gwbridge:
            for net in _networks_named("docker_gwbridge"):
                _docker("network", "rm", net)
        say("left the swarm made for this run")


# -- the stack's tasks -------------------------------------------------------------------


@dataclass(frozen=True)
class Task:
    id: str
    service: str  # the short name: router, world, robot-3
    state: str  # new ... running, complete, failed, shutdown, rejected
    desired: str
    error: str
    exit_code: int | None
    container: str
    node: str
    created: str


def tasks(stack: str) -> list[Task]:
    """Every task of the stack, the oldest first."""
    ids = _docker("stack", "ps", "-q", "--no-trunc", stack).stdout.split()
    if not ids:
        return []
    # a task removed between the two calls makes inspect fail for it alone: the rest is printed
    out = _docker("inspect", "--type", "task", *ids)
    names = _service_names(stack)
    found = []
    for t in json.loads(out.stdout or "[]"):
        if t.get("ServiceID") not in names:
            names = _service_names(stack, fresh=True)
        status = t.get("Status", {}) or {}
        cs = status.get("ContainerStatus", {}) or {}
        state = status.get("State", "")
        found.append(
            Task(
                id=t["ID"],
                service=names.get(t.get("ServiceID", ""), "?"),
                state=state,
                desired=t.get("DesiredState", ""),
                error=status.get("Err", ""),
                exit_code=cs.get("ExitCode") if state in TERMINAL and "ExitCode" in cs else None,
                container=cs.get("ContainerID", ""),
                node=t.get("NodeID", ""),
                created=t.get("CreatedAt", ""),
            )
        )
    return sorted(found, key=lambda t: t.created)


_SERVICE_NAMES: dict[str, dict[str, str]] = {}


def _service_names(stack: str, fresh: bool = False) -> dict[str, str]:
    """{service id: short name} of the stack's services (a task names its service by id only)."""
    if fresh or stack not in _SERVICE_NAMES:
        ids = _docker("service", "ls", "-q", "--filter", f"label=com.docker.stack.namespace={stack}").stdout.split()
        out = _docker("service", "inspect", "--format", "{{.ID}} {{.Spec.Name}}", *ids) if ids else None
        _SERVICE_NAMES[stack] = {
            sid: name.removeprefix(stack + "_")
            for sid, name in (ln.split() for ln in (out.stdout if out else "").splitlines() if ln.strip())
        }
    return _SERVICE_NAMES[stack]


def latest(ts: list[Task]) -> dict[str, Task]:
    """Each service's newest task."""
    return {t.service: t for t in ts}


def wait_tasks(
    stack: str, services: Iterable[str], states: tuple[str, ...], timeout_s: float, what: str
) -> dict[str, Task]:
    """Until the newest task of each service is in one of `states`; a task that ended
    otherwise (rejected: no such image, a missing bind) is an error that says why."""
    want = set(services)
    deadline = time.monotonic() + timeout_s
    while True:
        now = latest(tasks(stack))
        failed = {s: t for s, t in now.items() if s in want and t.state in TERMINAL and t.state not in states}
        if failed:
            s, t = sorted(failed.items())[0]
            raise DeployError(
                f"{what}: the task of {s} is {t.state}: {t.error or 'exit ' + str(t.exit_code)} "
                f"(docker service ps --no-trunc {stack}_{s})"
            )
        if all(s in now and now[s].state in states for s in want):
            return now
        if time.monotonic() > deadline:
            late = sorted(s for s in want if s not in now or now[s].state not in states)
            raise DeployError(
                f"{what}: not {'/'.join(states)} after {timeout_s:.0f} s: {', '.join(late[:8])} "
                f"(docker stack ps --no-trunc {stack})"
            )
        time.sleep(0.3)  # the shell polling the engine, not a test waiting on an event


def scale(stack: str, replicas: dict[str, int]) -> None:
    run_host(
        ["docker", "service", "scale", "--detach", *(f"{stack}_{s}={n}" for s, n in replicas.items())],
        what="docker service scale",
    )


# -- faults on the stack's tasks -----------------------------------------------------------


def _robot_containers(run: str, robot_id: int, *statuses: str) -> list[str]:
    argv = [
        "ps",
        "-q",
        "--no-trunc",
        "--filter",
        f"label=swarmbed.run={run}",
        "--filter",
        f"label=swarmbed.robot={robot_id}",
    ]
    for s in statuses:
        argv += ["--filter", f"status={s}"]
    return _docker(*argv).stdout.split()


def _elsewhere(run: str, robot_id: int) -> bool:
    """Robot `robot_id`'s service has a running task on another node."""
    out = _docker("service", "ps", "-q", "--filter", "desired-state=running", service_name(run, f"robot-{robot_id}"))
    return bool(out.stdout.split())


def kill_task(run: str, robot_id: int) -> str:
    """SIGKILL the robot's task container (its container id), or, on another node, its
    service scaled to 0 (`service:<name>`: Swarm stops it, with SIGTERM)."""
    paused = _robot_containers(run, robot_id, "paused")
    if paused:  # the engine does not kill a paused container
        run_host(["docker", "unpause", *paused], what=f"docker unpause robot {robot_id}")
    here = _robot_containers(run, robot_id, "running")
    if here:
        run_host(["docker", "kill", here[0]], what=f"docker kill robot {robot_id}")
        return here[0]
    if _elsewhere(run, robot_id):
        svc = service_name(run, f"robot-{robot_id}")
        run_host(["docker", "service", "scale", "--detach", f"{svc}=0"], what=f"scale robot {robot_id} to 0")
        return f"service:{svc}"
    raise DeployError(f"run {run} has no running task for robot {robot_id} (docker stack ps {stack_name(run)})")


def pause_task(run: str, robot_id: int) -> str:
    here = _robot_containers(run, robot_id, "running")
    if not here:
        where = "runs on another node" if _elsewhere(run, robot_id) else "is not running"
        raise DeployError(
            f"robot {robot_id}'s task {where}: `docker pause` acts on this node's containers only "
            "(kill and restart work on any node)"
        )
    run_host(["docker", "pause", here[0]], what=f"docker pause robot {robot_id}")
    return here[0]


def unpause_task(run: str, robot_id: int) -> str:
    here = _robot_containers(run, robot_id, "paused")
    if not here:
        raise DeployError(f"robot {robot_id} has no paused container on this node")
    run_host(["docker", "unpause", here[0]], what=f"docker unpause robot {robot_id}")
    return here[0]


def respawn_task(run: str, robot_id: int) -> str:
    """A new task for a killed robot: a new container of the same service (same id, same
    secret, same scenario). Not `docker start` of the dead one: that container is the old
    task's, which Swarm has written off."""
    svc = service_name(run, f"robot-{robot_id}")
    out = _docker("service", "inspect", "--format", "{{.Spec.Mode.Replicated.Replicas}}", svc)
    if out.stdout.strip() == "0":  # killed on another node by scaling down
        run_host(["docker", "service", "scale", "--detach", f"{svc}=1"], what=f"scale robot {robot_id} to 1")
    else:  # its one task failed (restart condition none): --force replaces it
        run_host(
            ["docker", "service", "update", "--force", "--detach", svc], what=f"docker service update robot {robot_id}"
        )
    return svc


def restart_task(run: str, robot_id: int) -> str:
    """Killed (SIGKILL, not a clean leave) and at once a new task."""
    with contextlib.suppress(DeployError):  # dead already: only the new task
        kill_task(run, robot_id)
        for cid in _robot_containers(run, robot_id):  # gone before the new one starts
            subprocess.run(["docker", "wait", cid], capture_output=True, timeout=30)
    return respawn_task(run, robot_id)


def swarm_fault(run: str, kind: str, robots: Iterable[int]) -> list[str]:
    """A process fault on a stack's robots: `containers.docker_fault`'s contract, for
    `faults.ContainerFaults` (the bus side of the one fault runner, `FaultRunner`, on containers)."""
    act = {
        "kill": kill_task,
        "freeze": pause_task,
        "thaw": unpause_task,
        "restart": restart_task,
        "respawn": respawn_task,
    }
    if kind not in act:
        raise DeployError(f"fault {kind!r} is not a task fault (choose from {', '.join(act)})")
    return [act[kind](run, k) for k in robots]


# -- the launcher's way in: a relay on the overlay, published on loopback ------------------------

RELAY_PY = """
import asyncio, sys
host, port = sys.argv[1].rsplit(":", 1)
async def pipe(r, w):
    try:
        while True:
            data = await r.read(65536)
            if not data:
                break
            w.write(data)
            await w.drain()
    except OSError:
        pass
    finally:
        w.close()
async def handle(r, w):
    try:
        ur, uw = await asyncio.open_connection(host, int(port))
    except OSError:
        w.close()
        return
    await asyncio.gather(pipe(r, uw), pipe(ur, w))
async def main():
    for _ in range(600):  # READY once the router answers: the launcher's session must not meet a closed relay
        try:
            _r, w = await asyncio.open_connection(host, int(port))
            w.close()
            break
        except OSError:
            await asyncio.sleep(0.2)
    server = await asyncio.start_server(handle, "0.0.0.0", int(sys.argv[2]))
    print("READY", flush=True)
    async with server:
        await server.serve_forever()
asyncio.run(main())
"""


def start_relay(run: str, image: str, user: str | None = None, timeout_s: float = 120.0) -> tuple[str, str]:
    """(container, endpoint): a TCP relay from 127.0.0.1:<ephemeral> to zone 0's router.

    A Swarm service publishes a port on every interface of every node; this container,
    outside the stack, publishes on loopback only: it sits on a bridge network of its own
    (where the port is published) and joins the stack's attachable overlay (where `router`
    resolves)."""
    stack = stack_name(run)
    edge = f"{stack}-edge"
    run_host(
        ["docker", "network", "create", "--driver", "bridge", "--label", f"swarmbed.run={run}", edge],
        what="docker network create (the relay's)",
    )
    user = user or f"{os.getuid()}:{os.getgid()}"
    cid = run_host(
        [
            "docker",
            "create",
            "--label",
            f"swarmbed.run={run}",
            "--label",
            "swarmbed.service=relay",
            "--name",
            f"{stack}-relay",
            "--network",
            edge,
            "-p",
            f"127.0.0.1::{ROUTER_PORT}",
            "--user",
            user,
            "--read-only",
            "--cap-drop",
            "ALL",
            "--security-opt",
            "no-new-privileges:true",
            "--init",
            "--entrypoint",
            "python3",
            image,
            "-c",
            RELAY_PY,
            f"router:{ROUTER_PORT}",
            str(ROUTER_PORT),
        ],
        what="docker create (the relay)",
    ).stdout.strip()
    run_host(["docker", "network", "connect", f"{stack}_swarm", cid], what="docker network connect (the relay)")
    run_host(["docker", "start", cid], what="docker start (the relay)")
    deadline = time.monotonic() + timeout_s
    # docker publishes the port at once (its proxy accepts, then drops, until the relay listens)
    while "READY" not in _docker("logs", cid).stdout:
        if time.monotonic() > deadline or _docker("inspect", "-f", "{{.State.Running}}", cid).stdout.strip() != "true":
            raise DeployError(f"the relay to the router did not get ready in {timeout_s:.0f} s: docker logs {cid[:12]}")
        time.sleep(0.2)  # polling the container's log for its READY line
    port = run_host(["docker", "port", cid, f"{ROUTER_PORT}/tcp"], what="docker port (the relay)").stdout
    line = next((ln for ln in port.splitlines() if ln.startswith("127.0.0.1:")), "")
    if not line:
        raise DeployError(f"the relay published no loopback port: {port.strip()!r}")
    return cid, f"tcp/{line.strip()}"


# -- the run -----------------------------------------------------------------------------


@dataclass
class StackOutcome:
    code: int  # the world's exit code (124: timeout)
    faults: list[dict]  # the process faults carried out (ContainerFaults' account)
    exit_codes: dict[str, int | None]  # each service's newest task
    phases_s: dict[str, float] = field(default_factory=dict)
    swarm_made: bool = False


class _Alive:
    """Liveliness tokens seen through the relay: when the recorder, the radio and every agent are up."""

    def __init__(self, rd: RunDir, endpoint: str):
        self.cond = threading.Condition()
        self.alive: set[str] = set()
        self.session = bus.open_session([endpoint], credentials.load_secret(rd.secret("control")), timeout_s=60)
        self.watch = bus.watch_alive(self.session, wire.Keys(rd.run), self._on)

    def _on(self, who: str, is_alive: bool) -> None:
        with self.cond:
            (self.alive.add if is_alive else self.alive.discard)(who)
            self.cond.notify_all()

    def wait(self, names: set[str], timeout_s: float, what: str) -> None:
        with self.cond:
            if not self.cond.wait_for(lambda: names <= self.alive, timeout_s):
                missing = sorted(names - self.alive)
                raise DeployError(
                    f"{what} not up after {timeout_s:.0f} s: {', '.join(missing[:8])} "
                    "(their logs: docker service logs <stack>_<name>)"
                )

    def close(self) -> None:
        with contextlib.suppress(Exception):
            self.session.close()


def execute_stack(
    stack_file: str | Path, run_dir: str | Path | None = None, timeout_s: float = 600.0, start_timeout_s: float = 300.0
) -> StackOutcome:
    """Deploy a stack file written by `write_stack`, carry the run to its end, take it all down."""
    stack_file = Path(stack_file)
    spec = files.load_yaml(stack_file.read_text())
    meta = spec.get("x-swarmbed") or {}
    if "run" not in meta:
        raise DeployError(f"{stack_file}: no x-swarmbed section; write it with `swarmbed deploy stack`")
    if meta["nodes"][0] != this_host():
        raise DeployError(
            f"{stack_file}: the run folder is bound on {meta['nodes'][0]}, zone 0's host, and this is "
            f"{this_host()}: run `swarmbed deploy stack --up` there"
        )
    if image_id(meta["image"]) is None:
        raise DeployError(
            f"no image {meta['image']} on this node: swarmbed deploy image (and on each other node: "
            f"docker save {meta['image']} | ssh NODE docker load)"
        )
    rd = rundir.open_run(Path(run_dir or meta["run_dir"]))
    run, stack = meta["run"], meta["stack"]
    plan = fault_plan(load(rd.scenario))
    robots = [s for s in spec["services"] if s.startswith("robot-")]
    routers = [s for s in spec["services"] if s.startswith("router")]
    phases: dict[str, float] = {}
    code, driver, alive, t0 = 124, None, None, time.monotonic()
    done: list[dict] = []
    exit_codes: dict[str, int | None] = {}
    with swarm_for_run() as made:
        try:
            t = time.monotonic()
            # the launcher's order, which Swarm has no depends_on for: the routers alone first
            # (a client that finds a router still starting is refused, not kept waiting), the
            # recorder, the radio and the agents, the world last; all but the routers at 0 replicas now
            later = [s for s in spec["services"] if s not in routers]
            override = files.dump_yaml(
                [{"version": STACK_VERSION, "services": {s: {"deploy": {"replicas": 0}} for s in later}}]
            )
            out = run_host(
                ["docker", "stack", "deploy", "--resolve-image", "never", "-c", str(stack_file), "-c", "-", stack],
                what="docker stack deploy",
                input=override,
                timeout=300,
                fix="docker stack ps --no-trunc " + stack,
            )
            # what the engine would not take from the file (`Ignoring unsupported options: ...`)
            ignored = [ln.strip() for ln in (out.stdout + out.stderr).splitlines() if "gnoring" in ln]
            for line in ignored:
                say(f"docker stack deploy: {line}")
            rundir.update_meta(rd, stack_deploy_ignored=ignored)
            phases["deploy"] = time.monotonic() - t
            wait_tasks(stack, routers, ("running",), start_timeout_s, "the routers")  # running: healthy
            _relay, endpoint = start_relay(run, meta["image"])
            rundir.update_meta(rd, endpoint=endpoint, backend="swarm", stack=stack)
            alive = _Alive(rd, endpoint)
            alive.wait({"router", *(f"router-{z}" for z in range(1, len(routers)))}, start_timeout_s, "the routers")
            phases["routers"] = time.monotonic() - t
            t = time.monotonic()
            scale(stack, {"recorder": 1})
            alive.wait({"recorder"}, start_timeout_s, "the recorder")
            phases["recorder"] = time.monotonic() - t
            t = time.monotonic()
            scale(stack, {"radio": 1, **{s: 1 for s in robots}})
            alive.wait(
                {"radio", *(f"robot/{s.removeprefix('robot-')}" for s in robots)},
                start_timeout_s,
                "the radio and the agents",
            )
            phases["agents"] = time.monotonic() - t  # N agents started: scaled up to every token seen
            driver = ContainerFaults(rd, plan, endpoint, act=swarm_fault)
            alive.close()
            t = time.monotonic()
            scale(stack, {"world": 1})
            deadline = t + timeout_s
            while True:
                world = latest(tasks(stack)).get("world")
                if world is not None and world.state in TERMINAL:
                    code = world.exit_code if world.exit_code is not None else 1
                    if world.state == "rejected":
                        say(f"the world's task was rejected: {world.error}")
                    break
                if time.monotonic() > deadline:
                    say(f"the world server did not finish in {timeout_s:.0f} s: stopping the run")
                    break
                time.sleep(0.5)  # polling the engine for the task's state
            phases["run"] = time.monotonic() - t
            t = time.monotonic()
            done = driver.close()  # no fault after the end
            _stop_in_order(run, stack, robots)
            phases["stop"] = time.monotonic() - t
        finally:
            if driver is not None:
                done = driver.close()
            if alive is not None:
                alive.close()
            t = time.monotonic()
            with contextlib.suppress(Exception):
                exit_codes = save_logs(stack, rd.logs)
            remove_stack(run)
            phases["remove"] = time.monotonic() - t
    phases["total"] = time.monotonic() - t0
    say(f"stack run {run}: " + ", ".join(f"{k} {v:.1f} s" for k, v in phases.items()))
    rundir.update_meta(rd, stack_phases_s={k: round(v, 2) for k, v in phases.items()}, swarm_made=made)
    return StackOutcome(code, done, exit_codes, phases, made)


def _stop_in_order(run: str, stack: str, robots: list[str]) -> None:
    """The launcher's order: robots and radio (a paused one thawed first, so that it takes its
    SIGTERM), then the recorder, whose SIGTERM finalises the MCAP; the routers go with the stack.

    `docker stop` of this node's task containers, not the services scaled to 0: Swarm deletes
    a scaled-down task with its container, and its log and exit code with it. A task on
    another node is scaled down (its log then ends with what `docker service logs` had)."""
    paused = _docker("ps", "-q", "--filter", "status=paused", "--filter", f"label=swarmbed.run={run}").stdout.split()
    if paused:
        _docker("unpause", *paused)
    me = _docker("info", "--format", "{{.Swarm.NodeID}}").stdout.strip()
    clients = [*robots, "radio"]
    away = [s for s, t in latest(tasks(stack)).items() if s in clients and t.state == "running" and t.node != me]
    if away:
        scale(stack, {s: 0 for s in away})
    for kinds, grace_s in ((("robot", "radio"), ROBOT_STOP_S), (("recorder",), RECORDER_STOP_S)):
        here = [
            c
            for kind in kinds
            for c in _docker(
                "ps", "-q", "--filter", f"label=swarmbed.run={run}", "--filter", f"label=swarmbed.service={kind}"
            ).stdout.split()
        ]
        if here:  # in parallel, each with its grace, then SIGKILL
            _docker("stop", "-t", str(grace_s), *here, timeout=grace_s + 120)


def save_logs(stack: str, logs_dir: Path) -> dict[str, int | None]:
    """Every service's log (all its tasks) into OUT/logs/<service>.log; each one's newest task's exit code."""
    logs_dir.mkdir(parents=True, exist_ok=True)
    newest = {name: t for name, t in latest(tasks(stack)).items() if name != "?"}  # "?": a service gone meanwhile
    for name in newest:
        with open(logs_dir / f"{name}.log", "wb") as f:
            subprocess.run(
                ["docker", "service", "logs", "--raw", "--no-trunc", f"{stack}_{name}"],
                stdout=f,
                stderr=subprocess.STDOUT,
                timeout=120,
            )
    return {name: t.exit_code for name, t in sorted(newest.items())}


def leftovers(run: str) -> dict[str, list[str]]:
    """What of the run is still on this engine: services, secrets, configs, networks, containers."""
    stack = stack_name(run)
    ns = f"label=com.docker.stack.namespace={stack}"
    if swarm_state()[0] != "active":
        found = {}
    else:
        found = {
            kind: _docker(kind, "ls", "-q", "--filter", ns).stdout.split() for kind in ("service", "secret", "config")
        }
    found["network"] = sorted(
        set(
            _docker("network", "ls", "-q", "--filter", ns).stdout.split()
            + _docker("network", "ls", "-q", "--filter", f"label=swarmbed.run={run}").stdout.split()
        )
    )
    found["container"] = _docker("ps", "-aq", "--filter", f"label=swarmbed.run={run}").stdout.split()
    return {k: v for k, v in found.items() if v}


def remove_stack(run: str, timeout_s: float = 120.0) -> dict[str, list[str]]:
    """The stack and everything of the run: `docker stack rm`, then, once the tasks' containers
    are gone, whatever that left (a network still in use then); returns what could not go."""
    stack = stack_name(run)
    _docker("rm", "-f", f"{stack}-relay")
    if swarm_state()[0] == "active":
        _docker("stack", "rm", stack, timeout=120)
    deadline = time.monotonic() + timeout_s
    while True:
        left = leftovers(run)
        containers = left.get("container", [])
        if not containers or time.monotonic() > deadline:
            break
        time.sleep(0.5)  # the swarm's agent removes the tasks' containers on its own time
    if left.get("container"):
        _docker("rm", "-f", *left["container"])
    for kind in ("service", "secret", "config", "network"):
        if left.get(kind):
            _docker(kind, "rm", *left[kind])
    left = leftovers(run)
    if left:
        say(f"left behind by run {run}: {left}")
    return left


def run_scenario_swarm(
    scenario: Scenario,
    out_dir: str | Path,
    *,
    timeout_s: float | None = None,
    zones: int = 1,
    nodes: list[str] | None = None,
    image: str | None = None,
    build: bool = True,
    controller_paths: Iterable[str | Path] = (),
) -> int:
    """`swarmbed run --backend swarm` (and `deploy stack --up`): write the stack, run it, write summary.json.

    `controller_paths`: controller folders mounted in the robots' tasks (`--controller-path DIR`).
    """
    t0 = time.monotonic()
    if build:  # the tasks must run the code this host runs; warm, seconds
        image, _ = build_image(tag=image, with_dirs=baked_dirs(image))  # an image made --with DIR keeps DIR
    rd, stack_file = write_stack(
        scenario, out_dir, zones=zones, nodes=nodes, image=image, controller_paths=controller_paths
    )
    return finish(scenario, rd, stack_file, t0, timeout_s)


def finish(scenario: Scenario, rd: RunDir, stack_file: Path, t0: float, timeout_s: float | None = None) -> int:
    timeout_s = timeout_s or 120.0 + 10.0 * scenario.duration_s
    outcome = execute_stack(stack_file, rd.path, timeout_s)
    restarts: dict[str, int] = {}  # new processes per robot, as the launcher counts them
    for f in outcome.faults:
        if f["action"] == "restart" and f.get("active", True):
            for k in f["robots"]:
                restarts[f"robot-{k}"] = restarts.get(f"robot-{k}", 0) + 1
    summary = write_summary(
        rd,
        scenario,
        wall_time_s=time.monotonic() - t0,
        failure=None if outcome.code == 0 else f"the world server's task exited {outcome.code}",
        interrupted=False,
        faults=outcome.faults,
        exit_codes={**outcome.exit_codes, "world": outcome.code},
        restarts=restarts,
    )
    digest = str(summary.get("digest", ""))[:12]
    print(
        f"{scenario.name}: {'success' if summary.get('success') else 'no success'}, digest {digest}; "
        f"run folder {rd.path}"
    )
    return 0 if outcome.code == 0 else 1
