"""`swarmbed replay RUN.mcap [-o RUN.rrd]`: a run's log as a Rerun recording.

What the recording holds (entity paths), on two timelines, `tick` and `sim_time`:

    world/room/{walls,floor,perch_areas,targets}   static: the room in 3-D
    world/robots/K                  the true pose of robot K (one Transform3D a truth frame)
    world/robots/K/body             a cylinder coloured by role (telemetry; else the scenario),
                                    labelled "K role F<hops_fwd> R<hops_rev>"
    world/robots/K/heading          an arrow along the robot's nose
    world/robots/K/proximity        the 8 proximity rays (eq. 12), in the robot's frame
    world/trails/K                  the last few seconds of its path
    world/ir_links                  robots that see each other over IR (from the sensor frames)
    world/beacon_net                each beacon to its reference beacon (telemetry)
    world/radio/delivered           packets as they are delivered (sender → receiver)
    world/radio/dropped             senders whose packets were dropped, labelled with the reason
    plots/altitude/K, plots/battery/K, plots/terms/<term>/K      per-robot time series
    events                          the event log (TextLog)

The per-robot series go in with `send_columns`, a handful of calls per robot, so a
200-robot minute replays in seconds rather than minutes. The default blueprint shows a
3-D view, a top view, the plots and the event log.

With a display (DISPLAY or WAYLAND_DISPLAY) and no `-o`, it opens the viewer;
otherwise it writes RUN.rrd next to the log. With `--web` it writes the .rrd and serves
it in Rerun's web viewer (`webview`) until Ctrl-C. `stream_live()` is the launcher's
`--view`: the live run, streamed to a viewer when one is reachable, nothing otherwise.
"""

from __future__ import annotations

import contextlib
import logging
import math
import os
import queue
import socket
import threading
import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarmbed.core import mcap_schemas as ms
from swarmbed.core import wire
from swarmbed.core.errors import UserError
from swarmbed.core.scenario import TICK_S, Scenario
from swarmbed.tools.mcap_read import RunLog, read_run

log = logging.getLogger("swarmbed.tools.replay")

EPILOG = """examples:
  swarmbed replay runs/corridor/run.mcap                 # the viewer, or runs/corridor/run.rrd
  swarmbed replay runs/corridor/run.mcap -o corridor.rrd
  rerun corridor.rrd
  swarmbed replay runs/corridor --web                    # a browser's viewer: prints the URL (127.0.0.1)
  swarmbed replay runs/corridor --web --port 8080 --bind 0.0.0.0   # on the network: anyone can watch
"""

APP_ID = "swarmbed"
TRAIL_S = 3.0  # how much of its path a robot drags behind it
TRAIL_EVERY = 5  # ticks between trail updates (10 Hz)
NET_EVERY = 10  # ticks between beacon-network updates
MAX_LINES_PER_TICK = 1000  # radio packets drawn per tick; a dense swarm hears ~N² a tick
DEFAULT_URL = "rerun+http://127.0.0.1:9876/proxy"

_RGBA8 = {role: tuple(round(255 * c) for c in rgba) for role, rgba in ms.ROLE_RGBA.items()}
_UNKNOWN_RGBA8 = (128, 128, 128, 255)
_MEDIUM_RGBA8 = {int(wire.Medium.RADIO): (90, 140, 255, 140), int(wire.Medium.IR): (255, 150, 40, 200)}
_LEVEL = {"crash": "ERROR", "robot_lost": "WARN", "hung": "WARN", "fault": "WARN", "dropped": "DEBUG"}


@dataclass
class ReplayStats:
    robots: int
    ticks: int
    pose_frames: int  # Transform3D rows: one a robot a truth frame
    ir_links: int
    packets_drawn: int
    events: int
    read_s: float
    build_s: float


# -- the recording -------------------------------------------------------------------------


