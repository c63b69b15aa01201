"""The wire protocol: every message schema and every key expression, in one place.

Each message on the bus is a compact, versioned binary record:

    +------+---------+-----------+----------------------------------+
    | kind | version | seq (u32) | msgpack body (array-like struct)  |
    +------+---------+-----------+----------------------------------+
      u8      u8        4 bytes     msgspec, fields in declared order

`kind` names the schema, `version` is `WIRE_VERSION`, `seq` counts the messages a
publisher sent on one key (the recorder uses it to count gaps). Bodies are msgspec
structs encoded as msgpack arrays: no field names on the wire, typed and validated on
decode. Anything malformed, truncated, oversized, of another kind or another version
raises `WireError` and nothing else, so a process can count it, log it and go on.

Key expressions (docs/architecture.md) are built only by `Keys`; `<run>` namespaces one run.
"""

from __future__ import annotations

import enum
import struct
from typing import ClassVar, TypeVar

import msgspec
import numpy as np

WIRE_VERSION = 1
MAX_MESSAGE_BYTES = 1 << 20  # a truth frame of 1000 robots is ~80 kB; anything near 1 MiB is an attack or a bug
BROADCAST = -1  # Tx.dest for "everyone who can hear"

_HEADER = struct.Struct("<BBI")
HEADER_BYTES = _HEADER.size


class WireError(ValueError):
    """A message that cannot be decoded: malformed, truncated, oversized, wrong kind or version."""


class Kind(enum.IntEnum):
    CLOCK = 1
    SENSE = 2
    CMD = 3
    TX = 4
    RX = 5
    TRUTH = 6
    TELEMETRY = 7
    EVENT = 8
    RADIO_TICK = 9
    CONTROL = 10
    BARRIER = 11


class Medium(enum.IntEnum):
    RADIO = 0  # 2.4 GHz, range-gated
    IR = 1  # through the IR relative positioning sensor: line of sight, IR range


class ClockMode(enum.IntEnum):
    LOCKSTEP = 0
    REALTIME = 1


class RunState(enum.IntEnum):
    STARTING = 0
    RUNNING = 1
    FINISHED = 2


class RobotState(enum.IntEnum):
    LANDED = 0
    FLYING = 1
    PERCHED = 2  # attached to the ceiling, motors off
    CRASHED = 3  # out of the run
    DEAD = 4  # its process is gone or it was killed


class Role(enum.IntEnum):
    BASE = 0
    BEACON = 1
    EXPLORER = 2


# Sense.flags
FLAG_PERCHED = 1 << 0
FLAG_LANDED = 1 << 1
FLAG_CRASHED = 1 << 2
FLAG_IR_FAILED = 1 << 3
FLAG_PROX_FAILED = 1 << 4

# Cmd.flags
CMD_MOTORS_ON = 1 << 0
CMD_RELEASE = 1 << 1  # detach from the ceiling (or lift off the floor) this tick
# Set by the agent's shell, never by a controller, on every fail-safe command once the
# robot's controller has failed (raised, hung or returned garbage): a robot may publish only
# on its own topics, so this is how the failure reaches the world, which logs it as the
# run's "controller_failed" event. No physics reads it.
CMD_CONTROLLER_FAILED = 1 << 2


# gc=False on every wire struct: messages are trees of plain values that never take part in
# a reference cycle, so the cyclic GC need not track them. A 200-robot crowd's sense frames
# hold 24,000 detections a tick; tracked, they set off 70 young collections a tick in the
# world and make each robot's decode of its frame 35 % slower (5.5 against 8.5 ms for all
# 200 frames of the hall, one process).
class _Msg(msgspec.Struct, array_like=True, gc=False):
    KIND: ClassVar[Kind]


class Clock(_Msg):
    KIND: ClassVar[Kind] = Kind.CLOCK
    tick: int
    sim_time_s: float
    mode: int  # ClockMode
    state: int  # RunState


class IrDetection(msgspec.Struct, array_like=True, gc=False):
    emitter_id: int
    range_m: float
    bearing_rad: float  # in the observer's frame, clockwise positive (paper, eq. 2)
    elevation_rad: float  # positive when the emitter is above the observer


class Sense(_Msg):
    """One tick of robot K's sensors: all that robot K ever learns about the world."""

    KIND: ClassVar[Kind] = Kind.SENSE
    robot_id: int
    tick: int
    sim_time_s: float
    detections: list[IrDetection]
    proximity_m: list[float]  # N = 8 directions, i·2π/N clockwise from the nose (eq. 12)
    altitude_m: float  # above the floor
    ceiling_m: float  # to the ceiling
    flags: int  # FLAG_*
    battery_frac: float  # 0..1
    rx_expected: int  # rx batches the radio delivered for this tick (lockstep: wait for them)
    scanner_m: list[float] = []  # optional distance scanner, clockwise from the nose
    targets: list[IrDetection] = []  # targets of the scenario in sight (emitter_id = target index)


