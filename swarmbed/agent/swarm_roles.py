"""The swarm side of the robot's roles (Sect. III-B): the flight roles of agent/brain.py, driven by agent/swarm.py.

`SwarmBeaconRole` is a perched beacon (or the base) that runs `BeaconLogic` every tick:

  1. the `HopCounts` packets it heard (over `ir`, sender ids as the radio stamped them)
     go into its neighbour table; its sense frame labels its surroundings;
  2. every hop period it broadcasts its own hop counts over `ir` (line of sight, like the
     paper's IR sensor carries them);
  3. it answers explorers as a `BeaconRole` does (β and d^b in a `NavInfo`), with d^b the
     swarm's navigation signal: the expansion spot (perch there), the neighbour downhill
     on the reverse or demand gradient (fly on), or nothing (hold). A spot goes to one
     explorer at a time (the nearest that asks; the others hear "no signal" and wait),
     and a spot an explorer reports taken (`SpotTaken`: a beacon hangs there that this
     one cannot see) is given up;
  4. when `BeaconLogic` says redeploy, it lets go of the ceiling with its motors at hover
     thrust (`released`), and the brain turns it into an explorer.

A beacon that sees a target (`Sense.targets`) is a source of the event gradient.

`SwarmExplorerRole` is the goal-directed flight of `ExplorerRole` with the swarm's rules:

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
    beacon hangs within `spot_taken_m` of it; blocked there, it tells the guide;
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

from swarmbed.agent import packets as pk
from swarmbed.agent import sectors
from swarmbed.agent.beacon_selection import Sighting
from swarmbed.agent.brain import BeaconRole, ExplorerRole, Heard, Outgoing, RoleOutput
from swarmbed.agent.frames import rot_z
from swarmbed.agent.hop_counts import FLAG_LEAVING, UNKNOWN, HopPacket
from swarmbed.agent.swarm import BeaconLogic, BeaconOutput, ExplorerNavigation
from swarmbed.core import wire
from swarmbed.core.agent_params import AgentParams
from swarmbed.core.scenario import AgentView

QUIET_BEFORE_LAUNCH_S = 1.0  # a waiting explorer starts asking its reference this long before its launch
ASSIGNMENT_S = 20.0  # an explorer that has not perched on its spot this long makes way for another
HOVER_THRUST = 1.0  # thrust fraction at the release tick: the altitude controller takes over the next one
AIRBORNE = ("takeoff", "waypoint", "perch_climb", "hold")
NAV_REQUEST = pk.NavRequest().encode()
SPOT_REPORT_S = 1.0  # blocked at a taken spot this long, an explorer tells its guide (and again each period)
REJOIN_M = 1.5  # farther than this off a beacon's leg, an explorer flies to the beacon first...
ON_LEG_M = 0.75  # ...until it is this close to the leg
FIX_GAP_RESET_TICKS = 25  # no fix for this long (0.5 s): the position filter starts again at the next one
# A swarm reference missing from this cycle's detections but seen this many ticks back is
# kept: in a crowd the shared IR channel shows each robot only every ceil(m / 13) cycles, and
# choosing again every cycle would flip between beacons seen in alternate cycles.
REF_HOLD_TICKS = 10


def hop_packets(heard: list[Heard]) -> list[HopPacket]:
    """The hop-count packets among those heard, as `HopPacket`s with the radio's sender id."""
    out = []
    for h in heard:
        p = h.packet
        if isinstance(p, pk.HopCounts):
            out.append(HopPacket(h.sender_id, p.fwd, p.rev, p.demand, p.event, p.flags))
    return out


def distance_to_leg_m(p_b, d_b) -> float:
    """Horizontal distance from p_b to the segment from the beacon (the origin) to the tip of d_b."""
    p = np.asarray(p_b, dtype=float)[:2]
    d = np.asarray(d_b, dtype=float)[:2]
    n2 = float(d @ d)
    t = 0.0 if n2 < 1e-12 else min(max(float(p @ d) / n2, 0.0), 1.0)
    return float(np.hypot(*(p - t * d)))


