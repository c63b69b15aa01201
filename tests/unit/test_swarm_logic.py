"""The swarm behaviour of beacons and explorers (Sect. III-B), pure and tick-driven.

Most tests drive `BeaconLogic` with hand-made sense frames. The floor tests at the end put
several beacons on a plan of walls (`PureFloor`): each one's sense frame is computed from
the walls and the other beacons' true positions (IR detections with eq. 2's clockwise
bearings, distance scanner rays), its hop packets reach the beacons in IR range and line
of sight at the next hop period, and a new beacon perches wherever the network's
navigation signals lead an explorer from the base (the flight itself is the flight
engineer's, tested elsewhere). All beacons share heading 0, as the yaw controller makes
them do, so body axes are world axes.
"""

import dataclasses
import math

import numpy as np
import pytest

from swarmbed.agent import sectors
from swarmbed.agent.hop_counts import FLAG_EDGE, FLAG_LEAVING, UNKNOWN, HopPacket
from swarmbed.agent.swarm import (
    EXPAND,
    HOLD,
    PASS,
    BeaconLogic,
    ExplorerNavigation,
    launch_time_s,
    mask_robots,
)
from swarmbed.core import geometry, wire
from swarmbed.core.agent_params import SwarmParams
from swarmbed.core.scenario import Room
from swarmbed.tools import coverage

P = SwarmParams()
PERIOD = P.hop_period_ticks
TICK_S = 0.02
PERCHED_Z_M = 2.5 - 0.566  # a perched eye-bot's base, under a 2.5 m ceiling


def det(emitter_id, range_m, bearing_rad, elevation_rad=0.0):
    return wire.IrDetection(emitter_id, range_m, bearing_rad, elevation_rad)


def sense(tick, proximity=(3.0,) * 8, detections=(), scanner=(), altitude_m=PERCHED_Z_M, flags=wire.FLAG_PERCHED):
    return wire.Sense(
        robot_id=9,
        tick=tick,
        sim_time_s=tick * TICK_S,
        detections=list(detections),
        proximity_m=list(proximity),
        altitude_m=altitude_m,
        ceiling_m=2.5 - 0.566 - altitude_m,
        flags=flags,
        battery_frac=1.0,
        rx_expected=0,
        scanner_m=list(scanner),
    )


def run_beacon(logic, frames, packets_every_period):
    """Step `logic` through `frames` hop periods; neighbours' packets arrive every period."""
    out = None
    for i in range(frames):
        out = logic.step(sense(i * PERIOD, **packets_every_period.get("sense", {})), packets_every_period["packets"])
    return out


# -- hand-made frames ------------------------------------------------------------------


def test_edge_beacon_guides_to_the_empty_sector_at_the_spacing():
    # In a corridor along the nose, the neighbour it came from 4 m behind.
    logic = BeaconLogic(9, P)
    behind = det(3, 4.0, math.pi)
    corridor = (3.0, 2.4, 1.7, 2.4, 3.0, 2.4, 1.7, 2.4)
    for i in range(5):
        out = logic.step(sense(i * PERIOD, corridor, [behind]), [HopPacket(3, fwd=2, rev=2, demand=2)])
    assert out.nav.kind == EXPAND and out.nav.perch
    assert out.nav.d_m == pytest.approx((P.beacon_spacing_m, 0.0, 0.0), abs=1e-9)
    assert out.rev == 1 and out.demand == 1 and out.fwd == 3 and out.mode == "edge"
    assert out.hop.flags & FLAG_EDGE


def test_a_spot_that_adds_no_new_floor_is_not_offered():
    """A corridor along the nose, the neighbour it came from 4 m behind, another 6.5 m ahead:
    the spot 4 m out keeps min_spot_gap_m from both (from the one ahead just: 2.5 m), but the
    one ahead covers what it would."""
    s = np.abs(np.sin(sectors.reading_angles(32)))
    corridor = np.minimum(8.0, np.divide(1.0, s, out=np.full(32, np.inf), where=s > 1e-9)).tolist()
    behind, ahead = det(3, 4.0, math.pi), det(4, 6.5, 0.0)
    packets = [HopPacket(3, fwd=2, rev=2, demand=2), HopPacket(4, fwd=4, rev=2, demand=2)]

    def settle(params, detections):
        logic = BeaconLogic(9, params)
        for i in range(8):
            out = logic.step(sense(i * PERIOD, scanner=corridor, detections=detections), packets)
        return logic, out

    assert P.min_spot_gap_m <= 6.5 - P.beacon_spacing_m
    _, out = settle(P, [behind, ahead])
    assert out.nav.kind != EXPAND and out.mode == "relay"
    _, out = settle(dataclasses.replace(P, min_new_floor_m2=0.0), [behind, ahead])  # the paper's rule
    assert out.nav.kind == EXPAND and out.nav.d_m[:2] == pytest.approx((P.beacon_spacing_m, 0.0), abs=1e-9)
    logic, out = settle(P, [behind])  # nobody ahead: the corridor there is new
    assert out.nav.kind == EXPAND and out.mode == "edge"
    ranges = logic.smoothed_ranges()
    spot = (P.beacon_spacing_m, 0.0)
    assert (
        sectors.new_floor_m2(ranges, spot, [(-4.0, 0.0)], P.coverage_radius_m, logic.range_cap_m) >= P.min_new_floor_m2
    )
    # Offered, the spot is kept down to half the floor: the beacon ahead leaves it 1.5 m^2.
    left_m2 = sectors.new_floor_m2(ranges, spot, [(-4.0, 0.0), (6.5, 0.0)], P.coverage_radius_m, logic.range_cap_m)
    assert P.min_new_floor_m2 / 2 <= left_m2 < P.min_new_floor_m2
    for i in range(8, 16):
        out = logic.step(sense(i * PERIOD, scanner=corridor, detections=[behind, ahead]), packets)
    assert out.nav.kind == EXPAND and out.mode == "edge"