class Cmd(_Msg):
    """Robot K's answer to one Sense frame (eqs. 4-6 plus altitude)."""

    KIND: ClassVar[Kind] = Kind.CMD
    robot_id: int
    tick: int  # the Sense tick this answers
    pitch_rad: float  # relative pitch Δθ (positive: accelerate forwards, +x body)
    roll_rad: float  # relative roll Δφ (positive: accelerate right, -y body)
    yaw_rad: float  # relative yaw Δψ (positive: turn clockwise)
    thrust_frac: float  # collective thrust, 1.0 = the nominal hover thrust
    flags: int  # CMD_*
    n_tx: int  # radio packets this robot sent while handling this tick
    # this tick's Telemetry, already encoded (header and seq of robot/K/telemetry), or b"":
    # one message out per control cycle instead of two. The world never decodes
    # it (bytes cost it a copy); the recorder logs it on robot/K/telemetry as if it had
    # come there, so the log is the same.
    telemetry: bytes = b""


class Tx(_Msg):
    KIND: ClassVar[Kind] = Kind.TX
    tick: int
    medium: int  # Medium
    dest: int  # robot id, or BROADCAST
    payload: bytes


class RxPacket(msgspec.Struct, array_like=True, gc=False):
    sender_id: int  # set by the radio emulator from the key it came in on: not forgeable
    medium: int
    dest: int
    tick_sent: int
    payload: bytes


class Rx(_Msg):
    """Every packet robot K hears at one tick, in a deterministic order."""

    KIND: ClassVar[Kind] = Kind.RX
    robot_id: int
    tick: int  # delivery tick
    packets: list[RxPacket]


class RadioTick(_Msg):
    """The radio emulator has gated every packet of `tick` (lockstep barrier)."""

    KIND: ClassVar[Kind] = Kind.RADIO_TICK
    tick: int
    delivered_to: list[int]  # robots that got an Rx batch for tick + 1


class Barrier(_Msg):
    """World → radio, lockstep: tick `tick` is closed; these robots answered and sent this many packets.

    The radio gates tick n only once it holds every one of those packets, so a packet is
    never lost to a race between a robot's tx and its cmd (they travel different paths).
    """

    KIND: ClassVar[Kind] = Kind.BARRIER
    tick: int
    robots: list[int]
    n_tx: list[int]


class RobotTruth(msgspec.Struct, array_like=True, gc=False):
    robot_id: int
    x_m: float
    y_m: float
    z_m: float
    yaw_rad: float  # world frame, counter-clockwise from +x
    vx_ms: float
    vy_ms: float
    vz_ms: float
    roll_rad: float
    pitch_rad: float
    battery_frac: float
    energy_j: float
    state: int  # RobotState


class Truth(_Msg):
    KIND: ClassVar[Kind] = Kind.TRUTH
    tick: int
    sim_time_s: float
    robots: list[RobotTruth]


class Telemetry(_Msg):
    """Robot K's inner state, for the log only: no robot may read it."""

    KIND: ClassVar[Kind] = Kind.TELEMETRY
    robot_id: int
    tick: int
    role: int  # Role
    mode: str  # behaviour state, e.g. "takeoff", "waypoint", "perched", "failsafe"
    ref_beacon: int  # -1 when none
    waypoint_b: list[float]  # current waypoint in the reference beacon's frame
    hops_fwd: int  # -1 unknown
    hops_rev: int
    hops_event: int
    terms: dict[str, float]  # controller terms by name


class Event(_Msg):
    KIND: ClassVar[Kind] = Kind.EVENT
    tick: int
    sim_time_s: float
    source: str  # "world", "radio", "launcher", "agent/K", ...
    kind: str  # "crash", "perched", "landed", "fault", "robot_lost", "dropped", ...
    robots: list[int]
    detail: dict[str, str | int | float] = {}


class Control(_Msg):
    """An operator's order to a live run (faults, stop), from the launcher or `swarmbed fault`."""

    KIND: ClassVar[Kind] = Kind.CONTROL
    kind: str
    robots: list[int]
    params: dict[str, str | int | float] = {}


_SCHEMAS: dict[int, type[_Msg]] = {
    cls.KIND: cls for cls in (Clock, Sense, Cmd, Tx, Rx, RadioTick, Barrier, Truth, Telemetry, Event, Control)
}
_KINDS = {int(k): k for k in Kind}


def _numpy_scalar(obj: object) -> int | float:
    """A numpy scalar as the Python number it holds (msgspec knows no numpy types).

    Controllers compute in numpy, and an `np.float64` set-point or an `np.int64` id reaching
    a field must not end a process (one hung an explorer once). `np.bool_`
    goes as 0/1: no wire field is a bool, and an int decodes into both int and float
    fields. Arrays are still refused: a list field wants `.tolist()` where it is built.
    """
    if isinstance(obj, np.bool_):
        return int(obj)
    if isinstance(obj, np.integer | np.floating):
        return obj.item()
    raise TypeError(f"a {type(obj).__name__} cannot go on the wire (a list field wants .tolist())")


_ENCODER = msgspec.msgpack.Encoder(enc_hook=_numpy_scalar)
_DECODERS = {kind: msgspec.msgpack.Decoder(cls) for kind, cls in _SCHEMAS.items()}

