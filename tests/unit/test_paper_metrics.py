"""The Sect. V figures on hand-made trajectories whose values are known."""

import math

import numpy as np
import pytest

from swarmbed.tools import paper_metrics as pm

DT = 0.02


def straight_trial(
    speed_ms=0.5, y_of_x=lambda x: 0.0 * x, z_m=1.0, x0=0.7, x_attach=8.0, wait_s=1.0, target=(8.0, 0.0)
):
    """Landed for wait_s, then flies along x at a constant speed, then perches at x_attach."""
    t_fly = (x_attach - x0) / speed_ms
    n_wait, n_fly = round(wait_s / DT), round(t_fly / DT)
    t = np.arange(n_wait + n_fly + 10) * DT
    x = np.concatenate([np.full(n_wait, x0), x0 + speed_ms * np.arange(n_fly) * DT, np.full(10, x_attach)])
    y = y_of_x(x)
    z = np.concatenate([np.zeros(n_wait), np.full(n_fly, z_m), np.full(10, 1.93)])
    state = np.concatenate([np.zeros(n_wait), np.ones(n_fly), np.full(10, 2)]).astype(int)
    return pm.Trial(t, x, y, z, state, target)


def test_constant_speed_straight_line():
    tr = straight_trial(speed_ms=0.5)
    m = pm.metrics([tr, tr])
    assert m["success_count"] == 2 and m["trials"] == 2
    assert m["segment_time_s"] == pytest.approx(5.0 / 0.5, abs=2 * DT)
    assert m["mean_velocity_ms"] == pytest.approx(0.5, rel=0.01)
    assert m["mean_height_m"] == pytest.approx(1.0 + pm.TRACKED_ABOVE_BASE_M)  # at the prism, as the paper tracked it
    assert m["mean_height_sd_m"] == pytest.approx(0.0)
    assert m["mean_y_m"] == pytest.approx(0.0)
    assert m["total_flight_time_s"] == pytest.approx(7.3 / 0.5, abs=2 * DT)
    assert m["attach_max_error_m"] == pytest.approx(0.0, abs=1e-9)
    assert m["attach_sd_m"] == pytest.approx(0.0, abs=1e-9)


def test_lateral_offset_and_its_sd_in_the_segment_only():
    # y = 0.2 sin(2π x / 5): over x in [1, 6], one full period starting at x = 1 → mean ≈ 0.2 sin… by hand
    def wave(x):
        return 0.2 * np.sin(2 * np.pi * (x - 1.0) / 5.0) * ((x >= 1.0) & (x <= 6.0))

    m = pm.metrics([straight_trial(y_of_x=wave)])
    assert m["mean_y_m"] == pytest.approx(0.0, abs=0.005)
    assert m["mean_y_sd_m"] == pytest.approx(0.2 / math.sqrt(2), rel=0.02)
    assert m["max_abs_y_m"] == pytest.approx(0.2, rel=0.01)


def test_attach_precision():
    a = straight_trial(x_attach=8.3)  # 0.3 m long
    b = straight_trial(x_attach=7.9)  # 0.1 m short
    m = pm.metrics([a, b])
    assert m["attach_max_error_m"] == pytest.approx(0.3, abs=1e-9)
    # two points 0.4 m apart: s.d. (ddof 1) of x = 0.4 / √2, y identical
    assert m["attach_sd_m"] == pytest.approx(0.4 / math.sqrt(2))


def test_travel_distance_counts_take_off_to_attachment_in_3d():
    tr = straight_trial(speed_ms=1.0)
    # 7.3 m along x at 1 m, then up 0.93 m into the ceiling; sampled at 5 Hz the last
    # stretch is cut diagonally, so the length lies between the two
    d = pm.metrics([tr])["travel_distance_m"]
    assert 7.3 + 0.93 - 0.3 < d <= 7.3 + 0.93 + 1e-9
    assert pm.metrics([straight_trial(z_m=1.93)])["travel_distance_m"] == pytest.approx(7.3, abs=0.03)