def test_a_spot_at_the_threshold_is_kept_within_the_slack_not_past_it():
    """Generated floor 7's lobby beacon had a wall 3.30-3.33 m ahead: a spot 2.50-2.53 m out,
    against min_spot_gap_m = 2.5. Offered and withdrawn as the readings' noise went, it swung
    the gradient of every beacon downhill of it. Offered once, a spot is kept while within
    SPOT_SLACK_M of the threshold, and given up when it falls further, or is reported taken."""
    from swarmbed.agent.swarm import SPOT_SLACK_M

    # The walls 1.5 m round leave such a spot next to no new floor: the distances alone are tested.
    logic = BeaconLogic(9, dataclasses.replace(P, min_new_floor_m2=0.0))

    def scan(ahead_m):
        r = [1.5] * 32
        r[31] = r[0] = r[1] = ahead_m  # three rays: an empty sector of 0.59 rad at the nose
        r[16] = 4.0  # one ray behind reaches farther: the nose's wall is no sensor's reach
        return r

    def modes(ahead_m, ticks, start):
        out = []
        for tick in range(start, start + ticks):
            o = logic.step(sense(tick, scanner=scan(ahead_m)), [])
            if o.hop is not None:
                out.append(o.mode)
        return out

    assert P.min_spot_gap_m + P.wall_margin_m == pytest.approx(3.3) and SPOT_SLACK_M == pytest.approx(0.3)
    assert modes(3.31, 100, 0)[-1] == "edge"  # a spot 2.51 m out
    assert logic.spot_m == pytest.approx(2.51)
    assert set(modes(3.29, 100, 100)) == {"edge"}  # 2.49 m: no new spot, but the one offered is kept
    assert logic.spot_m == pytest.approx(2.49)
    assert modes(3.01, 100, 200)[-1] == "edge"  # 2.21 m: still within the slack
    assert modes(2.99, 100, 300)[-1] == "relay"  # 2.19 m: past it
    assert modes(3.29, 100, 400)[-1] == "relay"  # and 2.49 m is no new spot
    assert modes(3.31, 100, 500)[-1] == "edge"
    assert modes(3.29, 100, 600)[-1] == "edge"
    logic.note_spot_taken(0.0, 700 * TICK_S)  # an explorer found it taken: the kept spot goes too
    assert set(modes(3.29, 30, 700)) == {"relay"}


def test_no_empty_sector_points_to_the_neighbour_with_the_lowest_reverse_count():
    # A dead end: walls all round within the threshold, two neighbours, B nearer the edge.
    logic = BeaconLogic(9, P, cruise_m=1.0)
    a, b = det(3, 4.0, math.pi), det(4, 4.0, math.pi / 2, elevation_rad=0.0)
    packets = [HopPacket(3, fwd=2, rev=4, demand=4), HopPacket(4, fwd=4, rev=2, demand=2)]
    for i in range(5):
        out = logic.step(sense(i * PERIOD, (1.5,) * 8, [a, b]), packets)
    assert out.nav.kind == PASS and out.nav.via_id == 4 and not out.nav.perch
    x, y, z = out.nav.d_m
    assert (x, y) == pytest.approx((0.0, -4.0), abs=1e-9)  # clockwise 90 deg: to the right
    assert z == pytest.approx(1.0 - PERCHED_Z_M)  # down to the explorers' cruise height
    assert out.rev == 3 and out.fwd == 3 and out.mode == "relay"


def test_past_rh_max_the_demand_gradient_points_the_way():
    logic = BeaconLogic(9, SwarmParams(rh_max=3))
    packets = [HopPacket(3, fwd=2, rev=UNKNOWN, demand=9), HopPacket(4, fwd=4, rev=UNKNOWN, demand=5)]
    for i in range(5):
        out = logic.step(sense(i * PERIOD, (1.5,) * 8, [det(3, 4.0, math.pi), det(4, 4.0, 0.0)]), packets)
    assert out.rev == UNKNOWN and out.demand == 6
    assert out.nav.kind == PASS and out.nav.via_id == 4


def test_nothing_known_means_hold():
    logic = BeaconLogic(9, P)
    out = logic.step(sense(0, (1.5,) * 8), [])
    assert out.nav.kind == HOLD and out.nav.d_m is None


