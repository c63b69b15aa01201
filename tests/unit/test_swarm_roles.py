"""The swarm wired into the robots' roles (swarmbed/agent/swarm_beacon_role.py and swarm_explorer_role.py, composed by the built-in controllers).

Hand-made frames drive single brains; the redeployment test steps the real World with one
brain, the fail-safe test the in-process harness's tick (swarmbed.tools.inprocess.Lockstep: the
World, the brains and the radio Channel).
"""

import math

import msgspec
import numpy as np
import pytest

from swarmbed.agent import packets as pk
from swarmbed.agent.beacon_role import BeaconRole
from swarmbed.agent.explorer_role import ROBOT_MEMORY_TICKS, M
from swarmbed.agent.hop_counts import FLAG_BASE, FLAG_EDGE, FLAG_LEAVING, HopPacket
from swarmbed.agent.role_io import Heard, RoleOutput
from swarmbed.agent.runner import Runner
from swarmbed.agent.swarm import EXPAND, ExplorerNavigation, NavSignal
from swarmbed.agent.swarm_beacon_role import SwarmBeaconRole
from swarmbed.agent.swarm_explorer_role import SwarmRules, swarm_explorer
from swarmbed.agent.waypoints import Waypoint
from swarmbed.core import scenario, wire
from swarmbed.tools.inprocess import Lockstep
from swarmbed.world.world import World

HALL = scenario.load("hall")  # base 0 at (2, 2) heading 0 (+x), explorers 1..19
PAPER = scenario.load("paper_corridor")
PERIOD = HALL.agent.swarm.hop_period_ticks
PERCHED_Z_M = 2.5 - 0.566
OPEN = [8.0] * 32  # a scanner that sees nothing within its 8 m


def sense(k, tick, detections=(), altitude=0.0, ceiling=1.934, flags=wire.FLAG_LANDED, scanner=OPEN, targets=()):
    return wire.Sense(
        k,
        tick,
        tick * 0.02,
        [wire.IrDetection(*d) for d in detections],
        [3.0] * 8,
        altitude,
        ceiling,
        flags,
        1.0,
        0,
        list(scanner),
        [wire.IrDetection(*d) for d in targets],
    )


def perched(k, tick, detections=(), **kw):
    return sense(k, tick, detections, altitude=PERCHED_Z_M, ceiling=0.0, flags=wire.FLAG_PERCHED, **kw)


def rx(sender, tick_sent, packet, dest=wire.BROADCAST, medium=wire.Medium.IR):
    return wire.RxPacket(sender, int(medium), dest, tick_sent, packet.encode())


def sent(decision, cls):
    return [(o, p) for o in decision.tx if isinstance(p := pk.decode(o.payload), cls)]


def base_hops(tick):
    return rx(0, tick, pk.HopCounts(1, 1, 0, FLAG_BASE | FLAG_EDGE, demand=1))


# The base seen from a beacon perched 4 m in front of it (+x): behind, below.
BASE_BEHIND = (0, math.hypot(4.0, PERCHED_Z_M), math.pi, -math.atan2(PERCHED_Z_M, 4.0))


def test_the_base_broadcasts_its_hop_counts_over_ir_once_per_hop_period():
    base = Runner(scenario.agent_view(HALL, 0))
    assert isinstance(base.controller.beacon, SwarmBeaconRole)
    hops = []
    for t in range(3 * PERIOD):
        d = base.step(sense(0, t), [])
        hops += [(t, o, p) for o, p in sent(d, pk.HopCounts)]
    assert [t for t, _, _ in hops] == [0, PERIOD, 2 * PERIOD]
    for _, o, _ in hops:
        assert o.medium == wire.Medium.IR and o.dest == wire.BROADCAST and len(o.payload) <= pk.MAX_PACKET_BYTES
    last = hops[-1][2]
    # The base: forwards count 1; open all round: an edge, the source of the reverse and demand gradients.
    assert (last.fwd, last.rev, last.demand) == (1, 1, 1) and last.flags & FLAG_BASE and last.flags & FLAG_EDGE
    assert (d.telemetry.hops_fwd, d.telemetry.hops_rev) == (1, 1) and d.telemetry.mode == "edge"


