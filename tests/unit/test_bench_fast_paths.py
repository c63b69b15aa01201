"""The fast paths compute exactly what the plain ones do (bit for bit, seeded cases).

Each optimisation that chose a cheaper way to the same numbers is checked here against
the straightforward way, on cases built to hit both sides of every size threshold.
"""

from __future__ import annotations

import numpy as np
import pytest

from swarmbed.core import geometry
from swarmbed.core.geometry import walls_crossed
from swarmbed.core.radio_params import Loss, RadioParams
from swarmbed.core.wire import Medium
from swarmbed.radio.gate import gate


@pytest.mark.parametrize("rays", [3, 40, 2500])  # both sides of the broadcast threshold (rays × walls)
def test_wall_count_matches_the_shared_geometry_on_both_paths(rays, monkeypatch):
    # below the threshold walls_crossed is `crossings` itself: force the wall-at-a-time path
    # for every case, so that the small ones (touching ends, parallel walls) test it too
    threshold = geometry._BROADCAST_TESTS
    monkeypatch.setattr(geometry, "_BROADCAST_TESTS", 0)
    for seed in range(40):
        rng = np.random.default_rng(seed)
        # a coarse grid makes touching end points, collinear and parallel cases common
        grid = rng.integers(0, 6, size=(rays, 4)).astype(float) if seed % 2 else rng.uniform(0, 5, (rays, 4))
        walls = rng.integers(0, 6, size=(int(rng.integers(1, 12)) + (7 if rays == 2500 else 0), 4)).astype(float)
        p, q = grid[:, :2], grid[:, 2:]
        assert (rays * len(walls) <= threshold) == (rays < 2500)
        assert np.array_equal(walls_crossed(p, q, walls), geometry.crossings(p, q, walls).sum(axis=1)), seed


def test_gating_all_rounds_in_one_pass_draws_and_decides_as_round_by_round():
    """With no loss chain to step, the channel gates every packet of a tick at once.

    It relies on a generator handing out the same numbers in one draw as in consecutive
    draws of the same total size; then every link gets the same uniform and the same reason.
    """
    params = RadioParams(loss=Loss(model="bernoulli", p=0.3, distance_start_frac=0.5))
    rng = np.random.default_rng(3)
    n, packets = 12, 30
    rounds = np.sort(rng.integers(0, 4, packets))  # the k-th packet of its sender
    distance = rng.uniform(0.0, 20.0, (packets, n))
    medium = rng.integers(0, 2, packets)
    recipient = rng.random((packets, n)) < 0.9
    common = dict(
        walls_crossed=rng.integers(0, 3, (packets, n)),
        receiver_alive=rng.random(n) < 0.9,
        blackout=rng.random((packets, n)) < 0.1,
        partitioned=rng.random((packets, n)) < 0.1,
        loss_p=np.full((packets, n), 0.3),
        params=params,
    )

    one = np.random.default_rng(7)
    u_once = one.random((packets, n))
    several = np.random.default_rng(7)
    u_rounds = np.concatenate([several.random((int((rounds == k).sum()), n)) for k in range(4)])
    assert np.array_equal(u_once, u_rounds)

    whole = gate(medium=medium, recipient=recipient, distance_m=distance, u=u_once, **common)
    parts = []
    for k in range(4):
        rows = rounds == k
        sub = {
            key: (v[rows] if isinstance(v, np.ndarray) and v.shape[:1] == (packets,) else v)
            for key, v in common.items()
        }
        parts.append(
            gate(medium=medium[rows], recipient=recipient[rows], distance_m=distance[rows], u=u_rounds[rows], **sub)
        )
    assert np.array_equal(whole, np.concatenate(parts))


