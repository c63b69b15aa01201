"""The paper's beacon role (Sect. III-A): the base or a perched beacon, a static reference that answers explorers.

Motors off; it announces itself now and then (`BeaconHello`); to every explorer that asked
recently (`NavRequest`) and that it sees, it sends that explorer's bearing β in its own
frame and its navigation signal d^b (`NavInfo`, 10 bytes): the explorer's eq. 3 and its
waypoints. What it signals is a `NavSource`: the scenario's pre-programmed d^b
(`static_nav`), or the swarm's (agent/swarm_beacon_role.py).
"""

from __future__ import annotations

from collections.abc import Callable

from swarmbed.agent import packets as pk
from swarmbed.agent.role_io import Heard, Outgoing, RoleOutput
from swarmbed.core import wire
from swarmbed.core.agent_params import AgentParams

# A beacon's navigation signal: (d^b in its own frame, its NAV_PERCH / NAV_DOOR flags) or None.
NavSource = Callable[[wire.Sense], tuple[tuple[float, float, float], int] | None]


def static_nav(nav_m: tuple[float, float, float] | None, perch_margin_m: float) -> NavSource:
    """The pre-programmed d^b of the scenario; its tip is a perch point when it reaches the ceiling.

    The beacon knows how far its own top is from the ceiling (`Sense.ceiling_m`); a tip
    within `perch_margin_m` of that height puts the explorer's top at the ceiling.
    """

    def source(sense: wire.Sense) -> tuple[tuple[float, float, float], int] | None:
        if nav_m is None:
            return None
        return nav_m, pk.NAV_PERCH if nav_m[2] >= sense.ceiling_m - perch_margin_m else 0

    return source


class BeaconRole:
    """The base or a perched beacon: a static reference that answers explorers."""

    def __init__(self, robot_id: int, role: wire.Role, params: AgentParams, nav_source: NavSource):
        self.id = robot_id
        self.role = role
        self.p = params.navigation
        self.nav_source = nav_source
        self.requests: dict[int, int] = {}  # explorer id -> tick of its last request

    def step(self, sense: wire.Sense, heard: list[Heard]) -> RoleOutput:
        tick = sense.tick
        for h in heard:
            if isinstance(h.packet, pk.NavRequest):
                self.requests[h.sender_id] = tick
        out = RoleOutput(mode="beacon" if self.role == wire.Role.BEACON else "base")
        # spread the hellos of many beacons over the period
        if (tick + self.id) % self.p.hello_every_ticks == 0:
            out.tx.append(Outgoing(wire.Medium.RADIO, wire.BROADCAST, pk.BeaconHello(int(self.role)).encode()))
        for k in [k for k, t in self.requests.items() if tick - t > self.p.request_ttl_ticks]:
            del self.requests[k]
        if self.requests:
            nav = self.nav_source(sense)
            if nav is None:
                d, flags = (0.0, 0.0, 0.0), 0
            else:
                d, nav_flags = nav
                flags = pk.NAV_VALID | nav_flags
            seen = {det.emitter_id: det for det in sense.detections}
            for k in sorted(self.requests):
                det = seen.get(k)
                if det is not None:
                    info = pk.NavInfo(det.bearing_rad, d, flags)
                    out.tx.append(Outgoing(wire.Medium.RADIO, k, info.encode()))
            out.terms["answering"] = float(len(self.requests))
        return out
