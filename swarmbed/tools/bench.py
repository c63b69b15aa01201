"""`swarmbed bench`: how far the testbed scales before the emulation becomes the bottleneck.

For each swarm size N it runs the scenario as real processes (router, world, radio,
recorder, N agents) and reports, per size:

  realtime_factor        simulated seconds per wall second
  ticks_on_time_frac     realtime: ticks where every live robot answered before the next
  latency_ms p50/p99     sense frame published → its command back at the world server
  cpu_us_per_robot_tick  per process kind (world, radio, router, recorder, agents) and in all,
                         over the ticking window only (start-up and shut-down are not the tick's cost)
  rss_mb_per_agent       resident memory of one agent process (mean, max); uss: its own pages only
                         (RSS also counts the shared libraries every agent maps once for all);
                         pss: its own pages plus its share of the shared ones, what N agents
                         add up to (N x pss is the swarm's memory)
  router_msgs_per_s      messages through the router (what the recorder, which hears all, counted)
  radio_packets_per_s    packets the radio emulator gated
  inprocess_us_per_robot_tick   the same pure core stepped in one process, no messaging
  distributed_over_inprocess    the ratio of the two costs: the price of isolation
  floor (`--floor`)      the same run again, same topology (router and its ACL, the world's
                         barrier, the radio, the recorder), with agents that have no brain:
                         each answers its frame with one command (`swarmbed agent --floor`);
                         real_over_floor is the ratio of the CPU per robot-tick, both measured here

as a table on the terminal, JSON (`--json`), and a PNG of each figure against N.
`--only world|radio|inprocess` runs just that part's micro-benchmark.
"""

from __future__ import annotations

import json
import os
import shutil
import sys
import tempfile
import threading
import time
from pathlib import Path

from swarmbed.core.scenario import TICK_S
from swarmbed.tools import cli_types

EPILOG = """examples:
  swarmbed bench --robots 10,50,100,200 --clock realtime --duration 10 --json runs/bench-rt.json
  swarmbed bench --robots 20,200 --clock lockstep --duration 10 --json runs/bench-ls.json
  swarmbed bench --only world --robots 10,100,500
  swarmbed bench --robots 5 --duration 3 --json /tmp/b.json        (the CI smoke test)
"""

KINDS = ("world", "radio", "router", "recorder", "agents")
FIELDS = (
    "robots",
    "clock",
    "ticks",
    "wall_s",
    "realtime_factor",
    "ticks_on_time_frac",
    "latency_p50_ms",
    "latency_p99_ms",
    "cpu_us_per_robot_tick",
    "rss_mb_per_agent_mean",
    "rss_mb_per_agent_max",
    "uss_mb_per_agent_mean",
    "pss_mb_per_agent_mean",
    "window_ticks",
    "window_realtime_factor",
    "router_msgs_per_s",
    "radio_packets_per_s",
    "inprocess_us_per_robot_tick",
    "distributed_over_inprocess",
    "gaps",
    "robots_hung",
    "load_avg",
    "pack",
    "agent_processes",
    "floor",
    "real_over_floor",
)


def add_arguments(p):
    p.add_argument("--scenario", default="hall", help="scenario to scale (default: the open hall)")
    p.add_argument("--robots", type=cli_types.sizes, default="10,50,100,200", help="swarm sizes, comma-separated")
    p.add_argument("--clock", choices=("lockstep", "realtime"), default="realtime")
    p.add_argument("--duration", type=float, default=10.0, metavar="SECONDS", help="simulated seconds per size")
    p.add_argument("--json", default=None, metavar="FILE", help="write the results here (and a PNG beside it)")
    p.add_argument("--only", choices=("world", "radio", "inprocess"), default=None)
    p.add_argument("--keep", default=None, metavar="DIR", help="keep each size's run folder under DIR")
    p.add_argument(
        "--floor",
        action="store_true",
        help="also run each size with brainless agents (the messaging floor) and print real/floor",
    )
    p.add_argument("--pack", type=int, default=None, metavar="K", help="K robots per agent process (default 1)")


def inprocess_cost(scenario, ticks: int) -> dict:
    from swarmbed.tools.inprocess import run_inprocess

    t0 = time.process_time()
    res = run_inprocess(scenario, ticks)
    cpu = time.process_time() - t0
    n = len(scenario.robot_ids)
    return {
        "us_per_robot_tick": cpu / max(1, res.ticks * n) * 1e6,
        "by_component_us": res.timing_us_per_robot_tick,
        "realtime_factor": res.ticks * 0.02 / res.wall_s if res.wall_s > 0 else None,
    }


