"""What a role of the built-in controllers takes in and gives out each cycle: packets heard, one output.

The paper's controllers (agent/brain.py) are made of roles (a beacon, an explorer, their
swarm variants); each role is stepped with the decoded packets (`Heard`) and returns a
`RoleOutput`, which the controller turns into the API's `Command`.
"""

from __future__ import annotations

from dataclasses import dataclass, field

from swarmbed.agent import packets as pk
from swarmbed.agent.controller import Outgoing

__all__ = ["Heard", "Outgoing", "RoleOutput"]


@dataclass
class Heard:
    """One decoded packet."""

    sender_id: int
    medium: int
    tick_sent: int
    packet: pk.Packet


@dataclass
class RoleOutput:
    pitch_rad: float = 0.0
    roll_rad: float = 0.0
    yaw_rad: float = 0.0
    thrust_frac: float = 0.0
    flags: int = 0
    tx: list[Outgoing] = field(default_factory=list)
    mode: str = ""
    ref_beacon: int = -1
    waypoint_b: list[float] = field(default_factory=list)
    terms: dict[str, float] = field(default_factory=dict)
