"""The 3-D infrared relative positioning sensor (paper Sect. II and ref. [25]): who is where.

Each robot's sensor emits a short IR pulse in turn (synchronised over the radio) and
triangulates the others from received signal strength, giving for every robot in
range and in line of sight its range, bearing and elevation at 50 Hz. Here, per tick:

- range: the 3-D distance between the two robots (so the horizontal distance is
  range·cos(elevation) and the height difference range·sin(elevation));
- bearing, in the observer's frame, **clockwise positive** (paper Fig. 3 and eq. 2):
  straight ahead is 0, to the left (+y body) is −π/2, so the emitter sits at
  (r_h cos α, −r_h sin α, z) in the observer's frame;
- elevation: positive when the emitter is above the observer;
- walls occlude (2-D line of sight between the centres); robots do not;
- noise grows with range (signal strength falls with distance);
- nearly straight above or below (within `overhead_cone_rad` of the vertical) the
  triangulation degenerates (paper Sect. III-A.3): the detection is missing with
  probability `overhead_dropout_p`, otherwise its bearing is uniform garbage.

Every random draw comes from the generator passed in, a fixed number per pair, so the
same world state and generator give the same detections.

The channel is shared (`emitting_now`). The paper's sensor emits a 1.5 ms pulse per
robot, in turn, synchronised over the radio, and gives its estimates at 50 Hz (Sect. II):
a 20 ms cycle has floor(20 / 1.5) = 13 slots, so at most 13 robots within range of each
other can emit in one cycle. Here a robot with m robots that emit within IR range of it
(itself included) emits once every ceil(m / 13) cycles, in the cycle its index gives
(index mod period), so the robots of a crowd take the cycles in turn and about 13 of them
emit in each. A receiver sees only the robots that emitted: in a crowd of 130 each robot
sees each neighbour every tenth cycle, at 5 Hz. Up to 13 robots nothing changes (the
paper's three-robot experiment: everyone sees everyone every cycle). The schedule is
negotiated over the radio, which passes walls, so the robots behind a wall count too. It
draws no random numbers. This is a model of the schedule's effect, not of its protocol:
who exactly wins which slot (and the collisions of a crowd whose members count their
neighbourhoods differently) is not modelled.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.spatial import cKDTree

from swarmbed.core.geometry import line_of_sight, wrap_angle
from swarmbed.core.world_params import IrSensor


def pairs_within(xy_m: np.ndarray, radius_m: float, ordered: bool = True) -> np.ndarray:
    """(P, 2) index pairs i < j whose horizontal distance is at most radius_m, in lexicographic order.

    ordered=False: in the tree's order (which is not part of its contract), for callers whose
    result does not depend on it (`detect` sorts its own output; ray casts take minima).
    """
    xy = np.asarray(xy_m, dtype=float).reshape(-1, 2)
    if len(xy) < 2:
        return np.zeros((0, 2), dtype=np.intp)
    pairs = cKDTree(xy).query_pairs(radius_m, output_type="ndarray").astype(np.intp, copy=False)
    if len(pairs) == 0:
        return pairs.reshape(0, 2)
    return pairs[np.lexsort((pairs[:, 1], pairs[:, 0]))] if ordered else pairs


def emitting_now(emitting: np.ndarray, pairs: np.ndarray, tick: int, p: IrSensor) -> np.ndarray:
    """(N,) bool: the robots that emit their pulse in cycle `tick` (the module's docstring).

    emitting (N,) bool: robots whose sensor works at all; pairs (P, 2): every pair of robots
    within IR range of each other (any order, each pair once). A robot's crowd is itself
    and the emitting robots paired with it.
    """
    emitting = np.asarray(emitting, dtype=bool)
    n = len(emitting)
    slots = p.slots_per_cycle
    if not p.shared_channel or n <= slots:
        return emitting  # no crowd can exceed the slots: the common case, at no cost
    both = pairs[emitting[pairs[:, 0]] & emitting[pairs[:, 1]]]
    crowd = 1 + np.bincount(both.ravel(), minlength=n)
    period = -(-crowd // slots)  # ceil
    return emitting & (tick % period == np.arange(n) % period)


def relative(
    xyz_obs_m: ArrayLike, yaw_obs_rad: ArrayLike, xyz_emit_m: ArrayLike
) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """True (range_m, bearing_rad, elevation_rad) of emitters seen from observers (broadcasting)."""
    d = np.asarray(xyz_emit_m, dtype=float) - np.asarray(xyz_obs_m, dtype=float)
    horiz = np.hypot(d[..., 0], d[..., 1])
    rng_m = np.hypot(horiz, d[..., 2])
    world_dir = np.arctan2(d[..., 1], d[..., 0])
    bearing = wrap_angle(np.asarray(yaw_obs_rad, dtype=float) - world_dir)  # clockwise positive
    elevation = np.arctan2(d[..., 2], horiz)
    return rng_m, bearing, elevation


def emitter_in_observer_frame(
    range_m: float | np.ndarray, bearing_rad: float | np.ndarray, elevation_rad: float | np.ndarray
) -> np.ndarray:
    """Eq. 2: (x, y, z) of the emitter in the observer's frame from one detection."""
    horiz = range_m * np.cos(elevation_rad)
    return np.stack(
        [horiz * np.cos(bearing_rad), -horiz * np.sin(bearing_rad), range_m * np.sin(elevation_rad)], axis=-1
    )


@dataclass
class IrFrame:
    """One tick's detections of every robot, sorted by observer then emitter (robot indices)."""

    observer: np.ndarray  # (P,)
    emitter: np.ndarray
    range_m: np.ndarray
    bearing_rad: np.ndarray
    elevation_rad: np.ndarray

    def __len__(self) -> int:
        return len(self.observer)


def detect(
    xyz_m: np.ndarray,
    yaw_rad: np.ndarray,
    emitting: np.ndarray,
    observing: np.ndarray,
    walls: np.ndarray,
    p: IrSensor,
    rng: np.random.Generator,
    pairs: np.ndarray | None = None,
) -> IrFrame:
    """Every (observer, emitter) detection of this tick.

    xyz_m (N, 3) sensor positions, yaw_rad (N,), emitting/observing (N,) bool; walls
    (W, 4); `pairs`: candidate i < j pairs within range horizontally (pairs_within), if
    the caller already has them.
    """
    xyz = np.asarray(xyz_m, dtype=float)
    n_robots = len(xyz)
    if pairs is None:
        pairs = pairs_within(xyz[:, :2], p.range_m)
    i, j = pairs[:, 0], pairs[:, 1]
    # only pairs where one sees the other: with a shared channel most of a crowd is silent
    wanted = (observing[i] & emitting[j]) | (observing[j] & emitting[i])
    if not wanted.all():
        i, j = i[wanted], j[wanted]
    d = xyz[j] - xyz[i]
    horiz = np.hypot(d[:, 0], d[:, 1])
    r3 = np.hypot(horiz, d[:, 2])
    keep = r3 <= p.range_m
    if len(walls) and keep.any():
        keep[keep] = line_of_sight(xyz[i[keep], :2], xyz[j[keep], :2], walls)
    i, j, d, horiz, r3 = i[keep], j[keep], d[keep], horiz[keep], r3[keep]
    # each unordered pair once; then both directions (each robot's sensor measures on its own):
    # j seen from i at world direction phi and elevation el, i seen from j at phi + pi and -el
    phi = np.arctan2(d[:, 1], d[:, 0])
    el = np.arctan2(d[:, 2], horiz)
    obs = np.concatenate([i, j])
    emi = np.concatenate([j, i])
    use = np.flatnonzero(observing[obs] & emitting[emi])
    use = use[np.argsort(obs[use] * n_robots + emi[use], kind="stable")]  # by observer, then emitter
    obs, emi = obs[use], emi[use]
    bearing = np.concatenate([yaw_rad[i] - phi, yaw_rad[j] - phi + np.pi])[use]  # clockwise positive
    elevation = np.concatenate([el, -el])[use]
    r = np.concatenate([r3, r3])[use]

    range_m, bearing, elevation, ok = noisy(r, bearing, elevation, p, rng)
    return IrFrame(obs[ok], emi[ok], range_m[ok], bearing[ok], elevation[ok])


def noisy(
    r: np.ndarray, bearing: np.ndarray, elevation: np.ndarray, p: IrSensor, rng: np.random.Generator
) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
    """What the sensor reads of true ranges, bearings and elevations: (range, bearing,
    elevation, ok), ok False where a reading in the overhead cone dropped out.

    Noise grows with range; in the overhead cone a reading drops out or its bearing is
    garbage. Draws a fixed 5 numbers per reading from `rng` (the digest depends on it).
    """
    n = len(r)
    noise = rng.standard_normal((3, n))
    u = rng.random((2, n))
    range_m = np.maximum(r + (p.range_sd_m + p.range_sd_per_m * r) * noise[0], 0.0)
    bearing = bearing + (p.bearing_sd_rad + p.bearing_sd_per_m * r) * noise[1]
    overhead = np.abs(elevation) > (np.pi / 2 - p.overhead_cone_rad)
    elevation = np.clip(elevation + p.elevation_sd_rad * noise[2], -np.pi / 2, np.pi / 2)
    dropped = overhead & (u[0] < p.overhead_dropout_p)
    garbage = overhead & ~dropped
    bearing = wrap_angle(np.where(garbage, np.pi * (2.0 * u[1] - 1.0), bearing))
    return range_m, bearing, elevation, ~dropped


def corrupt(frame: IrFrame, bad_observer: np.ndarray, p: IrSensor, rng: np.random.Generator) -> IrFrame:
    """Replace the readings of observers with a corrupted sensor by uniform garbage (same ids)."""
    mask = bad_observer[frame.observer]
    n = int(mask.sum())
    u = rng.random((3, n))
    frame.range_m = frame.range_m.copy()
    frame.bearing_rad = frame.bearing_rad.copy()
    frame.elevation_rad = frame.elevation_rad.copy()
    frame.range_m[mask] = u[0] * p.range_m
    frame.bearing_rad[mask] = np.pi * (2.0 * u[1] - 1.0)
    frame.elevation_rad[mask] = (np.pi / 2) * (2.0 * u[2] - 1.0)
    return frame
