"""The router's own limits on what one robot may put on its own keys,
through a real router: Zenoh's low-pass filter drops a cmd or telemetry larger than any real
one before a single byte reaches a server (router.py says why its downsampling is not used)."""

from __future__ import annotations

import json

from swarmbed.core import bus
from swarmbed.core.wire import Keys
from swarmbed.tools import router as router_mod

ROBOT, OTHER = 1, 0  # the minimal scenario's explorer and base


def test_oversized_cmd_and_telemetry_are_dropped_at_the_router(router, open_as, inbox_factory, warm_up):
    endpoint, run, _rd = router
    keys = Keys(run)
    recorder = open_as("recorder", endpoint)
    robot = open_as(f"robot-{ROBOT}", endpoint)
    inbox = inbox_factory()
    _subs = [bus.subscribe(recorder, keys.all, inbox)]
    assert warm_up(lambda: robot.put(keys.telemetry(ROBOT), b"t" * 900), inbox, keys.telemetry(ROBOT))
    assert warm_up(lambda: robot.put(keys.cmd(ROBOT), b"c" * 40), inbox, keys.cmd(ROBOT))
    for size_bytes, key in (
        (router_mod.TELEMETRY_LIMIT_BYTES + 1, keys.telemetry(ROBOT)),
        (930_000, keys.telemetry(ROBOT)),
        (router_mod.cmd_size_limit_bytes() + 1, keys.cmd(ROBOT)),
    ):
        inbox.clear()
        for _ in range(3):
            robot.put(key, bytes(size_bytes))
        # a small one after them arrives; the big ones before it never do (one session: in order)
        assert warm_up(lambda k=key: robot.put(k, b"s" * 16), inbox, key)
        assert all(len(p) == 16 for p in inbox.payloads(key)), (key, [len(p) for p in inbox.payloads(key)])


def test_the_generated_config_limits_every_robot_key_by_size(router):
    _endpoint, run, rd = router
    from swarmbed.core.scenario import load

    sc = load(rd.scenario)
    cfg = router_mod.router_config(sc, run, json.loads(rd.credentials.read_text()), rd.path / "d.txt")
    assert "downsampling" not in cfg
    assert {f["id"] for f in cfg["low_pass_filter"]} == {"radio-tx-size", "robot-cmd-size", "robot-telemetry-size"}
