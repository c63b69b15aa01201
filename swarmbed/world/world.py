"""The world: the only ground truth of a run, stepped one 20 ms control tick at a time.

`World(scenario)` places every robot of the scenario (landed on the floor or perched on
the ceiling, as its `RobotSpec.state` says) and owns one numpy Generator seeded from
`scenario.seed`, split once into a physics stream (trim errors, turbulence) and a
sensor stream (noise), so that how often anyone asks for sensor frames can never change
the ground truth. One tick, as the world server process drives it:

  1. `apply(k, cmd)` for every command that arrived: checked (non-finite or absurd
     values are rejected with a counted `bad_cmd` event and the robot keeps its last
     command), clamped to the stabiliser's limits, stored;
  2. `step()`: releases, take-offs and forced landings; the gusts advance; then
     physics_hz / 50 substeps of attitude, thrust, altitude (numpy) and the horizontal
     plane (pymunk), each followed by the floor, ceiling and crash rules (contact.py);
     the batteries drain (energy.py); the new truth frame goes into the digest;
  3. `truth()`, `sense_all()` (vectorised: ir_sensor.py, proximity.py) and
     `drain_events()` give the process what to publish.

Events (`wire.Event`, source "world"): took_off, released, landed, perched, crash
(detail `into`: wall, robot, floor or ceiling, and `speed_ms`), battery_empty, bad_cmd
(detail `reason` and the running `count`), target_seen (the first time a perched robot
or the base sees each of the scenario's targets; detail `target`, its index, and `name`),
controller_failed (the first command a robot's shell marks `CMD_CONTROLLER_FAILED`: its
own controller failed and it flies the fail-safe; once per robot, again after a restart).

Targets (`scenario.targets`) are seen by the IR sensor like robots: within `ir.range_m`,
in line of sight past the walls, with the same noise; they fill `Sense.targets`
(emitter_id = the target's index). A robot whose process dies (`remove`) is
DEAD: flying, it falls; `restart` brings it back LANDED where it lies, or PERCHED if it
still hangs on the ceiling. `place` is for tests and benchmarks only.

Robots are kept in arrays by index, in ascending id order (`ids`), so nothing depends
on dict or set order; the same scenario, seed and commands give bit-identical truth.
"""

from __future__ import annotations

import hashlib
import itertools
import math

import msgspec
import numpy as np

from swarmbed.core import wire
from swarmbed.core.geometry import as_segments, line_of_sight, wrap_angle
from swarmbed.core.scenario import TICK_HZ, TICK_S, Scenario
from swarmbed.core.wire import RobotState
from swarmbed.world import contact, ir_sensor, proximity
from swarmbed.world.energy import Batteries
from swarmbed.world.physics import (
    WALL,
    FlightState,
    Plane,
    advance_gusts,
    check_no_tunnelling,
    plan_substeps,
)

# A command beyond these is not a saturated controller but a bug or an attack: rejected.
ABSURD_TILT_RAD = math.pi / 2
ABSURD_YAW_RAD = 2 * math.pi
ABSURD_THRUST = (-1.0, 10.0)

SENSORS = ("ir", "proximity", "all")
_NUMBER = (float, int, np.floating, np.integer)
_INTEGER = (int, np.integer)

_TRUTH_ENCODER = msgspec.msgpack.Encoder()

# plain ints: comparing numpy arrays with IntEnum members goes through the enum machinery
LANDED, FLYING, PERCHED, CRASHED, DEAD = (
    int(RobotState.LANDED),
    int(RobotState.FLYING),
    int(RobotState.PERCHED),
    int(RobotState.CRASHED),
    int(RobotState.DEAD),
)


def _neighbours_of(xy_m: np.ndarray, observers: np.ndarray, radius_m: float) -> np.ndarray:
    """(Q, 2) (observer, robot) index pairs within radius_m horizontally, for a few observers."""
    if len(observers) == 0 or len(xy_m) < 2:
        return np.zeros((0, 2), dtype=np.intp)
    d2 = ((xy_m[None, :, :] - xy_m[observers, None, :]) ** 2).sum(axis=2)  # (M, N): M is a few beacons
    row, j = np.nonzero(d2 <= radius_m * radius_m)
    o = observers[row]
    keep = o != j
    return np.column_stack([o[keep], j[keep]]).astype(np.intp, copy=False)


