"""The swarm behaviour of one robot (Sect. III-B): what a beacon tells explorers, where explorers go.

Robots are beacons or explorers. This module is the swarm half of both roles, pure and
tick-driven; the flight half (agent/flight.py and friends) flies whatever it decides.

`BeaconLogic`, while a robot is perched (or is the base), each tick:
  1. hears the hop-count packets of its neighbours (agent/hop_counts.py) and keeps the
     positions of the beacons among its IR detections, in its own frame;
  2. keeps its range readings over a window, so that an explorer crossing a ray does not
     look like a wall;
  3. every hop period: labels its surroundings and picks an expansion direction
     (agent/sectors.py; with none new, it keeps the spot it offered while that stays
     nearly acceptable, so noise does not make it an edge by turns), which makes it an
     edge beacon or not; updates its hop counts;
     a neighbour that fell silent without a leaving notice (killed, frozen, broken) left
     a hole, and the hole comes first: its place, `refill_offset_m` beyond it (short of
     it near a wall; the lost robot still hangs there), is the spot offered until a
     beacon is seen within half the spacing of it (the summary's "refilled") or an
     explorer reports a beacon there that this one cannot see;
     derives its navigation signal d^b for arriving explorers: the expansion spot at
     `beacon_spacing_m` ("expand": perch at the end), else the neighbour with the lowest
     reverse count ("pass": fly on to it), else the neighbour with the lowest demand count
     (past RH_MAX: the way to empty space far away), else nothing ("hold");
  4. decides to redeploy when its reverse count is past RH_MAX (its area is covered), the
     demand count says empty space remains somewhere and has held still for
     `redeploy_after_s` (so it is not a count still climbing to nowhere), and it is a tip
     of the network (no neighbour depends on it for its way to the base); it announces
     this for `leave_notice_s`, then lets go. Only tips leave, so a dead end empties from
     its far end back and the network never falls apart; with no empty space anywhere,
     nobody leaves and a covered floor stays covered.

`ExplorerNavigation`, while a robot flies: which beacon to head for (the lowest reverse
count heard: downhill to the edge), and whether the spot it is guided to is still free.

`launch_time_s`: explorers launch from the base one after another, `launch_interval_s`
apart, by launch slot.

Nothing here knows another robot's state except through its own sense frame and the
packets it heard. Frames: body x forward, y left, z up; bearings clockwise from the nose.
"""

from __future__ import annotations

import math
from collections.abc import Callable, Iterable, Sequence
from dataclasses import dataclass

import numpy as np

from swarmbed.agent import packets as pk
from swarmbed.agent import sectors
from swarmbed.agent.hop_counts import (
    FLAG_EDGE,
    FLAG_LEAVING,
    UNKNOWN,
    HopCounts,
    HopPacket,
    NeighbourTable,
)
from swarmbed.agent.obstacle_avoidance import ROBOT_HEIGHT_M
from swarmbed.core import wire
from swarmbed.core.agent_params import SwarmParams

EXPAND, PASS, HOLD = "expand", "pass", "hold"
ROBOT_MATCH_M = 0.6  # a short reading this close to an IR-detected robot's range is that robot, not a wall
ROBOT_RADIUS_M = 0.25  # angular size of a robot body when matching readings to detections
# A robot more than ROBOT_HEIGHT_M above or below is out of the range sensors' plane: it hides no wall.
RANGE_SAMPLE_TICKS = 5  # readings enter the smoothing window at 10 Hz: enough to see past a passing robot
SAME_DIRECTION_RAD = 0.2  # two reports of a taken spot this close in direction are about the same spot
SEEN_RECENTLY_S = 0.5  # an explorer remembers a beacon's range this long through IR dropouts below it
# A beacon masks its readings with the robots seen this many ticks back: in a crowd the shared
# IR channel shows each only every ceil(m / 13) cycles; an explorer moves < 0.2 m in 0.2 s,
# well within ROBOT_MATCH_M of where it was seen.
MASK_MEMORY_TICKS = 10
# A spot offered is kept while it is at most this much short of the distances a new one needs
# (`_kept_expansion`), and never nearer a beacon than `spot_taken_m`, where explorers refuse it.
SPOT_SLACK_M = 0.3
SEEN_THROUGH_MARGIN_M = 0.5  # a beacon seen this near a doorway's jambs may be seen through it (their estimate's error)


