"""Parameters of an agent: controller gains and filters (Sect. III-A), swarm constants (III-B).

The paper's gains were "hand tuned" and not published; ours are tuned against the
paper's own experiment (tests/scenarios/test_paper_inprocess.py) and say so. Where the
paper gives a number (ε = 20 cm, loiter 1-2 s, R_t = 30 cm, N = 8, T_s = 20 ms) it is
the default. Tilt vectors are radians of pitch/roll, distances metres, times seconds.
"""

from __future__ import annotations

import re
from dataclasses import dataclass, field

# "package.module:ClassName", or a built-in's short name ("swarm", "paper")
CONTROLLER_SPEC = re.compile(
    r"^([A-Za-z_][A-Za-z0-9_]*(\.[A-Za-z_][A-Za-z0-9_]*)*:[A-Za-z_][A-Za-z0-9_]*|[a-z_][a-z0-9_]*)?$"
)


def check_controller(spec: str, name: str) -> None:
    """ValueError unless `spec` names a controller the way docs/controllers.md says."""
    if not isinstance(spec, str) or not CONTROLLER_SPEC.match(spec):
        raise ValueError(f"{name} = {spec!r}: expected 'package.module:ClassName' or a built-in's name like 'swarm'")


@dataclass(frozen=True)
class VelocityGains:  # eqs. 7-9
    kp: float = 0.07  # rad per m/s of velocity error (tuned)
    ti_s: float = 1e9  # no integral action: v_ref = 0 is pure damping (paper)
    td_s: float = 0.0  # a derivative of a differentiated noisy position is all noise
    position_lowpass: float = 0.1  # weight of a new p_e^b sample in the first-order filter (tuned)
    velocity_lowpass: float = 0.15  # weight of a new eq. 7 velocity in a second filter (ours; 1 = off)
    position_predict: bool = True  # filter around p̂ + v̂ T_s: no lag at constant speed (ours)


@dataclass(frozen=True)
class YawGains:  # eq. 10
    kp: float = 0.05  # the world closes Δψ at Δψ / 0.15 s, so this aligns in ≈ 3 s (tuned)
    kd: float = 0.0


@dataclass(frozen=True)
class WaypointGains:  # eq. 11
    kp: float = 0.2  # rad of tilt per m of error (tuned)
    # The error is clamped to this (ours): it sets the cruise speed, kp·max_error·g /
    # (g·velocity.kp + drag) ≈ 1.0 m/s with the world's drag of 0.35 /s.
    max_error_m: float = 0.53
    epsilon_m: float = 0.20  # arrival margin (paper)
    loiter_min_s: float = 1.0  # loiter 1-2 s at each waypoint (paper)
    loiter_max_s: float = 2.0
    rt_m: float = 0.30  # R_t: within this the waypoint is filtered into the position (paper)
    rt_filter: float = 0.6  # weight of the waypoint in that filter (tuned)
    spacing_m: float = 3.0  # linear subdivision of d^b: k = ceil(|d^b| / spacing) (tuned)


@dataclass(frozen=True)
class AvoidanceGains:  # eqs. 12-13
    kp: float = 0.03  # rad of tilt per unit of o^b (tuned)
    kd: float = 0.0
    max_r_m: float = 3.0  # MAX_r: wider than half the 3.4 m corridor, so both walls centre the robot
    # Ours: a push from each robot the IR sensor sees in this one's altitude band, within
    # robot_r_m horizontally (robot_kp 0: off). Two explorers head on at cruise speed close
    # at 3 m/s, past the world's 2.5 m/s crash speed; eq. 12's soft field does not stop them.
    robot_kp: float = 0.2  # rad of tilt from a robot at zero range (tuned: 0.4 left hall_kills at 0.84)
    robot_r_m: float = 1.5
    # Ours: yield to a robot ahead on the line of flight (`obstacle_avoidance.yield_to_robots`).
    # The push above is too soft for two explorers sent head on (floor 14: 1.8 + 1.2 m/s from
    # 3.8 m apart, wrecked at 2.8 m/s). Within yield_slow_m ahead and yield_width_m of the line,
    # the waypoint's pull along it fades to nothing at yield_stop_m, a brake of yield_brake_kp
    # rad per m/s takes its place, and the robot steps aside, away from the other, with up to
    # yield_side_kp rad (both do, so two robots head on pass each other). yield_slow_m 0: off.
    yield_slow_m: float = 2.0
    yield_stop_m: float = 0.8
    yield_width_m: float = 0.7
    yield_brake_kp: float = 0.15
    yield_side_kp: float = 0.1

    def __post_init__(self) -> None:
        if self.yield_slow_m > 0 and not 0 <= self.yield_stop_m < self.yield_slow_m:
            raise ValueError(
                f"yield_stop_m = {self.yield_stop_m}, yield_slow_m = {self.yield_slow_m}: the yield fades "
                "from yield_slow_m down to yield_stop_m, expected 0 <= yield_stop_m < yield_slow_m "
                "(or yield_slow_m = 0: no yield)"
            )


