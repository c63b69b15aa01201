"""`swarmbed report DIR`: metrics and plots of a run, a set of trials, or a sweep.

DIR is a run folder (it holds `run.mcap`), a folder of trials (`trial-01/`, ...), or a
sweep of such folders (`robots-20_li-5/`, ...). Everything comes from the MCAP logs
(`mcap_read`), never from private side files. Written into DIR:

  metrics.json      every figure, per run and aggregated
  report.md         the figures in words and tables; for the paper's experiment, each
                    figure beside the paper's (Sect. V)
  *.png             the plots: the paper's Fig. 6 (top and side views of every
                    trajectory, beacons, switching line, attach points); coverage over
                    time; the beacon network over the floor plan with its hop counts;
                    energy against launch interval across a sweep
"""

from __future__ import annotations

import json
import logging
import math
import sys
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from swarmbed.core import wire
from swarmbed.core.scenario import TICK_HZ, Scenario
from swarmbed.tools import paper_metrics
from swarmbed.tools.coverage import CoverageMap, lattice_score
from swarmbed.tools.mcap_read import RunLog, read_run

log = logging.getLogger(__name__)

EPILOG = """examples:
  swarmbed report runs/paper          (a folder of --trials runs: the paper's table and Fig. 6)
  swarmbed report runs/office         (one exploration run: coverage, network, energy)
  swarmbed report runs/sweep          (a --robots/--launch-interval sweep: the curves side by side)
"""

COVERAGE_EVERY_S = 1.0


def add_arguments(p):
    p.add_argument("dir", help="a run folder, a folder of trials, or a sweep folder")
    p.add_argument("--no-plots", action="store_true", help="metrics and report.md only")


# -- finding runs ------------------------------------------------------------------------


def find_runs(root: Path) -> list[Path]:
    """Every run folder at or below `root` (a folder holding run.mcap), sorted."""
    if (root / "run.mcap").exists():
        return [root]
    return sorted(p.parent for p in root.rglob("run.mcap"))


def group_runs(root: Path) -> dict[str, list[Path]]:
    """Runs grouped by sweep point: the folder that holds a run's trial folders."""
    groups: dict[str, list[Path]] = {}
    for run in find_runs(root):
        parent = run.parent if run.name.startswith("trial-") else run
        key = "." if parent == root else str(parent.relative_to(root))
        groups.setdefault(key, []).append(run)
    return groups


# -- one run -----------------------------------------------------------------------------


@dataclass
class RunFacts:
    path: Path
    log: RunLog
    scenario: Scenario


def load_run(path: Path) -> RunFacts:
    run = read_run(path / "run.mcap")
    if run.truncated:
        print(
            f"warning: {path}/run.mcap is cut short ({'; '.join(run.warnings)}); reporting what it holds",
            file=sys.stderr,
        )
    return RunFacts(path, run, run.scenario())


def explorer_trial(f: RunFacts) -> paper_metrics.Trial | None:
    """The paper's measurement of one trial: the (first) explorer's trajectory."""
    explorers = [r.id for r in f.scenario.all_robots if r.role == "explorer"]
    if not explorers or explorers[0] not in f.log.truth:
        return None
    tr = f.log.truth[explorers[0]]
    target = f.scenario.success.attach_point_m
    return paper_metrics.Trial(tr.t_s, tr.x_m, tr.y_m, tr.z_m, tr.state, tuple(target) if target else None)


def is_paper_experiment(sc: Scenario) -> bool:
    return sc.success.attach_point_m is not None and sum(r.role == "explorer" for r in sc.all_robots) == 1


