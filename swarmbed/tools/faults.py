"""`swarmbed fault KIND --run OUT`: a live fault order; and the one runner of process faults.

What each kind does, who carries it out and how it is logged: `swarmbed.core.faults`.
`swarmbed fault` checks the order against the run before it sends anything (exit 2 and
one line if it cannot be carried out): the robots must be the run's (OUT/scenario.toml),
the run must not be over (OUT/summary.json) and its router must answer. A live fault is
logged at the tick its owner saw when it acted. Its `--duration` is simulated time for
the servers' kinds; for freeze and restart it is wall time, the frozen or the down time
(`LiveProcessFault`): a freeze thawed after it, a restart's robot killed at once and
started again after it (without it, at once).

The process faults (kill, freeze, thaw, restart), scheduled and live, are carried out by
one `FaultRunner` whatever the robots run in: it schedules them, keeps each robot's state
(alive, frozen, dead), undoes them after their wall-clock duration and logs every step;
what a step does to a robot is its `RobotBackend`'s — local processes
(`launcher.ProcessRobots`) or containers (`deploy.faults.ContainerRobots`, and a stack's tasks
through it).
"""

from __future__ import annotations

import json
import logging
import queue
import secrets
import threading
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import NamedTuple, Protocol

from swarmbed.core import faults, wire
from swarmbed.core.errors import UserError
from swarmbed.core.faults import KINDS, OWNER, PROCESS_KINDS, WORLD_KINDS
from swarmbed.core.scenario import TICK_HZ
from swarmbed.tools import cli_types, rundir

EPILOG = """examples:
  swarmbed fault kill --robots 3,4 --run runs/office
  swarmbed fault freeze --robots 5 --run runs/office        (and later: thaw)
  swarmbed fault freeze --robots 5 --duration 3 --run runs/office   (thawed after 3 s)
  swarmbed fault restart --robots 3 --run runs/office
  swarmbed fault radio_blackout --robots 2 --duration 5 --run runs/office
  swarmbed fault area_blackout --area 0,0,4,4 --duration 10 --run runs/office
  swarmbed fault partition --groups 0,1,2/3,4,5 --duration 10 --run runs/office
  swarmbed fault sensor_failure --robots 4 --sensor ir --run runs/office
  swarmbed fault sensor_failure --robots 4 --sensor ir --end --run runs/office
  swarmbed fault battery_drain --robots 6 --battery-frac 0.05 --run runs/office
"""

ACK_TIMEOUT_S = 15.0  # `swarmbed fault` waits this long for the owner's event (a lockstep
# world stands still up to world.watchdog_s while it waits for a frozen robot)


log = logging.getLogger("swarmbed.tools.faults")


# -- process faults: one runner, a backend per kind of robot process ---------------------


class Later(NamedTuple):
    """A fault's second step, done after its wall-clock duration: a freeze's thaw, a restart's return."""

    due: float  # time.monotonic()
    action: str  # "thaw" or "respawn"
    robots: list[int]
    kind: str  # the fault's kind, for its event
    detail: dict  # the event's detail when it is done


def pop_due(later: list[Later], now: float) -> list[Later]:
    """The steps of `later` due by `now`, taken out of it."""
    due = [e for e in later if e.due <= now]
    for e in due:
        later.remove(e)
    return due


