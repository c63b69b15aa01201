"""The paper's explorer role: goal-directed flight (Sect. III-A) from take-off to perching.

landed → take-off → fly the waypoints of its reference beacon → switch reference when it
passes in front of another beacon → at a perch waypoint, climb slowly until the ceiling
holds it → perched, when it becomes a beacon. Its modes are `Mode`; every change of mode
goes through `ExplorerRole.enter`, which checks it against the one table of allowed
transitions (`TRANSITIONS`).

A variant of the explorer is not a subclass: it is the `ExplorerRules` the role is given,
called at the named points of each cycle (the paper's own rules are the no-ops of the
base class; the swarm's are agent/swarm_explorer_role.py). Randomness (the loiter times)
comes from the generator it is given; time from the sense frames.
"""

from __future__ import annotations

import enum
import math
from dataclasses import dataclass

import numpy as np

from swarmbed.agent import packets as pk
from swarmbed.agent.altitude_control import AltitudeController
from swarmbed.agent.beacon_selection import Sighting, select_reference
from swarmbed.agent.flight import combine, to_body
from swarmbed.agent.frames import delta_rad, explorer_in_beacon, rot_z
from swarmbed.agent.obstacle_avoidance import ROBOT_HEIGHT_M, AvoidanceController, yield_to_robots
from swarmbed.agent.role_io import Heard, Outgoing, RoleOutput
from swarmbed.agent.velocity_control import PositionFilter, VelocityController
from swarmbed.agent.waypoints import WaypointController
from swarmbed.agent.yaw_control import YawController
from swarmbed.core import wire
from swarmbed.core.scenario import AgentView


class Mode(enum.StrEnum):
    """An explorer's flight mode (its telemetry's `mode`)."""

    LANDED = "landed"  # on the floor, waiting for its launch and a reference
    TAKEOFF = "takeoff"
    WAYPOINT = "waypoint"  # flying its reference's waypoints
    PERCH_CLIMB = "perch_climb"  # under its perch point, climbing into the ceiling
    HOLD = "hold"  # no usable reference (or the swarm's fail-safe): hover where it is
    LANDING = "landing"
    DOWN = "down"  # landed at the end of a flight
    CRASHED = "crashed"
    PERCHED = "perched"


M = Mode
# Robots closer than this in altitude can collide: the bodies overlap within the robot's
# height, and 0.15 m more covers 2.5 s.d. of the IR elevation at 2 m. It was 0.5 m, under
# the height, and two explorers 0.55 m apart in altitude crashed (generated floor 9).
BODY_BAND_M = ROBOT_HEIGHT_M + 0.15
# A robot seen this many ticks back still pushes and is still yielded to: in a crowd the
# shared IR channel shows each robot only every ceil(crowd / slots) sensor cycles, one a tick
# (every 4th with 40 robots in a lobby), and two explorers flying head on saw each other 1
# tick in 4 and crashed.
ROBOT_MEMORY_TICKS = 4
AIRBORNE = frozenset({M.TAKEOFF, M.WAYPOINT, M.PERCH_CLIMB, M.HOLD})
# Every change of mode there is. The world's flags (crashed, perched) override any mode.
TRANSITIONS: dict[Mode, frozenset[Mode]] = {
    M.LANDED: frozenset({M.TAKEOFF, M.DOWN}),
    M.TAKEOFF: frozenset({M.WAYPOINT, M.HOLD, M.LANDING}),
    M.WAYPOINT: frozenset({M.PERCH_CLIMB, M.HOLD, M.LANDING}),
    M.PERCH_CLIMB: frozenset({M.WAYPOINT, M.HOLD, M.LANDING}),
    M.HOLD: frozenset({M.WAYPOINT, M.LANDING}),
    M.LANDING: frozenset({M.DOWN}),
    M.DOWN: frozenset({M.LANDED}),  # the swarm's explorer goes again when a beacon signals it
    M.CRASHED: frozenset(),
    M.PERCHED: frozenset(),
}
for _m in TRANSITIONS:
    if _m not in (M.CRASHED, M.PERCHED):
        TRANSITIONS[_m] = TRANSITIONS[_m] | {M.CRASHED, M.PERCHED}


