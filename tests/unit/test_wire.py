"""The wire protocol: round trips, compactness, and nothing but WireError for bad bytes."""

import math
import time

import msgspec
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmbed.core import wire

SAMPLES = [
    wire.Clock(3, 0.06, int(wire.ClockMode.LOCKSTEP), int(wire.RunState.RUNNING)),
    wire.Sense(
        7,
        100,
        2.0,
        [wire.IrDetection(3, 4.2, -0.5, 0.3), wire.IrDetection(9, 1.0, 2.0, -0.1)],
        [3.0] * 8,
        1.02,
        1.48,
        wire.FLAG_LANDED,
        0.93,
        1,
        [],
    ),
    wire.Cmd(7, 100, 0.01, -0.02, 0.003, 1.01, wire.CMD_MOTORS_ON, 2),
    wire.Tx(100, int(wire.Medium.IR), wire.BROADCAST, b"\x01\x02\x03"),
    wire.Rx(7, 101, [wire.RxPacket(3, int(wire.Medium.RADIO), 7, 100, b"0123456789")]),
    wire.RadioTick(100, [1, 2, 7]),
    wire.Barrier(100, [1, 2], [0, 3]),
    wire.Truth(100, 2.0, [wire.RobotTruth(1, 1.0, 2.0, 1.0, 0.1, 0.0, 0.0, 0.0, 0.0, 0.0, 0.9, 12.0, 1)]),
    wire.Telemetry(7, 100, int(wire.Role.EXPLORER), "waypoint", 0, [1.5, 0.0, 1.0], 2, 5, -1, {"pitch_v": 0.01}),
    wire.Event(100, 2.0, "world", "perched", [7], {"x_m": 8.1}),
    wire.Control("kill", [3], {"signal": 9}),
]


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_round_trip_keeps_every_field_and_the_sequence_number(msg):
    data = wire.encode(msg, seq=41)
    back, seq = wire.decode_any(data)
    assert back == msg and seq == 41
    assert wire.decode(data, type(msg)) == msg
    assert wire.peek(data) == (msg.KIND, 41)


def test_sequence_numbers_wrap_at_32_bits():
    assert wire.peek(wire.encode(SAMPLES[0], seq=2**32 + 5))[1] == 5


def test_records_are_compact():
    # a sense frame with two detections: no field names on the wire, floats kept as
    # float64 (9 bytes each) so an agent sees exactly what the world computed
    assert len(wire.encode(SAMPLES[1])) < 200
    assert len(wire.encode(SAMPLES[2])) < 64


@pytest.mark.parametrize(
    "data, fragment",
    [
        (b"", "truncated"),
        (b"\x02", "truncated"),
        (bytes([2, wire.WIRE_VERSION + 1, 0, 0, 0, 0]) + b"\x90", "version"),
        (bytes([99, wire.WIRE_VERSION, 0, 0, 0, 0]) + b"\x90", "unknown message kind"),
        (wire.encode(SAMPLES[2])[:-3], "bad CMD body"),
        (b"\x03\x01" + b"\0" * (wire.MAX_MESSAGE_BYTES + 1), "oversized"),
    ],
)
def test_bad_bytes_raise_the_typed_error(data, fragment):
    with pytest.raises(wire.WireError, match=fragment):
        wire.decode_any(data)


def test_numpy_scalars_encode_as_the_numbers_they_hold():
    """Controllers compute in numpy: an np.float64 set-point, an np.int64 id, an np.bool_
    flag in a field goes on the wire as a plain number and decodes to the same message."""
    cmd = wire.Cmd(
        np.int64(7),
        np.int32(100),
        np.float64(0.01),
        np.float32(-0.25),
        0.003,
        np.float64(1.01),
        np.bool_(True),
        np.uint8(2),
    )
    ev = wire.Event(
        np.int64(100),
        np.float64(2.0),
        "world",
        "perched",
        [np.int64(7)],
        {"x_m": np.float64(8.1), "n": np.int16(3), "ok": np.bool_(False)},
    )
    assert wire.decode(wire.encode(cmd), wire.Cmd) == wire.Cmd(7, 100, 0.01, -0.25, 0.003, 1.01, 1, 2)
    assert wire.decode(wire.encode(ev), wire.Event) == wire.Event(
        100, 2.0, "world", "perched", [7], {"x_m": 8.1, "n": 3, "ok": 0}
    )
    # the same bytes as the plain numbers: nothing numpy-specific on the wire
    assert wire.encode(cmd) == wire.encode(wire.Cmd(7, 100, 0.01, -0.25, 0.003, 1.01, 1, 2))


