"""The radio emulator over real processes and the real router, with the real ACL.

Three robots perched in a line, 5 m apart, radio range 6 m: a packet from one end is
heard by the middle robot and not by the far end. The test plays the world (truth and
barriers, with the world's credentials) and the robots (their own credentials); the
radio emulator is the real `swarmbed radio` process.
"""

import subprocess
import sys
import time

import pytest

from swarmbed.core import bus, credentials, scenario, wire
from swarmbed.tools import rundir
from swarmbed.tools.launcher import free_port

LINE = """
name = "radio_line"
duration_s = 5.0
[room]
polygons = [[[-1.0, -2.0], [12.0, -2.0], [12.0, 2.0], [-1.0, 2.0]]]
[radio]
radio_range_m = 6.0
ir_range_m = 6.0
[[robots]]
id = 0
role = "base"
x_m = 0.0
[[robots]]
id = 1
role = "beacon"
x_m = 5.0
state = "perched"
[[robots]]
id = 2
role = "beacon"
x_m = 10.0
state = "perched"
"""


@pytest.fixture
def line_run(tmp_path):
    sc = scenario.loads(LINE, "radio_line")
    rd = rundir.prepare(sc, tmp_path / "run")
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    py = [sys.executable, "-m", "swarmbed.cli"]
    router = subprocess.Popen(
        py
        + [
            "router",
            "--scenario",
            str(rd.scenario),
            "--run",
            rd.run,
            "--credentials",
            str(rd.credentials),
            "--listen",
            endpoint,
        ],
        stdout=subprocess.PIPE,
        stderr=subprocess.DEVNULL,
    )
    assert router.stdout.readline().startswith(b"READY")
    radio = subprocess.Popen(
        py
        + [
            "radio",
            "--scenario",
            str(rd.scenario),
            "--run",
            rd.run,
            "--connect",
            endpoint,
            "--secret",
            str(rd.secret("radio")),
            "--out",
            str(rd.path),
        ],
        stderr=open(rd.path / "radio.log", "wb"),
    )
    sessions = []

    def open_as(user):
        s = bus.open_session([endpoint], credentials.load_secret(rd.secret(user)))
        sessions.append(s)
        return s

    yield sc, rd, open_as
    for s in sessions:
        s.close()
    for p in (radio, router):
        p.terminate()
        assert p.wait(15) == 0
    router.stdout.close()


def truth_of(sc, tick):
    return wire.Truth(
        tick,
        tick * 0.02,
        [
            wire.RobotTruth(r.id, r.x_m, r.y_m, 1.9, 0.0, 0, 0, 0, 0, 0, 1.0, 0.0, int(wire.RobotState.PERCHED))
            for r in sc.all_robots
        ],
    )


@pytest.mark.timeout(120)
def test_a_packet_from_one_end_reaches_the_middle_and_not_the_far_end(line_run, inbox_factory):
    Inbox = inbox_factory
    sc, rd, open_as = line_run
    keys = wire.Keys(rd.run)
    world = open_as("world")
    robots = {k: open_as(f"robot-{k}") for k in (0, 1, 2)}
    inbox = Inbox()
    subs = [bus.subscribe(robots[k], keys.rx(k), inbox) for k in (0, 1, 2)]
    acks = Inbox()
    subs.append(bus.subscribe(world, keys.radio_tick, acks))
    seen = Inbox()
    watch = bus.watch_alive(world, keys, lambda who, up: seen(who, b"1" if up else b"0"))
    assert seen.wait_key("radio", timeout_s=30), "the radio emulator never came up"
    truth_pub = bus.publisher(world, keys.truth)
    barrier_pub = bus.publisher(world, keys.barrier)
    tx0 = bus.publisher(robots[0], keys.tx(0))
    tx2 = bus.publisher(robots[2], keys.tx(2))
    time.sleep(0.3)  # subscriptions propagate through the router before the first tick

    for tick in range(3):
        truth_pub.put(wire.encode(truth_of(sc, tick), tick))
        n_tx = {0: 0, 1: 0, 2: 0}
        if tick == 1:
            tx0.put(wire.encode(wire.Tx(tick, int(wire.Medium.RADIO), wire.BROADCAST, b"hello"), 0))
            # a forged sender id in the body changes nothing: the key says robot 2
            tx2.put(wire.encode(wire.Tx(tick, int(wire.Medium.RADIO), 1, b"0123456789A"), 0))
            n_tx = {0: 1, 1: 0, 2: 1}
        barrier_pub.put(wire.encode(wire.Barrier(tick, [0, 1, 2], [n_tx[0], n_tx[1], n_tx[2]]), tick))
        assert acks.wait_for(lambda ib, n=tick: len(ib.samples) > n, timeout_s=20), f"no radio tick {tick}"

    ticks = [wire.decode(p, wire.RadioTick) for p in acks.payloads(keys.radio_tick)]
    assert [t.tick for t in ticks] == [0, 1, 2]
    assert ticks[1].delivered_to == [1]  # only the middle robot hears anything at tick 2
    assert inbox.wait_key(keys.rx(1), timeout_s=5)
    rx = [wire.decode(p, wire.Rx) for p in inbox.payloads(keys.rx(1))]
    packets = [p for r in rx for p in r.packets]
    assert [(p.sender_id, p.payload, r.tick) for r in rx for p in r.packets] == [(0, b"hello", 2)]
    assert len(packets) == 1  # the 11-byte packet never arrives
    assert keys.rx(2) not in inbox.keys() and keys.rx(0) not in inbox.keys()
    for s in subs:
        s.undeclare()
    watch.undeclare()