@dataclass(frozen=True)
class LiveProcessFault:
    """A live `swarmbed fault kill|freeze|thaw|restart`, as `FaultRunner` carries it out.

    The actions are "kill", "freeze", "thaw" and "respawn" (a new process, or the killed
    container started again): `now` at once, then `later` after `duration_s` of wall time.
    Each is one fault event: `start_detail` when it starts, `end_detail` when `later` is done.
    """

    kind: str  # one of PROCESS_KINDS
    robots: tuple[int, ...]
    control_id: str
    duration_s: float | None  # wall-clock seconds frozen or down; None: for good (restart: none down)

    @classmethod
    def of(cls, c: wire.Control) -> LiveProcessFault:
        if c.kind not in PROCESS_KINDS:
            raise ValueError(f"{c.kind!r} is not a process fault (choose from {', '.join(PROCESS_KINDS)})")
        dur = c.params.get("duration_s")
        return cls(
            c.kind, tuple(int(k) for k in c.robots), str(c.params.get("id", "")), None if dur is None else float(dur)
        )

    @property
    def now(self) -> tuple[str, ...]:
        if self.kind == "restart":
            return ("kill",) if self.duration_s is not None else ("kill", "respawn")
        return (self.kind,)

    @property
    def later(self) -> str | None:
        """What is done `duration_s` after `now` (None: nothing)."""
        return None if self.duration_s is None else {"freeze": "thaw", "restart": "respawn"}.get(self.kind)

    def start_detail(self) -> dict:
        """`detail(kind, **this)` of the event when it is done."""
        return {
            "live": True,
            "control_id": self.control_id,
            "active": self.kind != "thaw",
            "duration_s": self.duration_s,
        }

    def end_detail(self) -> dict:
        """`detail(kind, **this)` of the event when `later` is done (a freeze's thaw, a restart's return)."""
        return {"live": True, "control_id": self.control_id, "active": False}

    def later_step(self, robots, now: float) -> Later | None:
        """The `later` step for `robots` (those `now` changed), due `duration_s` after `now`; None: nothing later."""
        if self.later is None:
            return None
        return Later(now + self.duration_s, self.later, list(robots), self.kind, self.end_detail())


SCHEDULED_KINDS = ("kill", "freeze", "restart")  # what a scenario's [[faults]] asks of the runner

# the state a robot must be in for each step, and the state it leaves it in
_NEEDS = {"kill": ("alive", "frozen"), "freeze": ("alive",), "thaw": ("frozen",), "respawn": ("dead",)}
_BECOMES = {"kill": "dead", "freeze": "frozen", "thaw": "alive", "respawn": "alive"}


class RobotBackend(Protocol):
    """What a process fault does to the robots' processes, for `FaultRunner`.

    Each call gets only robots in the state its step needs (the runner keeps that: it kills
    an alive or frozen robot, freezes an alive one, thaws a frozen one, respawns a dead one)
    and returns those it changed; one it cannot act on (its process gone, no such robot) it
    says why and leaves out. Calls come one at a time, from the runner's worker thread.
    """

    def kill(self, robots: Sequence[int]) -> dict[int, int | None]:
        """SIGKILL, not a clean leave: {robot: its exit code once down (None: not known)}."""
        ...

    def freeze(self, robots: Sequence[int]) -> list[int]:
        """Stopped where it is (SIGSTOP, `docker pause`): it answers nothing until thawed."""
        ...

    def thaw(self, robots: Sequence[int]) -> list[int]:
        """A frozen robot goes on."""
        ...

    def respawn(self, robots: Sequence[int]) -> list[int]:
        """A killed robot back: a new process with its id, secret and scenario."""
        ...


_STOP = object()  # the worker's last item


