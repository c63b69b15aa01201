"""A relay of hop counts: each robot learns how many IR hops it is from the source.

Copy this folder to start your own controller. Run it:

    swarmbed run examples/relay/relay.toml --controller-path examples/relay

The robot whose role is "base" is the source (count 0). Every `PERIOD_TICKS` each robot
broadcasts its count over IR (line of sight, IR range); a robot's count is one more than
the lowest it heard in the last `FORGET_TICKS`, so a gradient forms along the line and heals
when a robot goes silent. The counts go into the telemetry (`hops_fwd`, field "hops").
The robots stay on the floor: this is the radio side of a controller, in 10-byte packets.
"""

from __future__ import annotations

from collections.abc import Sequence

from swarmbed.agent.controller import BROADCAST, Command, Outgoing, Robot
from swarmbed.core import wire

TAG = b"R"  # this protocol's packets: b"R" + one byte of count (2 of the 10 bytes a packet may carry)
PERIOD_TICKS = 10
FORGET_TICKS = 50
UNKNOWN = 255


class Relay:
    def __init__(self, robot: Robot) -> None:
        self.id = robot.robot_id
        self.source = robot.role == "base"
        self.heard: dict[int, tuple[int, int]] = {}  # sender -> (its count, tick heard)

    def step(self, sense: wire.Sense, heard: Sequence[wire.RxPacket]) -> Command:
        for p in heard:
            if len(p.payload) == 2 and p.payload[:1] == TAG:
                self.heard[p.sender_id] = (p.payload[1], sense.tick)
        for k in [k for k, (_, t) in self.heard.items() if sense.tick - t > FORGET_TICKS]:
            del self.heard[k]
        if self.source:
            count = 0
        else:
            count = min((c for c, _ in self.heard.values()), default=UNKNOWN - 1) + 1
            count = min(count, UNKNOWN)
        cmd = Command(mode="source" if self.source else "relay")
        if (sense.tick + self.id) % PERIOD_TICKS == 0:  # spread over the period
            cmd.tx.append(Outgoing(wire.Medium.IR, BROADCAST, TAG + bytes([count])))
        cmd.hops = (count if count < UNKNOWN else -1, -1, -1)
        cmd.telemetry = {"hops": float(count if count < UNKNOWN else -1), "neighbours": float(len(self.heard))}
        return cmd
