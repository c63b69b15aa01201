"""The shell's side of a controller: find it, build it, call it, check what it returns, fail safe.

`Runner(robot, spec)` is what the agent process (agent/process.py, agent/pack.py) and the
in-process harness (swarmbed/tools/inprocess.py) step, the same in both:

  1. `load(spec)`: "package.module:ClassName" (or a built-in's short name, `BUILTINS`) is
     imported from sys.path, with the folders of `SWARMBED_CONTROLLER_PATH` in front;
  2. each cycle `step(sense, heard)` calls the controller's `step` and checks its `Command`
     (finite numbers, thrust and tilt within bounds, flags known, packets of at most
     `MAX_PAYLOAD_BYTES` to a robot id or broadcast, telemetry of named numbers, and the
     built-ins' telemetry fields, role, ref_beacon, waypoint_b and hops, of their types);
  3. a controller that raises, or returns garbage, has failed: the error is logged once with
     its cause, and from that cycle on the robot flies the fail-safe (`failsafe_command`:
     level out and sink to the floor, motors off once landed; a perched robot stays put),
     its telemetry says `mode = "controller_error"` and the tick (the reason is in the log), its commands carry
     `wire.CMD_CONTROLLER_FAILED` (the world logs a "controller_failed" event), and `failed`
     is set, so the process ends with `CONTROLLER_FAILED_EXIT` at the end of the run. A controller is
     never called again once it failed (its state is suspect).

A controller that hangs (a cycle longer than `CYCLE_BUDGET_S` of wall time) cannot be
interrupted from inside its own thread: the shell's watch (agent/shell.py, once a second)
calls `fail("hung ...")` and answers the frames from another thread. In-process there is no
watchdog: a hung controller hangs the harness.
"""

from __future__ import annotations

import importlib
import logging
import math
import os
import sys
from collections.abc import Sequence
from dataclasses import dataclass

from swarmbed.agent.controller import (
    BUILTINS,
    DEFAULT,
    MAX_PAYLOAD_BYTES,
    Command,
    Controller,
    ControllerFactory,
    Outgoing,
    Robot,
)
from swarmbed.core import wire

log = logging.getLogger("swarmbed.agent")

PATH_ENV = "SWARMBED_CONTROLLER_PATH"
CYCLE_BUDGET_S = 1.0  # wall time one controller cycle may take before it is declared hung
CONTROLLER_FAILED_EXIT = 3  # the agent's exit code when a controller of its failed during the run
FAILED_MODE = "controller_error"
MAX_TILT_RAD = 1.0  # a command tilted more than this is garbage (the stabiliser's own limit is far less)
MAX_THRUST_FRAC = 3.0
MAX_TELEMETRY_FIELDS = 256
MAX_PACKETS_PER_CYCLE = 64  # far above the radio's budget (10 a cycle): more is a runaway loop
SINK_THRUST_FRAC = 0.95  # the firmware's link-loss sink (world/failsafe.py): ~0.6 m/s down, no crash
_CMD_FLAGS = wire.CMD_MOTORS_ON | wire.CMD_RELEASE
_MAX_ID = 65_000  # robot ids are 0..65000 (core/scenario.py)


class ControllerError(Exception):
    """A controller could not be loaded, or broke the API (the message says how and where)."""


@dataclass
class Decision:
    """What the shell sends for one cycle: the command, its packets, its telemetry (or None)."""

    pitch_rad: float
    roll_rad: float
    yaw_rad: float
    thrust_frac: float
    flags: int
    tx: list[Outgoing]
    telemetry: wire.Telemetry | None


def resolve(spec: str) -> str:
    """The "module:Class" a controller spec names ("" is the default built-in)."""
    spec = spec.strip() or DEFAULT
    return BUILTINS.get(spec, spec)


def search_path(env: dict[str, str] | None = None) -> list[str]:
    """The folders of SWARMBED_CONTROLLER_PATH, in order."""
    value = (os.environ if env is None else env).get(PATH_ENV, "")
    return [p for p in value.split(os.pathsep) if p]