def test_the_gate_keeps_the_precedence_of_its_reasons():
    """One link per cause, and links where several causes meet: the first cause in order wins."""
    params = RadioParams(radio_range_m=10.0, radio_wall_factor=0.5)
    # receivers: self, out of range, behind a wall, dead, blacked out, partitioned, lost, delivered,
    # and out of range + dead + blacked out (out of range wins), dead + lost (dead wins)
    distance = np.array([[0.0, 12.0, 7.0, 3.0, 3.0, 3.0, 3.0, 3.0, 12.0, 3.0]])
    walls = np.array([[0, 0, 1, 0, 0, 0, 0, 0, 0, 0]])
    alive = np.array([True, True, True, False, True, True, True, True, False, False])
    blackout = np.array([[False, False, False, False, True, False, False, False, True, False]])
    partitioned = np.array([[False, False, False, False, False, True, False, False, False, False]])
    u = np.array([[0.9, 0.9, 0.9, 0.9, 0.9, 0.9, 0.1, 0.9, 0.9, 0.1]])
    reasons = gate(
        medium=np.array([Medium.RADIO]),
        recipient=np.array([[False] + [True] * 9]),
        distance_m=distance,
        walls_crossed=walls,
        receiver_alive=alive,
        blackout=blackout,
        partitioned=partitioned,
        loss_p=np.full((1, 10), 0.5),
        u=u,
        params=params,
    )
    assert reasons.tolist() == [[12, 1, 2, 3, 4, 5, 6, 0, 1, 3]]


def _true_ranges_every_ray(xy, yaw, rays_k, max_range_m, observers, pairs, radius_m):
    """The body part of proximity.true_ranges as it was: every pair against every ray."""
    from swarmbed.world.proximity import body_angles_rad

    obs = np.asarray(observers)
    d = np.full((len(obs), rays_k), float(max_range_m))
    row = np.full(len(xy), -1, dtype=np.intp)
    row[obs] = np.arange(len(obs))
    r_obs = row[pairs[:, 0]]
    keep = r_obs >= 0
    r_obs, src, tgt = r_obs[keep], pairs[keep, 0], pairs[keep, 1]
    wa = yaw[obs][:, None] + body_angles_rad(rays_k)[None, :]
    cw, sw = np.cos(wa)[r_obs], np.sin(wa)[r_obs]
    c = xy[tgt] - xy[src]
    proj = c[:, 0:1] * cw + c[:, 1:2] * sw
    disc = radius_m * radius_m - ((c * c).sum(axis=1)[:, None] - proj * proj)
    half = np.sqrt(np.maximum(disc, 0.0))
    t = np.where((disc >= 0.0) & (proj + half >= 0.0), np.maximum(proj - half, 0.0), np.inf)
    np.minimum.at(d, r_obs, t)
    return d


@pytest.mark.parametrize("rays_k", [1, 3, 8, 32])
def test_proximity_tests_only_the_rays_that_can_hit_and_finds_what_every_ray_finds(rays_k):
    from swarmbed.world.proximity import true_ranges

    for seed in range(60):
        rng = np.random.default_rng(seed)
        n = int(rng.integers(2, 60))
        # a crowd: bodies touching, overlapping (observer inside a body), exactly on a ray's line
        xy = rng.uniform(0.0, 4.0, (n, 2)) if seed % 3 else rng.integers(0, 8, (n, 2)) * 0.25
        yaw = rng.uniform(-np.pi, np.pi, n) if seed % 2 else rng.integers(-4, 5, n) * (np.pi / 4)
        i, j = np.triu_indices(n, 1)
        pairs = np.concatenate([np.stack([i, j], 1), np.stack([j, i], 1)])
        observers = np.flatnonzero(rng.random(n) < 0.8)
        fast = true_ranges(xy, yaw, rays_k, 3.0, np.zeros((0, 4)), observers, xy, pairs, 0.25)
        slow = _true_ranges_every_ray(xy, yaw, rays_k, 3.0, observers, pairs, 0.25)
        assert np.array_equal(fast, slow), seed


def test_occlusion_matches_the_shared_geometry_on_both_paths(monkeypatch):
    from swarmbed.core.geometry import _BROADCAST_TESTS, line_of_sight

    monkeypatch.setattr(geometry, "_BROADCAST_TESTS", 0)  # the wall-at-a-time path for the small cases too
    for lines in (50, 5000):
        for seed in range(30):
            rng = np.random.default_rng(seed)
            grid = rng.integers(0, 6, size=(lines, 4)).astype(float) if seed % 2 else rng.uniform(0, 5, (lines, 4))
            walls = rng.integers(0, 6, size=(int(rng.integers(4, 10)), 4)).astype(float)
            assert (lines * len(walls) > _BROADCAST_TESTS) == (lines == 5000)
            p, q = grid[:, :2], grid[:, 2:]
            assert np.array_equal(line_of_sight(p, q, walls), ~geometry.crossings(p, q, walls).any(axis=1)), seed
