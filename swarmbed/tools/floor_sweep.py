"""`swarmbed scenario sweep`: the swarm on many generated floors, in-process, with its defaults.

Each floor (`floorplan.generate(seed)`) runs as `swarmbed.tools.inprocess.Lockstep` steps it,
the same pure cores and data flow as a distributed lockstep run (the same digest), with no
per-floor tuning. What a sweep reports per floor, sampled every simulated second:

  coverage       the share of free floor seen so far (in line of sight within the
                 scenario's radius of the base or a perched beacon: the report's measure)
  t50_s, t90_s   when that share first reached 50 % and 90 %
  rooms visited  rooms whose rectangle a robot's body was inside at some second
  crashes        the world's crash events, by what was hit; each one in `crash_log`: when,
                 where, how fast, and the mode each robot's brain last reported
  landings       explorers that landed after taking off, by why: "idle" (its beacon had
                 no signal for idle_land_s), "failsafe" (no beacon heard), else the last
                 mode its brain reported before it started down

and over the sweep: median and worst coverage, and how often each room was visited. One
floor per process with `--jobs` (the cores are independent: nothing is shared).

A floor runs with its own seed as the scenario's (the robots' noise and the like), unless
`run_seeds` are given: then it runs once per run seed. One run per floor cannot tell a rule
from the swarm's chaos; several runs of one floor show how far apart its runs fall.
"""

from __future__ import annotations

import json
import math
import statistics
import time
from collections import Counter
from concurrent.futures import ProcessPoolExecutor, as_completed
from dataclasses import asdict, dataclass, field
from pathlib import Path

import numpy as np

from swarmbed.core import scenario, wire
from swarmbed.core.errors import UserError
from swarmbed.core.scenario import TICK_HZ
from swarmbed.tools import floorplan
from swarmbed.tools.coverage import CoverageMap
from swarmbed.tools.summary import LANDING_MODES, landing_reason

PERCHED = int(wire.RobotState.PERCHED)
BODY_RADIUS_M = 0.25


@dataclass
class FloorResult:
    seed: int  # the floor's
    name: str
    free_area_m2: float
    robots: int
    duration_s: float
    coverage: float
    t50_s: float | None
    t90_s: float | None
    rooms: int
    rooms_visited: int
    rooms_missed: list[str]
    narrowest_missed_door_m: float | None
    crashes: dict[str, int]
    landings: dict[str, int]
    perched: int
    wall_s: float
    curve: list[float] = field(repr=False)  # coverage seen at each second
    crash_log: list[dict] = field(default_factory=list, repr=False)  # one entry per crash event
    run_seed: int | None = None  # the scenario's seed, when not the floor's own
    digest: str = ""  # the world's truth digest: the same floor and seed give the same one

    @property
    def label(self) -> str:
        """'seed 4', or 'seed 4 run 101' for a run under another scenario seed."""
        return f"seed {self.seed}" + ("" if self.run_seed is None else f" run {self.run_seed}")

    @property
    def stem(self) -> str:
        return run_stem(self.seed, self.run_seed)


def run_stem(seed: int, run_seed: int | None) -> str:
    """floor-SEED, or floor-SEED-runR: the name of a run's files in a sweep's folder."""
    return f"floor-{seed}" + ("" if run_seed is None else f"-run{run_seed}")