def load(spec: str) -> ControllerFactory:
    """The controller class `spec` names, imported with SWARMBED_CONTROLLER_PATH in front of sys.path."""
    target = resolve(spec)
    module_name, sep, class_name = target.partition(":")
    if not sep or not module_name or not class_name.isidentifier():
        raise ControllerError(f"controller {spec!r}: expected 'package.module:ClassName' or one of {sorted(BUILTINS)}")
    for folder in reversed(search_path()):  # in front, even if already further down
        while folder in sys.path:
            sys.path.remove(folder)
        sys.path.insert(0, folder)
    try:
        module = importlib.import_module(module_name)
    except ImportError as exc:
        raise ControllerError(
            f"controller {spec!r}: cannot import {module_name!r} ({exc}); is its folder on sys.path or in "
            f"{PATH_ENV} (swarmbed run --controller-path DIR)? {PATH_ENV}={os.environ.get(PATH_ENV, '')!r}"
        ) from exc
    except Exception as exc:  # a syntax error, or the module's own code raising as it is imported
        raise ControllerError(
            f"controller {spec!r}: importing {module_name!r} raised {type(exc).__name__}: {exc}"
        ) from exc
    cls = getattr(module, class_name, None)
    if cls is None or not callable(cls):
        raise ControllerError(
            f"controller {spec!r}: module {module_name!r} ({module.__file__}) has no class {class_name!r}"
        )
    return cls


def check(cmd: object) -> Command:
    """`cmd` if it is a valid `Command`, else ControllerError saying what is wrong with it."""
    if not isinstance(cmd, Command):
        raise ControllerError(f"step() returned {type(cmd).__name__}, expected a swarmbed.agent.controller.Command")
    for name in ("pitch_rad", "roll_rad", "yaw_rad", "thrust_frac"):
        v = getattr(cmd, name)
        if isinstance(v, bool) or not isinstance(v, int | float) or not math.isfinite(v):
            raise ControllerError(f"Command.{name} = {v!r}: expected a finite number")
    if max(abs(cmd.pitch_rad), abs(cmd.roll_rad), abs(cmd.yaw_rad)) > MAX_TILT_RAD:
        raise ControllerError(
            f"Command attitude ({cmd.pitch_rad}, {cmd.roll_rad}, {cmd.yaw_rad}) rad: expected within ±{MAX_TILT_RAD}"
        )
    if not 0.0 <= cmd.thrust_frac <= MAX_THRUST_FRAC:
        raise ControllerError(f"Command.thrust_frac = {cmd.thrust_frac}: expected 0 .. {MAX_THRUST_FRAC}")
    if not isinstance(cmd.flags, int) or cmd.flags & ~_CMD_FLAGS or cmd.flags < 0:
        raise ControllerError(f"Command.flags = {cmd.flags!r}: expected wire.CMD_MOTORS_ON | wire.CMD_RELEASE bits")
    if not isinstance(cmd.tx, list):
        raise ControllerError(f"Command.tx = {type(cmd.tx).__name__}: expected a list of Outgoing")
    if len(cmd.tx) > MAX_PACKETS_PER_CYCLE:
        raise ControllerError(
            f"Command.tx holds {len(cmd.tx)} packets: expected at most {MAX_PACKETS_PER_CYCLE} a cycle"
        )
    for o in cmd.tx:
        if not isinstance(o, Outgoing):
            raise ControllerError(f"Command.tx holds a {type(o).__name__}: expected Outgoing packets")
        if not isinstance(o.payload, bytes) or not 1 <= len(o.payload) <= MAX_PAYLOAD_BYTES:
            size = f"{len(o.payload)} bytes" if isinstance(o.payload, bytes) else type(o.payload).__name__
            raise ControllerError(f"Outgoing payload of {size}: expected 1 .. {MAX_PAYLOAD_BYTES} bytes")
        if o.medium not in (wire.Medium.RADIO, wire.Medium.IR):
            raise ControllerError(f"Outgoing.medium = {o.medium!r}: expected wire.Medium.RADIO or IR")
        if not isinstance(o.dest, int) or not (o.dest == wire.BROADCAST or 0 <= o.dest <= _MAX_ID):
            raise ControllerError(f"Outgoing.dest = {o.dest!r}: expected a robot id or BROADCAST")
    if (
        not isinstance(cmd.mode, str)
        or not isinstance(cmd.telemetry, dict)
        or len(cmd.telemetry) > MAX_TELEMETRY_FIELDS
    ):
        raise ControllerError(
            f"Command.mode / telemetry: expected a str and a dict of at most {MAX_TELEMETRY_FIELDS} fields"
        )
    for k, v in cmd.telemetry.items():
        if not isinstance(k, str) or isinstance(v, bool) or not isinstance(v, int | float):
            raise ControllerError(f"Command.telemetry[{k!r}] = {v!r}: expected str -> float")
    _check_built_in_fields(cmd)
    return cmd


