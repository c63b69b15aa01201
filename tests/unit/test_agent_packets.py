"""Robot-to-robot packets: at most 10 bytes, a type byte, round trips, garbage → PacketError."""

import math

import numpy as np
import pytest

from swarmbed.agent import packets as pk

ALL = [
    pk.NavRequest(),
    pk.NavInfo(-2.5, (6.0, -0.25, 1.0), pk.NAV_VALID),
    pk.NavInfo(math.pi - 1e-4, (-327.0, 0.01, 0.0), pk.NAV_VALID | pk.NAV_PERCH),
    pk.BeaconHello(1),
    pk.Land(),
    pk.HopCounts(1, 20, 0, 3),
]


@pytest.mark.parametrize("packet", ALL, ids=lambda p: type(p).__name__)
def test_round_trip_and_size(packet):
    data = packet.encode()
    assert len(data) <= pk.MAX_PACKET_BYTES
    assert data[0] == packet.TYPE
    back = pk.decode(data)
    assert type(back) is type(packet)
    if isinstance(packet, pk.NavInfo):
        assert back.beta_rad == pytest.approx(packet.beta_rad, abs=pk.ANGLE_UNIT_RAD / 2)
        assert back.nav_m == pytest.approx(packet.nav_m, abs=pk.DIST_UNIT_M / 2)
        assert back.flags == packet.flags
    else:
        assert back == packet


def test_nav_info_is_exactly_ten_bytes_and_wraps_beta():
    data = pk.NavInfo(3 * math.pi / 2, (1.0, 2.0, 3.0), 0).encode()
    assert len(data) == 10
    assert pk.decode(data).beta_rad == pytest.approx(-math.pi / 2, abs=1e-4)


def test_flags():
    info = pk.decode(pk.NavInfo(0.0, (1.0, 0.0, 0.0), pk.NAV_VALID | pk.NAV_PERCH).encode())
    assert info.valid and info.perch
    assert not pk.decode(pk.NavInfo(0.0, (1.0, 0.0, 0.0), 0).encode()).valid


@pytest.mark.parametrize(
    "payload",
    [b"", b"\x00", b"\x09", b"\x02\x00", b"\x01\x00", pk.NavInfo(0, (0, 0, 0)).encode() + b"\x00", b"\xff" * 10],
)
def test_garbage_raises_packet_error(payload):
    with pytest.raises(pk.PacketError):
        pk.decode(payload)


def test_random_bytes_never_raise_anything_else():
    rng = np.random.default_rng(7)
    for _ in range(2000):
        data = rng.integers(0, 256, int(rng.integers(0, 12)), dtype=np.uint8).tobytes()
        try:
            pk.decode(data)
        except pk.PacketError:
            pass


def test_unencodable_values_are_refused():
    with pytest.raises(ValueError):
        pk.NavInfo(0.0, (400.0, 0.0, 0.0)).encode()
    with pytest.raises(ValueError):
        pk.HopCounts(256, 0).encode()
