"""The paper's algorithm as two built-in controllers on the controller API (agent/controller.py).

`SwarmController` ("swarm", the default) is the whole of the paper: the flight of Sect. III-A
and the swarm of Sect. III-B. `PaperController` ("paper") is the flight experiment alone: a
perched base with a pre-programmed navigation signal and an explorer that flies it.

Either is a `Brain`: the robot's current role, fed one sense frame and its packets per
cycle, one cycle being

  1. decode the packets heard (garbage is counted and dropped);
  2. step the role: a beacon (agent/beacon_role.py, agent/swarm_beacon_role.py) or an
     explorer (agent/explorer_role.py, agent/swarm_explorer_role.py);
  3. change role when the role says so: an explorer that perches becomes a beacon, a swarm
     beacon that lets go of the ceiling an explorer again;
  4. on telemetry cycles (`telemetry_every_ticks`): role, mode, reference, waypoint, every term.

Which role classes a brain uses is what it is given (`Roles`): composition, not subclasses.
Randomness (the loiter times) comes from one `numpy.random.Generator` seeded from the
robot's seed; time from the sense frames.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass
from typing import Protocol

import numpy as np

from swarmbed.agent import packets as pk
from swarmbed.agent.beacon_role import BeaconRole, static_nav
from swarmbed.agent.controller import Command, Robot
from swarmbed.agent.explorer_role import ExplorerRole
from swarmbed.agent.role_io import Heard, RoleOutput
from swarmbed.agent.swarm_beacon_role import SwarmBeaconRole
from swarmbed.agent.swarm_explorer_role import released, swarm_explorer
from swarmbed.core import wire

ROLE_OF = {"base": wire.Role.BASE, "beacon": wire.Role.BEACON, "explorer": wire.Role.EXPLORER}


class Role(Protocol):
    def step(self, sense: wire.Sense, heard: list[Heard]) -> RoleOutput: ...


@dataclass(frozen=True)
class Roles:
    """The role classes of a brain: who flies, who signals, and what a robot becomes."""

    explorer: Callable[[Robot, np.random.Generator], ExplorerRole]
    # a beacon (or the base) at the start; nav_m is its pre-programmed signal, if any
    beacon: Callable[[Robot, wire.Role], Role]
    # what an explorer that perched becomes
    perched: Callable[[Robot], Role]
    # the explorer of a beacon that let go of the ceiling (None: beacons never let go)
    released: Callable[[Robot, np.random.Generator, wire.Sense], ExplorerRole] | None = None


def _static_beacon(view: Robot, role: wire.Role) -> BeaconRole:
    margin_m = view.params.navigation.perch_ceiling_margin_m
    return BeaconRole(view.robot_id, role, view.params, static_nav(view.nav_m, margin_m))


def _swarm_or_static_beacon(view: Robot, role: wire.Role) -> Role:
    # a beacon whose scenario pre-programs its signal (the paper's experiment) keeps it
    if view.nav_m is not None:
        return _static_beacon(view, role)
    return SwarmBeaconRole(view.robot_id, role, view.params)


SWARM_ROLES = Roles(
    explorer=swarm_explorer,
    beacon=_swarm_or_static_beacon,
    perched=lambda view: SwarmBeaconRole(view.robot_id, wire.Role.BEACON, view.params),
    released=released,
)
PAPER_ROLES = Roles(
    explorer=ExplorerRole,
    beacon=_static_beacon,
    perched=lambda view: BeaconRole(view.robot_id, wire.Role.BEACON, view.params, static_nav(None, 0.0)),
)


class Brain:
    """One robot's controller made of roles (see the module's docstring)."""

    def __init__(self, view: Robot, roles: Roles = SWARM_ROLES):
        self.view = view
        self.id = view.robot_id
        self.params = view.params
        self.roles = roles
        self.rng = np.random.default_rng(view.seed)
        self.bad_packets = 0
        self.role = ROLE_OF[view.role]
        self.explorer: ExplorerRole | None = None
        self.beacon: Role | None = None
        if self.role == wire.Role.EXPLORER:
            self.explorer = roles.explorer(view, self.rng)
        else:
            self.beacon = roles.beacon(view, self.role)

    def _decode(self, rx: Sequence[wire.RxPacket]) -> list[Heard]:
        out = []
        for r in rx:
            try:
                out.append(Heard(r.sender_id, r.medium, r.tick_sent, pk.decode(r.payload)))
            except pk.PacketError:
                self.bad_packets += 1
        return out

    def step(self, sense: wire.Sense, heard: Sequence[wire.RxPacket]) -> Command:
        packets = self._decode(heard) if heard else []
        hops = (-1, -1, -1)
        if self.explorer is not None:
            out = self.explorer.step(sense, packets)
            if self.explorer.perched:
                # Perched: a beacon now, with a navigation signal of its own from the next tick.
                self.role = wire.Role.BEACON
                self.beacon = self.roles.perched(self.view)
                self.explorer = None
        else:
            assert self.beacon is not None
            out = self.beacon.step(sense, packets)
            if isinstance(self.beacon, SwarmBeaconRole):
                hops = self.beacon.hops()
                if self.beacon.released and self.roles.released is not None:
                    # Redeploying: it let go of the ceiling this tick; it flies as an explorer from the next.
                    self.role = wire.Role.EXPLORER
                    self.explorer = self.roles.released(self.view, self.rng, sense)
                    self.beacon = None
        role = self.role  # after a change: the telemetry says what it is from now on
        cmd = Command(out.pitch_rad, out.roll_rad, out.yaw_rad, out.thrust_frac, out.flags, out.tx)
        every = self.params.telemetry_every_ticks
        if every > 0 and sense.tick % every == 0:
            terms = dict(out.terms)
            terms["bad_packets"] = float(self.bad_packets)
            cmd.mode, cmd.telemetry, cmd.role = str(out.mode), terms, role
            cmd.ref_beacon, cmd.waypoint_b, cmd.hops = out.ref_beacon, out.waypoint_b, hops
        return cmd


class SwarmController(Brain):
    """The paper's swarm (Sect. III-A and III-B): the default controller, "swarm"."""

    def __init__(self, robot: Robot):
        super().__init__(robot, SWARM_ROLES)


class PaperController(Brain):
    """The paper's flight experiment (Sect. III-A) alone: pre-programmed beacons, plain explorers, "paper"."""

    def __init__(self, robot: Robot):
        super().__init__(robot, PAPER_ROLES)