def coverage_curve(f: RunFacts, radius_m: float | None = None) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(t_s, coverage now, coverage seen so far) every COVERAGE_EVERY_S from perched beacons (and the base)."""
    sc = f.scenario
    cmap = CoverageMap(sc.room, radius_m or sc.success.coverage_radius_m)
    tracks = f.log.truth
    if not tracks:
        return np.zeros(0), np.zeros(0), np.zeros(0)
    base = sc.base.id if sc.base else None
    ref = max(tracks.values(), key=len)
    step = max(1, round(COVERAGE_EVERY_S * TICK_HZ))
    ticks = ref.tick[::step]
    t, now, seen = [], [], []
    index = {k: {int(tk): i for i, tk in enumerate(tr.tick)} for k, tr in tracks.items()}
    for tk in ticks:
        xy = []
        for k, tr in tracks.items():
            i = index[k].get(int(tk))
            if i is None:
                continue
            if tr.state[i] == wire.RobotState.PERCHED or k == base:
                xy.append((tr.x_m[i], tr.y_m[i]))
        t.append(tk / TICK_HZ)
        now.append(cmap.update(np.asarray(xy).reshape(-1, 2)))
        seen.append(cmap.seen_fraction)
    return np.asarray(t), np.asarray(now), np.asarray(seen)


def _first_time(t: np.ndarray, v: np.ndarray, level: float) -> float | None:
    idx = np.flatnonzero(v >= level)
    return float(t[idx[0]]) if len(idx) else None


def swarm_metrics(f: RunFacts) -> dict:
    """Sect. III-B figures of one exploration run."""
    t, now, seen = coverage_curve(f)
    ev = f.log.events
    perch_events = [e for e in ev if e.kind == "perched"]
    crash_events = [e for e in ev if e.kind == "crash"]
    releases = [e for e in ev if e.kind == "released"]
    detections = sorted(e.sim_time_s for e in ev if e.kind in ("target_detected", "target_seen"))
    takeoffs = 0
    for tr in f.log.truth.values():
        flying = tr.state == wire.RobotState.FLYING
        takeoffs += int(np.sum(flying[1:] & ~flying[:-1]) + (flying[0] if len(flying) else 0))
    final = {}
    for k, tr in f.log.truth.items():
        if len(tr):
            final[k] = (float(tr.x_m[-1]), float(tr.y_m[-1]), int(tr.state[-1]))
    perched_xy = [(x, y) for x, y, s in final.values() if s == wire.RobotState.PERCHED]
    lattice = lattice_score(perched_xy) if len(perched_xy) >= 4 else None
    energy = sum(float(tr.energy_j[-1]) for tr in f.log.truth.values() if len(tr))
    flight_s = sum(float(np.sum(tr.state == wire.RobotState.FLYING)) / TICK_HZ for tr in f.log.truth.values())
    return {
        "coverage_final_frac": float(now[-1]) if len(now) else 0.0,
        "coverage_max_frac": float(now.max()) if len(now) else 0.0,
        "area_seen_frac": float(seen[-1]) if len(seen) else 0.0,
        "time_to_50_s": _first_time(t, now, 0.5),
        "time_to_90_s": _first_time(t, now, 0.9),
        "beacons_placed": len(perch_events),
        "beacons_final": len(perched_xy),
        "redeployments": len(releases),
        "explorer_flights": takeoffs,
        "flight_time_total_s": round(flight_s, 2),
        "energy_total_j": round(energy, 1),
        "collisions": len(crash_events),
        "target_detection_s": detections,
        "first_detection_s": detections[0] if detections else None,
        "lattice": None
        if lattice is None
        else {
            "psi4": lattice.psi4,
            "spacing_m": lattice.spacing_m,
            "spacing_cv": lattice.spacing_cv,
            "score": lattice.score,
        },
    }


# -- plots -------------------------------------------------------------------------------


def _plt():
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    return plt


def _draw_room(ax, sc: Scenario) -> None:
    for x1, y1, x2, y2 in sc.room.segments:
        ax.plot([x1, x2], [y1, y2], color="0.25", lw=1.5)
    for x0, y0, x1, y1 in sc.room.perch_areas:
        ax.add_patch(_rect(x0, y0, x1 - x0, y1 - y0))


def _rect(x, y, w, h):
    from matplotlib.patches import Rectangle

    return Rectangle((x, y), w, h, color="tab:orange", alpha=0.12, lw=0)


def plot_fig6(facts: list[RunFacts], out: Path) -> Path:
    """The paper's Fig. 6: top and side views of every trial, beacons, switching line, attach points."""
    plt = _plt()
    sc = facts[0].scenario
    beacons = [r for r in sc.all_robots if r.role in ("base", "beacon")]
    fig, (top, side) = plt.subplots(2, 1, figsize=(10, 6.5), sharex=True)
    _draw_room(top, sc)
    for f in facts:
        trial = explorer_trial(f)
        if trial is None:
            continue
        fly = trial.state != wire.RobotState.LANDED
        top.plot(trial.x_m[fly], trial.y_m[fly], lw=0.8, alpha=0.8)
        side.plot(trial.x_m[fly], trial.z_m[fly] + PRISM_M, lw=0.8, alpha=0.8)
        xy = trial.attach_xy()
        if xy:
            top.plot(*xy, "k+", ms=8)
    for b in beacons:
        z = sc.room.ceiling_z_m - sc.world.airframe.height_m if b.state == "perched" else sc.room.floor_z_m
        top.plot(b.x_m, b.y_m, "o", color="tab:green", ms=12, mfc="none", mew=2)
        side.plot(b.x_m, z + PRISM_M, "o", color="tab:green", ms=12, mfc="none", mew=2)
    switch = [b.x_m for b in beacons if b.role == "beacon"]
    for x in switch:
        for ax in (top, side):
            ax.axvline(x, ls="--", color="0.4", lw=1)
    if sc.success.attach_point_m:
        top.plot(*sc.success.attach_point_m, "x", color="tab:red", ms=9, label="desired attach point")
        top.legend(loc="lower right", fontsize=8)
    side.axhline(sc.room.ceiling_z_m, color="0.25", lw=1.5)
    side.axhline(sc.room.floor_z_m, color="0.25", lw=1.5)
    top.set_ylabel("width y (m)")
    top.set_aspect("equal", adjustable="datalim")
    side.set_ylabel(f"height (m, tracked point {PRISM_M:.1f} m above the base)")
    side.set_xlabel("room length x (m)")
    top.set_title(f"Fig. 6 reproduced: {len(facts)} trials of {sc.name} (top: top-down view; bottom: side view)")
    fig.tight_layout()
    path = out / "fig6_trajectories.png"
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


