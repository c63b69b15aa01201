"""The swarm's explorer role (Sect. III-B): the paper's explorer (agent/explorer_role.py) with the swarm's rules.

`SwarmRules` are the `ExplorerRules` that make the paper's explorer (`ExplorerRole`) fly
the swarm; `swarm_explorer(view, rng)` is that explorer:

  - it knows the beacons from their hop packets too (not only from their hellos), and
    switches its reference only to the current one's downhill neighbours (lower reverse,
    else demand, else forwards count: `ExplorerNavigation`), so it passes along the
    gradient and never flips between two beacons whose signals point different ways;
  - a leg drawn from a beacon is flown from near its line; far off it, to the beacon first
    (this and the next rule's `perch_near_m` only for swarm beacons: one with a
    pre-programmed signal, as in the paper's experiment, is flown as the flight code does);
  - it waits on the ground until its reference has a signal for it, and lands where it is
    when its reference has had none for `idle_land_s` ("idle"), to go again when one comes;
  - it climbs to perch only within `perch_near_m` of its spot, and only if no other
    beacon hangs within `spot_taken_m` of it; blocked there, it tells the guide; so it
    does when it has flown a perch leg for `spot_reach_s` without getting there (ours: a
    door too narrow, a spot behind a wall the guide misjudged), and the guide offers
    another spot or none;
  - fail-safe: with nothing heard from any beacon for `failsafe_hold_s` while flying, it
    holds where it is (mode "failsafe"); silent for twice that, it lands, and goes again
    once a beacon in sight signals it a way (its own may have been killed under it). A landed
    explorer waiting for its launch slot stays quiet on the radio, so that a cluster of
    waiting explorers does not flood the base with requests.

`released(view, rng, sense)` builds the explorer of a beacon that has just let go: flying
under the ceiling, descending to cruise height, looking for a reference.

Pure: no middleware, time from the sense frames, randomness from the brain's generator.
"""

from __future__ import annotations

import math

import numpy as np
from numpy.typing import ArrayLike

from swarmbed.agent import packets as pk
from swarmbed.agent import sectors
from swarmbed.agent.beacon_selection import Sighting
from swarmbed.agent.explorer_role import AIRBORNE, ExplorerRole, ExplorerRules, M
from swarmbed.agent.frames import rot_z
from swarmbed.agent.hop_counts import FLAG_LEAVING
from swarmbed.agent.role_io import Heard, Outgoing, RoleOutput
from swarmbed.agent.swarm import ExplorerNavigation
from swarmbed.agent.swarm_beacon_role import hop_packets
from swarmbed.core import wire
from swarmbed.core.scenario import AgentView

QUIET_BEFORE_LAUNCH_S = 1.0  # a waiting explorer starts asking its reference this long before its launch
NAV_REQUEST = pk.NavRequest().encode()
SPOT_REPORT_S = 1.0  # blocked at a taken spot this long, an explorer tells its guide (and again each period)
REJOIN_M = 1.5  # farther than this off a beacon's leg, an explorer flies to the beacon first...
ON_LEG_M = 0.75  # ...until it is this close to the leg
FIX_GAP_RESET_TICKS = 25  # no fix for this long (0.5 s): the position filter starts again at the next one
# A swarm reference missing from this cycle's detections but seen this many ticks back is
# kept: in a crowd the shared IR channel shows each robot only every ceil(m / 13) cycles, and
# choosing again every cycle would flip between beacons seen in alternate cycles.
REF_HOLD_TICKS = 10
# What its telemetry says instead of the flight mode while the swarm's rules fly it:
FAILSAFE = "failsafe"  # nothing heard from any beacon: holding, then landing
IDLE = "idle"  # landed (or landing) for want of a signal


def distance_to_leg_m(p_b: ArrayLike, d_b: ArrayLike) -> float:
    """Horizontal distance from p_b to the segment from the beacon (the origin) to the tip of d_b."""
    p = np.asarray(p_b, dtype=float)[:2]
    d = np.asarray(d_b, dtype=float)[:2]
    n2 = float(d @ d)
    t = 0.0 if n2 < 1e-12 else min(max(float(p @ d) / n2, 0.0), 1.0)
    return float(np.hypot(*(p - t * d)))


