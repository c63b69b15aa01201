"""A run on one machine in containers: the compose file, and the run carried through it.

The compose file is generated from the same `Scenario` object as the local launcher's
processes: a router per zone, the world server, the radio emulator, the recorder and one
service per robot, on a private (internal) network. Each service sees only its own
credentials: robots get their secret file and the resolved scenario, nothing else of the
run folder; world, radio and recorder get the run folder with every other process's secret
masked. Containers run as the calling user, so the run folder's files stay the user's.
A controller folder (`--controller-path DIR`) is mounted read-only in the robots' containers
and put on their SWARMBED_CONTROLLER_PATH.
"""

from __future__ import annotations

import os
import shutil
import subprocess
import time
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from swarmbed.core.scenario import Scenario, load
from swarmbed.tools import rundir
from swarmbed.tools.deploy import files
from swarmbed.tools.deploy.containers import containers, fault_plan
from swarmbed.tools.deploy.faults import ContainerFaults
from swarmbed.tools.deploy.host import DeployError, image_env, image_tag, run_host, say, version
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


def compose_spec(
    scenario: Scenario,
    rd: RunDir,
    *,
    image: str | None = None,
    zones: int = 1,
    user: str | None = None,
    publish_router: bool = True,
    controller_paths: Iterable[str | Path] = (),
    image_controller_path: str = "",
) -> dict:
    """The compose file of one run, as a dict (what `write_compose` writes as YAML).

    `controller_paths`: folders mounted read-only in the robots' containers, first on their
    SWARMBED_CONTROLLER_PATH, before `image_controller_path` (what the image sets itself).
    """
    image = image or image_tag()
    mounted = controller_folders(controller_paths, MOUNTED_CONTROLLERS)
    user = user or f"{os.getuid()}:{os.getgid()}"
    run_dir = str(rd.path.resolve())
    run = rd.run
    scn = "/run/scenario.toml"
    labels = {"swarmbed.run": run}

    def hardened(service: str, command: list[str], networks, **extra) -> dict:
        return {
            "image": image,
            "command": command,
            "user": user,
            "init": True,  # tini as PID 1: SIGTERM reaches the process, zombies are reaped
            "read_only": True,
            "tmpfs": ["/tmp"],
            "cap_drop": ["ALL"],
            "security_opt": ["no-new-privileges:true"],
            "environment": {"HOME": "/tmp", "PYTHONUNBUFFERED": "1", "RUST_LOG": "error"},
            "networks": networks,
            "labels": {**labels, "swarmbed.service": service, **extra.pop("labels", {})},
            "stop_grace_period": "15s",
            **extra,
        }

    private_files, private_dirs = private_entries(rd.path)

    def client(service: str, argv: list[str], user_name: str, zone: int, *, folder: bool, after=()) -> dict:
        connect = f"tcp/{router_name(zone)}:{ROUTER_PORT}"
        cmd = (
            argv
            + ["--scenario", scn, "--run", run, "--connect", connect, "--secret", f"/run/secrets/{user_name}.json"]
            + (["--out", "/run"] if folder else [])
        )
        depends = {router_name(zone): {"condition": "service_healthy"}}
        depends.update({a: {"condition": "service_started"} for a in after})
        svc = hardened(
            service,
            cmd,
            ["swarm"],
            secrets=[{"source": user_name, "target": f"{user_name}.json"}],
            depends_on=depends,
        )
        if folder:
            svc["volumes"] = [f"{run_dir}:/run", *(f"/dev/null:/run/{f}:ro" for f in private_files)]
            svc["tmpfs"] = ["/tmp", *(f"/run/{d}" for d in private_dirs)]
        else:
            svc["volumes"] = [f"{rd.scenario.resolve()}:{scn}:ro"]
        return svc

    groups = zones_of(scenario.robot_ids, zones)
    services: dict[str, dict] = {}
    for z in range(zones):
        # the router writes Zenoh's user dictionary next to credentials.json: a tmpfs, so
        # that file never lands in the run folder that world, radio and recorder mount
        cmd = [
            "router",
            "--scenario",
            scn,
            "--run",
            run,
            "--credentials",
            "/run/secrets/credentials.json",
            "--listen",
            f"tcp/0.0.0.0:{ROUTER_PORT}",
            "--index",
            str(z),
        ]
        # routers mesh: each connects to the ones before it, so zone z reaches zone 0 in one hop
        for other in range(z):
            cmd += ["--connect", f"tcp/{router_name(other)}:{ROUTER_PORT}"]
        nets = ["swarm", "edge"] if (z == 0 and publish_router) else ["swarm"]
        svc = hardened(router_name(z), cmd, nets, labels={"swarmbed.zone": str(z)})
        svc["volumes"] = [f"{rd.scenario.resolve()}:{scn}:ro"]
        svc["tmpfs"] = ["/tmp", "/run/secrets"]
        svc["secrets"] = [{"source": "credentials", "target": "credentials.json"}]
        svc["healthcheck"] = {
            "test": [
                "CMD",
                "python3",
                "-c",
                f"import socket; socket.create_connection(('127.0.0.1', {ROUTER_PORT}), 1)",
            ],
            "interval": "1s",
            "timeout": "2s",
            "retries": 60,
        }
        if z > 0:
            svc["depends_on"] = {router_name(o): {"condition": "service_healthy"} for o in range(z)}
        if z == 0 and publish_router:
            # the host's `swarmbed fault` reaches the run here; loopback only, an ephemeral port
            svc["ports"] = [f"127.0.0.1::{ROUTER_PORT}"]
        services[router_name(z)] = svc
    services["recorder"] = client("recorder", ["record"], "recorder", 0, folder=True)
    services["radio"] = client("radio", ["radio"], "radio", 0, folder=True, after=("recorder",))
    for z, ids in enumerate(groups):
        for k in ids:
            svc = client("robot", ["agent", "--id", str(k)], f"robot-{k}", z, folder=False)
            svc["labels"].update({"swarmbed.robot": str(k), "swarmbed.zone": str(z)})
            if mounted:
                svc["volumes"] += [f"{host}:{target}:ro" for host, target in mounted]
                svc["environment"][CONTROLLER_PATH_ENV] = controller_path(
                    (t for _h, t in mounted), image_controller_path
                )
            services[f"robot-{k}"] = svc
    # the world starts last in the launcher too: it waits for everyone, then ticks
    services["world"] = client("world", ["world"], "world", 0, folder=True, after=("recorder", "radio"))
    users = ["world", "radio", "recorder"] + [f"robot-{k}" for k in scenario.robot_ids]
    networks: dict = {"swarm": {"driver": "bridge", "internal": True, "labels": labels}}
    if publish_router:
        networks["edge"] = {"driver": "bridge", "labels": labels}
    return {
        "x-swarmbed": {
            "run": run,
            "run_dir": run_dir,
            "project": compose_project(run),
            "scenario": scenario.name,
            "zones": zones,
            "image": image,
            "version": version(),
        },
        "services": services,
        "networks": networks,
        "secrets": {
            "credentials": {"file": str(rd.credentials.resolve())},
            **{u: {"file": str(rd.secret(u).resolve())} for u in users},
        },
    }


