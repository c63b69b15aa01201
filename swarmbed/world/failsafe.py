"""The robot's onboard link-loss behaviour, which the world models because it is firmware,
not the agent: a robot whose navigation computer stops sending commands (hung, frozen,
its process wedged) does not keep flying its last tilt for ever.

The stabiliser (the paper's 500 Hz attitude controller) holds the last command for a
moment, then levels out and hovers, then sinks gently to the floor — "fails safe within
1 s". Pure: the command age in, the command to fly out.
"""

from __future__ import annotations

from swarmbed.core import wire

HOLD_AFTER_S = 0.5  # no command this long: level out and hover
LAND_AFTER_S = 1.0  # ...and this long: sink to the floor
SINK_THRUST_FRAC = 0.95  # ≈ 0.5 m/s² down: a terminal sink of ~0.6 m/s, well under the floor crash speed


def onboard_command(last: wire.Cmd | None, age_s: float) -> wire.Cmd | None:
    """The command the airframe flies when the newest one it has is `age_s` old; None: keep `last`."""
    if last is None or age_s < HOLD_AFTER_S:
        return None
    motors = last.flags & wire.CMD_MOTORS_ON
    thrust = 1.0 if age_s < LAND_AFTER_S else SINK_THRUST_FRAC
    return wire.Cmd(last.robot_id, last.tick, 0.0, 0.0, 0.0, thrust if motors else 0.0, motors, 0)


def mode(age_s: float) -> str:
    """What the airframe is doing on its own: 'commanded', 'hold' or 'landing'."""
    if age_s < HOLD_AFTER_S:
        return "commanded"
    return "hold" if age_s < LAND_AFTER_S else "landing"