class SwarmRules(ExplorerRules):
    """The swarm's rules for an explorer: perch only on a free spot, follow the gradients, fail safe."""

    def __init__(self, view: AgentView):
        self.swarm = ExplorerNavigation(view.robot_id, view.params.swarm)
        self.params = view.params
        self.failsafe_s = view.params.failsafe_hold_s
        self.last_heard_s: float | None = None
        self.failsafe = False
        self.tick = 0
        self.blocked_since_s: float | None = None
        self.reported_s = -math.inf
        self.spot_blocked_by = -1  # the beacon found on the tip of the current perch leg, or -1
        self.spot_reach_s = view.params.swarm.spot_reach_s
        self.leg_key: tuple[int, tuple[float, ...]] | None = None  # the perch leg being flown: (reference, its tip)
        self.leg_since_s = 0.0  # ...and since when
        self.idle_land_s = view.params.swarm.idle_land_s
        self.perch_near_m = view.params.swarm.perch_near_m
        self.idle_since_s: float | None = None
        self.idle_landed = False  # landed for want of a signal: it takes off again when one comes
        self.approaching = False  # flying to its reference beacon before taking its leg
        self.ref_seen_tick: int | None = None  # when the reference was last among the detections
        self.was_climbing = False
        self.silent_s = 0.0
        self.advice_terms = {"head_for": -1.0, "head_count": 0.0}

    # -- what it hears ------------------------------------------------------------------

    def before_hearing(self, ex: ExplorerRole, heard: list[Heard], tick: int) -> None:
        # A hop packet is a beacon announcing itself too (unless it is leaving).
        for h in heard:
            if isinstance(h.packet, pk.HopCounts) and not h.packet.flags & FLAG_LEAVING:
                ex.note(h.sender_id, tick)

    def after_hearing(self, ex: ExplorerRole, heard: list[Heard], tick: int) -> None:
        for h in heard:
            if isinstance(h.packet, pk.HopCounts) and h.packet.flags & FLAG_LEAVING and h.sender_id != ex.ref:
                ex.beacons.pop(h.sender_id, None)  # leaving: no reference any more

    def sightings(self, ex: ExplorerRole, sense: wire.Sense, seen: dict[int, Sighting]) -> dict[int, Sighting]:
        # Only the reference and beacons downhill of it may become the next reference: the
        # explorer passes on along the gradient and never flips between two beacons whose
        # signals point different ways (each would be "behind" on the other's leg).
        if ex.ref is None:
            return seen
        if ex.ref in seen:
            self.ref_seen_tick = sense.tick
        return {k: s for k, s in seen.items() if k == ex.ref or self.swarm.downhill_of(k, ex.ref)}

    def keep_reference(self, ex: ExplorerRole, sightings: dict[int, Sighting], tick: int) -> bool:
        # not seen this cycle, but a moment ago: the channel's turn, not a loss
        return (
            ex.ref is not None
            and ex.ref not in sightings
            and self.swarm_ref(ex)
            and self.ref_seen_tick is not None
            and tick - self.ref_seen_tick <= REF_HOLD_TICKS
        )

    def before_switch(self, ex: ExplorerRole) -> None:
        self.ref_seen_tick = self.tick

    def after_switch(self, ex: ExplorerRole, info: pk.NavInfo) -> None:
        if not info.valid:
            # Its beacon has no signal (HOLD): the old leg, drawn in the old beacon's frame,
            # means nothing in this one. Hover here until the new reference has a signal.
            ex.waypoints.waypoints = ()
            ex.waypoints.leg_b = np.zeros(3)

    def adopt(self, ex: ExplorerRole, info: pk.NavInfo, p_b: np.ndarray) -> bool:
        """A leg drawn from the beacon is flown from near its line; from far off it, the beacon first.

        A beacon's d^b starts at the beacon. An explorer far off that line (a beacon that has
        just let go in a room, and references a neighbour through the door) would cut across
        to the leg's next waypoint, through the wall; the beacon itself is in line of sight,
        so it flies there first (at cruise height) and takes the leg from there.
        """
        if not info.valid or not self.swarm_ref(ex):
            return False
        off_m = distance_to_leg_m(p_b, info.nav_m)
        self.approaching = off_m > (ON_LEG_M if self.approaching else REJOIN_M)
        if not self.approaching:
            return False
        note = ex.beacons.get(ex.ref) if ex.ref is not None else None
        dz = 0.0 if note is None or note.height_m is None else self.params.altitude.cruise_m - note.height_m
        key = (ex.ref, "approach")
        if key != ex.adopted:
            ex.adopted = key
            ex.waypoints.adopt((0.0, 0.0, dz), False, p_b)
        return True

    def measured(self, ex: ExplorerRole, k: int, p_b: np.ndarray) -> None:
        gap = None if ex.last_fix_tick is None else self.tick - ex.last_fix_tick
        if k == ex.ref and gap is not None and gap > FIX_GAP_RESET_TICKS and ex.position.ready:
            # After a long gap the old estimate is stale: differentiating the jump to the new
            # fix reads as metres per second and saturates the velocity loop into a wall.
            ex.position.reset(p_b)

    def signal_valid(self, ex: ExplorerRole, tick: int) -> bool:
        info = ex.fresh_info(ex.ref, tick)
        return info is not None and info.valid

    # -- one cycle ----------------------------------------------------------------------

    def before_step(self, ex: ExplorerRole, sense: wire.Sense, heard: list[Heard]) -> None:
        now = sense.sim_time_s
        self.tick = sense.tick
        if heard or self.last_heard_s is None:
            self.last_heard_s = now
        self.silent_s = now - self.last_heard_s
        advice = self.swarm.step(sense, hop_packets(heard))
        self.advice_terms = {"head_for": float(advice.head_for), "head_count": float(advice.count)}
        self._fail_safe(ex, self.silent_s, sense.altitude_m)
        if ex.mode == M.DOWN and (self.idle_landed or self.failsafe) and self.signal_valid(ex, sense.tick):
            # Landed for want of work, or for want of any beacon (its own was lost under it),
            # and now a beacon signals a way to empty space: go again.
            ex.enter(M.LANDED)
            ex.land_requested, self.idle_landed, self.failsafe = False, False, False
            ex.launch_s = now

    def after_step(self, ex: ExplorerRole, sense: wire.Sense, out: RoleOutput) -> None:
        now = sense.sim_time_s
        self._idle(ex, sense)
        self._report_taken_spot(ex, sense, out)
        if ex.mode == M.LANDED and now < ex.launch_s - QUIET_BEFORE_LAUNCH_S:
            out.tx = [o for o in out.tx if o.payload != NAV_REQUEST]
        if self.failsafe and ex.mode not in (M.CRASHED, M.PERCHED):
            out.mode = FAILSAFE
        elif self.idle_landed and ex.mode in (M.LANDING, M.DOWN):
            out.mode = IDLE
        out.terms.update(self.advice_terms)
        out.terms.update({"silent_s": self.silent_s, "spot_blocked_by": float(self.spot_blocked_by)})

    def _out_of_reach(self, ex: ExplorerRole, now: float) -> bool:
        """On the same perch leg for `spot_reach_s` and not perched: the spot cannot be reached from here."""
        wps = ex.waypoints.waypoints
        if ex.ref is None or not wps or not wps[-1].perch or ex.mode not in AIRBORNE:
            self.leg_key = None
            return False
        key = (ex.ref, wps[-1].xyz_b[:2])
        if key != self.leg_key:
            self.leg_key, self.leg_since_s = key, now
        return now - self.leg_since_s >= self.spot_reach_s

    def _report_taken_spot(self, ex: ExplorerRole, sense: wire.Sense, out: RoleOutput) -> None:
        """Blocked at a taken spot (or out of reach of it) for a while: tell the guiding beacon, once a second."""
        now = sense.sim_time_s
        if (self.spot_blocked_by < 0 and not self._out_of_reach(ex, now)) or ex.ref is None:
            self.blocked_since_s = None
            return
        if self.blocked_since_s is None:
            self.blocked_since_s = now
        if now - self.blocked_since_s >= SPOT_REPORT_S and now - self.reported_s >= SPOT_REPORT_S:
            x, y = ex.waypoints.leg_b[:2]
            report = pk.SpotTaken(sectors.bearing_of(float(x), float(y)))
            out.tx.append(Outgoing(wire.Medium.RADIO, ex.ref, report.encode()))
            self.reported_s = now

    def _idle(self, ex: ExplorerRole, sense: wire.Sense) -> None:
        """Flying with no signal from the reference for `idle_land_s`: nothing to explore, land."""
        if ex.mode not in AIRBORNE or self.failsafe or self.signal_valid(ex, sense.tick):
            self.idle_since_s = None
            return
        if self.idle_since_s is None:
            self.idle_since_s = sense.sim_time_s
        if sense.sim_time_s - self.idle_since_s >= self.idle_land_s:
            ex.land_requested = self.idle_landed = True

    def _fail_safe(self, ex: ExplorerRole, silent_s: float, altitude_m: float) -> None:
        if self.failsafe and silent_s < self.failsafe_s and not ex.land_requested:
            self.failsafe = False  # heard again before it began to land: fly on
            return
        if ex.mode not in AIRBORNE or silent_s < self.failsafe_s:
            return
        if not self.failsafe:
            self.failsafe = True
            ex.enter(M.HOLD)
            ex.h_ref = ex.h_target = altitude_m
        if silent_s >= 2 * self.failsafe_s:
            ex.land_requested = True

    def before_transitions(self, ex: ExplorerRole, sense: wire.Sense) -> bool:
        if ex.mode == M.LANDED and not ex.land_requested and not self.signal_valid(ex, sense.tick):
            return False  # no take-off on an old signal: the base has nothing for it (yet)
        self.was_climbing = ex.mode == M.PERCH_CLIMB
        return True

    def after_transitions(self, ex: ExplorerRole, sense: wire.Sense, altitude_m: float) -> None:
        if self.failsafe and ex.mode == M.WAYPOINT:
            ex.enter(M.HOLD)  # a stale fix does not end a fail-safe hold
        self.spot_blocked_by = self._perch_spot_taken(ex, sense)
        near_m = self.perch_near_m * (2.0 if self.was_climbing else 1.0)  # hysteresis: a gust does not stop a climb
        far = self.swarm_ref(ex) and not self._near_spot(ex, near_m)
        if ex.mode == M.PERCH_CLIMB and (self.spot_blocked_by >= 0 or far):
            # Someone perched there first: stay at flight height until the reference
            # beacon, which hears the newcomer, signals a new spot or the way on. Or not
            # there yet: a beacon that perches short of its spot bends the lattice.
            ex.enter(M.WAYPOINT)
            ex.h_ref = min(ex.h_ref, max(altitude_m, self.params.altitude.cruise_m))

    def swarm_ref(self, ex: ExplorerRole) -> bool:
        """The reference is a swarm beacon (it sends hop counts), not a pre-programmed one.

        The rules of where to climb and how to join a leg are the swarm's: a beacon with a
        pre-programmed signal (the paper's experiment) is flown exactly as the flight code does.
        """
        return ex.ref is not None and ex.ref in self.swarm.beacons.by_id

    def _near_spot(self, ex: ExplorerRole, near_m: float) -> bool:
        """Within `near_m` (horizontally) of the tip of the perch leg."""
        p_hat = ex.position.p_hat
        return ex.position.ready and p_hat is not None and ex.waypoints.horizontal_error_m(p_hat) <= near_m

    def _perch_spot_taken(self, ex: ExplorerRole, sense: wire.Sense) -> int:
        """The beacon hanging near the tip of the current perch leg (not the reference itself), or -1."""
        wp = ex.waypoints.current
        p_hat = ex.position.p_hat
        if (
            ex.ref is None
            or wp is None
            or not ex.waypoints.waypoints[-1].perch
            or not ex.position.ready
            or p_hat is None
        ):
            return -1
        tip_b = np.asarray(ex.waypoints.waypoints[-1].xyz_b[:2])
        tip_e = (rot_z(-ex.delta)[:2, :2] @ (tip_b - p_hat[:2])).tolist()
        info = ex.fresh_info(ex.ref, sense.tick)
        door = info is not None and bool(info.flags & pk.NAV_DOOR)
        sw = self.params.swarm
        radius_m = sw.door_spot_taken_m if door else sw.spot_taken_m  # a door's spot may neighbour a beacon
        return self.swarm.beacon_near(sense, tip_e, radius_m, exclude=(ex.ref,))


def swarm_explorer(view: AgentView, rng: np.random.Generator) -> ExplorerRole:
    """The paper's explorer flying by the swarm's rules."""
    return ExplorerRole(view, rng, SwarmRules(view))


def released(view: AgentView, rng: np.random.Generator, sense: wire.Sense) -> ExplorerRole:
    """The explorer of a beacon that let go of the ceiling at `sense`: flying, headed down to cruise height."""
    rules = SwarmRules(view)
    role = ExplorerRole(view, rng, rules)
    role.launch_s = sense.sim_time_s
    role.mode = M.TAKEOFF  # airborne already: on to its waypoints as soon as a reference answers
    role.h_target = role.params.altitude.cruise_m
    role.h_ref = sense.altitude_m
    role.altitude.reset()
    role.altitude.observe(sense.altitude_m)
    rules.last_heard_s = sense.sim_time_s
    return role