def test_failures():
    crashed = straight_trial()
    crashed.state[-5:] = pm.CRASHED
    never = straight_trial()
    never.state[never.state == pm.PERCHED] = pm.FLYING
    far = straight_trial(target=(5.0, 0.0))
    assert [pm.succeeded(t) for t in (crashed, never, far)] == [False, False, False]
    assert pm.metrics([crashed, never, far])["success_count"] == 0


def test_rank_sum_by_hand():
    # a = {1, 2, 3} ranks 1, 2, 3 → W = 6; b = {4, 5, 6}
    w, p = pm.rank_sum([1, 2, 3], [4, 5, 6])
    assert w == 6.0
    assert p == pytest.approx(0.1, abs=1e-9)  # exact two-sided: 2 / C(6, 3) = 0.1
    w, p = pm.rank_sum([1, 4, 5], [2, 3, 6])
    assert w == 10.0 and p > 0.5


def test_switch_test_on_identical_perturbations_is_not_significant():
    rng = np.random.default_rng(3)
    trials = []
    for _ in range(15):
        amp = rng.uniform(0.02, 0.1)
        trials.append(straight_trial(y_of_x=lambda x, a=amp: a * np.sin(6 * x)))
    m = pm.metrics(trials)
    assert m["switch_p"] > 0.3  # the same wiggle at 1-2 m and 5-6 m
    assert 15 * 16 / 2 <= m["switch_ranksum"] <= 15 * 46 / 2


def test_compare_bands():
    ours = dict(pm.PAPER)
    ours["mean_y_m"] = 0.06  # within 0.1 m of -0.03
    ours["segment_time_s"] = 7.4 * 1.36  # just outside +35 %
    ours["switch_p"] = 0.04
    rows = {r.name: r for r in pm.compare(ours)}
    assert rows["mean_y_m"].ok
    assert not rows["segment_time_s"].ok
    assert not rows["switch_p"].ok
    assert rows["success_count"].ok
    assert rows["mean_height_m"].ok
    assert "| mean_y_m |" in pm.table_markdown(list(rows.values()))


def test_rank_sum_band_scales_with_the_number_of_trials():
    ours = dict(pm.PAPER, trials=5, success_count=5, switch_ranksum=26.0)  # 5 trials: expected 27.5
    rows = {r.name: r for r in pm.compare(ours)}
    assert rows["switch_ranksum"].paper == pytest.approx(209 * 27.5 / 232.5)
    assert rows["switch_ranksum"].ok
    assert rows["success_count"].ok


def test_rank_sum_of_other_than_the_papers_trials_says_it_is_scaled():
    ours = dict(pm.PAPER, trials=5, success_count=5, switch_ranksum=26.0)
    table = pm.table_markdown(pm.compare(ours))
    assert "| 26 | 24.7 (the paper's 209 of 15 trials, scaled to 5 by n(2n + 1)/2) |" in table
    own = pm.table_markdown(pm.compare(dict(pm.PAPER)))  # the paper's own n: its own value, no note
    assert "| switch_ranksum | 209 | 209 | 136 – 282 | yes |" in own


def test_one_trial_has_no_rank_sum_test_nor_spread_to_compare():
    ours = dict(pm.PAPER, trials=1, success_count=1, attach_sd_m=None, switch_ranksum=None, switch_p=None)
    rows = {r.name: r for r in pm.compare(ours)}  # None where metrics() gives None for one trial
    two = ("attach_sd_m", "switch_ranksum", "switch_p")
    for name in two:
        assert not rows[name].comparable and rows[name].low is None and not rows[name].ok
    assert rows["switch_ranksum"].paper == 209  # not scaled to a meaningless 1.35
    assert all(r.comparable for n, r in rows.items() if n not in two)
    table = pm.table_markdown(list(rows.values()))
    assert "| switch_ranksum | — | 209 (of 15 trials; needs 2 trials or more) |  | n/a |" in table
    assert "| attach_sd_m | — | 0.15 (of 15 trials; needs 2 trials or more) |  | n/a |" in table
    assert "| switch_p | — | 0.34 |  | n/a |" in table
    assert "1.35" not in table