def build(run: RunLog, rec, *, every: int = 1) -> ReplayStats:
    """Log the whole run into the recording stream `rec` (sensor-derived layers every `every` ticks)."""
    import rerun as rr

    t0 = time.perf_counter()
    scenario = run.scenario()
    ids = run.robot_ids
    last = max(run.last_tick, 0)
    index = {k: i for i, k in enumerate(ids)}
    pos = np.full((last + 1, len(ids), 3), np.nan)  # true position by tick and robot
    for k, tr in run.truth.items():
        pos[tr.tick, index[k]] = np.column_stack((tr.x_m, tr.y_m, tr.z_m))

    rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
    _room(rec, scenario)
    _info(rec, run)
    air = scenario.world.airframe
    frames = 0
    for k in ids:
        frames += _robot(rec, run, scenario, k, air.radius_m, air.height_m, every)
    links = _ir_links(rec, run, pos, index, every)
    packets = _radio(rec, run, pos, index, every)
    _beacon_net(rec, run, pos, index, last)
    _events(rec, run)
    return ReplayStats(len(ids), last + 1, frames, links, packets, len(run.events), 0.0, time.perf_counter() - t0)


def _times(ticks: np.ndarray):
    import rerun as rr

    ticks = np.asarray(ticks, np.int64)
    return [rr.TimeColumn("tick", sequence=ticks), rr.TimeColumn("sim_time", duration=ticks * TICK_S)]


def _room(rec, scenario: Scenario) -> None:
    import rerun as rr

    room = scenario.room
    h = room.ceiling_z_m - room.floor_z_m
    segs = np.array(room.segments, np.float64).reshape(-1, 4)
    if len(segs):
        mid = np.column_stack(
            ((segs[:, 0] + segs[:, 2]) / 2, (segs[:, 1] + segs[:, 3]) / 2, np.full(len(segs), room.floor_z_m + h / 2))
        )
        length = np.hypot(segs[:, 2] - segs[:, 0], segs[:, 3] - segs[:, 1])
        yaw = np.arctan2(segs[:, 3] - segs[:, 1], segs[:, 2] - segs[:, 0])
        q = np.column_stack(ms.quaternions_xyzw(np.zeros(len(segs)), np.zeros(len(segs)), yaw))
        rec.log(
            "world/room/walls",
            rr.Boxes3D(
                centers=mid,
                half_sizes=np.column_stack(
                    (length / 2, np.full(len(segs), ms.WALL_THICKNESS_M / 2), np.full(len(segs), h / 2))
                ),
                quaternions=q,
                colors=[(150, 150, 165, 90)],
                fill_mode="solid",
            ),
            static=True,
        )
    x0, y0, x1, y1 = room.bounds
    rec.log(
        "world/room/floor",
        rr.Boxes3D(
            centers=[((x0 + x1) / 2, (y0 + y1) / 2, room.floor_z_m - ms.SLAB_M / 2)],
            half_sizes=[((x1 - x0) / 2, (y1 - y0) / 2, ms.SLAB_M / 2)],
            colors=[(210, 210, 210, 60)],
            fill_mode="solid",
        ),
        static=True,
    )
    rects = np.array(ms.perch_rects(room), np.float64).reshape(-1, 4)
    rec.log(
        "world/room/perch_areas",
        rr.Boxes3D(
            centers=np.column_stack(
                (
                    (rects[:, 0] + rects[:, 2]) / 2,
                    (rects[:, 1] + rects[:, 3]) / 2,
                    np.full(len(rects), room.ceiling_z_m - ms.SLAB_M / 2),
                )
            ),
            half_sizes=np.column_stack(
                ((rects[:, 2] - rects[:, 0]) / 2, (rects[:, 3] - rects[:, 1]) / 2, np.full(len(rects), ms.SLAB_M / 2))
            ),
            colors=[(50, 200, 80, 60)],
            fill_mode="solid",
            labels=["perch"] * len(rects),
            show_labels=False,
        ),
        static=True,
    )
    if scenario.targets:
        rec.log(
            "world/room/targets",
            rr.Points3D(
                [(t.x_m, t.y_m, t.z_m) for t in scenario.targets],
                radii=0.1,
                colors=[(230, 30, 230)],
                labels=[t.name or f"target {i}" for i, t in enumerate(scenario.targets)],
            ),
            static=True,
        )


def _info(rec, run: RunLog) -> None:
    import rerun as rr

    info = run.info
    lines = [
        f"# run {run.run}",
        "",
        f"scenario **{info.get('scenario_name', '?')}**, seed {run.seed}, clock {info.get('clock', '?')}",
        "",
    ]
    lines += [f"- {k.removeprefix('version_')} {v}" for k, v in sorted(info.items()) if k.startswith("version_")]
    if run.truncated:
        lines += ["", "**The log was cut short** (the recorder was killed): " + "; ".join(run.warnings)]
    rec.log("run", rr.TextDocument("\n".join(lines), media_type="text/markdown"), static=True)


