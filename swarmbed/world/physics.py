"""2.5-D flight dynamics: attitude, thrust and altitude in numpy, the horizontal plane in pymunk.

The robots are quadrotors whose onboard stabiliser (500 Hz, paper Sect. III-A) turns the
navigation controller's relative attitude angles into attitude; we model the closed loop,
not the rotors:

- attitude: pitch and roll follow the commanded Δθ, Δφ (plus the robot's constant trim
  error) through a first-order response of time constant `attitude_tau_s`; the yaw rate
  closes a relative yaw command Δψ at the rate Δψ / `yaw_tau_s`, clockwise positive
  (the paper's convention), so world yaw (counter-clockwise) decreases for Δψ > 0;
- thrust: the collective thrust follows `thrust_frac` through `thrust_tau_s`; 1.0 holds
  the nominal mass against gravity. Like most attitude stabilisers, the robot's tilts
  the thrust vector and keeps its vertical part, so tilting does not sink it;
- horizontal: the tilt of a thrust T·m·g gives the body-frame acceleration
  T·g·tan(θ) forwards (+x body, pitch > 0) and T·g·tan(φ) to the right (−y body,
  roll > 0), rotated by yaw into the world, minus linear drag, plus turbulence;
- vertical: g·(T − 1) minus drag, plus turbulence;
- turbulence: a seeded Ornstein-Uhlenbeck gust acceleration per robot (3-D), advanced
  once per 20 ms tick with its exact discretisation.

`Plane` holds the pymunk space: one circular body per robot, walls as static segments.
Velocities go in and positions and velocities come out in one batch call per substep
(pymunk.batch), so the cost per substep is one C loop, not N Python calls. Robots that
are not airborne (landed, perched, wrecked on the floor) are kinematic bodies: obstacles
that do not move. Robot-robot contacts count only when their altitude bands overlap.
"""

from __future__ import annotations

import math
from dataclasses import dataclass
from typing import Any

import numpy as np
import pymunk
import pymunk.batch as pb

from swarmbed.core.world_params import Airframe, Contact, Drift, WorldParams

G_MS2 = 9.81

ROBOT_TYPE = 1  # pymunk collision types
WALL_TYPE = 2
WALL = -1  # the "other" index of a contact with a wall
_ALL = slice(None)  # every robot, in index order
# where the robots sit in pymunk's body order: (slots, robots, velocity buffer), see Plane._native_order
_Order = tuple[slice | np.ndarray, slice | np.ndarray, np.ndarray]


@dataclass
class FlightState:
    """Every robot's continuous state, robots by index (the World's sorted ids)."""

    xy_m: np.ndarray  # (N, 2) world frame
    vxy_ms: np.ndarray  # (N, 2)
    z_m: np.ndarray  # (N,) bottom of the airframe above the world origin
    vz_ms: np.ndarray
    yaw_rad: np.ndarray  # world frame, counter-clockwise from +x
    yaw_rate_rads: np.ndarray  # counter-clockwise
    pitch_rad: np.ndarray  # actual attitude (> 0: nose down, accelerating forwards)
    roll_rad: np.ndarray  # (> 0: accelerating to the right)
    thrust_frac: np.ndarray  # actual collective thrust, 1.0 = hover
    gust_ms2: np.ndarray  # (N, 3) turbulence acceleration
    trim_rad: np.ndarray  # (N, 2) constant pitch, roll imbalance

    @classmethod
    def at_rest(cls, xy_m: np.ndarray, z_m: np.ndarray, yaw_rad: np.ndarray, trim_rad: np.ndarray) -> FlightState:
        n = len(z_m)
        zero = np.zeros(n)
        return cls(
            xy_m=np.array(xy_m, dtype=float).reshape(n, 2),
            vxy_ms=np.zeros((n, 2)),
            z_m=np.array(z_m, dtype=float),
            vz_ms=zero.copy(),
            yaw_rad=np.array(yaw_rad, dtype=float),
            yaw_rate_rads=zero.copy(),
            pitch_rad=zero.copy(),
            roll_rad=zero.copy(),
            thrust_frac=zero.copy(),
            gust_ms2=np.zeros((n, 3)),
            trim_rad=np.array(trim_rad, dtype=float).reshape(n, 2),
        )