PRISM_M = paper_metrics.TRACKED_ABOVE_BASE_M  # the paper's tracker followed a prism 40 cm above the base


def plot_coverage(curves: dict[str, list[tuple[np.ndarray, np.ndarray]]], out: Path) -> Path:
    plt = _plt()
    fig, ax = plt.subplots(figsize=(8, 4.5))
    for label, runs in curves.items():
        for i, (t, c) in enumerate(runs):
            ax.plot(
                t,
                100 * c,
                lw=1.2,
                alpha=0.9,
                label=label if i == 0 else None,
                color=f"C{list(curves).index(label) % 10}",
            )
    ax.axhline(90, ls=":", color="0.5")
    ax.axhline(50, ls=":", color="0.7")
    ax.set_xlabel("simulated time (s)")
    ax.set_ylabel("free floor covered (%)")
    ax.set_ylim(0, 100)
    ax.set_title("Coverage over time (line of sight within the coverage radius of a perched beacon)")
    ax.legend(fontsize=8)
    fig.tight_layout()
    path = out / "coverage.png"
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def plot_network(f: RunFacts, out: Path, name: str = "network.png") -> Path:
    """The beacon network at the end over the floor plan, with forward/reverse hop counts."""
    plt = _plt()
    sc = f.scenario
    fig, ax = plt.subplots(figsize=(8, 8 * max(0.3, _aspect(sc))))
    _draw_room(ax, sc)
    final = {k: (tr.x_m[-1], tr.y_m[-1], int(tr.state[-1])) for k, tr in f.log.truth.items() if len(tr)}
    perched = {k: v for k, v in final.items() if v[2] == wire.RobotState.PERCHED or (sc.base and k == sc.base.id)}
    cmap = CoverageMap(sc.room, sc.success.coverage_radius_m)
    if perched:
        cov = cmap.covered(np.array([(x, y) for x, y, _ in perched.values()]))
        ax.scatter(cmap.points[cov, 0], cmap.points[cov, 1], s=4, color="tab:green", alpha=0.15, lw=0)
    ids = sorted(perched)
    pts = np.array([(perched[k][0], perched[k][1]) for k in ids]).reshape(-1, 2)
    link = sc.world.ir.range_m * 0.75
    from swarmbed.core.geometry import as_segments, line_of_sight

    walls = as_segments(sc.room.segments)
    for i in range(len(ids)):
        for j in range(i + 1, len(ids)):
            if np.linalg.norm(pts[i] - pts[j]) < link and line_of_sight(pts[i : i + 1], pts[j : j + 1], walls)[0]:
                ax.plot(pts[[i, j], 0], pts[[i, j], 1], color="tab:blue", lw=0.6, alpha=0.5)
    for k, (x, y) in zip(ids, pts, strict=True):
        tele = f.log.telemetry.get(k)
        fwd = int(tele.hops_fwd[-1]) if tele is not None and len(tele) else -1
        rev = int(tele.hops_rev[-1]) if tele is not None and len(tele) else -1
        base = sc.base is not None and k == sc.base.id
        ax.plot(x, y, "s" if base else "o", color="tab:red" if base else "tab:blue", ms=8)
        ax.annotate(
            f"{k}  F{fwd if fwd > 0 else '–'} R{rev if rev > 0 else '–'}",
            (x, y),
            fontsize=7,
            xytext=(4, 4),
            textcoords="offset points",
        )
    for tgt in sc.targets:
        ax.plot(tgt.x_m, tgt.y_m, "*", color="gold", ms=14, mec="k")
    ax.set_aspect("equal")
    ax.set_xlabel("x (m)")
    ax.set_ylabel("y (m)")
    ax.set_title(
        f"{sc.name}: beacon network at the end\n"
        "(F/R: forwards/reverse hop counts, –: none, e.g. past RH_MAX; green: covered)"
    )
    fig.tight_layout()
    path = out / name
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


