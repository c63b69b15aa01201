"""The recorder against a robot that lies on its own keys: it never
raises on a sample, one bad field poisons nothing after it, a forged sequence number does not
inflate the gaps, and whatever it does not write it counts, by robot and reason."""

from __future__ import annotations

import sys
from pathlib import Path

from swarmbed.core import mcap_schemas as ms
from swarmbed.core import wire
from swarmbed.core.scenario import load
from swarmbed.tools import mcap_read
from swarmbed.tools.recorder import SEQ_JUMP_MAX, Recorder

sys.path.insert(0, str(Path(__file__).parent))
from test_recorder_core import T0_NS, VERSIONS, synthetic_messages  # noqa: E402

RUN = "synth"


def recorder(tmp_path):
    scenario = load("minimal").with_robot_count(4)
    f = open(tmp_path / "h.mcap", "wb")
    rec = Recorder(
        f, run=RUN, scenario=scenario, scenario_toml=scenario.to_toml(), versions=VERSIONS, start_ns=T0_NS - 10**8
    )
    return rec, f


def telemetry(k: int, tick: int) -> wire.Telemetry:
    return wire.Telemetry(k, tick, int(wire.Role.EXPLORER), "waypoint", -1, [], -1, -1, -1, {})


def feed(rec, msgs):
    for key, payload, t_ns in msgs:
        rec.on_message(key, payload, t_ns)


def finish(rec, f, tmp_path):
    stats = rec.finish()
    f.close()
    return stats, mcap_read.read_run(tmp_path / "h.mcap")


def test_a_tick_of_10_to_the_12_poisons_nothing(tmp_path):
    keys = wire.Keys(RUN)
    rec, f = recorder(tmp_path)
    msgs, _ = synthetic_messages(RUN, 4, 60)
    feed(rec, msgs[: len(msgs) // 2])
    rec.on_message(keys.telemetry(2), wire.encode(telemetry(2, 10**12), 9999), T0_NS + 10**9)
    rec.on_message(keys.telemetry(2), wire.encode(telemetry(2, 2**62), 10000), T0_NS + 10**9)
    feed(rec, msgs[len(msgs) // 2 :])
    rec.on_message(keys.control, wire.encode(wire.Control("kill", [3], {"id": "x"})), T0_NS + 2 * 10**9)
    stats, run = finish(rec, f, tmp_path)
    assert stats.bad_tick_by_key[keys.telemetry(2)] == 2
    assert stats.dropped.get("error", 0) == 0
    assert stats.last_tick == 60  # the run's time (rx is delivered at tick + 1), not the robot's word
    assert len(run.clock_tick) == 60 and len(run.truth[0]) == 60
    assert run.counts["control"] == 1  # a live order after the bad tick still reaches the log


def test_a_forged_sequence_number_is_a_jump_not_twelve_million_gaps(tmp_path):
    keys = wire.Keys(RUN)
    rec, f = recorder(tmp_path)
    msgs, _ = synthetic_messages(RUN, 4, 40)
    feed(rec, msgs[: len(msgs) // 2])
    rec.on_message(keys.telemetry(1), wire.encode(telemetry(1, 20), 0xC0FFEE), T0_NS + 10**9)
    for seq in range(0xC0FFEE + 1000, 0xC0FFEE + 100 * SEQ_JUMP_MAX, SEQ_JUMP_MAX - 1):  # steps just under the jump
        rec.on_message(keys.telemetry(1), wire.encode(telemetry(1, 20), seq), T0_NS + 10**9)
    feed(rec, msgs[len(msgs) // 2 :])
    stats, _ = finish(rec, f, tmp_path)
    assert stats.gaps_total < 1000, stats.to_json()["gaps_by_key"]
    assert stats.keys[keys.telemetry(1)].jumps >= 1
    counters = stats.to_json()
    assert counters["robot_gaps"]["1"]["seq_jumps"] >= 1
    assert counters["server_losses"] == {}  # the servers' record is whole


def test_another_schema_on_a_robots_key_is_dropped_and_counted(tmp_path):
    keys = wire.Keys(RUN)
    rec, f = recorder(tmp_path)
    msgs, _ = synthetic_messages(RUN, 4, 20)
    feed(rec, msgs)
    fake_clock = wire.Clock(10**6, 1e4, 0, int(wire.RunState.FINISHED))
    fake_truth = wire.Truth(5, 0.1, [wire.RobotTruth(77, 1, 1, 1, 0, 0, 0, 0, 0, 0, 1.0, 0.0, 1)])
    rec.on_message(keys.telemetry(3), wire.encode(fake_clock), T0_NS + 10**9)
    rec.on_message(keys.tx(3), wire.encode(fake_truth), T0_NS + 10**9)
    rec.on_message(keys.cmd(3), b"\xff" * 40, T0_NS + 10**9)  # garbage
    stats, run = finish(rec, f, tmp_path)
    assert stats.dropped["wrong_kind"] == 2
    assert dict(stats.dropped_by_robot[3]) == {"wrong_kind": 2, "malformed": 1}
    assert stats.last_tick == 20 and 77 not in run.truth
    assert stats.to_json()["server_losses"] == {}


def test_a_flood_on_a_robots_key_is_rate_limited_and_counted(tmp_path):
    keys = wire.Keys(RUN)
    rec, f = recorder(tmp_path)
    msgs, _ = synthetic_messages(RUN, 4, 20)
    feed(rec, msgs[:30])
    tx = wire.Tx(0, int(wire.Medium.RADIO), wire.BROADCAST, b"x" * 10)
    for seq in range(5000):
        rec.on_message(keys.tx(2), wire.encode(tx, 1000 + seq), T0_NS + 10**6)
    feed(rec, msgs[30:])
    stats, run = finish(rec, f, tmp_path)
    assert stats.dropped_by_robot[2]["rate_limited"] >= 5000 - 32
    assert run.counts["tx"] < 20 * 4 + 40
    assert len(run.clock_tick) == 20


def test_an_exception_inside_is_one_message_counted_not_a_crash(tmp_path, monkeypatch):
    rec, f = recorder(tmp_path)
    msgs, _ = synthetic_messages(RUN, 4, 20)
    real = ms.to_json
    calls = {"n": 0}

    def flaky(msg):
        calls["n"] += 1
        if calls["n"] == 7:
            raise OverflowError("a value nothing foresaw")
        return real(msg)

    monkeypatch.setattr(ms, "to_json", flaky)
    feed(rec, msgs)
    stats, run = finish(rec, f, tmp_path)
    assert stats.dropped["error"] == 1
    assert sum(stats.messages.values()) == len(msgs) - 1
    assert stats.to_json()["server_losses"] == {"dropped": 1} or stats.dropped_by_robot