def advance_gusts(gust_ms2: np.ndarray, dt_s: float, drift: Drift, rng: np.random.Generator) -> None:
    """One exact Ornstein-Uhlenbeck step of every robot's gust acceleration, in place."""
    a = math.exp(-dt_s / drift.turbulence_tau_s)
    b = math.sqrt(1.0 - a * a)
    sd = np.array(
        [drift.turbulence_accel_sd_ms2, drift.turbulence_accel_sd_ms2, drift.turbulence_vertical_accel_sd_ms2]
    )
    gust_ms2 *= a
    gust_ms2 += b * sd * rng.standard_normal(gust_ms2.shape)


@dataclass
class SubstepPlan:
    """What the stabiliser does over the next S substeps, for constant set-points.

    The lags have a closed form, so the whole tick's attitude, yaw and thrust are computed
    at once ((S, N) arrays); only velocity, altitude and the plane need the substep loop.
    """

    pitch_rad: np.ndarray  # (S, N) at the end of each substep
    roll_rad: np.ndarray
    yaw_rate_rads: np.ndarray
    yaw_rad: np.ndarray
    thrust_frac: np.ndarray
    dvxy_ms: np.ndarray  # (S, N, 2) velocity change from tilt and gusts over each substep (drag apart)
    dvz_ms: np.ndarray  # (S, N)

    def write(self, s: FlightState, q: int) -> None:
        """Leave the state as it is at the end of substep q."""
        s.pitch_rad[:] = self.pitch_rad[q]
        s.roll_rad[:] = self.roll_rad[q]
        s.yaw_rate_rads[:] = self.yaw_rate_rads[q]
        s.yaw_rad[:] = self.yaw_rad[q]
        s.thrust_frac[:] = self.thrust_frac[q]


def lag_profile(x0: np.ndarray, target: np.ndarray, tau_s: float, dt_s: float, steps: int) -> np.ndarray:
    """(S, N) first-order lag from x0 towards target, at the end of each of `steps` substeps."""
    decay = np.exp(-np.arange(1, steps + 1) * (dt_s / tau_s))[:, None]
    return target + (x0 - target) * decay


def tilt_accel_ms2(
    pitch_rad: np.ndarray, roll_rad: np.ndarray, yaw_rad: np.ndarray, thrust_frac: np.ndarray
) -> np.ndarray:
    """(..., 2) world-frame horizontal acceleration of a tilted thrust T·m·g (broadcasting)."""
    forward = G_MS2 * thrust_frac * np.tan(pitch_rad)
    right = G_MS2 * thrust_frac * np.tan(roll_rad)
    c, si = np.cos(yaw_rad), np.sin(yaw_rad)
    # body x = (c, si), body y (left) = (-si, c); "right" is -y body
    return np.stack([c * forward + si * right, si * forward - c * right], axis=-1)


def plan_substeps(
    s: FlightState,
    targets: tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray],
    airborne: np.ndarray,
    a: Airframe,
    dt_s: float,
    steps: int,
) -> SubstepPlan:
    """The next `steps` substeps of attitude, yaw and thrust, and the velocity changes they cause."""
    tp, tr, tyr, tt = targets
    air = airborne.astype(float)
    pitch = lag_profile(s.pitch_rad, tp, a.attitude_tau_s, dt_s, steps)
    roll = lag_profile(s.roll_rad, tr, a.attitude_tau_s, dt_s, steps)
    yaw_rate = lag_profile(s.yaw_rate_rads, tyr, a.attitude_tau_s, dt_s, steps)
    thrust = lag_profile(s.thrust_frac, tt, a.thrust_tau_s, dt_s, steps)
    yaw = s.yaw_rad + np.cumsum(yaw_rate, axis=0) * (dt_s * air)
    dvxy = (tilt_accel_ms2(pitch, roll, yaw, thrust) + s.gust_ms2[:, :2]) * (dt_s * air)[:, None]
    dvz = (G_MS2 * (thrust - 1.0) + s.gust_ms2[:, 2]) * (dt_s * air)
    return SubstepPlan(pitch, roll, yaw_rate, yaw, thrust, dvxy, dvz)