def _robot(rec, run: RunLog, scenario: Scenario, k: int, radius_m: float, height_m: float, every: int) -> int:
    """Pose, body, heading, trail, proximity rays and plots of robot `k`; the number of pose frames."""
    import rerun as rr

    tr = run.truth[k]
    base = f"world/robots/{k}"
    quat = np.column_stack(ms.quaternions_xyzw(tr.roll_rad, tr.pitch_rad, tr.yaw_rad))
    xyz = np.column_stack((tr.x_m, tr.y_m, tr.z_m))
    rr.send_columns(base, _times(tr.tick), rr.Transform3D.columns(translation=xyz, quaternion=quat), recording=rec)

    rec.log(f"{base}/heading", rr.Arrows3D(vectors=[(radius_m + 0.15, 0, 0)], colors=[(255, 255, 255)]), static=True)
    rec.log(f"{base}/body", rr.Cylinders3D(lengths=[height_m], radii=[radius_m], fill_mode="solid"), static=True)
    # colour and label: at every change of role or hop counts (telemetry), else the scenario's role
    tel = run.telemetry.get(k)
    if tel is not None and len(tel):
        key = np.column_stack((tel.role, tel.hops_fwd, tel.hops_rev))
        change = np.flatnonzero(np.r_[True, np.any(key[1:] != key[:-1], axis=1)])
        roles = [ms.ROLE_NAMES[r] if 0 <= r < len(ms.ROLE_NAMES) else "unknown" for r in tel.role[change]]
        labels = [
            f"{k} {role} F{f} R{r}"
            for role, f, r in zip(roles, tel.hops_fwd[change], tel.hops_rev[change], strict=True)
        ]
        colors = np.array([_RGBA8.get(role, _UNKNOWN_RGBA8) for role in roles], np.uint8)
        ticks = tel.tick[change]
    else:
        role = next((r.role for r in scenario.all_robots if r.id == k), "unknown")
        ticks, labels = np.array([int(tr.tick[0])]), [f"{k} {role}"]
        colors = np.array([_RGBA8.get(role, _UNKNOWN_RGBA8)], np.uint8)
    rr.send_columns(f"{base}/body", _times(ticks), rr.Cylinders3D.columns(colors=colors, labels=labels), recording=rec)

    # trail: the last TRAIL_S seconds, sampled every TRAIL_EVERY ticks
    step = max(TRAIL_EVERY, every)
    sample = np.arange(0, len(tr), step)
    window = max(2, round(TRAIL_S / (step * TICK_S)))
    padded = np.concatenate((np.repeat(xyz[:1], window - 1, axis=0), xyz[sample]))
    strips = np.lib.stride_tricks.sliding_window_view(padded, (window, 3))[:, 0]
    color = _RGBA8.get(next((r.role for r in scenario.all_robots if r.id == k), ""), _UNKNOWN_RGBA8)
    rec.log(f"world/trails/{k}", rr.LineStrips3D.from_fields(colors=[color[:3] + (120,)], radii=[0.015]), static=True)
    rr.send_columns(
        f"world/trails/{k}",
        _times(tr.tick[sample]),
        rr.LineStrips3D.columns(strips=strips).partition(np.ones(len(sample), np.int64)),
        recording=rec,
    )

    s = run.sense.get(k)
    if s is not None and len(s.tick) and s.proximity_m.shape[1]:
        rows = np.arange(0, len(s.tick), every)
        r = s.proximity_m[rows]
        n = r.shape[1]
        ang = -2 * math.pi * np.arange(n) / n  # i·2π/N clockwise from the nose (eq. 12)
        vec = np.stack((r * np.cos(ang), r * np.sin(ang), np.zeros_like(r)), axis=-1).reshape(-1, 3)
        near = np.clip(1 - r.reshape(-1) / max(float(np.nanmax(r)), 1e-6), 0, 1)
        cols = np.column_stack((80 + 175 * near, 200 * (1 - near), 80 * (1 - near), np.full(len(near), 160)))
        rr.send_columns(
            f"{base}/proximity",
            _times(s.tick[rows]),
            rr.Arrows3D.columns(vectors=np.nan_to_num(vec), colors=cols.astype(np.uint8)).partition(
                np.full(len(rows), n)
            ),
            recording=rec,
        )

    rec.log(f"plots/altitude/{k}", rr.SeriesLines(names=f"robot {k}"), static=True)
    rr.send_columns(f"plots/altitude/{k}", _times(tr.tick), rr.Scalars.columns(scalars=tr.z_m), recording=rec)
    rec.log(f"plots/battery/{k}", rr.SeriesLines(names=f"robot {k}"), static=True)
    rr.send_columns(f"plots/battery/{k}", _times(tr.tick), rr.Scalars.columns(scalars=tr.battery_frac), recording=rec)
    if tel is not None:
        for name, values in tel.terms.items():
            ok = ~np.isnan(values)
            path = f"plots/terms/{rr.escape_entity_path_part(name)}/{k}"
            rec.log(path, rr.SeriesLines(names=f"{name} {k}"), static=True)
            rr.send_columns(path, _times(tel.tick[ok]), rr.Scalars.columns(scalars=values[ok]), recording=rec)
    return len(tr)


