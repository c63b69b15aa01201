"""Long-range navigation (Sect. III-B, Fig. 4 top): hop-count gradients across the beacon network.

Every beacon broadcasts, over IR (line of sight, as the paper's relative positioning
sensor carries them), a small packet with four hop counts and a few flags. Each count is
a distance-vector estimate, "1 at the source, 1 + the smallest of my neighbours'
otherwise", which over the network is the hop distance to the nearest source (the paper:
equivalent to Dijkstra's algorithm):

- forwards (`fwd`): the source is the base beacon. Rising away from the base.
- reverse (`rev`): the sources are beacons at the network edge, with empty space around
  them. Followed downhill it leads an explorer to unexplored space. With no edge beacon
  left, the counts chase each other upwards ("count to infinity": they increment
  continuously, as the paper says) until they pass RH_MAX and stop propagating: the
  area is covered.
- demand (`demand`): the same sources as the reverse gradient, but carried on up to
  `fwd_max` rather than RH_MAX. Not in the paper: where the reverse count has stopped,
  it tells a beacon whether empty space remains anywhere in the network, and which way.
  Without it a fully covered network cannot tell "covered here, empty space far away"
  (worth redeploying) from "covered everywhere" (where redeploying would only take the
  network apart).
- event (`event`): the sources are beacons that see a target ("additional gradients can be
  created when a beacon observes an event", Sect. VI).

All counts are recomputed continuously from the neighbours heard within
`silent_neighbour_s`: a neighbour that falls silent (killed, frozen, out of radio) is
forgotten and the gradients re-form without it. A neighbour that announces it is leaving
(FLAG_LEAVING: it redeploys) is dropped at once. UNKNOWN (0) on the wire means "no
count": the paper's counts start at 1, so 0 is free, and a count past its limit is sent
as UNKNOWN, which is how propagation stops.

Pure: time arrives as the sense frame's simulated time; packets arrive decoded, as plain
values (`HopPacket`), with the sender id the radio emulator stamped (never a claim inside
the payload).
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass

from swarmbed.core.agent_params import SwarmParams

UNKNOWN = 0

# HopPacket.flags
FLAG_BASE = 1 << 0  # sent by the base beacon
FLAG_EDGE = 1 << 1  # the sender has empty space around it: a reverse-gradient source
FLAG_LEAVING = 1 << 2  # the sender is about to redeploy: forget it, its area is explored
FLAG_TARGET = 1 << 3  # the sender sees a target: an event-gradient source


@dataclass(frozen=True)
class HopPacket:
    """One beacon's hop counts, as plain values (agent/packets.py packs them into ≤ 10 bytes)."""

    sender_id: int
    fwd: int = UNKNOWN
    rev: int = UNKNOWN
    demand: int = UNKNOWN
    event: int = UNKNOWN
    flags: int = 0


@dataclass
class Neighbour:
    """The latest a beacon heard from one neighbour."""

    robot_id: int
    fwd: int
    rev: int
    demand: int
    event: int
    flags: int
    heard_s: float


class NeighbourTable:
    """Beacons heard recently, by id; explorers keep one too, to follow the gradients."""

    def __init__(self, own_id: int, silent_s: float):
        self.own_id = own_id
        self.silent_s = silent_s
        self.by_id: dict[int, Neighbour] = {}
        self._departed: list[int] = []
        self._leaving: set[int] = set()

    def hear(self, packet: HopPacket, now_s: float) -> None:
        k = packet.sender_id
        if k == self.own_id:
            return
        if packet.flags & FLAG_LEAVING:
            # Repeated notices keep it out; a normal packet later (perched elsewhere) brings it back.
            if self.by_id.pop(k, None) is not None or k not in self._leaving:
                self._departed.append(k)
            self._leaving.add(k)
            return
        self._leaving.discard(k)
        self.by_id[k] = Neighbour(k, packet.fwd, packet.rev, packet.demand, packet.event, packet.flags, now_s)

    def forget_silent(self, now_s: float) -> list[int]:
        """Drop every neighbour not heard for longer than `silent_s`; their ids, sorted."""
        gone = sorted(k for k, n in self.by_id.items() if now_s - n.heard_s > self.silent_s)
        for k in gone:
            del self.by_id[k]
        return gone

    def drain_departed(self) -> list[int]:
        """Neighbours that announced they are leaving since the last call, in the order heard."""
        out, self._departed = self._departed, []
        return out

    def fresh(self) -> list[Neighbour]:
        """The neighbours still remembered, by id (deterministic order)."""
        return [self.by_id[k] for k in sorted(self.by_id)]


def downhill(values: Iterable[int], limit: int) -> int:
    """1 + the smallest known value, or UNKNOWN when none is known or the result passes `limit`."""
    known = [v for v in values if UNKNOWN < v <= limit]
    if not known:
        return UNKNOWN
    v = 1 + min(known)
    return v if v <= limit else UNKNOWN


class HopCounts:
    """One beacon's gradients; `update` once per hop period, `hear` for every packet."""

    def __init__(self, robot_id: int, params: SwarmParams, is_base: bool = False):
        self.robot_id = robot_id
        self.params = params
        self.is_base = is_base
        self.neighbours = NeighbourTable(robot_id, params.silent_neighbour_s)
        self.fwd = 1 if is_base else UNKNOWN
        self.rev = UNKNOWN
        self.demand = UNKNOWN
        self.event = UNKNOWN
        self.flags = FLAG_BASE if is_base else 0

    def hear(self, packet: HopPacket, now_s: float) -> None:
        self.neighbours.hear(packet, now_s)

    def update(self, now_s: float, *, edge: bool, event_source: bool = False, leaving: bool = False) -> HopPacket:
        """Recompute the counts from the neighbours heard recently; the packet to broadcast."""
        self.neighbours.forget_silent(now_s)
        heard = self.neighbours.fresh()
        p = self.params
        self.fwd = 1 if self.is_base else downhill((n.fwd for n in heard), p.fwd_max)
        self.rev = 1 if edge else downhill((n.rev for n in heard), p.rh_max)
        self.demand = 1 if edge else downhill((n.demand for n in heard), p.fwd_max)
        self.event = 1 if event_source else downhill((n.event for n in heard), p.fwd_max)
        self.flags = (
            (FLAG_BASE if self.is_base else 0)
            | (FLAG_EDGE if edge else 0)
            | (FLAG_TARGET if event_source else 0)
            | (FLAG_LEAVING if leaving else 0)
        )
        return self.packet()

    def packet(self) -> HopPacket:
        return HopPacket(self.robot_id, self.fwd, self.rev, self.demand, self.event, self.flags)

    def is_tip(self) -> bool:
        """No neighbour depends on this beacon for its way to the base.

        A neighbour's forward count comes from a neighbour of its own with one hop less, so
        only neighbours with a higher forward count can depend on this beacon. When its
        forward count is the highest around, it can leave without cutting anyone off. A
        neighbour without a forward count yet (it has just perched) is about to take one
        from here, so it counts as dependent.
        """
        if self.is_base or self.fwd == UNKNOWN:
            return False
        return all(UNKNOWN < n.fwd <= self.fwd for n in self.neighbours.fresh())
