"""`summary.json`: one run's verdict, metrics, counters and ground-truth digest.

Everything here is read back from the run's MCAP log (the record of what happened) and
the servers' `parts/*.json` counters (what each process counted); nothing is taken on
the word of the launcher. The same function judges a run however it was started
(local processes or containers). Faults come from the log's "fault" events, robots
lost and restarted from `robot_lost` and `rejoined`, holes refilled from `perched`,
robots whose controller failed from `controller_failed` (`fault_report`); the launcher's
own account of what it did is kept beside it, as `fault_actions`. Explorers that landed,
by why (`landings_by_reason`), from `landed` and the modes their brains reported.
"""

from __future__ import annotations

import json
import logging
import math
from collections import Counter
from collections.abc import Iterable
from pathlib import Path

import numpy as np

from swarmbed.core import wire
from swarmbed.core.scenario import Scenario
from swarmbed.tools.rundir import RunDir

log = logging.getLogger(__name__)

# The brain's modes on the way down and on the floor; of them, those that say why it went
# down (agent/swarm_explorer_role.py): no signal from its beacon for idle_land_s, nothing
# heard from any beacon. Any other landing is named by the mode it was in before.
LANDING_MODES = ("landing", "down", "landed", "idle", "failsafe")
REASON_MODES = {"idle": "idle (its beacon had no signal)", "failsafe": "failsafe (no beacon heard)"}


def landing_reason(reason: str | None, mode: str) -> str | None:
    """The reason a robot would land for, after one more telemetry `mode` (fold it over a robot's modes)."""
    if mode in REASON_MODES:
        return REASON_MODES[mode]
    return reason if mode in LANDING_MODES else mode


def landings_by_reason(events: Iterable, modes_of) -> dict[str, int]:
    """Every `landed` event's robots by why they landed; `modes_of(k, tick)`: robot k's modes up to tick."""
    out: Counter[str] = Counter()
    for e in events:
        if e.kind == "landed":
            for k in e.robots:
                reason = None
                for mode in modes_of(k, e.tick):
                    reason = landing_reason(reason, mode)
                out[reason or "unknown"] += 1
    return dict(sorted(out.items()))


def _robot_outcomes(run, scenario: Scenario) -> dict:
    """Final state, position and energy of every robot, from the last truth frame that has it."""
    out = {}
    for k, tr in run.truth.items():
        if not len(tr):
            continue
        out[str(k)] = {
            "role": scenario.robot(k).role if k in scenario.robot_ids else "unknown",
            "state": wire.RobotState(int(tr.state[-1])).name.lower(),
            "x_m": round(float(tr.x_m[-1]), 4),
            "y_m": round(float(tr.y_m[-1]), 4),
            "z_m": round(float(tr.z_m[-1]), 4),
            "energy_j": round(float(tr.energy_j[-1]), 3),
            "flight_time_s": round(float(np.sum(tr.state == wire.RobotState.FLYING)) / 50.0, 2),
        }
    return out


def judge(run, scenario: Scenario) -> tuple[bool, dict[str, bool], dict]:
    """(success, each criterion, metrics) of one run against `scenario.success`."""
    crit = scenario.success
    robots = _robot_outcomes(run, scenario)
    explorers = [k for k, r in robots.items() if r["role"] == "explorer"]
    checks: dict[str, bool] = {}
    metrics: dict = {}
    crashed = [k for k, r in robots.items() if r["state"] == "crashed"]
    metrics["crashed"] = len(crashed)
    if crit.no_crash:
        checks["no_crash"] = not crashed
    perched = [k for k in explorers if robots[k]["state"] == "perched"]
    metrics["explorers_perched"] = len(perched)
    if crit.all_explorers_perched:
        checks["all_explorers_perched"] = bool(explorers) and len(perched) == len(explorers)
    if crit.attach_point_m is not None:
        ax, ay = crit.attach_point_m
        errs = [math.hypot(robots[k]["x_m"] - ax, robots[k]["y_m"] - ay) for k in perched]
        metrics["attach_error_m"] = round(max(errs), 4) if errs else None
        checks["attach_within_tolerance"] = bool(errs) and max(errs) <= crit.attach_tolerance_m
    if crit.coverage_min_frac is not None or scenario.swarm.explorers > 0:
        from swarmbed.tools.coverage import CoverageMap

        cmap = CoverageMap(scenario.room, crit.coverage_radius_m)
        beacons = [(r["x_m"], r["y_m"]) for r in robots.values() if r["state"] == "perched" or r["role"] == "base"]
        frac = float(cmap.fraction(np.asarray(beacons).reshape(-1, 2))) if beacons else 0.0
        metrics["coverage_final_frac"] = round(frac, 4)
        if crit.coverage_min_frac is not None:
            checks["coverage"] = frac >= crit.coverage_min_frac
    metrics["energy_total_j"] = round(sum(r["energy_j"] for r in robots.values()), 2)
    metrics["flight_time_total_s"] = round(sum(r["flight_time_s"] for r in robots.values()), 2)
    metrics["robots"] = robots
    return (all(checks.values()) if checks else True), checks, metrics