def _lookup(index: dict[int, int], ids: np.ndarray) -> np.ndarray:
    """The row of each robot id in `index`; -1 for ids it does not know."""
    ids = np.asarray(ids, np.int64)
    lut = np.full(max(max(index, default=0), int(ids.max(initial=0))) + 1, -1, np.int64)
    lut[list(index)] = list(index.values())
    return np.where(ids >= 0, lut[np.clip(ids, 0, None)], -1)


def _segments_by_tick(
    rec,
    path: str,
    ticks: np.ndarray,
    a: np.ndarray,
    b: np.ndarray,
    all_ticks: np.ndarray,
    colors: np.ndarray | None = None,
) -> None:
    """One LineStrips3D row per tick of `all_ticks` (empty rows clear the previous tick's lines)."""
    import rerun as rr

    order = np.argsort(ticks, kind="stable")
    ticks, a, b = ticks[order], a[order], b[order]
    counts = np.searchsorted(ticks, all_ticks, side="right") - np.searchsorted(ticks, all_ticks, side="left")
    kw = {"strips": np.stack((a, b), axis=1)}  # (segments, 2 points, xyz)
    if colors is not None:
        kw["colors"] = colors[order]
    rr.send_columns(path, _times(all_ticks), rr.LineStrips3D.columns(**kw).partition(counts), recording=rec)


def _ir_links(rec, run: RunLog, pos: np.ndarray, index: dict[int, int], every: int) -> int:
    """Unordered pairs of robots, one of which detects the other over IR, at each tick."""
    import rerun as rr

    t, obs, emi = [], [], []
    for k, s in run.sense.items():
        t.append(s.det_tick)
        obs.append(np.full(len(s.det_tick), index.get(k, -1)))
        emi.append(_lookup(index, s.det_emitter))
    if not t:
        return 0
    t, obs, emi = np.concatenate(t), np.concatenate(obs), np.concatenate(emi)
    keep = (obs >= 0) & (emi >= 0) & (t % every == 0) & (t < len(pos))
    t, lo, hi = t[keep], np.minimum(obs[keep], emi[keep]), np.maximum(obs[keep], emi[keep])
    n = len(index)
    pair = np.unique((t * n + lo) * n + hi)
    t, lo, hi = pair // (n * n), (pair // n) % n, pair % n
    all_ticks = np.arange(0, len(pos), every)
    rec.log("world/ir_links", rr.LineStrips3D.from_fields(colors=[(255, 80, 80, 150)], radii=[0.01]), static=True)
    _segments_by_tick(rec, "world/ir_links", t, pos[t, lo], pos[t, hi], all_ticks)
    return len(t)