class WindowSampler(threading.Thread):
    """CPU seconds (and at the end, memory) of every child process of a run, over a window of ticks.

    A process's lifetime CPU is mostly start-up at short durations (an agent spends about
    a second importing numpy and zenoh), so the cost per robot-tick is measured between
    samples taken while the world ticks: the first at `start_tick`, then one every
    `EVERY_S` until `end_tick`, as the launcher's clock shows them. The window closes on
    the last sample taken before the run finished: an overloaded realtime run delivers
    its last clock ticks late and in a burst, and a server may leave as soon as it sees
    the end, so waiting for `end_tick` alone can miss the window altogether.
    """

    POLL_S = 0.01
    EVERY_S = 1.0  # ~80 µs of psutil per process and sample: 2 % of a core at 200 robots

    def __init__(self, lr, start_tick: int, end_tick: int):
        super().__init__(daemon=True, name="bench-sampler")
        self.lr = lr
        self.start_tick = start_tick
        self.end_tick = end_tick
        self.first: tuple[int, float, dict[str, float]] | None = None
        self.last: tuple[int, float, dict[str, float]] | None = None
        self.memory: dict[str, dict[str, int]] = {}
        self.done = threading.Event()

    def _over(self) -> bool:
        return self.done.is_set() or self.lr.finished or self.lr.stopping.is_set()

    def _wait(self, tick: int, until: float) -> bool:
        """Until the launcher's clock reaches `tick` or the wall clock `until`; False once the run is over."""
        while not self._over():
            if self.lr.tick >= tick or time.perf_counter() >= until:
                return True
            time.sleep(self.POLL_S)  # a process shell, not the core: polling the launcher's clock
        return False

    def _cpu(self) -> tuple[int, float, dict[str, float]]:
        import psutil

        tick, wall = self.lr.tick, time.perf_counter()
        cpu = {}
        for name, c in list(self.lr.children.items()):
            if c.popen is None:
                continue
            try:
                t = psutil.Process(c.popen.pid).cpu_times()
                cpu[name] = t.user + t.system
            except psutil.Error:
                pass
        return tick, wall, cpu

    def run(self) -> None:
        import psutil

        if not self._wait(self.start_tick, float("inf")):
            return
        self.first = self._cpu()
        while self._wait(self.end_tick, time.perf_counter() + self.EVERY_S):
            sample = self._cpu()
            if self.lr.finished or not _covers(sample[2], self.first[2]):
                break  # the run ended while sampling: the servers may be gone (their CPU with them)
            self.last = sample
            if sample[0] >= self.end_tick:
                break
        for name, c in list(self.lr.children.items()):
            if c.popen is None or not name.startswith(AGENT_PREFIXES):
                continue
            try:
                m = psutil.Process(c.popen.pid).memory_full_info()
                self.memory[name] = {"rss": m.rss, "uss": m.uss, "pss": m.pss}
            except psutil.Error:
                pass

    def cost(self) -> tuple[int, float, dict[str, float]] | None:
        """(ticks, wall seconds, CPU seconds by process name) of the window; None if it never closed."""
        if self.first is None or self.last is None or self.last[0] <= self.first[0]:
            return None
        (t0, w0, c0), (t1, w1, c1) = self.first, self.last
        return t1 - t0, w1 - w0, {k: c1[k] - c0[k] for k in c1 if k in c0}


def _covers(sample: dict[str, float], first: dict[str, float]) -> bool:
    """A sample closes the window only if it still has every process of the first one: one taken
    as the run stops (its processes gone before the launcher says it finished) would count none."""
    return first.keys() <= sample.keys()


AGENT_PREFIXES = ("robot-", "pack-")  # one process per robot, or one per pack


def _kind(name: str) -> str:
    return "agents" if name.startswith(AGENT_PREFIXES) else name


def cost_per_robot_tick(cpu_s_by_process: dict[str, float], ticks: int, robots: int) -> dict[str, float]:
    """µs of CPU per robot-tick of each process kind (`KINDS`) and in all ("total").

    Processes are named as the launcher names them: world, radio, router, recorder,
    robot-K (all robots together are the "agents"); any other name is not counted.
    """
    cpu = {k: 0.0 for k in KINDS}
    for name, sec in cpu_s_by_process.items():
        if _kind(name) in cpu:
            cpu[_kind(name)] += sec
    robot_ticks = max(1, ticks) * max(1, robots)
    per = {k: v / robot_ticks * 1e6 for k, v in cpu.items()}
    per["total"] = sum(per.values())
    return per


