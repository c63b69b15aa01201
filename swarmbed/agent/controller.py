"""The controller API: what a robot's own algorithm sees each control cycle, and what it returns.

A controller is a class. It is constructed once per robot with what that robot knows about
itself (`Robot`: its id, role, start state, parameters and seed) and called once per 50 Hz
control cycle with the robot's sense frame and the packets it heard since the last cycle:

    class MyController:
        def __init__(self, robot: Robot) -> None: ...
        def step(self, sense: wire.Sense, heard: Sequence[wire.RxPacket]) -> Command: ...

It returns a `Command`: relative pitch, roll and yaw and a collective thrust (the frames and
units of `wire.Cmd`), the packets to send (`Outgoing`, at most `MAX_PAYLOAD_BYTES` each), and
optionally the fields to log (`telemetry`, with a `mode` name). Nothing else: it never sees
the room, the truth or another robot's topics, and it never touches Zenoh, the clock or the
process. The shell around it (agent/runner.py) owns those, checks every command, and flies
the fail-safe when a controller raises, hangs or returns garbage.

Controllers are named `"package.module:ClassName"`, found on `sys.path` and in the folders of
`SWARMBED_CONTROLLER_PATH`; the built-ins have short names (`BUILTINS`). docs/controllers.md
is the user's page.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol, runtime_checkable

from swarmbed.core import wire
from swarmbed.core.scenario import AgentView

# What a robot knows about itself before it senses anything (id, role, start state, its
# pre-programmed navigation signal, the [agent] parameters, its own seed, its launch slot).
Robot = AgentView

MAX_PAYLOAD_BYTES = 10  # one radio or IR packet, as the paper's hardware carries
BROADCAST = wire.BROADCAST  # `Outgoing.dest` for every robot in range

# The built-in controllers by short name. "" (nothing set) is today's default: "swarm".
BUILTINS = {
    "swarm": "swarmbed.agent.brain:SwarmController",
    "paper": "swarmbed.agent.brain:PaperController",
}
DEFAULT = "swarm"


@dataclass(frozen=True)
class Outgoing:
    """One packet to send this cycle: over the radio or the IR link, to one robot or all."""

    medium: wire.Medium
    dest: int  # BROADCAST or a robot id
    payload: bytes  # at most MAX_PAYLOAD_BYTES


@dataclass
class Command:
    """A controller's answer to one sense frame.

    Attitude is relative to the robot's own body (the stabiliser closes it): pitch_rad > 0
    accelerates forwards (+x body), roll_rad > 0 to the right (-y body), yaw_rad > 0 turns
    clockwise; thrust_frac 1.0 is the hover thrust. flags: `wire.CMD_MOTORS_ON` (off: the
    motors stop), `wire.CMD_RELEASE` (let go of the ceiling this tick).
    """

    pitch_rad: float = 0.0
    roll_rad: float = 0.0
    yaw_rad: float = 0.0
    thrust_frac: float = 0.0
    flags: int = 0
    tx: list[Outgoing] = field(default_factory=list)
    # What the recorder logs (and the replay plots) on the telemetry cycles
    # ([agent] telemetry_every_ticks): a mode name and named numbers.
    mode: str = ""
    telemetry: dict[str, float] = field(default_factory=dict)
    # Richer telemetry the built-in controllers fill (a user's may leave them).
    role: wire.Role | None = None  # None: the robot's role at start
    ref_beacon: int = -1
    waypoint_b: list[float] = field(default_factory=list)
    hops: tuple[int, int, int] = (-1, -1, -1)  # forwards, reverse, event; -1 unknown


@runtime_checkable
class Controller(Protocol):
    """The shape of a controller class's instances (a structural type: no base class needed)."""

    def step(self, sense: wire.Sense, heard: Sequence[wire.RxPacket]) -> Command: ...


class ControllerFactory(Protocol):
    def __call__(self, robot: Robot) -> Controller: ...