def _radio(rec, run: RunLog, pos: np.ndarray, index: dict[int, int], every: int) -> int:
    """Delivered packets as lines from sender to receiver; dropped ones as marks on the sender."""
    import rerun as rr

    drawn = 0
    p = run.packets
    if p is not None and len(p.tick):
        snd, rcv = _lookup(index, p.sender), _lookup(index, p.receiver)
        keep = (snd >= 0) & (rcv >= 0) & (p.tick % every == 0) & (p.tick < len(pos))
        t, snd, rcv, med = p.tick[keep], snd[keep], rcv[keep], p.medium[keep]
        # at most MAX_LINES_PER_TICK a tick: the first ones, in the radio's deterministic order
        order = np.argsort(t, kind="stable")
        t, snd, rcv, med = t[order], snd[order], rcv[order], med[order]
        first = np.searchsorted(t, t, side="left")
        keep = np.arange(len(t)) - first < MAX_LINES_PER_TICK
        t, snd, rcv, med = t[keep], snd[keep], rcv[keep], med[keep]
        palette = np.array([_MEDIUM_RGBA8.get(m, _UNKNOWN_RGBA8) for m in range(max(_MEDIUM_RGBA8) + 2)], np.uint8)
        colors = palette[np.clip(med, 0, len(palette) - 1)]
        rec.log("world/radio/delivered", rr.LineStrips3D.from_fields(radii=[0.006]), static=True)
        _segments_by_tick(
            rec, "world/radio/delivered", t, pos[t, snd], pos[t, rcv], np.arange(0, len(pos), every), colors
        )
        drawn = len(t)
    drops = [
        (e.tick, k, str(e.detail.get("reason", "?")))
        for e in run.events
        if e.kind == "dropped"
        for k in e.robots
        if k in index and 0 <= e.tick < len(pos)
    ]
    if drops:
        drops.sort()
        ticks = np.array([d[0] for d in drops], np.int64)
        uniq, counts = np.unique(ticks, return_counts=True)
        xyz = np.array([pos[d[0], index[d[1]]] for d in drops])
        # each drop mark lasts one tick: a clearing row follows every tick with drops
        clear = np.setdiff1d(uniq + 1, uniq)
        all_t = np.concatenate((uniq, clear))
        n = np.concatenate((counts, np.zeros(len(clear), np.int64)))
        order = np.argsort(all_t)  # the marks are in tick order already; the clearing rows hold none
        rr.send_columns(
            "world/radio/dropped",
            _times(all_t[order]),
            rr.Points3D.columns(positions=xyz, labels=[d[2] for d in drops]).partition(n[order]),
            recording=rec,
        )
        rec.log("world/radio/dropped", rr.Points3D.from_fields(colors=[(255, 0, 0)], radii=[0.08]), static=True)
    return drawn


def _beacon_net(rec, run: RunLog, pos: np.ndarray, index: dict[int, int], last: int) -> None:
    """Each beacon (or base) to the beacon it references, every NET_EVERY ticks."""
    sample = np.arange(0, last + 1, NET_EVERY)
    t, a, b = [], [], []
    for k, tel in run.telemetry.items():
        if not len(tel) or k not in index:
            continue
        i = np.searchsorted(tel.tick, sample, side="right") - 1
        ok = i >= 0
        i = np.where(ok, i, 0)
        role, ref = tel.role[i], tel.ref_beacon[i]
        mask = ok & ((role == wire.Role.BEACON) | (role == wire.Role.BASE)) & (ref >= 0)
        for st, r in zip(sample[mask], ref[mask], strict=True):
            if int(r) in index:
                t.append(st)
                a.append(index[k])
                b.append(index[int(r)])
    import rerun as rr

    rec.log("world/beacon_net", rr.LineStrips3D.from_fields(colors=[(255, 200, 40, 230)], radii=[0.03]), static=True)
    if not t:
        return
    t, a, b = np.array(t), np.array(a), np.array(b)
    _segments_by_tick(rec, "world/beacon_net", t, pos[t, a], pos[t, b], sample)


def _events(rec, run: RunLog) -> None:
    import rerun as rr

    if not run.events:
        return
    ticks = np.array([max(e.tick, 0) for e in run.events], np.int64)
    text = [
        f"[{e.source}] {e.kind} robots={list(e.robots)} " + " ".join(f"{k}={v}" for k, v in sorted(e.detail.items()))
        for e in run.events
    ]
    level = [_LEVEL.get(e.kind, "INFO") for e in run.events]
    rr.send_columns("events", _times(ticks), rr.TextLog.columns(text=text, level=level), recording=rec)