@dataclass(frozen=True)
class AltitudeGains:
    # Soft on purpose (tuned): the IR altimeter's noise grows with the height (3.4 cm s.d.
    # at 0.6 m, world.altimeter in scenarios/paper_corridor.toml), and the derivative of
    # that noise through kd = 0.5, kp = 0.6 shook the thrust by 15 % (s.d., tick to tick
    # 18 %); these gains keep it at 2.4 %. The price is the paper's own: a loop this slow
    # lets the vertical disturbances move the robot by ±0.1-0.2 m.
    kp: float = 0.25  # thrust fraction per m
    ki: float = 0.08  # per m·s
    kd: float = 0.12  # per m/s of climb rate
    altitude_lowpass: float = 0.3  # weight of a new altitude sample
    climb_lowpass: float = 0.3  # weight of a new climb-rate sample
    integral_limit_ms: float = 1.0  # bound of Σ e T_s (m·s)
    min_thrust_frac: float = 0.5
    max_thrust_frac: float = 1.5
    cruise_m: float = 1.0  # flight height when no waypoint says otherwise
    takeoff_clear_m: float = 0.4  # above this the explorer leaves take-off and flies its waypoints
    climb_ms: float = 0.5  # the set-point moves to a new height at most this fast (take-off included)
    # The climb into the ceiling (tuned). The paper's explorer took 12.8 - 7.4 = 5.4 s outside
    # the 1-6 m segment, take-off included: it climbed on its way to the perch point, not
    # after it. From its 0.6 m flight height this rate meets the ceiling about where the
    # approach ends; the set-point stops 0.3 m past the ceiling, so the robot arrives at
    # 0.15-0.3 m/s, well under the world's 0.6 m/s attachment limit.
    perch_climb_ms: float = 0.55
    perch_start_m: float = 100.0  # climb once this close (horizontally) to a perch waypoint; large: at once
    landing_sink_ms: float = 0.3


@dataclass(frozen=True)
class NavigationParams:
    """The beacon protocol and the choice of the reference beacon (Sect. III-A.3)."""

    request_every_ticks: int = 5  # an explorer re-asks its reference beacon this often
    request_ttl_ticks: int = 25  # a beacon answers an explorer this long after its last request
    hello_every_ticks: int = 25  # a beacon announces itself this often
    beacon_ttl_ticks: int = 150  # an explorer forgets a beacon it has not heard of for this long
    beta_max_age_ticks: int = 10  # an older β is not used
    lost_reference_s: float = 1.0  # no usable reference this long: hold, then land
    # A gap in the fixes shorter than this keeps the last command (fixes come every two or
    # three ticks; 99.7 % of the gaps on a 40-robot floor are 5 ticks or shorter). A longer
    # one flies level until a fix comes back or lost_reference_s says hold: the velocity
    # estimate behind the last command is that old, and held for a second a wrong one tilts
    # the robot into a wall (generated floor 4, run seed 101: 2.6 m/s after 1.1 s held).
    hold_command_s: float = 0.15
    switch_margin_m: float = 0.3  # another beacon must be this far behind before the explorer switches
    # A beacon steeper than this is "overhead" (≈ 66°): the IR sensor is unreliable within
    # 0.35 rad of the vertical (world.ir.overhead_cone_rad, elevations above 1.22 rad);
    # this keeps 4° of margin and lets an explorer flying 1.3 m under a ceiling beacon
    # switch 0.6 m past it.
    overhead_max_elevation_rad: float = 1.15
    perch_ceiling_margin_m: float = 0.6  # a d^b tip this close to the beacon's ceiling is a perch point
    beacon_height_lowpass_min: float = 0.02  # the beacon's height is a running mean, down to this weight

    def __post_init__(self) -> None:
        if not 0.0 <= self.hold_command_s <= self.lost_reference_s:
            raise ValueError(
                f"hold_command_s = {self.hold_command_s}, lost_reference_s = {self.lost_reference_s}: expected"
                " 0 <= hold_command_s <= lost_reference_s (a gap in the fixes is held, then flown level, then held still)"
            )


