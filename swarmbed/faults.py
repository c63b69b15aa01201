"""Faults: the scenario's `[[faults]]` schedule, and `swarmbed fault KIND --run OUT` for a live run.

A fault is carried out by the one process that owns what it breaks, and that process
logs it as one `Event` of kind "fault" on `swarmbed/<run>/events` (time, targets, and
`detail`: `fault` the kind, `active` 1 when it starts and 0 when it ends, `live` 1 when
an operator sent it, `index` its place in `[[faults]]`, `control_id` the live order's id):

  kill, freeze, thaw, restart     the launcher: SIGKILL / SIGSTOP / SIGCONT / SIGKILL and a
                                  new process with the same id. A docker run's launcher is
                                  `swarmbed deploy up` (`deploy.ContainerFaults`), scheduled
                                  and live alike: `docker kill` / `pause` / `unpause` /
                                  `docker kill`, `wait` and `start` of the same container
                                  (not `docker restart`: its SIGTERM would let the robot
                                  leave cleanly, which is not dying)
  sensor_failure, battery_drain   the world server
  radio_blackout, area_blackout,  the radio emulator
  partition

The world server also acts on the scheduled kills and restarts, at their exact tick, so
that a lockstep run with scheduled faults stays bit-for-bit reproducible: at the kill's
tick it stops serving the robot (no more sense frames; `robot_lost`), whenever the
launcher's SIGKILL actually lands; at a restart's return tick it puts the robot back
(landed where it fell, `rejoined`), once the new process is up. The launcher starts
that process right after the kill, so the clock rarely waits for a Python start-up; the
world keeps it unserved until the return tick. A live fault lands at whatever tick it
reaches the servers, so a run with one is marked non-deterministic; so is a freeze
that outlasts the watchdog (the robot is hung).

Times: a scheduled fault starts at `time_s` of simulated time; `duration_s` is
simulated time too (radio windows, sensor failures, a restart's down time, default
`RESTART_AFTER_S`), except for a freeze: a stopped process lives in wall time (in
lockstep the world's clock itself stands still while it waits for the frozen robot), so
a freeze lasts `duration_s` seconds of wall time — shorter than `world.watchdog_s` and
nobody notices, longer and the robot is hung, longer than the router's lease
(`bus.LEASE_S`) and it is lost. `fraction` picks its share of the explorers and beacons
from the scenario's seed (`targets`): the same scenario loses the same robots in every
run.

`swarmbed fault` checks the order against the run before it sends anything (exit 2 and
one line if it cannot be carried out): the robots must be the run's (OUT/scenario.toml),
the run must not be over (OUT/summary.json) and its router must answer. A live fault is
logged at the tick its owner saw when it acted. Its `--duration` is
simulated time for the servers' kinds; for freeze and restart it is wall time, the
frozen or the down time (`LiveProcessFault`, the same steps for processes and
containers): a freeze thawed after it, a restart's robot killed at once and started
again after it (without it, at once). The world puts a restarted robot back, landed
where it fell, once its new process is up.

This module's schedule is plain code (no zenoh: `run` imports the bus when it needs it).
"""

from __future__ import annotations

import json
import secrets
import threading
from dataclasses import dataclass
from typing import NamedTuple

import numpy as np

from . import cli_types, rundir, wire
from .errors import UserError
from .scenario import TICK_HZ, Fault, Scenario
from .schema import ConfigError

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

KINDS = (
    "kill", "freeze", "thaw", "restart", "sensor_failure", "battery_drain",
    "radio_blackout", "area_blackout", "partition",
)
PROCESS_KINDS = ("kill", "freeze", "thaw", "restart")
WORLD_KINDS = ("sensor_failure", "battery_drain")
RADIO_KINDS = ("radio_blackout", "area_blackout", "partition")
OWNER = {**{k: "launcher" for k in PROCESS_KINDS}, **{k: "world" for k in WORLD_KINDS},
         **{k: "radio" for k in RADIO_KINDS}}

RESTART_AFTER_S = 1.0  # a scheduled restart without duration_s is down this long
ACK_TIMEOUT_S = 15.0  # `swarmbed fault` waits this long for the owner's event (a lockstep
# world stands still up to world.watchdog_s while it waits for a frozen robot)


# -- the schedule (pure) -----------------------------------------------------------------


