"""The router's own limits on what one robot may put on its own keys (issue 17, item 2),
through a real router: Zenoh's downsampling interceptor passes at most ROBOT_KEY_MAX_HZ on a
robot's cmd and telemetry keys, and its low-pass filter drops a cmd or telemetry larger than
any real one, before a single byte reaches a server."""

from __future__ import annotations

import json
import time

from swarmbed import bus
from swarmbed import router as router_mod
from swarmbed.wire import Keys

ROBOT, OTHER = 1, 0  # the minimal scenario's explorer and base


def test_a_flood_on_a_robots_cmd_key_is_cut_at_the_router_per_robot(router, open_as, inbox_factory, warm_up):
    endpoint, run, _rd = router
    keys = Keys(run)
    world = open_as("world", endpoint)
    robot, other = open_as(f"robot-{ROBOT}", endpoint), open_as(f"robot-{OTHER}", endpoint)
    inbox = inbox_factory()
    _subs = [bus.subscribe(world, keys.cmd("*"), inbox)]
    assert warm_up(lambda: robot.put(keys.cmd(ROBOT), b"w"), inbox, keys.cmd(ROBOT))
    assert warm_up(lambda: other.put(keys.cmd(OTHER), b"w"), inbox, keys.cmd(OTHER))
    time.sleep(2 / router_mod.ROBOT_KEY_MAX_HZ)  # the interval since the warm-up's last put
    inbox.clear()
    n = 5000
    t0 = time.perf_counter()
    for _ in range(n):
        robot.put(keys.cmd(ROBOT), b"f" * 40)
    flood_s = time.perf_counter() - t0
    # the other robot's commands, one a tick as in lockstep (the next once the last is in),
    # pass whole, flood or not: the limit is per robot and key
    for i in range(20):
        other.put(keys.cmd(OTHER), b"%d" % i)
        assert inbox.wait_for(lambda ib, n=i + 1: len(ib.payloads(keys.cmd(OTHER))) >= n, 10.0), i
    passed = len(inbox.payloads(keys.cmd(ROBOT)))
    assert passed <= flood_s * router_mod.ROBOT_KEY_MAX_HZ * 1.5 + 5, (passed, flood_s)
    assert passed < n / 3, (passed, n, flood_s)


def test_oversized_cmd_and_telemetry_are_dropped_at_the_router(router, open_as, inbox_factory, warm_up):
    endpoint, run, _rd = router
    keys = Keys(run)
    recorder = open_as("recorder", endpoint)
    robot = open_as(f"robot-{ROBOT}", endpoint)
    inbox = inbox_factory()
    _subs = [bus.subscribe(recorder, keys.all, inbox)]
    assert warm_up(lambda: robot.put(keys.telemetry(ROBOT), b"t" * 900), inbox, keys.telemetry(ROBOT))
    assert warm_up(lambda: robot.put(keys.cmd(ROBOT), b"c" * 40), inbox, keys.cmd(ROBOT))
    for size_bytes, key in ((router_mod.TELEMETRY_LIMIT_BYTES + 1, keys.telemetry(ROBOT)),
                            (930_000, keys.telemetry(ROBOT)),
                            (router_mod.cmd_size_limit_bytes() + 1, keys.cmd(ROBOT))):
        inbox.clear()
        for _ in range(3):
            time.sleep(2 / router_mod.ROBOT_KEY_MAX_HZ)  # under the rate limit: only the size decides
            robot.put(key, bytes(size_bytes))
        # a small one after them arrives; the big ones before it never do (one session: in order)
        assert warm_up(lambda k=key: robot.put(k, b"s" * 16), inbox, key)
        assert all(len(p) == 16 for p in inbox.payloads(key)), (key, [len(p) for p in inbox.payloads(key)])


def test_the_generated_config_names_every_robot_key(router):
    _endpoint, run, rd = router
    from swarmbed.scenario import load

    sc = load(rd.scenario)
    cfg = router_mod.router_config(sc, run, json.loads(rd.credentials.read_text()), rd.path / "d.txt")
    rules = cfg["downsampling"][0]["rules"]
    assert {r["key_expr"] for r in rules} == {f(k) for k in sc.robot_ids for f in (Keys(run).cmd, Keys(run).telemetry)}
    assert {f["id"] for f in cfg["low_pass_filter"]} == {"radio-tx-size", "robot-cmd-size", "robot-telemetry-size"}
