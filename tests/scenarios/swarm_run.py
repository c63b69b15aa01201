"""`Run`: one swarm scenario stepped in-process, with the scenario's kills applied at their tick.

The same pure core and the same data flow as a distributed lockstep run: `Run` is
`swarmbed.tools.inprocess.Lockstep` (every robot's sense frame and the packets due at tick n,
every brain's step, the packets gated by the radio channel for delivery at n + 1, the
world steps) with the hooks the scenario tests need: stop as soon as the answer is
known, and kill a robot mid-run (`World.remove`, its brain no longer stepped,
its radio silent) as the `kill` fault does — by hand (`kill`) or from the scenario's
`[[faults]]` schedule (`swarmbed.core.faults.schedule`: the world server takes a scheduled
kill's robot out at exactly its tick, before that tick's sense frames, and so does this).

Coverage is the report's: free floor in line of sight within the scenario's radius of a
perched beacon or the base (`swarmbed.tools.summary.judge`: a killed beacon is DEAD, not
perched, and counts no more), sampled every second (`seen` accumulates it). Holes and
refills are the summary's too (`swarmbed.tools.summary.refilled`): a hole is a robot lost while
perched, refilled by the first perch within half the beacon spacing after the loss.
"""

from __future__ import annotations

import dataclasses

import numpy as np

from swarmbed.core import faults, scenario, wire
from swarmbed.core.scenario import TICK_HZ
from swarmbed.tools import summary
from swarmbed.tools.coverage import CoverageMap
from swarmbed.tools.inprocess import Lockstep, Tick

PERCHED = int(wire.RobotState.PERCHED)
DEAD = int(wire.RobotState.DEAD)
FLYING = int(wire.RobotState.FLYING)


class Run(Lockstep):
    """The lockstep tick of run_inprocess, with kills, coverage and the holes they leave."""

    def __init__(self, sc: scenario.Scenario):
        super().__init__(sc)
        self.sc = sc
        self.cover = CoverageMap(sc.room, sc.success.coverage_radius_m)
        self.base = self.ids.index(sc.base.id)
        self.coverage_now = 0.0
        unsupported = {p.kind for p in faults.schedule(sc)} - {"kill"}
        if unsupported:
            raise ValueError(f"{sc.name}: Run applies only kill faults, not {sorted(unsupported)}")
        self.plan = faults.schedule(sc, ("kill",))
        self.lost: list[dict] = []  # (robot, tick, time, state and place when it was lost)

    @property
    def t_s(self) -> float:
        return self.world.sim_time_s

    def step(self) -> Tick:
        """A scheduled kill's robot goes at its tick, before that tick's sense frames; then the tick."""
        while self.plan and self.plan[0].tick <= self.world.tick:
            for k in self.plan.pop(0).robots:
                self.kill(k)
        return super().step()

    def beacons_xy(self) -> np.ndarray:
        on = self.world.state == PERCHED
        on[self.base] = True
        return self.world.s.xy_m[on].copy()

    def run(self, until, max_s: float) -> bool:
        """Step until `until(self)` holds (checked every simulated second, after the coverage) or max_s."""
        while self.t_s < max_s:
            for _ in range(TICK_HZ):
                self.step()
            self.coverage_now = self.cover.update(self.beacons_xy())
            if until(self):
                return True
        return False

    def kill(self, k: int) -> None:
        i = self.ids.index(k)
        st = int(self.world.state[i])
        if st == DEAD:
            return
        x, y = self.world.s.xy_m[i]
        self.lost.append(
            {
                "robot": k,
                "tick": self.world.tick,
                "lost_s": round(self.t_s, 3),
                "state": st,
                "x_m": round(float(x), 3),
                "y_m": round(float(y), 3),
            }
        )
        self.world.remove(k, "killed")

    def count(self, kind: str) -> int:
        return sum(e.kind == kind for e in self.events)

    def explorers_done(self) -> bool:
        """Nobody flying: every explorer perched, or landed waiting for work."""
        return not (self.world.state == FLYING).any()

    def holes(self) -> list[dict]:
        """The summary's holes (robots lost while perched, or the base) with their refills so far."""
        holes = [
            {k: h[k] for k in ("robot", "lost_s", "x_m", "y_m")}
            for h in self.lost
            if h["state"] == PERCHED or h["robot"] == self.sc.base.id
        ]
        perches = [
            (e.sim_time_s, e.robots[0], float(e.detail["x_m"]), float(e.detail["y_m"]))
            for e in self.events
            if e.kind == "perched" and e.robots and "x_m" in e.detail
        ]
        return summary.refilled(holes, perches, self.sc.agent.swarm.beacon_spacing_m / 2)


def with_swarm(sc: scenario.Scenario, **changes) -> scenario.Scenario:
    return sc.replace(agent=dataclasses.replace(sc.agent, swarm=dataclasses.replace(sc.agent.swarm, **changes)))
