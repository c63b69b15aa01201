"""Faults: the scenario's `[[faults]]` schedule and the shape of a fault's event (pure).

A fault is carried out by the one process that owns what it breaks, and that process
logs it as one `Event` of kind "fault" on `swarmbed/<run>/events` (time, targets, and
`detail`: `fault` the kind, `active` 1 when it starts and 0 when it ends, `live` 1 when
an operator sent it, `index` its place in `[[faults]]`, `control_id` the live order's id):

  kill, freeze, thaw, restart     the launcher of the robots' processes or containers
                                  (`swarmbed.tools.faults.FaultRunner`)
  sensor_failure, battery_drain   the world server
  radio_blackout, area_blackout,  the radio emulator
  partition

The world server also acts on the scheduled kills and restarts, at their exact tick, so
that a lockstep run with scheduled faults stays bit-for-bit reproducible: at the kill's
tick it stops serving the robot (no more sense frames; `robot_lost`), whenever the
launcher's SIGKILL actually lands; at a restart's return tick it puts the robot back
(landed where it fell, `rejoined`), once the new process is up. A live fault lands at
whatever tick it reaches the servers, so a run with one is marked non-deterministic; so
is a freeze that outlasts the watchdog (the robot is hung).

Times: a scheduled fault starts at `time_s` of simulated time; `duration_s` is
simulated time too (radio windows, sensor failures, a restart's down time, default
`RESTART_AFTER_S`), except for a freeze: a stopped process lives in wall time (in
lockstep the world's clock itself stands still while it waits for the frozen robot), so
a freeze lasts `duration_s` seconds of wall time — shorter than `world.watchdog_s` and
nobody notices, longer and the robot is hung, longer than the router's lease
(`bus.LEASE_S`) and it is lost. `fraction` picks its share of the explorers and beacons
from the scenario's seed (`targets`): the same scenario loses the same robots in every
run.

Live orders (`swarmbed fault`, `swarmbed.tools.faults`) travel as `wire.Control` on
`swarmbed/<run>/control`; `control_*` read their fields.
"""

from __future__ import annotations

import json
from dataclasses import dataclass
from typing import Any

import numpy as np

from swarmbed.core import wire
from swarmbed.core.scenario import TICK_HZ, Fault, Scenario
from swarmbed.core.schema import ConfigError

KINDS = (
    "kill",
    "freeze",
    "thaw",
    "restart",
    "sensor_failure",
    "battery_drain",
    "radio_blackout",
    "area_blackout",
    "partition",
)
PROCESS_KINDS = ("kill", "freeze", "thaw", "restart")
WORLD_KINDS = ("sensor_failure", "battery_drain")
RADIO_KINDS = ("radio_blackout", "area_blackout", "partition")
OWNER = {
    **{k: "launcher" for k in PROCESS_KINDS},
    **{k: "world" for k in WORLD_KINDS},
    **{k: "radio" for k in RADIO_KINDS},
}

RESTART_AFTER_S = 1.0  # a scheduled restart without duration_s is down this long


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
            raise ConfigError(
                f"{where}: name the groups: groups = [[0, 1, 2], [3, 4]] (robots in no group form one more)"
            )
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


def detail(
    kind: str,
    *,
    active: bool = True,
    live: bool = False,
    index: int = -1,
    end_tick: int | None = None,
    control_id: str = "",
    **extra: Any,
) -> dict[str, Any]:
    """The `detail` of a "fault" event, the same shape from every process."""
    d: dict[str, Any] = {
        "fault": kind,
        "active": int(active),
        "live": int(live),
        "index": index,
        "end_tick": -1 if end_tick is None else int(end_tick),
    }
    if control_id:
        d["control_id"] = control_id
    d.update({k: v for k, v in extra.items() if v is not None})
    return d


# -- live faults: the Control message ------------------------------------------------------


def control_area(c: wire.Control) -> tuple[float, float, float, float]:
    p = c.params
    return float(p["x_min"]), float(p["y_min"]), float(p["x_max"]), float(p["y_max"])


def control_groups(c: wire.Control) -> list[list[int]]:
    return [[int(k) for k in g] for g in json.loads(str(c.params.get("groups", "[]")))]


def control_duration_ticks(c: wire.Control) -> int | None:
    dur = c.params.get("duration_s")
    return None if dur is None else max(1, round(float(dur) * TICK_HZ))
