"""The robot's brain: one 50 Hz control cycle from a sense frame and the packets heard.

`Brain(view)` knows only the robot's `AgentView` (its id, role, start state, its
pre-programmed navigation signal, the parameters and its seed). `Brain.step(sense, rx)`
is the whole of one cycle, the same in the process shell (agent/process.py) and in the
in-process harness (swarmbed/inprocess.py):

  1. decode the packets heard (garbage is counted and dropped);
  2. run the robot's current role:
     - `BeaconRole` (the base, a perched beacon): motors off; announce itself now and
       then (`BeaconHello`); to every explorer that asked recently (`NavRequest`) and that
       it sees, send that explorer's bearing β in its own frame and its navigation
       signal d^b (`NavInfo`, 10 bytes) - the explorer's eq. 3 and its waypoints;
     - `ExplorerRole`: landed → take-off → fly the waypoints of its reference beacon →
       switch reference when it passes in front of another beacon → at a perch waypoint,
       climb slowly until the ceiling holds it → perched, when it becomes a beacon;
  3. telemetry every `telemetry_every_ticks`: role, mode, reference, waypoint, every term.

Roles are separate objects so that the swarm behaviour (agent/swarm.py) can
plug in as what a beacon signals (`BeaconRole.nav_source`) and where an explorer heads,
without touching the flight code. Randomness (the loiter times) comes from one
`numpy.random.Generator` seeded from `view.seed`; time from the sense frames.
"""

from __future__ import annotations

import math
from collections.abc import Callable
from dataclasses import dataclass, field

import numpy as np

from swarmbed.agent import packets as pk
from swarmbed.agent.altitude_control import AltitudeController
from swarmbed.agent.beacon_selection import Sighting, select_reference
from swarmbed.agent.flight import combine, to_body
from swarmbed.agent.frames import delta_rad, explorer_in_beacon, rot_z
from swarmbed.agent.obstacle_avoidance import AvoidanceController
from swarmbed.agent.velocity_control import PositionFilter, VelocityController
from swarmbed.agent.waypoints import WaypointController
from swarmbed.agent.yaw_control import YawController
from swarmbed.core import wire
from swarmbed.core.agent_params import AgentParams
from swarmbed.core.scenario import AgentView


@dataclass(frozen=True)
class Outgoing:
    medium: wire.Medium
    dest: int  # wire.BROADCAST or a robot id
    payload: bytes


@dataclass
class Decision:
    pitch_rad: float
    roll_rad: float
    yaw_rad: float
    thrust_frac: float
    flags: int
    tx: list[Outgoing]
    telemetry: wire.Telemetry | None


@dataclass
class Heard:
    """One decoded packet."""

    sender_id: int
    medium: int
    tick_sent: int
    packet: pk.Packet


@dataclass
class RoleOutput:
    pitch_rad: float = 0.0
    roll_rad: float = 0.0
    yaw_rad: float = 0.0
    thrust_frac: float = 0.0
    flags: int = 0
    tx: list[Outgoing] = field(default_factory=list)
    mode: str = ""
    ref_beacon: int = -1
    waypoint_b: list[float] = field(default_factory=list)
    terms: dict[str, float] = field(default_factory=dict)


_NAV_REQUEST = pk.NavRequest().encode()  # the same bytes every time: encoded once

# A beacon's navigation signal: (d^b in its own frame, perch at its tip) or None.
NavSource = Callable[[wire.Sense], tuple[tuple[float, float, float], bool] | None]


def static_nav(nav_m: tuple[float, float, float] | None, perch_margin_m: float) -> NavSource:
    """The pre-programmed d^b of the scenario; its tip is a perch point when it reaches the ceiling.

    The beacon knows how far its own top is from the ceiling (`Sense.ceiling_m`); a tip
    within `perch_margin_m` of that height puts the explorer's top at the ceiling.
    """

    def source(sense: wire.Sense):
        if nav_m is None:
            return None
        return nav_m, nav_m[2] >= sense.ceiling_m - perch_margin_m

    return source