def write_compose(
    scenario: Scenario,
    out_dir: str | Path,
    compose_file: str | Path | None = None,
    *,
    run_name: str | None = None,
    image: str | None = None,
    zones: int = 1,
    publish_router: bool = True,
    controller_paths: Iterable[str | Path] = (),
) -> tuple[RunDir, Path]:
    """Prepare the run folder and write its compose file (default OUT/compose.yaml).

    With `controller_paths`, the image's own SWARMBED_CONTROLLER_PATH (its `--with` folders)
    is read from the image, if it is there, and kept after the mounted folders.
    """
    controller_paths = list(controller_paths)
    controller_folders(controller_paths, MOUNTED_CONTROLLERS)  # a wrong folder fails before the run folder is made
    image = image or image_tag()
    rd = rundir.prepare(scenario, out_dir, run_name)
    path = Path(compose_file) if compose_file else rd.path / "compose.yaml"
    baked = image_env(image, CONTROLLER_PATH_ENV) if controller_paths else ""
    spec = compose_spec(
        scenario,
        rd,
        image=image,
        zones=zones,
        publish_router=publish_router,
        controller_paths=controller_paths,
        image_controller_path=baked,
    )
    path.parent.mkdir(parents=True, exist_ok=True)
    header = (
        f"# swarmbed {version()}: run {rd.run} of scenario {scenario.name!r}, {len(scenario.robot_ids)} robots.\n"
        f"# docker compose -p {compose_project(rd.run)} -f {path} up --abort-on-container-exit --exit-code-from world\n"
        f"# or, surviving robots killed on purpose: swarmbed deploy up {path}\n"
    )
    path.write_text(header + files.dump_yaml([spec]))
    rundir.update_meta(rd, backend="docker", compose_file=str(path.resolve()), compose_project=compose_project(rd.run))
    return rd, path


def compose_command() -> list[str]:
    """`docker compose` (v2) where it works, else `docker-compose` (v1, as on this machine)."""
    if subprocess.run(["docker", "compose", "version"], capture_output=True).returncode == 0:
        return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    raise DeployError("neither `docker compose` nor `docker-compose` works: apt-get install docker-compose")