def max_speed_ms(p: WorldParams) -> float:
    """An upper bound of the horizontal speed any robot can reach (terminal speed at full tilt and thrust, worst gust)."""
    a = p.airframe
    tilt = a.max_tilt_rad + 4.0 * p.drift.imbalance_tilt_sd_rad
    accel = G_MS2 * a.max_thrust_frac * math.tan(min(tilt, 1.5)) + 4.0 * p.drift.turbulence_accel_sd_ms2
    return accel / a.drag_per_s


def check_no_tunnelling(p: WorldParams) -> None:
    """Refuse parameters with which a robot could jump through a wall or another robot in one substep."""
    dt = 1.0 / p.physics_hz
    step_m = max_speed_ms(p) * dt
    # A circle is pushed back out of a segment as long as its centre has not crossed it:
    # half a radius per substep leaves a wide margin (robot-robot closing speeds are 2x).
    limit_m = 0.5 * p.airframe.radius_m
    if 2.0 * step_m > limit_m:
        raise ValueError(
            f"robots could tunnel: at the top speed {max_speed_ms(p):.1f} m/s a substep of "
            f"{dt * 1e3:.2f} ms moves {step_m * 100:.1f} cm (closing {2 * step_m * 100:.1f} cm) "
            f"> {limit_m * 100:.1f} cm; raise world.physics_hz or world.airframe.drag_per_s"
        )