@dataclass(frozen=True)
class SwarmParams:  # Sect. III-B; agent/sectors.py, agent/hop_counts.py, agent/swarm.py
    # Reverse hop counts past this stop propagating (the paper's RH_MAX; it gives no value). A
    # beacon this many hops from any empty space is in covered floor: a tip there redeploys
    # towards the demand gradient. At 20, more hops than a 40-robot network spans on a
    # generated floor, covered floor kept its beacons while any edge was left, and the floors
    # ran out of explorers with rooms unseen (floor 10: 0.91 and 5 of 6 rooms at 20, 0.99 and
    # 6 of 6 at 5). Below 5 `office` loses its figure (0.585 in 300 s at 3): README, Generated floors.
    rh_max: int = 5
    launch_interval_s: float = 10.0  # between consecutive explorer launches from the base
    first_launch_s: float = 1.0  # launch slot 0 leaves at this time (lets the base label its surroundings first)
    empty_threshold_m: float = 2.5  # a range reading at least this long labels its direction empty
    # Sectors are sized by the readings that make them: one 45-degree proximity bin must be
    # enough, or a 3.4 m corridor (whose diagonal readings hit the walls) is never expanded into;
    # and three of the scanner's 32 rays (0.59 rad) too: a 1.8 m corridor seen from its centre
    # line is empty that wide only (floor 12 of the sweep stopped a third of the way down its
    # corridor at 0.7).
    min_empty_sector_rad: float = 0.55
    # Doors (ours, agent/swarm.py `_gap_expansion`): with no sector to expand into, a beacon
    # offers a spot by a gap in a wall: a run of at most gap_max_rays readings that pass
    # gap_jump_m beyond the line through the wall points either side (agent/sectors.py `gaps`).
    # Seen within door_incidence_rad of square on and at least min_opening_m across the line of
    # flight (an upper bound: a robot is 0.5 m across), the spot is through it, at least gap_enter_m inside; else (a slant, a shallow room) the spot
    # is gap_front_m in front of it, at least gap_front_gap_m from any beacon.
    gap_jump_m: float = 1.0
    gap_max_rays: int = 4
    min_opening_m: float = 0.7
    door_incidence_rad: float = 0.9
    gap_enter_m: float = 0.9
    gap_front_m: float = 1.0
    gap_front_gap_m: float = 1.2
    gap_front_reach_m: float = 3.0  # a spot in front of a door only for a door this near...
    gap_max_door_m: float = 2.0  # ...and this narrow (wider gaps are open space, where sectors expand)
    beacon_sector_rad: float = 1.5707963267948966  # the paper's 90-degree sector around each observed beacon
    beacon_sector_range_m: float = 5.0  # farther beacons (a lattice's diagonals at 1.41 spacing) mark no sector
    open_sector_rad: float = 1.5  # an empty sector this wide (86 deg) is a large open area: confine to cardinals
    cardinal_clear_rad: float = 0.6  # a cardinal direction must lie this far inside the open sector's edges
    beacon_spacing_m: float = 4.0  # distance from a beacon to the spot it asks a new beacon to perch at
    # A spot in an empty sector (ours, agent/sectors.py `new_floor_m2`) must add this much floor
    # that the beacon sees and no beacon it sees is within coverage_radius_m of (the radius
    # `[success] coverage_radius_m` counts by default); a spot it offers already is kept down
    # to half. 0: any spot (the paper's rule).
    # Without it, rooms filled up with beacons that saw nothing new while far rooms waited
    # (generated floor 12: five beacons in a 5 m x 7 m room, room-3 never reached).
    min_new_floor_m2: float = 2.0
    coverage_radius_m: float = 3.0
    min_spot_gap_m: float = 2.5  # a spot (or a perch) closer than this to a known beacon is refused
    wall_margin_m: float = 0.8  # a spot stays this far short of a wall seen in its direction
    range_window_ticks: int = 50  # a perched beacon smooths its readings over this many frames
    hop_period_ticks: int = 10  # a beacon recomputes and broadcasts its hop counts this often
    silent_neighbour_s: float = 3.0  # a neighbour not heard for this long is forgotten
    fwd_max: int = 60  # forward and event counts past this stop propagating (a part cut off from the base)
    redeploy_after_s: float = 5.0  # reverse count terminated this long before a tip beacon redeploys
    leave_notice_s: float = 1.0  # a redeploying beacon announces its departure this long before it lets go
    perch_near_m: float = 0.5  # an explorer starts its climb to perch this close (horizontally) to its spot
    spot_taken_m: float = 2.0  # an explorer does not perch where a beacon already hangs this close to its spot
    spot_reach_s: float = 40.0  # an explorer on one perch leg this long without perching reports its spot out of reach
    spot_retry_s: float = 60.0  # a way reported taken or out of reach is offered again after this long
    idle_land_s: float = 10.0  # an explorer whose reference has had no signal this long lands (and waits for one)
    # A neighbour that falls silent without a leaving notice (killed, frozen, broken) leaves a
    # hole: its place is the next spot offered, this far beyond it (short of it near a wall):
    # the lost robot still hangs there, so a replacement perches beside it, not into it.
    refill_offset_m: float = 0.5
    refill_holes: bool = True  # false: a lost neighbour's place is just empty space again (to compare)
    redeploy: bool = True  # false: covered beacons stay (to compare a scenario with and without redeployment)

    @property
    def door_spot_taken_m(self) -> float:
        """A spot in front of a door (NAV_DOOR) is taken by a beacon this close: less than the spacing it may keep."""
        return 0.8 * self.gap_front_gap_m

    def __post_init__(self) -> None:
        if self.rh_max < 1 or self.fwd_max < 1:
            raise ValueError(f"rh_max = {self.rh_max}, fwd_max = {self.fwd_max}: hop counts start at 1, expected >= 1")
        if self.fwd_max > 255 or self.rh_max > 255:
            raise ValueError("rh_max and fwd_max must fit the hop packet's one-byte counts: expected <= 255")
        if self.hop_period_ticks < 1 or self.range_window_ticks < 1:
            raise ValueError("hop_period_ticks and range_window_ticks: expected >= 1")
        if self.gap_max_rays < 0 or self.gap_jump_m <= 0 or self.spot_reach_s <= 0 or self.spot_retry_s <= 0:
            raise ValueError(
                f"gap_max_rays = {self.gap_max_rays}, gap_jump_m = {self.gap_jump_m}, spot_reach_s = "
                f"{self.spot_reach_s}, spot_retry_s = {self.spot_retry_s}: expected gap_max_rays >= 0 (0: no doors),"
                " gap_jump_m > 0, spot_reach_s > 0, spot_retry_s > 0"
            )
        if self.min_new_floor_m2 < 0 or self.coverage_radius_m <= 0:
            raise ValueError(
                f"min_new_floor_m2 = {self.min_new_floor_m2}, coverage_radius_m = {self.coverage_radius_m}:"
                " expected min_new_floor_m2 >= 0 (0: any spot) and coverage_radius_m > 0"
            )
        if not 0.0 < self.min_empty_sector_rad <= self.open_sector_rad:
            raise ValueError(
                f"min_empty_sector_rad = {self.min_empty_sector_rad}, open_sector_rad = {self.open_sector_rad}:"
                " expected 0 < min_empty_sector_rad <= open_sector_rad"
            )


