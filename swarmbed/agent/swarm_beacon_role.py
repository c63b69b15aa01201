"""The swarm's beacon role (Sect. III-B): a perched beacon or the base, driven by agent/swarm.py.

`SwarmBeaconRole` is a perched beacon (or the base) that runs `BeaconLogic` every tick:

  1. the `HopCounts` packets it heard (over `ir`, sender ids as the radio stamped them)
     go into its neighbour table; its sense frame labels its surroundings;
  2. every hop period it broadcasts its own hop counts over `ir` (line of sight, like the
     paper's IR sensor carries them);
  3. it answers explorers as a `BeaconRole` does (β and d^b in a `NavInfo`), with d^b the
     swarm's navigation signal: the expansion spot (perch there), the neighbour downhill
     on the reverse or demand gradient (fly on), or nothing (hold). A spot goes to one
     explorer at a time (the nearest that asks; the others hear "no signal" and wait),
     and a spot an explorer reports taken (`SpotTaken`: a beacon hangs there that this
     one cannot see) is given up;
  4. when `BeaconLogic` says redeploy, it lets go of the ceiling with its motors at hover
     thrust (`released`), and the brain turns it into an explorer.

A beacon that sees a target (`Sense.targets`) is a source of the event gradient.


Pure: no middleware, time from the sense frames.
"""

from __future__ import annotations

import math

from swarmbed.agent import packets as pk
from swarmbed.agent.beacon_role import BeaconRole
from swarmbed.agent.hop_counts import UNKNOWN, HopPacket
from swarmbed.agent.role_io import Heard, Outgoing, RoleOutput
from swarmbed.agent.swarm import BeaconLogic, BeaconOutput
from swarmbed.core import wire
from swarmbed.core.agent_params import AgentParams

ASSIGNMENT_S = 20.0  # an explorer that has not perched on its spot this long makes way for another
VANISHED_S = 5.0  # an explorer sent through a door, out of sight this long and not perched: lost there
HOVER_THRUST = 1.0  # thrust fraction at the release tick: the altitude controller takes over the next one


def hop_packets(heard: list[Heard]) -> list[HopPacket]:
    """The hop-count packets among those heard, as `HopPacket`s with the radio's sender id."""
    out = []
    for h in heard:
        p = h.packet
        if isinstance(p, pk.HopCounts):
            out.append(HopPacket(h.sender_id, p.fwd, p.rev, p.demand, p.event, p.flags))
    return out


def telemetry_count(v: int) -> int:
    """A hop count for telemetry: -1 when unknown."""
    return -1 if v == UNKNOWN else int(v)