def test_a_perched_explorer_becomes_a_beacon_with_a_computed_signal():
    ex = Runner(scenario.agent_view(HALL, 5))
    assert isinstance(ex.controller.explorer.rules, SwarmRules)
    ex.step(perched(5, 100, [BASE_BEHIND]), [base_hops(99)])
    assert ex.controller.role == wire.Role.BEACON and isinstance(ex.controller.beacon, SwarmBeaconRole)
    for t in range(101, 101 + 3 * PERIOD):
        d = ex.step(perched(5, t, [BASE_BEHIND]), [base_hops(t - 1)] if t % PERIOD == 0 else [])
    ((_, hop),) = sent(d, pk.HopCounts) or sent(ex.step(perched(5, t + 1, [BASE_BEHIND]), []), pk.HopCounts)
    assert hop.fwd == 2  # one more than the base it hears
    # An explorer 1.2 m ahead and below asks: a valid signal, a perch spot 4 m along the nose
    # (the first cardinal clockwise; the base's 90-degree sector covers the tail).
    asker = (7, 1.5, 0.0, -0.6)
    d = ex.step(perched(5, t + 2, [BASE_BEHIND, asker]), [rx(7, t + 1, pk.NavRequest(), 5, wire.Medium.RADIO)])
    ((o, info),) = sent(d, pk.NavInfo)
    assert o.dest == 7 and info.valid and info.perch
    assert info.nav_m == pytest.approx((HALL.agent.swarm.beacon_spacing_m, 0.0, 0.0), abs=0.02)
    assert info.beta_rad == pytest.approx(0.0, abs=1e-3)
    assert d.telemetry.role == wire.Role.BEACON and d.telemetry.hops_fwd == 2


def test_the_spot_goes_to_one_explorer_at_a_time():
    b = Runner(scenario.agent_view(HALL, 5))
    b.step(perched(5, 0, [BASE_BEHIND]), [base_hops(0)])
    near, far = (7, 1.2, 0.1, -0.8), (8, 2.5, -0.2, -0.4)
    asks = [rx(7, 0, pk.NavRequest(), 5, wire.Medium.RADIO), rx(8, 0, pk.NavRequest(), 5, wire.Medium.RADIO)]
    for t in range(1, 2 * PERIOD):
        d = b.step(perched(5, t, [BASE_BEHIND, near, far]), [base_hops(t - 1)] + asks)
    infos = {o.dest: info for o, info in sent(d, pk.NavInfo)}
    assert infos[7].valid and infos[7].perch  # the nearer one
    assert not infos[8].valid  # waits its turn
    # The first one perched elsewhere and stopped asking: the next one gets the spot.
    ttl = HALL.agent.navigation.request_ttl_ticks
    for t in range(2 * PERIOD, 2 * PERIOD + ttl + 2):
        d = b.step(perched(5, t, [BASE_BEHIND, far]), [base_hops(t - 1), asks[1]])
    infos = {o.dest: info for o, info in sent(d, pk.NavInfo)}
    assert set(infos) == {8} and infos[8].valid and infos[8].perch


def test_a_spot_reported_taken_is_given_up_for_the_next_direction_for_spot_retry_s():
    b = Runner(scenario.agent_view(HALL, 5))
    for t in range(2 * PERIOD):
        b.step(perched(5, t, [BASE_BEHIND]), [base_hops(t)])
    logic = b.controller.beacon.logic
    assert logic.nav.direction_rad == pytest.approx(0.0)
    # An explorer sent there found a beacon this one cannot see (behind a wall, say), or could
    # not get there: the same report.
    b.step(perched(5, 2 * PERIOD, [BASE_BEHIND]), [rx(9, 0, pk.SpotTaken(0.0), 5, wire.Medium.RADIO)])
    retry_ticks = round(HALL.agent.swarm.spot_retry_s / 0.02)
    for t in range(2 * PERIOD + 1, 2 * PERIOD + retry_ticks - PERIOD):
        b.step(perched(5, t, [BASE_BEHIND]), [base_hops(t)])
        assert logic.nav.perch and logic.nav.direction_rad == pytest.approx(math.pi / 2)  # the next cardinal, clockwise
    for t in range(2 * PERIOD + retry_ticks - PERIOD, 2 * PERIOD + retry_ticks + 2 * PERIOD):
        b.step(perched(5, t, [BASE_BEHIND]), [base_hops(t)])
    # ...and that way again once the wait is over: the report may have come of a crowd, or of
    # a beacon that has gone since.
    assert logic.nav.direction_rad == pytest.approx(0.0)