def blueprint(scenario: Scenario):
    """3-D view and top view side by side, the plots and the event log beneath."""
    import rerun.blueprint as rrb

    x0, y0, x1, y1 = scenario.room.bounds
    cx, cy = (x0 + x1) / 2, (y0 + y1) / 2
    top_z = scenario.room.ceiling_z_m + 1.2 * max(x1 - x0, y1 - y0)
    return rrb.Blueprint(
        rrb.Vertical(
            rrb.Horizontal(
                rrb.Spatial3DView(name="3-D", origin="world"),
                rrb.Spatial3DView(
                    name="top view",
                    origin="world",
                    contents=["+ world/**", "- world/room/perch_areas", "- world/robots/*/proximity"],
                    eye_controls=rrb.EyeControls3D(
                        position=(cx, cy, top_z), look_target=(cx, cy, 0.0), eye_up=(0, 1, 0)
                    ),
                ),
                column_shares=[3, 2],
            ),
            rrb.Horizontal(
                rrb.TimeSeriesView(name="altitude (m)", origin="plots/altitude"),
                rrb.TimeSeriesView(name="battery", origin="plots/battery"),
                rrb.TimeSeriesView(name="controller terms", origin="plots/terms"),
                rrb.Tabs(
                    rrb.TextLogView(name="events", origin="events"), rrb.TextDocumentView(name="run", origin="run")
                ),
            ),
            row_shares=[3, 2],
        ),
        rrb.TimePanel(timeline="sim_time"),
        collapse_panels=False,
    )


def replay(
    mcap_path: str | Path, rrd_path: str | Path | None = None, *, spawn: bool = False, every: int = 1
) -> ReplayStats:
    """Read `mcap_path` and write `rrd_path` (or stream to a spawned viewer)."""
    import rerun as rr

    t0 = time.perf_counter()
    run = read_run(mcap_path, frames=True)
    read_s = time.perf_counter() - t0
    for w in run.warnings:
        log.warning("%s", w)
    scenario = run.scenario()
    rec = rr.RecordingStream(APP_ID, recording_id=run.run or None)
    bp = blueprint(scenario)
    if spawn:
        rec.spawn(default_blueprint=bp)
    else:
        rec.save(str(rrd_path), default_blueprint=bp)
    rec.send_recording_name(f"{scenario.name} {run.run}")
    stats = build(run, rec, every=every)
    rec.flush()
    rec.disconnect()
    stats.read_s = read_s
    return stats


def has_display() -> bool:
    return bool(os.environ.get("DISPLAY") or os.environ.get("WAYLAND_DISPLAY"))


def add_arguments(p) -> None:
    p.add_argument("mcap", help="a run's run.mcap (or the run folder)")
    p.add_argument("-o", "--output", default=None, help="write this .rrd instead of opening the viewer")
    p.add_argument(
        "--every",
        type=int,
        default=1,
        help="draw the sensor layers (IR links, rays, packets) every N ticks: smaller .rrd for big swarms",
    )
    p.add_argument(
        "--web",
        action="store_true",
        help="serve the recording in Rerun's web viewer and print the URL to open (until Ctrl-C)",
    )
    from swarmbed.tools import webview

    webview.add_arguments(p)


def run(args) -> int:
    logging.basicConfig(level=logging.INFO, format="%(levelname)s %(message)s")
    path = Path(args.mcap)
    if path.is_dir():
        path = path / "run.mcap"
    if not path.exists():
        raise FileNotFoundError(f"{path}: no such log (expected a run folder or its run.mcap)")
    if not args.web and (args.port is not None or args.grpc_port is not None or args.bind != "127.0.0.1"):
        raise UserError("--port, --grpc-port and --bind are the web viewer's: add --web")
    spawn = args.output is None and has_display() and not args.web
    out = None if spawn else Path(args.output or path.with_suffix(".rrd"))
    stats = replay(path, out, spawn=spawn, every=max(1, args.every))
    where = "the viewer" if spawn else str(out)
    print(
        f"{path} → {where}: {stats.robots} robots, {stats.ticks} ticks, {stats.pose_frames} poses, "
        f"{stats.ir_links} IR links, {stats.packets_drawn} packets, {stats.events} events "
        f"(read {stats.read_s:.1f} s, built {stats.build_s:.1f} s)",
        flush=True,
    )
    if args.web:
        from swarmbed.tools import webview

        with webview.start(out, bind=args.bind, web_port=args.port, grpc_port=args.grpc_port) as web:
            print(web.instructions(), flush=True)
            code = web.serve_until_interrupted()
            if code is not None:  # the server ended by itself: say so, with what it said
                raise UserError(f"the web viewer exited {code}:\n{web.log_tail()}")
    return 0


