"""The in-process baseline: the same pure core as a distributed run, stepped in one process.

`Lockstep(scenario)` builds the `World` (swarmbed/world/world.py), one controller per robot
(each robot's `[agent] controller`, loaded and checked by agent/runner.py as an agent
process does; `controller=` overrides it for every robot) and the radio `Channel` (swarmbed/radio/channel.py); its `step()` steps
them one tick with no messaging at all, in exactly the data flow of a lockstep run:

  tick n:
    1. every robot's sense frame n and the radio packets due at n;
    2. every brain's step: a command and the packets it sends during n;
    3. the commands go to the world; the packets to the channel, which gates them with
       the positions of tick n and holds them for delivery at n + 1 (what the radio
       emulator does when the world's barrier of tick n reaches it);
    4. the world advances to n + 1.

So the same scenario and seed give the same truth digest as the distributed lockstep
run. `Lockstep` is that tick and nothing else, for every in-process harness (the scenario
tests' `Run` adds kills to it, unit tests step it with their own checks in between);
`run_inprocess(scenario)` steps it for a whole run and records the truth, and the time it
takes is the floor the distributed design is measured against: `timing` splits
it per component in µs per robot-tick.

Faults of the scenario are not applied here (the launcher and the servers own them).
"""

from __future__ import annotations

import time
from dataclasses import dataclass, field

import numpy as np

from swarmbed.agent.runner import Decision, Runner
from swarmbed.core import wire
from swarmbed.core.scenario import TICK_S, Scenario, agent_view
from swarmbed.radio.channel import Channel
from swarmbed.world.world import World


@dataclass
class InprocessResult:
    ids: tuple[int, ...]  # robots by column, ascending id
    t_s: np.ndarray  # (T,) simulated time of each truth frame, from tick 0
    xyz_m: np.ndarray  # (T, N, 3) world frame; z is the bottom of the airframe
    yaw_rad: np.ndarray  # (T, N)
    state: np.ndarray  # (T, N) wire.RobotState
    events: list[wire.Event]
    digest: str  # the world's sha256 over every truth frame
    ticks: int  # control ticks stepped
    timing_us_per_robot_tick: dict[str, float]  # "world", "radio", "brains", "total"
    wall_s: float
    radio_counters: dict[str, int]
    world_counters: dict[str, int]
    telemetry: dict[int, list[wire.Telemetry]] = field(default_factory=dict)  # only with keep_telemetry

    def column(self, k: int) -> int:
        return self.ids.index(k)

    def trajectory(self, k: int) -> dict[str, np.ndarray]:
        """Robot k's truth as arrays: t_s, x_m, y_m, z_m, yaw_rad, state."""
        c = self.column(k)
        return {
            "t_s": self.t_s,
            "x_m": self.xyz_m[:, c, 0],
            "y_m": self.xyz_m[:, c, 1],
            "z_m": self.xyz_m[:, c, 2],
            "yaw_rad": self.yaw_rad[:, c],
            "state": self.state[:, c],
        }


@dataclass(frozen=True)
class Tick:
    """What one lockstep tick did, per robot: what went into its brain and what came out."""

    tick: int  # the tick stepped; the world is at tick + 1 now
    senses: dict[int, wire.Sense]  # every robot's sense frame of the tick
    decisions: dict[int, Decision]  # every brain stepped (a DEAD robot's is not)
    cmds: dict[int, wire.Cmd]  # what the world was given, from those decisions
    sent: list[tuple[int, wire.Tx]]  # (sender, packet) as submitted to the channel
    events: list[wire.Event]  # the world's events of the step


_GONE = (int(wire.RobotState.DEAD), int(wire.RobotState.CRASHED))  # deaf to the radio
_DEAD = int(wire.RobotState.DEAD)  # a plain int: comparing with the IntEnum goes through enum's machinery
_NOTHING: list[wire.RxPacket] = []  # no packets due (never mutated: the brain only reads it)