def test_a_far_beacon_marks_no_sector_but_still_keeps_the_spot_away():
    # Open area; a neighbour 6 m ahead (beyond beacon_sector_range_m, like a lattice diagonal)
    # marks no sector, yet the spot 4 m ahead would be 2 m from it: refused, the next cardinal.
    logic = BeaconLogic(9, P)
    for i in range(5):
        out = logic.step(sense(i * PERIOD, (3.0,) * 8, [det(3, 6.0, 0.0)]), [HopPacket(3, fwd=2, rev=1)])
    assert (logic.labels == sectors.EMPTY).all()
    assert out.nav.kind == EXPAND and out.nav.direction_rad == pytest.approx(math.pi / 2)
    # A neighbour at a lattice diagonal (5.66 m at 45 deg) leaves the nose free.
    logic = BeaconLogic(9, P)
    for i in range(5):
        out = logic.step(
            sense(i * PERIOD, (3.0,) * 8, [det(3, 4 * math.sqrt(2), math.pi / 4)]), [HopPacket(3, fwd=2, rev=1)]
        )
    assert out.nav.direction_rad == 0.0 and out.nav.d_m[:2] == pytest.approx((4.0, 0.0))


def test_an_explorer_crossing_a_ray_is_not_a_wall():
    logic = BeaconLogic(9, P)
    corridor = (3.0, 2.4, 1.7, 2.4, 3.0, 2.4, 1.7, 2.4)
    packets = [HopPacket(3, fwd=2, rev=2)]
    behind = det(3, 4.0, math.pi)
    for i in range(3):
        logic.step(sense(i * PERIOD, corridor, [behind]), packets)
    # An explorer (no hop packets: not a beacon) hovers 1.2 m ahead, 0.35 m lower: its body shortens ray 0.
    blocked = (1.2,) + corridor[1:]
    for i in range(3, 20):
        out = logic.step(sense(i * PERIOD, blocked, [behind, det(17, 1.2, 0.05, -0.3)]), packets)
    assert out.nav.kind == EXPAND and out.nav.direction_rad == 0.0
    # The same short reading with no robot seen there is a wall.
    logic = BeaconLogic(9, P)
    for i in range(5):
        out = logic.step(sense(i * PERIOD, blocked, [behind]), packets)
    assert out.nav.kind == PASS
    # ...and so it is with a robot seen there far below the sensor's plane (1.2 m x sin 0.6 = 0.68 m
    # lower, more than a body height): it cannot be what shortens the ray.
    logic = BeaconLogic(9, P)
    for i in range(20):
        out = logic.step(sense(i * PERIOD, blocked, [behind, det(17, 1.2, 0.05, -0.6)]), packets)
    assert out.nav.kind == PASS


def test_mask_robots_hides_only_readings_a_detected_robot_explains():
    r = mask_robots([1.2, 3.0, 1.0, 3.0, 3.0, 3.0, 3.0, 3.0], [det(17, 1.25, 0.1)])
    assert math.isnan(r[0]) and r[2] == 1.0 and np.isfinite(r[1:]).all()


def test_failed_proximity_claims_no_empty_space():
    logic = BeaconLogic(9, P)
    packets = [HopPacket(3, fwd=2, rev=2)]
    for i in range(5):
        out = logic.step(sense(i * PERIOD, (3.0,) * 8, [det(3, 4.0, math.pi)], flags=wire.FLAG_PROX_FAILED), packets)
    assert out.nav.kind == PASS and out.mode == "relay" and out.rev == 3


def test_departed_neighbour_leaves_an_explored_sector_not_an_empty_one():
    logic = BeaconLogic(9, P)
    corridor = (3.0, 2.4, 1.7, 2.4, 3.0, 2.4, 1.7, 2.4)
    ahead, behind = det(4, 4.0, 0.0), det(3, 4.0, math.pi)
    for i in range(5):
        out = logic.step(
            sense(i * PERIOD, corridor, [ahead, behind]), [HopPacket(3, fwd=2, rev=3), HopPacket(4, fwd=4, rev=2)]
        )
    assert out.nav.kind == PASS and out.nav.via_id == 4
    # 4 redeploys: announces it, then flies away.
    out = logic.step(
        sense(5 * PERIOD, corridor, [behind]), [HopPacket(3, fwd=2, rev=3), HopPacket(4, flags=FLAG_LEAVING)]
    )
    for i in range(6, 12):
        out = logic.step(sense(i * PERIOD, corridor, [behind]), [HopPacket(3, fwd=2, rev=UNKNOWN)])
    assert logic.explored_rad == [pytest.approx(0.0, abs=1e-6)]
    assert out.nav.kind != EXPAND and out.mode in ("relay", "terminated")
    # A neighbour killed instead (silent, no notice) leaves a hole to refill.
    logic = BeaconLogic(9, P)
    for i in range(5):
        logic.step(
            sense(i * PERIOD, corridor, [ahead, behind]), [HopPacket(3, fwd=2, rev=3), HopPacket(4, fwd=4, rev=2)]
        )
    silent_periods = int(P.silent_neighbour_s / (PERIOD * TICK_S)) + 2
    for i in range(5, 5 + silent_periods):
        out = logic.step(sense(i * PERIOD, corridor, [behind]), [HopPacket(3, fwd=2, rev=UNKNOWN)])
    assert out.nav.kind == EXPAND and out.nav.direction_rad == 0.0 and out.rev == 1


def test_hop_packets_go_out_once_per_period():
    logic = BeaconLogic(9, P, is_base=True)
    sent = [logic.step(sense(t, altitude_m=0.0, flags=wire.FLAG_LANDED), []).hop is not None for t in range(3 * PERIOD)]
    assert sum(sent) == 3 and sent[0] and sent[PERIOD]