Message = _Msg  # any wire message, for annotations outside this module
M = TypeVar("M", bound=_Msg)


def encode(msg: _Msg, seq: int = 0) -> bytes:
    """Header and body of one message; `seq` wraps at 2**32."""
    return _HEADER.pack(msg.KIND, WIRE_VERSION, seq & 0xFFFFFFFF) + _ENCODER.encode(msg)


def peek(data: bytes | bytearray | memoryview) -> tuple[Kind, int]:
    """(kind, seq) of a message without decoding its body."""
    if len(data) < HEADER_BYTES:
        raise WireError(f"truncated header: {len(data)} bytes")
    kind, version, seq = _HEADER.unpack_from(data)
    if version != WIRE_VERSION:
        raise WireError(f"wire version {version}, expected {WIRE_VERSION}")
    k = _KINDS.get(kind)  # a dict, not Kind(kind): this runs for every message of every process
    if k is None:
        raise WireError(f"unknown message kind {kind}")
    return k, seq


def decode_any(data: bytes | bytearray | memoryview) -> tuple[_Msg, int]:
    """(message, seq) of any schema."""
    if len(data) > MAX_MESSAGE_BYTES:
        raise WireError(f"oversized message: {len(data)} bytes > {MAX_MESSAGE_BYTES}")
    kind, seq = peek(data)
    try:
        return _DECODERS[kind].decode(memoryview(data)[HEADER_BYTES:]), seq
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise WireError(f"bad {kind.name} body: {exc}") from None


class _SenseHead(msgspec.Struct, array_like=True, gc=False):
    robot_id: int
    tick: int  # msgspec stops here: an array-like struct ignores the fields it does not name


_SENSE_HEAD = msgspec.msgpack.Decoder(_SenseHead)


def sense_head(data: bytes | bytearray | memoryview) -> tuple[int, int]:
    """(robot_id, tick) of a Sense frame without decoding its detections (`swarmbed agent --floor`)."""
    if len(data) > MAX_MESSAGE_BYTES:
        raise WireError(f"oversized message: {len(data)} bytes > {MAX_MESSAGE_BYTES}")
    kind, _ = peek(data)
    if kind != Kind.SENSE:
        raise WireError(f"expected Sense, got {kind.name}")
    try:
        head = _SENSE_HEAD.decode(memoryview(data)[HEADER_BYTES:])
    except (msgspec.DecodeError, msgspec.ValidationError) as exc:
        raise WireError(f"bad SENSE body: {exc}") from None
    return head.robot_id, head.tick


def decode(data: bytes | bytearray | memoryview, expected: type[M]) -> M:
    """The message, which must be of schema `expected`."""
    msg, _ = decode_any(data)
    if not isinstance(msg, expected):
        raise WireError(f"expected {expected.__name__}, got {type(msg).__name__}")
    return msg


class Keys:
    """Every key expression of one run (docs/architecture.md)."""

    ROOT = "swarmbed"

    def __init__(self, run: str):
        if not run or any(c in run for c in "/*$?#") or run.strip() != run:
            raise ValueError(f"run name {run!r} must be non-empty and free of '/', '*', '$', '?', '#'")
        self.run = run
        self.prefix = f"{self.ROOT}/{run}"

    @property
    def clock(self) -> str:
        return f"{self.prefix}/clock"

    @property
    def truth(self) -> str:
        return f"{self.prefix}/truth"

    @property
    def events(self) -> str:
        return f"{self.prefix}/events"

    @property
    def control(self) -> str:
        return f"{self.prefix}/control"

    @property
    def radio_tick(self) -> str:
        return f"{self.prefix}/radio/tick"

    @property
    def barrier(self) -> str:
        return f"{self.prefix}/barrier"

    def sense(self, k: int | str) -> str:
        return f"{self.prefix}/robot/{k}/sense"

    def cmd(self, k: int | str) -> str:
        return f"{self.prefix}/robot/{k}/cmd"

    def telemetry(self, k: int | str) -> str:
        return f"{self.prefix}/robot/{k}/telemetry"

    def tx(self, k: int | str) -> str:
        return f"{self.prefix}/radio/tx/{k}"

    def rx(self, k: int | str) -> str:
        return f"{self.prefix}/radio/rx/{k}"

    def alive(self, who: str) -> str:
        """Liveliness token of one process: 'world', 'radio', 'recorder', 'robot/K'."""
        return f"{self.prefix}/alive/{who}"

    @property
    def all(self) -> str:
        return f"{self.prefix}/**"

    def robot_of(self, key: str) -> int:
        """Robot id in a robot/K/... or radio/tx|rx/K key; WireError if there is none."""
        parts = str(key).split("/")
        try:
            if parts[2] == "robot":
                return int(parts[3])
            if parts[2] == "radio" and parts[3] in ("tx", "rx"):
                return int(parts[4])
            if parts[2] == "alive" and parts[3] == "robot":
                return int(parts[4])
        except (IndexError, ValueError):
            pass
        raise WireError(f"no robot id in key {key!r}")
