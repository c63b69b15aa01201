"""Micro-benchmark of the world's pure core: cost per robot-tick of physics and of sensing.

`bench_world(n, ticks)` builds a spread-out hall of n robots hovering at 1 m on a
3 m grid (about the density of a beacon network: each robot sees ~15 others within
the 7 m IR range), with default drift and noise, and times `step()` (physics) and
`sense_all()` (IR, proximity, altitude, frame building) separately, on the wall clock.

    python -m swarmbed.world.bench [N ...] [--ticks T]
"""

from __future__ import annotations

import argparse
import math
import time
from typing import Any

from swarmbed.core import wire
from swarmbed.core.scenario import RobotSpec, Room, Scenario
from swarmbed.world.world import World

SPACING_M = 3.0


def hall(n_robots: int, seed: int = 1) -> Scenario:
    cols = max(1, math.ceil(math.sqrt(n_robots)))
    rows = math.ceil(n_robots / cols)
    w, h = cols * SPACING_M, rows * SPACING_M
    robots = tuple(
        RobotSpec(id=k, x_m=(k % cols + 0.5) * SPACING_M, y_m=(k // cols + 0.5) * SPACING_M) for k in range(n_robots)
    )
    outline = ((0.0, 0.0), (w, 0.0), (w, h), (0.0, h))
    return Scenario(name=f"bench_hall_{n_robots}", room=Room(polygons=(outline,)), robots=robots, seed=seed)


def bench_world(n_robots: int, ticks: int) -> dict[str, Any]:
    """Time `ticks` ticks of n hovering robots; µs per robot-tick for physics and for sensing."""
    sc = hall(n_robots)
    world = World(sc)
    for r in sc.robots:
        world.place(r.id, r.x_m, r.y_m, 1.0)
    hover = {k: wire.Cmd(k, 0, 0.0, 0.0, 0.0, 1.0, wire.CMD_MOTORS_ON, 0) for k in world.ids}
    physics_s = sensing_s = physics_cpu_s = sensing_cpu_s = 0.0
    detections = 0
    for _ in range(ticks):
        t0, c0 = time.perf_counter(), time.process_time()
        for k, cmd in hover.items():
            world.apply(k, cmd)
        world.step()
        t1, c1 = time.perf_counter(), time.process_time()
        senses = world.sense_all()
        t2, c2 = time.perf_counter(), time.process_time()
        physics_s += t1 - t0
        sensing_s += t2 - t1
        physics_cpu_s += c1 - c0
        sensing_cpu_s += c2 - c1
        detections += sum(len(s.detections) for s in senses.values())
    robot_ticks = n_robots * ticks
    return {
        "n_robots": n_robots,
        "ticks": ticks,
        # wall clock: what a lockstep tick waits for
        "physics_us_per_robot_tick": physics_s / robot_ticks * 1e6,
        "sensing_us_per_robot_tick": sensing_s / robot_ticks * 1e6,
        "total_us_per_robot_tick": (physics_s + sensing_s) / robot_ticks * 1e6,
        "tick_ms": (physics_s + sensing_s) / ticks * 1e3,
        # CPU time of this process: steadier than the wall clock on a shared machine
        "physics_cpu_us_per_robot_tick": physics_cpu_s / robot_ticks * 1e6,
        "sensing_cpu_us_per_robot_tick": sensing_cpu_s / robot_ticks * 1e6,
        "tick_cpu_ms": (physics_cpu_s + sensing_cpu_s) / ticks * 1e3,
        "detections_per_robot": detections / robot_ticks,
        "flying_at_end": sum(r.state == wire.RobotState.FLYING for r in world.truth().robots),
    }


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("n", nargs="*", type=int, default=[10, 100, 200, 500], help="robot counts")
    ap.add_argument("--ticks", type=int, default=100)
    args = ap.parse_args(argv)
    print(
        f"{'N':>5} {'physics':>8} {'sensing':>8} {'total':>8}  µs per robot-tick (wall) | "
        f"{'physics':>8} {'sensing':>8}  µs (CPU) | {'tick ms':>7} {'CPU ms':>7} {'det/robot':>9}"
    )
    for n in args.n:
        r = bench_world(n, args.ticks)
        print(
            f"{n:>5} {r['physics_us_per_robot_tick']:>8.1f} {r['sensing_us_per_robot_tick']:>8.1f} "
            f"{r['total_us_per_robot_tick']:>8.1f}                            "
            f"{r['physics_cpu_us_per_robot_tick']:>8.1f} {r['sensing_cpu_us_per_robot_tick']:>8.1f}            "
            f"{r['tick_ms']:>7.2f} {r['tick_cpu_ms']:>7.2f} {r['detections_per_robot']:>9.1f}"
        )
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