class Plane:
    """The horizontal plane in pymunk: robot discs, static walls, collisions, crash impacts."""

    _FIELDS = pb.BodyFields.POSITION | pb.BodyFields.VELOCITY

    def __init__(self, xy_m: np.ndarray, walls: np.ndarray, airframe: Airframe, contact: Contact):
        self.space = pymunk.Space()
        self.space.iterations = 10
        # pymunk's defaults assume pixels: 0.1 of overlap would be 10 cm here
        self.space.collision_slop = 0.005
        self.height_m = airframe.height_m
        self.mass_kg = airframe.mass_kg
        self.crash_speed_ms = contact.crash_speed_ms
        self.z_m = np.zeros(len(xy_m))  # the altitudes the band test reads, set by the World
        self.impacts: list[tuple[int, int, float]] = []  # (i, j or WALL, normal speed) over the crash speed
        self.bodies: list[pymunk.Body] = []
        self._index: dict[pymunk.Shape, int] = {}
        for i, (x, y) in enumerate(np.asarray(xy_m, dtype=float)):
            body = pymunk.Body(self.mass_kg, math.inf)  # no spin: the yaw is ours
            body.position = (float(x), float(y))
            shape = pymunk.Circle(body, airframe.radius_m)
            shape.collision_type = ROBOT_TYPE
            shape.elasticity = contact.restitution
            shape.friction = contact.friction
            self.space.add(body, shape)
            self.bodies.append(body)
            self._index[shape] = i
        for x1, y1, x2, y2 in np.asarray(walls, dtype=float).reshape(-1, 4):
            seg = pymunk.Segment(self.space.static_body, (x1, y1), (x2, y2), contact.wall_thickness_m / 2)
            seg.collision_type = WALL_TYPE
            seg.elasticity = contact.restitution
            seg.friction = contact.friction
            self.space.add(seg)
        self.space.on_collision(ROBOT_TYPE, ROBOT_TYPE, pre_solve=self._robot_robot)
        self.space.on_collision(ROBOT_TYPE, WALL_TYPE, pre_solve=self._robot_wall)
        self._in = pb.Buffer()
        self._out = pb.Buffer()
        self._order: _Order | None = None  # see _native_order

    # -- state changes -----------------------------------------------------------------

    def set_static(self, i: int, static: bool) -> None:
        """Kinematic (an immovable obstacle: landed, perched, wrecked) or dynamic (airborne)."""
        body = self.bodies[i]
        if static and body.body_type != pymunk.Body.KINEMATIC:
            body.body_type = pymunk.Body.KINEMATIC
            body.velocity = (0.0, 0.0)
            self._order = None
        elif not static and body.body_type != pymunk.Body.DYNAMIC:
            body.body_type = pymunk.Body.DYNAMIC
            body.mass = self.mass_kg  # pymunk forgets the mass of a body that was kinematic
            body.moment = math.inf
            self._order = None

    def place(self, i: int, x_m: float, y_m: float) -> None:
        self.bodies[i].position = (float(x_m), float(y_m))
        self.bodies[i].velocity = (0.0, 0.0)
        self.space.reindex_shapes_for_body(self.bodies[i])

    # -- one substep -------------------------------------------------------------------

    def step(self, vxy_ms: np.ndarray, dt_s: float) -> tuple[np.ndarray, np.ndarray]:
        """Set every body's velocity, advance dt_s, return (xy (N,2), vxy (N,2)) after collisions."""
        slots, robots, v_native = self._native_order()
        v_native[slots] = vxy_ms[robots]
        pb.set_space_bodies(self.space, pb.BodyFields.VELOCITY, self._in)
        self.space.step(dt_s)
        self._out.clear()
        pb.get_space_bodies(self.space, self._FIELDS, self._out)
        data = np.frombuffer(self._out.float_buf(), dtype=float).reshape(-1, 4)[slots]
        # POSITION packs before VELOCITY (pymunk.batch.get_body_layout)
        if robots is _ALL:
            return data[:, 0:2].copy(), data[:, 2:4].copy()
        xy = np.empty((len(self.bodies), 2))
        v = np.empty((len(self.bodies), 2))
        xy[robots] = data[:, 0:2]
        v[robots] = data[:, 2:4]
        return xy, v

    def _native_order(self) -> _Order:
        """Where the robots sit in pymunk's body order (the walls' static body is in it too).

        (slots, robots, buffer): native slot of each robot, the robot index of each slot
        (`_ALL` when they are simply 0..N-1), and the velocity buffer registered with pymunk.
        """
        if self._order is None:
            buf = pb.Buffer()
            pb.get_space_bodies(self.space, pb.BodyFields.BODY_ID, buf)
            native_ids = np.frombuffer(buf.int_buf(), dtype=np.uintp).tolist()
            by_id = {b.id: i for i, b in enumerate(self.bodies)}
            native = np.array([by_id.get(b, -1) for b in native_ids], dtype=np.intp)
            slot_list = np.flatnonzero(native >= 0)
            robots = native[slot_list]
            if sorted(robots.tolist()) != list(range(len(self.bodies))):
                raise RuntimeError("pymunk.batch did not return every robot body once; did its API change?")
            n = len(self.bodies)
            slots: slice | np.ndarray = slot_list
            if n and slot_list[0] + n - 1 == slot_list[-1]:
                slots = slice(int(slot_list[0]), int(slot_list[0]) + n)  # contiguous: views, not copies
            v_native = np.zeros((len(native), 2))
            self._in.set_float_buf(v_native)
            identity = robots.tolist() == list(range(n))
            self._order = (slots, _ALL if identity else robots, v_native)
        return self._order

    # -- collision callbacks (only while shapes touch) ---------------------------------

    def _robot_robot(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        sa, sb = arbiter.shapes
        i, j = self._index[sa], self._index[sb]
        if abs(self.z_m[i] - self.z_m[j]) >= self.height_m:
            arbiter.process_collision = False  # one flies over the other (2.5-D)
            return
        n = arbiter.normal
        dv = self.bodies[i].velocity - self.bodies[j].velocity  # the shapes' bodies
        speed = dv.x * n.x + dv.y * n.y
        if speed > self.crash_speed_ms:
            self.impacts.append((i, j, float(speed)))

    def _robot_wall(self, arbiter: pymunk.Arbiter, space: pymunk.Space, data: Any) -> None:
        sa, sb = arbiter.shapes
        robot = sa if sa.collision_type == ROBOT_TYPE else sb
        n = arbiter.normal if robot is sa else -arbiter.normal
        i = self._index[robot]
        v = self.bodies[i].velocity  # the robot shape's body
        speed = v.x * n.x + v.y * n.y
        if speed > self.crash_speed_ms:
            self.impacts.append((i, WALL, float(speed)))