class SwarmBeaconRole:
    """A perched beacon or the base running the swarm behaviour; `BeaconRole` answers the explorers."""

    def __init__(self, robot_id: int, role: wire.Role, params: AgentParams):
        self.id = robot_id
        self.role = role
        self.params = params
        self.logic = BeaconLogic(
            robot_id, params.swarm, is_base=role == wire.Role.BASE, cruise_m=params.altitude.cruise_m
        )
        self.answers = BeaconRole(robot_id, role, params, lambda sense: self.logic.nav.as_nav())
        self.last: BeaconOutput | None = None
        self.released = False  # it let go of the ceiling this tick: the brain makes it an explorer
        self.assignee = -1  # the explorer the expansion spot is for now, or -1
        self.assigned_s = 0.0
        self.passed_over: dict[int, float] = {}  # explorers whose assignment ran out, and when
        self.through_door: tuple[int, float, float] | None = None  # (explorer, last seen, spot direction)

    def step(self, sense: wire.Sense, heard: list[Heard]) -> RoleOutput:
        perched_or_base = self.role == wire.Role.BASE or bool(sense.flags & wire.FLAG_PERCHED)
        for h in heard:
            if isinstance(h.packet, pk.SpotTaken):
                self.logic.note_spot_taken(h.packet.direction_rad, sense.sim_time_s)
        s = self.logic.step(sense, hop_packets(heard), target_seen=perched_or_base and bool(sense.targets))
        self.last = s
        out = self.answers.step(sense, heard)  # its NavInfo carries this tick's d^b
        self._lost_through_door(sense)
        self._one_explorer_per_spot(sense, s, out)
        if s.hop is not None:
            packet = pk.HopCounts(s.hop.fwd, s.hop.rev, s.hop.event, s.hop.flags, demand=s.hop.demand)
            out.tx.append(Outgoing(wire.Medium.IR, wire.BROADCAST, packet.encode()))
        out.mode = s.mode
        out.terms.update(
            {
                "nav_kind": {"expand": 1.0, "pass": 2.0}.get(s.nav.kind, 0.0),
                "nav_via": float(s.nav.via_id),
                "nav_dir_rad": math.nan if s.nav.direction_rad is None else s.nav.direction_rad,
                "hops_demand": float(telemetry_count(s.demand)),
                "neighbours": float(len(self.logic.hops.neighbours.by_id)),
                "holes": float(len(self.logic.holes)),
            }
        )
        if s.redeploy and sense.flags & wire.FLAG_PERCHED:
            out.flags = wire.CMD_MOTORS_ON | wire.CMD_RELEASE
            out.thrust_frac = HOVER_THRUST
            self.released = True
        return out

    def _one_explorer_per_spot(self, sense: wire.Sense, s: BeaconOutput, out: RoleOutput) -> None:
        """The spot goes to one explorer at a time: the others hear "no signal" and wait.

        Several explorers sent to one spot jam there (they keep each other off it); the one
        this beacon sees nearest keeps the spot until it stops asking (it perched, or went
        elsewhere), then the next one gets the beacon's next signal.
        """
        now = sense.sim_time_s
        if not s.nav.perch:
            self.assignee = -1
            return
        asking = self.answers.requests
        if self.assignee >= 0 and now - self.assigned_s > ASSIGNMENT_S:
            self.passed_over[self.assignee] = now  # it had its chance: the others go first for a while
            self.assignee = -1
        if self.assignee not in asking:
            sent_through = self.logic.through_gap and not self.logic.door_front
            if self.assignee >= 0 and sent_through and s.nav.direction_rad is not None:
                self.through_door = (self.assignee, now, s.nav.direction_rad)
            ranges = {
                d.emitter_id: d.range_m
                for d in sense.detections
                if d.emitter_id in asking and now - self.passed_over.get(d.emitter_id, -math.inf) > ASSIGNMENT_S
            }
            self.assignee = min(ranges, key=lambda k: (ranges[k], k)) if ranges else -1
            self.assigned_s = now
        out.terms["assignee"] = float(self.assignee)
        for i, o in enumerate(out.tx):
            if o.dest != self.assignee and o.dest != wire.BROADCAST and o.payload[0] == pk.NavInfo.TYPE:
                info = pk.decode(o.payload)
                assert isinstance(info, pk.NavInfo)
                out.tx[i] = Outgoing(o.medium, o.dest, pk.NavInfo(info.beta_rad, (0.0, 0.0, 0.0), 0).encode())

    def _lost_through_door(self, sense: wire.Sense) -> None:
        """The explorer last sent through a door stopped asking: perched, or lost behind it?

        Perched, it is heard as a neighbour soon. Lost (it lost sight of this beacon in the
        doorway, held, and landed in the room: floor 14 lost eight explorers one after
        another that way), it is neither heard nor seen: after VANISHED_S that door's spot
        closes for `spot_retry_s`, and the beacon offers its next spot, if any. Ours, beyond
        the paper.
        """
        if self.through_door is None:
            return
        k, seen_s, direction = self.through_door
        now = sense.sim_time_s
        if k in self.logic.hops.neighbours.by_id or k in self.answers.requests:
            self.through_door = None  # perched (or asking again): not lost
        elif any(d.emitter_id == k for d in sense.detections):
            self.through_door = (k, now, direction)
        elif now - seen_s > VANISHED_S:
            self.through_door = None
            self.logic.close_door(direction, now)

    def hops(self) -> tuple[int, int, int]:
        """(forwards, reverse, event) for telemetry, -1 unknown."""
        h = self.logic.hops
        return telemetry_count(h.fwd), telemetry_count(h.rev), telemetry_count(h.event)