def test_an_explorer_sent_through_a_door_and_lost_behind_it_closes_that_door_for_spot_retry_s():
    role = SwarmBeaconRole(5, wire.Role.BEACON, HALL.agent)
    retry_s = HALL.agent.swarm.spot_retry_s

    def at(t_s, seen=()):
        role._lost_through_door(perched(5, round(t_s / 0.02), [(k, 3.0, 1.0, -0.3) for k in seen]))

    role.through_door = (9, 1.0, 1.0)  # explorer 9, sent through the door at 1.0 rad, stopped asking at 1 s
    at(4.0, seen=[9])  # still in sight: flying through
    at(8.5)
    assert role.through_door is not None and role.logic.closed == []  # out of sight for 4.5 s only
    at(9.5)
    assert role.through_door is None and role.logic.closed == [(1.0, 9.5 + retry_s, True)]
    # One that perched behind the door is heard as a neighbour: no loss.
    role = SwarmBeaconRole(5, wire.Role.BEACON, HALL.agent)
    role.through_door = (9, 1.0, 1.0)
    role.logic.hops.hear(HopPacket(9, fwd=3, rev=0), 2.0)
    at(10.0)
    assert role.through_door is None and role.logic.closed == []


def test_a_taken_spot_is_one_with_a_beacon_near_it_other_than_the_reference():
    nav = ExplorerNavigation(20, HALL.agent.swarm)
    heard = [HopPacket(3, fwd=2, rev=1), HopPacket(4, fwd=3, rev=2)]
    # Beacon 3 (the reference) 1 m behind, beacon 4 3.5 m ahead, slightly to the right.
    frame = sense(20, 0, [(3, 1.2, math.pi, 0.6), (4, 3.7, 0.1, 0.3)], altitude=1.0, flags=0)
    nav.step(frame, heard)
    assert nav.beacon_near(frame, (3.0, 0.0), 2.0, exclude=(3,)) == 4
    assert nav.beacon_near(frame, (-3.0, 0.0), 2.0, exclude=(3,)) == -1  # the reference does not count
    assert nav.beacon_near(frame, (0.0, 4.0), 2.0, exclude=(3,)) == -1


def test_a_waiting_explorer_takes_off_only_on_a_valid_signal():
    ex = Runner(scenario.agent_view(HALL, 1))  # launch slot 0: at first_launch_s
    base = (0, 1.0, math.pi, 0.0)
    start = round(HALL.agent.swarm.first_launch_s / 0.02) + 5
    for t in range(start, start + 50):
        info = pk.NavInfo(math.pi, (0.0, 0.0, 0.0), 0)  # the base has no signal for it
        d = ex.step(sense(1, t, [base]), [rx(0, t - 1, info, 1, wire.Medium.RADIO)])
    assert d.telemetry.mode == "landed" and not d.flags & wire.CMD_MOTORS_ON
    for t in range(start + 50, start + 60):
        info = pk.NavInfo(math.pi, (4.0, 0.0, 1.934), pk.NAV_VALID | pk.NAV_PERCH)
        d = ex.step(sense(1, t, [base]), [rx(0, t - 1, info, 1, wire.Medium.RADIO)])
    assert d.telemetry.mode == "takeoff" and d.flags & wire.CMD_MOTORS_ON