def test_arrays_are_still_refused_on_encode():
    with pytest.raises(TypeError, match="ndarray"):
        wire.encode(wire.RadioTick(100, np.array([1, 2, 7])))


def test_the_wrong_schema_is_refused():
    with pytest.raises(wire.WireError, match="expected Sense, got Cmd"):
        wire.decode(wire.encode(SAMPLES[2]), wire.Sense)


def test_ill_typed_fields_are_refused():
    body = msgspec.msgpack.encode([7, "not a tick", 0.0, 0.0, 0.0, 1.0, 1, 0])
    with pytest.raises(wire.WireError):
        wire.decode(bytes([wire.Kind.CMD, wire.WIRE_VERSION, 0, 0, 0, 0]) + body, wire.Cmd)


@settings(max_examples=600, deadline=None)
@given(st.binary(max_size=300))
def test_random_bytes_give_nothing_but_the_typed_error(data):
    try:
        wire.decode_any(data)
    except wire.WireError:
        pass


@settings(max_examples=300, deadline=None)
@given(st.sampled_from(SAMPLES), st.data())
def test_mutated_messages_give_nothing_but_the_typed_error(msg, data):
    raw = bytearray(wire.encode(msg))
    for _ in range(data.draw(st.integers(1, 4))):
        i = data.draw(st.integers(0, len(raw) - 1))
        raw[i] = data.draw(st.integers(0, 255))
    cut = data.draw(st.integers(0, len(raw)))
    for candidate in (bytes(raw), bytes(raw[:cut])):
        for schema in (None, type(msg)):
            try:
                wire.decode_any(candidate) if schema is None else wire.decode(candidate, schema)
            except wire.WireError:
                pass


def test_keys_build_every_topic_and_find_the_robot():
    k = wire.Keys("r1")
    assert k.sense(3) == "swarmbed/r1/robot/3/sense"
    assert k.cmd(3) == "swarmbed/r1/robot/3/cmd"
    assert k.tx(4) == "swarmbed/r1/radio/tx/4" and k.rx(4) == "swarmbed/r1/radio/rx/4"
    assert k.telemetry(5) == "swarmbed/r1/robot/5/telemetry"
    assert (k.clock, k.truth, k.events) == ("swarmbed/r1/clock", "swarmbed/r1/truth", "swarmbed/r1/events")
    assert k.robot_of(k.tx(12)) == 12 and k.robot_of(k.cmd(7)) == 7 and k.robot_of(k.alive("robot/9")) == 9
    with pytest.raises(wire.WireError):
        k.robot_of(k.truth)
    with pytest.raises(ValueError):
        wire.Keys("a/b")


# far above the few microseconds a message takes: only a pathological slowdown (a
# per-call decoder build, a Python-level field loop) trips it on a shared, noisy machine
COST_BOUND_US = 500.0


def _per_call_us(fn, n: int = 5000, rounds: int = 3) -> float:
    """The best of a few rounds, per call: the least disturbed by other processes."""
    best = math.inf
    for _ in range(rounds):
        t0 = time.perf_counter()
        for _ in range(n):
            fn()
        best = min(best, time.perf_counter() - t0)
    return best / n * 1e6


def test_every_schema_has_a_sample():
    # _SCHEMAS is the module's own list of message schemas: a new one needs a sample above
    assert {type(m) for m in SAMPLES} == set(wire._SCHEMAS.values())


@pytest.mark.parametrize("msg", SAMPLES, ids=lambda m: type(m).__name__)
def test_encode_decode_cost_is_microseconds(msg, capsys):
    """Prints the per-message cost and size the note quotes; the bound is a sanity check only."""
    data = wire.encode(msg)
    encode_us = _per_call_us(lambda: wire.encode(msg))
    decode_us = _per_call_us(lambda: wire.decode(data, type(msg)))
    with capsys.disabled():
        print(f"\n{type(msg).__name__}: {len(data)} B, encode {encode_us:.2f} us, decode {decode_us:.2f} us")
    assert encode_us < COST_BOUND_US and decode_us < COST_BOUND_US, (encode_us, decode_us)