@dataclass(frozen=True)
class Planned:
    """One `[[faults]]` entry, resolved: its targets and its ticks."""

    index: int  # its place in the scenario's [[faults]]
    kind: str
    tick: int  # the simulated tick it starts at
    robots: tuple[int, ...]  # targets (area_blackout: none; partition: every robot of its groups)
    end_tick: int | None  # when it ends (restart: when the robot comes back); None: never, or a freeze
    fault: Fault

    @property
    def freeze_s(self) -> float | None:
        """A freeze's wall-clock length (None: frozen to the end of the run)."""
        return self.fault.duration_s if self.kind == "freeze" else None


def targets(scenario: Scenario, index: int) -> tuple[int, ...]:
    """The robots `[[faults]]` entry `index` hits: its `robots`, or its `fraction` of the
    explorers and beacons (never the base) drawn from the scenario's seed and the entry's
    index, so two fraction faults do not always pick the same robots."""
    f = scenario.faults[index]
    if f.robots:
        return tuple(sorted(set(f.robots)))
    if f.kind == "partition":
        return tuple(sorted({k for g in f.groups for k in g}))
    if not f.fraction:
        return ()
    pool = sorted(r.id for r in scenario.all_robots if r.role != "base")
    n = min(len(pool), max(1, round(f.fraction * len(pool))))
    rng = np.random.default_rng([scenario.seed, 0xFA17, index])
    return tuple(sorted(int(k) for k in rng.choice(pool, size=n, replace=False)))


def schedule(scenario: Scenario, kinds: tuple[str, ...] | None = None) -> list[Planned]:
    """The scenario's faults (of `kinds`, default all), checked, in the order they start."""
    out = []
    for i, f in enumerate(scenario.faults):
        where = f"[[faults]] #{i + 1} ({f.kind} at {f.time_s} s)"
        _check(scenario, f, where)
        if kinds is not None and f.kind not in kinds:
            continue
        tick = round(f.time_s * TICK_HZ)
        if f.kind == "restart":
            end = tick + max(1, round((RESTART_AFTER_S if f.duration_s is None else f.duration_s) * TICK_HZ))
        elif f.kind == "freeze" or f.duration_s is None:
            end = None
        else:
            end = tick + max(1, round(f.duration_s * TICK_HZ))
        out.append(Planned(i, f.kind, tick, targets(scenario, i), end, f))
    return sorted(out, key=lambda p: (p.tick, p.index))


def _check(scenario: Scenario, f: Fault, where: str) -> None:
    if f.time_s < 0:
        raise ConfigError(f"{where}: time_s = {f.time_s}: expected >= 0 (simulated seconds from the start)")
    if f.duration_s is not None and f.duration_s <= 0:
        raise ConfigError(f"{where}: duration_s = {f.duration_s}: expected > 0, or leave it out (for good)")
    if f.fraction is not None and not 0.0 < f.fraction <= 1.0:
        raise ConfigError(f"{where}: fraction = {f.fraction}: expected a share in (0, 1], e.g. 0.3")
    if f.kind == "area_blackout":
        if f.area_m is None:
            raise ConfigError(f"{where}: name the area: area_m = [x_min, y_min, x_max, y_max] (metres)")
        x0, y0, x1, y1 = f.area_m
        if x0 > x1 or y0 > y1:
            raise ConfigError(f"{where}: area_m = {list(f.area_m)}: expected [x_min, y_min, x_max, y_max], min <= max")
    elif f.kind == "partition":
        if not f.groups:
            raise ConfigError(f"{where}: name the groups: groups = [[0, 1, 2], [3, 4]] (robots in no group form one more)")
        members = [k for g in f.groups for k in g]
        if len(set(members)) != len(members):
            raise ConfigError(f"{where}: groups = {[list(g) for g in f.groups]}: a robot may be in one group only")
        unknown = sorted(set(members) - set(scenario.robot_ids))
        if unknown:
            raise ConfigError(f"{where}: groups name unknown robots {unknown} (ids: {list(scenario.robot_ids)})")
    elif not f.robots and not f.fraction:
        raise ConfigError(f"{where}: name the robots (robots = [3, 4]) or a share of them (fraction = 0.3)")
    if f.kind == "battery_drain" and not 0.0 <= f.battery_frac <= 1.0:
        raise ConfigError(f"{where}: battery_frac = {f.battery_frac}: expected 0..1 of the capacity")


def detail(kind: str, *, active: bool = True, live: bool = False, index: int = -1,
           end_tick: int | None = None, control_id: str = "", **extra) -> dict:
    """The `detail` of a "fault" event, the same shape from every process."""
    d: dict = {"fault": kind, "active": int(active), "live": int(live), "index": index,
               "end_tick": -1 if end_tick is None else int(end_tick)}
    if control_id:
        d["control_id"] = control_id
    d.update({k: v for k, v in extra.items() if v is not None})
    return d