def run_floor(
    seed: int,
    robots: int,
    duration_s: float,
    size_m=floorplan.DEFAULT_SIZE_M,
    plot_path: Path | None = None,
    run_seed: int | None = None,
) -> FloorResult:
    """One generated floor, stepped for `duration_s` simulated seconds; its end drawn to `plot_path` if given.

    The scenario's seed is the floor's, or `run_seed`: the same floor, the robots' noise drawn anew.
    """
    from swarmbed.tools.inprocess import Lockstep

    floor = floorplan.generate(seed, size_m)
    sc = scenario.loads(floor.to_toml(robots, duration_s), floor.name)
    if run_seed is not None:
        sc = sc.replace(seed=run_seed)
    sim = Lockstep(sc)
    world = sim.world
    base = sim.ids.index(sc.base.id)
    cover = CoverageMap(sc.room, sc.success.coverage_radius_m)
    rooms = floor.rooms
    inner = np.array(
        [
            (x0 + BODY_RADIUS_M, y0 + BODY_RADIUS_M, x1 - BODY_RADIUS_M, y1 - BODY_RADIUS_M)
            for x0, y0, x1, y1 in (r.rect for r in rooms)
        ]
    )
    visited = np.zeros(len(rooms), dtype=bool)
    landings: Counter[str] = Counter()
    landing_from: dict[int, str] = {}
    mode_now: dict[int, str] = {}
    crashes: Counter[str] = Counter()
    crash_log: list[dict] = []
    curve: list[float] = []
    t0 = time.perf_counter()
    for _second in range(math.ceil(duration_s)):
        for _ in range(TICK_HZ):
            done = sim.step()
            for k, d in done.decisions.items():
                if d.telemetry is not None:
                    mode = mode_now[k] = d.telemetry.mode
                    reason = landing_reason(landing_from.get(k), mode)
                    if reason is not None:
                        landing_from[k] = reason
            for ev in done.events:
                if ev.kind == "crash":
                    crashes[str(ev.detail.get("into", "?"))] += 1
                    crash_log.append(_crash_entry(ev, sim.ids, world, mode_now))
                elif ev.kind == "landed":
                    for k in ev.robots:
                        landings[landing_from.get(k, "unknown")] += 1
        on = world.state == PERCHED
        on[base] = True
        cover.update(world.s.xy_m[on])
        curve.append(cover.seen_fraction)
        xy = world.s.xy_m
        if len(rooms):
            inside = (
                (xy[:, None, 0] >= inner[None, :, 0])
                & (xy[:, None, 0] <= inner[None, :, 2])
                & (xy[:, None, 1] >= inner[None, :, 1])
                & (xy[:, None, 1] <= inner[None, :, 3])
            )
            visited |= inside.any(axis=0)
    missed = [r for r, v in zip(rooms, visited, strict=True) if not v]
    if plot_path is not None:
        modes = [
            landing_from.get(k, "?") if mode_now.get(k) in LANDING_MODES else mode_now.get(k, "?") for k in sim.ids
        ]
        plot_floor(floor, cover, world.s.xy_m.copy(), world.state.copy(), modes, base, plot_path)

    def first(frac: float) -> float | None:
        return next((float(i + 1) for i, c in enumerate(curve) if c >= frac), None)

    return FloorResult(
        seed=seed,
        name=floor.name,
        free_area_m2=round(floor.free_area_m2, 1),
        robots=robots,
        duration_s=duration_s,
        coverage=round(curve[-1], 4),
        t50_s=first(0.5),
        t90_s=first(0.9),
        rooms=len(rooms),
        rooms_visited=int(visited.sum()),
        rooms_missed=[r.name for r in missed],
        narrowest_missed_door_m=min((r.door_m for r in missed), default=None),
        crashes=dict(crashes),
        landings=dict(landings),
        perched=int((world.state == PERCHED).sum()),
        wall_s=round(time.perf_counter() - t0, 1),
        curve=[round(c, 4) for c in curve],
        crash_log=crash_log,
        run_seed=run_seed,
        digest=world.digest(),
    )


def _crash_entry(ev, ids: list[int], world, mode_now: dict[int, str]) -> dict:
    """A crash as a person looking for its cause wants it: when, what was hit, how fast, and
    for each robot in it where it was (x, y, z) and the mode its brain last reported."""
    s = world.s
    robots = []
    for k in ev.robots:
        i = ids.index(k)
        robots.append(
            {
                "id": k,
                "mode": mode_now.get(k, "?"),
                "xyz_m": [round(float(s.xy_m[i, 0]), 2), round(float(s.xy_m[i, 1]), 2), round(float(s.z_m[i]), 2)],
            }
        )
    return {
        "t_s": round(float(ev.sim_time_s), 2),
        "into": str(ev.detail.get("into", "?")),
        "speed_ms": round(float(ev.detail["speed_ms"]), 2) if "speed_ms" in ev.detail else None,
        "robots": robots,
    }