# -- live view (swarmbed run --view) --------------------------------------------------------


def viewer_url() -> str:
    return os.environ.get("SWARMBED_RERUN_URL", DEFAULT_URL)


def viewer_reachable(url: str, timeout_s: float = 0.3) -> bool:
    """Whether something listens on the viewer's gRPC port (connect_grpc would buffer forever otherwise)."""
    from urllib.parse import urlparse

    u = urlparse(url.replace("rerun+", "", 1))
    try:
        with socket.create_connection((u.hostname or "127.0.0.1", u.port or 9876), timeout=timeout_s):
            return True
    except OSError:
        return False


class LiveView:
    """Truth, telemetry and events of a live run, forwarded to a Rerun viewer.

    The Zenoh callbacks only decode and hand each message to one worker thread through a
    bounded queue (`offer`), dropping it when the queue is full: a callback that blocks
    stops the session's reading, and the router, whose puts are congestion control BLOCK,
    stalls the world behind it. A Rerun call may block (its gRPC sink is bounded), and three
    of six docker runs with the view on, at load 15-30, lost the world's link to the router
    ("Unable to push non droppable network message"); that a blocked Rerun call did it is
    not proven, but the view must not be able to.
    The worker logs at most `max_hz` truth frames a second: the viewer must never slow the run.
    """

    QUEUE = 512  # messages waiting for the worker; beyond, dropped (counted in `dropped`)

    def __init__(self, rec, scenario: Scenario, keys: wire.Keys, max_hz: float = 10.0):
        self.rec, self.scenario, self.keys = rec, scenario, keys
        self._min_dt_ns = int(1e9 / max_hz)
        self._last_ns = 0
        self._lock = threading.Lock()
        self._roles: dict[int, str] = ms.scenario_roles(scenario)
        self._subs: list = []
        self._session = None
        self.frames = 0
        self.dropped = 0
        self.url = ""
        self._queue: queue.Queue = queue.Queue(self.QUEUE)
        self._worker = threading.Thread(target=self._work, name="live-view", daemon=True)
        self._worker.start()

    def offer(self, fn, msg) -> None:
        """From a Zenoh callback: `fn(msg)` later, on the worker; never waits."""
        try:
            self._queue.put_nowait((fn, msg))
        except queue.Full:
            self.dropped += 1

    def _work(self) -> None:
        while (item := self._queue.get()) is not None:
            fn, msg = item
            try:
                fn(msg)
            except Exception as exc:  # a frame the viewer could not take costs that frame
                log.debug("live view: %s", exc)

    def on_truth(self, msg) -> None:
        import rerun as rr

        now = time.monotonic_ns()
        with self._lock:
            if now - self._last_ns < self._min_dt_ns:
                return
            self._last_ns = now
        self.rec.set_time("tick", sequence=msg.tick)
        self.rec.set_time("sim_time", duration=msg.sim_time_s)
        for r in msg.robots:
            self.rec.log(
                f"world/robots/{r.robot_id}",
                rr.Transform3D(
                    translation=(r.x_m, r.y_m, r.z_m), quaternion=ms.quaternion_xyzw(r.roll_rad, r.pitch_rad, r.yaw_rad)
                ),
            )
        self.frames += 1

    def on_telemetry(self, msg) -> None:
        import rerun as rr

        role = ms.ROLE_NAMES[msg.role] if 0 <= msg.role < len(ms.ROLE_NAMES) else "unknown"
        if self._roles.get(msg.robot_id) != role:
            self._roles[msg.robot_id] = role
            self.rec.set_time("tick", sequence=msg.tick)
            self.rec.log(
                f"world/robots/{msg.robot_id}/body",
                rr.Cylinders3D.from_fields(
                    colors=[_RGBA8.get(role, _UNKNOWN_RGBA8)], labels=[f"{msg.robot_id} {role}"]
                ),
            )

    def on_event(self, msg) -> None:
        import rerun as rr

        self.rec.set_time("tick", sequence=msg.tick)
        self.rec.log("events", rr.TextLog(ms.event_text(msg), level=_LEVEL.get(msg.kind, "INFO")))

    def attach(self, rd, session=None, *, connect: list[str] | None = None) -> LiveView | None:
        """Open the read-only session on the run's router and subscribe (see `stream_live`); None on failure."""
        from swarmbed.core import bus, credentials

        view, keys = self, self.keys
        try:
            for user in ("viewer", "recorder"):
                secret = Path(rd.secret(user))
                if secret.exists():
                    view._session = session = bus.open_session(
                        connect or _endpoints(rd), credentials.load_secret(secret)
                    )
                    break
            if session is None:
                log.warning("--view: no session to read the run from")
                view.close()
                return None

            def handler(fn, expected):
                def cb(_key: str, payload: bytes) -> None:
                    try:
                        view.offer(fn, wire.decode(payload, expected))
                    except Exception as exc:  # a bad frame costs a frame, never the run
                        log.debug("live view: %s", exc)

                return cb

            view._subs = [
                bus.subscribe(session, keys.truth, handler(view.on_truth, wire.Truth)),
                bus.subscribe(session, keys.events, handler(view.on_event, wire.Event)),
                bus.subscribe(session, keys.telemetry("*"), handler(view.on_telemetry, wire.Telemetry)),
            ]
            log.info("--view: streaming the live run to %s", self.url)
            return view
        except Exception as exc:
            log.warning("--view: live view unavailable (%s); the run goes on without it", exc)
            self.close()
            return None

    def close(self) -> None:
        for s in self._subs:
            try:
                s.undeclare()
            except Exception:  # the session may be gone already
                pass
        self._subs = []
        with contextlib.suppress(queue.Full):
            self._queue.put(None, timeout=1.0)  # the worker ends after what it has
        self._worker.join(timeout=3.0)
        if self._session is not None:
            try:
                self._session.close()
            except Exception:
                pass
            self._session = None
        try:
            self.rec.flush(timeout_sec=2.0)
            self.rec.disconnect()
        except Exception:
            pass