def bench_size(
    scenario, n: int, clock: str, duration_s: float, keep: Path | None, pack: int | None = None, floor: bool = False
) -> dict:
    from swarmbed.tools.launcher import LocalRun, resolve

    sc = resolve(scenario, robots=n, clock=clock, duration_s=duration_s, pack=pack)
    what = f"robots-{n}" + ("-floor" if floor else "")
    folder = Path(tempfile.mkdtemp(prefix=f"swarmbed-bench-{what}-")) if keep is None else keep / what
    load_before = os.getloadavg()[0]  # the machine is shared: every figure says how busy it was
    try:
        lr = LocalRun(sc, folder, progress=False, floor=floor)
        total = sc.ticks
        sampler = WindowSampler(lr, max(1, round(0.05 * total)), max(2, total - max(1, round(0.02 * total))))
        sampler.start()
        try:
            summary = lr.execute()
        finally:
            sampler.done.set()
            sampler.join(5.0)
        if summary.get("failure"):
            raise RuntimeError(f"the {n}-robot run failed: {summary['failure']}")
        world = lr.rd.part("world")
        radio = lr.rd.part("radio")
        recorder = lr.rd.part("recorder")
        ticks = max(1, world.get("ticks", 0))
        cost = sampler.cost()
        if cost is not None:
            window_ticks, window_wall, by_name = cost
        else:  # a run too short for a window: lifetime CPU, start-up included (window_ticks 0 says so)
            window_ticks, window_wall = 0, 0.0
            by_name = {name: st["cpu_s"] for name, st in lr.process_stats.items() if name != "world"}
            by_name["world"] = float(world.get("cpu_s", 0.0))
        per = cost_per_robot_tick(by_name, window_ticks or ticks, n)
        mem = list(sampler.memory.values()) or [
            {"rss": st["rss_bytes"], "uss": None, "pss": None}
            for name, st in lr.process_stats.items()
            if name.startswith(AGENT_PREFIXES)
        ]
        rss = [m["rss"] / 2**20 for m in mem]
        uss = [m["uss"] / 2**20 for m in mem if m.get("uss") is not None]
        pss = [m["pss"] / 2**20 for m in mem if m.get("pss") is not None]
        wall = float(world.get("wall_time_s") or summary["wall_time_s"])
        lat = world.get("latency_ms", {})
        return {
            "robots": n,
            "clock": clock,
            "ticks": ticks,
            "wall_s": round(wall, 3),
            "realtime_factor": world.get("realtime_factor"),
            "ticks_on_time_frac": world.get("ticks_on_time_frac"),
            "latency_p50_ms": lat.get("p50"),
            "latency_p99_ms": lat.get("p99"),
            "cpu_us_per_robot_tick": per,
            "rss_mb_per_agent_mean": sum(rss) / len(rss) if rss else None,
            "rss_mb_per_agent_max": max(rss) if rss else None,
            "uss_mb_per_agent_mean": sum(uss) / len(uss) if uss else None,
            "pss_mb_per_agent_mean": sum(pss) / len(pss) if pss else None,
            "window_ticks": window_ticks,
            "window_realtime_factor": window_ticks * TICK_S / window_wall if window_wall > 0 else None,
            # what came over the bus (a command carrying its telemetry is one message, logged as two)
            "router_msgs_per_s": recorder.get("bus_messages_total", recorder.get("messages_total", 0)) / wall
            if wall
            else None,
            "radio_packets_per_s": radio.get("counters", {}).get("accepted", 0) / wall if wall else None,
            "gaps": recorder.get("gaps_total"),
            "robots_hung": len(world.get("robots_hung", [])),
            "load_avg": [round(load_before, 2), round(os.getloadavg()[0], 2)],
            "pack": sc.pack,
            "agent_processes": len(lr.agent_names),
        }
    finally:
        if keep is None:
            shutil.rmtree(folder, ignore_errors=True)


def _fmt(v, width=9) -> str:
    if v is None:
        return "—".rjust(width)
    if isinstance(v, float):
        return (f"{v:.3g}" if abs(v) < 1000 else f"{v:.0f}").rjust(width)
    return str(v).rjust(width)


def table(rows: list[dict]) -> str:
    head = [
        "N",
        "clock",
        "RTF",
        "on time",
        "p50 ms",
        "p99 ms",
        "µs/r-t",
        "agent µs",
        "world µs",
        "RSS MB",
        "PSS MB",
        "msgs/s",
        "pkts/s",
        "inproc µs",
        "ratio",
        "pack",
        "load",
    ]
    floor = any(r.get("floor") for r in rows)
    if floor:
        head += ["floor RTF", "floor µs", "fl agent", "real/floor"]
    lines = [" ".join(h.rjust(9) for h in head)]
    for r in rows:
        per = r["cpu_us_per_robot_tick"]
        vals = [
            r["robots"],
            r["clock"],
            r["realtime_factor"],
            r["ticks_on_time_frac"],
            r["latency_p50_ms"],
            r["latency_p99_ms"],
            per["total"],
            per["agents"],
            per["world"],
            r["rss_mb_per_agent_mean"],
            r.get("pss_mb_per_agent_mean"),
            r["router_msgs_per_s"],
            r["radio_packets_per_s"],
            r.get("inprocess_us_per_robot_tick"),
            r.get("distributed_over_inprocess"),
            r.get("pack", 1),
            max(r["load_avg"]) if r.get("load_avg") else None,
        ]
        if floor:
            f = r.get("floor") or {}
            fper = f.get("cpu_us_per_robot_tick") or {}
            vals += [f.get("realtime_factor"), fper.get("total"), fper.get("agents"), r.get("real_over_floor")]
        lines.append(" ".join(_fmt(v) for v in vals))
    return "\n".join(lines)


