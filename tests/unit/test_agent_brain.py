"""The brain's one cycle: the beacon protocol, take-off, role change, robustness to garbage."""

import math

import pytest

from swarmbed.agent import packets as pk
from swarmbed.agent.runner import Runner
from swarmbed.core import scenario, wire

PAPER = scenario.load("paper_corridor")  # base 0 at x = 0, ceiling beacon 1 at x = 6, explorer 2 at x = 0.7


def sense(k, tick, detections=(), altitude=0.0, ceiling=1.934, flags=wire.FLAG_LANDED, proximity=(3.0,) * 8):
    return wire.Sense(
        k,
        tick,
        tick * 0.02,
        [wire.IrDetection(*d) for d in detections],
        list(proximity),
        altitude,
        ceiling,
        flags,
        1.0,
        0,
    )


def rx(sender, tick_sent, packet, dest=2):
    payload = packet if isinstance(packet, bytes) else packet.encode()
    return wire.RxPacket(sender, int(wire.Medium.RADIO), dest, tick_sent, payload)


def sent(decision, cls):
    out = []
    for o in decision.tx:
        p = pk.decode(o.payload)
        if isinstance(p, cls):
            out.append((o, p))
    return out


# -- the beacon side ----------------------------------------------------------------------


def test_base_answers_a_request_with_beta_and_its_signal():
    base = Runner(scenario.agent_view(PAPER, 0))
    # the explorer 0.7 m ahead of the base: bearing 0 in the base's frame
    d = base.step(sense(0, 10, [(2, 0.7, 0.0, 0.0)]), [rx(2, 9, pk.NavRequest(), dest=0)])
    ((out, info),) = sent(d, pk.NavInfo)
    assert out.dest == 2 and out.medium == wire.Medium.RADIO
    assert len(out.payload) <= 10
    assert info.beta_rad == pytest.approx(0.0, abs=1e-4)
    assert info.nav_m == pytest.approx((6.0, 0.0, 0.6))
    assert info.valid and not info.perch  # the tip at 0.6 m is far below the ceiling
    assert d.flags == 0  # a beacon keeps its motors off
    # it keeps answering every tick for a while, without being asked again
    d = base.step(sense(0, 11, [(2, 0.72, 0.05, 0.0)]), [])
    assert sent(d, pk.NavInfo)[0][1].beta_rad == pytest.approx(0.05, abs=1e-4)
    # ...but never to a robot it does not see
    assert not sent(base.step(sense(0, 12, []), []), pk.NavInfo)
    # ...and not after the request has expired
    ttl = PAPER.agent.navigation.request_ttl_ticks
    assert not sent(base.step(sense(0, 10 + ttl + 1, [(2, 0.7, 0.0, 0.0)]), []), pk.NavInfo)


def test_ceiling_beacon_flags_its_signal_as_a_perch():
    beacon = Runner(scenario.agent_view(PAPER, 1))
    d = beacon.step(
        sense(1, 5, [(2, 1.2, math.pi, -0.8)], ceiling=0.0, flags=wire.FLAG_PERCHED),
        [rx(2, 4, pk.NavRequest(), dest=1)],
    )
    ((_, info),) = sent(d, pk.NavInfo)
    assert info.perch and info.nav_m == pytest.approx((2.0, 0.0, 0.0))


def test_beacons_announce_themselves():
    base = Runner(scenario.agent_view(PAPER, 0))
    every = PAPER.agent.navigation.hello_every_ticks
    hellos = [t for t in range(2 * every) if sent(base.step(sense(0, t), []), pk.BeaconHello)]
    assert len(hellos) == 2
    ((o, hello),) = sent(base.step(sense(0, hellos[0]), []), pk.BeaconHello)
    assert o.dest == wire.BROADCAST and hello.role == wire.Role.BASE


# -- the explorer side --------------------------------------------------------------------


def base_seen(range_m=0.7):
    """The base straight behind the explorer: α = 180°."""
    return (0, range_m, math.pi, 0.0)