def fault_report(run, scenario: Scenario) -> dict:
    """Faults injected, robots lost, hung and restarted, holes refilled, and controllers failed, from the log's events.

    A hole is a beacon lost while it was perched (or the base, wherever it stood); it is
    refilled by the first robot to perch within `refill_radius_m` of it after the loss,
    half the spacing the swarm deploys its beacons at (`[agent.swarm] beacon_spacing_m`):
    a beacon that near is closer to the lost one's place than to its neighbours'.
    """
    events = sorted(run.events, key=lambda e: (e.tick, e.log_ns))
    injected = [e for e in events if e.kind == "fault" and int(e.detail.get("active", 1))]
    by_kind: dict[str, int] = {}
    for e in injected:
        kind = str(e.detail.get("fault", "?"))
        by_kind[kind] = by_kind.get(kind, 0) + 1
    lost = [e for e in events if e.kind == "robot_lost"]
    restarted: dict[str, int] = {}
    for e in events:
        if e.kind == "rejoined" and e.detail.get("reason") == "restarted":
            for k in e.robots:
                restarted[str(k)] = restarted.get(str(k), 0) + 1
    radius_m = scenario.agent.swarm.beacon_spacing_m / 2
    holes = lost_beacons(run, scenario, lost)
    perches = [
        (e.sim_time_s, e.robots[0], float(e.detail["x_m"]), float(e.detail["y_m"]))
        for e in events
        if e.kind == "perched" and e.robots and "x_m" in e.detail
    ]
    refills = refilled(holes, perches, radius_m)
    times = [r["time_to_refill_s"] for r in refills if r["time_to_refill_s"] is not None]
    return {
        "faults": [
            {
                "tick": e.tick,
                "sim_time_s": round(e.sim_time_s, 3),
                "source": e.source,
                "robots": list(e.robots),
                **e.detail,
            }
            for e in events
            if e.kind == "fault"
        ],
        "faults_injected": {"total": len(injected), "by_kind": dict(sorted(by_kind.items()))},
        "robots_lost_events": [
            {
                "tick": e.tick,
                "sim_time_s": round(e.sim_time_s, 3),
                "robots": list(e.robots),
                "reason": e.detail.get("reason", ""),
            }
            for e in lost
        ],
        "robots_restarted": restarted,
        "holes": refills,
        "holes_refilled": sum(r["refilled_by"] is not None for r in refills),
        "time_to_refill_s": {"mean": round(float(np.mean(times)), 3), "max": round(float(np.max(times)), 3)}
        if times
        else None,
        "refill_radius_m": radius_m,
        "controller_failed": sorted({int(k) for e in events if e.kind == "controller_failed" for k in e.robots}),
    }


def lost_beacons(run, scenario: Scenario, lost_events) -> list[dict]:
    """(robot, loss time, place) of every robot lost while perched, or the base."""
    base = scenario.base.id if scenario.base is not None else None
    out = []
    for e in lost_events:
        for k in e.robots:
            tr = run.truth.get(k)
            if tr is None or not len(tr.tick):
                continue
            before = np.flatnonzero((tr.tick < e.tick) & (tr.state != wire.RobotState.DEAD))
            if not len(before):
                continue
            i = before[-1]
            if tr.state[i] == wire.RobotState.PERCHED or k == base:
                out.append(
                    {
                        "robot": int(k),
                        "lost_s": round(float(e.sim_time_s), 3),
                        "x_m": round(float(tr.x_m[i]), 3),
                        "y_m": round(float(tr.y_m[i]), 3),
                    }
                )
    return out