class BeaconRole:
    """The base or a perched beacon: a static reference that answers explorers."""

    def __init__(self, robot_id: int, role: wire.Role, params: AgentParams, nav_source: NavSource):
        self.id = robot_id
        self.role = role
        self.p = params.navigation
        self.nav_source = nav_source
        self.requests: dict[int, int] = {}  # explorer id -> tick of its last request

    def step(self, sense: wire.Sense, heard: list[Heard]) -> RoleOutput:
        tick = sense.tick
        for h in heard:
            if isinstance(h.packet, pk.NavRequest):
                self.requests[h.sender_id] = tick
        out = RoleOutput(mode="beacon" if self.role == wire.Role.BEACON else "base")
        # spread the hellos of many beacons over the period
        if (tick + self.id) % self.p.hello_every_ticks == 0:
            out.tx.append(Outgoing(wire.Medium.RADIO, wire.BROADCAST, pk.BeaconHello(int(self.role)).encode()))
        for k in [k for k, t in self.requests.items() if tick - t > self.p.request_ttl_ticks]:
            del self.requests[k]
        if self.requests:
            nav = self.nav_source(sense)
            if nav is None:
                d, flags = (0.0, 0.0, 0.0), 0
            else:
                d, perch = nav
                flags = pk.NAV_VALID | (pk.NAV_PERCH if perch else 0)
            seen = {det.emitter_id: det for det in sense.detections}
            for k in sorted(self.requests):
                det = seen.get(k)
                if det is not None:
                    info = pk.NavInfo(det.bearing_rad, tuple(d), flags)
                    out.tx.append(Outgoing(wire.Medium.RADIO, k, info.encode()))
            out.terms["answering"] = float(len(self.requests))
        return out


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

    def __init__(self, view: AgentView, rng: np.random.Generator):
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
        self.mode = "landed"
        self.beacons: dict[int, _BeaconNote] = {}
        self.ref: int | None = None
        self.pending: int | None = None
        self.last_request_tick = -(10**9)
        self.adopted: tuple[int, tuple[float, float, float], int] | None = None  # (ref, d, flags)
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

    def _note(self, k: int, tick: int) -> _BeaconNote:
        note = self.beacons.get(k)
        if note is None:
            note = self.beacons[k] = _BeaconNote(tick)
        note.heard_tick = max(note.heard_tick, tick)
        return note

    def _hear(self, heard: list[Heard], tick: int) -> None:
        for h in heard:
            if isinstance(h.packet, pk.BeaconHello):
                self._note(h.sender_id, tick)
            elif isinstance(h.packet, pk.NavInfo):
                note = self._note(h.sender_id, tick)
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
        return out

    def _choose_reference(self, sightings: dict[int, Sighting], tick: int) -> int | None:
        return select_reference(
            self.ref,
            list(sightings.values()),
            self._flight_dir_e(),
            switch_margin_m=self.nav.switch_margin_m,
            max_elevation_rad=self.nav.overhead_max_elevation_rad,
        )

    def _fresh_info(self, k: int | None, tick: int) -> pk.NavInfo | None:
        note = self.beacons.get(k) if k is not None else None
        if note is None or note.info is None or tick - note.info_tick > self.nav.beta_max_age_ticks:
            return None
        return note.info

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
        p[2] = altitude_m - self.beacons[k].height_m
        return d, p

    def _switch(self, k: int, s: Sighting, info: pk.NavInfo, altitude_m: float) -> None:
        """Reference beacon k from now on: its frame, its waypoint set, velocity carried over."""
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

    def _adopt_if_new(self, info: pk.NavInfo, p_b: np.ndarray) -> None:
        if not info.valid:
            return
        key = (self.ref, tuple(round(c, 2) for c in info.nav_m), info.flags)
        if key != self.adopted:
            self.adopted = key
            self.waypoints.adopt(info.nav_m, info.perch, p_b)

    # -- one cycle -------------------------------------------------------------------

    def step(self, sense: wire.Sense, heard: list[Heard]) -> RoleOutput:
        tick, now = sense.tick, sense.sim_time_s
        self._hear(heard, tick)
        out = RoleOutput()
        if sense.flags & wire.FLAG_CRASHED:
            self.mode = "crashed"
        elif sense.flags & wire.FLAG_PERCHED:
            self.mode = "perched"
            self.perched = True
        if self.mode in ("crashed", "perched"):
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
            info = self._fresh_info(self.pending, tick)
            if info is not None:
                self._switch(self.pending, sightings[self.pending], info, altitude)
                out.terms["switched"] = 1.0

        # -- this cycle's fix in the reference frame --
        fix = False
        info = self._fresh_info(self.ref, tick)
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
        if self.mode in ("landed", "down"):
            return out

        # -- the controllers (eqs. 4-13) --
        terms_b: dict[str, np.ndarray] = {}
        if fix:
            terms_b["v"] = self.velocity.step(v_hat)
            if self.mode in ("waypoint", "perch_climb"):
                u_w, z_target, wp_terms = self.waypoints.step(p_hat, now)
                terms_b["w"] = u_w
                out.terms.update(wp_terms)
                if z_target is not None and self.mode == "waypoint":
                    self.h_target = self.beacons[self.ref].height_m + z_target
            else:
                terms_b["w"] = np.zeros(2)
            self.hold_terms = {"v": terms_b["v"], "w": terms_b["w"]}
            yaw = self.yaw.step(self.delta)
            out.terms.update({"x_b_m": float(p_hat[0]), "y_b_m": float(p_hat[1]), "z_b_m": float(p_hat[2])})
            out.terms.update({"vx_b_ms": float(v_hat[0]), "vy_b_ms": float(v_hat[1]), "delta_rad": self.delta})
        elif self.mode in ("hold", "landing"):
            terms_b = {"v": np.zeros(2), "w": np.zeros(2)}
            yaw = 0.0
        else:
            terms_b = dict(self.hold_terms)  # a short gap in the fixes: keep the last command
            yaw = 0.0
        u_oa, o_b = self.avoidance.step(sense.proximity_m, self.delta) if sense.proximity_m else (np.zeros(2), np.zeros(2))
        terms_b["oa"] = u_oa
        att = combine(terms_b, yaw, self.delta, self.params.max_tilt_cmd_rad, self.params.max_yaw_cmd_rad)

        a = self.params.altitude
        if self.mode == "perch_climb":
            top = self.beacons[self.ref].height_m + self.waypoints.current.xyz_b[2] if self.ref in self.beacons else math.inf
            # A slow ramp of the set-point; it may run a little past the ceiling so the
            # robot keeps pressing up until the magnet takes it.
            self.h_ref = min(max(self.h_ref, altitude) + a.perch_climb_ms * self.tick_s, top + 0.3)
        elif self.mode == "landing":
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

    def _transitions(self, sense: wire.Sense, now: float, fix: bool, altitude: float) -> None:
        a = self.params.altitude
        lost_s = 0.0 if self.lost_since_s is None else now - self.lost_since_s
        if self.land_requested and self.mode in ("takeoff", "waypoint", "perch_climb", "hold"):
            self.mode = "landing"
            self.h_ref = self.h_target = altitude
        if self.mode == "landed":
            if self.land_requested:
                self.mode = "down"
            elif now >= self.launch_s and fix and self.waypoints.active:
                self.mode = "takeoff"
                z = float(self.waypoints.target_b()[2])  # a float, not a numpy scalar, in the altitude loop
                self.h_target = self.beacons[self.ref].height_m + z if not self.waypoints.current.hold_z else a.cruise_m
                self.h_ref = sense.altitude_m
                self.altitude.reset()
                self.altitude.observe(sense.altitude_m)
        elif self.mode == "takeoff":
            if altitude >= a.takeoff_clear_m:
                self.mode = "waypoint"
        elif self.mode == "waypoint":
            wp = self.waypoints.current
            if wp is not None and wp.perch and fix:
                if self.waypoints.horizontal_error_m(self.position.p_hat) < a.perch_start_m:
                    self.mode = "perch_climb"
        if self.mode in ("waypoint", "perch_climb", "takeoff") and lost_s > self.nav.lost_reference_s:
            self.mode = "hold"
            self.h_ref = self.h_target = altitude
        elif self.mode == "hold":
            if fix:
                self.mode = "waypoint"
            elif lost_s > 5.0 * self.nav.lost_reference_s:
                self.mode = "landing"
        if self.mode == "landing" and sense.flags & wire.FLAG_LANDED:
            self.mode = "down"


