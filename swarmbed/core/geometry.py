"""Plane geometry shared by the world server (IR occlusion, proximity rays) and the radio
emulator (line of sight, walls crossed): vectorised over many rays and many walls.

Walls are an (W, 4) array of segments x1, y1, x2, y2 in metres. All functions are pure
numpy; none allocates more than (rays × walls).
"""

from __future__ import annotations

from typing import overload

import numpy as np
from numpy.typing import ArrayLike

_EPS = 1e-12


def as_segments(segments: ArrayLike) -> np.ndarray:
    """Any sequence of (x1, y1, x2, y2) as a float (W, 4) array (W may be 0)."""
    arr = np.asarray(segments, dtype=float).reshape(-1, 4)
    return arr


# Up to this many (ray, wall) tests go in one (rays × walls) broadcast; more, one wall at a
# time over all rays: the same arithmetic with far smaller temporaries, several times
# faster for a crowd of robots in range of each other (tens of thousands of lines a tick),
# while for a few rays in a small room a numpy call per wall costs more than its work.
_BROADCAST_TESTS = 16_384


def crossings(p: np.ndarray, q: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """(R, W) bool: does the segment p[r]→q[r] properly cross wall w?

    p, q: (R, 2). Touching an end point counts as crossing, so a ray that grazes a wall's
    corner is occluded (the conservative choice for line of sight).
    """
    p = np.asarray(p, dtype=float).reshape(-1, 2)
    q = np.asarray(q, dtype=float).reshape(-1, 2)
    walls = as_segments(walls)
    if len(walls) == 0 or len(p) == 0:
        return np.zeros((len(p), len(walls)), dtype=bool)
    return _crosses(p[:, 0:1], p[:, 1:2], q[:, 0:1] - p[:, 0:1], q[:, 1:2] - p[:, 1:2], walls.T)


def _crosses(px: np.ndarray, py: np.ndarray, d0: np.ndarray, d1: np.ndarray, wall: np.ndarray) -> np.ndarray:
    """The crossing test of rays from (px, py) along (d0, d1) against walls x1, y1, x2, y2 =
    `wall`, broadcast over whatever shapes they have (one formula for both paths, bit for bit)."""
    x1, y1, x2, y2 = wall
    e0, e1 = x2 - x1, y2 - y1
    ap0, ap1 = x1 - px, y1 - py
    denom = d0 * e1 - d1 * e0
    with np.errstate(divide="ignore", invalid="ignore"):
        t = (ap0 * e1 - ap1 * e0) / denom
        u = (ap0 * d1 - ap1 * d0) / denom
    return (np.abs(denom) >= _EPS) & (t >= 0.0) & (t <= 1.0) & (u >= 0.0) & (u <= 1.0)


def walls_crossed(p: np.ndarray, q: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """(R,) int: how many walls the segment p[r]→q[r] crosses (`crossings`, counted)."""
    p = np.asarray(p, dtype=float).reshape(-1, 2)
    q = np.asarray(q, dtype=float).reshape(-1, 2)
    walls = as_segments(walls)
    if len(p) * len(walls) <= _BROADCAST_TESTS:
        return crossings(p, q, walls).sum(axis=1)
    px, py = p[:, 0], p[:, 1]
    d0, d1 = q[:, 0] - px, q[:, 1] - py
    count = np.zeros(len(p), dtype=int)
    for wall in walls.tolist():
        count += _crosses(px, py, d0, d1, wall)
    return count


def line_of_sight(p: np.ndarray, q: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """(R,) bool: no wall between p[r] and q[r]."""
    return walls_crossed(p, q, walls) == 0


def ray_distances(origins: np.ndarray, angles_rad: np.ndarray, max_range_m: float, walls: np.ndarray) -> np.ndarray:
    """(R,) distance along each ray (world angle, counter-clockwise from +x) to the first wall, capped at max_range_m."""
    origins = np.asarray(origins, dtype=float).reshape(-1, 2)
    angles = np.asarray(angles_rad, dtype=float).reshape(-1)
    out = np.full(len(origins), float(max_range_m))
    if len(walls) == 0 or len(origins) == 0:
        return out
    d = np.stack([np.cos(angles), np.sin(angles)], axis=1)[:, None, :]  # (R,1,2) unit
    a = walls[None, :, 0:2]
    e = (walls[:, 2:4] - walls[:, 0:2])[None, :, :]
    ap = a - origins[:, None, :]
    denom = d[..., 0] * e[..., 1] - d[..., 1] * e[..., 0]
    t_num = ap[..., 0] * e[..., 1] - ap[..., 1] * e[..., 0]
    u_num = ap[..., 0] * d[..., 1] - ap[..., 1] * d[..., 0]
    with np.errstate(divide="ignore", invalid="ignore"):
        t = t_num / denom
        u = u_num / denom
    hit = (np.abs(denom) >= _EPS) & (t >= 0.0) & (u >= 0.0) & (u <= 1.0)
    t = np.where(hit, t, np.inf)
    return np.minimum(out, t.min(axis=1))


def point_segment_distance(points: np.ndarray, walls: np.ndarray) -> np.ndarray:
    """(P, W) distance from each point to each wall segment."""
    points = np.asarray(points, dtype=float).reshape(-1, 2)
    if len(walls) == 0:
        return np.full((len(points), 0), np.inf)
    a = walls[None, :, 0:2]
    e = (walls[:, 2:4] - walls[:, 0:2])[None, :, :]
    ap = points[:, None, :] - a
    ee = np.maximum((e * e).sum(-1), _EPS)
    t = np.clip((ap * e).sum(-1) / ee, 0.0, 1.0)
    closest = a + t[..., None] * e
    return np.linalg.norm(points[:, None, :] - closest, axis=-1)


@overload
def wrap_angle(a: float) -> float: ...
@overload
def wrap_angle(a: np.ndarray) -> np.ndarray: ...
def wrap_angle(a: float | np.ndarray) -> float | np.ndarray:
    """Angle(s) into (-π, π]."""
    return np.pi - np.mod(np.pi - np.asarray(a, dtype=float), 2 * np.pi)