def refilled(holes: list[dict], perches: list[tuple[float, int, float, float]], radius_m: float) -> list[dict]:
    """Each hole with the first perch (time, robot, x, y) within `radius_m` after its loss;
    a perch fills one hole at most, the earliest lost first."""
    used: set[int] = set()
    out = []
    for h in sorted(holes, key=lambda h: h["lost_s"]):
        hit = None
        for j, (t_s, k, x, y) in enumerate(sorted(perches)):
            if j in used or t_s < h["lost_s"] or math.hypot(x - h["x_m"], y - h["y_m"]) > radius_m:
                continue
            hit = j
            used.add(j)
            out.append({**h, "refilled_by": int(k), "time_to_refill_s": round(t_s - h["lost_s"], 3)})
            break
        if hit is None:
            out.append({**h, "refilled_by": None, "time_to_refill_s": None})
    return out


def digest_from_log(path) -> tuple[str, int]:
    """(the world's digest, frames) recomputed from the truth frames in the log: the world hashes
    each tick's frame as msgpack (`World.digest`), and the log's JSON gives back the same
    numbers bit for bit. "" when a tick is missing between 0 and the last (the digest would be
    another run's)."""
    import hashlib

    import msgspec

    from swarmbed.tools.mcap_read import iter_messages

    frames = sorted((m for _t, _l, _p, m in iter_messages(path, lambda t: t == "truth")), key=lambda m: m.tick)
    if not frames or [m.tick for m in frames] != list(range(len(frames))):
        return "", len(frames)
    h = hashlib.sha256()
    enc = msgspec.msgpack.Encoder()
    astuple = msgspec.structs.astuple
    for m in frames:
        h.update(enc.encode(wire.Truth(m.tick, m.sim_time_s, [wire.RobotTruth(*astuple(r)) for r in m.robots])))
    return h.hexdigest(), len(frames)


def log_check(run, world: dict, recorder: dict) -> dict:
    """Whether the log holds the whole run, and what it lost, by reason: the servers' messages
    only (what the robots send is theirs: counted per robot in `robots`)."""
    lost: dict[str, int] = {}
    if run is None:
        lost["no_log"] = 1
    else:
        if run.truncated:
            lost["truncated"] = 1
        if world.get("ticks"):
            # the world publishes one clock per tick and the FINISHED one: each missing one is a tick lost
            missing = world["ticks"] + 1 - len(set(int(t) for t in run.clock_tick))
            if missing > 0:
                lost["clock_frames_missing"] = missing
    if not recorder:
        lost["recorder_counters_missing"] = 1  # it did not finalise: killed, or never started
    for reason, n in (recorder.get("server_losses") or {}).items():
        lost[reason] = lost.get(reason, 0) + n
    robots: dict[str, dict[str, int]] = {}
    for k, d in (recorder.get("dropped_by_robot") or {}).items():
        robots.setdefault(k, {}).update({f"not_logged_{r}": n for r, n in d.items()})
    for k, d in (recorder.get("robot_gaps") or {}).items():
        robots.setdefault(k, {}).update({f"log_{r}": n for r, n in d.items() if n})
    return {"complete": not lost, "lost": lost, "robots": robots}


def robot_limits(world: dict, radio: dict, log: dict) -> dict[str, dict[str, int]]:
    """Per robot, everything refused or limited of what it sent, by server and reason."""
    out: dict[str, dict[str, int]] = {}
    for part, src in ((world, "world"), (radio, "radio")):
        for k, d in (part.get("refused_by_robot") or {}).items():
            for reason, n in d.items():
                out.setdefault(str(k), {})[f"{src}_{reason}"] = n
    for k, d in log.get("robots", {}).items():
        for reason, n in d.items():
            out.setdefault(str(k), {})[f"recorder_{reason}"] = n
    return {k: dict(sorted(v.items())) for k, v in sorted(out.items(), key=lambda kv: int(kv[0]))}


