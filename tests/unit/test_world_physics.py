"""Flight dynamics: hover, attitude response, frames and signs, drift, no tunnelling."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarmbed.core import wire
from swarmbed.core.scenario import TICK_S, RobotSpec, Room, Scenario
from swarmbed.core.world_params import Airframe, Contact, Drift, WorldParams
from swarmbed.world import physics
from swarmbed.world.world import World

CALM = Drift(imbalance_tilt_sd_rad=0.0, turbulence_accel_sd_ms2=0.0, turbulence_vertical_accel_sd_ms2=0.0)
HALL = (((-30.0, -30.0), (30.0, -30.0), (30.0, 30.0), (-30.0, 30.0)),)
G = physics.G_MS2


def world(robots=None, polygons=HALL, walls=(), seed=1, **params) -> World:
    params.setdefault("drift", CALM)
    robots = robots or [RobotSpec(id=0)]
    sc = Scenario(
        room=Room(polygons=polygons, walls=tuple(walls)), robots=tuple(robots), world=WorldParams(**params), seed=seed
    )
    return World(sc)


def cmd(k=0, pitch=0.0, roll=0.0, yaw=0.0, thrust=1.0, flags=wire.CMD_MOTORS_ON) -> wire.Cmd:
    return wire.Cmd(k, 0, pitch, roll, yaw, thrust, flags, 0)


def fly(w: World, ticks: int, c: wire.Cmd) -> list[wire.RobotTruth]:
    out = []
    for _ in range(ticks):
        w.apply(c.robot_id, c)
        w.step()
        out.append(w.truth().robots[w.ids.index(c.robot_id)])
    return out


def test_hover_equilibrium_placed():
    w = world()
    w.place(0, 0.0, 0.0, 1.0)
    track = fly(w, 150, cmd())  # 3 s at thrust 1.0, level
    assert max(abs(r.vz_ms) for r in track) < 1e-9
    assert max(math.hypot(r.vx_ms, r.vy_ms) for r in track) < 1e-9
    assert track[-1].z_m == pytest.approx(1.0, abs=1e-9)
    assert track[-1].state == wire.RobotState.FLYING


def test_hover_after_release_from_the_ceiling():
    # the motors spin up while the magnet still holds: no drop on release
    w = world([RobotSpec(id=0, state="perched")])
    top = 2.5 - 0.566
    track = fly(w, 100, cmd(thrust=1.0, flags=wire.CMD_MOTORS_ON | wire.CMD_RELEASE))
    assert [e.kind for e in w.drain_events()] == ["released"]
    assert max(abs(r.vz_ms) for r in track) < 3e-3  # "within a few mm/s"
    assert track[-1].z_m == pytest.approx(top - Contact().release_gap_m, abs=5e-3)
    assert track[-1].state == wire.RobotState.FLYING


def test_hover_with_turbulence_stays_near_level_flight():
    w = world(drift=Drift(imbalance_tilt_sd_rad=0.0))
    w.place(0, 0.0, 0.0, 1.0)
    track = fly(w, 250, cmd())
    vz = np.array([r.vz_ms for r in track])
    assert 0.0 < np.abs(vz).max() < 0.2  # the gusts move it, gently


def test_attitude_first_order_response():
    w = world()
    w.place(0, 0.0, 0.0, 1.0)
    tau = Airframe().attitude_tau_s
    track = fly(w, 3, cmd(pitch=0.2))  # 60 ms = one time constant
    assert track[-1].pitch_rad == pytest.approx(0.2 * (1 - math.exp(-3 * TICK_S / tau)), rel=1e-6)
    assert track[-1].pitch_rad == pytest.approx(0.2 * (1 - math.exp(-1)), rel=0.01)


def test_signs_pitch_forward_roll_right_yaw_clockwise():
    # facing +y (yaw 90 deg): pitch > 0 moves it along +y, roll > 0 to its right (+x)
    w = world([RobotSpec(id=0, yaw_deg=90.0)])
    w.place(0, 0.0, 0.0, 1.0, yaw_rad=math.pi / 2)
    r = fly(w, 50, cmd(pitch=0.1))[-1]
    assert r.vy_ms > 0.3 and abs(r.vx_ms) < 1e-6
    w = world([RobotSpec(id=0)])
    w.place(0, 0.0, 0.0, 1.0, yaw_rad=math.pi / 2)
    r = fly(w, 50, cmd(roll=0.1))[-1]
    assert r.vx_ms > 0.3 and abs(r.vy_ms) < 1e-6
    w = world()
    w.place(0, 0.0, 0.0, 1.0)
    r = fly(w, 50, cmd(yaw=0.1))[-1]
    assert r.yaw_rad < -0.3  # clockwise = decreasing world yaw


def test_yaw_rate_follows_the_command():
    w = world()
    w.place(0, 0.0, 0.0, 1.0)
    a = Airframe()
    track = fly(w, 100, cmd(yaw=0.03))
    rate = (track[-1].yaw_rad - track[-51].yaw_rad) / (50 * TICK_S)
    assert rate == pytest.approx(-0.03 / a.yaw_tau_s, rel=1e-3)
    track = fly(w, 100, cmd(yaw=3.0))  # saturates
    rate = float(physics.np.angle(np.exp(1j * (track[-1].yaw_rad - track[-2].yaw_rad)))) / TICK_S
    assert rate == pytest.approx(-a.max_yaw_rate_rads, rel=1e-3)


def test_terminal_speed_from_tilt_and_drag():
    w = world()
    w.place(0, -25.0, 0.0, 1.0)
    a = Airframe()
    r = fly(w, 1000, cmd(pitch=0.05))[-1]  # 20 s ≈ 7 drag time constants
    assert r.vx_ms == pytest.approx(G * math.tan(0.05) / a.drag_per_s, rel=2e-3)


def test_thrust_climbs_against_gravity():
    w = world()
    w.place(0, 0.0, 0.0, 0.5)
    a = Airframe()
    r = fly(w, 500, cmd(thrust=1.01))[-1]  # 10 s = 8 time constants, 1.1 m up
    assert r.vz_ms == pytest.approx(G * 0.01 / a.vertical_drag_per_s, rel=2e-3)


def hold(w: World, k: int, goal, ticks: int) -> np.ndarray:
    """A small PID on truth (world frame), the stand-in for the paper's controllers."""
    i = w.ids.index(k)
    integ = np.zeros(2)
    errs = []
    for _ in range(ticks):
        r = w.truth().robots[i]
        e = np.array([goal[0] - r.x_m, goal[1] - r.y_m])
        integ += e * TICK_S
        acc = 1.5 * e + 0.4 * integ - 1.8 * np.array([r.vx_ms, r.vy_ms])
        c, s = math.cos(r.yaw_rad), math.sin(r.yaw_rad)
        fwd, left = c * acc[0] + s * acc[1], -s * acc[0] + c * acc[1]
        thrust = 1.0 + 0.5 * (goal[2] - r.z_m) - 0.8 * r.vz_ms
        w.apply(k, cmd(k, pitch=math.atan(fwd / G), roll=math.atan(-left / G), thrust=thrust))
        w.step()
        errs.append(math.hypot(*e))
    return np.array(errs)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_drift_is_bounded_under_a_holding_controller_and_not_without(seed):
    drift = Drift()  # the default imbalance and turbulence
    w = world(seed=seed, drift=drift)
    w.place(0, 0.0, 0.0, 1.0)
    errs = hold(w, 0, (0.0, 0.0, 1.0), 1500)  # 30 s
    assert errs[250:].max() < 0.3  # the paper's flights: y s.d. 0.11 m, at most 0.40 m off
    assert np.sqrt(np.mean(errs[250:] ** 2)) < 0.12
    assert abs(w.truth().robots[0].z_m - 1.0) < 0.1
    free = world(seed=seed, drift=drift)
    free.place(0, 0.0, 0.0, 1.0)
    r = fly(free, 500, cmd())[-1]  # 10 s, level, hover thrust, no correction
    assert math.hypot(r.x_m, r.y_m) > 0.5


