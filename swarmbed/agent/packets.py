"""Every robot-to-robot packet, each at most 10 bytes (the paper's radio packets).

A packet is a type byte followed by a fixed little-endian struct; angles travel in units
of 1e-4 rad (int16 covers ±π), distances in centimetres (int16 covers ±327 m). Decoding
anything else (empty, unknown type, wrong length) raises `PacketError` and nothing else,
so a robot can drop garbage and go on.

| type | packet | bytes | from → to |
|---|---|---|---|
| 1 | `NavRequest` | 1 | explorer → its reference beacon (addressed): "tell me β and d^b" |
| 2 | `NavInfo` | 10 | beacon → explorer (addressed): β, d^b, flags (eq. 3 and the waypoint set) |
| 3 | `BeaconHello` | 2 | beacon → all (broadcast): "I am a static reference" |
| 4 | `Land` | 1 | any → an explorer (addressed or broadcast): land where you are |
| 5 | `HopCounts` | 6 | beacon → neighbours over `ir`: forwards, reverse, demand, event hop counts and flags (Sect. III-B; agent/hop_counts.py) |
| 6 | `SpotTaken` | 3 | explorer → the beacon that sent it to perch (addressed): "a beacon already hangs at your spot", its direction |
"""

from __future__ import annotations

import math
import struct
from dataclasses import dataclass
from typing import ClassVar

MAX_PACKET_BYTES = 10
ANGLE_UNIT_RAD = 1e-4
DIST_UNIT_M = 0.01

# NavInfo.flags
NAV_PERCH = 1 << 0  # the tip of d^b is at the ceiling: perch there
NAV_VALID = 1 << 1  # d^b is a real signal (a beacon without one still serves as a static reference)
NAV_DOOR = 1 << 2  # the tip stands in front of a door: perch there though a beacon hangs within spot_taken_m


class PacketError(ValueError):
    """A payload that is not one of our packets."""


def _angle(a_rad: float) -> int:
    a = (a_rad + math.pi) % (2.0 * math.pi) - math.pi
    return max(-32767, min(32767, round(a / ANGLE_UNIT_RAD)))


def _dist(d_m: float) -> int:
    if not math.isfinite(d_m) or abs(d_m) > 327.0:
        raise ValueError(f"distance {d_m} m does not fit a packet (|d| <= 327 m)")
    return round(d_m / DIST_UNIT_M)


@dataclass(frozen=True)
class NavRequest:
    TYPE: ClassVar[int] = 1
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<B")

    def encode(self) -> bytes:
        return self.FORMAT.pack(self.TYPE)

    @classmethod
    def _unpack(cls, data: bytes) -> NavRequest:
        return cls()


@dataclass(frozen=True)
class NavInfo:
    """β (the explorer's bearing as this beacon sees it) and the navigation signal d^b."""

    TYPE: ClassVar[int] = 2
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<BhhhhB")
    beta_rad: float
    nav_m: tuple[float, float, float]
    flags: int = 0

    @property
    def perch(self) -> bool:
        return bool(self.flags & NAV_PERCH)

    @property
    def valid(self) -> bool:
        return bool(self.flags & NAV_VALID)

    def encode(self) -> bytes:
        x, y, z = self.nav_m
        return self.FORMAT.pack(self.TYPE, _angle(self.beta_rad), _dist(x), _dist(y), _dist(z), self.flags & 0xFF)

    @classmethod
    def _unpack(cls, data: bytes) -> NavInfo:
        _, b, x, y, z, flags = cls.FORMAT.unpack(data)
        return cls(b * ANGLE_UNIT_RAD, (x * DIST_UNIT_M, y * DIST_UNIT_M, z * DIST_UNIT_M), flags)


@dataclass(frozen=True)
class BeaconHello:
    TYPE: ClassVar[int] = 3
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<BB")
    role: int  # wire.Role

    def encode(self) -> bytes:
        return self.FORMAT.pack(self.TYPE, self.role & 0xFF)

    @classmethod
    def _unpack(cls, data: bytes) -> BeaconHello:
        return cls(cls.FORMAT.unpack(data)[1])


@dataclass(frozen=True)
class Land:
    TYPE: ClassVar[int] = 4
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<B")

    def encode(self) -> bytes:
        return self.FORMAT.pack(self.TYPE)

    @classmethod
    def _unpack(cls, data: bytes) -> Land:
        return cls()


@dataclass(frozen=True)
class HopCounts:
    """A beacon's hop counts and flags (agent/hop_counts.py: 0 = unknown, flags FLAG_*).

    On the wire: type, fwd, rev, demand, event, flags, one byte each. `demand` comes last
    among the fields so that the older positional form (fwd, rev, event, flags) still builds.
    """

    TYPE: ClassVar[int] = 5
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<BBBBBB")
    fwd: int
    rev: int
    event: int = 0
    flags: int = 0
    demand: int = 0

    def encode(self) -> bytes:
        for name in ("fwd", "rev", "demand", "event", "flags"):
            v = getattr(self, name)
            if not 0 <= v <= 0xFF:
                raise ValueError(f"hop packet {name} = {v}: expected 0..255")
        return self.FORMAT.pack(self.TYPE, self.fwd, self.rev, self.demand, self.event, self.flags)

    @classmethod
    def _unpack(cls, data: bytes) -> HopCounts:
        _, fwd, rev, demand, event, flags = cls.FORMAT.unpack(data)
        return cls(fwd, rev, event, flags, demand)


@dataclass(frozen=True)
class SpotTaken:
    """An explorer found the spot it was sent to already taken by a beacon its guide cannot see.

    `direction_rad` is the direction of that spot in the guiding beacon's frame (clockwise
    from its nose), so the beacon can tell which of its signals it was about.
    """

    TYPE: ClassVar[int] = 6
    FORMAT: ClassVar[struct.Struct] = struct.Struct("<Bh")
    direction_rad: float

    def encode(self) -> bytes:
        return self.FORMAT.pack(self.TYPE, _angle(self.direction_rad))

    @classmethod
    def _unpack(cls, data: bytes) -> SpotTaken:
        return cls(cls.FORMAT.unpack(data)[1] * ANGLE_UNIT_RAD)


Packet = NavRequest | NavInfo | BeaconHello | Land | HopCounts | SpotTaken
_TYPES: dict[int, type[Packet]] = {
    cls.TYPE: cls for cls in (NavRequest, NavInfo, BeaconHello, Land, HopCounts, SpotTaken)
}
assert all(cls.FORMAT.size <= MAX_PACKET_BYTES for cls in _TYPES.values())


def encode(packet: Packet) -> bytes:
    return packet.encode()


def decode(payload: bytes | bytearray | memoryview) -> Packet:
    """The packet in `payload`; PacketError if it is not exactly one of ours."""
    data = bytes(payload)
    if not data:
        raise PacketError("empty payload")
    cls = _TYPES.get(data[0])
    if cls is None:
        raise PacketError(f"unknown packet type {data[0]}")
    if len(data) != cls.FORMAT.size:
        raise PacketError(f"{cls.__name__} is {cls.FORMAT.size} bytes, got {len(data)}")
    return cls._unpack(data)