def plot_floor(floor, cover: CoverageMap, xy_m: np.ndarray, state: np.ndarray, modes, base: int, path: Path) -> None:
    """One floor at the end of its run: what was seen, the beacons, and where every other robot ended and why."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    w, h = floor.size_m
    fig, ax = plt.subplots(figsize=(w / 2.2, h / 2.2 + 0.8), dpi=100)
    floor.draw(ax)
    c = cover.cell_m
    for (x, y), seen in zip(cover.points, cover.seen, strict=True):
        ax.add_patch(
            plt.Rectangle((x - c / 2, y - c / 2), c, c, color="#9fd89f" if seen else "#f3b0b0", lw=0, zorder=1)
        )
    kinds = {
        "perched beacon": (state == PERCHED, "^", "navy"),
        "crashed": (state == int(wire.RobotState.CRASHED), "X", "red"),
        "on the floor": ((state == int(wire.RobotState.LANDED)), "s", "darkorange"),
        "flying": (state == int(wire.RobotState.FLYING), "o", "teal"),
    }
    for label, (mask, marker, colour) in kinds.items():
        mask = mask.copy()
        mask[base] = False
        if mask.any():
            ax.scatter(*xy_m[mask].T, marker=marker, s=28, color=colour, label=f"{label} ({int(mask.sum())})", zorder=7)
    landed = np.flatnonzero(state == int(wire.RobotState.LANDED))
    for i in landed:
        if i != base:
            ax.annotate(modes[i], xy_m[i], fontsize=5, xytext=(3, -6), textcoords="offset points", zorder=8)
    ax.set_title(f"{floor.describe()}\nseen {cover.seen_fraction:.2f} (green), unseen (red)", fontsize=8)
    ax.legend(loc="upper right", fontsize=6, framealpha=0.8)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def _run_one(job: tuple[int, int, float, tuple[float, float], Path | None, int | None]) -> FloorResult:
    return run_floor(*job)


def sweep(
    seeds,
    robots: int,
    duration_s: float,
    size_m=floorplan.DEFAULT_SIZE_M,
    jobs: int = 1,
    progress: bool = True,
    out: Path | None = None,
    run_seeds=None,
) -> list[FloorResult]:
    """`run_floor` on each seed (once per run seed, if given), `jobs` at once, in seed order.

    With `out`, each run is kept there the moment it ends (floor-SEED.json, or
    floor-SEED-runR.json, and its end drawn beside it as .png): a sweep stopped after hours
    keeps every run it finished.
    """
    order = [(int(s), None if r is None else int(r)) for s in seeds for r in (run_seeds or [None])]
    todo = [
        (s, robots, duration_s, size_m, None if out is None else out / f"{run_stem(s, r)}.png", r) for s, r in order
    ]
    bar = None
    if progress:
        from tqdm import tqdm

        what = f"{len(seeds)} floors" + (
            f" x {len(run_seeds)} run seed{'s' * (len(run_seeds) != 1)}" if run_seeds else ""
        )
        bar = tqdm(total=len(todo), unit="run", desc=f"{what}, {robots} robots, {duration_s:g} s")

    def done(res: FloorResult) -> FloorResult:
        if out is not None:
            (out / f"{res.stem}.json").write_text(json.dumps(asdict(res), indent=1))
        if bar:
            bar.update(1)
            bar.set_postfix_str(f"{res.label}: coverage {res.coverage:.2f}")
        return res

    if jobs <= 1:
        results = [done(_run_one(job)) for job in todo]
    else:
        with ProcessPoolExecutor(max_workers=jobs) as pool:
            futures = [pool.submit(_run_one, job) for job in todo]
            results = [done(f.result()) for f in as_completed(futures)]
    if bar:
        bar.close()
    return sorted(results, key=lambda r: order.index((r.seed, r.run_seed)))


def summarise(results: list[FloorResult]) -> dict:
    cov = [r.coverage for r in results]
    t90 = [r.t90_s for r in results if r.t90_s is not None]
    rooms = sum(r.rooms for r in results)
    return {
        "floors": len({r.seed for r in results}),
        "runs": len(results),  # the counts below are of runs: one per floor unless run seeds were given
        "coverage_median": round(statistics.median(cov), 4) if cov else None,
        "coverage_worst": min(cov, default=None),
        "t90_median_s": statistics.median(t90) if t90 else None,
        "reached_90pct": len(t90),
        "rooms": rooms,
        "rooms_visited": sum(r.rooms_visited for r in results),
        "runs_every_room_visited": sum(1 for r in results if r.rooms_visited == r.rooms),
        "crashes": sum(sum(r.crashes.values()) for r in results),
        "landings": dict(sum((Counter(r.landings) for r in results), Counter())),
    }


def table(results: list[FloorResult], total: dict) -> str:
    runs = any(r.run_seed is not None for r in results)  # a column for the run seed
    lines = [
        "| seed |"
        + (" run |" if runs else "")
        + " coverage | 50 % / 90 % at | rooms visited | missed (door) | crashes | landings by reason |",
        "|---|" + ("---|" if runs else "") + "---|---|---|---|---|---|",
    ]

    def t(v):
        return "—" if v is None else f"{v:.0f} s"

    for r in results:
        missed = ", ".join(r.rooms_missed) + (f" ({r.narrowest_missed_door_m:.2f} m)" if r.rooms_missed else "")
        lines.append(
            f"| {r.seed} |"
            + (f" {'—' if r.run_seed is None else r.run_seed} |" if runs else "")
            + f" {r.coverage:.2f} | {t(r.t50_s)} / {t(r.t90_s)} | {r.rooms_visited}/{r.rooms} | "
            f"{missed or '—'} | {sum(r.crashes.values())} | "
            f"{', '.join(f'{k} {v}' for k, v in sorted(r.landings.items())) or '—'} |"
        )
    lines.append("")
    floors = f"{total['floors']} floor" + ("s" if total["floors"] != 1 else "")
    of = floors if total["runs"] == total["floors"] else f"{total['runs']} runs"
    lines.append(
        (f"{total['runs']} runs of {floors}: " if total["runs"] != total["floors"] else "")
        + f"median coverage {total['coverage_median']}, worst {total['coverage_worst']}, "
        f"90 % reached on {total['reached_90pct']} of {of} "
        f"(median {t(total['t90_median_s'])}); rooms visited {total['rooms_visited']} of {total['rooms']}, "
        f"every room on {total['runs_every_room_visited']} of {of}; "
        f"{total['crashes']} crashes"
    )
    for r in results:
        for c in r.crash_log:
            who = "; ".join(
                f"robot {b['id']} {b['mode']} at ({', '.join(f'{v:.1f}' for v in b['xyz_m'])})" for b in c["robots"]
            )
            speed = "?" if c["speed_ms"] is None else f"{c['speed_ms']:.2f}"
            lines.append(f"- {r.label}, {c['t_s']:.1f} s: into {c['into']} at {speed} m/s; {who}")
    return "\n".join(lines)


def plot(results: list[FloorResult], path: Path) -> None:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    fig, ax = plt.subplots(figsize=(8, 4.5), dpi=100)
    for r in results:
        ax.plot(np.arange(1, len(r.curve) + 1), r.curve, lw=1, label=r.label)
    ax.axhline(0.9, color="grey", ls="--", lw=0.8)
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("free floor seen")
    ax.set_ylim(0, 1.02)
    floors = len({r.seed for r in results})
    runs = "" if floors == len(results) else f" ({len(results)} runs)"
    ax.set_title(f"coverage on {floors} generated floors{runs}")
    if len(results) <= 12:
        ax.legend(fontsize=7, ncol=2)
    fig.tight_layout()
    fig.savefig(path)
    plt.close(fig)


def add_arguments(sub) -> None:
    s = sub.add_parser(
        "sweep",
        help="run the swarm on generated floors in-process and report coverage",
        description="The swarm, with its defaults, on --floors generated floors (seeds "
        "1..N or --seeds), in-process lockstep: coverage, time to 90 %, rooms visited, "
        "crashes, landings by reason. Example: swarmbed scenario sweep office --floors 20 "
        "--robots 40 --duration 600 --out runs/floors",
    )
    s.add_argument("kind", choices=floorplan.KINDS)
    s.add_argument("--floors", type=int, default=20, help="how many floors: seeds 1..N (default 20)")
    s.add_argument("--seeds", default=None, help="these seeds instead, e.g. 3,7,11")
    s.add_argument(
        "--run-seeds",
        default=None,
        help="run each floor once per scenario seed given, e.g. 101,102 (the robots' noise drawn anew; "
        "default: one run, the floor's seed): how far apart runs of one floor fall",
    )
    s.add_argument("--size", default="24x16", help="WIDTHxHEIGHT in metres (default 24x16)")
    s.add_argument("--robots", type=int, default=40, help="robots in all (default 40)")
    s.add_argument("--duration", type=float, default=600.0, help="simulated seconds per floor (default 600)")
    s.add_argument("--jobs", type=int, default=2, help="floors run at once, one process each (default 2)")
    s.add_argument("--out", required=True, help="folder for sweep.json, sweep.md and coverage.png")


def run(args) -> int:
    run_seeds = None if args.run_seeds is None else _seed_list("--run-seeds", args.run_seeds)
    if args.seeds:
        seeds = _seed_list("--seeds", args.seeds)
    else:
        if args.floors < 1:
            raise UserError(f"--floors {args.floors}: expected at least 1")
        seeds = list(range(1, args.floors + 1))
    if not (math.isfinite(args.duration) and args.duration >= 1):
        raise UserError(f"--duration {args.duration}: expected at least 1 simulated second")
    if args.jobs < 1:
        raise UserError(f"--jobs {args.jobs}: expected at least 1")
    size = floorplan.parse_size(args.size)
    floorplan.generate(seeds[0], size).to_toml(args.robots, args.duration)  # bad --robots: said before any work
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    results = sweep(seeds, args.robots, args.duration, size, args.jobs, out=out, run_seeds=run_seeds)
    total = summarise(results)
    (out / "sweep.json").write_text(json.dumps({"summary": total, "floors": [asdict(r) for r in results]}, indent=1))
    md = table(results, total)
    (out / "sweep.md").write_text(md + "\n")
    plot(results, out / "coverage.png")
    print(md)
    print(f"→ {out}/sweep.json, sweep.md, coverage.png; floor-SEED[-runR].json and .png, each run at its end")
    return 0


def _seed_list(option: str, text: str) -> list[int]:
    try:
        seeds = [int(v) for v in text.split(",")]
    except ValueError:
        raise UserError(f"{option} {text!r}: expected integers separated by commas") from None
    if any(not 0 <= v < 2**63 for v in seeds) or len(set(seeds)) != len(seeds):
        raise UserError(f"{option} {text!r}: expected distinct seeds from 0 to 2**63 - 1")
    return seeds