class FaultRunner:
    """The launcher's part of the process faults, over one `RobotBackend`.

    Fed from the bus — `on_clock` with each tick, `on_control` with each live order: cheap,
    safe on Zenoh's callback threads — it acts on a worker thread of its own (a docker call
    takes ~100 ms, a respawn a fork and an exec):
      - a scheduled fault at its simulated tick: the world has applied tick n's faults
        before it publishes clock n, so acting on the clock never loses a tick (it stops
        serving a killed robot at its tick, and keeps a restarted one out until end_tick);
      - a live one when its order arrives, logged at the last tick seen then;
      - a freeze thawed, a live restart's robot respawned after `duration_s` of wall time
        (a stopped process lives in wall time).
    Every step is one "fault" event handed to `publish` (`faults.detail`; an undo with
    `active` 0) and one record in `done`, the summary's `fault_actions`.
    """

    def __init__(self, backend: RobotBackend, plan: Sequence[faults.Planned], publish: Callable[[wire.Event], None]):
        others = sorted({p.kind for p in plan} - set(SCHEDULED_KINDS))
        if others:
            raise ValueError(f"scheduled {', '.join(others)}: the fault runner does {', '.join(SCHEDULED_KINDS)}")
        self.backend, self.publish = backend, publish
        self.done: list[dict] = []
        self.restarts: dict[int, int] = {}  # new processes per robot
        self.state: dict[int, str] = {}  # robot -> "frozen" or "dead"; not in it: alive
        self._plan = sorted(plan, key=lambda p: (p.tick, p.index))
        self._later: list[Later] = []  # the worker's own: thaws and returns
        self._todo: queue.Queue = queue.Queue()
        self._lock = threading.Lock()
        self._tick = 0
        self._worker = threading.Thread(target=self._work, name="fault-runner", daemon=True)
        self._closed = False

    def start(self) -> FaultRunner:
        self._worker.start()
        return self

    def on_clock(self, tick: int) -> None:
        with self._lock:
            self._tick = max(self._tick, tick)
            while self._plan and self._plan[0].tick <= tick:
                self._todo.put(self._plan.pop(0))

    def on_control(self, c: wire.Control) -> None:
        if c.kind in PROCESS_KINDS:  # the world and the radio act on the others
            self._todo.put(LiveProcessFault.of(c))

    @property
    def tick(self) -> int:
        with self._lock:
            return self._tick

    def close(self, timeout_s: float = 30.0) -> list[dict]:
        """No fault after this (the run is over): what is queued is done, then the worker
        stops; what is still due later is not. Returns `done`."""
        if not self._closed:
            self._closed = True
            self._todo.put(_STOP)
            if self._worker.is_alive():
                self._worker.join(timeout_s)
        return self.done

    # -- the worker ----------------------------------------------------------------------

    def _work(self) -> None:
        while True:
            due = min((s.due for s in self._later), default=None)
            try:
                item = self._todo.get(timeout=None if due is None else max(0.0, due - time.monotonic()))
            except queue.Empty:
                item = None
            if item is _STOP:
                return
            try:
                if isinstance(item, LiveProcessFault):
                    self._live(item)
                elif item is not None:
                    self._scheduled(item)
                for step in pop_due(self._later, time.monotonic()):
                    tick = self.tick
                    self._act(step.action, step.robots)
                    self._record(step.kind, step.robots, tick, **step.detail)
            except Exception:  # one step that failed does not end the faults of the run
                log.exception("fault runner: %s failed", item or "a thaw or return")

    def _scheduled(self, p: faults.Planned) -> None:
        if p.kind == "freeze":
            frozen = self._act("freeze", p.robots)
            if p.freeze_s is not None and frozen:
                self._later.append(
                    Later(time.monotonic() + p.freeze_s, "thaw", frozen, "freeze", {"active": False, "index": p.index})
                )
            self._record("freeze", p.robots, p.tick, index=p.index, frozen_s=p.freeze_s)
            return
        codes = self._act("kill", p.robots)
        if p.kind == "restart":
            # the new process starts now; the world keeps the robot out until end_tick and
            # then puts it back, so the lockstep clock need not wait for a process to start
            self._act("respawn", p.robots)
        account = {"exit_codes": {str(k): c for k, c in codes.items()}} if p.kind == "kill" else None
        self._record(p.kind, p.robots, p.tick, account, index=p.index, end_tick=p.end_tick)

    def _live(self, f: LiveProcessFault) -> None:
        # logged at the tick seen when it is taken up: a kill answers once the process is
        # down (a container's `docker wait`), and the world may have seen it go before that
        tick = self.tick
        changed = {action: self._act(action, f.robots) for action in f.now}
        codes = changed.get("kill", {}) if f.kind == "kill" else None
        account = {"exit_codes": {str(k): c for k, c in codes.items()}} if codes is not None else None
        self._record(f.kind, f.robots, tick, account, **f.start_detail())
        # a freeze thaws what it froze; a restart brings back every robot it named
        step = f.later_step(changed.get("freeze", f.robots), time.monotonic())
        if step is not None and step.robots:
            self._later.append(step)

    def _act(self, action: str, robots: Sequence[int]):
        """`action` on those of `robots` in a state for it; the backend's answer (kill: their
        exit codes; else the robots changed)."""
        todo = [int(k) for k in robots if self.state.get(int(k), "alive") in _NEEDS[action]]
        out = getattr(self.backend, action)(todo) if todo else ({} if action == "kill" else [])
        # after a kill every robot it named is dead: killed now, or its process was gone already
        for k in todo if action == "kill" else out:
            if _BECOMES[action] == "alive":
                self.state.pop(k, None)
            else:
                self.state[k] = _BECOMES[action]
            if action == "respawn":
                self.restarts[k] = self.restarts.get(k, 0) + 1
        return out

    def _record(self, kind: str, robots, tick: int, account: dict | None = None, **detail) -> None:
        """The step as an event on the log, and in `done` (plus `account`: what the backend said)."""
        robots = [int(k) for k in robots]
        self.done.append({"tick": tick, "action": kind, "robots": robots, "live": False, **detail, **(account or {})})
        self.publish(wire.Event(tick, tick / TICK_HZ, "launcher", "fault", robots, faults.detail(kind, **detail)))