def _aspect(sc: Scenario) -> float:
    x0, y0, x1, y1 = sc.room.bounds
    return (y1 - y0) / max(1e-6, x1 - x0)


def plot_sweep(points: dict[str, dict], out: Path) -> Path | None:
    """Energy and time to 90 % coverage against the launch interval, one line per robot count."""
    rows = [(v.get("robots"), v.get("launch_interval_s"), v) for v in points.values()]
    if len({r[1] for r in rows}) < 2 and len({r[0] for r in rows}) < 2:
        return None
    plt = _plt()
    fig, (a1, a2) = plt.subplots(1, 2, figsize=(11, 4.2))
    for n in sorted({r[0] for r in rows}, key=lambda v: (v is None, v)):
        pts = sorted((li, v) for nn, li, v in rows if nn == n)
        x = [li for li, _ in pts]
        a1.plot(x, [v["energy_total_j_mean"] / 1000 for _, v in pts], "o-", label=f"{n} robots")
        a2.plot(x, [v.get("time_to_90_s_mean") or np.nan for _, v in pts], "o-", label=f"{n} robots")
    a1.set_xlabel("launch interval (s)")
    a1.set_ylabel("energy used by the swarm (kJ)")
    a2.set_xlabel("launch interval (s)")
    a2.set_ylabel("time to 90 % coverage (s)")
    for a in (a1, a2):
        a.legend(fontsize=8)
        a.grid(alpha=0.3)
    fig.suptitle("Energy against search time (the predecessor paper's trade-off)")
    fig.tight_layout()
    path = out / "sweep_energy.png"
    fig.savefig(path, dpi=130)
    plt.close(fig)
    return path


# -- the report --------------------------------------------------------------------------


def _mean(vals):
    vals = [v for v in vals if v is not None and not (isinstance(v, float) and math.isnan(v))]
    return float(np.mean(vals)) if vals else None