@dataclass(frozen=True)
class NavSignal:
    """A beacon's navigation signal d^b for the explorers it guides, in its own frame."""

    kind: str  # EXPAND: perch at the end of d; PASS: fly on to beacon `via_id`; HOLD: no guidance
    d_m: tuple[float, float, float] | None = None
    via_id: int = -1
    direction_rad: float | None = None  # clockwise from the nose
    door: bool = False  # EXPAND to a spot in front of a door: it may neighbour a beacon (`_gap_expansion`)

    @property
    def perch(self) -> bool:
        return self.kind == EXPAND

    def as_nav(self) -> tuple[tuple[float, float, float], int] | None:
        """(d^b, its NAV_PERCH / NAV_DOOR flags) or None: what agent/beacon_role.py's `NavSource` returns."""
        if self.d_m is None:
            return None
        return self.d_m, (pk.NAV_PERCH if self.perch else 0) | (pk.NAV_DOOR if self.door else 0)


HOLD_SIGNAL = NavSignal(HOLD)


@dataclass(frozen=True)
class BeaconOutput:
    hop: HopPacket | None  # broadcast over IR this tick; None between hop periods
    nav: NavSignal
    mode: str  # for telemetry: "refill", "edge", "relay", "terminated", "leaving", "redeploy"
    redeploy: bool  # let go of the ceiling now and fly as an explorer
    fwd: int
    rev: int
    demand: int
    event: int


@dataclass
class _Seen:
    """A neighbour beacon's position in this beacon's frame, averaged over its detections."""

    x_m: float
    y_m: float
    z_m: float
    samples: int = 1

    def add(self, x: float, y: float, z: float) -> None:
        # Farther than the IR noise explains (its bearing error grows with range): it moved.
        if math.hypot(x - self.x_m, y - self.y_m) > max(1.0, 0.3 * self.range_m):
            self.x_m, self.y_m, self.z_m, self.samples = x, y, z, 1
            return
        self.samples += 1
        w = 1.0 / min(self.samples, 50)  # a running mean that still follows a slow drift
        self.x_m += w * (x - self.x_m)
        self.y_m += w * (y - self.y_m)
        self.z_m += w * (z - self.z_m)

    @property
    def range_m(self) -> float:
        return math.hypot(self.x_m, self.y_m)

    @property
    def bearing_rad(self) -> float:
        return sectors.bearing_of(self.x_m, self.y_m)


def detection_xyz(d: wire.IrDetection) -> tuple[float, float, float]:
    """An IR detection as a body-frame point (eq. 2: (r cos α, −r sin α, z))."""
    horizontal = d.range_m * math.cos(d.elevation_rad)
    x, y = sectors.polar_to_xy(horizontal, d.bearing_rad)
    return x, y, d.range_m * math.sin(d.elevation_rad)


def readings_of(sense: wire.Sense) -> list[float] | None:
    """The ranges a beacon labels: the scanner where it has one, else proximity; None if failed.

    A proximity failure is taken to stop the scanner too (both see by reflection): the
    cautious reading of a flag that does not say which.
    """
    if sense.flags & wire.FLAG_PROX_FAILED:
        return None
    if sense.scanner_m:
        return list(sense.scanner_m)
    return list(sense.proximity_m) or None


def mask_robots(ranges_m: list[float], detections: Sequence[wire.IrDetection]) -> np.ndarray:
    """The readings with those explained by an IR-detected robot set to NaN (a robot moves; a wall stays).

    Only robots within a body height of the sensor's own level count: the range sensors
    look horizontally, so an explorer flying below a perched beacon cannot shorten its rays,
    and masking the wall behind it would open a sector that is not there.
    """
    r = np.asarray(ranges_m, dtype=float)
    d = np.array([(x.range_m, x.bearing_rad, x.elevation_rad) for x in detections]).reshape(-1, 3)
    d = d[np.abs(d[:, 0] * np.sin(d[:, 2])) < ROBOT_HEIGHT_M]
    if len(d) == 0:
        return r
    n = len(r)
    horizontal = d[:, 0] * np.cos(d[:, 2])
    width = math.pi / n + np.arctan2(ROBOT_RADIUS_M, np.maximum(horizontal, 1e-3))
    off = sectors.angular_distance(sectors.reading_angles(n)[None, :], d[:, 1:2])  # (D, n)
    hit = (off <= width[:, None]) & (np.abs(r[None, :] - horizontal[:, None]) <= ROBOT_MATCH_M)
    r[hit.any(axis=0)] = np.nan
    return r


