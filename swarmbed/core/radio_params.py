"""Parameters of the radio emulator: media ranges, packet size, loss, latency, budget.

Pure data with defaults and units in the names; a scenario's `[radio]` table overrides
any of them. The paper gives the 10-byte packets (Sect. II) and that hop counts travel
through the IR sensor (Sect. IV); the ranges, the budget and the loss defaults are ours.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Literal


def _check_prob(table: str, name: str, value: float) -> None:
    if not 0.0 <= value <= 1.0:
        raise ValueError(f"{table}.{name} = {value}: expected a probability between 0 and 1")


@dataclass(frozen=True)
class Loss:
    """Random loss on each link (one packet to one receiver), on top of the range gate.

    `bernoulli`: every link loses a packet with probability `p`, independently.
    `gilbert_elliott`: every (sender, receiver) link is a two-state Markov chain that
    steps once per packet offered on it; it loses with `loss_good` in the good state and
    `loss_bad` in the bad one, so losses come in bursts (mean burst 1 / p_bad_to_good).
    Distance-dependent loss applies to both: none up to `distance_start_frac` of the
    effective range, then rising linearly to certain loss at the effective range.
    """

    model: Literal["none", "bernoulli", "gilbert_elliott"] = "none"
    p: float = 0.0  # bernoulli loss probability
    p_good_to_bad: float = 0.01  # Gilbert-Elliott transition probabilities per packet
    p_bad_to_good: float = 0.3
    loss_good: float = 0.0
    loss_bad: float = 0.8
    distance_start_frac: float = 1.0  # extra loss grows linearly from this fraction of the range to 1 at the range

    def __post_init__(self) -> None:
        for name in (
            "p",
            "p_good_to_bad",
            "p_bad_to_good",
            "loss_good",
            "loss_bad",
            "distance_start_frac",
        ):
            _check_prob("radio.loss", name, getattr(self, name))
        if self.model == "gilbert_elliott" and self.p_good_to_bad + self.p_bad_to_good == 0.0:
            raise ValueError(
                "radio.loss: p_good_to_bad and p_bad_to_good are both 0, so the chain never moves; "
                "set at least one above 0 or use model = 'bernoulli'"
            )

    @property
    def stationary_bad_frac(self) -> float:
        """Gilbert-Elliott: share of packets that find the link in the bad state, in the long run."""
        total = self.p_good_to_bad + self.p_bad_to_good
        return self.p_good_to_bad / total if total > 0 else 0.0

    @property
    def mean_loss(self) -> float:
        """Long-run loss rate of the model alone (no distance loss)."""
        if self.model == "bernoulli":
            return self.p
        if self.model == "gilbert_elliott":
            bad = self.stationary_bad_frac
            return (1.0 - bad) * self.loss_good + bad * self.loss_bad
        return 0.0


@dataclass(frozen=True)
class RadioParams:
    max_payload_bytes: int = 10  # the paper's 10-byte packets
    radio_range_m: float = 15.0  # 2.4 GHz low-power indoor
    radio_wall_factor: float = (
        0.5  # each wall crossed multiplies the radio range by this (1: walls do nothing, 0: walls stop it)
    )
    ir_range_m: float = 7.0  # IR messages: line of sight, as the IR sensor sees
    latency_ticks: int = 1  # lockstep: sent at n, delivered at n + latency
    jitter_ticks: int = 0  # delivery at n + latency + U{-jitter..jitter}, never before n + 1
    budget_pps: float = 500.0  # per-robot send budget, packets per second (10 per 20 ms tick)
    queue_packets: int = 8  # packets over the budget wait here; beyond it they are dropped as over_budget
    loss: Loss = field(default_factory=Loss)

    def __post_init__(self) -> None:
        if self.latency_ticks < 1:
            raise ValueError("latency_ticks must be at least 1 (packets of tick n arrive at n + 1 or later)")
        if self.jitter_ticks < 0:
            raise ValueError(f"jitter_ticks = {self.jitter_ticks}: expected 0 or more")
        if self.max_payload_bytes < 0:
            raise ValueError(f"max_payload_bytes = {self.max_payload_bytes}: expected 0 or more (the paper's is 10)")
        for name in ("radio_range_m", "ir_range_m"):
            if not getattr(self, name) > 0.0:
                raise ValueError(f"{name} = {getattr(self, name)}: expected a range above 0 m")
        _check_prob("radio", "radio_wall_factor", self.radio_wall_factor)
        if not self.budget_pps > 0.0:
            raise ValueError(f"budget_pps = {self.budget_pps}: expected above 0 packets per second")
        if self.queue_packets < 0:
            raise ValueError(f"queue_packets = {self.queue_packets}: expected 0 or more")
