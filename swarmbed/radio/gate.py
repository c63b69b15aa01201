"""The gate: for one packet and every receiver, delivered or the reason it was not.

Two pure functions decide a packet's fate:

- `admit(payload_bytes, medium, params)` when a robot hands the packet to the radio:
  oversized (more than `max_payload_bytes`, the paper's 10-byte packets) or an unknown
  medium never goes on air.
- `gate(...)` when the packet is due, vectorised over (packets × receivers): the inputs
  are the packet (medium, who it is for), the sender's and receivers' states (alive,
  positions reduced to distance and walls crossed by `propagation.link_geometry`), the
  channel's state (blackouts and partitions in force, the loss model's per-link loss
  probability) and the uniform draws, so it holds no state and draws nothing itself.

A link's reason is the first of these that applies, physics first so that a fault is
only blamed for the packets it really cut: not a recipient (self, or a packet addressed
to somebody else: no reason, nothing is counted) → out_of_range → blocked_by_wall →
dead_receiver → blackout → partitioned → lost (random or distance-dependent loss) →
delivered.
"""

from __future__ import annotations

import enum

import numpy as np

from swarmbed.core.radio_params import RadioParams
from swarmbed.core.wire import Medium
from swarmbed.radio import propagation


class Reason(enum.IntEnum):
    """What became of a packet on one link (or, for the packet-level ones, of the whole packet)."""

    DELIVERED = 0
    OUT_OF_RANGE = 1
    BLOCKED_BY_WALL = 2
    DEAD_RECEIVER = 3
    BLACKOUT = 4
    PARTITIONED = 5
    LOST = 6
    # packet-level: decided once per packet, before any receiver is considered
    OVERSIZED = 7
    BAD_MEDIUM = 8
    OVER_BUDGET = 9
    UNKNOWN_SENDER = 10
    UNKNOWN_DEST = 11
    NOT_RECIPIENT = 12  # not a drop: the sender itself, or not the addressee

    @property
    def label(self) -> str:
        """The counter's name: 'out_of_range', 'blocked_by_wall', ..."""
        return self.name.lower()


COUNTED = tuple(r for r in Reason if r is not Reason.NOT_RECIPIENT)
_MEDIA = frozenset(int(m) for m in Medium)
# plain ints for the hot paths: an IntEnum member costs an attribute lookup through the enum machinery
DELIVERED, OUT_OF_RANGE, BLOCKED_BY_WALL, DEAD_RECEIVER, BLACKOUT, PARTITIONED, LOST = (
    int(Reason.DELIVERED),
    int(Reason.OUT_OF_RANGE),
    int(Reason.BLOCKED_BY_WALL),
    int(Reason.DEAD_RECEIVER),
    int(Reason.BLACKOUT),
    int(Reason.PARTITIONED),
    int(Reason.LOST),
)
NOT_RECIPIENT = int(Reason.NOT_RECIPIENT)


def admit(payload_bytes: int, medium: int, params: RadioParams) -> Reason | None:
    """None if the packet may go on air, else why not (oversized or an unknown medium)."""
    if payload_bytes > params.max_payload_bytes:
        return Reason.OVERSIZED
    if medium not in _MEDIA:
        return Reason.BAD_MEDIUM
    return None


def gate(
    *,
    medium: np.ndarray,
    recipient: np.ndarray,
    distance_m: np.ndarray,
    walls_crossed: np.ndarray,
    receiver_alive: np.ndarray,
    blackout: np.ndarray,
    partitioned: np.ndarray,
    loss_p: np.ndarray,
    u: np.ndarray | None,
    params: RadioParams,
) -> np.ndarray:
    """(P, N) int8 `Reason` of each packet on each receiver's link.

    medium (P,): each packet's `Medium`. recipient (P, N): the receiver is one the
    packet is for (everyone but the sender for a broadcast, the addressee otherwise).
    distance_m, walls_crossed (P, N): sender to receiver. receiver_alive (N,).
    blackout, partitioned (P, N): the link is cut by a fault in force. loss_p (P, N):
    the loss model's probability on the link. u (P, N): uniforms in [0, 1) for the loss
    draw; None when no link can be lost (no loss model, no distance loss).
    """
    medium = np.asarray(medium).reshape(-1, 1)
    effective_m = propagation.effective_range_m(medium, walls_crossed, params)
    reach = propagation.reach(medium, distance_m, walls_crossed, params, effective_m)
    # the reasons in reverse order of precedence, each overwriting the ones below it: the
    # same as one select over them in order, without its per-call broadcasting and copies
    out = np.full(reach.shape, DELIVERED, dtype=np.int8)
    if u is not None:
        fade_p = propagation.fade_loss_p(distance_m, effective_m, params.loss.distance_start_frac)
        # one draw for both causes keeps delivery monotone in distance for a fixed draw
        np.copyto(out, LOST, where=u < 1.0 - (1.0 - np.asarray(loss_p)) * (1.0 - fade_p))
    np.copyto(out, PARTITIONED, where=np.asarray(partitioned, dtype=bool))
    np.copyto(out, BLACKOUT, where=np.asarray(blackout, dtype=bool))
    np.copyto(out, DEAD_RECEIVER, where=~np.asarray(receiver_alive, dtype=bool)[None, :])
    np.copyto(out, BLOCKED_BY_WALL, where=reach == propagation.BLOCKED_BY_WALL)
    np.copyto(out, OUT_OF_RANGE, where=reach == propagation.OUT_OF_RANGE)
    np.copyto(out, NOT_RECIPIENT, where=~np.asarray(recipient, dtype=bool))
    return out


def offered(reasons: np.ndarray) -> np.ndarray:
    """Links that got as far as the loss draw (delivered or lost): the ones a loss chain steps on."""
    return (reasons == DELIVERED) | (reasons == LOST)
