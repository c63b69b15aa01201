"""Floor, ceiling, perching and crashes: what happens when a robot touches the room.

The paper's robots attach to ferromagnetic ceilings with a passive magnetic mechanism
(Sect. IV, ref. [24]): climbing slowly into the ceiling is how they perch. Here:

- a flying robot whose top reaches the ceiling with an upward speed of at most
  `perch_max_speed_ms`, inside `room.perch_areas` (empty: everywhere) and armed (it has
  been at least `perch_rearm_m` below the ceiling since it last released), attaches:
  PERCHED, fixed, motors off;
- faster than `ceiling_crash_speed_ms` it is wrecked; otherwise it bumps and stays
  pressed under the ceiling;
- reaching the floor at most `floor_crash_speed_ms` downwards it lands (LANDED), faster
  it is wrecked; a robot still lifting off (thrust above hover, not yet `liftoff_m` up)
  that a gust presses back to the floor is held there, not landed and taken off again;
- into a wall or another robot faster than `crash_speed_ms` along the contact normal
  (reported by physics.Plane) it is wrecked.

A wrecked robot (CRASHED) or one whose process died (DEAD) falls with its motors off and
lies where it hits the floor. Everything is vectorised over robots and pure numpy.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import cast

import numpy as np

from swarmbed.core.world_params import Contact


def in_areas(xy_m: np.ndarray, rects: tuple[tuple[float, float, float, float], ...]) -> np.ndarray:
    """(N,) bool: the point lies in at least one rectangle (x_min, y_min, x_max, y_max); no rectangles: everywhere."""
    xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    if not rects:
        return np.ones(len(xy), dtype=bool)
    r = np.asarray(rects, dtype=float).reshape(-1, 4)
    x, y = xy[:, 0:1], xy[:, 1:2]
    inside = (x >= r[:, 0]) & (y >= r[:, 1]) & (x <= r[:, 2]) & (y <= r[:, 3])  # (N, R)
    return cast(np.ndarray, inside.any(axis=1))  # an array over an axis, not the stubs' scalar


@dataclass
class Touch:
    """The outcome of one substep's floor and ceiling contacts (indices into the robots)."""

    landed: list[int] = field(default_factory=list)
    perched: list[int] = field(default_factory=list)
    floor_crash: list[tuple[int, float]] = field(default_factory=list)  # (robot, downward speed)
    ceiling_crash: list[tuple[int, float]] = field(default_factory=list)
    settled: list[int] = field(default_factory=list)  # falling wreck or dead robot that reached the floor

    def __bool__(self) -> bool:
        return bool(self.landed or self.perched or self.floor_crash or self.ceiling_crash or self.settled)


def vertical_contacts(
    xy_m: np.ndarray,
    z_m: np.ndarray,
    vz_ms: np.ndarray,
    airborne: np.ndarray,
    flying: np.ndarray,
    perch_armed: np.ndarray,
    lifting: np.ndarray,
    floor_z_m: float,
    ceiling_z_m: float,
    height_m: float,
    perch_areas: tuple[tuple[float, float, float, float], ...],
    c: Contact,
) -> Touch:
    """Resolve floor and ceiling contacts of the airborne robots in place (z, vz); say who changed state.

    `flying`: airborne under its own power (state FLYING); other airborne robots are
    falling wrecks or dead robots, which only settle on the floor. `lifting`: flying
    robots taking off (see `lifted_off`) that the floor holds instead of landing them.
    """
    touch = Touch()
    low = airborne & (z_m <= floor_z_m)
    high = airborne & (z_m + height_m >= ceiling_z_m)
    if not (low.any() or high.any()):
        return touch
    for i in np.flatnonzero(low).tolist():
        down = float(-vz_ms[i])
        z_m[i] = floor_z_m
        vz_ms[i] = 0.0
        if not flying[i]:
            touch.settled.append(i)
        elif lifting[i]:
            continue
        elif down > c.floor_crash_speed_ms:
            touch.floor_crash.append((i, down))
        else:
            touch.landed.append(i)
    top_z = ceiling_z_m - height_m
    can_perch = in_areas(xy_m, perch_areas) if high.any() else np.zeros(0, dtype=bool)  # none high: none read
    for i in np.flatnonzero(high).tolist():
        up = float(vz_ms[i])
        z_m[i] = top_z
        if flying[i] and up > c.ceiling_crash_speed_ms:
            touch.ceiling_crash.append((i, up))
            vz_ms[i] = -c.restitution * up
        elif flying[i] and perch_armed[i] and can_perch[i] and up <= c.perch_max_speed_ms:
            vz_ms[i] = 0.0
            touch.perched.append(i)
        else:
            vz_ms[i] = -c.restitution * max(up, 0.0)  # a bump: pressed under the ceiling
    return touch


def lifted_off(lifted: np.ndarray, z_m: np.ndarray, floor_z_m: float, c: Contact) -> None:
    """Robots that have risen `liftoff_m` above the floor since their take-off may land again (in place)."""
    lifted |= (z_m - floor_z_m) >= c.liftoff_m


def rearm(perch_armed: np.ndarray, z_m: np.ndarray, ceiling_z_m: float, height_m: float, c: Contact) -> None:
    """Robots that have come far enough down since their release may attach again (in place)."""
    perch_armed |= (ceiling_z_m - (z_m + height_m)) >= c.perch_rearm_m