def telemetry_count(v: int) -> int:
    """A hop count for telemetry: -1 when unknown."""
    return -1 if v == UNKNOWN else int(v)


class SwarmBeaconRole:
    """A perched beacon or the base running the swarm behaviour; `BeaconRole` answers the explorers."""

    def __init__(self, robot_id: int, role: wire.Role, params: AgentParams):
        self.id = robot_id
        self.role = role
        self.params = params
        self.logic = BeaconLogic(
            robot_id, params.swarm, is_base=role == wire.Role.BASE, cruise_m=params.altitude.cruise_m
        )
        self.answers = BeaconRole(robot_id, role, params, lambda sense: self.logic.nav.as_nav())
        self.last: BeaconOutput | None = None
        self.released = False  # it let go of the ceiling this tick: the brain makes it an explorer
        self.assignee = -1  # the explorer the expansion spot is for now, or -1
        self.assigned_s = 0.0
        self.passed_over: dict[int, float] = {}  # explorers whose assignment ran out, and when

    def step(self, sense: wire.Sense, heard: list[Heard]) -> RoleOutput:
        perched_or_base = self.role == wire.Role.BASE or bool(sense.flags & wire.FLAG_PERCHED)
        for h in heard:
            if isinstance(h.packet, pk.SpotTaken):
                self.logic.note_spot_taken(h.packet.direction_rad)
        s = self.logic.step(sense, hop_packets(heard), target_seen=perched_or_base and bool(sense.targets))
        self.last = s
        out = self.answers.step(sense, heard)  # its NavInfo carries this tick's d^b
        self._one_explorer_per_spot(sense, s, out)
        if s.hop is not None:
            packet = pk.HopCounts(s.hop.fwd, s.hop.rev, s.hop.event, s.hop.flags, demand=s.hop.demand)
            out.tx.append(Outgoing(wire.Medium.IR, wire.BROADCAST, packet.encode()))
        out.mode = s.mode
        out.terms.update(
            {
                "nav_kind": {"expand": 1.0, "pass": 2.0}.get(s.nav.kind, 0.0),
                "nav_via": float(s.nav.via_id),
                "nav_dir_rad": math.nan if s.nav.direction_rad is None else s.nav.direction_rad,
                "hops_demand": float(telemetry_count(s.demand)),
                "neighbours": float(len(self.logic.hops.neighbours.by_id)),
                "holes": float(len(self.logic.holes)),
            }
        )
        if s.redeploy and sense.flags & wire.FLAG_PERCHED:
            out.flags = wire.CMD_MOTORS_ON | wire.CMD_RELEASE
            out.thrust_frac = HOVER_THRUST
            self.released = True
        return out

    def _one_explorer_per_spot(self, sense: wire.Sense, s: BeaconOutput, out: RoleOutput) -> None:
        """The spot goes to one explorer at a time: the others hear "no signal" and wait.

        Several explorers sent to one spot jam there (they keep each other off it); the one
        this beacon sees nearest keeps the spot until it stops asking (it perched, or went
        elsewhere), then the next one gets the beacon's next signal.
        """
        now = sense.sim_time_s
        if not s.nav.perch:
            self.assignee = -1
            return
        asking = self.answers.requests
        if self.assignee >= 0 and now - self.assigned_s > ASSIGNMENT_S:
            self.passed_over[self.assignee] = now  # it had its chance: the others go first for a while
            self.assignee = -1
        if self.assignee not in asking:
            ranges = {
                d.emitter_id: d.range_m
                for d in sense.detections
                if d.emitter_id in asking and now - self.passed_over.get(d.emitter_id, -math.inf) > ASSIGNMENT_S
            }
            self.assignee = min(ranges, key=lambda k: (ranges[k], k)) if ranges else -1
            self.assigned_s = now
        out.terms["assignee"] = float(self.assignee)
        for i, o in enumerate(out.tx):
            if o.dest != self.assignee and o.dest != wire.BROADCAST and o.payload[0] == pk.NavInfo.TYPE:
                info = pk.decode(o.payload)
                out.tx[i] = Outgoing(o.medium, o.dest, pk.NavInfo(info.beta_rad, (0.0, 0.0, 0.0), 0).encode())

    def hops(self) -> tuple[int, int, int]:
        """(forwards, reverse, event) for telemetry, -1 unknown."""
        h = self.logic.hops
        return telemetry_count(h.fwd), telemetry_count(h.rev), telemetry_count(h.event)