class Brain:
    """One robot's controller: the role it has now, fed one sense frame and its packets per cycle.

    Roles (agent/swarm_roles.py): explorers are `SwarmExplorerRole`s; the base and the
    beacons run the swarm behaviour (`SwarmBeaconRole`), except a beacon whose scenario
    pre-programs its navigation signal (`nav_m`, the paper's experiment), which keeps it.
    An explorer that perches becomes a swarm beacon; a beacon that redeploys lets go and
    becomes an explorer again.
    """

    def __init__(self, view: AgentView):
        from swarmbed.agent.swarm_roles import (
            SwarmExplorerRole,  # swarm_roles builds on this module's roles
        )

        self.view = view
        self.id = view.robot_id
        self.params = view.params
        self.rng = np.random.default_rng(view.seed)
        self.bad_packets = 0
        self.role = {"base": wire.Role.BASE, "beacon": wire.Role.BEACON, "explorer": wire.Role.EXPLORER}[view.role]
        self.explorer: ExplorerRole | None = None
        self.beacon = None
        if self.role == wire.Role.EXPLORER:
            self.explorer = SwarmExplorerRole(view, self.rng)
        elif view.nav_m is not None:
            self.beacon = BeaconRole(
                self.id, self.role, self.params, static_nav(view.nav_m, self.params.navigation.perch_ceiling_margin_m)
            )
        else:
            self.beacon = self._swarm_beacon()

    def _swarm_beacon(self):
        from swarmbed.agent.swarm_roles import SwarmBeaconRole

        return SwarmBeaconRole(self.id, self.role, self.params)

    def _decode(self, rx: list[wire.RxPacket]) -> list[Heard]:
        out = []
        for r in rx:
            try:
                out.append(Heard(r.sender_id, r.medium, r.tick_sent, pk.decode(r.payload)))
            except pk.PacketError:
                self.bad_packets += 1
        return out

    def step(self, sense: wire.Sense, rx: list[wire.RxPacket]) -> Decision:
        heard = self._decode(rx) if rx else []
        hops = (-1, -1, -1)
        if self.explorer is not None:
            out = self.explorer.step(sense, heard)
            if self.explorer.perched:
                # Perched: a beacon now, with a navigation signal of its own from the next tick.
                self.role = wire.Role.BEACON
                self.beacon = self._swarm_beacon()
                self.explorer = None
        else:
            out = self.beacon.step(sense, heard)
            if hasattr(self.beacon, "hops"):
                hops = self.beacon.hops()
            if getattr(self.beacon, "released", False):
                # Redeploying: it let go of the ceiling this tick; it flies as an explorer from the next.
                from swarmbed.agent.swarm_roles import SwarmExplorerRole

                self.role = wire.Role.EXPLORER
                self.explorer = SwarmExplorerRole.released(self.view, self.rng, sense)
                self.beacon = None
        telemetry = None
        every = self.params.telemetry_every_ticks
        if every > 0 and sense.tick % every == 0:
            terms = dict(out.terms)
            terms["bad_packets"] = float(self.bad_packets)
            telemetry = wire.Telemetry(
                self.id, sense.tick, int(self.role), out.mode, out.ref_beacon, out.waypoint_b, *hops, terms
            )
        return Decision(out.pitch_rad, out.roll_rad, out.yaw_rad, out.thrust_frac, out.flags, out.tx, telemetry)