class BeaconLogic:
    """The swarm behaviour of one perched beacon or of the base."""

    def __init__(self, robot_id: int, params: SwarmParams, *, is_base: bool = False, cruise_m: float = 1.0):
        self.robot_id = robot_id
        self.params = params
        self.is_base = is_base
        self.cruise_m = cruise_m  # explorers passing on fly at this altitude
        self.hops = HopCounts(robot_id, params, is_base=is_base)
        self.seen: dict[int, _Seen] = {}
        self.explored_rad: list[float] = []  # bearings of neighbours that redeployed from here
        self.holes: dict[int, tuple[float, float]] = {}  # lost neighbours: where they hung, own frame
        self.refilling = False  # the expansion spot is a hole's
        self.through_gap = False  # the expansion spot is by a door (`_gap_expansion`)
        self.door_front = False  # ...in front of it, where it may neighbour a beacon
        # Spots an explorer found taken or out of reach: (direction, closed until, a door's spot).
        self.closed: list[tuple[float, float, bool]] = []
        self._window_rows = max(1, params.range_window_ticks // RANGE_SAMPLE_TICKS)
        self._window: np.ndarray | None = None  # (rows, readings) ring of the latest samples
        self._window_filled = 0
        # (both sized with the window, when it is first made)
        self._clear = np.full(0, -np.inf)  # per direction, the latest reading no robot explained
        self._longest = np.full(0, -np.inf)  # per direction, the longest reading no robot explained, ever
        self.range_cap_m: float | None = None  # the longest smoothed reading so far: the sensor's reach
        self.labels: np.ndarray | None = None
        self.expansion: sectors.Expansion | None = None
        self.spot_m: float | None = None
        self.nav = HOLD_SIGNAL
        self._next_hop_tick: int | None = None
        self._terminated_since_s: float | None = None
        self._demand_held: tuple[int, float] | None = None  # (demand count, since when)
        self._leave_at_s: float | None = None
        self._recent: dict[int, tuple[wire.IrDetection, int]] = {}  # robot id -> (latest detection, tick)
        self._first_tick: int | None = None  # the first frame it labelled from

    # -- one tick ----------------------------------------------------------------------

    def step(self, sense: wire.Sense, heard: Iterable[HopPacket], *, target_seen: bool = False) -> BeaconOutput:
        now = sense.sim_time_s
        for packet in heard:
            self.hops.hear(packet, now)
        self._note_departures()
        self._note_beacons(sense)
        self._note_ranges(sense)
        hop = None
        if self._next_hop_tick is None or sense.tick >= self._next_hop_tick:
            self._next_hop_tick = sense.tick + self.params.hop_period_ticks
            hop = self._hop_period(sense, now, target_seen)
        redeploy = self._leave_at_s is not None and now >= self._leave_at_s
        return BeaconOutput(
            hop=hop,
            nav=self.nav,
            mode=self._mode(redeploy),
            redeploy=redeploy,
            fwd=self.hops.fwd,
            rev=self.hops.rev,
            demand=self.hops.demand,
            event=self.hops.event,
        )

    def note_spot_taken(self, direction_rad: float, now: float) -> None:
        """An explorer sent towards `direction_rad` found a beacon there that this one cannot see, or could not get there.

        That way is closed for `spot_retry_s`, and the next hop period picks another
        direction (or none). Not for good, as a redeployed neighbour's way is: the report
        may come of one explorer jostled in a crowd, or of a beacon seen at 1.9 m from the
        spot where this one reckons 2.6 m; closed for good, such a report shut floor 14's
        whole corridor behind its lobby. A door's spot closes only that door: a beacon
        sector around it would close the corridor beside it too.
        """
        d = sectors.wrap_2pi(direction_rad)
        e = self.expansion
        door = bool(
            self.through_gap and e is not None and sectors.angular_distance(d, e.direction_rad) <= SAME_DIRECTION_RAD
        )
        if not door:
            for k, (x, y) in list(self.holes.items()):
                if sectors.angular_distance(d, sectors.bearing_of(x, y)) <= SAME_DIRECTION_RAD:
                    del self.holes[k]  # refilled from elsewhere, out of this beacon's sight
        self._close(d, now, door)

    def close_door(self, direction_rad: float, now: float) -> None:
        """The spot through the door at `direction_rad` is not offered for `spot_retry_s` (an explorer was lost there)."""
        self._close(sectors.wrap_2pi(direction_rad), now, True)

    def _close(self, direction_rad: float, now: float, door: bool) -> None:
        # An explorer repeats its report every second: one entry per spot, its wait renewed.
        until = now + self.params.spot_retry_s
        self.closed = [c for c in self.closed if c[0] != direction_rad or c[2] != door]
        self.closed.append((direction_rad, until, door))

    # -- what it heard and saw ---------------------------------------------------------

    def _note_departures(self) -> None:
        for k in self.hops.neighbours.drain_departed():
            where = self.seen.pop(k, None)
            if where is not None:
                self.explored_rad.append(where.bearing_rad)
            # The network just changed: look again for `redeploy_after_s` before following
            # it, so a dead end empties one beacon after another, not in one rush.
            self._terminated_since_s = None

    def _note_beacons(self, sense: wire.Sense) -> None:
        known = self.hops.neighbours.by_id
        for d in sense.detections:
            if d.emitter_id in known:
                x, y, z = detection_xyz(d)
                if d.emitter_id in self.seen:
                    self.seen[d.emitter_id].add(x, y, z)
                else:
                    self.seen[d.emitter_id] = _Seen(x, y, z)

    def _note_ranges(self, sense: wire.Sense) -> None:
        # The shared IR channel shows a crowd's robots only every few cycles: a robot seen
        # within MASK_MEMORY_TICKS still explains the readings it shortens (it has not gone).
        self._recent.update({d.emitter_id: (d, sense.tick) for d in sense.detections})
        if self._first_tick is None:
            self._first_tick = sense.tick
        if sense.tick - self._first_tick < MASK_MEMORY_TICKS:
            # Not every robot nearby has been seen yet: a body read now would be taken for a
            # wall, and kept as the last unhidden reading of its direction for good (the
            # base's own waiting cluster, read at its first frame, walled it in).
            return
        ranges = readings_of(sense)
        if ranges is None:
            self._window = None  # a failed sensor: claim no empty space until it is back
            return
        if self._window is None or self._window.shape[1] != len(ranges):
            self._window = np.full((self._window_rows, len(ranges)), -np.inf)
            self._window_filled = 0
            self._clear = np.full(len(ranges), -np.inf)
            self._longest = np.full(len(ranges), -np.inf)
        elif sense.tick % RANGE_SAMPLE_TICKS:
            return
        # A reading a robot explains is -inf: it never wins the window's maximum.
        recent = []
        for k, (d, tick) in list(self._recent.items()):
            if sense.tick - tick <= MASK_MEMORY_TICKS:
                recent.append(d)
            else:
                del self._recent[k]
        row = np.nan_to_num(mask_robots(ranges, recent), nan=-np.inf)
        self._window[self._window_filled % self._window_rows] = row
        self._window_filled += 1
        seen = np.isfinite(row)
        self._clear[seen] = row[seen]
        np.maximum(self._longest, row, out=self._longest)

    def smoothed_ranges(self) -> np.ndarray | None:
        """Per direction, the longest reading of the window (robots crossing a ray do not shorten it).

        A direction hidden behind robots for the whole window reads what it last read
        unhidden (an explorer hovering at its spot must not move the spot it was sent to);
        never read unhidden, as far as the sensor has ever reached (or just empty, before
        it has reached anywhere).
        """
        if self._window is None:
            return None
        longest = self._window.max(axis=0)
        fill = self.range_cap_m if self.range_cap_m is not None else self.params.empty_threshold_m
        return np.where(np.isneginf(longest), np.where(np.isneginf(self._clear), fill, self._clear), longest)

    # -- every hop period --------------------------------------------------------------

    def _hop_period(self, sense: wire.Sense, now: float, target_seen: bool) -> HopPacket:
        self.hops.neighbours.forget_silent(now)
        for k in [k for k in self.seen if k not in self.hops.neighbours.by_id]:
            # Silent, and no leaving notice (that one is handled on arrival): lost.
            where = self.seen.pop(k)
            if self.params.refill_holes:
                self.holes[k] = (where.x_m, where.y_m)
        self._forget_filled_holes()
        self.closed = [c for c in self.closed if c[1] > now]
        if self._leave_at_s is not None:
            return self._leaving_packet()
        self.expansion, self.spot_m = self._expansion()
        edge = self.expansion is not None
        packet = self.hops.update(now, edge=edge, event_source=target_seen)
        self.nav = self._nav_signal(sense)
        self._consider_redeploying(now, edge)
        if self._leave_at_s is not None:  # announce it at once
            self.expansion, self.nav = None, HOLD_SIGNAL
            return self._leaving_packet()
        return packet

    def _leaving_packet(self) -> HopPacket:
        """The notice a redeploying beacon repeats: its last counts, flagged; nobody uses them any more."""
        h = self.hops
        flags = (h.flags & ~FLAG_EDGE) | FLAG_LEAVING
        return HopPacket(self.robot_id, h.fwd, h.rev, h.demand, h.event, flags)

    def _forget_filled_holes(self) -> None:
        """A hole is filled when its robot is heard again, or a beacon is seen within half the spacing of it."""
        near_m = self.params.beacon_spacing_m / 2
        for k, (x, y) in list(self.holes.items()):
            if k in self.hops.neighbours.by_id or any(
                math.hypot(s.x_m - x, s.y_m - y) < near_m for s in self.seen.values()
            ):
                del self.holes[k]

    def _hole_to_refill(self) -> tuple[sectors.Expansion, float] | None:
        """The nearest hole (its direction and the spot's distance), or None.

        Nearest first: the place next to this beacon is the one that reconnects the
        network; a farther one is refilled from there, or by the next explorer. The spot
        is `refill_offset_m` beyond the lost robot, seen from here, where the walls allow:
        its body, still hanging there, then lies towards this beacon, a direction the
        replacement does not expand into anyway. Short of it, the body would block the
        replacement's way on (its range sensors see it, and no IR explains it): in a
        corridor, the network would end there.
        """
        if not self.holes:
            return None
        p = self.params
        k = min(self.holes, key=lambda k: (math.hypot(*self.holes[k]), k))
        x, y = self.holes[k]
        direction = sectors.bearing_of(x, y)
        lost_m = math.hypot(x, y)
        beyond_m = lost_m + p.refill_offset_m
        ranges = self.smoothed_ranges()
        clear = False
        if ranges is not None and len(ranges):
            # The lost robot's body hides the wall behind it now. Walls stay where they are:
            # the longest reading ever seen that way is how far it was clear before the
            # robot came (never seen unhidden: the rays either side tell, as well as they can).
            ahead_m = sectors.range_towards(self._longest, direction)
            if not 0.0 <= ahead_m < math.inf:  # a ray never read unhidden (-inf, or nan_to_num's -1.8e308)
                step = 2 * math.pi / len(ranges)
                ahead_m = min(sectors.range_towards(ranges, direction + a) for a in (-step, step))
            far = self.range_cap_m is not None and ahead_m >= 0.95 * self.range_cap_m
            clear = far or ahead_m >= beyond_m + p.wall_margin_m
        spot = beyond_m if clear else max(lost_m - p.refill_offset_m, 0.0)
        return sectors.Expansion(direction, sectors.Sector(direction, 0.0), cardinal=False), spot

    def _expansion(self) -> tuple[sectors.Expansion | None, float | None]:
        found = self._sector_expansion()  # labels the surroundings, whatever comes first
        hole = self._hole_to_refill()
        self.refilling = hole is not None
        return hole if hole is not None else found

    def _sector_expansion(self) -> tuple[sectors.Expansion | None, float | None]:
        p = self.params
        ranges = self.smoothed_ranges()
        if ranges is None:
            self.labels = None
            return None, None
        top = float(np.max(ranges))
        self.range_cap_m = top if self.range_cap_m is None else max(self.range_cap_m, top)
        near = [s.bearing_rad for s in self.seen.values() if s.range_m <= p.beacon_sector_range_m]
        closed = [d for d, _, door in self.closed if not door]

        def labelled(threshold_m: float) -> np.ndarray:
            out = sectors.label_ranges(ranges, threshold_m)
            out = sectors.mark_sectors(out, near, p.beacon_sector_rad, sectors.BEACON)
            return sectors.mark_sectors(out, self.explored_rad + closed, p.beacon_sector_rad, sectors.EXPLORED)

        labels = labelled(p.empty_threshold_m)
        self.labels = labels
        # Deep enough for a spot at least min_spot_gap_m away, short of the wall behind it.
        deep = labelled(max(p.empty_threshold_m, p.min_spot_gap_m + p.wall_margin_m))
        beacons_xy = [(s.x_m, s.y_m) for s in self.seen.values()]

        def spot(direction: float) -> float:
            return sectors.spot_distance_m(ranges, direction, p.beacon_spacing_m, p.wall_margin_m, self.range_cap_m)

        kept_slack_m = min(SPOT_SLACK_M, max(p.min_spot_gap_m - p.spot_taken_m, 0.0))

        def accept(direction: float, kept: bool = False) -> bool:
            """Whether the spot that way may be offered; `kept`: it is offered already (`_kept_expansion`)."""
            s = spot(direction)
            gap_m = p.min_spot_gap_m - (kept_slack_m if kept else 0.0)
            if s < gap_m:  # too close to this beacon: the spot is already covered from here
                return False
            x, y = sectors.polar_to_xy(s, direction)
            if not all(math.hypot(x - bx, y - by) >= gap_m for bx, by in beacons_xy):
                return False
            # Ours: a spot must add floor no beacon covers yet (a spot kept, half as much: no flapping).
            need_m2 = p.min_new_floor_m2 * (0.5 if kept else 1.0)
            if need_m2 <= 0:
                return True
            return sectors.new_floor_m2(ranges, (x, y), beacons_xy, p.coverage_radius_m, self.range_cap_m) >= need_m2

        # (_kept_expansion reads the last period's expansion, refilling and through_gap: before
        # they are set again, below and in _expansion)
        found = sectors.choose_expansion(
            labels, p.min_empty_sector_rad, p.open_sector_rad, p.cardinal_clear_rad, accept, deep_labels=deep
        ) or self._kept_expansion(labels, accept)
        self.through_gap = self.door_front = False
        if found:
            return found, spot(found.direction_rad)
        return self._gap_expansion(ranges, labels, beacons_xy)

    def _kept_expansion(self, labels: np.ndarray, accept: Callable[[float, bool], bool]) -> sectors.Expansion | None:
        """With no new spot to offer: the sector spot offered last period, if acceptable within `SPOT_SLACK_M`.

        A new spot is accepted at `min_spot_gap_m` from this beacon and the others; the one
        offered is kept at that less the slack (but never nearer a beacon than `spot_taken_m`).
        Without it, a spot whose wall lies right at the threshold (a lobby beacon's wall
        3.30-3.33 m away: a spot 2.50-2.53 m out, generated floor 7) is offered and withdrawn
        as the readings' noise goes; the beacon is an edge one hop period and not the next,
        and the gradient of every beacon downhill of it swings to and fro: explorers flying a
        leg turned round each time theirs changed. Only the distances are relaxed, and the
        sector's width and depth are not asked again: the spot's own direction must still be
        empty. A refill's spot and a door's are not kept. Ours, beyond the paper.
        """
        e = self.expansion
        if e is None or self.refilling or self.through_gap:
            return None
        if sectors.label_at(labels, e.direction_rad) != sectors.EMPTY:
            # closed (an explorer found it taken), a neighbour redeployed that way, a beacon
            # beside it now, or a reading under empty_threshold_m that way
            return None
        return e if accept(e.direction_rad, True) else None

    def _gap_expansion(
        self, ranges: np.ndarray, labels: np.ndarray, beacons_xy: list[tuple[float, float]]
    ) -> tuple[sectors.Expansion | None, float | None]:
        """No sector to expand into: the first door (`sectors.gaps`) with an uncovered spot by it, or none.

        Ours, beyond the paper's mapping function. Each door offers two spots, in turn:

          - through it, seen within `door_incidence_rad` of square on and at least
            `min_opening_m` wide across the line of flight: on the line through the
            doorway's middle, `beacon_spacing_m` out where the space behind allows (a wall
            margin short of the far reading) and at least `gap_enter_m` inside, square to
            the wall, so that the beacon perching there does not hang in the doorway. Only
            the beacons beyond the door's wall keep it from a beacon: those this side do not
            see behind it;
          - in front of it, within `gap_front_reach_m`: `gap_front_m` back from its middle
            along its normal, at least `gap_front_gap_m` from any beacon (NAV_DOOR); the
            beacon that perches there sees the door square on and sends the next explorer
            through.

        A door `explored` already (a neighbour redeployed that way) is not offered, nor a
        spot an explorer lately found taken or out of reach (`closed`).
        """
        p = self.params
        known = None
        if self._window is not None:  # a direction never read unhidden is filled in: no jamb, no door
            known = np.isfinite(self._window.max(axis=0)) | np.isfinite(self._clear)
        closed = [d for d, _, door in self.closed if door]
        for gap in sectors.gaps(ranges, p.gap_jump_m, p.gap_max_rays, known, self.range_cap_m):
            if gap.near_m > p.beacon_spacing_m or gap.far_m < gap.near_m + p.gap_jump_m:
                continue
            if sectors.label_at(labels, gap.direction_rad) == sectors.EXPLORED:
                continue
            (mx, my), (nx, ny) = gap.middle_xy_m, gap.normal_xy
            # Beacons this side of the door's wall do not see behind it: only those beyond count.
            beyond = [b for b in beacons_xy if (b[0] - mx) * nx + (b[1] - my) * ny > 0]
            # One of them near the door and seen through it: the space behind is being explored
            # from elsewhere, so nobody need perch in front of this door to send explorers
            # through. (One seen past the end of the door's wall is behind another wall.)
            attended = any(
                math.hypot(bx - mx, by - my) <= p.beacon_spacing_m and _seen_through(gap, bx, by) for bx, by in beyond
            )
            for (x, y), front in self._door_spots(gap, ranges):
                direction = sectors.bearing_of(x, y)
                if any(sectors.angular_distance(direction, c) <= SAME_DIRECTION_RAD for c in closed):
                    continue
                if front and attended:
                    continue
                others = beacons_xy if front else beyond
                keep_m = p.gap_front_gap_m if front else p.min_spot_gap_m
                if all(math.hypot(x - bx, y - by) >= keep_m for bx, by in others):
                    self.through_gap, self.door_front = True, front
                    spot = sectors.Expansion(direction, sectors.Sector(direction, 0.0), cardinal=False)
                    return spot, math.hypot(x, y)
        return None, None

    def _door_spots(self, gap: sectors.Gap, ranges: np.ndarray) -> list[tuple[tuple[float, float], bool]]:
        """The spots `_gap_expansion` may offer by one door, best first: ((x, y), in front of it)."""
        p = self.params
        out: list[tuple[tuple[float, float], bool]] = []
        cos_in = math.cos(gap.incidence_rad)
        if gap.incidence_rad <= p.door_incidence_rad and gap.width_m >= p.min_opening_m:
            room_m = gap.far_m - p.wall_margin_m
            s = max(min(p.beacon_spacing_m, room_m), gap.near_m + p.gap_enter_m / max(cos_in, 1e-3))
            if p.min_spot_gap_m <= s <= room_m:
                out.append((sectors.polar_to_xy(s, gap.direction_rad), False))
        (mx, my), (nx, ny) = gap.middle_xy_m, gap.normal_xy
        fx, fy = mx - p.gap_front_m * nx, my - p.gap_front_m * ny
        f = math.hypot(fx, fy)
        if (
            gap.near_m <= p.gap_front_reach_m
            and gap.width_m <= p.gap_max_door_m
            and f >= p.gap_front_gap_m
            and sectors.range_towards(ranges, sectors.bearing_of(fx, fy)) >= f + p.gap_front_gap_m / 2
        ):
            out.append(((fx, fy), True))
        return out

    def _nav_signal(self, sense: wire.Sense) -> NavSignal:
        if self.expansion is not None:
            theta = self.expansion.direction_rad
            assert self.spot_m is not None  # _expansion() sets both or neither
            x, y = sectors.polar_to_xy(self.spot_m, theta)
            return NavSignal(EXPAND, (x, y, sense.ceiling_m), direction_rad=theta, door=self.door_front)
        located = [n for n in self.hops.neighbours.fresh() if n.robot_id in self.seen]
        towards = min((n for n in located if n.rev != UNKNOWN), key=lambda n: (n.rev, n.robot_id), default=None) or min(
            # Past RH_MAX: towards empty space far away, if there is any.
            (n for n in located if n.demand != UNKNOWN),
            key=lambda n: (n.demand, n.robot_id),
            default=None,
        )
        if towards is None:
            return HOLD_SIGNAL
        where = self.seen[towards.robot_id]
        d = (where.x_m, where.y_m, self.cruise_m - sense.altitude_m)
        return NavSignal(PASS, d, via_id=towards.robot_id, direction_rad=where.bearing_rad)

    def _consider_redeploying(self, now: float, edge: bool) -> None:
        if self.is_base or not self.params.redeploy or self._leave_at_s is not None:
            return
        demand = self.hops.demand
        if self._demand_held is None or self._demand_held[0] != demand:
            self._demand_held = (demand, now)
        terminated = not edge and self.hops.rev == UNKNOWN and bool(self.hops.neighbours.by_id)
        if not terminated:
            self._terminated_since_s = None
            return
        if self._terminated_since_s is None:
            self._terminated_since_s = now
        wait = self.params.redeploy_after_s
        settled = demand != UNKNOWN and now - self._demand_held[1] >= wait
        if now - self._terminated_since_s >= wait and settled and self.hops.is_tip():
            self._leave_at_s = now + self.params.leave_notice_s

    def _mode(self, redeploy: bool) -> str:
        if redeploy:
            return "redeploy"
        if self._leave_at_s is not None:
            return "leaving"
        if self.expansion is not None:
            return "refill" if self.refilling else "door" if self.through_gap else "edge"
        if self._terminated_since_s is not None:
            return "terminated"
        return "relay"


def _seen_through(gap: sectors.Gap, x_m: float, y_m: float) -> bool:
    """The line of sight to (x_m, y_m), a point beyond the door's wall, crosses that wall in the doorway."""
    (mx, my), (nx, ny) = gap.middle_xy_m, gap.normal_xy
    t = (mx * nx + my * ny) / max(x_m * nx + y_m * ny, 1e-9)  # where the line of sight meets the wall line
    return math.hypot(t * x_m - mx, t * y_m - my) <= gap.width_m / 2 + SEEN_THROUGH_MARGIN_M


@dataclass(frozen=True)
class ExplorerAdvice:
    head_for: int  # the beacon to head for next; -1 when no beacon is heard
    by: str  # "reverse" (downhill to the edge), "demand" (past RH_MAX), "forwards" (back to the base), "none"
    count: int  # its reverse (demand, forwards) count


class ExplorerNavigation:
    """The swarm half of a flying explorer: follow the reverse gradient downhill to the edge."""

    def __init__(self, robot_id: int, params: SwarmParams):
        self.robot_id = robot_id
        self.params = params
        self.beacons = NeighbourTable(robot_id, params.silent_neighbour_s)
        # robot id -> (its latest detection, when): kept raw, turned into a range or a point
        # only for the few beacons that are asked about (a crowd costs one dict entry each)
        self._seen: dict[int, tuple[wire.IrDetection, float]] = {}

    def step(self, sense: wire.Sense, heard: Iterable[HopPacket]) -> ExplorerAdvice:
        now = sense.sim_time_s
        for packet in heard:
            self.beacons.hear(packet, now)
        self.beacons.forget_silent(now)
        self.beacons.drain_departed()
        # Every robot seen is remembered (one that perches is a beacon seen a moment ago),
        # but its range and place are worked out only when asked, for beacons.
        self._seen.update({d.emitter_id: (d, now) for d in sense.detections})

        def distance(k: int) -> float:
            r, when = self._range(k)
            return r if now - when <= self.params.silent_neighbour_s else math.inf

        heard_now = self.beacons.fresh()
        # Downhill on the reverse gradient; past RH_MAX on the demand gradient; with no
        # empty space anywhere, home to the base (the forwards gradient downhill).
        for by in ("rev", "demand", "fwd"):
            best = min(
                (n for n in heard_now if getattr(n, by) != UNKNOWN),
                key=lambda n: (getattr(n, by), distance(n.robot_id), n.robot_id),
                default=None,
            )
            if best is not None:
                name = {"rev": "reverse", "demand": "demand", "fwd": "forwards"}[by]
                return ExplorerAdvice(best.robot_id, name, getattr(best, by))
        return ExplorerAdvice(-1, "none", UNKNOWN)

    def _range(self, k: int) -> tuple[float, float]:
        """(horizontal range of robot k at its latest detection, when), or (inf, -inf) if never seen."""
        seen = self._seen.get(k)
        if seen is None:
            return math.inf, -math.inf
        d, when = seen
        return d.range_m * math.cos(d.elevation_rad), when

    def rank(self, k: int) -> tuple[int, int]:
        """How far beacon k is from where explorers are needed: lower is nearer.

        Its reverse count, else (past RH_MAX) its demand count, else its forwards count (with
        no empty space anywhere, the way home); a beacon not heard ranks last.
        """
        n = self.beacons.by_id.get(k)
        if n is None:
            return (3, 0)
        for order, v in enumerate((n.rev, n.demand, n.fwd)):
            if v != UNKNOWN:
                return (order, v)
        return (3, 0)

    def downhill_of(self, k: int, ref: int) -> bool:
        """Beacon k is a step on from `ref` along the gradients (strictly lower rank).

        With no counts heard from either (beacons that send none, as in the paper's
        experiment), any beacon may follow any other.
        """
        rk, rr = self.rank(k), self.rank(ref)
        if rk[0] == 3 and rr[0] == 3:
            return True
        return rk < rr

    def spot_is_free(self, sense: wire.Sense) -> bool:
        """No beacon within `min_spot_gap_m` (horizontally): the explorer may perch here and become one.

        Two explorers guided to the same spot: the second one finds the first already
        there. Ranges are remembered for a moment because the IR sensor often misses a
        robot straight overhead (where a beacon on the spot would be).
        """
        now = sense.sim_time_s
        for k in self.beacons.by_id:
            r, when = self._range(k)
            if now - when <= SEEN_RECENTLY_S and r < self.params.min_spot_gap_m:
                return False
        return True

    def beacon_near(
        self, sense: wire.Sense, spot_xy_m: Sequence[float], radius_m: float, exclude: Iterable[int] = ()
    ) -> int:
        """A beacon (heard in hop packets) within `radius_m` of `spot_xy_m` (own frame, horizontal), or -1.

        Where the explorer was sent to perch, another explorer may have perched first. Its
        position is remembered for a moment: the IR sensor often misses a robot overhead, and
        its bearing there is garbage, but then its horizontal range is small, so the point
        it gives is near the explorer, which is near the spot: the answer holds.
        """
        now = sense.sim_time_s
        skip = set(exclude)
        for k in self.beacons.by_id:
            if k in skip or k not in self._seen:
                continue
            d, when = self._seen[k]
            x, y, _ = detection_xyz(d)
            if now - when <= SEEN_RECENTLY_S and math.hypot(x - spot_xy_m[0], y - spot_xy_m[1]) < radius_m:
                return k
        return -1


def launch_time_s(launch_slot: int, params: SwarmParams) -> float:
    """When the explorer in `launch_slot` (0 first) takes off from the base; inf for beacons (slot -1)."""
    if launch_slot < 0:
        return math.inf
    return params.first_launch_s + launch_slot * params.launch_interval_s


__all__ = [
    "EXPAND",
    "HOLD",
    "PASS",
    "BeaconLogic",
    "BeaconOutput",
    "ExplorerAdvice",
    "ExplorerNavigation",
    "FLAG_LEAVING",
    "NavSignal",
    "launch_time_s",
]
