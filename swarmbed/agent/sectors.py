"""Local navigation of a beacon (Sect. III-B, Fig. 4 bottom): where should the next beacon perch?

The paper's mapping function, in four steps:

1. Range readings (proximity, or the distance scanner where the robot has one) are labelled
   *empty* or *obstacle* against a threshold.
2. A 90-degree sector towards each observed beacon is labelled *beacon*, unless that
   direction is already *obstacle*. Here a sector is also labelled *explored* towards a
   neighbour that announced it was redeploying: the area behind it has been seen, and
   without that memory the hole it leaves would look like unexplored space and call it
   straight back.
3. The mid-angle of the first sufficiently large empty sector, scanning clockwise from the
   nose, is the direction for the swarm to expand into.
4. In large open areas (a wide empty sector) the direction is confined to the cardinal
   directions, so the network forms a square lattice. Cardinal means the beacon's own body
   axes: beacons align their heading with their neighbours (the yaw controller, Sect.
   III-A.2), so body axes are common to the whole network.

Beyond the paper (ours): `gaps`, the doors. Thresholded labels cannot show a door seen at
an angle: the wall beside it reads as far as the room behind it (a wall 1.5 m away reads
2.5 m at 37 degrees from its line), and a door seen from a few metres fills one or two of
the scanner's 32 rays, far less than any sector wide enough to be trusted. A door is a jump
in depth instead: a few consecutive readings much longer than the two either side of them,
the walls of its jambs (the gaps of "nearness diagram" navigation, Minguez & Montano 2004).
The two jamb readings give the door's place and its width across the line of flight.

Angles are radians, measured in the beacon's frame clockwise from the nose, like the IR
bearings (eq. 2) and the proximity directions i·2π/N (eq. 12). Labels live on a grid of
`CELLS` one-degree cells; cell c is centred on c·2π/CELLS, so a reading's sector is
symmetric around its direction. Pure numpy, no state.
"""

from __future__ import annotations

import functools
import math
from collections.abc import Callable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

EMPTY, OBSTACLE, BEACON, EXPLORED = 0, 1, 2, 3
LABEL_NAMES = ("empty", "obstacle", "beacon", "explored")
CELLS = 360
CELL_RAD = 2 * math.pi / CELLS
TWO_PI = 2 * math.pi
CARDINALS_RAD = (0.0, math.pi / 2, math.pi, 3 * math.pi / 2)  # nose, right, tail, left: clockwise order

_CENTRES = np.arange(CELLS) * CELL_RAD
# A wall point this near a line lies on it (the scanner's 2 cm noise, the window's maximum, a bearing's error).
ON_LINE_M = 0.12
ON_LINE_PER_M = 0.03
# A reading this short is no jamb: a body beside the sensor (a dead robot still hanging 0.5 m
# away reads 0.3 m; it emits no IR, so nothing masks it), not a wall with a door in it.
MIN_JAMB_M = 0.4


@dataclass(frozen=True)
class Sector:
    """A run of empty cells: from `start_rad` (in (−π, π]) clockwise over `width_rad`."""

    start_rad: float
    width_rad: float

    @property
    def mid_rad(self) -> float:
        return wrap_2pi(self.start_rad + self.width_rad / 2) if self.width_rad < TWO_PI else 0.0

    @property
    def full(self) -> bool:
        return self.width_rad >= TWO_PI - 1e-9

    def contains(self, angle_rad: float, margin_rad: float = 0.0) -> bool:
        """Is `angle_rad` inside, at least `margin_rad` from both edges?"""
        if self.full:
            return True
        offset = wrap_2pi(angle_rad - self.start_rad)
        return margin_rad <= offset <= self.width_rad - margin_rad


def wrap_2pi(a: float) -> float:
    """An angle into [0, 2π); within 1e-12 of 2π is 0 (so a sector's mid-angle on the nose reads 0)."""
    r = math.fmod(a, TWO_PI)
    if r < 0:
        r += TWO_PI
    return 0.0 if r >= TWO_PI - 1e-12 else r


def angular_distance(a: ArrayLike, b: ArrayLike) -> np.ndarray | np.float64:
    """|a - b| on the circle, in [0, π]; numpy-broadcasting."""
    d = np.mod(np.asarray(a, dtype=float) - np.asarray(b, dtype=float), TWO_PI)
    return np.minimum(d, TWO_PI - d)


