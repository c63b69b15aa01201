"""The launcher's part of the process faults on a run's containers (`ContainerFaults`).

Kept alone, as it was in the single deploy module, with only what it needs: the compose
run and the Swarm stack hand it their plan and their way of acting on a robot.
"""

from __future__ import annotations

import subprocess
import time
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING

from swarmbed.core import faults
from swarmbed.tools.deploy.containers import docker_fault
from swarmbed.tools.deploy.host import DeployError
from swarmbed.tools.deploy.host import say as _say
from swarmbed.tools.faults import Later, LiveProcessFault, pop_due

if TYPE_CHECKING:
    from swarmbed.tools.rundir import RunDir


def _exit_code(container: str, timeout_s: float = 30.0) -> int | None:
    """The container's exit code once it has stopped (`docker wait`); None if it did not."""
    try:
        out = subprocess.run(["docker", "wait", container], capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return None
    return int(out.stdout.strip()) if out.returncode == 0 and out.stdout.strip().isdigit() else None



class ContainerFaults:
    """The launcher's part of the process faults, on a compose run's containers: the
    scheduled ones and the live ones (`swarmbed fault KIND --run OUT`).

    As `swarmbed run` does for local processes: each scheduled fault at its simulated tick
    (the clock read through the router's published port, user `control`), a live one when
    its order arrives on the control key, logged at the tick seen then; a freeze thawed and
    a live restart's robot started again after their `duration_s` of wall time (a paused
    container lives in wall time, as a stopped process does); every action an event on the
    log in the one shape (`faults.detail`; a thaw or a return with `active` 0). The world
    takes a scheduled kill's or restart's robot out at its exact tick itself, so lockstep
    stays reproducible however late `docker kill` lands.
    """

    def __init__(self, rd: RunDir, plan: list[faults.Planned], endpoint: str,
                 act: Callable[[str, str, Iterable[int]], list[str]] | None = None):
        import queue
        import threading

        from swarmbed.core import bus, credentials, wire

        self.rd, self.plan, self.done = rd, list(plan), []
        # what a fault does to a robot: compose's containers (docker_fault) or a stack's tasks (stack.swarm_fault)
        self.act = act or docker_fault
        self.keys = wire.Keys(rd.run)
        self.tick = 0
        self.frozen: set[int] = set()
        # (monotonic due, action, robots, the event's kind, its detail): thaws and returns
        self.later: list[Later] = []
        self.session = bus.open_session([endpoint], credentials.load_secret(rd.secret("control")))
        self.events = bus.publisher(self.session, self.keys.events)
        self.todo: queue.Queue = queue.Queue()
        self.lock = threading.Lock()
        # docker calls take ~100 ms: never on Zenoh's callback thread
        self.worker = threading.Thread(target=self._work, name="container-faults", daemon=True)
        self.worker.start()
        self.subs = [bus.subscribe(self.session, self.keys.clock, self._on_clock),
                     bus.subscribe(self.session, self.keys.control, self._on_control)]
        self.closed = False

    def _on_clock(self, _key: str, payload: bytes) -> None:
        from swarmbed.core import wire

        tick = wire.decode(payload, wire.Clock).tick
        with self.lock:
            self.tick = max(self.tick, tick)
            while self.plan and self.plan[0].tick <= tick:
                self.todo.put(self.plan.pop(0))

    def _on_control(self, _key: str, payload: bytes) -> None:
        from swarmbed.core import wire

        try:
            c = wire.decode(payload, wire.Control)
        except wire.WireError:
            return
        if c.kind in faults.PROCESS_KINDS:  # the world and the radio act on the others
            self.todo.put(LiveProcessFault.of(c))

    def _work(self) -> None:
        import queue

        while True:
            due = min((e.due for e in self.later), default=None)
            try:
                item = self.todo.get(timeout=None if due is None else max(0.0, due - time.monotonic()))
            except queue.Empty:
                item = "due"
            if item is None:
                return
            if item == "due":
                self._due()
            elif isinstance(item, LiveProcessFault):
                self._live(item)
            else:
                self._start(item)

    def _docker(self, action: str, robots) -> dict[int, str]:
        """{robot: container} of the robots `action` was done to; one already dead or gone is
        said and skipped, and so is freezing a paused robot or thawing one that is not."""
        if action == "freeze":
            robots = [k for k in robots if k not in self.frozen]
        elif action == "thaw":
            robots = [k for k in robots if k in self.frozen]
        done = {}
        for k in robots:
            try:
                done[k] = self.act(self.rd.run, action, [k])[0]
            except DeployError as exc:
                _say(f"fault {action} robot {k}: {exc}")
        if action == "freeze":
            self.frozen.update(done)
        else:  # thawed, or killed: paused no more
            self.frozen.difference_update(done)
        return done

    def _now(self) -> int:
        with self.lock:
            return self.tick

    def _start(self, p: faults.Planned) -> None:
        if p.kind == "freeze":
            self._docker("freeze", p.robots)
            if p.freeze_s is not None:
                self.later.append(Later(time.monotonic() + p.freeze_s, "thaw", list(p.robots), "freeze",
                                               {"active": False, "index": p.index}))
            self._log("freeze", p.robots, p.tick, index=p.index, frozen_s=p.freeze_s)
        elif p.kind == "kill":
            killed = self._docker("kill", p.robots)
            # the container's own word that it died of SIGKILL (137), for the run's account
            codes = {str(k): _exit_code(cid) for k, cid in killed.items()}
            self._log("kill", p.robots, p.tick, index=p.index, end_tick=p.end_tick, account={"exit_codes": codes})
        else:  # restart: killed and started again at once; the world keeps it out until end_tick
            self._docker("restart", p.robots)
            self._log("restart", p.robots, p.tick, index=p.index, end_tick=p.end_tick)

    def _live(self, f: LiveProcessFault) -> None:
        for action in f.now:
            self._docker(action, f.robots)
        self._log(f.kind, f.robots, self._now(), **f.start_detail())
        step = f.later_step(f.robots, time.monotonic())
        if step is not None:
            self.later.append(step)

    def _due(self) -> None:
        for step in pop_due(self.later, time.monotonic()):
            self._docker(step.action, step.robots)
            self._log(step.kind, step.robots, self._now(), **step.detail)

    def _log(self, kind: str, robots, tick: int, account: dict | None = None, **detail) -> None:
        """The fault as an event on the log, and in `done` (plus `account`: what docker said)."""
        from swarmbed.core import wire
        from swarmbed.core.scenario import TICK_HZ

        robots = [int(k) for k in robots]
        self.done.append({"tick": tick, "action": kind, "robots": robots, "live": False, **detail, **(account or {})})
        ev = wire.Event(tick, tick / TICK_HZ, "launcher", "fault", robots, faults.detail(kind, **detail))
        self.events.put(wire.encode(ev))

    def close(self) -> list[dict]:
        """Stop acting: the run is over (`run_compose` thaws whatever is still paused)."""
        if self.closed:
            return self.done
        self.closed = True
        self.todo.put(None)
        self.worker.join(30)
        for sub in self.subs:
            sub.undeclare()
        self.session.close()
        return self.done