def add_arguments(p):
    p.add_argument("kind", choices=KINDS)
    p.add_argument("--run", required=True, metavar="OUT", help="the run folder of the live run")
    p.add_argument(
        "--robots",
        type=cli_types.robot_ids,
        default=(),
        metavar="IDS",
        help="robot ids, comma-separated: 3,4 (checked against OUT/scenario.toml)",
    )
    p.add_argument(
        "--duration",
        type=float,
        default=None,
        metavar="SECONDS",
        help="how long (default: for good); radio and sensor faults: simulated seconds; "
        "freeze, restart: wall-clock seconds frozen or down",
    )
    p.add_argument(
        "--area",
        type=cli_types.area,
        default=None,
        metavar="X0,Y0,X1,Y1",
        help="x_min,y_min,x_max,y_max in metres (area_blackout)",
    )
    p.add_argument(
        "--groups", type=cli_types.groups, default=None, metavar="IDS/IDS", help="partition groups: 0,1,2/3,4"
    )
    p.add_argument("--sensor", choices=("ir", "proximity", "all"), default="all")
    p.add_argument("--corrupt", action="store_true", help="sensor_failure: corrupt instead of silence")
    p.add_argument("--battery-frac", type=float, default=0.0)
    p.add_argument("--end", action="store_true", help="sensor_failure: end the failure")
    p.add_argument(
        "--wait",
        type=float,
        default=ACK_TIMEOUT_S,
        metavar="SECONDS",
        help="how long to wait for the owner's fault event (0: do not wait)",
    )


def control_message(args) -> wire.Control:
    """The live order of the parsed command line (`add_arguments`); UserError if it is incomplete."""
    robots = list(args.robots)
    params: dict[str, str | int | float] = {"id": secrets.token_hex(4)}
    if args.duration is not None:
        if args.duration <= 0:
            raise UserError(f"--duration {args.duration:g}: expected > 0 seconds")
        params["duration_s"] = args.duration
    if args.kind in PROCESS_KINDS + WORLD_KINDS + ("radio_blackout",) and not robots:
        raise UserError(f"{args.kind}: name the robots with --robots, e.g. --robots 3,4")
    if args.kind == "area_blackout":
        if args.area is None:
            raise UserError(f"area_blackout: name the area with --area {cli_types.AREA_FORM}")
        x0, y0, x1, y1 = args.area
        params.update(x_min=x0, y_min=y0, x_max=x1, y_max=y1)
    if args.kind == "partition":
        if not args.groups:
            raise UserError("partition: name the groups with --groups, e.g. --groups 0,1,2/3,4")
        params["groups"] = json.dumps(args.groups)
        robots = sorted({k for g in args.groups for k in g})
    if args.kind == "sensor_failure":
        params.update(sensor=args.sensor, corrupt=int(args.corrupt), active=int(not args.end))
    if args.kind == "battery_drain":
        if not 0.0 <= args.battery_frac <= 1.0:
            raise UserError(f"--battery-frac {args.battery_frac:g}: expected 0..1 of the capacity")
        params["battery_frac"] = args.battery_frac
    return wire.Control(args.kind, robots, params)