@functools.lru_cache(maxsize=8)
def reading_angles(n: int) -> np.ndarray:
    """Directions of n readings evenly spaced clockwise from the nose (reading 0 straight ahead)."""
    out = np.arange(n) * (TWO_PI / n)
    out.flags.writeable = False  # cached and shared
    return out


@functools.lru_cache(maxsize=8)
def nearest_reading(n: int) -> np.ndarray:
    """(CELLS,) index of the reading whose direction each cell is nearest to."""
    out = np.floor(_CENTRES / (TWO_PI / n) + 0.5).astype(int) % n
    out.flags.writeable = False
    return out


def label_ranges(ranges_m: ArrayLike, threshold_m: float) -> np.ndarray:
    """Step 1: (CELLS,) labels, EMPTY where the nearest reading is at least `threshold_m`, else OBSTACLE.

    A NaN reading (a failed sensor) is an obstacle: a beacon must not claim space it cannot see.
    """
    r = np.asarray(ranges_m, dtype=float).reshape(-1)
    if len(r) == 0:
        raise ValueError("label_ranges needs at least one range reading (proximity_m or scanner_m)")
    empty = np.nan_to_num(r, nan=-1.0) >= threshold_m
    return np.where(empty[nearest_reading(len(r))], EMPTY, OBSTACLE).astype(np.int8)


def mark_sectors(labels: np.ndarray, bearings_rad: Sequence[float], width_rad: float, label: int) -> np.ndarray:
    """Step 2: cells within width/2 of any bearing that are still EMPTY become `label` (obstacles stay)."""
    out = labels.copy()
    b = np.asarray(bearings_rad, dtype=float).reshape(-1)
    if len(b) == 0:
        return out
    near = (angular_distance(_CENTRES[None, :], b[:, None]) <= width_rad / 2 + 1e-9).any(axis=0)
    out[near & (out == EMPTY)] = label
    return out


def empty_sectors(labels: np.ndarray) -> list[Sector]:
    """The runs of EMPTY cells, in the order a clockwise scan from the nose meets them.

    The run that covers the nose comes first (the scan starts inside it), then the others
    by their start angle.
    """
    empty = np.asarray(labels) == EMPTY
    if empty.all():
        return [Sector(start_rad=-CELL_RAD / 2, width_rad=TWO_PI)]
    # Runs start where a cell is empty and the one before it (anticlockwise) is not.
    before = np.empty_like(empty)
    before[0], before[1:] = empty[-1], empty[:-1]
    starts = np.flatnonzero(empty & ~before)
    stops = np.flatnonzero(~empty & before)  # first non-empty cell after a run
    found = []
    for first in starts.tolist():
        after = stops[stops > first]
        end = int(after[0]) if len(after) else int(stops[0]) + CELLS  # the run wraps past the last cell
        start = first * CELL_RAD - CELL_RAD / 2
        if start > math.pi:
            start -= TWO_PI  # keep starts in (-π, π]: a run starting left of the nose reads negative
        found.append(Sector(start_rad=start, width_rad=(end - first) * CELL_RAD))
    # A run that contains the nose is met first; the rest by start angle.
    found.sort(key=lambda sec: (0 if sec.contains(0.0) else 1, wrap_2pi(sec.start_rad)))
    return found


@dataclass(frozen=True)
class Expansion:
    """Step 3-4's result: the direction to expand into and the sector it came from."""

    direction_rad: float
    sector: Sector
    cardinal: bool  # confined to a cardinal direction (large open area)


def label_at(labels: np.ndarray, direction_rad: float) -> int:
    """The label of the cell that `direction_rad` (clockwise from the nose) falls in."""
    return int(labels[int(round(direction_rad / CELL_RAD)) % CELLS])


def candidate_directions(sector: Sector, open_sector_rad: float, cardinal_clear_rad: float) -> list[tuple[float, bool]]:
    """Directions to try in one sector, best first: (direction_rad, is_cardinal).

    A large open sector offers its cardinal directions, clockwise from the nose, that lie at
    least `cardinal_clear_rad` inside its edges; its mid-angle is the last resort. A smaller
    sector offers only its mid-angle.
    """
    out: list[tuple[float, bool]] = []
    if sector.width_rad >= open_sector_rad:
        out += [(c, True) for c in CARDINALS_RAD if sector.contains(c, cardinal_clear_rad)]
    mid = sector.mid_rad
    if not any(angular_distance(mid, c) < 1e-9 for c, _ in out):
        out.append((mid, False))
    return out


