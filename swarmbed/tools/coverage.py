"""Coverage of the floor by the beacon network, and how square its lattice is.

Coverage is the fraction of the free floor area in line of sight, within
`coverage_radius_m`, of at least one perched beacon: what the beacons can watch. The free
floor is the scenario's `room.free_area` rectangles (their union) or, when it lists none,
the bounding box of the walls; nothing else is subtracted. It is sampled on a grid of
square cells (their centres), so a result is exact up to the cells cut by a circle's or a
shadow's edge: the error shrinks with `cell_m`.

`CoverageMap` holds the grid once and answers per frame; `seen` accumulates the cells
covered at any time so far (the area the swarm has seen, which redeployment grows even
when the number of beacons does not).

`lattice_score` rates a set of beacon positions as a square lattice with the 4-fold bond
orientational order ψ4 = |mean over bonds of exp(4iθ)| (1 for a square grid at any
rotation, near 0 for a hexagonal grid, ≈ 1/√bonds for random points), weighted by how
regular the bond lengths are.

Pure numpy on top of `swarmbed.core.geometry`; ground truth positions only (this is the
experimenter's view, never a robot's).
"""

from __future__ import annotations

import math
from collections.abc import Sequence
from dataclasses import dataclass

import numpy as np

from swarmbed.core import geometry

Rect = tuple[float, float, float, float]


def free_rects(room) -> tuple[Rect, ...]:
    """The rectangles of free floor: `room.free_area`, or the walls' bounding box."""
    return tuple(room.free_area) if room.free_area else (room.bounds,)


def grid_points(rects: Sequence[Rect], cell_m: float) -> np.ndarray:
    """(P, 2) centres of the `cell_m` cells inside the union of `rects` (a cell in two rectangles once)."""
    if cell_m <= 0:
        raise ValueError(f"cell_m = {cell_m}: expected a positive cell size in metres")
    if not rects:
        return np.zeros((0, 2))
    x0 = min(r[0] for r in rects)
    y0 = min(r[1] for r in rects)
    x1 = max(r[2] for r in rects)
    y1 = max(r[3] for r in rects)
    xs = x0 + cell_m * (np.arange(max(1, math.ceil((x1 - x0) / cell_m - 1e-9))) + 0.5)
    ys = y0 + cell_m * (np.arange(max(1, math.ceil((y1 - y0) / cell_m - 1e-9))) + 0.5)
    gx, gy = np.meshgrid(xs, ys, indexing="ij")
    pts = np.stack([gx.ravel(), gy.ravel()], axis=1)
    inside = np.zeros(len(pts), dtype=bool)
    for ax, ay, bx, by in rects:
        inside |= (pts[:, 0] >= ax) & (pts[:, 0] <= bx) & (pts[:, 1] >= ay) & (pts[:, 1] <= by)
    return pts[inside]


def covered(points: np.ndarray, beacons_xy, walls: np.ndarray, radius_m: float) -> np.ndarray:
    """(P,) bool: the point is within `radius_m` of a beacon and no wall lies between them."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    beacons = np.asarray(beacons_xy, dtype=float).reshape(-1, 2)
    out = np.zeros(len(points), dtype=bool)
    for b in beacons:
        near = ~out & (np.hypot(points[:, 0] - b[0], points[:, 1] - b[1]) <= radius_m)
        idx = np.flatnonzero(near)
        if len(idx):
            seen = geometry.line_of_sight(np.broadcast_to(b, (len(idx), 2)), points[idx], walls)
            out[idx[seen]] = True
    return out


class CoverageMap:
    """The free floor of one room on a grid, ready to score beacon layouts frame after frame."""

    def __init__(self, room, radius_m: float, cell_m: float = 0.25):
        self.radius_m = radius_m
        self.cell_m = cell_m
        self.points = grid_points(free_rects(room), cell_m)
        self.walls = geometry.as_segments(room.segments)
        self.seen = np.zeros(len(self.points), dtype=bool)

    @property
    def free_area_m2(self) -> float:
        return len(self.points) * self.cell_m**2

    def covered(self, beacons_xy) -> np.ndarray:
        return covered(self.points, beacons_xy, self.walls, self.radius_m)

    def fraction(self, beacons_xy) -> float:
        """Coverage now: the share of free floor the beacons at `beacons_xy` see."""
        if len(self.points) == 0:
            return 0.0
        return float(self.covered(beacons_xy).mean())

    def update(self, beacons_xy) -> float:
        """Coverage now, also added to `seen`; returns the current fraction."""
        now = self.covered(beacons_xy)
        self.seen |= now
        return float(now.mean()) if len(now) else 0.0

    @property
    def seen_fraction(self) -> float:
        """The share of free floor covered at some time so far."""
        return float(self.seen.mean()) if len(self.seen) else 0.0


def coverage_fraction(room, beacons_xy, radius_m: float, cell_m: float = 0.25) -> float:
    """One-shot coverage of `room` by beacons at `beacons_xy` (see `CoverageMap` for many frames)."""
    return CoverageMap(room, radius_m, cell_m).fraction(beacons_xy)


@dataclass(frozen=True)
class LatticeScore:
    psi4: float  # 4-fold bond orientational order: 1 square, ~0 hexagonal or random
    spacing_m: float  # median nearest-neighbour distance
    spacing_cv: float  # coefficient of variation of the bond lengths
    bonds: int
    score: float  # psi4 * max(0, 1 - spacing_cv): high only for a regular square lattice


def lattice_score(xy, bond_factor: float = 1.2) -> LatticeScore:
    """How square a lattice the points `xy` (N, 2) form.

    Bonds join points closer than `bond_factor` × the median nearest-neighbour distance
    (so a square grid's four sides are bonds and its diagonals, at √2, are not).
    """
    pts = np.asarray(xy, dtype=float).reshape(-1, 2)
    if len(pts) < 3:
        return LatticeScore(0.0, math.nan, math.nan, 0, 0.0)
    diff = pts[None, :, :] - pts[:, None, :]
    dist = np.hypot(diff[..., 0], diff[..., 1])
    np.fill_diagonal(dist, np.inf)
    spacing = float(np.median(dist.min(axis=1)))
    i, j = np.nonzero(np.triu(dist < bond_factor * spacing, k=1))
    if len(i) == 0:
        return LatticeScore(0.0, spacing, math.nan, 0, 0.0)
    theta = np.arctan2(diff[i, j, 1], diff[i, j, 0])
    psi4 = float(np.abs(np.exp(4j * theta).mean()))
    lengths = dist[i, j]
    cv = float(lengths.std() / lengths.mean())
    return LatticeScore(psi4, spacing, cv, len(i), psi4 * max(0.0, 1.0 - cv))