def test_paper_beacons_keep_their_pre_programmed_signal():
    b = Runner(scenario.agent_view(PAPER, 1))
    assert type(b.controller.beacon) is BeaconRole
    d = b.step(perched(1, 5, [(2, 1.2, math.pi, -0.8)]), [rx(2, 4, pk.NavRequest(), 1, wire.Medium.RADIO)])
    ((_, info),) = sent(d, pk.NavInfo)
    assert info.nav_m == pytest.approx(PAPER.robot(1).nav_m, abs=0.01)
    assert not sent(d, pk.HopCounts) and d.telemetry.hops_fwd == -1


# -- with the real world -------------------------------------------------------------------

BOX = """
name = "box"
duration_s = 30.0
[room]
ceiling_z_m = 2.5
polygons = [[[0.0, 0.0], [2.6, 0.0], [2.6, 2.6], [0.0, 2.6]]]
[[robots]]
id = 1
role = "beacon"
x_m = 1.3
y_m = 1.3
state = "perched"
scanner = true
[agent.swarm]
redeploy_after_s = 1.0
"""


def test_a_covered_tip_beacon_redeploys_it_lets_go_and_flies_as_an_explorer():
    # A beacon in a closed 2.6 m box: no empty space around it. Its one neighbour (heard, not
    # simulated) is the base, past RH_MAX, with empty space elsewhere (a demand count).
    sc = scenario.loads(BOX)
    world, brain = World(sc), Runner(scenario.agent_view(sc, 1))
    neighbour = pk.HopCounts(1, 0, 0, FLAG_BASE, demand=5)
    leaving_at = released_at = None
    lowest = math.inf
    for _ in range(round(6.0 / 0.02)):
        tick = world.tick
        s = world.sense(1)
        d = brain.step(s, [rx(0, tick - 1, neighbour)] if tick % PERIOD == 0 else [])
        for _, p in sent(d, pk.HopCounts):
            if p.flags & FLAG_LEAVING and leaving_at is None:
                leaving_at = s.sim_time_s
        world.apply(1, wire.Cmd(1, tick, d.pitch_rad, d.roll_rad, d.yaw_rad, d.thrust_frac, d.flags, len(d.tx)))
        world.step()
        if any(e.kind == "released" for e in world.drain_events()):
            released_at = s.sim_time_s
        if released_at is not None:
            lowest = min(lowest, float(world.s.z_m[0]))
    p = HALL.agent.swarm
    assert leaving_at is not None and released_at is not None
    assert released_at - leaving_at == pytest.approx(p.leave_notice_s, abs=0.05)  # announced, then let go
    assert brain.controller.role == wire.Role.EXPLORER and isinstance(brain.controller.explorer.rules, SwarmRules)
    assert world.state[0] == wire.RobotState.FLYING  # flying, not falling
    # Off the ceiling and down towards cruise height, under control (with nobody answering its
    # requests here it holds where it is after a second, as any explorer without a reference does).
    assert 0.6 < lowest < PERCHED_Z_M - 0.15
    assert brain.step(world.sense(1), []).flags & wire.CMD_MOTORS_ON


def test_an_explorer_whose_beacons_fall_silent_holds_then_lands_within_a_second():
    sim = Lockstep(HALL.with_robot_count(2))
    world, brain = sim.world, sim.brains[1]
    silent_from = None
    modes, h_ref = [], []
    for _ in range(round(20.0 / 0.02)):
        if silent_from is not None:
            sim.rx_due = {}  # the radio (and the IR hop packets) silent: nothing reaches a brain
        done = sim.step()
        if silent_from is not None:
            d = done.decisions[1]
            modes.append((done.senses[1].sim_time_s - silent_from, d.telemetry.mode, brain.controller.explorer.mode))
            h_ref.append(d.telemetry.terms.get("h_ref_m", math.nan))
        if silent_from is None and brain.controller.explorer.mode == "waypoint" and world.s.z_m[1] > 0.9:
            silent_from = world.sim_time_s  # the radio (and the IR hop packets) go silent from here
        if silent_from is not None and any(e.kind == "landed" and e.robots == [1] for e in done.events):
            landed_after_s = world.sim_time_s - silent_from
            break
    else:
        pytest.fail(f"the explorer never landed; last modes {modes[-3:]}")
    fs = HALL.agent.failsafe_hold_s
    first_failsafe = next(t for t, m, _ in modes if m == "failsafe")
    first_landing = next(t for t, _, m in modes if m == "landing")
    assert first_failsafe <= fs + 0.021  # holds at 0.5 s and says so
    assert all(m == "failsafe" for t, m, _ in modes if t >= first_failsafe)
    assert first_landing <= 2 * fs + 0.021  # lands from 1 s
    i = next(i for i, (t, _, _) in enumerate(modes) if t >= first_landing)
    assert np.all(np.diff(h_ref[i : i + 50]) < 0)  # sinking from there
    assert landed_after_s < 10.0 and world.state[1] == wire.RobotState.LANDED  # on the floor, not crashed


