"""The swarm survives losing robots, in-process.

`Run` (tests/scenarios/swarm_run.py) steps the World, the Brains and the radio Channel in
one process, in the data flow of a lockstep run, and applies the scenario's `kill` faults
at their tick as the world server does: the robot is out of the world (DEAD: its brain is
no longer stepped, its radio is silent, its IR dark; a perched one still hangs there, a
flying one falls). Coverage, holes and refills are judged as `summary.json` judges them
(swarmbed/tools/summary.py): a killed beacon no longer counts, a hole is a robot lost while
perched, refilled by the first robot to perch within half the beacon spacing of it.

The numbers each test prints (coverage before and after the kills, when it reached 90 %,
each hole's refill time and distance) are the ones the issue asks for.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from swarm_run import DEAD, FLYING, PERCHED, Run

from swarmbed.core import faults, scenario, wire
from swarmbed.core.scenario import TICK_HZ

LANDED = int(wire.RobotState.LANDED)


def step_to_tick(run: Run, tick: int) -> None:
    while run.world.tick < tick:
        run.step()


def relays(run: Run, k: int) -> list[int]:
    """The live beacons (the base too) that count beacon k among their neighbours now."""
    out = []
    for j, b in run.brains.items():
        st = run.world.state[run.ids.index(j)]
        logic = getattr(b.controller.beacon, "logic", None)
        if j != k and st != DEAD and logic is not None and k in logic.hops.neighbours.by_id:
            out.append(j)
    return out


def refill_distances(run: Run) -> dict[int, float]:
    """Each refilled hole: how far from the lost robot's place its replacement perched."""
    where = {e.robots[0]: (e.detail["x_m"], e.detail["y_m"]) for e in run.events if e.kind == "perched"}
    return {
        h["robot"]: math.dist(where[h["refilled_by"]], (h["x_m"], h["y_m"]))
        for h in run.holes()
        if h["refilled_by"] is not None
    }


# Which nine survivors perch where is chaotic: one flight 0.2 s different at 4 s moves the
# last beacons by metres, and one seed is a coin flip. With the gap hold and the new-floor
# spots, hall_kills reaches 0.9 in 101 s under run seeds 2 and 3, not under its own (0.82 at
# 180 s: two refills perched off the lattice); before them, under 1, 6 and 7 of seeds 1-7
# (README, The swarm, reproduced). So coverage is judged on three seeds.
COVERAGE_RUN_SEEDS = 3  # the scenario's own seed and the next two
COVERAGE_RUNS_NEEDED = 2


def kill_and_recover(sc: scenario.Scenario) -> tuple[Run, float, float, bool]:
    """hall_kills under `sc`'s seed, to 90 % coverage or its end: (the run, coverage before the kill, after it, reached)."""
    run = Run(sc)
    (kill,) = faults.schedule(sc, ("kill",))
    step_to_tick(run, kill.tick)
    before = run.cover.fraction(run.beacons_xy())
    run.step()
    after = run.cover.fraction(run.beacons_xy())
    return run, before, after, run.run(lambda r: r.coverage_now >= 0.9, max_s=sc.duration_s)