def choose_expansion(
    labels: np.ndarray,
    min_sector_rad: float,
    open_sector_rad: float,
    cardinal_clear_rad: float,
    accept: Callable[[float], bool] | None = None,
    deep_labels: np.ndarray | None = None,
) -> Expansion | None:
    """Steps 3-4: the first acceptable direction of the first sufficiently large empty sector, clockwise.

    `accept(direction_rad)` may veto a direction (its spot is too close to a beacon or a
    wall); the next candidate, then the next sector, is tried. None: no empty space here.

    `deep_labels` (ours): the same surroundings labelled against a longer threshold, the
    depth a spot needs. Where a sector's own candidates are vetoed, the mid-angles of its
    deep parts are tried next, clockwise: a sector that is shallow in the middle may open
    onto a room through a door at its side, and its mid-angle alone would miss it. Not in
    a large open sector, which keeps to the cardinal directions, unless none of them lies
    inside it (a junction seen from its corner).
    """
    deep = empty_sectors(deep_labels) if deep_labels is not None else []
    for sector in empty_sectors(labels):
        if sector.width_rad + 1e-9 < min_sector_rad:
            continue
        tried = candidate_directions(sector, open_sector_rad, cardinal_clear_rad)
        # Open areas stay on the cardinals (the square lattice), unless none lies inside: then
        # the open sector is a junction seen from its corner (a corridor on, another to the side).
        if sector.width_rad < open_sector_rad or not any(cardinal for _d, cardinal in tried):
            tried += [(d.mid_rad, False) for d in deep if not d.full and sector.contains(d.mid_rad)]
        for direction, cardinal in tried:
            if accept is None or accept(direction):
                return Expansion(direction_rad=direction, sector=sector, cardinal=cardinal)
    return None


@dataclass(frozen=True)
class Gap:
    """A gap in a wall (a door), from the readings that pass beyond its wall line; beacon frame."""

    direction_rad: float  # towards the middle of the doorway, clockwise from the nose
    near_m: float  # to the middle of the doorway
    far_m: float  # the shortest reading through it: how deep the space behind it is, from here
    width_m: float  # across the line of flight (an upper bound: the jambs lie between the rays)
    middle_xy_m: tuple[float, float]  # the doorway's middle, from the jambs' wall points and the run's crossings
    normal_xy: tuple[float, float]  # unit vector square to the jambs' line, pointing through the door

    @property
    def incidence_rad(self) -> float:
        """The angle between the line of flight from here and the door's normal: 0 straight through."""
        x, y = self.middle_xy_m
        c = (x * self.normal_xy[0] + y * self.normal_xy[1]) / max(math.hypot(x, y), 1e-9)
        return math.acos(max(-1.0, min(1.0, c)))


