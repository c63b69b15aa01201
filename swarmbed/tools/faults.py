"""`swarmbed fault KIND --run OUT`: a live fault order, and the launchers' process faults.

What each kind does, who carries it out and how it is logged: `swarmbed.core.faults`.
`swarmbed fault` checks the order against the run before it sends anything (exit 2 and
one line if it cannot be carried out): the robots must be the run's (OUT/scenario.toml),
the run must not be over (OUT/summary.json) and its router must answer. A live fault is
logged at the tick its owner saw when it acted. Its `--duration` is simulated time for
the servers' kinds; for freeze and restart it is wall time, the frozen or the down time
(`LiveProcessFault`): a freeze thawed after it, a restart's robot killed at once and
started again after it (without it, at once).
"""

from __future__ import annotations

import json
import secrets
import threading
from dataclasses import dataclass
from typing import NamedTuple

from swarmbed.core import wire
from swarmbed.core.errors import UserError
from swarmbed.core.faults import KINDS, OWNER, PROCESS_KINDS, WORLD_KINDS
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
    from swarmbed.core import bus
    from swarmbed.core.scenario import load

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