def test_through_a_gap_in_the_fixes_an_explorer_keeps_its_command_for_hold_command_s_then_flies_level():
    """A stale command held open-loop for a second tilted floor 4's explorer 15 into a wall at 2.6 m/s."""
    sim = Lockstep(HALL.with_robot_count(2))
    brain = sim.brains[1]
    for _ in range(round(20.0 / scenario.TICK_S)):
        done = sim.step()
        explorer = brain.controller.explorer
        d = done.decisions[1].telemetry
        if (
            explorer.mode == "waypoint"
            and d.terms.get("fix") == 1.0
            and math.hypot(d.terms["vx_b_ms"], d.terms["vy_b_ms"]) > 0.2
        ):
            break
    else:
        pytest.fail("in 20 s the explorer never flew a leg at 0.2 m/s with a fix")
    last = done.senses[1]
    held = explorer.hold_terms["v"] + explorer.hold_terms["w"]
    assert np.linalg.norm(held) > 0.01  # a command worth holding
    hold_s = HALL.agent.navigation.hold_command_s
    tilts = []
    for i in range(1, round(0.5 / scenario.TICK_S)):  # the reference's IR goes dark; nothing else changes
        s = msgspec.structs.replace(
            last, tick=last.tick + i, sim_time_s=last.sim_time_s + scenario.TICK_S * i, detections=[]
        )
        out = explorer.step(s, [])
        assert out.terms["fix"] == 0.0 and out.mode == "waypoint"
        # what is not obstacle avoidance (the proximity sensors still see the base beside it)
        tilts.append(
            (
                scenario.TICK_S * (i - 1),
                math.hypot(out.pitch_rad - out.terms["pitch_oa"], out.roll_rad - out.terms["roll_oa"]),
            )
        )
    kept = [t for gap, t in tilts if gap < hold_s - 1e-9]
    level = [t for gap, t in tilts if gap >= hold_s + 1e-9]
    assert kept and min(kept) > 0.005  # the last command, held
    assert level and max(level) < 1e-9  # then level, but for avoidance


def test_an_explorer_that_cannot_reach_its_spot_reports_it_after_spot_reach_s():
    view = scenario.agent_view(HALL, 1)
    ex = swarm_explorer(view, np.random.default_rng(1))
    rules = ex.rules
    ex.ref, ex.mode = 0, M.WAYPOINT
    ex.waypoints.waypoints = (Waypoint((2.0, 0.0, 0.0)), Waypoint((4.0, 0.0, 1.934), perch=True, final=True))
    ex.waypoints.leg_b = np.array([4.0, 0.0, 1.934])
    reach_s = HALL.agent.swarm.spot_reach_s

    def report_at(t_s):
        out = RoleOutput(mode="waypoint")
        rules._report_taken_spot(ex, sense(1, round(t_s / 0.02), altitude=1.0, flags=0), out)
        return [p for o in out.tx if isinstance(p := pk.decode(o.payload), pk.SpotTaken)]

    assert report_at(10.0) == []  # the leg is new: it starts counting
    assert report_at(10.0 + reach_s - 2.0) == []
    # Out of reach for spot_reach_s, then blocked for one report period: the guide hears which spot.
    assert report_at(10.0 + reach_s + 0.5) == []
    (report,) = report_at(10.0 + reach_s + 1.6)
    assert report.direction_rad == pytest.approx(0.0, abs=0.01)
    # A new leg (the guide offered another spot) starts the count again.
    ex.waypoints.waypoints = (Waypoint((0.0, 3.0, 1.934), perch=True, final=True),)
    assert report_at(10.0 + reach_s + 3.0) == []