def run_compose(compose_file: str | Path, run_dir: str | Path | None = None, timeout_s: float = 600.0) -> int:
    """Run a generated compose file to the end; returns the world server's exit code."""
    return execute_compose(compose_file, run_dir, timeout_s).code


@dataclass
class ComposeOutcome:
    code: int  # the world server's exit code (124: timeout)
    faults: list[dict]  # the process faults carried out, as the launcher accounts them
    exit_codes: dict[str, int | None]  # each service's container (None: still running when it was saved)


def execute_compose(
    compose_file: str | Path, run_dir: str | Path | None = None, timeout_s: float = 600.0, view_url: str | None = None
) -> ComposeOutcome:
    """run_compose, with the faults carried out and every container's exit code.

    `up -d`, then wait for the world container (not `--abort-on-container-exit`: a robot
    killed on purpose must not end the experiment), stop the rest in the launcher's order,
    keep every container's log in OUT/logs/, and take the containers and networks down —
    also on timeout, error or Ctrl-C. 124 on timeout. The scenario's process faults
    (`[[faults]]` kill, freeze, restart) and the live ones (`swarmbed fault kill|freeze|
    thaw|restart --run OUT`) are carried out on the robots' containers (`ContainerFaults`).
    With `view_url`, the live run is streamed from the host to that Rerun viewer (`run
    --backend docker --view [web]`): rerun is not in the image, the published router is.
    """
    compose_file = Path(compose_file)
    spec = files.load_yaml(compose_file.read_text())
    meta = spec.get("x-swarmbed") or {}
    if "run" not in meta:
        raise DeployError(f"{compose_file}: no x-swarmbed section; write it with `swarmbed deploy compose`")
    run_dir = Path(run_dir or meta["run_dir"])
    rd = rundir.open_run(run_dir)
    base = compose_command() + ["-p", meta["project"], "-f", str(compose_file)]
    deadline = time.monotonic() + timeout_s
    code = 124
    plan = fault_plan(load(rd.scenario))
    driver = None
    viewer = None
    if view_url is not None:
        # the viewer's side now, the session once the router is published: rerun's import and
        # set-up hold the GIL for seconds on a busy machine (the import alone 4 s at load 17),
        # which mid-run would starve ContainerFaults' clock callback, and a session that does
        # not read stalls the router (congestion control BLOCK); before `up` it costs nothing
        from swarmbed.tools import replay

        viewer = replay.stream_live(rd, None, url=view_url, attach=False)
    phases: dict[str, float] = {}
    t = time.monotonic()
    try:
        try:
            run_host(
                base + ["up", "-d", "--no-build"],
                what="compose up",
                timeout=timeout_s,
                fix=f"the containers' logs are in {rd.logs}/; a missing image: swarmbed deploy image "
                f"(this file needs {meta.get('image')})",
            )
        except subprocess.TimeoutExpired:
            say(f"compose up did not finish in {timeout_s:.0f} s: stopping the run")
            return ComposeOutcome(124, [], {})
        phases["up"] = time.monotonic() - t
        t = time.monotonic()
        endpoint = _publish_endpoint(rd, meta)
        if plan and endpoint is None:
            raise DeployError(
                f"{compose_file}: the scenario schedules process faults, which need the router "
                "published on the host: write the file without --no-publish"
            )
        if endpoint is not None:  # the scheduled process faults, and the live ones of `swarmbed fault`
            driver = ContainerFaults(rd, plan, endpoint)
        if viewer is not None:
            viewer = viewer.attach(rd, None, connect=[endpoint] if endpoint else None)
        world = containers(run=meta["run"], service="world")[0]
        left = max(1.0, deadline - time.monotonic())
        try:
            out = subprocess.run(["docker", "wait", world], capture_output=True, text=True, timeout=left)
            code = int(out.stdout.strip() or 1)
        except subprocess.TimeoutExpired:
            say(f"the world server did not finish in {timeout_s:.0f} s: stopping the run")
            code = 124
        # the launcher's order: robots and radio, then the recorder (SIGTERM finalises the
        # MCAP: summary and indexes), the routers last, with `down`
        phases["run"] = time.monotonic() - t
        t = time.monotonic()
        if driver is not None:
            driver.close()  # no fault after the end
        # a paused robot (scheduled, or frozen live by `swarmbed fault`) could not take its
        # SIGTERM: thawed, it stops cleanly instead of being killed after the grace period
        paused = run_host(
            ["docker", "ps", "-q", "--filter", "status=paused", "--filter", f"label=swarmbed.run={meta['run']}"],
            what="docker ps",
        ).stdout.split()
        if paused:
            subprocess.run(["docker", "unpause", *paused], capture_output=True)
        clients = [n for n in spec["services"] if n.startswith("robot-")] + ["radio"]
        subprocess.run(base + ["stop", "-t", "10", *clients], capture_output=True, timeout=180)
        subprocess.run(base + ["stop", "-t", "30", "recorder"], capture_output=True, timeout=60)
    finally:
        if viewer is not None:
            viewer.close()
        done = driver.close() if driver is not None else []
        exit_codes = _save_logs(meta["run"], rd.logs)
        subprocess.run(base + ["down", "--volumes", "--remove-orphans", "-t", "5"], capture_output=True, timeout=180)
        if "run" in phases:
            phases["stop+down"] = time.monotonic() - t
            say("compose run " + meta["run"] + ": " + ", ".join(f"{k} {v:.1f} s" for k, v in phases.items()))
    return ComposeOutcome(code, done, exit_codes)