def test_launch_schedule_by_slot():
    p = SwarmParams(first_launch_s=1.0, launch_interval_s=7.5)
    assert [launch_time_s(k, p) for k in range(3)] == [1.0, 8.5, 16.0]
    assert launch_time_s(-1, p) == math.inf


def test_explorer_heads_downhill_on_the_reverse_gradient():
    nav = ExplorerNavigation(20, P)
    heard = [HopPacket(0, fwd=1, rev=4), HopPacket(1, fwd=2, rev=3), HopPacket(2, fwd=2, rev=3)]
    frame = sense(0, detections=[det(0, 1.0, 0.0), det(1, 5.0, 0.3), det(2, 3.0, -0.3)], altitude_m=1.0, flags=0)
    advice = nav.step(frame, heard)
    assert (advice.head_for, advice.by, advice.count) == (2, "reverse", 3)  # tie on rev: the nearer one
    # Past RH_MAX everywhere: the demand gradient; nothing to do anywhere: home to the base.
    nav = ExplorerNavigation(20, P)
    advice = nav.step(frame, [HopPacket(0, fwd=1, demand=9), HopPacket(1, fwd=2, demand=8)])
    assert (advice.head_for, advice.by) == (1, "demand")
    nav = ExplorerNavigation(20, P)
    advice = nav.step(frame, [HopPacket(0, fwd=1), HopPacket(1, fwd=2)])
    assert (advice.head_for, advice.by) == (0, "forwards")
    assert ExplorerNavigation(20, P).step(frame, []).head_for == -1


def test_explorer_does_not_perch_where_a_beacon_already_is():
    nav = ExplorerNavigation(20, P)
    heard = [HopPacket(5, fwd=3, rev=1)]
    assert nav.step(sense(0, detections=[det(5, 4.0, 0.0)], altitude_m=1.0, flags=0), heard).head_for == 5
    assert nav.spot_is_free(sense(0, altitude_m=1.0, flags=0))
    # Arrived under the spot, but another explorer perched there first (it now sends hop packets).
    heard = [HopPacket(5, fwd=3, rev=2), HopPacket(6, fwd=4, rev=1)]
    nav.step(sense(10, detections=[det(6, 1.0, 0.2, 1.2)], altitude_m=1.0, flags=0), heard)
    # The IR sensor misses it straight overhead for a few frames: still not free.
    nav.step(sense(12, altitude_m=1.0, flags=0), heard)
    assert not nav.spot_is_free(sense(12, altitude_m=1.0, flags=0))
    # An explorer (never heard as a beacon) nearby does not block the spot.
    nav = ExplorerNavigation(20, P)
    nav.step(sense(0, detections=[det(7, 0.8, 0.0)], altitude_m=1.0, flags=0), [HopPacket(5, fwd=3, rev=1)])
    assert nav.spot_is_free(sense(0, altitude_m=1.0, flags=0))


def test_a_robot_seen_just_before_it_became_a_beacon_takes_the_spot():
    # Explorer 6 is seen climbing to the spot, then perches and is heard as a beacon while the
    # IR sensor misses it straight overhead: the spot is taken (ranges are remembered raw).
    nav = ExplorerNavigation(20, P)
    heard = [HopPacket(5, fwd=3, rev=1)]
    nav.step(sense(0, detections=[det(5, 4.0, 0.0), det(6, 0.9, 0.1, 1.2)], altitude_m=1.0, flags=0), heard)
    nav.step(sense(5, detections=[det(5, 4.0, 0.0)], altitude_m=1.0, flags=0), [*heard, HopPacket(6, fwd=4, rev=2)])
    assert not nav.spot_is_free(sense(5, altitude_m=1.0, flags=0))
    assert nav.beacon_near(sense(5, altitude_m=1.0, flags=0), (0.3, 0.0), 0.5) == 6


# -- several beacons on a floor plan ---------------------------------------------------