def stream_live(
    rd, session=None, *, url: str | None = None, connect: list[str] | None = None, attach: bool = True
) -> LiveView | None:
    """Stream the live run in run folder `rd` to a Rerun viewer; None (and a warning) if none is reachable.

    With a display and no viewer listening, a viewer is spawned. It opens its own
    read-only session as the `viewer` user if the run has one, else as the `recorder`
    (the users that may read every robot's topics); `session` is used only when neither
    secret exists; `connect` is the router (default: the endpoint in run.json). Nothing
    here can stop or slow the run: every failure is logged and swallowed, and truth
    frames beyond 10 Hz are dropped. `close()` the view at the end of the run.
    With `attach=False` only the viewer's side is set up (rerun's work: seconds of GIL on a
    busy machine); `view.attach(rd, ...)` then reads the run, once its router is known.
    """
    try:
        import rerun as rr

        from swarmbed.core.scenario import load

        url = url or viewer_url()
        scenario = load(rd.scenario)
        rec = rr.RecordingStream(APP_ID, recording_id=rd.run)
        bp = blueprint(scenario)
        if viewer_reachable(url):
            rec.connect_grpc(url, default_blueprint=bp)
        elif has_display():
            rec.spawn(default_blueprint=bp)
        else:
            # a warning: the user asked for a view and gets none, so say it where it is seen
            log.warning(
                "--view: no Rerun viewer at %s and no display: not streaming (start `rerun` first, "
                "or `swarmbed replay %s` afterwards)",
                url,
                Path(rd.path) / "run.mcap",
            )
            return None
        keys = wire.Keys(rd.run)
        view = LiveView(rec, scenario, keys)
        rec.log("world", rr.ViewCoordinates.RIGHT_HAND_Z_UP, static=True)
        _room(rec, scenario)
        air = scenario.world.airframe
        for r in scenario.all_robots:
            rec.log(
                f"world/robots/{r.id}/body",
                rr.Cylinders3D(
                    lengths=[air.height_m],
                    radii=[air.radius_m],
                    colors=[_RGBA8.get(r.role, _UNKNOWN_RGBA8)],
                    labels=[f"{r.id} {r.role}"],
                    fill_mode="solid",
                ),
            )
        view.url = url
        return view.attach(rd, session, connect=connect) if attach else view
    except Exception as exc:
        log.warning("--view: live view unavailable (%s); the run goes on without it", exc)
        return None


def _endpoints(rd) -> list[str]:
    import json

    meta = json.loads((Path(rd.path) / "run.json").read_text())
    ep = meta.get("endpoint") or meta.get("connect")
    return [ep] if isinstance(ep, str) else list(ep or [])