def write_summary(
    rd: RunDir,
    scenario: Scenario,
    *,
    wall_time_s: float,
    failure: str | None = None,
    interrupted: bool = False,
    faults: list | None = None,
    exit_codes: dict | None = None,
    restarts: dict | None = None,
) -> dict:
    world = rd.part("world")
    radio = rd.part("radio")
    recorder = rd.part("recorder")
    summary: dict = {
        "scenario": scenario.name,
        "run": rd.run,
        "run_dir": str(rd.path),
        "seed": scenario.seed,
        "clock": scenario.clock,
        "robots": len(scenario.robot_ids),
        "duration_s": scenario.duration_s,
        "ticks": world.get("ticks", 0),
        "sim_time_s": world.get("sim_time_s", 0.0),
        "wall_time_s": round(wall_time_s, 3),
        "realtime_factor": world.get("realtime_factor"),
        "digest": world.get("digest", ""),
        "deterministic": world.get("deterministic", False),
        "failure": failure,
        "interrupted": interrupted,
    }
    success, checks, metrics = False, {}, {}
    run = None
    report: dict = {}
    if rd.mcap.exists():
        try:
            from swarmbed.tools.mcap_read import read_run

            run = read_run(rd.mcap)
            success, checks, metrics = judge(run, scenario)
            report = fault_report(run, scenario)

            def modes_of(k: int, tick: int) -> list[str]:
                t = run.telemetry.get(k)
                return [] if t is None else t.mode[: int(np.searchsorted(t.tick, tick, side="right"))]

            summary["landings_by_reason"] = landings_by_reason(run.events, modes_of)
            if run.truncated:
                summary["log_warnings"] = run.warnings
            if not world.get("ticks") and len(run.clock_tick):
                # the world died before writing its counters (SIGKILL): what the log says it did
                digest, frames = digest_from_log(rd.mcap)
                summary["ticks"] = int(max(run.clock_tick))
                summary["sim_time_s"] = round(summary["ticks"] / 50.0, 3)
                summary["digest"] = digest
                summary["from_log"] = {
                    "why": "the world wrote no counters (it died)",
                    "truth_frames": frames,
                    "digest": "from the log's truth frames" if digest else "none: the log misses truth frames",
                }
        except Exception as exc:  # a broken log is reported, not hidden
            log.exception("could not read %s", rd.mcap)
            summary["log_error"] = f"{type(exc).__name__}: {exc}"
    # scheduled faults land at their exact tick (swarmbed.core.faults); a live one lands where it may
    live = [f for f in report.get("faults", []) + list(faults or []) if f.get("live")]
    summary["deterministic"] = bool(summary["deterministic"] and not live)
    summary["log"] = log_check(run, world, recorder)
    summary["robots_limited"] = robot_limits(world, radio, summary["log"])
    if radio.get("robots_untrusted"):
        summary["deterministic"] = False  # the radio stopped waiting for a robot's claimed packets
    # a run whose log lost the servers' record is not a success: what happened is not all known
    summary["success"] = bool(
        success and not failure and not interrupted and world.get("ticks", 0) > 0 and summary["log"]["complete"]
    )
    summary["criteria"] = checks
    summary["metrics"] = metrics
    summary["timing"] = {
        "world_cpu_s": world.get("cpu_s"),
        "ticks_on_time_frac": world.get("ticks_on_time_frac"),
        "on_time_by_s": world.get("on_time_by_s", []),
        "lag_dropped_s": world.get("lag_dropped_s", 0.0),
        "latency_ms": world.get("latency_ms"),
        "radio_gate_cpu_s": radio.get("gate_cpu_s"),
    }
    summary["counters"] = {
        "world": world.get("counters", {}),
        "radio": radio.get("counters", {}),
        "recorder": {
            k: recorder.get(k)
            for k in (
                "messages_total",
                "gaps_total",
                "malformed",
                "dropped",
                "dropped_total",
                "chunks",
                "bytes_written",
            )
            if k in recorder
        },
    }
    summary["robots_lost"] = world.get("robots_lost", [])  # ever lost, restarted ones too
    summary["robots_out_at_end"] = world.get("robots_out_at_end", [])
    summary["robots_hung"] = world.get("robots_hung", [])
    summary["faults"] = report.get("faults", [])  # from the log: what each owner did and when
    summary["faults_injected"] = report.get("faults_injected", {"total": 0, "by_kind": {}})
    summary["robots_lost_events"] = report.get("robots_lost_events", [])
    summary["robots_restarted"] = report.get("robots_restarted", {})
    summary["holes"] = report.get("holes", [])
    summary["holes_refilled"] = report.get("holes_refilled", 0)
    summary["time_to_refill_s"] = report.get("time_to_refill_s")
    summary["controller_failed"] = report.get("controller_failed", [])  # robots whose own controller failed
    summary["fault_actions"] = faults or []  # what the launcher (or the container driver) says it did
    if restarts:
        summary["restarts"] = restarts  # new processes per robot, as the launcher counts them
    if exit_codes:
        summary["exit_codes"] = exit_codes
    Path(rd.summary).write_text(json.dumps(summary, indent=2, default=_plain) + "\n")
    return summary


def _plain(v):
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"{type(v).__name__} is not JSON serialisable")