class SwarmExplorerRole(ExplorerRole):
    """`ExplorerRole` that perches only on a free spot, follows the gradients and fails safe."""

    def __init__(self, view: AgentView, rng: np.random.Generator):
        super().__init__(view, rng)
        self.swarm = ExplorerNavigation(view.robot_id, view.params.swarm)
        self.failsafe_s = view.params.failsafe_hold_s
        self.last_heard_s: float | None = None
        self.failsafe = False
        self._tick = 0
        self.blocked_since_s: float | None = None
        self.reported_s = -math.inf
        self.spot_blocked_by = -1  # the beacon found on the tip of the current perch leg, or -1
        self.idle_land_s = view.params.swarm.idle_land_s
        self.perch_near_m = view.params.swarm.perch_near_m
        self.idle_since_s: float | None = None
        self.idle_landed = False  # landed for want of a signal: it takes off again when one comes
        self.approaching = False  # flying to its reference beacon before taking its leg
        self.ref_seen_tick: int | None = None  # when the reference was last among the detections

    @classmethod
    def released(cls, view: AgentView, rng: np.random.Generator, sense: wire.Sense) -> SwarmExplorerRole:
        """The explorer of a beacon that let go of the ceiling at `sense`: flying, headed down to cruise height."""
        role = cls(view, rng)
        role.launch_s = sense.sim_time_s
        role.mode = "takeoff"  # airborne already: on to its waypoints as soon as a reference answers
        role.h_target = role.params.altitude.cruise_m
        role.h_ref = sense.altitude_m
        role.altitude.reset()
        role.altitude.observe(sense.altitude_m)
        role.last_heard_s = sense.sim_time_s
        return role

    # -- what it hears ------------------------------------------------------------------

    def _hear(self, heard: list[Heard], tick: int) -> None:
        # A hop packet is a beacon announcing itself too (unless it is leaving).
        for h in heard:
            if isinstance(h.packet, pk.HopCounts) and not h.packet.flags & FLAG_LEAVING:
                self._note(h.sender_id, tick)
        super()._hear(heard, tick)
        for h in heard:
            if isinstance(h.packet, pk.HopCounts) and h.packet.flags & FLAG_LEAVING and h.sender_id != self.ref:
                self.beacons.pop(h.sender_id, None)  # leaving: no reference any more

    def _sightings(self, sense: wire.Sense, altitude_m: float) -> dict[int, Sighting]:
        # Only the reference and beacons downhill of it may become the next reference: the
        # explorer passes on along the gradient and never flips between two beacons whose
        # signals point different ways (each would be "behind" on the other's leg).
        seen = super()._sightings(sense, altitude_m)
        if self.ref is None:
            return seen
        if self.ref in seen:
            self.ref_seen_tick = sense.tick
        return {k: s for k, s in seen.items() if k == self.ref or self.swarm.downhill_of(k, self.ref)}

    def _choose_reference(self, sightings: dict[int, Sighting], tick: int) -> int | None:
        if (
            self.ref is not None and self.ref not in sightings and self._swarm_ref()
            and self.ref_seen_tick is not None and tick - self.ref_seen_tick <= REF_HOLD_TICKS
        ):
            return self.ref  # not seen this cycle, but a moment ago: the channel's turn, not a loss
        return super()._choose_reference(sightings, tick)

    def _switch(self, k: int, s: Sighting, info: pk.NavInfo, altitude_m: float) -> None:
        self.ref_seen_tick = self._tick
        super()._switch(k, s, info, altitude_m)
        if not info.valid:
            # Its beacon has no signal (HOLD): the old leg, drawn in the old beacon's frame,
            # means nothing in this one. Hover here until the new reference has a signal.
            self.waypoints.waypoints = ()
            self.waypoints.leg_b = np.zeros(3)

    def _adopt_if_new(self, info: pk.NavInfo, p_b: np.ndarray) -> None:
        """A leg drawn from the beacon is flown from near its line; from far off it, the beacon first.

        A beacon's d^b starts at the beacon. An explorer far off that line (a beacon that has
        just let go in a room, and references a neighbour through the door) would cut across
        to the leg's next waypoint, through the wall; the beacon itself is in line of sight,
        so it flies there first (at cruise height) and takes the leg from there.
        """
        if not info.valid or not self._swarm_ref():
            super()._adopt_if_new(info, p_b)
            return
        off_m = distance_to_leg_m(p_b, info.nav_m)
        self.approaching = off_m > (ON_LEG_M if self.approaching else REJOIN_M)
        if not self.approaching:
            super()._adopt_if_new(info, p_b)
            return
        note = self.beacons.get(self.ref)
        dz = 0.0 if note is None or note.height_m is None else self.params.altitude.cruise_m - note.height_m
        key = (self.ref, "approach")
        if key != self.adopted:
            self.adopted = key
            self.waypoints.adopt((0.0, 0.0, dz), False, p_b)

    def _measure(self, k: int, s: Sighting, info: pk.NavInfo, altitude_m: float):
        d, p = super()._measure(k, s, info, altitude_m)
        gap = None if self.last_fix_tick is None else self._tick - self.last_fix_tick
        if k == self.ref and gap is not None and gap > FIX_GAP_RESET_TICKS and self.position.ready:
            # After a long gap the old estimate is stale: differentiating the jump to the new
            # fix reads as metres per second and saturates the velocity loop into a wall.
            self.position.reset(p)
        return d, p

    def _signal_valid(self, tick: int) -> bool:
        info = self._fresh_info(self.ref, tick)
        return info is not None and info.valid

    # -- one cycle ----------------------------------------------------------------------

    def step(self, sense: wire.Sense, heard: list[Heard]) -> RoleOutput:
        now = sense.sim_time_s
        self._tick = sense.tick
        if heard or self.last_heard_s is None:
            self.last_heard_s = now
        silent_s = now - self.last_heard_s
        advice = self.swarm.step(sense, hop_packets(heard))
        self._fail_safe(silent_s, sense.altitude_m)
        if self.mode == "down" and (self.idle_landed or self.failsafe) and self._signal_valid(sense.tick):
            # Landed for want of work, or for want of any beacon (its own was lost under it),
            # and now a beacon signals a way to empty space: go again.
            self.mode, self.land_requested, self.idle_landed, self.failsafe = "landed", False, False, False
            self.launch_s = now
        out = super().step(sense, heard)
        self._idle(sense)
        self._report_taken_spot(sense, out)
        if self.mode == "landed" and now < self.launch_s - QUIET_BEFORE_LAUNCH_S:
            out.tx = [o for o in out.tx if o.payload != NAV_REQUEST]
        if self.failsafe and self.mode not in ("crashed", "perched"):
            out.mode = "failsafe"
        elif self.idle_landed and self.mode in ("landing", "down"):
            out.mode = "idle"
        out.terms.update(
            {
                "head_for": float(advice.head_for),
                "head_count": float(advice.count),
                "silent_s": silent_s,
                "spot_blocked_by": float(self.spot_blocked_by),
            }
        )
        return out

    def _report_taken_spot(self, sense: wire.Sense, out: RoleOutput) -> None:
        """Blocked at a taken spot for a while: tell the guiding beacon, once a second, which spot."""
        now = sense.sim_time_s
        if self.spot_blocked_by < 0 or self.ref is None:
            self.blocked_since_s = None
            return
        if self.blocked_since_s is None:
            self.blocked_since_s = now
        if now - self.blocked_since_s >= SPOT_REPORT_S and now - self.reported_s >= SPOT_REPORT_S:
            x, y = self.waypoints.leg_b[:2]
            report = pk.SpotTaken(sectors.bearing_of(float(x), float(y)))
            out.tx.append(Outgoing(wire.Medium.RADIO, self.ref, report.encode()))
            self.reported_s = now

    def _idle(self, sense: wire.Sense) -> None:
        """Flying with no signal from the reference for `idle_land_s`: nothing to explore, land."""
        if self.mode not in AIRBORNE or self.failsafe or self._signal_valid(sense.tick):
            self.idle_since_s = None
            return
        if self.idle_since_s is None:
            self.idle_since_s = sense.sim_time_s
        if sense.sim_time_s - self.idle_since_s >= self.idle_land_s:
            self.land_requested = self.idle_landed = True

    def _fail_safe(self, silent_s: float, altitude_m: float) -> None:
        if self.failsafe and silent_s < self.failsafe_s and not self.land_requested:
            self.failsafe = False  # heard again before it began to land: fly on
            return
        if self.mode not in AIRBORNE or silent_s < self.failsafe_s:
            return
        if not self.failsafe:
            self.failsafe = True
            self.mode = "hold"
            self.h_ref = self.h_target = altitude_m
        if silent_s >= 2 * self.failsafe_s:
            self.land_requested = True

    def _transitions(self, sense: wire.Sense, now: float, fix: bool, altitude: float) -> None:
        if self.mode == "landed" and not self.land_requested and not self._signal_valid(sense.tick):
            return  # no take-off on an old signal: the base has nothing for it (yet)
        was_climbing = self.mode == "perch_climb"
        super()._transitions(sense, now, fix, altitude)
        if self.failsafe and self.mode == "waypoint":
            self.mode = "hold"  # a stale fix does not end a fail-safe hold
        self.spot_blocked_by = self._perch_spot_taken(sense)
        near_m = self.perch_near_m * (2.0 if was_climbing else 1.0)  # hysteresis: a gust does not stop a climb
        far = self._swarm_ref() and not self._near_spot(near_m)
        if self.mode == "perch_climb" and (self.spot_blocked_by >= 0 or far):
            # Someone perched there first: stay at flight height until the reference
            # beacon, which hears the newcomer, signals a new spot or the way on. Or not
            # there yet: a beacon that perches short of its spot bends the lattice.
            self.mode = "waypoint"
            self.h_ref = min(self.h_ref, max(altitude, self.params.altitude.cruise_m))

    def _swarm_ref(self) -> bool:
        """The reference is a swarm beacon (it sends hop counts), not a pre-programmed one.

        The rules of where to climb and how to join a leg are the swarm's: a beacon with a
        pre-programmed signal (the paper's experiment) is flown exactly as the flight code does.
        """
        return self.ref is not None and self.ref in self.swarm.beacons.by_id

    def _near_spot(self, near_m: float) -> bool:
        """Within `near_m` (horizontally) of the tip of the perch leg."""
        return self.position.ready and self.waypoints.horizontal_error_m(self.position.p_hat) <= near_m

    def _perch_spot_taken(self, sense: wire.Sense) -> int:
        """The beacon hanging near the tip of the current perch leg (not the reference itself), or -1."""
        wp = self.waypoints.current
        if self.ref is None or wp is None or not self.waypoints.waypoints[-1].perch or not self.position.ready:
            return -1
        tip_b = np.asarray(self.waypoints.waypoints[-1].xyz_b[:2])
        tip_e = (rot_z(-self.delta)[:2, :2] @ (tip_b - self.position.p_hat[:2])).tolist()
        return self.swarm.beacon_near(sense, tip_e, self.params.swarm.spot_taken_m, exclude=(self.ref,))