class World:
    def __init__(self, scenario: Scenario):
        check_no_tunnelling(scenario.world)
        self.scenario = scenario
        self.p = p = scenario.world
        room = scenario.room
        self.floor_z_m = room.floor_z_m
        self.ceiling_z_m = room.ceiling_z_m
        self.height_m = p.airframe.height_m
        self.walls = as_segments(room.segments)
        self.substeps = p.physics_hz // TICK_HZ
        self.dt_s = 1.0 / p.physics_hz

        specs = sorted(scenario.all_robots, key=lambda r: r.id)
        self.ids: tuple[int, ...] = tuple(r.id for r in specs)
        self._ids = np.array(self.ids, dtype=np.int64)
        self._index = {k: i for i, k in enumerate(self.ids)}
        n = len(specs)

        self._rng = np.random.default_rng(scenario.seed)
        self._physics_rng, self._sensor_rng = self._rng.spawn(2)

        perched = np.array([r.state == "perched" for r in specs], dtype=bool)
        z0 = np.where(perched, self.ceiling_z_m - self.height_m, self.floor_z_m)
        trim = self._physics_rng.normal(0.0, p.drift.imbalance_tilt_sd_rad, (n, 2))
        self.s = FlightState.at_rest(
            np.array([(r.x_m, r.y_m) for r in specs], dtype=float).reshape(n, 2),
            z0,
            np.array([r.yaw_rad for r in specs], dtype=float),
            trim,
        )
        self.state = np.where(perched, PERCHED, LANDED).astype(np.int8)
        self.airborne = np.zeros(n, dtype=bool)  # moving under physics: flying, or falling
        self.perch_armed = np.ones(n, dtype=bool)
        self.lifted = np.ones(n, dtype=bool)  # False from a take-off until it is `liftoff_m` up
        self.forced_landing = np.zeros(n, dtype=bool)
        self.plane = Plane(self.s.xy_m, self.walls, p.airframe, p.contact)
        self.plane.z_m = self.s.z_m  # the same array: the band test sees every substep's altitude
        for i in range(n):
            self.plane.set_static(i, True)

        # the latest accepted command of every robot
        self.cmd_pitch_rad = np.zeros(n)
        self.cmd_roll_rad = np.zeros(n)
        self.cmd_yaw_rad = np.zeros(n)
        self.cmd_thrust_frac = np.zeros(n)
        self.cmd_flags = np.zeros(n, dtype=np.int64)
        self._pending: dict[
            int, tuple[float, float, float, float, int]
        ] = {}  # accepted since the last step, by robot index
        self._controller_failed: set[int] = set()  # robots whose "controller_failed" is logged (until restarted)
        self._tilt_limit = p.airframe.max_tilt_rad
        self._thrust_limit = p.airframe.max_thrust_frac

        self.battery = Batteries(n, p.battery)
        self.ir_off = np.zeros(n, dtype=bool)
        self.ir_bad = np.zeros(n, dtype=bool)
        self.prox_off = np.zeros(n, dtype=bool)
        self.prox_bad = np.zeros(n, dtype=bool)
        self.has_scanner = np.array([r.scanner for r in specs], dtype=bool)

        self.targets_xyz = np.array([(t.x_m, t.y_m, t.z_m) for t in scenario.targets], dtype=float).reshape(-1, 3)
        self.target_seen = np.zeros(len(self.targets_xyz), dtype=bool)
        self._base = np.array([r.role == "base" for r in specs], dtype=bool)

        self.tick = 0
        self.sim_time_s = 0.0
        self.counters: dict[str, int] = {"bad_cmd": 0, "clamped_cmd": 0, "ignored_cmd": 0}
        self._events: list[wire.Event] = []
        self._hasher = hashlib.sha256()
        self._truth: wire.Truth | None = None
        self._senses: dict[int, wire.Sense] | None = None
        self._hash_frame()

    # -- commands ----------------------------------------------------------------------

    def apply(self, k: int, cmd: wire.Cmd) -> None:
        """Robot k's latest command; checked, clamped, kept until the next one."""
        i = self._index.get(k)
        if i is None:
            self._bad_cmd(k, "unknown robot")
            return
        pitch, roll, yaw, thrust, flags = cmd.pitch_rad, cmd.roll_rad, cmd.yaw_rad, cmd.thrust_frac, cmd.flags
        # a decoded Cmd is typed; one built in-process is not, and "0.1" is no command
        num = _NUMBER
        if not (
            isinstance(pitch, num)
            and isinstance(roll, num)
            and isinstance(yaw, num)
            and isinstance(thrust, num)
            and isinstance(flags, _INTEGER)
        ):
            self._bad_cmd(k, "not numbers")
            return
        pitch, roll, yaw, thrust, flags = float(pitch), float(roll), float(yaw), float(thrust), int(flags)
        finite = math.isfinite
        if not (finite(pitch) and finite(roll) and finite(yaw) and finite(thrust)):
            self._bad_cmd(k, "non-finite", pitch=pitch, roll=roll, yaw=yaw, thrust=thrust)
            return
        if (
            abs(pitch) > ABSURD_TILT_RAD
            or abs(roll) > ABSURD_TILT_RAD
            or abs(yaw) > ABSURD_YAW_RAD
            or not ABSURD_THRUST[0] <= thrust <= ABSURD_THRUST[1]
            or flags < 0
        ):
            self._bad_cmd(k, "absurd", pitch=pitch, roll=roll, yaw=yaw, thrust=thrust, flags=flags)
            return
        if flags & wire.CMD_CONTROLLER_FAILED and k not in self._controller_failed:
            # the robot's shell flies the fail-safe for a controller that failed: an event of the
            # run, once per robot (the agent's log says why); the bit itself moves nothing
            self._controller_failed.add(k)
            self._event("controller_failed", [k], self.sim_time_s, tick=self.tick)
        if self.state[i] >= CRASHED:  # CRASHED or DEAD
            self.counters["ignored_cmd"] += 1
            return
        lim, top = self._tilt_limit, self._thrust_limit
        if -lim <= pitch <= lim and -lim <= roll <= lim and -math.pi <= yaw <= math.pi and 0.0 <= thrust <= top:
            self._pending[i] = (pitch, roll, yaw, thrust, flags)
            return
        self.counters["clamped_cmd"] += 1  # a saturated controller: normal, counted, no event
        self._pending[i] = (
            min(max(pitch, -lim), lim),
            min(max(roll, -lim), lim),
            min(max(yaw, -math.pi), math.pi),
            min(max(thrust, 0.0), top),
            flags,
        )

    def _flush_commands(self) -> None:
        """Move this tick's accepted commands into the arrays the physics reads (one vectorised write)."""
        if not self._pending:
            return
        rows = sorted(self._pending.items())
        self._pending = {}
        idx = np.fromiter((i for i, _ in rows), dtype=np.intp, count=len(rows))
        vals = np.array([v for _, v in rows], dtype=float)
        self.cmd_pitch_rad[idx] = vals[:, 0]
        self.cmd_roll_rad[idx] = vals[:, 1]
        self.cmd_yaw_rad[idx] = vals[:, 2]
        self.cmd_thrust_frac[idx] = vals[:, 3]
        self.cmd_flags[idx] = vals[:, 4].astype(np.int64)

    def _bad_cmd(self, k: int, reason: str, **values: object) -> None:
        self.counters["bad_cmd"] += 1
        detail: dict[str, str | int | float] = {"reason": reason, "count": self.counters["bad_cmd"]}
        detail.update({name: repr(v) for name, v in values.items()})
        self._event("bad_cmd", [k], self.sim_time_s, tick=self.tick, **detail)

    # -- one tick ----------------------------------------------------------------------

    def step(self) -> None:
        """Advance one 20 ms control tick."""
        s, p = self.s, self.p
        a = p.airframe
        dt = self.dt_s
        self._flush_commands()
        self._tick_transitions()
        advance_gusts(s.gust_ms2, TICK_S, p.drift, self._physics_rng)
        keep_h = 1.0 - a.drag_per_s * dt
        keep_z = 1.0 - a.vertical_drag_per_s * dt
        top_z = self.ceiling_z_m - self.height_m
        done = 0
        while done < self.substeps:
            # (re)plan the rest of the tick; a contact that changes a robot's state re-plans
            plan = plan_substeps(s, self._targets(), self.airborne, a, dt, self.substeps - done)
            air = self.airborne.astype(float)
            kh = (keep_h * air)[:, None]
            kz = keep_z * air
            for q in range(self.substeps - done):
                s.vxy_ms *= kh
                s.vxy_ms += plan.dvxy_ms[q]
                s.vz_ms *= kz
                s.vz_ms += plan.dvz_ms[q]
                s.z_m += s.vz_ms * dt
                xy, vxy = self.plane.step(s.vxy_ms, dt)
                s.xy_m[:] = xy
                s.vxy_ms[:] = vxy
                done += 1
                near = self.airborne & ((s.z_m <= self.floor_z_m) | (s.z_m >= top_z))
                if self.plane.impacts or near.any():
                    plan.write(s, q)
                    if self._contacts((self.tick + done / self.substeps) * TICK_S):
                        break
            else:
                plan.write(s, -1)
        s.yaw_rad[:] = wrap_angle(s.yaw_rad)
        contact.rearm(self.perch_armed, s.z_m, self.ceiling_z_m, self.height_m, p.contact)
        contact.lifted_off(self.lifted, s.z_m, self.floor_z_m, p.contact)
        self.tick += 1
        self.sim_time_s = self.tick * TICK_S
        for i in self.battery.drain(self.state, s.thrust_frac, TICK_S).tolist():
            self._on_empty(i)
        self._truth = None
        self._senses = None
        self._hash_frame()

    def _contacts(self, t_s: float) -> bool:
        """Floor, ceiling and crash rules after a substep; True when some robot changed state."""
        s = self.s
        releasing = (self.cmd_flags & wire.CMD_RELEASE) != 0
        before = self.state.copy(), self.airborne.copy()
        touch = contact.vertical_contacts(
            s.xy_m,
            s.z_m,
            s.vz_ms,
            self.airborne,
            self.state == FLYING,
            self.perch_armed & ~releasing,
            ~self.lifted & (s.thrust_frac > 1.0),
            self.floor_z_m,
            self.ceiling_z_m,
            self.height_m,
            self.scenario.room.perch_areas,
            self.p.contact,
        )
        impacts = list(self.plane.impacts)
        self.plane.impacts.clear()
        self._resolve(touch, impacts, t_s)
        return not (np.array_equal(before[0], self.state) and np.array_equal(before[1], self.airborne))

    def _tick_transitions(self) -> None:
        """Releases from the ceiling and take-offs from the floor, decided once per tick."""
        s, st = self.s, self.state
        motors = (self.cmd_flags & wire.CMD_MOTORS_ON) != 0
        release = (self.cmd_flags & wire.CMD_RELEASE) != 0
        for i in np.flatnonzero((st == PERCHED) & release).tolist():
            # the motors spin up while the magnet still holds; then it lets go
            st[i] = FLYING
            self.airborne[i] = True
            self.plane.set_static(i, False)
            s.z_m[i] = self.ceiling_z_m - self.height_m - self.p.contact.release_gap_m
            s.vz_ms[i] = 0.0
            s.thrust_frac[i] = self.cmd_thrust_frac[i] if motors[i] else 0.0
            self.perch_armed[i] = False
            self.forced_landing[i] = bool(self.battery.empty[i])  # an empty pack can only come down
            self._event("released", [self.ids[i]], self.sim_time_s)
        lift = (st == LANDED) & motors & (s.thrust_frac > 1.0) & ~self.battery.empty
        for i in np.flatnonzero(lift).tolist():
            st[i] = FLYING
            self.airborne[i] = True
            self.plane.set_static(i, False)
            self.lifted[i] = False
            self._event("took_off", [self.ids[i]], self.sim_time_s)

    def _targets(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """Attitude, yaw-rate and thrust set-points of the stabiliser, from state and command."""
        a = self.p.airframe
        st = self.state
        flying = st == FLYING
        forced = flying & self.forced_landing
        steer = flying & ~forced
        motors = (self.cmd_flags & wire.CMD_MOTORS_ON) != 0
        trim = self.s.trim_rad
        tp = np.where(flying, trim[:, 0], 0.0) + np.where(steer, self.cmd_pitch_rad, 0.0)
        tr = np.where(flying, trim[:, 1], 0.0) + np.where(steer, self.cmd_roll_rad, 0.0)
        # Δψ > 0 turns clockwise, world yaw is counter-clockwise
        tyr = np.where(steer, np.clip(-self.cmd_yaw_rad / a.yaw_tau_s, -a.max_yaw_rate_rads, a.max_yaw_rate_rads), 0.0)
        spinning = motors & (steer | ((st == LANDED) & ~self.battery.empty))
        tt = np.where(spinning, self.cmd_thrust_frac, 0.0)
        tt = np.where(forced, self.p.battery.forced_landing_thrust_frac, tt)
        return tp, tr, tyr, tt

    def _resolve(self, touch: contact.Touch, impacts: list[tuple[int, int, float]], t_s: float) -> None:
        """State changes of one substep's contacts."""
        s = self.s
        for i in touch.landed:
            self._settle(i, LANDED)
            self.forced_landing[i] = False
            self._event("landed", [self.ids[i]], t_s)
        for i in touch.perched:
            self._settle(i, PERCHED)
            s.thrust_frac[i] = 0.0  # attached: motors off
            self._event("perched", [self.ids[i]], t_s, x_m=float(s.xy_m[i, 0]), y_m=float(s.xy_m[i, 1]))
        for i, speed in touch.floor_crash:
            self._settle(i, CRASHED)
            self._event("crash", [self.ids[i]], t_s, into="floor", speed_ms=speed)
        for i, speed in touch.ceiling_crash:
            self.state[i] = CRASHED  # it falls from there
            self._event("crash", [self.ids[i]], t_s, into="ceiling", speed_ms=speed)
        for i in touch.settled:
            self._settle(i, self.state[i])
        wrecked: set[int] = set()
        for i, j, speed in impacts:
            hit = [i] if j == WALL else [i, j]
            fresh = [r for r in hit if r not in wrecked and self.state[r] not in (DEAD, CRASHED)]
            if not fresh:
                continue
            for r in fresh:
                wrecked.add(r)
                if self.state[r] == PERCHED:  # knocked off the ceiling: it falls
                    self.airborne[r] = True
                    self.plane.set_static(r, False)
                self.state[r] = CRASHED
            if j == WALL:
                self._event("crash", [self.ids[i]], t_s, into="wall", speed_ms=speed)
            else:
                self._event("crash", sorted([self.ids[i], self.ids[j]]), t_s, into="robot", speed_ms=speed)

    def _settle(self, i: int, state: int) -> None:
        """Robot i comes to rest (floor or ceiling) as an immovable obstacle."""
        s = self.s
        self.state[i] = state
        self.airborne[i] = False
        self.plane.set_static(i, True)
        s.vxy_ms[i] = 0.0
        s.vz_ms[i] = 0.0
        s.pitch_rad[i] = s.roll_rad[i] = s.yaw_rate_rads[i] = 0.0

    def _on_empty(self, i: int) -> None:
        if self.state[i] == FLYING:
            self.forced_landing[i] = True
        self._event("battery_empty", [self.ids[i]], self.sim_time_s, state=RobotState(self.state[i]).name.lower())

    # -- sensors -----------------------------------------------------------------------

    def sense_all(self) -> dict[int, wire.Sense]:
        """Every robot's sensor frame of this tick (computed once per tick, vectorised)."""
        if self._senses is None:
            self._senses = self._sense_all()
        return self._senses

    def sense(self, k: int, rx_expected: int = 0) -> wire.Sense:
        return msgspec.structs.replace(self.sense_all()[k], rx_expected=rx_expected)

    def _sense_all(self) -> dict[int, wire.Sense]:
        s, p, st = self.s, self.p, self.state
        rng = self._sensor_rng
        n = len(self.ids)
        alive = st != DEAD
        xyz = np.column_stack([s.xy_m, s.z_m])

        # one neighbour search serves the IR sensor and proximity; the few scanners search their own
        radius = p.airframe.radius_m
        reach = max(p.ir.range_m, p.proximity.max_range_m + radius)
        pairs = ir_sensor.pairs_within(s.xy_m, reach, ordered=False)
        dxy = s.xy_m[pairs[:, 1]] - s.xy_m[pairs[:, 0]]
        near_m = np.hypot(dxy[:, 0], dxy[:, 1])
        ir_pairs = pairs[near_m <= p.ir.range_m]
        emitting = ir_sensor.emitting_now(alive & (st != CRASHED), ir_pairs, self.tick, p.ir)
        frame = ir_sensor.detect(xyz, s.yaw_rad, emitting, alive & ~self.ir_off, self.walls, p.ir, rng, ir_pairs)
        if self.ir_bad.any():
            frame = ir_sensor.corrupt(frame, self.ir_bad, p.ir, rng)

        prox_obs = np.flatnonzero(alive & ~self.prox_off)
        prox_pairs = pairs[near_m <= p.proximity.max_range_m + radius]
        prox = self._ranges(
            prox_obs,
            p.proximity.directions,
            p.proximity.max_range_m,
            radius,
            np.concatenate([prox_pairs, prox_pairs[:, ::-1]]),
        )
        prox = proximity.add_noise(prox, p.proximity.max_range_m, p.proximity.sd_m, p.proximity.sd_frac, rng)
        # The scanner is the beacons' instrument (Sect. III-B): it scans while its robot hangs
        # on the ceiling, and on the base; the only robots whose brain labels its readings.
        # Its noise is still drawn for every robot that carries one (a fixed number of draws
        # per carrier, as before the scan was gated), so the sensor stream does not move.
        carrying = np.flatnonzero(alive & ~self.prox_off & self.has_scanner)
        scanning = (st[carrying] == PERCHED) | self._base[carrying]
        scan_obs = carrying[scanning]
        scan = np.full((len(carrying), p.scanner.rays), float(p.scanner.max_range_m))
        scan[scanning] = self._ranges(
            scan_obs,
            p.scanner.rays,
            p.scanner.max_range_m,
            radius,
            _neighbours_of(s.xy_m, scan_obs, p.scanner.max_range_m + radius),
        )
        scan = proximity.add_noise(scan, p.scanner.max_range_m, p.scanner.sd_m, 0.0, rng)
        if self.prox_bad.any():
            bad = self.prox_bad[prox_obs]
            prox[bad] = rng.random((int(bad.sum()), prox.shape[1])) * p.proximity.max_range_m
            bad = self.prox_bad[carrying]
            scan[bad] = rng.random((int(bad.sum()), scan.shape[1])) * p.scanner.max_range_m
        scan = scan[scanning]

        # The IR self-reflection weakens with the distance it travels: its noise grows with it.
        a = p.altimeter
        floor_m = s.z_m - self.floor_z_m
        ceiling_m = self.ceiling_z_m - (s.z_m + self.height_m)
        alt_noise = rng.standard_normal((2, n))
        altitude = np.maximum(floor_m + (a.sd_m + a.sd_per_m * floor_m) * alt_noise[0], 0.0)
        ceiling = np.maximum(ceiling_m + (a.sd_m + a.sd_per_m * ceiling_m) * alt_noise[1], 0.0)
        flags = (
            np.where(st == PERCHED, wire.FLAG_PERCHED, 0)
            | np.where(st == LANDED, wire.FLAG_LANDED, 0)
            | np.where(st == CRASHED, wire.FLAG_CRASHED, 0)
            | np.where(self.ir_off | self.ir_bad, wire.FLAG_IR_FAILED, 0)
            | np.where(self.prox_off | self.prox_bad, wire.FLAG_PROX_FAILED, 0)
        )

        dets = list(  # starmap: the cheapest way to build thousands of structs
            itertools.starmap(
                wire.IrDetection,
                zip(
                    self._ids[frame.emitter].tolist(),
                    frame.range_m.tolist(),
                    frame.bearing_rad.tolist(),
                    frame.elevation_rad.tolist(),
                    strict=True,
                ),
            )
        )
        targets = self._sense_targets(xyz, alive & ~self.ir_off, rng)
        bounds = np.searchsorted(frame.observer, np.arange(n + 1)).tolist()
        prox_of = dict(zip(prox_obs.tolist(), prox.tolist(), strict=True))
        scan_of = dict(zip(scan_obs.tolist(), scan.tolist(), strict=True))
        battery = self.battery.frac.tolist()
        altitude, ceiling, flags = altitude.tolist(), ceiling.tolist(), flags.tolist()
        tick, t_s = self.tick, self.sim_time_s
        return {
            k: wire.Sense(
                k,
                tick,
                t_s,
                dets[bounds[i] : bounds[i + 1]],
                prox_of.get(i, []),
                altitude[i],
                ceiling[i],
                flags[i],
                battery[i],
                0,
                scan_of.get(i, []),
                targets.get(i, []),
            )
            for i, k in enumerate(self.ids)
        }

    def _sense_targets(
        self, xyz: np.ndarray, observing: np.ndarray, rng: np.random.Generator
    ) -> dict[int, list[wire.IrDetection]]:
        """Every observer's detections of the scenario's targets (by robot index), noisy like the IR sensor.

        Draws come from the sensor stream only when the scenario has targets, a fixed number
        per (observer, target) pair in range, so a scenario without targets keeps its digest.
        """
        if len(self.targets_xyz) == 0:
            return {}
        p = self.p.ir
        obs = np.flatnonzero(observing)
        if len(obs) == 0:
            return {}
        oi_grid, ti_grid = np.meshgrid(obs, np.arange(len(self.targets_xyz)), indexing="ij")
        oi, ti = oi_grid.ravel(), ti_grid.ravel()
        d = self.targets_xyz[ti] - xyz[oi]
        horiz = np.hypot(d[:, 0], d[:, 1])
        r3 = np.hypot(horiz, d[:, 2])
        keep = r3 <= p.range_m
        if len(self.walls) and keep.any():
            keep[keep] = line_of_sight(xyz[oi[keep], :2], self.targets_xyz[ti[keep], :2], self.walls)
        oi, ti, d, horiz, r3 = oi[keep], ti[keep], d[keep], horiz[keep], r3[keep]
        if len(oi) == 0:
            return {}
        bearing = self.s.yaw_rad[oi] - np.arctan2(d[:, 1], d[:, 0])  # clockwise positive
        range_m, bearing, elevation, ok = ir_sensor.noisy(r3, bearing, np.arctan2(d[:, 2], horiz), p, rng)
        oi, ti = oi[ok], ti[ok]
        watch = (self.state[oi] == PERCHED) | self._base[oi]
        for j in sorted(set(ti[watch & ~self.target_seen[ti]].tolist())):
            first = oi[watch & (ti == j)]
            self.target_seen[j] = True
            name = self.scenario.targets[j].name
            self._event(
                "target_seen",
                [self.ids[i] for i in first.tolist()],
                self.sim_time_s,
                tick=self.tick,
                target=j,
                name=name,
            )
        out: dict[int, list[wire.IrDetection]] = {}
        for i, j, r, b, e in zip(
            oi.tolist(), ti.tolist(), range_m[ok].tolist(), bearing[ok].tolist(), elevation[ok].tolist(), strict=True
        ):
            out.setdefault(i, []).append(wire.IrDetection(j, r, b, e))
        return out

    def _ranges(
        self, observers: np.ndarray, rays: int, max_range_m: float, radius_m: float, directed: np.ndarray
    ) -> np.ndarray:
        """True ray ranges of `observers` to walls and to the bodies of robots in their altitude band.

        directed (Q, 2): (observer, robot) index pairs, a superset of the bodies in reach.
        """
        s = self.s
        if len(observers) == 0:
            return np.zeros((0, rays))
        directed = directed[np.abs(s.z_m[directed[:, 0]] - s.z_m[directed[:, 1]]) < self.height_m]
        return proximity.true_ranges(
            s.xy_m, s.yaw_rad, rays, max_range_m, self.walls, observers, s.xy_m, directed, radius_m
        )

    # -- truth -------------------------------------------------------------------------

    def truth(self) -> wire.Truth:
        if self._truth is None:
            self._truth = self._build_truth()
        return self._truth

    def _build_truth(self) -> wire.Truth:
        s = self.s
        cols = zip(
            self.ids,
            s.xy_m[:, 0].tolist(),
            s.xy_m[:, 1].tolist(),
            s.z_m.tolist(),
            s.yaw_rad.tolist(),
            s.vxy_ms[:, 0].tolist(),
            s.vxy_ms[:, 1].tolist(),
            s.vz_ms.tolist(),
            s.roll_rad.tolist(),
            s.pitch_rad.tolist(),
            self.battery.frac.tolist(),
            self.battery.used_j.tolist(),
            self.state.tolist(),
            strict=True,
        )
        return wire.Truth(self.tick, self.sim_time_s, [wire.RobotTruth(*c) for c in cols])

    def _hash_frame(self) -> None:
        """Fold this tick's truth frame (as step() leaves it) into the run's digest."""
        self._truth = self._build_truth()
        self._hasher.update(_TRUTH_ENCODER.encode(self._truth))

    def digest(self) -> str:
        """sha256 over every tick's truth frame so far: the determinism fingerprint of a run.

        Bit for bit on one kind of machine (`digest_platform`): the same code and locked
        dependencies gave paper_corridor 6e36b2089ee1 on one session's machine and
        553fa81b7be2 on an AMD EPYC whose numpy runs X86_V3 kernels.
        """
        return self._hasher.copy().hexdigest()

    def positions(self) -> tuple[np.ndarray, np.ndarray]:
        """(ids (N,), xyz (N, 3)) for the radio emulator's gating."""
        return self._ids.copy(), np.column_stack([self.s.xy_m, self.s.z_m])

    def energy_report(self) -> dict[int, dict[str, float | str]]:
        b = self.battery
        return {
            k: {
                "energy_j": float(b.used_j[i]),
                "flight_time_s": float(b.flight_time_s[i]),
                "battery_frac": float(b.frac[i]),
                "state": RobotState(self.state[i]).name.lower(),
            }
            for i, k in enumerate(self.ids)
        }

    # -- events ------------------------------------------------------------------------

    def _event(
        self, kind: str, robots: list[int], t_s: float, tick: int | None = None, **detail: str | int | float
    ) -> None:
        tick = self.tick + 1 if tick is None else tick  # events of a step belong to the frame it produces
        self._events.append(wire.Event(tick, float(t_s), "world", kind, [int(r) for r in robots], detail))

    def drain_events(self) -> list[wire.Event]:
        out, self._events = self._events, []
        return out

    # -- faults and the life of robot processes ----------------------------------------

    def _i(self, k: int) -> int:
        try:
            return self._index[k]
        except KeyError:
            raise KeyError(f"no robot {k} in this world (ids: {list(self.ids)})") from None

    def remove(self, k: int, reason: str) -> None:
        """Robot k's process died: flying, it falls to the floor; perched or landed, it stays. State DEAD."""
        i = self._i(k)
        if self.state[i] == DEAD:
            return
        self.state[i] = DEAD
        self.forced_landing[i] = False
        self._pending.pop(i, None)
        self.cmd_flags[i] = 0
        self.cmd_thrust_frac[i] = 0.0
        self._dirty()

    def restart(self, k: int) -> None:
        """Robot k's process is back: it is landed where it lies (perched if it still hangs on the ceiling)."""
        i = self._i(k)
        if self.state[i] != DEAD:
            return  # idempotent: only a dead robot comes back
        s = self.s
        on_ceiling = not self.airborne[i] and s.z_m[i] + self.height_m >= self.ceiling_z_m - 1e-9
        if self.airborne[i]:  # still falling: it is picked up from where it lands
            s.z_m[i] = self.floor_z_m
        self._settle(i, PERCHED if on_ceiling else LANDED)
        s.thrust_frac[i] = 0.0
        self._controller_failed.discard(k)  # a new process, a new controller: its failure is another event
        self._pending.pop(i, None)
        self.cmd_flags[i] = 0
        self.cmd_thrust_frac[i] = 0.0
        self._dirty()

    def place(self, k: int, x_m: float, y_m: float, z_m: float, yaw_rad: float = 0.0) -> None:
        """Put robot k somewhere, at rest (tests and benchmarks, not runs): above the floor it hovers
        (FLYING, hover thrust, level), on the floor it is LANDED, against the ceiling PERCHED."""
        i = self._i(k)
        self._pending.pop(i, None)
        s = self.s
        top = self.ceiling_z_m - self.height_m
        z = min(max(float(z_m), self.floor_z_m), top)
        s.xy_m[i] = (x_m, y_m)
        s.z_m[i] = z
        s.yaw_rad[i] = wrap_angle(yaw_rad)
        self.plane.place(i, x_m, y_m)
        self._settle(i, LANDED if z <= self.floor_z_m else PERCHED if z >= top else FLYING)
        if self.state[i] == FLYING:
            self.airborne[i] = True
            self.plane.set_static(i, False)
            s.thrust_frac[i] = 1.0
            self.cmd_thrust_frac[i] = 1.0
            self.cmd_flags[i] = wire.CMD_MOTORS_ON
        self._dirty()

    def set_sensor_failure(self, k: int, sensor: str, corrupt: bool, active: bool) -> None:
        """Stop (or corrupt) robot k's IR, proximity (and scanner), or all; active=False repairs them."""
        if sensor not in SENSORS:
            raise ValueError(f"sensor {sensor!r}: expected one of {', '.join(SENSORS)}")
        i = self._i(k)
        off, bad = bool(active and not corrupt), bool(active and corrupt)
        if sensor in ("ir", "all"):
            self.ir_off[i], self.ir_bad[i] = off, bad
        if sensor in ("proximity", "all"):
            self.prox_off[i], self.prox_bad[i] = off, bad
        self._senses = None

    def set_battery(self, k: int, frac: float) -> None:
        """Set robot k's battery to `frac` of its capacity (0 empties it: a forced landing)."""
        if not math.isfinite(frac):
            raise ValueError(f"battery fraction {frac!r}: expected a number in 0..1")
        i = self._i(k)
        was_empty = bool(self.battery.empty[i])
        self.battery.set_frac(i, frac)
        if self.battery.empty[i] and not was_empty:
            self._on_empty(i)
        elif not self.battery.empty[i]:
            self.forced_landing[i] = False
        self._dirty()

    def _dirty(self) -> None:
        self._truth = None
        self._senses = None


def digest_platform() -> str:
    """The kind of machine a digest holds on: the SIMD targets numpy dispatches to here.

    One ulp moves a digest, and numpy's float kernels (sin, cos, arctan2, ...) differ by one
    between targets. Seen: paper_corridor's digest is 6e36b2089ee1 on an AVX-512 machine
    ("X86_V3+X86_V4") and 553fa81b7be2 on that same machine with NPY_DISABLE_CPU_FEATURES=X86_V4,
    as on an AVX2 one ("X86_V3"). (numpy 2's own record of its targets: numpy._core is
    private, and numpy.lib.introspect offers no more than this.)
    """
    from numpy._core._multiarray_umath import __cpu_dispatch__, __cpu_features__  # type: ignore[import-not-found]

    return "+".join(t for t in __cpu_dispatch__ if __cpu_features__.get(t)) or "baseline"