@dataclass(frozen=True)
class RoleControllers:
    """`[agent.role_controller]`: a controller per starting role ("" : `[agent] controller`)."""

    base: str = ""
    beacon: str = ""
    explorer: str = ""

    def __post_init__(self) -> None:
        for role in ("base", "beacon", "explorer"):
            check_controller(getattr(self, role), f"role_controller.{role}")


@dataclass(frozen=True)
class AgentParams:
    # The robots' controller (docs/controllers.md): "package.module:ClassName", or a built-in's
    # short name ("swarm", "paper"); "" is the default, "swarm". A robot's own `controller`
    # ([[robots]]) wins over its role's ([agent.role_controller]), which wins over this.
    controller: str = ""
    role_controller: RoleControllers = field(default_factory=RoleControllers)
    velocity: VelocityGains = field(default_factory=VelocityGains)
    yaw: YawGains = field(default_factory=YawGains)
    waypoint: WaypointGains = field(default_factory=WaypointGains)
    avoidance: AvoidanceGains = field(default_factory=AvoidanceGains)
    altitude: AltitudeGains = field(default_factory=AltitudeGains)
    navigation: NavigationParams = field(default_factory=NavigationParams)
    swarm: SwarmParams = field(default_factory=SwarmParams)
    max_tilt_cmd_rad: float = 0.35  # the navigation controller's limit (the world's stabiliser's too)
    max_yaw_cmd_rad: float = 0.5
    telemetry_every_ticks: int = 1
    # the telemetry rides inside the command (one message out per cycle) instead of going
    # on robot/K/telemetry by itself; the log is the same either way. A live view
    # (`swarmbed run --view`), which reads robot/*/telemetry, turns it off.
    telemetry_with_cmd: bool = True
    failsafe_hold_s: float = 0.5  # world or radio silent this long: hold, then land

    def __post_init__(self) -> None:
        check_controller(self.controller, "controller")