def _publish_endpoint(rd: RunDir, meta: dict) -> str | None:
    """The router's endpoint on the host, also written into run.json for `swarmbed fault --run OUT`."""
    routers = containers(run=meta["run"], service="router")
    if not routers:
        return None
    out = subprocess.run(["docker", "port", routers[0], f"{ROUTER_PORT}/tcp"], capture_output=True, text=True)
    line = out.stdout.strip().splitlines()[0] if out.returncode == 0 and out.stdout.strip() else ""
    if not line:
        return None
    endpoint = f"tcp/{line}"
    rundir.update_meta(rd, endpoint=endpoint, backend="docker", compose_project=meta["project"])
    return endpoint


def _save_logs(run: str, logs_dir: Path) -> dict[str, int | None]:
    """Every container's log into OUT/logs/<service>.log; returns their exit codes."""
    logs_dir.mkdir(parents=True, exist_ok=True)
    codes: dict[str, int | None] = {}
    for cid in containers(run=run):
        info = subprocess.run(
            [
                "docker",
                "inspect",
                "-f",
                '{{index .Config.Labels "com.docker.compose.service"}}|{{.State.Status}}|{{.State.ExitCode}}',
                cid,
            ],
            capture_output=True,
            text=True,
        )
        name, status, code = (info.stdout.strip().split("|") + ["", "", ""])[:3]
        name = name or cid[:12]  # not a compose service (or inspect failed): the container's id
        codes[name] = int(code) if status == "exited" and code.lstrip("-").isdigit() else None
        with open(logs_dir / f"{name}.log", "wb") as f:
            subprocess.run(["docker", "logs", cid], stdout=f, stderr=subprocess.STDOUT)
    return dict(sorted(codes.items()))


def run_scenario_docker(
    scenario: Scenario,
    out_dir: str | Path,
    *,
    timeout_s: float | None = None,
    zones: int = 1,
    view: bool = False,
    view_url: str | None = None,
    controller_paths: Iterable[str | Path] = (),
) -> int:
    """`swarmbed run --backend docker`: write the compose file, run it, write summary.json.

    `controller_paths`: controller folders mounted in the robots' containers (`swarmbed run
    --controller-path DIR`).
    """
    t0 = time.monotonic()
    # the containers must run the code this host runs (the scenario was resolved by it):
    # a warm build is seconds when nothing changed, and only the project layer otherwise
    build_image(with_dirs=baked_dirs())  # an image made --with DIR keeps DIR
    rd, compose_file = write_compose(scenario, out_dir, zones=zones, controller_paths=controller_paths)
    # generous: lockstep runs faster than real time when it can, slower when N is large
    timeout_s = timeout_s or 120.0 + 10.0 * scenario.duration_s
    if view and view_url is None:
        from swarmbed.tools.replay import viewer_url  # rerun: on the host only, not in the image

        view_url = viewer_url()
    outcome = execute_compose(compose_file, rd.path, timeout_s, view_url=view_url)
    code = outcome.code
    restarts: dict[str, int] = {}  # new processes per robot, as the launcher counts them
    for f in outcome.faults:
        if f["action"] == "restart" and f.get("active", True):  # not a live restart's return
            for k in f["robots"]:
                restarts[f"robot-{k}"] = restarts.get(f"robot-{k}", 0) + 1
    summary = write_summary(
        rd,
        scenario,
        wall_time_s=time.monotonic() - t0,
        failure=None if code == 0 else f"the world server's container exited {code}",
        interrupted=False,
        faults=outcome.faults,
        exit_codes={**outcome.exit_codes, "world": code},
        restarts=restarts,
    )
    print(f"{scenario.name}: {'success' if summary.get('success') else 'no success'}; run folder {rd.path}")
    return 0 if code == 0 else 1