def _id_ranges(ids) -> str:
    """0,1,2,3,5 -> "0-3, 5"."""
    out: list[str] = []
    ids = sorted(ids)
    i = 0
    while i < len(ids):
        j = i
        while j + 1 < len(ids) and ids[j + 1] == ids[j] + 1:
            j += 1
        out.append(str(ids[i]) if i == j else f"{ids[i]}-{ids[j]}")
        i = j + 1
    return ", ".join(out)


def check_live_order(msg: wire.Control, rd: rundir.RunDir) -> str:
    """Refuse, before anything is sent, an order the run in `rd` cannot carry out: robots it
    does not have, a run that is over, a router that does not answer. Returns the endpoint."""
    from swarmbed.core import bus
    from swarmbed.core.scenario import load

    scenario = load(rd.scenario)
    unknown = sorted(set(msg.robots) - set(scenario.robot_ids))
    if unknown:
        what = ", ".join(map(str, unknown))
        raise UserError(
            f"no robot {what} in the run in {rd.path} (its robots: {_id_ranges(scenario.robot_ids)}, "
            f"from {rd.scenario})"
        )
    if rd.finished:
        raise UserError(f"the run in {rd.path} is over ({rd.summary.name} is written): faults go to a live run")
    endpoint = rd.meta.get("endpoint")
    if not endpoint:
        raise UserError(
            f"the run in {rd.path} has no router yet ({rd.path / 'run.json'} names no endpoint): is it starting?"
        )
    if bus.reachable(endpoint) is False:
        raise UserError(f"the run in {rd.path} is not running (its router at {endpoint} does not answer)")
    return endpoint


def run(args) -> int:
    from swarmbed.core import bus, credentials

    rd = rundir.open_run(args.run)
    msg = control_message(args)
    endpoint = check_live_order(msg, rd)
    keys = wire.Keys(rd.run)
    cid = str(msg.params["id"])
    acked = threading.Event()
    ack: list[wire.Event] = []
    tick = [-1]

    def on_event(_key: str, payload: bytes) -> None:
        ev = wire.decode(payload, wire.Event)
        if ev.kind == "fault" and ev.detail.get("control_id") == cid:
            ack.append(ev)
            acked.set()

    def on_clock(_key: str, payload: bytes) -> None:
        tick[0] = wire.decode(payload, wire.Clock).tick

    try:
        session = bus.open_session([endpoint], credentials.load_secret(rd.secret("control")), timeout_s=5.0)
    except bus.BusError as exc:
        raise UserError(f"cannot reach the run in {rd.path}: {exc.summary}") from None
    try:
        subs = [bus.subscribe(session, keys.events, on_event), bus.subscribe(session, keys.clock, on_clock)]
        # its owner does it and logs it at the tick it saw: the world, the radio, or the
        # launcher of the run's processes or containers (`swarmbed deploy up`)
        bus.publisher(session, keys.control).put(wire.encode(msg))
        if args.wait > 0 and not acked.wait(args.wait):
            print(
                f"swarmbed fault: {msg.kind} sent to run {rd.run}, but the {OWNER[msg.kind]} did not log it "
                f"within {args.wait:g} s: has the run ended? (the last tick seen: {tick[0]})"
            )
            return 1
        for s in subs:
            s.undeclare()
    finally:
        session.close()
    where = f" at tick {ack[0].tick} ({ack[0].sim_time_s:.2f} s)" if ack else ""
    print(f"{msg.kind} {list(msg.robots)} {dict(msg.params)} → run {rd.run}{where}")
    return 0
