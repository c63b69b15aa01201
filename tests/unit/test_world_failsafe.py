"""The airframe's link-loss behaviour: hold, then land, and never a crash."""

from swarmbed.core import scenario, wire
from swarmbed.world import failsafe
from swarmbed.world.world import World

LAST = wire.Cmd(1, 10, 0.2, -0.1, 0.05, 1.2, wire.CMD_MOTORS_ON, 0)


def test_a_fresh_command_is_flown_as_it_is():
    assert failsafe.onboard_command(LAST, 0.3) is None
    assert failsafe.mode(0.3) == "commanded"


def test_after_half_a_second_it_levels_out_and_hovers():
    cmd = failsafe.onboard_command(LAST, 0.6)
    assert (cmd.pitch_rad, cmd.roll_rad, cmd.yaw_rad, cmd.thrust_frac) == (0.0, 0.0, 0.0, 1.0)
    assert cmd.flags & wire.CMD_MOTORS_ON
    assert failsafe.mode(0.6) == "hold"


def test_after_a_second_it_sinks():
    cmd = failsafe.onboard_command(LAST, 1.2)
    assert 0.0 < cmd.thrust_frac < 1.0 and cmd.pitch_rad == 0.0
    assert failsafe.mode(1.2) == "landing"


def test_motors_off_stay_off():
    off = wire.Cmd(1, 10, 0.0, 0.0, 0.0, 0.0, 0, 0)
    assert failsafe.onboard_command(off, 5.0).thrust_frac == 0.0


def test_a_robot_that_loses_its_link_in_flight_lands_without_crashing():
    sc = scenario.load("minimal")
    w = World(sc)
    climb = wire.Cmd(1, 0, 0.0, 0.0, 0.0, 1.15, wire.CMD_MOTORS_ON, 0)
    cruise = wire.Cmd(1, 0, 0.05, 0.02, 0.0, 1.0, wire.CMD_MOTORS_ON, 0)
    for tick in range(100):  # 0.6 s of climbing, then cruising forwards, tilted
        w.apply(1, climb if tick < 30 else cruise)
        w.step()
    flying = w.truth().robots[1]
    assert flying.state == int(wire.RobotState.FLYING) and flying.z_m > 0.3 and flying.vx_ms > 0.1
    last_tick = w.tick - 1
    for _ in range(50 * 12):  # then silence: 12 s
        cmd = failsafe.onboard_command(cruise, (w.tick - last_tick) * 0.02)
        if cmd is not None:
            w.apply(1, cmd)
        w.step()
    final = w.truth().robots[1]
    assert final.state == int(wire.RobotState.LANDED), wire.RobotState(final.state)
