"""Proximity from the IR sensor's self-reflection (eq. 12), and the beacons' distance scanner.

Ray i of K points i·2π/K **clockwise** from the robot's nose (i = 0..K−1), i.e. along
(cos(i2π/K), −sin(i2π/K)) in the body frame, exactly the directions of eq. 12 (the
paper sums i = 1..N; i = N is i = 0). Its range is the distance from the robot's centre
to the first wall or to the body of another robot whose altitude band overlaps this
one's (the reflection travels in the sensor's horizontal plane), capped at the maximum
range, with noise of s.d. sd_m + sd_frac·d. Subtract the airframe radius for clearance.

The scanner (Sect. III-B: 'an increased angular resolution distance scanner') is the
same ray cast with more rays and a longer range.
"""

from __future__ import annotations

import numpy as np

from swarmbed.core.geometry import point_segment_distance, ray_distances


def body_angles_rad(k: int) -> np.ndarray:
    """(K,) ray directions in the body frame, counter-clockwise from the nose: −i·2π/K."""
    return -np.arange(k) * (2.0 * np.pi / k)


def true_ranges(
    xy_m: np.ndarray,
    yaw_rad: np.ndarray,
    rays_k: int,
    max_range_m: float,
    walls: np.ndarray,
    observers: np.ndarray,
    bodies_xy_m: np.ndarray | None = None,
    body_pairs: np.ndarray | None = None,
    body_radius_m: float = 0.0,
) -> np.ndarray:
    """(M, K) noiseless ranges of the robots `observers` (indices into xy_m).

    Other robots' bodies enter through `body_pairs` (Q, 2): (observer index, robot index)
    pairs of circles of `body_radius_m` at `bodies_xy_m` that may be hit (within range and
    in the same altitude band); the caller decides which.
    """
    obs = np.asarray(observers, dtype=np.intp)
    m = len(obs)
    ang = body_angles_rad(rays_k)
    d = np.full((m, rays_k), float(max_range_m))
    if len(walls) and m and m * rays_k * len(walls) <= _EVERY_WALL_TESTS:
        # a few rays: every ray against every wall costs fewer numpy calls than choosing
        # (a wall out of reach is hit, if at all, beyond the cap: the same ranges)
        world_ang = (yaw_rad[obs][:, None] + ang[None, :]).reshape(-1)
        origins = np.repeat(xy_m[obs], rays_k, axis=0)
        d = ray_distances(origins, world_ang, max_range_m, walls).reshape(m, rays_k)
    elif len(walls) and m:
        # only robots with a wall in reach cast rays, and only against the walls in reach of one of them
        reach = point_segment_distance(xy_m[obs], walls) <= max_range_m  # (M, W)
        rows = np.flatnonzero(reach.any(axis=1))
        if len(rows):
            near_walls = walls[reach[rows].any(axis=0)]
            world_ang = (yaw_rad[obs[rows]][:, None] + ang[None, :]).reshape(-1)
            origins = np.repeat(xy_m[obs[rows]], rays_k, axis=0)
            d[rows] = ray_distances(origins, world_ang, max_range_m, near_walls).reshape(len(rows), rays_k)
    if body_pairs is not None and len(body_pairs):
        if bodies_xy_m is None:
            raise ValueError("true_ranges: body_pairs given without bodies_xy_m, the bodies they index")
        row = np.full(len(xy_m), -1, dtype=np.intp)
        row[obs] = np.arange(m)
        r_obs = row[body_pairs[:, 0]]
        valid = r_obs >= 0
        r_obs, src, tgt = r_obs[valid], body_pairs[valid, 0], body_pairs[valid, 1]
        if len(r_obs):
            wa = yaw_rad[obs][:, None] + ang[None, :]  # (M, K) world ray directions
            cos_wa, sin_wa = np.cos(wa), np.sin(wa)
            c = bodies_xy_m[tgt] - xy_m[src]  # (Q, 2) centre of the candidate, from the observer
            cc = (c * c).sum(axis=1)
            # Nearest bodies first: in a crowd they stop every ray, and a farther body can
            # then be skipped, exactly (below).
            if len(c) < _NEAR_FIRST_ABOVE:  # a few bodies: one pass costs fewer numpy calls
                _hit_bodies(d, r_obs, c, cc, yaw_rad[src], cos_wa, sin_wa, body_radius_m)
                return d
            near = cc <= (body_radius_m + _NEAR_FIRST_M) ** 2
            for part in (np.flatnonzero(near), np.flatnonzero(~near)):
                _hit_bodies(d, r_obs[part], c[part], cc[part], yaw_rad[src[part]], cos_wa, sin_wa, body_radius_m)
    return d