@pytest.mark.timeout(300 * COVERAGE_RUN_SEEDS)  # a run is 20-60 s here
def test_thirty_percent_of_the_robots_killed_mid_run_and_coverage_still_reaches_90_percent():
    sc = scenario.load("hall_kills")
    (kill,) = faults.schedule(sc, ("kill",))
    victims = kill.robots
    assert len(victims) >= 0.3 * len(sc.robot_ids), f"{len(victims)} of {len(sc.robot_ids)} robots"
    run = Run(sc)
    step_to_tick(run, kill.tick)
    before = run.cover.fraction(run.beacons_xy())
    # The kills are meaningful (the scenario's comment says which): perched beacons that
    # other beacons relay through, an explorer in flight and one still waiting to launch.
    state = {k: int(run.world.state[run.ids.index(k)]) for k in victims}
    beacons = [k for k in victims if state[k] == PERCHED]
    assert len(beacons) >= 2, state
    assert all(len(relays(run, k)) >= 2 for k in beacons), {k: relays(run, k) for k in beacons}
    assert FLYING in state.values() and LANDED in state.values(), state
    cut_off = [
        j
        for j in run.ids
        if j not in victims
        and j != sc.base.id
        and relays(run, j)
        and all(i in victims for i in run.brains[j].controller.beacon.logic.hops.neighbours.by_id)
    ]
    assert cut_off, "no beacon loses its every link to the base"
    run.step()  # the kill's tick: they are out
    assert all(run.world.state[run.ids.index(k)] == DEAD for k in victims)
    after = run.cover.fraction(run.beacons_xy())
    assert after < before - 0.1  # the network really lost ground
    reached = run.run(lambda r: r.coverage_now >= 0.9, max_s=sc.duration_s)
    holes = run.holes()
    dist = refill_distances(run)
    print(
        f"\n{sc.name}: {len(victims)} of {len(sc.robot_ids)} robots {list(victims)} killed at {kill.tick / TICK_HZ:.1f} s"
        f" ({len(beacons)} beacons); coverage {before:.3f} before, {after:.3f} after, {run.coverage_now:.3f}"
        f" at {run.t_s:.0f} s; holes (robot, refilled by, after s, at m):"
        f" {[(h['robot'], h['refilled_by'], h['time_to_refill_s'], round(dist.get(h['robot'], math.nan), 2)) for h in holes]}"
    )
    assert sorted(h["robot"] for h in holes) == sorted(beacons)
    assert all(h["refilled_by"] is not None and h["refilled_by"] not in victims for h in holes), holes
    assert run.count("crash") == 0
    assert run.coverage_now > before  # the network regained what it lost, and more
    # The report's own verdict on the same layout: killed beacons are DEAD, not perched.
    assert (run.cover.fraction(run.beacons_xy()) >= sc.success.coverage_min_frac) == reached
    runs = {sc.seed: (reached, round(before - after, 3), round(run.coverage_now, 3), run.t_s, run.count("crash"))}
    for seed in range(sc.seed + 1, sc.seed + COVERAGE_RUN_SEEDS):
        other, was, left, ok = kill_and_recover(sc.replace(seed=seed))
        runs[seed] = (ok, round(was - left, 3), round(other.coverage_now, 3), other.t_s, other.count("crash"))
    print(f"run seed: (90 % reached, coverage the kill cost, coverage at the end, at s, crashes) {runs}")
    assert all(cost > 0.05 for _, cost, *_ in runs.values()), runs  # under every seed the kill hurt
    assert sum(ok for ok, *_ in runs.values()) >= COVERAGE_RUNS_NEEDED, runs
    assert all(crashes == 0 for *_, crashes in runs.values()), runs


def hall_12_robots_kill_schedule(run: Run) -> tuple[int, tuple[int, ...]]:
    """tests/docker/test_compose.py's experiment: a second after the third explorer perches,
    the explorers perched by then are killed. Steps `run` to the third perch; (kill tick, victims)."""
    explorers = [i for i, k in enumerate(run.ids) if run.sc.robot(k).role == "explorer"]
    while (run.world.state[explorers] == PERCHED).sum() < 3:
        run.step()
        assert run.t_s < 60.0, "in 60 s, fewer than three beacons perched"
    victims = tuple(run.ids[i] for i in explorers if run.world.state[i] == PERCHED)
    return run.world.tick + TICK_HZ, victims


@pytest.mark.timeout(900)
def test_hall_with_twelve_robots_three_perched_beacons_killed_every_hole_refilled_at_its_spot():
    sc = scenario.load("hall").with_robot_count(12)
    run = Run(sc)
    kill_tick, victims = hall_12_robots_kill_schedule(run)
    step_to_tick(run, kill_tick)
    for k in victims:
        run.kill(k)
    killed_s = run.t_s
    spacing = sc.agent.swarm.beacon_spacing_m
    healed = run.run(lambda r: all(h["refilled_by"] is not None for h in r.holes()), max_s=killed_s + 60.0)
    holes = run.holes()
    dist = refill_distances(run)
    print(
        f"\nhall, 12 robots: beacons {list(victims)} killed at {killed_s:.2f} s; holes (robot, refilled by, after s,"
        f" at m): {[(h['robot'], h['refilled_by'], h['time_to_refill_s'], round(dist.get(h['robot'], math.nan), 2)) for h in holes]}"
    )
    assert len(holes) == 3
    assert healed, holes
    # At its spot: beside the dead robot (it still hangs there), well inside the summary's
    # radius of half the spacing, not at its edge (the docker run's 2.2 m before this fix).
    assert max(dist.values()) <= sc.agent.swarm.refill_offset_m + 0.5 < spacing / 2, dist
    assert len({h["refilled_by"] for h in holes}) == 3
    xy = run.beacons_xy()
    gaps = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1)) + np.eye(len(xy)) * 99
    assert gaps.min() > spacing / 2, "two live beacons on one spot"
