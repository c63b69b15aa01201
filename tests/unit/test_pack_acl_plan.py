"""Packing (several robots per agent process) as data: the packs, their users, their ACL grants;
and the telemetry that rides inside a command, as the recorder logs it."""

from __future__ import annotations

import io

import msgspec
import pytest

from swarmbed.core import credentials, wire
from swarmbed.core.scenario import load
from swarmbed.core.schema import ConfigError
from swarmbed.core.wire import Keys
from swarmbed.tools import router
from swarmbed.tools.mcap_read import iter_messages
from swarmbed.tools.recorder import Recorder


def hall(n: int, pack: int):
    return load("hall").with_robot_count(n).replace(pack=pack)


def test_packs_take_the_robots_in_id_order_the_last_holding_the_rest():
    assert hall(7, 3).packs() == ((0, 1, 2), (3, 4, 5), (6,))
    assert hall(4, 1).packs() == ((0,), (1,), (2,), (3,))
    assert hall(2, 5).packs() == ((0, 1),)


def test_a_pack_below_one_robot_is_refused_with_the_field_named():
    with pytest.raises(ValueError, match="pack = 0"):
        hall(3, 0)


def test_a_packed_run_has_one_user_per_pack_besides_the_robot_users():
    users = credentials.users(hall(7, 3))
    assert [u for u in users if u.startswith("pack-")] == ["pack-0", "pack-1", "pack-2"]
    assert not any(u.startswith("pack-") for u in credentials.users(hall(7, 1)))


def test_a_packs_user_is_granted_exactly_its_robots_keys():
    sc = hall(7, 3)
    keys = Keys("r1")
    grants = router._grants(keys, sc)
    g = grants["pack-1"]
    assert set(g["publish"]) == {keys.cmd(k) for k in (3, 4, 5)} | {keys.tx(k) for k in (3, 4, 5)} | {
        keys.telemetry(k) for k in (3, 4, 5)
    }
    assert set(g["subscribe"]) == {keys.sense(k) for k in (3, 4, 5)} | {keys.rx(k) for k in (3, 4, 5)} | {keys.clock}
    assert set(g["token"]) == {keys.alive(f"robot/{k}") for k in (3, 4, 5)}
    assert g["watch"] == []
    # a robot's own grant is what it was: one robot's keys
    assert grants["robot-4"]["publish"] == [keys.cmd(4), keys.tx(4), keys.telemetry(4)]


def test_the_router_config_of_a_packed_run_has_a_policy_per_pack():
    sc = hall(5, 2)
    creds = credentials.generate(sc)
    acl = router.access_control(sc, "r1", creds)
    assert {p["id"] for p in acl["policies"]} >= {"pack-0", "pack-1", "pack-2"}


def test_the_command_line_pack_is_applied_and_checked():
    from swarmbed.tools.launcher import resolve

    assert resolve(load("hall"), robots=6, pack=4).packs() == ((0, 1, 2, 3), (4, 5))
    with pytest.raises(ConfigError, match="--pack 0"):
        resolve(load("hall"), pack=0)


# -- the telemetry inside the command ------------------------------------------------------


def _recorder(buf):
    sc = load("minimal")
    return Recorder(buf, run="r1", scenario=sc, scenario_toml=sc.to_toml(), versions={}, start_ns=0, compression="none")


def test_a_command_carrying_its_telemetry_is_logged_as_both_messages(tmp_path):
    keys = Keys("r1")
    tel = wire.Telemetry(1, 7, int(wire.Role.EXPLORER), "waypoint", 0, [1.0, 0.0, 1.0], 2, 3, -1, {"pitch_v": 0.1})
    inner = wire.encode(tel, seq=0)
    buf = io.BytesIO()
    rec = _recorder(buf)
    rec.on_message(keys.cmd(1), wire.encode(wire.Cmd(1, 7, 0.1, 0.0, 0.0, 1.0, 1, 0, inner), seq=0), 1000)
    # the next one skips a telemetry seq: a gap on robot/1/telemetry, as if it had come alone
    inner2 = wire.encode(tel, seq=2)
    rec.on_message(keys.cmd(1), wire.encode(wire.Cmd(1, 8, 0.1, 0.0, 0.0, 1.0, 1, 0, inner2), seq=1), 2000)
    stats = rec.finish()
    assert stats.messages["cmd"] == 2 and stats.messages["telemetry"] == 2
    assert stats.bus_messages == 2
    assert stats.keys[keys.telemetry(1)].gaps == 1 and stats.keys[keys.cmd(1)].gaps == 0
    path = tmp_path / "run.mcap"
    path.write_bytes(buf.getvalue())
    got = list(iter_messages(path, lambda t: t.startswith("robot/1/")))
    by_topic = {}
    for topic, _log, _pub, m in got:
        by_topic.setdefault(topic, []).append(m)
    assert [m.tick for m in by_topic["robot/1/telemetry"]] == [7, 7]
    assert by_topic["robot/1/telemetry"][0].terms == {"pitch_v": 0.1}
    assert all(m.telemetry == b"" for m in by_topic["robot/1/cmd"])  # logged once, not twice


def test_something_else_than_telemetry_inside_a_command_is_malformed_and_the_command_still_logged():
    keys = Keys("r1")
    forged = wire.encode(wire.Clock(5, 0.1, 0, 1), seq=0)
    rec = _recorder(io.BytesIO())
    rec.on_message(keys.cmd(1), wire.encode(wire.Cmd(1, 7, 0.1, 0.0, 0.0, 1.0, 1, 0, forged), seq=0), 1000)
    rec.on_message(keys.cmd(1), wire.encode(wire.Cmd(1, 8, 0.1, 0.0, 0.0, 1.0, 1, 0, b"\x07junk"), seq=1), 2000)
    stats = rec.finish()
    assert stats.malformed == 2 and stats.malformed_by_key[keys.telemetry(1)] == 2
    assert stats.messages["cmd"] == 2 and stats.messages["telemetry"] == 0 and stats.messages["clock"] == 0


def test_the_world_reads_a_command_without_its_telemetry_and_old_commands_still_decode():
    cmd = wire.Cmd(3, 9, 0.1, 0.0, 0.0, 1.0, 1, 0, b"\x07" * 300)
    back = wire.decode(wire.encode(cmd), wire.Cmd)
    assert back == cmd
    # a command of 8 fields (before the telemetry rode along) decodes with no telemetry
    old = wire.encode(wire.Cmd(3, 9, 0.1, 0.0, 0.0, 1.0, 1, 0))
    body = msgspec.msgpack.decode(old[wire.HEADER_BYTES :])
    short = old[: wire.HEADER_BYTES] + msgspec.msgpack.encode(body[:8])
    assert wire.decode(short, wire.Cmd).telemetry == b""


def test_sense_head_reads_robot_and_tick_and_refuses_other_kinds():
    s = wire.Sense(7, 100, 2.0, [wire.IrDetection(3, 4.2, -0.5, 0.3)], [3.0] * 8, 1.0, 1.5, 0, 0.9, 0)
    assert wire.sense_head(wire.encode(s)) == (7, 100)
    with pytest.raises(wire.WireError, match="expected Sense"):
        wire.sense_head(wire.encode(wire.Clock(1, 0.02, 0, 1)))
    with pytest.raises(wire.WireError):
        wire.sense_head(wire.encode(s)[:8])