def gaps(
    ranges_m: ArrayLike,
    min_jump_m: float,
    max_rays: int,
    known: ArrayLike | None = None,
    reach_m: float | None = None,
) -> list[Gap]:
    """Doors: a run of at most `max_rays` readings that pass `min_jump_m` beyond the wall either side.

    The wall is the line through the two readings either side of the run (the jambs' wall
    points); the readings just outside them must lie on it too (on one side at least: a door
    may end at a corner), or the two are on different walls (a room's corner reads deeper
    than the chord across it). Every reading of the run must cross that line and go on past
    it by `min_jump_m`. Of the runs from one jamb, the shortest with the wall going on past
    both jambs is taken, else the shortest. A door seen at a slant passes this where a
    rise-and-fall of the readings would not: the wall beside it, seen along its length, reads
    as long as the room behind it. Each jamb lies between its wall point and the nearest
    crossing of the run: the doorway's middle is taken halfway between those estimates, each
    halfway between the two; its width, across the line from here to that middle, is the
    wall points' (an upper bound). Clockwise from the nose, by the first jamb. With `known` (per
    reading), a gap any of whose readings or jambs is not a reading of the room (a direction
    hidden behind a robot, filled in) is none; a reading at the sensor's reach (`reach_m`,
    within 5 %; None: unknown, every reading is a wall) saw no wall, and is no jamb; nor is
    one under MIN_JAMB_M.
    """
    r = np.nan_to_num(np.asarray(ranges_m, dtype=float).reshape(-1), nan=0.0, posinf=0.0, neginf=0.0)
    n = len(r)
    if n < 4 or max_rays < 1:
        return []
    angles = reading_angles(n)
    ux, uy = np.cos(angles), -np.sin(angles)  # each reading's unit direction (eq. 2)
    px, py = r * ux, r * uy  # each reading's wall point
    real = r > 0
    if known is not None:
        real &= np.asarray(known, dtype=bool).reshape(-1)
    wall = real & (r >= MIN_JAMB_M)  # may be a jamb
    if reach_m is not None:
        wall &= r < 0.95 * reach_m
    idx = np.arange(n)
    tol = ON_LINE_M + ON_LINE_PER_M * r
    lengths = range(1, min(max_rays, n - 3) + 1)
    ok = np.zeros((len(lengths) + 1, n), dtype=bool)  # ok[L, i]: jambs i and i + L + 1 make a gap
    walled = np.zeros_like(ok)  # ... with the wall going on past both jambs
    crossings: dict[int, np.ndarray] = {}  # per run length, (n, L): how far along each reading it crosses
    for length in lengths:
        j = (idx + length + 1) % n
        run = (idx[:, None] + np.arange(1, length + 1)[None, :]) % n  # (n, L)
        ex, ey = px[j] - px, py[j] - py  # along the wall, from the first jamb to the second
        span = np.maximum(np.hypot(ex, ey), 1e-9)
        denom = ux[run] * ey[:, None] - uy[run] * ex[:, None]
        safe = np.where(np.abs(denom) < 1e-9, np.nan, denom)
        cross_m = (px * ey - py * ex)[:, None] / safe  # where each reading of the run crosses the wall line
        passes = np.all((cross_m > 0) & (r[run] - cross_m >= min_jump_m), axis=1)  # nan: False
        crossings[length] = cross_m
        before, after = (idx - 1) % n, (j + 1) % n
        on_before = wall[before] & (np.abs((px[before] - px) * ey - (py[before] - py) * ex) / span <= tol[before])
        on_after = wall[after] & (np.abs((px[after] - px[j]) * ey - (py[after] - py[j]) * ex) / span <= tol[after])
        ok[length] = wall & wall[j] & real[run].all(axis=1) & passes & (on_before | on_after)
        walled[length] = ok[length] & on_before & on_after
    if not ok.any():
        return []
    in_gap = [False] * n  # a reading already in a gap found (clockwise) is in no other
    found = []
    for i in np.flatnonzero(ok.any(axis=0)).tolist():
        if in_gap[(i + 1) % n]:
            continue
        candidates = []
        for length in lengths:
            if in_gap[(i + length) % n]:
                break
            if ok[length, i]:
                candidates.append(length)
        if not candidates:
            continue
        # The shortest run with the wall going on past both jambs, else the shortest: near a
        # beacon its wall points lie 0.2 m apart, and any line through a jamb passes within
        # ON_LINE_M of its neighbour; a ray through the door that ends on the room's side wall
        # then makes a jamb with it, the wall line turned into the room (floors 13 and 16).
        length = next((k for k in candidates if walled[k, i]), candidates[0])
        through = [(i + k) % n for k in range(1, length + 1)]
        end = (i + length + 1) % n
        wx, wy = px[end] - px[i], py[end] - py[i]
        wall_m = math.hypot(wx, wy)
        t0, t1 = crossings[length][i, 0], crossings[length][i, -1]
        first = np.array([t0 * ux[through[0]], t0 * uy[through[0]]])
        last = np.array([t1 * ux[through[-1]], t1 * uy[through[-1]]])
        a = (np.array([px[i], py[i]]) + first) / 2  # the jambs, as well as the rays can tell
        b = (last + np.array([px[end], py[end]])) / 2
        mid = (a + b) / 2
        near = float(np.hypot(*mid))
        if near < 1e-6:
            continue
        u = mid / near
        normal = np.array([-wy, wx]) / wall_m
        if normal @ mid < 0:
            normal = -normal
        found.append(
            Gap(
                bearing_of(float(mid[0]), float(mid[1])),
                near,
                float(r[through].min()),
                abs(float(wx * u[1] - wy * u[0])),  # between the wall points: an upper bound
                (float(mid[0]), float(mid[1])),
                (float(normal[0]), float(normal[1])),
            )
        )
        for k in through:
            in_gap[k] = True
    return found


def range_towards(ranges_m: ArrayLike, direction_rad: float) -> float:
    """The shortest reading whose own sector overlaps `direction_rad` (the way an explorer would fly)."""
    r = np.asarray(ranges_m, dtype=float).reshape(-1)
    half = math.pi / len(r) * 1.01
    near = angular_distance(reading_angles(len(r)), direction_rad) <= half
    return float(np.nan_to_num(r[near], nan=0.0).min())