class PureFloor:
    """Beacons at fixed positions on a plan of walls, stepped once per hop period."""

    def __init__(self, walls, base_xy, params=P, ir_range_m=7.0, rays=32, scanner_max_m=8.0):
        self.walls = geometry.as_segments(walls)
        self.params = params
        self.ir_range_m = ir_range_m
        self.rays = rays
        self.scanner_max_m = scanner_max_m
        self.xy: dict[int, np.ndarray] = {}
        self.z: dict[int, float] = {}
        self.logic: dict[int, BeaconLogic] = {}
        self.inbox: dict[int, list[HopPacket]] = {}
        self.silent: set[int] = set()
        self.tick = 0
        self.redeployed: list[tuple[float, int, int]] = []  # (time, id, fwd when it left)
        self.ever: list[np.ndarray] = []  # every place a beacon perched, redeployed or not: the floor seen
        self.next_id = 1
        self._links: dict = {}
        self._frames: dict = {}
        self.add(base_xy, base=True)

    def add(self, xy, base=False, k=None):
        k = (0 if base else self.next_id) if k is None else k
        self.next_id = max(self.next_id, k + 1)
        self.xy[k] = np.asarray(xy, dtype=float)
        self.z[k] = 0.0 if base else PERCHED_Z_M
        self.logic[k] = BeaconLogic(k, self.params, is_base=base)
        self.inbox[k] = []
        self.ever.append(self.xy[k])
        return k

    def kill(self, k) -> np.ndarray:
        """Robot k dies where it hangs: it sends nothing, and a dead robot emits no IR. Its place."""
        self.silent.add(k)
        xy = self.xy.pop(k)
        for table in (self.z, self.logic, self.inbox):
            del table[k]
        return xy

    def hears(self, k, j):
        key = (min(k, j), max(k, j), tuple(self.xy[k]), tuple(self.xy[j]))
        if key not in self._links:  # beacons do not move: a link is computed once
            d = self.xy[j] - self.xy[k]
            r = math.hypot(math.hypot(*d), self.z[j] - self.z[k])
            self._links[key] = bool(
                r <= self.ir_range_m and geometry.line_of_sight(self.xy[k], self.xy[j], self.walls)[0]
            )
        return self._links[key]

    def sense(self, k):
        key = (k, tuple((j, *self.xy[j]) for j in sorted(self.xy) if j not in self.silent))
        if key not in self._frames:
            self._frames[key] = self._sense_now(k)
        dets, scan = self._frames[key]
        return wire.Sense(
            robot_id=k,
            tick=self.tick,
            sim_time_s=self.tick * TICK_S,
            detections=dets,
            proximity_m=[3.0] * 8,
            altitude_m=self.z[k],
            ceiling_m=PERCHED_Z_M - self.z[k],
            flags=wire.FLAG_PERCHED,
            battery_frac=1.0,
            rx_expected=0,
            scanner_m=scan,
        )

    def _sense_now(self, k):
        p = self.xy[k]
        dets = []
        for j in sorted(self.xy):
            if j == k or j in self.silent or not self.hears(k, j):
                continue
            dx, dy = self.xy[j] - p
            horizontal = math.hypot(dx, dy)
            bearing = sectors.wrap_2pi(-math.atan2(dy, dx))  # heading 0: clockwise from +x
            dz = self.z[j] - self.z[k]
            dets.append(det(j, math.hypot(horizontal, dz), bearing, math.atan2(dz, horizontal)))
        world = -sectors.reading_angles(self.rays)  # clockwise in the body is clockwise in the world
        scan = geometry.ray_distances(np.repeat(p[None], self.rays, 0), world, self.scanner_max_m, self.walls)
        return dets, list(scan)

    def step(self):
        self.tick += PERIOD
        outs = {k: self.logic[k].step(self.sense(k), self.inbox[k]) for k in sorted(self.logic) if k not in self.silent}
        self.inbox = {k: [] for k in self.logic}
        for k, out in outs.items():
            for j in sorted(self.logic):
                if out.hop is not None and j != k and self.hears(k, j):
                    self.inbox[j].append(out.hop)
        for k, out in outs.items():
            if out.redeploy:
                self.redeployed.append((self.tick * TICK_S, k, out.fwd))
                for table in (self.xy, self.z, self.logic, self.inbox):
                    del table[k]

    def run(self, seconds):
        for _ in range(round(seconds / (PERIOD * TICK_S))):
            self.step()

    def place_next(self, k=None, report_taken=False):
        """An explorer from the base follows the navigation signals and perches where one says so.

        With `report_taken`, one that finds a beacon at its spot (within `spot_taken_m`, or
        less beside a door) tells the guide, as explorers do, and the next explorer goes.
        """
        for _attempt in range(20 if report_taken else 1):
            at, visited = 0, set()
            while at not in visited:  # while counts climb to nowhere, signals can go round in circles
                visited.add(at)
                nav = self.logic[at].nav
                if nav.kind == EXPAND:
                    spot = self.xy[at] + np.array(nav.d_m[:2])
                    near_m = self.params.door_spot_taken_m if nav.door else self.params.min_spot_gap_m
                    if report_taken and not nav.door:
                        near_m = self.params.spot_taken_m
                    # An explorer sees the beacons in its line of sight, not those behind a wall.
                    if not any(
                        np.hypot(*(spot - q)) < near_m
                        and (not report_taken or geometry.line_of_sight(spot, q, self.walls)[0])
                        for q in self.xy.values()
                    ):
                        return self.add(spot, k=k)
                    if not report_taken:
                        return None
                    self.logic[at].note_spot_taken(nav.direction_rad, self.tick * TICK_S)
                    self.run(1.0)
                    break
                if nav.kind != PASS or nav.via_id not in self.logic:
                    return None
                at = nav.via_id
            else:
                return None
        return None

    def deploy(self, n, settle_s=2.0, report_taken=False):
        placed = []
        for _ in range(n):
            k = self.place_next(report_taken=report_taken)
            if k is None:
                break
            placed.append(k)
            self.run(settle_s)
        return placed

    def beacons_xy(self):
        return np.array([self.xy[k] for k in sorted(self.xy)])

    def connected(self):
        ids = sorted(self.xy)
        seen, todo = {ids[0]}, [ids[0]]
        while todo:
            k = todo.pop()
            for j in ids:
                if j not in seen and self.hears(k, j):
                    seen.add(j)
                    todo.append(j)
        return len(seen) == len(ids)


def box(x0, y0, x1, y1):
    return [(x0, y0, x1, y0), (x1, y0, x1, y1), (x1, y1, x0, y1), (x0, y1, x0, y0)]