# Bodies whose centre lies within this of the body radius are cast against first; in a
# crowd (explorers 0.6-0.7 m apart on the floor) they bound every ray well under it.
_NEAR_FIRST_M = 0.75
_NEAR_FIRST_ABOVE = 2_000  # candidate bodies; below, the second pass saves less than its calls cost
# Below these many (ray, wall) and (ray, body) tests, testing them all is cheaper than
# choosing which can hit: numpy's cost per call, not per element, dominates a small swarm.
_EVERY_WALL_TESTS = 4_096
_EVERY_RAY_TESTS = 2_048


def _hit_bodies(
    d: np.ndarray,
    r_obs: np.ndarray,
    c: np.ndarray,
    cc: np.ndarray,
    yaw_rad: np.ndarray,
    cos_wa: np.ndarray,
    sin_wa: np.ndarray,
    radius_m: float,
) -> None:
    """Lower d (M, K) in place to the first hit of each ray on the bodies at c (Q, 2) from observer row r_obs.

    A body can be hit no nearer than |c| − r along any ray, so a (body, ray) whose current
    range is already at most that is skipped: the minimum is the one testing all of them gives.
    """
    if len(r_obs) == 0:
        return
    nearest = np.sqrt(cc) - radius_m  # no ray meets this body nearer than this (negative: inside it)
    keep = nearest < d.max(axis=1)[r_obs]
    if not keep.all():
        r_obs, c, cc, yaw_rad, nearest = r_obs[keep], c[keep], cc[keep], yaw_rad[keep], nearest[keep]
    rays_k = d.shape[1]
    if len(c) * rays_k <= _EVERY_RAY_TESTS:  # a few bodies: test every ray, fewer numpy calls
        q = np.repeat(np.arange(len(c)), rays_k)
        k = np.tile(np.arange(rays_k), len(c))
    else:
        q, k = _rays_that_may_hit(c, cc, yaw_rad, rays_k, radius_m)
    rq = r_obs[q]
    keep = nearest[q] < d[rq, k]
    q, k, rq = q[keep], k[keep], rq[keep]
    cw, sw = cos_wa[rq, k], sin_wa[rq, k]
    proj = c[q, 0] * cw + c[q, 1] * sw
    disc = radius_m * radius_m - (cc[q] - proj * proj)
    half = np.sqrt(np.maximum(disc, 0.0))
    hit = (disc >= 0.0) & (proj + half >= 0.0)
    t = np.where(hit, np.maximum(proj - half, 0.0), np.inf)  # an observer inside a body sees it at 0
    np.minimum.at(d, (rq, k), t)


# Rays are tested against a body only if they point within its angular half-width (plus
# this margin, in rays, far above any rounding): a superset of the rays that can hit it,
# so the exact test below decides exactly as testing every ray would.
_ANGLE_MARGIN_RAYS = 1e-6


def _rays_that_may_hit(
    c: np.ndarray, cc: np.ndarray, yaw_rad: np.ndarray, rays_k: int, radius_m: float
) -> tuple[np.ndarray, np.ndarray]:
    """(pair index, ray index) of every ray that may meet the circle of `radius_m` at c (Q, 2) from its observer.

    Ray j points at yaw − j·2π/K; a circle at distance |c| > r subtends ±asin(r/|c|) around
    its centre direction, and only a ray inside that window can cross it (one pointing away
    never does). An observer inside a circle (|c| ≤ r) sees it on every ray. With 8 rays
    and robots a metre apart that is one or two rays of eight.
    """
    step = 2.0 * np.pi / rays_k
    inside = cc <= radius_m * radius_m
    with np.errstate(divide="ignore", invalid="ignore"):
        half_w = np.arcsin(np.minimum(1.0, radius_m / np.sqrt(cc)))
    centre = (yaw_rad - np.arctan2(c[:, 1], c[:, 0])) / step  # in rays: ray j points at the centre when j = centre
    lo = np.ceil(centre - half_w / step - _ANGLE_MARGIN_RAYS)
    hi = np.floor(centre + half_w / step + _ANGLE_MARGIN_RAYS)
    count = np.clip(hi - lo + 1.0, 0.0, rays_k).astype(np.intp)
    lo = np.where(inside, 0.0, lo).astype(np.intp)
    count[inside] = rays_k
    q = np.repeat(np.arange(len(cc)), count)
    offset = np.arange(len(q)) - np.repeat(np.cumsum(count) - count, count)
    return q, (lo[q] + offset) % rays_k


def add_noise(d_m: np.ndarray, max_range_m: float, sd_m: float, sd_frac: float, rng: np.random.Generator) -> np.ndarray:
    """Noisy copy of ranges, clipped to [0, max_range_m]."""
    noise = rng.standard_normal(d_m.shape)
    return np.clip(d_m + (sd_m + sd_frac * d_m) * noise, 0.0, max_range_m)