def report(root: Path, plots: bool = True) -> dict:
    groups = group_runs(root)
    if not groups:
        raise FileNotFoundError(f"{root}: no run.mcap at or below it (run `swarmbed run ... --out {root}` first)")
    metrics: dict = {"groups": {}}
    md = [f"# swarmbed report: {root}", ""]
    curves: dict[str, list] = {}
    for label, paths in groups.items():
        facts = [load_run(p) for p in paths]
        sc = facts[0].scenario
        g: dict = {
            "scenario": sc.name,
            "runs": [str(p) for p in paths],
            "robots": len(sc.robot_ids),
            "launch_interval_s": sc.agent.swarm.launch_interval_s,
            "clock": sc.clock,
        }
        md += [
            f"## {label if label != '.' else sc.name}: {len(paths)} run(s) of `{sc.name}`, "
            f"{len(sc.robot_ids)} robots, {sc.clock}",
            "",
        ]
        if is_paper_experiment(sc):
            trials = [t for t in (explorer_trial(f) for f in facts) if t is not None]
            pm = paper_metrics.metrics(trials, sc.success.attach_tolerance_m)
            rows = paper_metrics.compare(pm)
            g["paper"] = pm
            g["paper_in_band"] = {r.name: r.ok if r.comparable else None for r in rows}
            compared = [r for r in rows if r.comparable]
            not_compared = len(rows) - len(compared)
            md += [
                "The explorer's flight, computed as in Sect. V over the 1 m – 6 m segment "
                f"(heights at the tracked prism, {PRISM_M} m above the robot's base, as the paper measured):",
                "",
                paper_metrics.table_markdown(rows),
                "",
                f"{sum(r.ok for r in compared)} of {len(compared)} figures inside their band"
                + (f" ({not_compared} not comparable with {len(trials)} trial(s))." if not_compared else "."),
                "",
            ]
            n_paper = int(paper_metrics.PAPER["trials"])
            if len(trials) < n_paper:
                md += [
                    f"The paper's figures are over its {n_paper} trials: the extremes over trials "
                    "(max_abs_y, max and min velocity, attach_max_error) and the spreads come closer to "
                    f"them with as many (`swarmbed run {sc.name} --trials {n_paper}`).",
                    "",
                ]
            if plots:
                p = plot_fig6(facts, root)
                md += [f"![Fig. 6]({p.name})", ""]
        per_run = []
        for f in facts:
            if f.scenario.swarm.explorers > 0 or f.scenario.success.coverage_min_frac is not None:
                sm = swarm_metrics(f)
                per_run.append(sm)
                t, now, _ = coverage_curve(f)
                curves.setdefault(label if label != "." else sc.name, []).append((t, now))
        if per_run:
            g["swarm_runs"] = per_run
            keys = [
                "coverage_final_frac",
                "coverage_max_frac",
                "area_seen_frac",
                "time_to_50_s",
                "time_to_90_s",
                "beacons_placed",
                "redeployments",
                "explorer_flights",
                "flight_time_total_s",
                "energy_total_j",
                "collisions",
                "first_detection_s",
            ]
            for k in keys:
                g[f"{k}_mean"] = _mean([r[k] for r in per_run])
            md += ["| figure | mean over runs |", "|---|---|"]
            md += [f"| {k} | {g[f'{k}_mean']:.3g} |" if g[f"{k}_mean"] is not None else f"| {k} | — |" for k in keys]
            lat = per_run[-1].get("lattice")
            if lat:
                md += [
                    "",
                    f"Square-lattice score of the final network: ψ4 = {lat['psi4']:.2f}, spacing "
                    f"{lat['spacing_m']:.2f} m (cv {lat['spacing_cv']:.2f}), score {lat['score']:.2f} "
                    "(1 = a perfect square lattice, random points < 0.5).",
                ]
            md.append("")
            if plots:
                name = "network.png" if label == "." else f"network_{label.replace('/', '_')}.png"
                p = plot_network(facts[-1], root, name)
                md += [f"![network]({p.name})", ""]
        metrics["groups"][label] = g
    if plots and curves:
        p = plot_coverage(curves, root)
        md += [f"![coverage]({p.name})", ""]
    if plots and len(groups) > 1:
        p = plot_sweep(metrics["groups"], root)
        if p:
            md += [f"![sweep]({p.name})", ""]
    if len(groups) == 1:
        only = next(iter(metrics["groups"].values()))
        metrics.update(only.get("paper", {}))  # the paper's figures at the top level, as the paper's table names them
    (root / "metrics.json").write_text(json.dumps(metrics, indent=2, default=_plain) + "\n")
    (root / "report.md").write_text("\n".join(md) + "\n")
    return metrics


def _plain(v):
    if isinstance(v, np.generic):
        return v.item()
    raise TypeError(f"{type(v).__name__} is not JSON serialisable")


def run(args) -> int:
    root = Path(args.dir)
    if not root.exists():
        raise FileNotFoundError(f"{root}: no such folder")
    m = report(root, plots=not args.no_plots)
    print(f"wrote {root / 'metrics.json'} and {root / 'report.md'} ({len(m['groups'])} group(s))")
    return 0
