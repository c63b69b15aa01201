"""The robots' containers of a run, found by label and acted on: kill, pause, unpause,
start again, restart; and which of them the scenario's process faults take, when.

`docker_fault` is what `ContainerFaults` does to a compose run's robot; the Swarm stack
has its own (`stack.swarm_fault`), of the same contract.
"""

from __future__ import annotations

import subprocess
from collections.abc import Callable, Iterable

from swarmbed.core import faults
from swarmbed.core.scenario import Scenario
from swarmbed.tools.deploy.host import DeployError, run_host
from swarmbed.tools.faults import SCHEDULED_KINDS


def containers(**labels: str) -> list[str]:
    argv = ["docker", "ps", "-aq", "--no-trunc"]
    for k, v in labels.items():
        argv += ["--filter", f"label=swarmbed.{k}={v}"]
    return run_host(argv, what="docker ps").stdout.split()


def robot_container(run: str, robot_id: int) -> str:
    """The container id of robot `robot_id` of run `run` (by label, whatever compose named it)."""
    ids = containers(run=run, robot=str(robot_id))
    if not ids:
        raise DeployError(
            f"run {run} has no container for robot {robot_id} (docker ps -a --filter label=swarmbed.run={run})"
        )
    return ids[0]


def kill_robot_container(run: str, robot_id: int, signal: str = "KILL") -> str:
    cid = robot_container(run, robot_id)
    run_host(["docker", "kill", "--signal", signal, cid], what=f"docker kill robot {robot_id}")
    return cid


def pause_robot_container(run: str, robot_id: int) -> str:
    cid = robot_container(run, robot_id)
    run_host(["docker", "pause", cid], what=f"docker pause robot {robot_id}")
    return cid


def unpause_robot_container(run: str, robot_id: int) -> str:
    cid = robot_container(run, robot_id)
    run_host(["docker", "unpause", cid], what=f"docker unpause robot {robot_id}")
    return cid


def start_robot_container(run: str, robot_id: int) -> str:
    """Start a killed robot's container again, once it is down (`docker start` on a container
    still going down does nothing): the same container, so the same id, secret and scenario."""
    cid = robot_container(run, robot_id)
    run_host(["docker", "wait", cid], what=f"docker wait robot {robot_id}", timeout=30)
    run_host(["docker", "start", cid], what=f"docker start robot {robot_id}")
    return cid


def restart_robot_container(run: str, robot_id: int) -> str:
    """Restart: SIGKILL (unless it is dead already), then the same container started again.

    Not `docker restart`: that sends SIGTERM first, and a robot that leaves cleanly is not
    one that died.
    """
    cid = robot_container(run, robot_id)
    subprocess.run(["docker", "kill", cid], capture_output=True)  # "is not running" is fine
    return start_robot_container(run, robot_id)


def docker_fault(run: str, kind: str, robots: Iterable[int]) -> list[str]:
    """A process fault on containers: kill, freeze, thaw, restart or respawn (start a killed
    one again: `LiveProcessFault`'s steps) each robot."""
    act: dict[str, Callable[[str, int], str]] = {
        "kill": kill_robot_container,
        "freeze": pause_robot_container,
        "thaw": unpause_robot_container,
        "restart": restart_robot_container,
        "respawn": start_robot_container,
    }
    if kind not in act:
        raise DeployError(f"fault {kind!r} is not a container fault (choose from {', '.join(act)})")
    return [act[kind](run, k) for k in robots]


def fault_plan(scenario: Scenario) -> list[faults.Planned]:
    """The scenario's process faults, from the one schedule the local launcher and the world
    use (`faults.schedule`): a docker run loses the same robots at the same ticks."""
    return faults.schedule(scenario, SCHEDULED_KINDS)