def test_only_robots_in_flight_in_its_altitude_band_push_an_explorer_on_a_leg():
    ex = swarm_explorer(scenario.agent_view(HALL, 1), np.random.default_rng(1))
    ex.beacons[3] = None  # a beacon it has heard of: it hangs still, the proximity field sees it
    # Robot 5 is 1.1 sin(0.52) = 0.55 m above: two explorers that far apart in altitude crashed
    # (generated floor 9), the bodies are 0.566 m tall. Robot 6 is sin(0.7) = 0.64 m above, in
    # the margin for the elevation's noise; robot 4 is 1.2 sin(0.7) = 0.77 m above, out.
    robots = [(2, 1.0, 0.5, 0.2), (5, 1.1, -0.4, 0.52), (6, 1.0, 1.5, 0.7), (4, 1.2, 1.0, 0.7), (3, 1.0, 2.0, 0.0)]
    frame = sense(1, 0, robots, altitude=1.0, flags=0)
    ex.mode = M.WAYPOINT
    nearby = sorted(ex._robots_nearby(frame), key=lambda hb: hb[1])
    assert nearby == [
        pytest.approx((1.1 * math.cos(0.52), -0.4)),
        pytest.approx((math.cos(0.2), 0.5)),
        pytest.approx((math.cos(0.7), 1.5)),
    ]
    for mode in (M.TAKEOFF, M.HOLD, M.PERCH_CLIMB):  # the neighbours are meant to be close there
        ex.mode = mode
        assert ex._robots_nearby(frame) == []


def test_a_robot_the_shared_channel_hides_for_a_few_cycles_still_counts():
    # In a crowd the IR channel shows each robot only every few cycles: one seen at tick 10
    # still counts, where it was seen, up to ROBOT_MEMORY_TICKS later, and not after.
    ex = swarm_explorer(scenario.agent_view(HALL, 1), np.random.default_rng(1))
    ex.mode = M.WAYPOINT
    assert ex._robots_nearby(sense(1, 10, [(2, 1.0, 0.5, 0.0)], altitude=1.0, flags=0)) == [(1.0, 0.5)]
    for tick in range(11, 11 + ROBOT_MEMORY_TICKS):
        assert ex._robots_nearby(sense(1, tick, [], altitude=1.0, flags=0)) == [(1.0, 0.5)], tick
    assert ex._robots_nearby(sense(1, 11 + ROBOT_MEMORY_TICKS, [], altitude=1.0, flags=0)) == []
    # a newer sighting replaces the old one
    ex._robots_nearby(sense(1, 30, [(2, 1.0, 0.5, 0.0)], altitude=1.0, flags=0))
    assert ex._robots_nearby(sense(1, 31, [(2, 0.8, 0.4, 0.0)], altitude=1.0, flags=0)) == [(0.8, 0.4)]


def test_a_spot_in_front_of_a_door_goes_out_flagged_so_it_may_neighbour_a_beacon():
    d = (1.0, -0.5, 0.0)
    assert NavSignal(EXPAND, d).as_nav() == (d, pk.NAV_PERCH)
    assert NavSignal(EXPAND, d, door=True).as_nav() == (d, pk.NAV_PERCH | pk.NAV_DOOR)
    role = BeaconRole(5, wire.Role.BEACON, HALL.agent, lambda sense: NavSignal(EXPAND, d, door=True).as_nav())
    explorer = (9, 2.0, 0.5, -0.3)
    out = role.step(perched(5, 3, [explorer]), [Heard(9, int(wire.Medium.RADIO), 2, pk.NavRequest())])
    ((_o, info),) = [(o, p) for o in out.tx if isinstance(p := pk.decode(o.payload), pk.NavInfo)]
    assert info.valid and info.perch and info.flags & pk.NAV_DOOR
    assert info.nav_m == pytest.approx(d, abs=0.01)