def test_explorer_asks_then_takes_off_after_its_launch_time():
    ex = Runner(scenario.agent_view(PAPER, 2))
    d = ex.step(sense(2, 0, [base_seen()]), [])
    assert d.flags == 0 and not d.tx  # it knows no beacon yet
    d = ex.step(sense(2, 1, [base_seen()]), [rx(0, 0, pk.BeaconHello(int(wire.Role.BASE)))])
    ((o, _),) = sent(d, pk.NavRequest)
    assert o.dest == 0
    launch_tick = round(PAPER.agent.swarm.first_launch_s / 0.02)
    flags = []
    for t in range(2, launch_tick + 5):
        d = ex.step(sense(2, t, [base_seen()]), [rx(0, t - 1, pk.NavInfo(0.0, (6.0, 0.0, 1.0), pk.NAV_VALID))])
        flags.append(d.flags)
        assert d.telemetry is not None and d.telemetry.ref_beacon == 0
    assert flags[launch_tick - 3] == 0  # still waiting
    assert flags[-1] & wire.CMD_MOTORS_ON
    assert d.thrust_frac > 0.9  # climbing out
    assert d.telemetry.mode == "takeoff"
    assert d.telemetry.waypoint_b == pytest.approx([3.0, 0.0, 1.0])


def test_explorer_survives_garbage_and_counts_it():
    ex = Runner(scenario.agent_view(PAPER, 2))
    junk = [rx(0, 0, b""), rx(0, 0, b"\xff\x01"), rx(0, 0, b"\x02" * 11)]
    d = ex.step(sense(2, 1, [base_seen()]), junk)
    assert ex.controller.bad_packets == 3
    assert d.telemetry.terms["bad_packets"] == 3.0


def test_perched_explorer_becomes_a_beacon():
    ex = Runner(scenario.agent_view(PAPER, 2))
    d = ex.step(sense(2, 100, [], altitude=1.93, ceiling=0.0, flags=wire.FLAG_PERCHED), [])
    assert d.flags == 0
    assert ex.controller.role == wire.Role.BEACON
    d = ex.step(
        sense(2, 101, [(3, 1.0, 0.0, -1.0)], ceiling=0.0, flags=wire.FLAG_PERCHED),
        [rx(3, 100, pk.NavRequest(), dest=2)],
    )
    ((o, info),) = sent(d, pk.NavInfo)
    assert o.dest == 3 and info.beta_rad == pytest.approx(0.0, abs=1e-4)  # a static reference for robot 3
    assert d.telemetry.role == wire.Role.BEACON


def test_same_view_same_decisions():
    def run():
        ex = Runner(scenario.agent_view(PAPER, 2))
        out = []
        for t in range(120):
            d = ex.step(
                sense(2, t, [base_seen(0.7 + 0.001 * t)], altitude=0.005 * t, flags=0 if t > 60 else wire.FLAG_LANDED),
                [rx(0, t - 1, pk.NavInfo(0.001 * t, (6.0, 0.0, 1.0), pk.NAV_VALID)), rx(0, t - 1, pk.BeaconHello(0))],
            )
            out.append((d.pitch_rad, d.roll_rad, d.yaw_rad, d.thrust_frac, d.flags, [o.payload for o in d.tx]))
        return out

    assert run() == run()


def test_land_when_told():
    ex = Runner(scenario.agent_view(PAPER, 2))
    info = pk.NavInfo(0.0, (6.0, 0.0, 1.0), pk.NAV_VALID)
    t = 0
    for t in range(0, 200):  # take off and climb a little (a crude altitude ramp stands in for the world)
        alt = max(0.0, 0.01 * (t - 60))
        d = ex.step(
            sense(2, t, [base_seen()], altitude=alt, flags=wire.FLAG_LANDED if alt == 0 else 0), [rx(0, t - 1, info)]
        )
    assert d.telemetry.mode == "waypoint"
    d = ex.step(sense(2, t + 1, [base_seen()], altitude=1.4, flags=0), [rx(0, t, pk.Land())])
    assert d.telemetry.mode == "landing"
    h0 = d.telemetry.terms["h_ref_m"]
    d = ex.step(sense(2, t + 2, [base_seen()], altitude=1.4, flags=0), [rx(0, t + 1, info)])
    assert d.telemetry.terms["h_ref_m"] < h0  # sinking
    assert d.flags & wire.CMD_MOTORS_ON
    d = ex.step(sense(2, t + 3, [base_seen()], altitude=0.0, flags=wire.FLAG_LANDED), [rx(0, t + 2, info)])
    assert d.telemetry.mode == "down" and d.flags == 0