def test_open_hall_grows_a_square_lattice():
    floor = PureFloor(box(0, 0, 24, 24), base_xy=(2.0, 2.0))
    floor.run(2.0)
    placed = floor.deploy(24)
    assert len(placed) == 24
    xy = floor.beacons_xy()
    score = coverage.lattice_score(xy)
    assert score.psi4 > 0.95 and score.spacing_m == pytest.approx(P.beacon_spacing_m, abs=0.05), score
    # On the lattice anchored at the base: every beacon at integer multiples of the spacing.
    offsets = (xy - xy[0]) / P.beacon_spacing_m
    assert np.abs(offsets - np.round(offsets)).max() < 1e-6
    assert floor.connected()


def test_corridor_fills_to_its_dead_end_then_nobody_leaves():
    walls = box(-2, -1.7, 22, 1.7)
    floor = PureFloor(walls, base_xy=(0.0, 0.0))
    floor.run(2.0)
    placed = floor.deploy(20)
    xs = sorted(floor.xy[k][0] for k in floor.xy)
    assert xs == pytest.approx([0.0, 4.0, 8.0, 12.0, 16.0, 20.0])
    assert len(placed) == 5  # then no empty space is left: no edge
    room = Room(walls=tuple(walls))
    assert coverage.coverage_fraction(room, floor.beacons_xy(), radius_m=3.0) > 0.95
    # Every reverse count climbs past RH_MAX, but with no empty space anywhere the demand
    # count stops too: redeploying would only take a covering network apart.
    floor.run(40.0)
    assert floor.redeployed == []
    assert {floor.logic[k].hops.rev for k in floor.logic} == {UNKNOWN}
    assert {floor.logic[k].hops.demand for k in floor.logic} == {UNKNOWN}


# A corridor east from the base; at x = 8 a long corridor branches north; the east one is
# a dead end at x = 22, met first (clockwise from the nose).
DEAD_END_WING = [
    (-2, -1.7, 22, -1.7),  # south wall, all along
    (-2, 1.7, 6.3, 1.7),  # north wall of the stem
    (9.7, 1.7, 22, 1.7),  # north wall of the dead-end wing
    (22, -1.7, 22, 1.7),  # the dead end
    (-2, -1.7, -2, 1.7),  # behind the base
    (6.3, 1.7, 6.3, 60),  # the north corridor
    (9.7, 1.7, 9.7, 60),
    (6.3, 60, 9.7, 60),
]


def test_dead_end_redeploys_from_its_tip_back_and_the_network_holds_together():
    params = SwarmParams(rh_max=3)
    floor = PureFloor(DEAD_END_WING, base_xy=(0.0, 0.0), params=params)
    floor.run(2.0)
    placed = floor.deploy(8)
    assert len(placed) == 8
    wing = {k for k in floor.xy if floor.xy[k][0] > 10.0}
    north = {k for k in floor.xy if floor.xy[k][1] > 2.0}
    assert len(wing) == 3 and len(north) == 3  # the wing, then three up the north corridor
    assert not any(floor.logic[k].expansion for k in wing)
    wing_x = {k: floor.xy[k][0] for k in wing}
    # The network has 9 robots and no explorer left: the wing is covered and more than
    # RH_MAX hops from the edge at the top of the north corridor. Its beacons redeploy, the
    # tip first, and each one perches at the edge in its turn.
    seen = coverage.CoverageMap(
        Room(walls=tuple(DEAD_END_WING), free_area=((-2, -1.7, 22, 1.7), (6.3, 1.7, 9.7, 60))), 3.0
    )
    seen.update(floor.beacons_xy())
    order = []
    for _ in range(int(60 / (PERIOD * TICK_S))):
        before = len(floor.redeployed)
        floor.step()
        for _, k, fwd in floor.redeployed[before:]:
            order.append((k, fwd))
            assert floor.place_next(k=k) == k  # it flies off, down the demand gradient to the edge
            assert floor.xy[k][1] > 2.0
        assert floor.connected()
        seen.update(floor.beacons_xy())
    assert [k for k, _ in order[:3]] == sorted(wing, key=lambda k: -wing_x[k])  # from the far end back
    assert 0 not in [k for k, _ in order]
    # The wing's tips left in decreasing forward count, then the stem stayed: it carries the path.
    fwds = [f for _, f in order[:3]]
    assert fwds == sorted(fwds, reverse=True)
    # Where the wing was is explored: nobody was sent back there.
    assert all(floor.xy[k][0] < 10.0 for k in floor.xy)
    assert seen.seen_fraction > coverage_without_redeploying(params)


def coverage_without_redeploying(params):
    floor = PureFloor(DEAD_END_WING, base_xy=(0.0, 0.0), params=SwarmParams(rh_max=params.rh_max, redeploy_after_s=1e9))
    floor.run(2.0)
    floor.deploy(8)
    floor.run(60.0)
    assert floor.redeployed == []
    room = Room(walls=tuple(DEAD_END_WING), free_area=((-2, -1.7, 22, 1.7), (6.3, 1.7, 9.7, 60)))
    return coverage.coverage_fraction(room, floor.beacons_xy(), 3.0)