class Lockstep:
    """The world, one brain per robot and the radio channel, stepped as a lockstep run steps them."""

    def __init__(self, scenario: Scenario, controller: str | None = None):
        self.world = World(scenario)
        self.ids = self.world.ids
        self.brains = {k: Runner(agent_view(scenario, k), controller) for k in self.ids}
        self.channel = Channel(scenario.radio, scenario.room.segments, scenario.seed, robot_ids=self.ids)
        # The packets due at the next tick, per receiver: a harness may edit them (silence a robot, say).
        self.rx_due: dict[int, list[wire.RxPacket]] = {}
        self.events: list[wire.Event] = []
        self.elapsed_s = {"world": 0.0, "radio": 0.0, "brains": 0.0}  # perf_counter seconds in each part

    def step(self) -> Tick:
        """Tick n, steps 1 to 4 of the module's docstring."""
        w = self.world
        tick = w.tick
        c0 = time.perf_counter()
        senses = w.sense_all()
        c1 = time.perf_counter()
        decisions: dict[int, Decision] = {}
        cmds: dict[int, wire.Cmd] = {}
        sent: list[tuple[int, wire.Tx]] = []
        rx_due, brains = self.rx_due, self.brains
        for k, state in zip(self.ids, w.state.tolist(), strict=True):
            if state == _DEAD:
                continue  # its process is gone: no brain, no command, no radio
            d = decisions[k] = brains[k].step(senses[k], rx_due.get(k, _NOTHING))
            cmd = cmds[k] = wire.Cmd(k, tick, d.pitch_rad, d.roll_rad, d.yaw_rad, d.thrust_frac, d.flags, len(d.tx))
            w.apply(k, cmd)
            if d.tx:
                sent += [(k, wire.Tx(tick, int(o.medium), o.dest, o.payload)) for o in d.tx]
        c2 = time.perf_counter()
        for k, tx in sent:
            self.channel.submit(k, tx, tick)
        pos_ids, xyz = w.positions()
        alive = {k for k, st in zip(self.ids, w.state.tolist(), strict=True) if st not in _GONE}
        self.rx_due = self.channel.deliver(tick + 1, pos_ids, xyz, alive)
        self.channel.drain_drops()  # the drop log is the radio emulator's to publish; nobody reads it here
        c3 = time.perf_counter()
        w.step()
        events = w.drain_events()
        self.events += events
        c4 = time.perf_counter()
        self.elapsed_s["world"] += (c1 - c0) + (c4 - c3)
        self.elapsed_s["brains"] += c2 - c1
        self.elapsed_s["radio"] += c3 - c2
        return Tick(tick, senses, decisions, cmds, sent, events)


_DONE = (int(wire.RobotState.PERCHED), int(wire.RobotState.CRASHED), int(wire.RobotState.DEAD))


def _settled(state: np.ndarray, explorers: np.ndarray) -> bool:
    """Every explorer is done: perched, crashed or dead."""
    return bool(np.isin(state[explorers], _DONE).all())


def run_inprocess(
    scenario: Scenario,
    ticks: int | None = None,
    progress: bool = False,
    *,
    until_settled: bool = False,
    keep_telemetry: bool = False,
    controller: str | None = None,
) -> InprocessResult:
    """Step `scenario` for `ticks` control ticks (default: its duration) in this process.

    until_settled: stop early once every explorer is perched, crashed or dead.
    keep_telemetry: keep every brain's telemetry frames (memory grows with N × ticks).
    controller: every robot's controller instead of the scenario's ("module:Class" or a built-in's name).
    """
    ticks = scenario.ticks if ticks is None else int(ticks)
    sim = Lockstep(scenario, controller)
    world, ids = sim.world, sim.ids
    explorers = np.array([i for i, k in enumerate(ids) if scenario.robot(k).role == "explorer"], dtype=np.intp)

    frames_xyz = np.empty((ticks + 1, len(ids), 3))
    frames_yaw = np.empty((ticks + 1, len(ids)))
    frames_state = np.empty((ticks + 1, len(ids)), dtype=np.int8)
    telemetry: dict[int, list[wire.Telemetry]] = {k: [] for k in ids} if keep_telemetry else {}

    def record(row: int) -> None:
        _ids, xyz = world.positions()
        frames_xyz[row] = xyz
        frames_yaw[row] = world.s.yaw_rad
        frames_state[row] = world.state

    bar = None
    if progress:
        from tqdm import tqdm

        bar = tqdm(total=ticks, unit="tick", desc=scenario.name)

    wall0 = time.perf_counter()
    record(0)
    n = 0
    while n < ticks:
        done = sim.step()
        if keep_telemetry:
            for k, d in done.decisions.items():
                if d.telemetry is not None:
                    telemetry[k].append(d.telemetry)
        n += 1
        record(n)
        if bar is not None:
            bar.update(1)
        if until_settled and len(explorers) and _settled(world.state, explorers):
            break
    wall = time.perf_counter() - wall0
    if bar is not None:
        bar.close()

    robot_ticks = max(n * len(ids), 1)
    timing = {part: s / robot_ticks * 1e6 for part, s in sim.elapsed_s.items()}
    timing["total"] = sum(sim.elapsed_s.values()) / robot_ticks * 1e6
    return InprocessResult(
        ids=ids,
        t_s=np.arange(n + 1) * TICK_S,
        xyz_m=frames_xyz[: n + 1].copy(),
        yaw_rad=frames_yaw[: n + 1].copy(),
        state=frames_state[: n + 1].copy(),
        events=sim.events,
        digest=world.digest(),
        ticks=n,
        timing_us_per_robot_tick=timing,
        wall_s=wall,
        radio_counters=dict(sim.channel.counters),
        world_counters=dict(world.counters),
        telemetry=telemetry,
    )