def test_no_tunnelling_at_the_top_speed_through_a_thin_wall():
    p = WorldParams()
    v = physics.max_speed_ms(p)
    thin = np.array([[2.0, -5.0, 2.0, 5.0]])
    plane = physics.Plane(np.array([[0.0, 0.0], [0.0, 3.0]]), thin, p.airframe, Contact(crash_speed_ms=1e9))
    for i in (0, 1):
        plane.set_static(i, False)
    vel = np.array([[v, 0.0], [v, 0.0]])
    x_max = -np.inf
    for _ in range(200):
        xy, vel = plane.step(vel, 1.0 / p.physics_hz)
        vel = np.where(vel[:, :1] < 0, vel, [[v, 0.0]])  # keep pushing at the top speed until it bounces
        x_max = max(x_max, xy[:, 0].max())
    assert v > 15.0
    # the disc touches at 2 - 0.01 - 0.25; it may overlap by one substep's travel, never more
    assert x_max < 2.0 - 0.01 - 0.25 + v / p.physics_hz
    assert (xy[:, 0] < 2.0).all() and (vel[:, 0] < 0).all()  # bounced back, on this side


def test_max_tilt_run_into_a_thin_wall_stays_on_this_side():
    w = world(
        walls=[(10.0, -10.0, 10.0, 10.0)],
        contact=Contact(crash_speed_ms=1e9),  # bounce instead of crash, to keep pushing
    )
    w.place(0, -25.0, 0.0, 1.0)
    track = fly(w, 800, cmd(pitch=1.0))  # clamped to the 20 deg limit
    assert max(r.vx_ms for r in track) > 7.0
    assert max(r.x_m for r in track) < 10.0 - 0.25 + 0.01  # pymunk's overlap slop, set to 5 mm
    assert track[-1].x_m < 10.0


