"""Propagation: who can physically hear whom, per medium, and how reliably with distance.

The paper's robots have two ways to talk (Sect. II, IV):

- `radio`, the low-bandwidth 2.4 GHz link: range-gated on the 3-D distance. Walls
  attenuate it: each wall the straight path crosses multiplies the effective range by
  `radio_wall_factor`, so a receiver inside `radio_range_m` may still be out of reach
  behind walls (reported as `blocked_by_wall`, not `out_of_range`).
- `ir`, messages through the IR relative positioning sensor (the hop counts): heard
  only in line of sight and within `ir_range_m`, as the sensor itself sees.

Walls are vertical, floor to ceiling, so occlusion is a 2-D test on the floor plan
(`swarmbed.core.geometry`'s, reimplemented here a wall at a time for speed and tested
equal to it) while range is the 3-D distance. Distance-dependent loss grows
linearly from `distance_start_frac` of the effective range to certain loss at it, so
delivery never becomes more likely farther away.

Everything here is vectorised over sender × receiver pairs and pure.
"""

from __future__ import annotations

import numpy as np

from swarmbed.core.geometry import walls_crossed
from swarmbed.core.radio_params import RadioParams
from swarmbed.core.wire import Medium

# Pairs per block when counting wall crossings: bounds the (pairs × walls) temporaries.
_PAIR_BLOCK = 65_536

IN_REACH = 0
OUT_OF_RANGE = 1
BLOCKED_BY_WALL = 2


def nominal_range_m(medium: np.ndarray, params: RadioParams) -> np.ndarray:
    """Range of each medium in free space (no wall in the way)."""
    return np.where(np.asarray(medium) == Medium.IR, params.ir_range_m, params.radio_range_m)


def max_range_m(params: RadioParams) -> float:
    """No medium reaches farther than this; pairs beyond it need no wall test."""
    return max(params.radio_range_m, params.ir_range_m)


def link_geometry(
    xyz: np.ndarray, senders: np.ndarray, walls: np.ndarray, reach_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """(distance_m, walls_crossed), both (S, N), from the S robots `senders` (indices into
    `xyz`) to all N robots at `xyz` (N, 3).

    Walls are counted only for pairs within `reach_m` (0 beyond it): farther pairs are
    out of range whatever the walls, and skipping them keeps a big hall cheap. A path
    between two senders is tested once and mirrored, so the count is symmetric.
    """
    xyz = np.asarray(xyz, dtype=float).reshape(-1, 3)
    senders = np.asarray(senders, dtype=np.intp).reshape(-1)
    src = xyz[senders]
    # a coordinate at a time: no (S, N, 3) temporary
    distance_m = np.square(src[:, None, 0] - xyz[None, :, 0])
    for k in (1, 2):
        distance_m += np.square(src[:, None, k] - xyz[None, :, k])
    np.sqrt(distance_m, out=distance_m)
    crossed = np.zeros(distance_m.shape, dtype=np.int16)
    if len(walls) == 0:
        return distance_m, crossed
    row_of = np.full(len(xyz), -1, dtype=np.intp)
    row_of[senders] = np.arange(len(senders))
    need = (distance_m <= reach_m) & (distance_m > 0.0)
    mirrored = (row_of >= 0)[None, :] & (np.arange(len(xyz))[None, :] < senders[:, None])
    si, ri = np.nonzero(need & ~mirrored)
    for lo in range(0, len(si), _PAIR_BLOCK):
        s, r = si[lo : lo + _PAIR_BLOCK], ri[lo : lo + _PAIR_BLOCK]
        crossed[s, r] = walls_crossed(src[s, :2], xyz[r, :2], walls)
    ms, mr = np.nonzero(need & mirrored)
    crossed[ms, mr] = crossed[row_of[mr], senders[ms]]
    return distance_m, crossed


def effective_range_m(medium: np.ndarray, walls_crossed: np.ndarray, params: RadioParams) -> np.ndarray:
    """Range left once the walls on the path are counted: radio shrinks per wall, IR stops at the first."""
    medium = np.asarray(medium)
    walls_crossed = np.asarray(walls_crossed)
    # a table of range by walls crossed: a float power over every pair costs more than the gate
    table = params.radio_range_m * params.radio_wall_factor ** np.arange(int(walls_crossed.max(initial=0)) + 1)
    radio = table[walls_crossed]
    ir = np.where(walls_crossed == 0, params.ir_range_m, 0.0)
    return np.where(medium == Medium.IR, ir, radio)


def reach(
    medium: np.ndarray,
    distance_m: np.ndarray,
    walls_crossed: np.ndarray,
    params: RadioParams,
    effective: np.ndarray | None = None,
) -> np.ndarray:
    """IN_REACH, OUT_OF_RANGE (beyond the medium's free-space range) or BLOCKED_BY_WALL
    (within it, but not through the walls); `effective`: `effective_range_m`, if at hand."""
    distance_m = np.asarray(distance_m, dtype=float)
    if effective is None:
        effective = effective_range_m(medium, walls_crossed, params)
    out = np.full(np.broadcast(distance_m, effective).shape, IN_REACH, dtype=np.int8)
    out[distance_m > effective] = BLOCKED_BY_WALL
    out[distance_m > nominal_range_m(medium, params)] = OUT_OF_RANGE
    return out


def fade_loss_p(distance_m: np.ndarray, effective_range_m: np.ndarray, start_frac: float) -> np.ndarray:
    """Probability that distance alone loses the packet: 0 up to start_frac × range, then linear to 1 at the range."""
    distance_m = np.asarray(distance_m, dtype=float)
    effective_range_m = np.asarray(effective_range_m, dtype=float)
    if start_frac >= 1.0:
        return np.zeros(np.broadcast(distance_m, effective_range_m).shape)
    start_m = start_frac * effective_range_m
    span_m = effective_range_m - start_m
    with np.errstate(divide="ignore", invalid="ignore"):
        p = (distance_m - start_m) / span_m
    # a zero range (IR behind a wall) is certain loss beyond 0 m
    p = np.where(span_m > 0.0, p, np.where(distance_m > 0.0, 1.0, 0.0))
    return np.clip(p, 0.0, 1.0)