def spot_distance_m(
    ranges_m: ArrayLike, direction_rad: float, spacing_m: float, wall_margin_m: float, range_cap_m: float | None
) -> float:
    """How far along `direction_rad` the new beacon should perch.

    `spacing_m`, unless a wall is seen that way: then `wall_margin_m` short of it. A reading
    at the sensor's cap (within 5 %) saw nothing; with the cap unknown every reading counts
    as a wall, the cautious choice.
    """
    r = range_towards(ranges_m, direction_rad)
    if range_cap_m is not None and r >= 0.95 * range_cap_m:
        return spacing_m
    return min(spacing_m, r - wall_margin_m)


NEW_FLOOR_CELL_M = 0.25  # the grid `new_floor_m2` counts on
OPEN_M = 100.0  # `new_floor_m2`: a reading that saw no wall, as a wall point


@functools.lru_cache(maxsize=8)
def _disc(radius_m: float) -> np.ndarray:
    """(K, 2) the centres of the NEW_FLOOR_CELL_M cells within `radius_m` of the origin."""
    k = int(radius_m / NEW_FLOOR_CELL_M)
    x, y = np.meshgrid(*[np.arange(-k, k + 1) * NEW_FLOOR_CELL_M] * 2)
    out = np.stack([x.ravel(), y.ravel()], axis=1)
    out = out[np.hypot(out[:, 0], out[:, 1]) <= radius_m]
    out.flags.writeable = False
    return out


def new_floor_m2(
    ranges_m: ArrayLike,
    spot_xy: tuple[float, float],
    beacons_xy: Sequence[tuple[float, float]],
    radius_m: float,
    reach_m: float | None = None,
) -> float:
    """The floor a beacon at `spot_xy` would add: within `radius_m` of it, in sight of this beacon, farther than `radius_m` from it and from every beacon in `beacons_xy`.

    Ours, beyond the paper. "In sight" is inside the polygon of the readings' wall points
    (a straight wall between two rays lies on its edge): the floor this beacon knows is
    there. A reading at the sensor's reach (`reach_m`, within 5 %, as `spot_distance_m`
    takes it; +inf too) saw no wall: open beyond, its wall point OPEN_M away. A reading of
    0 or NaN (a failed ray) sees nothing either side of it. An estimate, not a bound: what
    lies behind a wall or round a corner is not counted (that is what a door's spot,
    `gaps`, is for), while the edge from a jamb's reading to a far one, and a learned reach
    (the longest reading so far, in a closed room a wall), count some floor behind a wall.
    """
    r = np.nan_to_num(np.asarray(ranges_m, dtype=float).reshape(-1), nan=0.0, posinf=OPEN_M, neginf=0.0)
    n = len(r)
    if n < 3:
        return 0.0
    if reach_m is not None:
        r = np.where(r >= 0.95 * reach_m, OPEN_M, r)
    r = np.minimum(r, OPEN_M)
    p = _disc(radius_m) + np.asarray(spot_xy, dtype=float)[None, :]
    i = np.floor(np.mod(np.arctan2(-p[:, 1], p[:, 0]), TWO_PI) / (TWO_PI / n)).astype(int) % n
    j = (i + 1) % n
    a = reading_angles(n)
    ax, ay = r[i] * np.cos(a[i]), -r[i] * np.sin(a[i])  # the wall points of the readings either side
    bx, by = r[j] * np.cos(a[j]), -r[j] * np.sin(a[j])
    ex, ey = bx - ax, by - ay
    # on this beacon's side of the line between them (a straight wall lies on it)
    beacon_side = ex * -ay - ey * -ax
    inside = ((ex * (p[:, 1] - ay) - ey * (p[:, 0] - ax)) * beacon_side >= 0) & (beacon_side != 0)
    new = inside & (r[i] > 0) & (r[j] > 0) & (np.hypot(p[:, 0], p[:, 1]) > radius_m)
    for qx, qy in beacons_xy:
        new &= np.hypot(p[:, 0] - qx, p[:, 1] - qy) > radius_m
    return float(new.sum()) * NEW_FLOOR_CELL_M**2


def polar_to_xy(range_m: float, bearing_rad: float) -> tuple[float, float]:
    """A horizontal point at `range_m`, `bearing_rad` (clockwise) in the body frame: (r cos α, −r sin α), eq. 2."""
    return range_m * math.cos(bearing_rad), -range_m * math.sin(bearing_rad)


def bearing_of(x_m: float, y_m: float) -> float:
    """Clockwise bearing in [0, 2π) of a body-frame point (x forward, y left)."""
    return wrap_2pi(math.atan2(-y_m, x_m))