def _check_built_in_fields(cmd: Command) -> None:
    """The telemetry fields the built-ins fill and a user's controller may (role, ref_beacon,
    waypoint_b, hops): of the types the log's Telemetry holds, or ControllerError."""
    if cmd.role is not None and not isinstance(cmd.role, wire.Role):
        raise ControllerError(f"Command.role = {cmd.role!r}: expected None or a wire.Role")
    if isinstance(cmd.ref_beacon, bool) or not isinstance(cmd.ref_beacon, int):
        raise ControllerError(f"Command.ref_beacon = {cmd.ref_beacon!r}: expected a robot id or -1")
    wp = cmd.waypoint_b
    if not isinstance(wp, list) or len(wp) > 3 or not all(_finite(v) for v in wp):
        raise ControllerError(f"Command.waypoint_b = {wp!r}: expected a list of at most 3 finite numbers")
    hops = cmd.hops
    if (
        not isinstance(hops, tuple)
        or len(hops) != 3
        or not all(isinstance(h, int) and not isinstance(h, bool) for h in hops)
    ):
        raise ControllerError(
            f"Command.hops = {hops!r}: expected a tuple of 3 ints (forwards, reverse, event; -1 unknown)"
        )


def _finite(v: object) -> bool:
    return isinstance(v, int | float) and not isinstance(v, bool) and math.isfinite(v)


def failsafe_command(sense: wire.Sense) -> Command:
    """What a robot whose controller failed flies: what its firmware does on a lost link.

    In the air: level, no yaw, sinking gently to the floor. On the floor or perched: motors
    off (a perched robot stays on the ceiling, a landed one stays down).
    """
    if sense.flags & (wire.FLAG_LANDED | wire.FLAG_PERCHED | wire.FLAG_CRASHED):
        return Command()
    return Command(thrust_frac=SINK_THRUST_FRAC, flags=wire.CMD_MOTORS_ON)


class Runner:
    """One robot's controller inside the shell (see the module's docstring)."""

    def __init__(self, robot: Robot, spec: str | None = None):
        self.robot = robot
        self.spec = resolve(robot.controller if spec is None else spec)
        self.trusted = self.spec in BUILTINS.values()  # the project's own: not checked every cycle
        self.role = {"base": wire.Role.BASE, "beacon": wire.Role.BEACON, "explorer": wire.Role.EXPLORER}[robot.role]
        self.every = robot.params.telemetry_every_ticks
        self.failed: str | None = None  # why the controller failed, once it has
        self.failed_tick = -1
        self.controller: Controller | None = None
        factory = load(self.spec)  # a controller that cannot be found is the run's error, not a fail-safe
        try:
            self.controller = factory(robot)
        except Exception as exc:
            self.fail(f"{self.spec}({robot.robot_id}) raised {type(exc).__name__}: {exc}", exc=exc)
        if self.controller is not None and not callable(getattr(self.controller, "step", None)):
            self.fail(f"{self.spec}: has no step(sense, heard) method")

    def fail(self, reason: str, tick: int = -1, exc: BaseException | None = None) -> None:
        """The controller is out from now on; the robot flies the fail-safe. Logged once."""
        if self.failed is not None:
            return
        self.failed, self.failed_tick = reason, tick
        self.controller = None
        log.error(
            "robot %d: controller %s failed at tick %d: %s; the robot flies the fail-safe (lands)",
            self.robot.robot_id,
            self.spec,
            tick,
            reason,
            exc_info=exc,
        )

    def step(self, sense: wire.Sense, heard: Sequence[wire.RxPacket]) -> Decision:
        cmd: Command | None = None
        if self.controller is not None:
            try:
                cmd = self.controller.step(sense, heard)
                if not self.trusted:
                    cmd = check(cmd)
            except Exception as exc:
                cmd = None  # garbage is not sent, not even on the cycle that returned it
                what = str(exc) if isinstance(exc, ControllerError) else f"step() raised {type(exc).__name__}: {exc}"
                self.fail(what, sense.tick, None if isinstance(exc, ControllerError) else exc)
        if cmd is None:
            cmd = failsafe_command(sense)
            cmd.flags |= wire.CMD_CONTROLLER_FAILED  # the world logs the failure as an event of the run
            cmd.mode = FAILED_MODE
            cmd.telemetry = {"controller_error": 1.0, "failed_tick": float(self.failed_tick)}
        telemetry = self._telemetry(sense, cmd) if self.every > 0 and sense.tick % self.every == 0 else None
        return Decision(cmd.pitch_rad, cmd.roll_rad, cmd.yaw_rad, cmd.thrust_frac, cmd.flags, cmd.tx, telemetry)

    def _telemetry(self, sense: wire.Sense, cmd: Command) -> wire.Telemetry:
        role = self.role if cmd.role is None else cmd.role
        return wire.Telemetry(
            self.robot.robot_id,
            sense.tick,
            int(role),
            cmd.mode,
            cmd.ref_beacon,
            [float(v) for v in cmd.waypoint_b] if not self.trusted else cmd.waypoint_b,
            *cmd.hops,
            cmd.telemetry if self.trusted else {k: float(v) for k, v in cmd.telemetry.items()},
        )