class TransitionError(RuntimeError):
    pass


_NAV_REQUEST = pk.NavRequest().encode()  # the same bytes every time: encoded once


class ExplorerRules:
    """Where a variant changes the paper's explorer: each method is called at one point of
    `ExplorerRole.step`, with the explorer, and does nothing here (the paper's own rules)."""

    def before_step(self, ex: ExplorerRole, sense: wire.Sense, heard: list[Heard]) -> None:
        """First thing in a cycle."""

    def after_step(self, ex: ExplorerRole, sense: wire.Sense, out: RoleOutput) -> None:
        """Last thing in a cycle, with its output (which it may change)."""

    def before_hearing(self, ex: ExplorerRole, heard: list[Heard], tick: int) -> None:
        """Before the explorer notes the beacons it heard (hellos, NavInfo) and forgets the silent ones."""

    def after_hearing(self, ex: ExplorerRole, heard: list[Heard], tick: int) -> None:
        """After it has."""

    def sightings(self, ex: ExplorerRole, sense: wire.Sense, seen: dict[int, Sighting]) -> dict[int, Sighting]:
        """The beacons in sight that may be its reference this cycle."""
        return seen

    def keep_reference(self, ex: ExplorerRole, sightings: dict[int, Sighting], tick: int) -> bool:
        """True: keep the reference this cycle without choosing again."""
        return False

    def before_switch(self, ex: ExplorerRole) -> None:
        """Before it switches to a new reference beacon."""

    def after_switch(self, ex: ExplorerRole, info: pk.NavInfo) -> None:
        """After it has, with the new reference's NavInfo."""

    def adopt(self, ex: ExplorerRole, info: pk.NavInfo, p_b: np.ndarray) -> bool:
        """True: the rules took care of a NavInfo's leg (the explorer does not adopt it)."""
        return False

    def measured(self, ex: ExplorerRole, k: int, p_b: np.ndarray) -> None:
        """After a position fix p_b in beacon k's frame."""

    def before_transitions(self, ex: ExplorerRole, sense: wire.Sense) -> bool:
        """False: no change of mode this cycle."""
        return True

    def after_transitions(self, ex: ExplorerRole, sense: wire.Sense, altitude_m: float) -> None:
        """After the explorer's own changes of mode."""


PAPER_RULES = ExplorerRules()


@dataclass
class _BeaconNote:
    """What an explorer knows of one beacon: when it last heard of it, its last NavInfo, its height."""

    heard_tick: int
    info: pk.NavInfo | None = None
    info_tick: int = -1  # tick the NavInfo was sent
    height_m: float | None = None  # the beacon's altitude above the floor, a running mean
    height_n: int = 0