def test_a_killed_beacon_leaves_a_hole_that_is_refilled_in_place():
    floor = PureFloor(box(0, 0, 24, 24), base_xy=(2.0, 2.0))
    floor.run(2.0)
    floor.deploy(15)
    victim = next(k for k in sorted(floor.xy) if np.allclose(floor.xy[k], (6.0, 6.0)))
    hole = floor.kill(victim)
    floor.run(P.silent_neighbour_s + 1.0)
    guides = [g for g in floor.logic if g in floor.xy and g != 0 and floor.logic[g].holes]
    assert guides, "no neighbour noticed the silence"
    assert all(floor.logic[g].refilling and floor.logic[g].nav.kind == EXPAND for g in guides)
    k = floor.place_next()
    # The hole comes first, whatever empty space lies elsewhere: the replacement perches
    # refill_offset_m from the lost robot's place (it still hangs there): beyond it, seen from its guide.
    assert k is not None
    assert np.hypot(*(floor.xy[k] - hole)) == pytest.approx(P.refill_offset_m, abs=0.05)
    assert np.hypot(*(floor.xy[k] - hole)) < P.beacon_spacing_m / 2  # the summary's "refilled"
    floor.run(2.0)
    assert not any(lg.holes for lg in floor.logic.values()), "a refilled hole is still offered"
    nxt = floor.place_next()
    assert nxt is None or np.hypot(*(floor.xy[nxt] - hole)) > P.beacon_spacing_m / 2


def test_without_hole_refilling_a_lost_neighbour_is_only_forgotten():
    params = dataclasses.replace(P, refill_holes=False)
    floor = PureFloor(box(0, 0, 24, 24), base_xy=(2.0, 2.0), params=params)
    floor.run(2.0)
    floor.deploy(15)
    victim = next(k for k in sorted(floor.xy) if np.allclose(floor.xy[k], (6.0, 6.0)))
    floor.kill(victim)
    floor.run(P.silent_neighbour_s + 1.0)
    assert not any(lg.holes for lg in floor.logic.values())
    assert all(victim not in lg.hops.neighbours.by_id for lg in floor.logic.values())


def test_swarm_modules_are_pure():
    import pathlib
    import subprocess
    import sys

    code = (
        "import sys; import swarmbed.agent.swarm, swarmbed.agent.sectors, swarmbed.agent.hop_counts, swarmbed.tools.coverage; "
        "bad = sorted(m for m in sys.modules if m.split('.')[0] in {'zenoh', 'asyncio', 'mcap', 'rerun'}); "
        "print(bad); sys.exit(1 if bad else 0)"
    )
    done = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=60)
    assert done.returncode == 0, done.stdout + done.stderr
    root = pathlib.Path(__file__).resolve().parents[2]
    for name in (
        "swarmbed/agent/swarm.py",
        "swarmbed/agent/sectors.py",
        "swarmbed/agent/hop_counts.py",
        "swarmbed/tools/coverage.py",
    ):
        text = (root / name).read_text()
        assert "import time" not in text and "import random" not in text, name


@pytest.mark.parametrize(("size_m", "beyond"), [(24.0, True), (7.0, False)])
def test_a_hole_is_refilled_beyond_the_lost_robot_unless_a_wall_is_near_behind_it(size_m, beyond):
    # The base at (2, 2) sends its first beacon 4 m east, to (6, 2): in the 24 m hall the
    # wall behind it is far, in the 7 m room 1 m behind it (less than the offset + wall margin).
    floor = PureFloor(box(0, 0, size_m, size_m), base_xy=(2.0, 2.0))
    floor.run(2.0)
    floor.deploy(2)
    victim = min((k for k in floor.xy if k != 0), key=lambda k: np.hypot(*(floor.xy[k] - (6.0, 2.0))))
    assert np.hypot(*(floor.xy[victim] - (6.0, 2.0))) < 0.3
    hole = floor.kill(victim)
    floor.run(P.silent_neighbour_s + 1.0)
    assert floor.logic[0].holes
    k = floor.place_next()
    assert k is not None
    dx = floor.xy[k][0] - hole[0]  # along the base's line to the hole
    assert dx == pytest.approx(P.refill_offset_m if beyond else -P.refill_offset_m, abs=0.05)


def test_a_robot_seen_a_few_cycles_ago_still_explains_the_reading_it_shortens():
    # The shared IR channel shows a crowd's robots every few cycles: robot 7, seen at tick 13
    # 1 m ahead, still hides the wall on ray 0 at the sample of tick 15 where it is not seen.
    # (A beacon samples from MASK_MEMORY_TICKS after its first frame, when it has seen its crowd.)
    logic = BeaconLogic(9, P)
    open_ranges = (3.0,) * 8
    blocked = (0.75,) + (3.0,) * 7
    logic.step(sense(0, proximity=open_ranges), [])
    logic.step(sense(10, proximity=open_ranges), [])
    logic.step(sense(13, proximity=blocked, detections=[det(7, 1.0, 0.0)]), [])
    logic.step(sense(15, proximity=blocked), [])
    assert logic._window[1][0] == -np.inf  # explained: never the window's maximum
    # ...but not for ever: at tick 30 (17 ticks on) the short reading is a wall
    logic.step(sense(30, proximity=blocked), [])
    assert logic._window[2][0] == pytest.approx(0.75)  # the third sample taken


def corridor_and_room_behind_a_door(door_x0_m):
    """A corridor east from the base, 2.4 m wide; north of it, a 5 m x 5 m room behind a 0.9 m door."""
    x0, x1, door = 4.0, 9.0, (door_x0_m, door_x0_m + 0.9)
    walls = [(-2, -1.2, 14, -1.2), (14, -1.2, 14, 1.2), (-2, 1.2, -2, -1.2)]
    walls += [(-2, 1.2, door[0], 1.2), (door[1], 1.2, 14, 1.2)]  # the corridor's north wall, with the door
    walls += [(x0, 1.2, x0, 6.2), (x0, 6.2, x1, 6.2), (x1, 6.2, x1, 1.2)]
    return walls, (x0, 1.2, x1, 6.2)