def test_parameters_that_would_tunnel_are_refused():
    sc = Scenario(world=WorldParams(airframe=Airframe(drag_per_s=0.01)))
    with pytest.raises(ValueError, match="physics_hz"):
        World(sc)


def test_robots_collide_only_when_their_altitude_bands_overlap():
    robots = [RobotSpec(id=0), RobotSpec(id=1, x_m=-3.0), RobotSpec(id=2, x_m=0.0, y_m=-3.0)]
    w = world(robots)  # robot 0 stays landed at the origin: an immovable obstacle 0.566 m tall
    w.place(1, -3.0, 0.0, 0.7)  # above its top
    w.place(2, 0.0, -3.0, 0.2)  # in its band
    for _ in range(250):
        w.apply(1, cmd(1, pitch=0.08))  # flies +x, over robot 0
        w.apply(2, cmd(2, roll=-0.05))  # faces +x, rolls left: +y, into robot 0
        w.step()
    t = w.truth().robots
    assert t[1].x_m > 2.0  # passed over
    assert -0.52 < t[2].y_m < -0.48  # held off by robot 0's body: two radii
    assert t[0].x_m == 0.0 and t[0].y_m == 0.0
    assert [r.state for r in t] == [wire.RobotState.LANDED, wire.RobotState.FLYING, wire.RobotState.FLYING]


def test_flying_robots_push_each_other():
    w = world([RobotSpec(id=0), RobotSpec(id=1, x_m=-2.0)])
    w.place(0, 0.0, 0.0, 1.0)
    w.place(1, -2.0, 0.0, 1.1)
    for _ in range(200):
        w.apply(0, cmd(0))
        w.apply(1, cmd(1, pitch=0.05))
        w.step()
    t = w.truth().robots
    assert t[0].x_m > 0.3  # pushed along
    assert t[0].x_m - t[1].x_m == pytest.approx(0.5, abs=0.02)
