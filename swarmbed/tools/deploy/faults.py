"""The launcher's part of the process faults on a run's containers (`ContainerFaults`).

The one fault runner of every backend (`swarmbed.tools.faults.FaultRunner`) over the
robots' containers (`ContainerRobots`); the compose run and the Swarm stack hand it their
plan and their way of acting on a robot.
"""

from __future__ import annotations

import subprocess
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING

from swarmbed.core import faults
from swarmbed.tools.deploy.containers import docker_fault
from swarmbed.tools.deploy.host import DeployError
from swarmbed.tools.deploy.host import say as _say
from swarmbed.tools.faults import FaultRunner

if TYPE_CHECKING:
    from swarmbed.tools.rundir import RunDir


def _exit_code(container: str, timeout_s: float = 30.0) -> int | None:
    """The container's exit code once it has stopped (`docker wait`); None if it did not."""
    try:
        out = subprocess.run(["docker", "wait", container], capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return None
    return int(out.stdout.strip()) if out.returncode == 0 and out.stdout.strip().isdigit() else None


class ContainerRobots:
    """The process faults on a run's robot containers (`faults.RobotBackend`), one robot at
    a time through `act`: compose's containers (`docker_fault`) or a stack's tasks
    (`stack.swarm_fault`). A robot it cannot act on (dead already, gone) is said and left out."""

    def __init__(self, run: str, act: Callable[[str, str, Iterable[int]], list[str]]):
        self.run, self.act = run, act

    def kill(self, robots) -> dict[int, int | None]:
        # the container's own word that it died of SIGKILL (137), for the run's account; and
        # down before anything starts it again
        return {k: _exit_code(cid) for k, cid in self._each("kill", robots).items()}

    def freeze(self, robots) -> list[int]:
        return list(self._each("freeze", robots))

    def thaw(self, robots) -> list[int]:
        return list(self._each("thaw", robots))

    def respawn(self, robots) -> list[int]:
        return list(self._each("respawn", robots))

    def _each(self, action: str, robots) -> dict[int, str]:
        """{robot: container (or task)} of the robots `action` was done to."""
        done = {}
        for k in robots:
            try:
                done[k] = self.act(self.run, action, [k])[0]
            except DeployError as exc:
                _say(f"fault {action} robot {k}: {exc}")
        return done


class ContainerFaults:
    """The launcher's part of the process faults on a compose run's containers (or a stack's
    tasks: `act`): the scheduled ones and the live ones (`swarmbed fault KIND --run OUT`),
    carried out by the one fault runner of every backend (`swarmbed.tools.faults.FaultRunner`)
    over `ContainerRobots`, as `swarmbed run` does on local processes.

    It reads the clock and the control key through the router's published port (user
    `control`) and logs each step on the run's events. A paused container lives in wall
    time, as a stopped process does: a freeze's `duration_s` is wall time. The world takes a
    scheduled kill's or restart's robot out at its exact tick itself, so lockstep stays
    reproducible however late `docker kill` lands.
    """

    def __init__(
        self,
        rd: RunDir,
        plan: list[faults.Planned],
        endpoint: str,
        act: Callable[[str, str, Iterable[int]], list[str]] | None = None,
    ):
        from swarmbed.core import bus, credentials, wire

        self.keys = wire.Keys(rd.run)
        self.session = bus.open_session([endpoint], credentials.load_secret(rd.secret("control")))
        events = bus.publisher(self.session, self.keys.events)
        self.runner = FaultRunner(
            ContainerRobots(rd.run, act or docker_fault), plan, lambda ev: events.put(wire.encode(ev))
        ).start()
        self.subs = [
            bus.subscribe(self.session, self.keys.clock, self._on_clock),
            bus.subscribe(self.session, self.keys.control, self._on_control),
        ]
        self.closed = False

    def _on_clock(self, _key: str, payload: bytes) -> None:
        from swarmbed.core import wire

        self.runner.on_clock(wire.decode(payload, wire.Clock).tick)

    def _on_control(self, _key: str, payload: bytes) -> None:
        from swarmbed.core import wire

        try:
            c = wire.decode(payload, wire.Control)
        except wire.WireError:
            return
        self.runner.on_control(c)

    def close(self) -> list[dict]:
        """Stop acting: the run is over (`run_compose` thaws whatever is still paused).
        Returns what was done, as the summary's `fault_actions`."""
        if self.closed:
            return self.runner.done
        self.closed = True
        done = self.runner.close()
        for sub in self.subs:
            sub.undeclare()
        self.session.close()
        return done
