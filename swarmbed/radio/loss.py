"""Random loss per link: none, Bernoulli, or Gilbert-Elliott bursts.

A link is one sender to one receiver. `loss_p(senders, receivers)` gives the loss
probability of a packet on each link of a (packets × receivers) block; `step` moves the
per-link state on once a block has been offered. The models hold state only (the
Gilbert-Elliott chain of each link); the uniform draws come from the caller's seeded
generator, so the same seed and the same packets give the same losses.

Gilbert-Elliott (Gilbert 1960, Elliott 1963): each link is good or bad; a packet is lost
with `loss_good` or `loss_bad` by the state it finds, then the state flips with
`p_good_to_bad` or `p_bad_to_good`. Its long-run loss is `Loss.mean_loss`. Links start
in the good state.
"""

from __future__ import annotations

import numpy as np

from swarmbed.core.radio_params import Loss


class NoLoss:
    needs_step_draws = False

    def loss_p(self, senders: np.ndarray, receivers: np.ndarray) -> np.ndarray:
        return np.zeros((len(senders), len(receivers)))

    def step(self, senders: np.ndarray, receivers: np.ndarray, offered: np.ndarray, u: np.ndarray | None) -> None:
        pass


class Bernoulli(NoLoss):
    """Every link loses every packet with the same probability, independently."""

    def __init__(self, p: float):
        self.p = float(p)

    def loss_p(self, senders: np.ndarray, receivers: np.ndarray) -> np.ndarray:
        return np.full((len(senders), len(receivers)), self.p)


class GilbertElliott:
    """One two-state chain per (sender, receiver) link, stepped once per packet offered on it."""

    needs_step_draws = True

    def __init__(self, params: Loss):
        self.params = params
        self._slot: dict[int, int] = {}  # robot id -> row/column of the state matrix
        self._bad = np.zeros((0, 0), dtype=bool)  # _bad[sender slot, receiver slot]

    def _slots(self, ids: np.ndarray) -> np.ndarray:
        for k in ids.tolist():
            if k not in self._slot:
                self._slot[k] = len(self._slot)
        n = len(self._slot)
        if n > len(self._bad):
            grown = np.zeros((max(n, 2 * len(self._bad)),) * 2, dtype=bool)
            grown[: len(self._bad), : len(self._bad)] = self._bad
            self._bad = grown
        return np.fromiter((self._slot[k] for k in ids.tolist()), dtype=np.intp, count=len(ids))

    def is_bad(self, senders: np.ndarray, receivers: np.ndarray) -> np.ndarray:
        """(P, N) state of each link: True where it is bad."""
        s, r = self._slots(np.asarray(senders)), self._slots(np.asarray(receivers))
        return self._bad[np.ix_(s, r)]

    def loss_p(self, senders: np.ndarray, receivers: np.ndarray) -> np.ndarray:
        return np.where(self.is_bad(senders, receivers), self.params.loss_bad, self.params.loss_good)

    def step(self, senders: np.ndarray, receivers: np.ndarray, offered: np.ndarray, u: np.ndarray | None) -> None:
        """Move every offered link on by one packet; u: (P, N) uniforms in [0, 1).

        Senders must be distinct within one call: two packets on the same link in one
        block would both see the state before either, which is not a Markov chain.
        """
        senders = np.asarray(senders)
        if len(np.unique(senders)) != len(senders):
            raise ValueError(
                "GilbertElliott.step: senders must be distinct within one block (split packets into rounds)"
            )
        s, r = self._slots(senders), self._slots(np.asarray(receivers))
        ix = np.ix_(s, r)
        bad = self._bad[ix]
        flip_p = np.where(bad, self.params.p_bad_to_good, self.params.p_good_to_bad)
        flip = offered & (u < flip_p)
        self._bad[ix] = bad ^ flip


def make_loss(params: Loss) -> NoLoss | Bernoulli | GilbertElliott:
    """The loss model a scenario's `[radio.loss]` table names."""
    if params.model == "bernoulli":
        return Bernoulli(params.p)
    if params.model == "gilbert_elliott":
        return GilbertElliott(params)
    return NoLoss()
