"""The swarm behaviour on the shipped floors, in-process (and how it heals).

`Run` (tests/scenarios/swarm_run.py) steps the World, the Brains and the radio Channel
in one process, in the data flow of a distributed lockstep run, and can kill a robot
mid-run as the `kill` fault does. Coverage is the report's: free floor in line of sight
within the scenario's radius of a perched beacon or the base, sampled every second
(`seen` accumulates it).

The numbers each test prints (time to coverage, lattice score, redeployments, area seen,
detection time) are the ones the issue asks to report.
"""

from __future__ import annotations

import math

import numpy as np
import pytest
from swarm_run import PERCHED, Run, with_swarm

from swarmbed.core import scenario
from swarmbed.core.scenario import Room, Target
from swarmbed.tools.coverage import lattice_score


@pytest.mark.timeout(600)
def test_office_reaches_90_percent_coverage_with_20_robots():
    sc = scenario.load("office")
    assert len(sc.robot_ids) == 20
    run = Run(sc)
    reached = run.run(lambda r: r.coverage_now >= 0.9, max_s=sc.duration_s)
    print(
        f"\noffice: coverage {run.coverage_now:.3f} at {run.t_s:.0f} s, {run.count('perched')} beacons placed,"
        f" {run.count('crash')} crashes"
    )
    assert reached, f"coverage only {run.coverage_now:.3f} after {run.t_s:.0f} s"
    xy = run.beacons_xy()
    gaps = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1)) + np.eye(len(xy)) * 99
    assert gaps.min() > 1.5, "two beacons on one spot"
    assert run.count("crash") <= 1


HALL_12 = """
[room]
polygons = [[[0.0, 0.0], [12.0, 0.0], [12.0, 12.0], [0.0, 12.0]]]
"""


def hall_12() -> scenario.Scenario:
    """The shipped hall's swarm in a 12 m x 12 m hall: a 3 x 3 lattice, two explorers to spare,
    launched 6 s apart (the shipped hall: 10 s) to keep the test short."""
    sc = with_swarm(scenario.load("hall").with_robot_count(11), launch_interval_s=6.0)
    room = scenario.loads(HALL_12).room
    return sc.replace(
        room=Room(ceiling_z_m=sc.room.ceiling_z_m, polygons=room.polygons),
        targets=(Target(10.5, 9.5, 0.0, "far corner"),),
    )


@pytest.mark.timeout(600)
def test_open_hall_forms_a_square_lattice_sees_a_target_and_heals_a_killed_beacon():
    sc = hall_12()
    run = Run(sc)
    spacing = sc.agent.swarm.beacon_spacing_m
    full = run.run(lambda r: len(r.beacons_xy()) >= 9 and r.explorers_done(), max_s=200.0)
    xy = run.beacons_xy()
    score = lattice_score(xy)
    seen = [e for e in run.events if e.kind == "target_seen"]
    print(
        f"\nhall 12 m: {len(xy)} beacons at {run.t_s:.0f} s, coverage {run.coverage_now:.3f}, lattice psi4"
        f" {score.psi4:.3f} spacing {score.spacing_m:.2f} m cv {score.spacing_cv:.3f} score {score.score:.3f};"
        f" target first seen at {seen[0].sim_time_s if seen else None} s"
    )
    assert full, f"only {len(xy)} beacons after {run.t_s:.0f} s"
    assert score.psi4 > 0.9 and score.score > 0.75, score
    assert score.spacing_m == pytest.approx(spacing, rel=0.15)
    # On the lattice anchored at the base: every beacon near a multiple of the spacing.
    off = (xy - xy[0]) / spacing
    assert np.abs(off - np.round(off)).max() < 0.2
    assert run.coverage_now > 0.95
    # The target in the far corner: seen once, by a beacon perched near it, while exploring.
    assert len(seen) == 1 and 0.0 < seen[0].sim_time_s < run.t_s
    finder = seen[0].robots[0]
    assert run.world.state[run.ids.index(finder)] == PERCHED
    # Kill the beacon in the middle of the lattice: its neighbours notice the silence, the
    # gradients re-form around the hole, and a spare explorer refills it. The dead robot
    # still hangs there (a killed robot stays where it is perched), so the new one perches
    # beside it: refilled means within half the spacing, the summary's `holes_refilled`.
    centre = xy[0] + spacing
    victim = min(
        (k for k in run.ids if run.world.state[run.ids.index(k)] == PERCHED),
        key=lambda k: math.dist(run.world.s.xy_m[run.ids.index(k)], centre),
    )
    hole = run.world.s.xy_m[run.ids.index(victim)].copy()
    killed_at = run.t_s
    run.kill(victim)

    def refilled(r):
        st = r.world.state
        return any(st[i] == PERCHED and math.dist(r.world.s.xy_m[i], hole) < spacing / 2 for i in range(len(r.ids)))

    healed = run.run(refilled, max_s=killed_at + 60.0)
    print(f"hall 12 m: beacon {victim} killed at {killed_at:.0f} s, hole refilled after {run.t_s - killed_at:.0f} s")
    assert healed, "the hole was not refilled"
    assert len(run.beacons_xy()) == 9  # eight beacons and the base again
    assert lattice_score(run.beacons_xy()).psi4 > 0.8


@pytest.mark.timeout(900)
def test_too_few_robots_redeploy_and_see_more_than_without_redeployment():
    sc = scenario.load("office_few")
    assert len(sc.robot_ids) == 8
    fixed = Run(with_swarm(sc, redeploy=False))
    fixed.run(lambda r: r.t_s > 60 and r.explorers_done(), max_s=sc.duration_s)
    assert fixed.count("released") == 0
    baseline = fixed.cover.seen_fraction
    moving = Run(sc)
    better = moving.run(lambda r: r.cover.seen_fraction > baseline + 0.1, max_s=sc.duration_s)
    print(
        f"\noffice_few: area seen {baseline:.3f} without redeployment (settled at {fixed.t_s:.0f} s);"
        f" {moving.cover.seen_fraction:.3f} with it at {moving.t_s:.0f} s, {moving.count('released')} redeployments,"
        f" coverage now {moving.coverage_now:.3f}"
    )
    assert moving.count("released") > 0
    assert better, f"area seen {moving.cover.seen_fraction:.3f}, not above {baseline:.3f} + 0.1"
    assert moving.count("crash") == 0
