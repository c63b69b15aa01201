"""Loss rates through the whole channel match the configured models within statistical bounds."""

import math

import numpy as np
import pytest

from swarmbed.core import wire
from swarmbed.core.radio_params import Loss, RadioParams
from swarmbed.radio.channel import Channel
from swarmbed.radio.loss import GilbertElliott, make_loss

N_RX = 200  # receivers around one sender, all within range
TICKS = 400


def ring(n: int, radius_m: float = 3.0):
    """Robot 0 in the middle, robots 1..n on a circle around it."""
    a = np.linspace(0, 2 * np.pi, n, endpoint=False)
    xyz = np.r_[[[0.0, 0.0, 1.0]], np.c_[radius_m * np.cos(a), radius_m * np.sin(a), np.ones(n)]]
    return np.arange(n + 1), xyz


def losses(loss: Loss, seed: int = 7, ticks: int = TICKS) -> np.ndarray:
    """(ticks, N_RX) bool: did receiver j miss robot 0's broadcast of tick t?"""
    ids, xyz = ring(N_RX)
    ch = Channel(RadioParams(loss=loss), [], seed)
    missed = np.zeros((ticks, N_RX), dtype=bool)
    for t in range(ticks):
        assert ch.submit(0, wire.Tx(t, wire.Medium.RADIO, wire.BROADCAST, b"hop"), t) is None
        out = ch.deliver(t + 1, ids, xyz)
        got = {p.tick_sent for k in range(1, N_RX + 1) for p in out.get(k, [])}
        assert got <= {t}
        missed[t] = [not out.get(k) for k in range(1, N_RX + 1)]
    assert ch.counters["lost"] == missed.sum()
    assert ch.counters["delivered"] == (~missed).sum()
    return missed


def test_no_loss_model_loses_nothing():
    assert not losses(Loss(), ticks=20).any()


@pytest.mark.parametrize("p", [0.05, 0.3, 0.9])
def test_bernoulli_rate_within_five_sigma(p):
    missed = losses(Loss(model="bernoulli", p=p))
    n = missed.size
    assert abs(missed.sum() - n * p) < 5 * math.sqrt(n * p * (1 - p))


def ge_sigma(loss: Loss, n_links: int, per_link: int) -> float:
    """Standard deviation of the total loss count of independent Gilbert-Elliott links.

    The loss indicators of one link are correlated through the chain: with
    λ = 1 - p_gb - p_bg, their autocovariance at lag k ≥ 1 is (l_b - l_g)² π(1-π) λ^k.
    """
    m, pi = loss.mean_loss, loss.stationary_bad_frac
    lam = 1.0 - loss.p_good_to_bad - loss.p_bad_to_good
    per_packet = m * (1 - m) + 2 * (loss.loss_bad - loss.loss_good) ** 2 * pi * (1 - pi) * lam / (1 - lam)
    return math.sqrt(n_links * per_link * per_packet)


@pytest.mark.parametrize(
    "loss",
    [
        Loss(
            model="gilbert_elliott",
            p_good_to_bad=0.05,
            p_bad_to_good=0.25,
            loss_good=0.02,
            loss_bad=0.9,
        ),
        Loss(
            model="gilbert_elliott",
            p_good_to_bad=0.01,
            p_bad_to_good=0.1,
            loss_good=0.0,
            loss_bad=1.0,
        ),
    ],
)
def test_gilbert_elliott_stationary_rate_within_five_sigma(loss):
    burn_in = 100  # links start good; the chain forgets that within a few 1/(p_gb + p_bg)
    missed = losses(loss)[burn_in:]
    expected = loss.mean_loss * missed.size
    assert abs(missed.sum() - expected) < 5 * ge_sigma(loss, N_RX, len(missed))


def test_gilbert_elliott_losses_come_in_bursts_of_the_configured_mean_length():
    loss = Loss(model="gilbert_elliott", p_good_to_bad=0.02, p_bad_to_good=0.25, loss_good=0.0, loss_bad=1.0)
    missed = losses(loss)
    runs = []
    for col in missed.T:
        edges = np.flatnonzero(np.diff(np.r_[0, col.astype(int), 0]))
        runs += (edges[1::2] - edges[::2]).tolist()
    # burst lengths are geometric with mean 1 / p_bad_to_good = 4; sd of the mean ~ sqrt(12 / n)
    assert abs(np.mean(runs) - 4.0) < 5 * math.sqrt(12.0 / len(runs))
    # and Bernoulli at the same mean rate has far shorter runs
    b = losses(Loss(model="bernoulli", p=loss.mean_loss))
    b_runs = []
    for col in b.T:
        edges = np.flatnonzero(np.diff(np.r_[0, col.astype(int), 0]))
        b_runs += (edges[1::2] - edges[::2]).tolist()
    assert np.mean(b_runs) < 1.2


def test_gilbert_elliott_links_are_independent_chains():
    ge = GilbertElliott(Loss(model="gilbert_elliott", p_good_to_bad=1.0, p_bad_to_good=0.0))
    s, r = np.array([5]), np.array([6, 7])
    ge.step(s, r, np.array([[True, False]]), np.zeros((1, 2)))
    assert ge.is_bad(s, r).tolist() == [[True, False]]  # only the offered link moved
    assert ge.is_bad(np.array([6]), np.array([5])).tolist() == [[False]]  # and 6→5 is its own link


def test_gilbert_elliott_refuses_two_packets_of_one_sender_in_one_block():
    ge = make_loss(Loss(model="gilbert_elliott"))
    with pytest.raises(ValueError, match="distinct"):
        ge.step(np.array([1, 1]), np.array([2]), np.ones((2, 1), dtype=bool), np.zeros((2, 1)))


def test_mean_loss_of_each_model():
    assert Loss(model="bernoulli", p=0.2).mean_loss == 0.2
    ge = Loss(model="gilbert_elliott", p_good_to_bad=0.1, p_bad_to_good=0.3, loss_good=0.1, loss_bad=0.5)
    assert ge.stationary_bad_frac == pytest.approx(0.25)
    assert ge.mean_loss == pytest.approx(0.75 * 0.1 + 0.25 * 0.5)
