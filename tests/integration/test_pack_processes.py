"""Packing over real processes: a pack's Zenoh user gets its robots' keys and nobody else's;
a packed run is the same run as an unpacked one (lockstep digest), and a fault on a packed
robot acts on that robot, not on its process."""

from __future__ import annotations

import json

import numpy as np
import pytest
from conftest import RouterProcess, free_port, make_run_dir
from test_faults import PROCESS, S, at, events, run_scenario

from swarmbed.core import bus
from swarmbed.core.wire import Keys
from swarmbed.tools.mcap_read import read_run

PACK_ROBOTS = """
name = "pack_acl"
duration_s = 1.0
[[robots]]
id = 0
role = "base"
x_m = 1.0
y_m = 1.0
[swarm]
explorers = 4
"""


@pytest.fixture
def packed_dir(tmp_path):
    path = tmp_path / "sc.toml"
    path.write_text("pack = 2\n" + PACK_ROBOTS)  # packs (0, 1), (2, 3), (4,)
    return make_run_dir(tmp_path / "run", str(path))


@pytest.fixture
def packed_router(packed_dir):

    r = RouterProcess(packed_dir, free_port(), [], None, [])
    yield r.endpoint, packed_dir
    assert r.stop() == 0


def test_a_packs_user_hears_and_speaks_for_its_robots_only(packed_router, inbox_factory, warm_up):
    endpoint, rd = packed_router
    from swarmbed.core import credentials

    def session(user):
        return bus.open_session([endpoint], credentials.load_secret(rd.secret(user)))

    keys = Keys(rd.run)
    world, pack, recorder = session("world"), session("pack-1"), session("recorder")
    try:
        heard, at_world = inbox_factory(), inbox_factory()
        # it asks for everything, and for another pack's robots by name: it gets its own robots' keys only
        asks = [keys.all, keys.sense("*")] + [keys.sense(k) for k in range(5)] + [keys.rx(k) for k in range(5)]
        _subs = [bus.subscribe(pack, k, heard) for k in asks] + [bus.subscribe(world, keys.cmd("*"), at_world)]
        for k in (2, 3):  # its own two robots' frames come through
            assert warm_up(lambda k=k: world.put(keys.sense(k), b"s"), heard, keys.sense(k))
        assert warm_up(lambda: pack.put(keys.cmd(2), b"own"), at_world, keys.cmd(2))
        heard.clear()
        at_world.clear()
        for k in (0, 1, 4):
            world.put(keys.sense(k), b"forbidden")
            pack.put(keys.cmd(k), b"forbidden")
        world.put(keys.truth, b"forbidden")
        world.put(keys.sense(3), b"marker")
        pack.put(keys.cmd(3), b"marker")
        assert heard.wait_for(lambda ib: b"marker" in ib.payloads(keys.sense(3)))
        assert at_world.wait_for(lambda ib: b"marker" in ib.payloads(keys.cmd(3)))
        # (its own puts reach its own `**` subscriber inside its session, never through the router)
        assert [k for k, p in heard.samples if p == b"forbidden" and not k.endswith("/cmd")] == []
        assert [k for k, p in at_world.samples if p == b"forbidden"] == []
        # its robots' liveliness tokens, not another's
        seen = inbox_factory()
        tokens = [bus.alive(pack, keys, f"robot/{k}") for k in (2, 3, 4)]
        _watch = bus.watch_alive(recorder, keys, lambda who, up: seen(who, b"up" if up else b"down"))
        assert seen.wait_for(lambda ib: {"robot/2", "robot/3"} <= ib.keys())
        marker = bus.alive(world, keys, "world")
        assert seen.wait_key("world")
        assert "robot/4" not in seen.keys()
        del tokens, marker
    finally:
        for s in (world, pack, recorder):
            s.close()


# -- a packed run, with the process faults of test_faults ------------------------------------


@pytest.fixture(scope="module")
def packed_and_not(tmp_path_factory):
    base = tmp_path_factory.mktemp("pack")
    packed, _ = run_scenario("pack = 3\n" + PROCESS, base / "packed")  # (0,1,2) (3,4,5) (6)
    alone, _ = run_scenario(PROCESS, base / "alone")
    return base, packed, alone


@pytest.mark.timeout(300)
def test_a_packed_run_is_the_same_run_as_one_process_per_robot(packed_and_not):
    base, packed, alone = packed_and_not
    assert packed["digest"] == alone["digest"]
    assert packed["robots_lost"] == alone["robots_lost"] and packed["robots_out_at_end"] == alone["robots_out_at_end"]
    assert sorted(packed["exit_codes"]) == ["pack-0", "pack-1", "pack-2", "radio", "recorder", "router", "world"]
    assert all(rc == 0 for rc in packed["exit_codes"].values())  # no process died for its robots' faults
    assert packed["restarts"] == {"robot-2": 1} == alone["restarts"]
    counters = json.loads((base / "packed" / "parts" / "recorder.json").read_text())
    assert counters["gaps_total"] == 0 and counters["malformed"] == 0


@pytest.mark.timeout(300)
def test_killing_a_packed_robot_stops_its_brain_and_not_its_pack(packed_and_not):
    base, _, _ = packed_and_not
    log = read_run(base / "packed" / "run.mcap")
    assert [(e.tick, e.detail["reason"]) for e in events(log, "robot_lost", 3)] == [(50, "fault: kill")]
    assert log.telemetry[3].tick.max() < 50  # robot 3 answered nothing from its kill on
    for k in (4, 5):  # its pack-mates flew on to the end, every tick
        ticks = log.telemetry[k].tick
        assert ticks.max() == 199 and len(np.unique(ticks)) == 200
    assert (log.truth[3].state[log.truth[3].tick >= 50] == S.DEAD).all()


@pytest.mark.timeout(300)
def test_a_restarted_packed_robot_comes_back_with_a_fresh_brain(packed_and_not):
    base, _, _ = packed_and_not
    log = read_run(base / "packed" / "run.mcap")
    assert [(e.tick, e.detail["reason"]) for e in events(log, "rejoined", 2)] == [(125, "restarted")]
    tele = log.telemetry[2]
    assert not ((tele.tick >= 100) & (tele.tick < 125)).any()
    assert (tele.tick >= 125).sum() == 75
    # a fresh brain starts landed, from its take-off: not where the killed one left off
    back = at(log.truth[2], 125)
    assert log.truth[2].state[back] == S.LANDED
    assert tele.mode[int(np.flatnonzero(tele.tick == 125)[0])] != tele.mode[int(np.flatnonzero(tele.tick == 99)[0])]


@pytest.mark.timeout(300)
def test_a_short_freeze_of_a_packed_robot_goes_unnoticed(packed_and_not):
    base, packed, _ = packed_and_not
    log = read_run(base / "packed" / "run.mcap")
    assert packed["robots_hung"] == [] and not events(log, "robot_hung")
    assert len(np.unique(log.telemetry[4].tick)) == 200 and packed["deterministic"]