class ExplorerRole:
    """Goal-directed flight (Sect. III-A) from take-off to perching."""

    def __init__(self, view: AgentView, rng: np.random.Generator, rules: ExplorerRules = PAPER_RULES):
        self.rules = rules
        self.id = view.robot_id
        self.params = p = view.params
        self.nav = p.navigation
        self.tick_s = view.tick_s
        self.rng = rng
        self.launch_s = (
            p.swarm.first_launch_s + max(view.launch_slot, 0) * p.swarm.launch_interval_s
            if view.launch_slot >= 0
            else 0.0
        )
        self.mode: Mode = M.LANDED
        self.beacons: dict[int, _BeaconNote] = {}
        self.ref: int | None = None
        self.pending: int | None = None
        self.last_request_tick = -(10**9)
        self.adopted: tuple[object, ...] | None = None  # the leg flown: (ref, d, flags), or a rule's own key
        self.position = PositionFilter(
            p.velocity.position_lowpass, self.tick_s, p.velocity.velocity_lowpass, p.velocity.position_predict
        )
        # With integral action the recursion must be bounded (wind-up); without, it must not (offset).
        self.velocity = VelocityController(
            p.velocity, self.tick_s, p.max_tilt_cmd_rad if p.velocity.ti_s < 1e6 else np.inf
        )
        self.yaw = YawController(p.yaw)
        self.waypoints = WaypointController(p.waypoint, self.tick_s, rng)
        self.avoidance = AvoidanceController(p.avoidance)
        self._robots_seen: dict[int, tuple[int, wire.IrDetection]] = {}  # robot: (tick, its newest detection)
        self.altitude = AltitudeController(p.altitude, self.tick_s)
        self.delta = 0.0
        self.h_target = 0.0  # where the waypoints want the altitude
        self.h_ref = 0.0  # the altitude PID's set-point: follows h_target at most at climb_ms
        self.last_fix_tick: int | None = None
        self.lost_since_s: float | None = None
        self.hold_terms = {"v": np.zeros(2), "w": np.zeros(2)}
        self.last_tick: int | None = None
        self.perched = False
        self.land_requested = False

    # -- helpers ---------------------------------------------------------------------

    def note(self, k: int, tick: int) -> _BeaconNote:
        """What it knows of beacon k, heard of at `tick`."""
        note = self.beacons.get(k)
        if note is None:
            note = self.beacons[k] = _BeaconNote(tick)
        note.heard_tick = max(note.heard_tick, tick)
        return note

    def _hear(self, heard: list[Heard], tick: int) -> None:
        self.rules.before_hearing(self, heard, tick)
        for h in heard:
            if isinstance(h.packet, pk.BeaconHello):
                self.note(h.sender_id, tick)
            elif isinstance(h.packet, pk.NavInfo):
                note = self.note(h.sender_id, tick)
                if h.tick_sent >= note.info_tick:
                    note.info, note.info_tick = h.packet, h.tick_sent
            elif isinstance(h.packet, pk.Land):
                self.land_requested = True
        for k in [k for k, n in self.beacons.items() if tick - n.heard_tick > self.nav.beacon_ttl_ticks]:
            del self.beacons[k]
            if self.ref == k:
                self.ref = None
            if self.pending == k:
                self.pending = None
        self.rules.after_hearing(self, heard, tick)

    def _sightings(self, sense: wire.Sense, altitude_m: float) -> dict[int, Sighting]:
        out = {}
        beacons = self.beacons
        for det in [d for d in sense.detections if d.emitter_id in beacons]:  # only beacons: a crowd costs a test each
            note = beacons[det.emitter_id]
            out[det.emitter_id] = Sighting(det.emitter_id, det.range_m, det.bearing_rad, det.elevation_rad)
            # A beacon is static: its height above the floor is a running mean of
            # (my altitude + the height difference I see), good long before I switch to it.
            h = altitude_m + det.range_m * math.sin(det.elevation_rad)
            note.height_n += 1
            w = max(1.0 / note.height_n, self.nav.beacon_height_lowpass_min)
            note.height_m = h if note.height_m is None else note.height_m + w * (h - note.height_m)
        return self.rules.sightings(self, sense, out)

    def _choose_reference(self, sightings: dict[int, Sighting], tick: int) -> int | None:
        if self.rules.keep_reference(self, sightings, tick):
            return self.ref
        return select_reference(
            self.ref,
            list(sightings.values()),
            self._flight_dir_e(),
            switch_margin_m=self.nav.switch_margin_m,
            max_elevation_rad=self.nav.overhead_max_elevation_rad,
        )

    def fresh_info(self, k: int | None, tick: int) -> pk.NavInfo | None:
        """Beacon k's newest NavInfo, if it is recent enough to use."""
        note = self.beacons.get(k) if k is not None else None
        if note is None or note.info is None or tick - note.info_tick > self.nav.beta_max_age_ticks:
            return None
        return note.info

    def _robots_nearby(self, sense: wire.Sense) -> list[tuple[float, float]]:
        """(horizontal range, bearing) of the robots near this one that it may hit, for the push and the yield.

        Called every cycle in flight: it also keeps the newest sighting of every robot seen.

        Only on a waypoint leg: taking off from the waiting cluster, holding in a queue or
        climbing to perch, the neighbours are meant to be close. Beacons are left out: they hang still,
        and the proximity field sees them as it sees a wall. So is a robot out of this
        one's altitude band (BODY_BAND_M), which it cannot hit. A robot missing from this
        cycle's frame counts where it was last seen, for ROBOT_MEMORY_TICKS.
        """
        tick = sense.tick
        seen = self._robots_seen
        seen.update({d.emitter_id: (tick, d) for d in sense.detections})
        for k in [k for k, (t, _) in seen.items() if tick - t > ROBOT_MEMORY_TICKS]:
            del seen[k]
        if self.mode != M.WAYPOINT:
            return []
        out = []
        for k, (_, d) in seen.items():
            if k in self.beacons or abs(d.range_m * math.sin(d.elevation_rad)) >= BODY_BAND_M:
                continue
            out.append((d.range_m * math.cos(d.elevation_rad), d.bearing_rad))
        return out

    def _flight_dir_e(self) -> np.ndarray | None:
        if self.ref is None or not self.waypoints.active:
            return None
        return to_body(self.waypoints.direction_b, self.delta)

    def _measure(self, k: int, s: Sighting, info: pk.NavInfo, altitude_m: float) -> tuple[float, np.ndarray]:
        """(δ, p_e^b) from this cycle's α, range, elevation and the beacon's β (eqs. 1, 3)."""
        d = delta_rad(s.bearing_rad, info.beta_rad)
        p = explorer_in_beacon(s.range_m, info.beta_rad, s.elevation_rad)
        # The height in the beacon frame from the altimeter and the beacon's mean height:
        # far less noisy than r·sin(elevation) at several metres.
        p[2] = altitude_m - self.height_m(k)
        self.rules.measured(self, k, p)
        return d, p

    def height_m(self, k: int | None) -> float:
        """Beacon k's height above the floor (known once it has been seen)."""
        assert k is not None
        h = self.beacons[k].height_m
        assert h is not None, f"beacon {k}: its height is not known yet"
        return h

    def _switch(self, k: int, s: Sighting, info: pk.NavInfo, altitude_m: float) -> None:
        """Reference beacon k from now on: its frame, its waypoint set, velocity carried over."""
        self.rules.before_switch(self)
        d, p = self._measure(k, s, info, altitude_m)
        if self.ref is not None and self.position.ready:
            rot = rot_z(d - self.delta)[:2, :2]  # old beacon frame -> new beacon frame
            v = self.position.v_hat.copy()
            v[:2] = rot @ v[:2]
            self.velocity.rotate(rot)
            self.avoidance.rotate(rot)
            self.hold_terms = {name: rot @ u for name, u in self.hold_terms.items()}
            self.position.reset(p, v)
        else:
            self.position.reset(p)
        self.yaw.reset()
        self.ref, self.pending, self.delta = k, None, d
        self.adopted = None
        self._adopt_if_new(info, p)
        self.rules.after_switch(self, info)

    def _adopt_if_new(self, info: pk.NavInfo, p_b: np.ndarray) -> None:
        if self.rules.adopt(self, info, p_b):
            return
        self.adopt_leg(info, p_b)

    def adopt_leg(self, info: pk.NavInfo, p_b: np.ndarray) -> None:
        """Fly the leg of a valid NavInfo from p_b, unless it is the one it flies already."""
        if not info.valid:
            return
        key = (self.ref, tuple(round(c, 2) for c in info.nav_m), info.flags)
        if key != self.adopted:
            self.adopted = key
            self.waypoints.adopt(info.nav_m, info.perch, p_b)

    # -- one cycle -------------------------------------------------------------------

    def step(self, sense: wire.Sense, heard: list[Heard]) -> RoleOutput:
        self.rules.before_step(self, sense, heard)
        out = self._fly(sense, heard)
        self.rules.after_step(self, sense, out)
        return out

    def _fly(self, sense: wire.Sense, heard: list[Heard]) -> RoleOutput:
        tick, now = sense.tick, sense.sim_time_s
        self._hear(heard, tick)
        out = RoleOutput()
        if sense.flags & wire.FLAG_CRASHED:
            self.mode = M.CRASHED  # the world says so: whatever the mode was
        elif sense.flags & wire.FLAG_PERCHED:
            self.mode = M.PERCHED
            self.perched = True
        if self.mode in (M.CRASHED, M.PERCHED):
            out.mode = self.mode
            return out

        altitude = self.altitude.observe(sense.altitude_m)
        sightings = self._sightings(sense, altitude)

        # -- which beacon to reference (Sect. III-A.3) --
        choice = self._choose_reference(sightings, tick)
        if choice is not None and choice != self.ref:
            if choice != self.pending:
                self.last_request_tick = -(10**9)  # ask the new one at once
            self.pending = choice
        else:
            self.pending = None
        for k in (self.ref, self.pending):
            if k is not None and tick - self.last_request_tick >= self.nav.request_every_ticks:
                out.tx.append(Outgoing(wire.Medium.RADIO, k, _NAV_REQUEST))
        if any(o.dest in (self.ref, self.pending) for o in out.tx):
            self.last_request_tick = tick
        if self.pending is not None and self.pending in sightings:
            info = self.fresh_info(self.pending, tick)
            if info is not None:
                self._switch(self.pending, sightings[self.pending], info, altitude)
                out.terms["switched"] = 1.0

        # -- this cycle's fix in the reference frame --
        fix = False
        info = self.fresh_info(self.ref, tick)
        if self.ref in sightings and info is not None and self.beacons[self.ref].height_m is not None:
            d, p_meas = self._measure(self.ref, sightings[self.ref], info, altitude)
            self.delta = d
            self._adopt_if_new(info, p_meas)
            # eq. 7 over the time since the last fix (a dropped frame in realtime is two ticks)
            gap = 1 if self.last_fix_tick is None else max(tick - self.last_fix_tick, 1)
            p_hat, v_hat = self.position.update(self.waypoints.blend_sample(p_meas), gap * self.tick_s)
            self.last_fix_tick = tick
            self.lost_since_s = None
            fix = True
        elif self.lost_since_s is None:
            self.lost_since_s = now

        self._transitions(sense, now, fix, altitude)
        out.mode = self.mode
        out.ref_beacon = -1 if self.ref is None else self.ref
        if self.mode in (M.LANDED, M.DOWN):
            return out

        # -- the controllers (eqs. 4-13) --
        terms_b: dict[str, np.ndarray] = {}
        robots = self._robots_nearby(sense)
        if fix:
            terms_b["v"] = self.velocity.step(v_hat)
            if self.mode in (M.WAYPOINT, M.PERCH_CLIMB):
                u_w, z_target, wp_terms = self.waypoints.step(p_hat, now)
                if robots:  # ours: a robot ahead on the line of flight (obstacle_avoidance.yield_to_robots)
                    u_w, terms_b["yield"], fade = yield_to_robots(u_w, v_hat, robots, self.delta, self.params.avoidance)
                    out.terms["yield_fade"] = fade
                terms_b["w"] = u_w
                out.terms.update(wp_terms)
                if z_target is not None and self.mode == M.WAYPOINT:
                    self.h_target = self.height_m(self.ref) + z_target
            else:
                terms_b["w"] = np.zeros(2)
            self.hold_terms = {"v": terms_b["v"], "w": terms_b["w"]}
            yaw = self.yaw.step(self.delta)
            out.terms.update({"x_b_m": float(p_hat[0]), "y_b_m": float(p_hat[1]), "z_b_m": float(p_hat[2])})
            out.terms.update({"vx_b_ms": float(v_hat[0]), "vy_b_ms": float(v_hat[1]), "delta_rad": self.delta})
        else:
            # A short gap in the fixes keeps the last command; a longer one, a hold or a landing
            # flies level (NavigationParams.hold_command_s).
            short_gap = (
                self.mode not in (M.HOLD, M.LANDING)
                and self.lost_since_s is not None
                and now - self.lost_since_s < self.nav.hold_command_s
            )
            terms_b = dict(self.hold_terms) if short_gap else {"v": np.zeros(2), "w": np.zeros(2)}
            yaw = 0.0
        u_oa, o_b = (
            self.avoidance.step(sense.proximity_m, self.delta, robots)
            if sense.proximity_m
            else (np.zeros(2), np.zeros(2))
        )
        terms_b["oa"] = u_oa
        att = combine(terms_b, yaw, self.delta, self.params.max_tilt_cmd_rad, self.params.max_yaw_cmd_rad)

        a = self.params.altitude
        if self.mode == M.PERCH_CLIMB:
            wp = self.waypoints.current
            assert wp is not None  # climbing to perch: at its perch waypoint
            top = self.height_m(self.ref) + wp.xyz_b[2] if self.ref in self.beacons else math.inf
            # A slow ramp of the set-point; it may run a little past the ceiling so the
            # robot keeps pressing up until the magnet takes it.
            self.h_ref = min(max(self.h_ref, altitude) + a.perch_climb_ms * self.tick_s, top + 0.3)
        elif self.mode == M.LANDING:
            self.h_ref = max(self.h_ref - a.landing_sink_ms * self.tick_s, -0.5)
        else:
            # height changes (take-off, a new waypoint height) ramp at climb_ms: no jump of the set-point
            step = a.climb_ms * self.tick_s
            self.h_ref += min(max(self.h_target - self.h_ref, -step), step)
        thrust, alt_terms = self.altitude.step(self.h_ref)

        out.pitch_rad, out.roll_rad, out.yaw_rad = att.pitch_rad, att.roll_rad, att.yaw_rad
        out.thrust_frac = thrust
        out.flags = wire.CMD_MOTORS_ON
        out.terms.update(att.terms)
        out.terms.update(alt_terms)
        out.terms.update({"o_b_x": float(o_b[0]), "o_b_y": float(o_b[1]), "h_ref_m": self.h_ref, "fix": float(fix)})
        if self.waypoints.active:
            out.waypoint_b = [float(c) for c in self.waypoints.target_b()]
        return out

    def enter(self, mode: Mode) -> None:
        """Change to `mode`, one of the transitions of `TRANSITIONS` (anything else is a bug, said at once)."""
        if mode != self.mode:
            if mode not in TRANSITIONS[self.mode]:
                raise TransitionError(
                    f"explorer {self.id}: no transition {self.mode} -> {mode} (explorer_role.TRANSITIONS)"
                )
            self.mode = mode

    def _transitions(self, sense: wire.Sense, now: float, fix: bool, altitude: float) -> None:
        if self.rules.before_transitions(self, sense):
            self._own_transitions(sense, now, fix, altitude)
            self.rules.after_transitions(self, sense, altitude)

    def _own_transitions(self, sense: wire.Sense, now: float, fix: bool, altitude: float) -> None:
        a = self.params.altitude
        lost_s = 0.0 if self.lost_since_s is None else now - self.lost_since_s
        if self.land_requested and self.mode in (M.TAKEOFF, M.WAYPOINT, M.PERCH_CLIMB, M.HOLD):
            self.enter(M.LANDING)
            self.h_ref = self.h_target = altitude
        if self.mode == M.LANDED:
            if self.land_requested:
                self.enter(M.DOWN)
            elif now >= self.launch_s and fix and self.waypoints.active:
                self.enter(M.TAKEOFF)
                z = float(self.waypoints.target_b()[2])  # a float, not a numpy scalar, in the altitude loop
                wp = self.waypoints.current
                assert wp is not None  # waypoints.active
                self.h_target = self.height_m(self.ref) + z if not wp.hold_z else a.cruise_m
                self.h_ref = sense.altitude_m
                self.altitude.reset()
                self.altitude.observe(sense.altitude_m)
        elif self.mode == M.TAKEOFF:
            if altitude >= a.takeoff_clear_m:
                self.enter(M.WAYPOINT)
        elif self.mode == M.WAYPOINT:
            wp = self.waypoints.current
            if wp is not None and wp.perch and fix and self.position.p_hat is not None:
                if self.waypoints.horizontal_error_m(self.position.p_hat) < a.perch_start_m:
                    self.enter(M.PERCH_CLIMB)
        if self.mode in (M.WAYPOINT, M.PERCH_CLIMB, M.TAKEOFF) and lost_s > self.nav.lost_reference_s:
            self.enter(M.HOLD)
            self.h_ref = self.h_target = altitude
        elif self.mode == M.HOLD:
            if fix:
                self.enter(M.WAYPOINT)
            elif lost_s > 5.0 * self.nav.lost_reference_s:
                self.enter(M.LANDING)
        if self.mode == M.LANDING and sense.flags & wire.FLAG_LANDED:
            self.enter(M.DOWN)
