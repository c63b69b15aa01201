"""Parameters of the world server: airframe, attitude response, drift, contact, energy, sensors.

Pure data with defaults and units in the names; a scenario's `[world]` table overrides
any of them. Where the paper gives no number the default says where it came from:
"ARGoS" is the eye-bot model of the ARGoS simulator, "paper" is Stirling
et al. 2012, "chosen" is a plausible value of ours, tuned so that the paper's
controllers (swarmbed/core/agent_params.py) fly the Sect. IV corridor at ≈ 0.7 m/s.
"""

from __future__ import annotations

import math
from dataclasses import dataclass, field


@dataclass(frozen=True)
class Airframe:
    radius_m: float = 0.25  # ARGoS eye-bot body radius
    height_m: float = 0.566  # ARGoS eye-bot height; z of a robot is the bottom of this
    mass_kg: float = 1.0  # chosen; only robot-robot collisions feel it
    max_tilt_rad: float = 0.35  # 20 deg: the stabiliser's limit (chosen)
    attitude_tau_s: float = 0.06  # first-order response of the 500 Hz onboard stabiliser (chosen)
    yaw_tau_s: float = 0.15  # a relative yaw command Δψ is closed at the rate Δψ / yaw_tau_s (chosen)
    max_yaw_rate_rads: float = 1.5  # chosen
    thrust_tau_s: float = 0.05  # motor spin-up (chosen)
    max_thrust_frac: float = 1.8  # of hover thrust (chosen)
    drag_per_s: float = 0.35  # linear horizontal drag: 20 deg of tilt tops out near 10 m/s (chosen)
    vertical_drag_per_s: float = 0.8  # chosen

    def __post_init__(self) -> None:
        for name in ("radius_m", "height_m", "mass_kg", "attitude_tau_s", "yaw_tau_s", "thrust_tau_s"):
            if getattr(self, name) <= 0:
                raise ValueError(f"airframe.{name} = {getattr(self, name)}: expected > 0")
        if not 0 < self.max_tilt_rad < math.pi / 2:
            raise ValueError(f"airframe.max_tilt_rad = {self.max_tilt_rad}: expected between 0 and pi/2")
        if self.drag_per_s <= 0:
            raise ValueError(f"airframe.drag_per_s = {self.drag_per_s}: expected > 0 (it bounds the top speed)")


@dataclass(frozen=True)
class Drift:
    """Why the paper's controllers exist (Sect. I: 'drift due to turbulence and imbalances')."""

    imbalance_tilt_sd_rad: float = 0.015  # per-robot constant trim error, drawn once from the seed (chosen)
    turbulence_accel_sd_ms2: float = 0.12  # Ornstein-Uhlenbeck gust acceleration, horizontal, stationary s.d. (chosen)
    turbulence_vertical_accel_sd_ms2: float = 0.04  # the same process along z (chosen)
    turbulence_tau_s: float = 0.8  # correlation time of the gusts (chosen)

    def __post_init__(self) -> None:
        if self.turbulence_tau_s <= 0:
            raise ValueError(f"drift.turbulence_tau_s = {self.turbulence_tau_s}: expected > 0")


@dataclass(frozen=True)
class Contact:
    perch_max_speed_ms: float = 0.6  # vertical speed into the ceiling that still attaches (chosen)
    crash_speed_ms: float = 2.5  # speed along the contact normal into a wall or robot that wrecks it (chosen)
    floor_crash_speed_ms: float = 2.0  # vertical speed into the floor that wrecks it (chosen)
    ceiling_crash_speed_ms: float = 2.0  # vertical speed into the ceiling that wrecks it (chosen)
    restitution: float = 0.3  # of a bump that is not a crash (chosen)
    friction: float = 0.3  # rubbing along a wall (chosen)
    wall_thickness_m: float = 0.02  # walls are segments this thick in the physics (chosen)
    release_gap_m: float = 0.01  # a released robot starts this far under the ceiling
    perch_rearm_m: float = 0.10  # ...and cannot attach again before it has been this far below it
    liftoff_m: float = 0.02  # a robot taking off lands again only once it has been this far up (chosen)


@dataclass(frozen=True)
class Battery:
    capacity_j: float = 40_000.0  # ~1 Ah at 11.1 V: ≈ 11 min of hover (chosen)
    flying_w: float = 60.0  # at hover thrust; scales with thrust^1.5 (momentum theory)
    perched_w: float = 0.8  # sensor and radio only (Roberts et al. IROS 2008: perching saves the flight power)
    landed_w: float = 0.8
    forced_landing_thrust_frac: float = 0.9  # an empty battery descends at this thrust until it lands (chosen)