# -- live faults: the Control message ------------------------------------------------------


def control_area(c: wire.Control) -> tuple[float, float, float, float]:
    return tuple(float(c.params[k]) for k in ("x_min", "y_min", "x_max", "y_max"))


def control_groups(c: wire.Control) -> list[list[int]]:
    return [[int(k) for k in g] for g in json.loads(str(c.params.get("groups", "[]")))]


def control_duration_ticks(c: wire.Control) -> int | None:
    dur = c.params.get("duration_s")
    return None if dur is None else max(1, round(float(dur) * TICK_HZ))


# -- live process faults: what either launcher does -------------------------------------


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
    """A live `swarmbed fault kill|freeze|thaw|restart`, as the launcher of local processes
    (`launcher.LocalRun`) and of containers (`deploy.ContainerFaults`) carry it out.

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
        return cls(c.kind, tuple(int(k) for k in c.robots), str(c.params.get("id", "")),
                   None if dur is None else float(dur))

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
        return {"live": True, "control_id": self.control_id, "active": self.kind != "thaw",
                "duration_s": self.duration_s}

    def end_detail(self) -> dict:
        """`detail(kind, **this)` of the event when `later` is done (a freeze's thaw, a restart's return)."""
        return {"live": True, "control_id": self.control_id, "active": False}

    def later_step(self, robots, now: float) -> Later | None:
        """The `later` step for `robots` (those `now` changed), due `duration_s` after `now`; None: nothing later."""
        if self.later is None:
            return None
        return Later(now + self.duration_s, self.later, list(robots), self.kind, self.end_detail())


def add_arguments(p):
    p.add_argument("kind", choices=KINDS)
    p.add_argument("--run", required=True, metavar="OUT", help="the run folder of the live run")
    p.add_argument("--robots", type=cli_types.robot_ids, default=(), metavar="IDS",
                   help="robot ids, comma-separated: 3,4 (checked against OUT/scenario.toml)")
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS",
                   help="how long (default: for good); radio and sensor faults: simulated seconds; "
                        "freeze, restart: wall-clock seconds frozen or down")
    p.add_argument("--area", type=cli_types.area, default=None, metavar="X0,Y0,X1,Y1",
                   help="x_min,y_min,x_max,y_max in metres (area_blackout)")
    p.add_argument("--groups", type=cli_types.groups, default=None, metavar="IDS/IDS",
                   help="partition groups: 0,1,2/3,4")
    p.add_argument("--sensor", choices=("ir", "proximity", "all"), default="all")
    p.add_argument("--corrupt", action="store_true", help="sensor_failure: corrupt instead of silence")
    p.add_argument("--battery-frac", type=float, default=0.0)
    p.add_argument("--end", action="store_true", help="sensor_failure: end the failure")
    p.add_argument("--wait", type=float, default=ACK_TIMEOUT_S, metavar="SECONDS",
                   help="how long to wait for the owner's fault event (0: do not wait)")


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
    from . import bus
    from .scenario import load

    scenario = load(rd.scenario)
    unknown = sorted(set(msg.robots) - set(scenario.robot_ids))
    if unknown:
        what = ", ".join(map(str, unknown))
        raise UserError(f"no robot {what} in the run in {rd.path} (its robots: {_id_ranges(scenario.robot_ids)}, "
                        f"from {rd.scenario})")
    if rd.finished:
        raise UserError(f"the run in {rd.path} is over ({rd.summary.name} is written): faults go to a live run")
    endpoint = rd.meta.get("endpoint")
    if not endpoint:
        raise UserError(f"the run in {rd.path} has no router yet ({rd.path / 'run.json'} names no endpoint): "
                        "is it starting?")
    if bus.reachable(endpoint) is False:
        raise UserError(f"the run in {rd.path} is not running (its router at {endpoint} does not answer)")
    return endpoint


def run(args) -> int:
    from . import bus, credentials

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
            print(f"swarmbed fault: {msg.kind} sent to run {rd.run}, but the {OWNER[msg.kind]} did not log it "
                  f"within {args.wait:g} s: has the run ended? (the last tick seen: {tick[0]})")
            return 1
        for s in subs:
            s.undeclare()
    finally:
        session.close()
    where = f" at tick {ack[0].tick} ({ack[0].sim_time_s:.2f} s)" if ack else ""
    print(f"{msg.kind} {list(msg.robots)} {dict(msg.params)} → run {rd.run}{where}")
    return 0
