"""bus.subscribe_msgs: the one decode-callback of the world, the radio and the agents.

A well-formed message reaches the callback decoded, with its key; a malformed one (a
bad body, the wrong schema, or a key the callback cannot read) is dropped and counted,
and the subscription goes on delivering what follows.
"""

from __future__ import annotations

import json
import threading

import zenoh

from swarmbed.core import bus, wire

KEYS = wire.Keys("t")


def _session() -> zenoh.Session:
    bus.init_log()
    conf = {"mode": "peer", "scouting": bus.no_scouting(), "listen": {"endpoints": []}}
    return zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))


def test_decoded_messages_arrive_and_malformed_ones_are_counted_not_delivered():
    session = _session()
    got: list[tuple[int, wire.Cmd]] = []
    bad: list[int] = []
    done = threading.Event()

    def on_cmd(key: str, cmd: wire.Cmd) -> None:
        got.append((KEYS.robot_of(key), cmd))  # robot_of raises WireError on a key it cannot read
        if cmd.tick == 9:
            done.set()

    try:
        sub = bus.subscribe_msgs(session, KEYS.cmd("*"), wire.Cmd, on_cmd, on_malformed=lambda: bad.append(1))
        good = wire.Cmd(3, 7, 0.1, 0.0, 0.0, 1.0, wire.CMD_MOTORS_ON, 0)
        session.put(KEYS.cmd(3), wire.encode(good, 0))
        session.put(KEYS.cmd(3), b"\x00\x01garbage")  # not a message
        session.put(KEYS.cmd(3), wire.encode(wire.RadioTick(7, [3]), 1))  # another schema
        session.put(KEYS.cmd(3), wire.encode(good, 2)[:-3])  # truncated body
        session.put(f"{KEYS.prefix}/robot/x/cmd", wire.encode(good, 3))  # no robot id in the key
        session.put(KEYS.cmd(4), wire.encode(wire.Cmd(4, 9, 0.0, 0.0, 0.0, 0.0, 0, 0), 4))
        assert done.wait(5.0)
        assert [(k, c.tick) for k, c in got] == [(3, 7), (4, 9)]
        assert got[0][1] == good
        assert len(bad) == 4
        sub.undeclare()
    finally:
        session.close()