@pytest.mark.parametrize(("door_x0_m", "slant"), [(5.2, True), (6.0, True), (7.3, False)])
def test_a_room_behind_a_narrow_door_at_a_slant_gets_a_beacon(door_x0_m, slant):
    walls, (x0, y0, x1, y1) = corridor_and_room_behind_a_door(door_x0_m)

    def deployed(params):
        floor = PureFloor(walls, base_xy=(0.0, 0.0), params=params)
        floor.run(2.0)
        floor.deploy(12, report_taken=True)
        return [xy for xy in floor.beacons_xy() if x0 < xy[0] < x1 and y0 < xy[1] < y1]

    inside = deployed(P)
    assert inside, "no beacon behind the door"
    assert all(y > y0 + 0.5 for _x, y in inside)  # not hanging in the doorway
    if slant:
        # The paper's mapping function alone never sees the door: the corridor fills and stops.
        # (The door at 7.3 m is nearly overhead of the corridor's beacon at 8 m: at 1.2 m it
        # spans 0.7 rad, an empty sector wide enough for the mapping function too.)
        assert deployed(dataclasses.replace(P, gap_max_rays=0)) == []


def generated_floor_network(seed, params=P, explorers=39):
    """Generated floor `seed` (swarmbed scenario generate office) seen by beacons placed by explorers from the base.

    A beacon that redeploys flies on as an explorer: it is placed again (from the base, in
    this harness), up to three placements per explorer. Coverage and rooms count every
    place a beacon perched, as the sweep counts the floor seen.
    """
    from swarmbed.core import scenario
    from swarmbed.tools import floorplan

    f = floorplan.generate(seed)
    w, h = f.size_m
    floor = PureFloor([*f.walls, *box(0, 0, w, h)], base_xy=f.base_xy_m, params=params)
    floor.run(2.0)
    left = explorers
    for _placement in range(3 * explorers):
        if not left or floor.place_next(report_taken=True) is None:
            break
        gone = len(floor.redeployed)
        floor.run(2.0)
        left += len(floor.redeployed) - gone - 1
    xy = np.array(floor.ever)
    room = scenario.loads(f.to_toml(explorers + 1), f.name).room
    rooms = sum(any(x0 < x < x1 and y0 < y < y1 for x, y in xy) for x0, y0, x1, y1 in (r.rect for r in f.rooms))
    return coverage.coverage_fraction(room, xy, radius_m=3.0), rooms, len(f.rooms)


def test_on_generated_floors_the_beacons_find_the_rooms_behind_their_doors():
    """Four floors nobody tuned for, every parameter at its default: the network reaches behind
    the doors. Without doors (the paper's mapping function alone) it reaches a quarter of them
    fewer: the beacons hang where the sectors can see, and a door at a slant is none."""
    with_doors = [generated_floor_network(seed) for seed in (1, 2, 3, 4)]
    assert all(cov >= 0.85 for cov, _r, _n in with_doors), with_doors
    assert sum(r for _c, r, _n in with_doors) >= 0.8 * sum(n for _c, _r, n in with_doors), with_doors
    without = [generated_floor_network(seed, dataclasses.replace(P, gap_max_rays=0)) for seed in (1, 2, 3, 4)]
    rooms = sum(n for _c, _r, n in with_doors)
    assert sum(r for _c, r, _n in without) <= sum(r for _c, r, _n in with_doors) - 0.25 * rooms, (with_doors, without)


def test_a_robot_read_at_the_first_frame_before_it_was_seen_is_no_wall_for_good():
    """The base's first frame reads its own waiting cluster before any IR detection has come
    in (a crowd shows each robot only every few cycles): that reading must not be kept as the
    last unhidden one of its direction, or the base is walled in by its own explorers."""
    scan = [8.0] * 32
    scan[1] = 0.7  # a waiting explorer's body, 0.95 m away at the reading's direction
    logic = BeaconLogic(0, P, is_base=True)
    for tick in range(0, 200):
        seen = [det(5, 0.95, 2 * math.pi / 32)] if tick and tick % 4 == 0 else []  # seen 1 cycle in 4
        logic.step(sense(tick, detections=seen, scanner=scan, altitude_m=0.0, flags=0), [])
    assert logic.smoothed_ranges()[1] == pytest.approx(8.0)  # hidden behind a robot: as far as the sensor reaches
    assert logic.smoothed_ranges()[2] == pytest.approx(8.0)


def test_a_door_is_attended_only_by_a_beacon_seen_through_it():
    """A beacon beyond a door's wall but seen past the end of that wall (down a cross corridor)
    is behind another wall: it does not explore the room behind the door (floor 20's room-4)."""
    from swarmbed.agent.swarm import _seen_through

    door = sectors.Gap(0.0, 2.0, 5.0, 1.0, (0.0, 2.0), (0.0, 1.0))
    assert _seen_through(door, 0.2, 4.0)  # straight through the doorway
    assert _seen_through(door, 1.6, 5.0)  # through it, at a slant
    assert not _seen_through(door, -3.0, 4.0)  # the line of sight meets the wall line 1.5 m to the side