def plot(rows: list[dict], path: Path) -> Path:
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    n = [r["robots"] for r in rows]
    panels = [
        ("real-time factor", [r["realtime_factor"] for r in rows], 1.0),
        ("ticks on time", [r["ticks_on_time_frac"] for r in rows], 0.99),
        ("latency p99 (ms)", [r["latency_p99_ms"] for r in rows], None),
        ("CPU µs per robot-tick", [r["cpu_us_per_robot_tick"]["total"] for r in rows], None),
        ("RSS per agent (MB)", [r["rss_mb_per_agent_mean"] for r in rows], 40.0),
        ("distributed / in-process", [r.get("distributed_over_inprocess") for r in rows], 3.0),
    ]
    fig, axes = plt.subplots(2, 3, figsize=(13, 7))
    for ax, (title, vals, target) in zip(axes.flat, panels, strict=True):
        ax.plot(n, [v if v is not None else float("nan") for v in vals], "o-")
        if target is not None:
            ax.axhline(target, ls="--", color="tab:red", lw=1, label="target")
            ax.legend(fontsize=8)
        ax.set_title(title)
        ax.set_xlabel("robots")
        ax.grid(alpha=0.3)
    fig.suptitle(f"swarmbed bench ({rows[0]['clock']})")
    fig.tight_layout()
    fig.savefig(path, dpi=120)
    plt.close(fig)
    return path


def run(args) -> int:
    from swarmbed.core.scenario import load

    sizes = args.robots
    scenario = load(args.scenario)
    if args.only == "world":
        from swarmbed.world.bench import bench_world

        for n in sizes:
            print(json.dumps(bench_world(n, max(10, round(args.duration * 50)))))
        return 0
    if args.only == "radio":
        from swarmbed.radio.bench import bench_radio

        for n in sizes:
            print(json.dumps(bench_radio(n, max(10, round(args.duration * 50)), 1)))
        return 0
    ticks = round(args.duration * 50)
    rows = []
    keep = Path(args.keep) if args.keep else None
    for n in sizes:
        from swarmbed.tools.launcher import resolve

        sc_n = resolve(scenario, robots=n, clock=args.clock, duration_s=args.duration, pack=args.pack)
        base = inprocess_cost(sc_n, ticks)
        if args.only == "inprocess":
            print(json.dumps({"robots": n, **base}))
            continue
        print(f"bench: {n} robots, {args.clock}, {args.duration:g} s ...", file=sys.stderr, flush=True)
        row = bench_size(scenario, n, args.clock, args.duration, keep, pack=args.pack)
        row["inprocess_us_per_robot_tick"] = base["us_per_robot_tick"]
        row["inprocess_by_component_us"] = base["by_component_us"]
        total = row["cpu_us_per_robot_tick"]["total"]
        row["distributed_over_inprocess"] = total / base["us_per_robot_tick"] if base["us_per_robot_tick"] else None
        row["floor"] = row["real_over_floor"] = None  # without --floor: every field, as None
        if args.floor:
            print(
                f"bench: {n} robots, {args.clock}, {args.duration:g} s, the floor (no brains) ...",
                file=sys.stderr,
                flush=True,
            )
            f = bench_size(scenario, n, args.clock, args.duration, keep, pack=args.pack, floor=True)
            row["floor"] = {
                k: f[k]
                for k in (
                    "realtime_factor",
                    "ticks_on_time_frac",
                    "latency_p50_ms",
                    "latency_p99_ms",
                    "cpu_us_per_robot_tick",
                    "pss_mb_per_agent_mean",
                    "router_msgs_per_s",
                    "window_ticks",
                    "load_avg",
                )
            }
            ftotal = f["cpu_us_per_robot_tick"]["total"]
            row["real_over_floor"] = total / ftotal if ftotal else None
        rows.append(row)
    if not rows:
        return 0
    print(table(rows))
    if args.json:
        out = Path(args.json)
        out.parent.mkdir(parents=True, exist_ok=True)
        import platform

        doc = {
            "machine": {"cpus": os.cpu_count(), "platform": platform.platform(), "python": platform.python_version()},
            "scenario": scenario.name,
            "fields": list(FIELDS),
            "results": rows,
        }
        out.write_text(json.dumps(doc, indent=2) + "\n")
        png = plot(rows, out.with_suffix(".png"))
        print(f"wrote {out} and {png}")
    return 0