@dataclass(frozen=True)
class IrSensor:
    """The 3-D relative positioning sensor (paper ref. [25]): range, bearing, elevation at 50 Hz."""

    range_m: float = 7.0  # must reach the 5-6 m beacon spacing of the experiment (paper, Sect. IV)
    range_sd_m: float = 0.03  # chosen
    range_sd_per_m: float = 0.02  # noise grows with range (signal strength falls off)
    bearing_sd_rad: float = 0.02  # chosen
    bearing_sd_per_m: float = 0.008  # chosen
    elevation_sd_rad: float = 0.03  # chosen
    overhead_cone_rad: float = 0.35  # within this of the vertical the bearing is unreliable (paper, Sect. III-A.3)
    overhead_dropout_p: float = 0.7  # ...and the detection is missing with this probability (chosen)
    # The channel (ir_sensor.emitting_now): each robot emits a pulse of pulse_ms in its own
    # slot of the cycle_ms control cycle, so one cycle has floor(cycle_ms / pulse_ms) slots.
    pulse_ms: float = 1.5  # paper Sect. II: "a short pulse (1.5 ms) of infrared", radio-synchronised
    cycle_ms: float = 20.0  # paper Sect. II: estimates at 50 Hz, one pulse per robot per cycle at most
    shared_channel: bool = True  # False: every robot emits every cycle, whatever the crowd (the model off)

    def __post_init__(self) -> None:
        if not 0.0 <= self.overhead_dropout_p <= 1.0:
            raise ValueError(f"ir.overhead_dropout_p = {self.overhead_dropout_p}: expected 0..1")
        if not 0.0 < self.pulse_ms <= self.cycle_ms:
            raise ValueError(
                f"ir.pulse_ms = {self.pulse_ms}, ir.cycle_ms = {self.cycle_ms}: expected 0 < pulse_ms <= cycle_ms"
                " (at least one slot per cycle)"
            )

    @property
    def slots_per_cycle(self) -> int:
        """How many robots within range of each other can emit in one cycle (13 for the paper's sensor)."""
        return int(math.floor(self.cycle_ms / self.pulse_ms + 1e-9))


@dataclass(frozen=True)
class Proximity:
    """The IR self-reflection ranges of eq. 12, measured from the robot's centre."""

    directions: int = 8  # N of eq. 12
    max_range_m: float = 3.0  # ARGoS eye-bot proximity range
    sd_m: float = 0.02  # chosen
    sd_frac: float = 0.02  # chosen

    def __post_init__(self) -> None:
        if self.directions < 1:
            raise ValueError(f"proximity.directions = {self.directions}: expected at least 1")


@dataclass(frozen=True)
class Scanner:
    """The higher-resolution distance scanner of beacons (paper, Sect. III-B improvement)."""

    rays: int = 32  # ARGoS eye-bot distance scanner
    max_range_m: float = 8.0  # chosen
    sd_m: float = 0.02  # chosen


@dataclass(frozen=True)
class Altimeter:
    """Altitude and ceiling distance, from the same IR self-reflection (paper, Sect. II).

    The sensor reads the strength of its own pulse reflected off the floor (or ceiling),
    so like any signal-strength range its noise grows with the distance: s.d. = sd_m +
    sd_per_m * distance. `scenarios/paper_corridor.toml` gives the paper's robots theirs.
    """

    sd_m: float = 0.01  # chosen
    sd_per_m: float = 0.0  # growth with the distance (0: a constant s.d.)

    def __post_init__(self) -> None:
        if self.sd_m < 0 or self.sd_per_m < 0:
            raise ValueError(f"altimeter.sd_m = {self.sd_m}, sd_per_m = {self.sd_per_m}: expected >= 0")


@dataclass(frozen=True)
class WorldParams:
    physics_hz: int = 500  # the onboard stabiliser's rate (paper, Sect. III-A)
    airframe: Airframe = field(default_factory=Airframe)
    drift: Drift = field(default_factory=Drift)
    contact: Contact = field(default_factory=Contact)
    battery: Battery = field(default_factory=Battery)
    ir: IrSensor = field(default_factory=IrSensor)
    proximity: Proximity = field(default_factory=Proximity)
    scanner: Scanner = field(default_factory=Scanner)
    altimeter: Altimeter = field(default_factory=Altimeter)
    watchdog_s: float = 5.0  # lockstep: wall time a live robot may take to answer before it is declared hung

    def __post_init__(self) -> None:
        if self.physics_hz < 500 or self.physics_hz % 50:
            raise ValueError(f"physics_hz = {self.physics_hz}: expected a multiple of 50, at least 500")
