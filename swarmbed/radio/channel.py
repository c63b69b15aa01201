"""The channel: the radio emulator's whole state, which the process shell only wires.

One tick of the channel, in lockstep:

1. `submit(sender, tx, n)` for every packet robot `sender` sent during tick n (the
   sender id comes from the key it arrived on, never from the payload). A packet that
   is oversized or on an unknown medium is dropped at once. Each robot has a send
   budget of `budget_pps` (a token bucket refilled every tick, holding at most one
   tick's worth or one packet, whichever is more): within the budget the packet goes on
   air at tick n; over it, it waits in the robot's queue of `queue_packets` and goes
   out at the first tick with credit; with the queue full it is dropped as over_budget.
   Only `deliver` moves the channel's clock: n is taken between the channel's tick and
   the one after, so a late packet goes out now and a claimed future tick stalls nobody.
2. When the tick closes, every packet that went on air at tick n gets its delivery
   tick, n + `latency_ticks` + a jitter drawn uniformly from ±`jitter_ticks` (never
   before n + 1), in a fixed order (sender, sequence) so that arrival order on the bus
   does not change the draws.
3. `deliver(n + 1, ids, xyz, alive)` gates every packet due, with the positions of the
   current truth (`gate.gate`, vectorised over packets × receivers) and returns each
   receiver's packets: receivers by id, packets by (tick sent, sender, sequence).

Faults (`blackout`, `partition`) are windows of delivery ticks [start, end): a packet
due at tick t is cut if the window holds t. `counters` count links (one packet to one
receiver) for link reasons and packets for packet-level ones; `drain_drops` hands the
recent drops to the event log: every packet-level drop (receiver -1), every drop of an
addressed packet, and the drops of a broadcast that a fault or the loss caused
(blackout, partitioned, lost). A broadcast not reaching robots out of range or behind
walls is the medium's reach, counted but not logged.

The same seed and the same packets give the same deliveries.
"""

from __future__ import annotations

import collections
from collections.abc import Iterable, Sequence
from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from swarmbed.core import geometry, wire
from swarmbed.core.radio_params import RadioParams
from swarmbed.core.scenario import TICK_S
from swarmbed.radio import propagation
from swarmbed.radio.gate import (
    BLACKOUT,
    COUNTED,
    DELIVERED,
    LOST,
    PARTITIONED,
    Reason,
    admit,
    gate,
    offered,
)
from swarmbed.radio.loss import make_loss

_CREDIT_EPS = 1e-9  # budget_pps × tick_s is rarely exact in binary
_BLOCK_PACKETS = 256  # packets gated at once: bounds the (packets × receivers) temporaries
_LABELS = tuple(r.label for r in Reason)  # by code: the hot path logs thousands of drops a tick
_COUNTED = tuple((int(r), r.label) for r in COUNTED)


@dataclass(frozen=True, slots=True)
class _Packet:
    tick_sent: int
    sender: int
    seq: int
    medium: int
    dest: int
    payload: bytes

    @property
    def order(self) -> tuple[int, int, int]:
        return (self.tick_sent, self.sender, self.seq)


@dataclass(frozen=True)
class _Window:
    start_tick: int
    end_tick: int | None

    def holds(self, tick: int) -> bool:
        return self.start_tick <= tick and (self.end_tick is None or tick < self.end_tick)


@dataclass(frozen=True)
class _Blackout(_Window):
    robots: frozenset[int] | None
    area_m: tuple[float, float, float, float] | None


@dataclass(frozen=True)
class _Partition(_Window):
    group_of: dict[int, int]  # robot id -> group; robots in no group share one more


class Channel:
    """Packets in from robots, gated packets out to robots, one tick at a time."""

    def __init__(
        self,
        params: RadioParams,
        segments: ArrayLike,
        seed: int,
        *,
        robot_ids: Iterable[int] | None = None,
        tick_s: float = TICK_S,
        drop_log_max: int = 100_000,
    ) -> None:
        self.params = params
        self.walls = geometry.as_segments(segments)
        self.robot_ids = None if robot_ids is None else frozenset(int(k) for k in robot_ids)
        self.drop_log_max = drop_log_max
        loss_seq, jitter_seq = np.random.SeedSequence(seed).spawn(2)
        self._rng_loss = np.random.default_rng(loss_seq)
        self._rng_jitter = np.random.default_rng(jitter_seq)
        self._loss = make_loss(params.loss)
        self._draw_loss = params.loss.model != "none" or params.loss.distance_start_frac < 1.0
        self._credit_per_tick = params.budget_pps * tick_s
        self._credit_max = max(1.0, self._credit_per_tick)

        self._now: int | None = None  # the latest tick the channel has seen
        self._seq: dict[int, int] = collections.defaultdict(int)
        self._credit: dict[int, tuple[float, int]] = {}  # robot -> (credit, tick it was last brought up to)
        self._queues: dict[int, collections.deque[_Packet]] = {}
        self._on_air: dict[int, list[_Packet]] = collections.defaultdict(list)  # tick released -> no delivery tick yet
        self._due: dict[int, list[_Packet]] = collections.defaultdict(list)  # delivery tick -> packets
        self._blackouts: list[_Blackout] = []
        self._partitions: list[_Partition] = []
        self._drops: list[tuple[int, int, int, str]] = []

        self.counters: dict[str, int] = {r.label: 0 for r in COUNTED}
        self.counters["accepted"] = 0  # packets that went on air
        self.counters["drops_unlogged"] = 0  # drops past drop_log_max since the last drain

    # -- faults ---------------------------------------------------------------------

    def blackout(
        self, robots: Iterable[int] | None, area_m: Sequence[float] | None, start_tick: int, end_tick: int | None
    ) -> None:
        """Nothing sent or heard by `robots`, or by anyone inside `area_m` (x_min, y_min,
        x_max, y_max), during delivery ticks [start_tick, end_tick); both None: everyone."""
        _check_window("blackout", start_tick, end_tick)
        box = None
        if area_m is not None:
            area = tuple(float(v) for v in area_m)
            if len(area) != 4 or area[0] > area[2] or area[1] > area[3]:
                raise ValueError(f"blackout area_m = {area}: expected (x_min, y_min, x_max, y_max) with min <= max")
            box = (area[0], area[1], area[2], area[3])
        members = None if robots is None else frozenset(int(k) for k in robots)
        self._blackouts.append(_Blackout(start_tick, end_tick, members, box))

    def partition(self, groups: Iterable[Iterable[int]], start_tick: int, end_tick: int | None) -> None:
        """Robots in different groups cannot hear each other during delivery ticks
        [start_tick, end_tick); robots in no group form one more group together."""
        _check_window("partition", start_tick, end_tick)
        group_of: dict[int, int] = {}
        for g, members in enumerate(groups):
            for k in members:
                if int(k) in group_of:
                    raise ValueError(f"partition: robot {k} is in two groups; give each robot one group")
                group_of[int(k)] = g
        self._partitions.append(_Partition(start_tick, end_tick, group_of))

    # -- packets in -----------------------------------------------------------------

    def submit(self, sender: int, tx: wire.Tx, tick: int) -> str | None:
        """Hand robot `sender`'s packet of tick `tick` to the radio: None if it went on air
        or waits in the queue, else the reason it was dropped."""
        if self._now is None:
            self._now = tick
        # only deliver() moves the clock: a late packet goes out now, and a claim of a
        # future tick (the tick is the sender's word) cannot stall everyone's packets
        tick = min(max(tick, self._now), self._now + 1)
        if self.robot_ids is not None and sender not in self.robot_ids:
            return self._drop(tick, sender, -1, Reason.UNKNOWN_SENDER)
        reason = admit(len(tx.payload), tx.medium, self.params)
        if reason is not None:
            return self._drop(tick, sender, -1, reason)
        queue = self._queues.setdefault(sender, collections.deque())
        if not queue and self._take_credit(sender, tick):
            self._go_on_air(self._packet(sender, tx, tick), tick)
            return None
        if len(queue) < self.params.queue_packets:
            queue.append(self._packet(sender, tx, tick))
            return None
        return self._drop(tick, sender, -1, Reason.OVER_BUDGET)

    def _packet(self, sender: int, tx: wire.Tx, tick: int) -> _Packet:
        seq = self._seq[sender]
        self._seq[sender] = seq + 1
        return _Packet(tick, sender, seq, int(tx.medium), int(tx.dest), bytes(tx.payload))

    def _take_credit(self, sender: int, tick: int) -> bool:
        credit, last = self._credit.get(sender, (self._credit_max, tick))
        credit = min(self._credit_max, credit + self._credit_per_tick * max(0, tick - last))
        ok = credit >= 1.0 - _CREDIT_EPS
        self._credit[sender] = (credit - 1.0 if ok else credit, max(last, tick))
        return ok

    def _go_on_air(self, packet: _Packet, tick: int) -> None:
        self._on_air[tick].append(packet)
        self.counters["accepted"] += 1

    def _advance(self, tick: int) -> None:
        """Bring the clock to `tick`, letting queued packets out at every tick on the way."""
        if self._now is None:
            self._now = tick
            return
        for t in range(self._now + 1, tick + 1):
            waiting = sorted(k for k, q in self._queues.items() if q)
            if not waiting:
                break  # credit accrues lazily; nothing else happens on an empty tick
            for k in waiting:
                queue = self._queues[k]
                while queue and self._take_credit(k, t):
                    self._go_on_air(queue.popleft(), t)
        self._now = max(self._now, tick)

    def _schedule(self, before_tick: int) -> None:
        """Give every packet that went on air before `before_tick` its delivery tick."""
        p = self.params
        for released in sorted(t for t in self._on_air if t < before_tick):
            packets = sorted(self._on_air.pop(released), key=lambda q: (q.sender, q.seq))
            if p.jitter_ticks:
                jitter = self._rng_jitter.integers(-p.jitter_ticks, p.jitter_ticks + 1, size=len(packets))
            else:
                jitter = np.zeros(len(packets), dtype=int)
            for packet, j in zip(packets, jitter.tolist(), strict=True):
                self._due[max(released + 1, released + p.latency_ticks + j)].append(packet)

    # -- packets out ----------------------------------------------------------------

    def deliver(
        self, tick: int, ids: ArrayLike, xyz: ArrayLike, alive: set[int] | None = None
    ) -> dict[int, list[wire.RxPacket]]:
        """Every packet due by `tick`, gated with the positions `xyz` (N, 3) of robots `ids`
        (N,) now; `alive`: the robots that can still hear (None: all of them)."""
        self._advance(tick)
        self._schedule(before_tick=tick)
        packets: list[_Packet] = []
        for t in sorted(t for t in self._due if t <= tick):
            packets += self._due.pop(t)
        if not packets:
            return {}
        packets.sort(key=lambda q: q.order)

        ids = np.asarray(ids, dtype=np.int64).reshape(-1)
        xyz = np.asarray(xyz, dtype=float).reshape(-1, 3)
        if len(ids) != len(xyz):
            raise ValueError(f"deliver: {len(ids)} ids but {len(xyz)} positions; pass one (x, y, z) per id")
        order = np.argsort(ids, kind="stable")
        ids, xyz = ids[order], xyz[order]
        index = {k: i for i, k in enumerate(ids.tolist())}
        receiver_alive = np.ones(len(ids), dtype=bool) if alive is None else np.isin(ids, list(alive))

        live: list[_Packet] = []
        for q in packets:
            if q.sender not in index:
                self._drop(tick, q.sender, -1, Reason.UNKNOWN_SENDER)
            elif q.dest != wire.BROADCAST and q.dest not in index:
                self._drop(tick, q.sender, q.dest, Reason.UNKNOWN_DEST)
            else:
                live.append(q)
        if not live:
            return {}
        reasons = self._gate_all(tick, live, ids, xyz, index, receiver_alive)
        self._count_and_log(tick, live, reasons, ids, index)

        # row-major nonzero of (receivers × packets): grouped by receiver, packets in order
        receiver, packet = np.nonzero((reasons == DELIVERED).T)
        rx = [wire.RxPacket(q.sender, q.medium, q.dest, q.tick_sent, q.payload) for q in live]
        heard = [rx[p] for p in packet.tolist()]  # one RxPacket shared by all who hear it
        first = np.flatnonzero(np.r_[True, receiver[1:] != receiver[:-1]]) if len(receiver) else receiver
        bounds = np.r_[first, len(receiver)].tolist()
        return {int(ids[receiver[a]]): heard[a:b] for a, b in zip(bounds[:-1], bounds[1:], strict=True)}

    def _gate_all(
        self,
        tick: int,
        live: list[_Packet],
        ids: np.ndarray,
        xyz: np.ndarray,
        index: dict[int, int],
        receiver_alive: np.ndarray,
    ) -> np.ndarray:
        """(P, N) reasons of the live packets, in rounds of distinct senders (a loss chain steps once per packet)."""
        p = self.params
        sender_ix = np.fromiter((index[q.sender] for q in live), dtype=np.intp, count=len(live))
        medium = np.fromiter((q.medium for q in live), dtype=np.int64, count=len(live))
        dest_ix = np.fromiter(
            (-1 if q.dest == wire.BROADCAST else index[q.dest] for q in live),
            dtype=np.intp,
            count=len(live),
        )
        senders, row_of = np.unique(sender_ix, return_inverse=True)
        wall_reach_m = max(
            p.ir_range_m if (medium == wire.Medium.IR).any() else -1.0,
            p.radio_range_m if p.radio_wall_factor < 1.0 and (medium == wire.Medium.RADIO).any() else -1.0,
        )
        distance_m, walls_crossed = propagation.link_geometry(xyz, senders, self.walls, wall_reach_m)
        blacked = self._blacked_out(tick, ids, xyz)
        labels = [self._labels(part, ids) for part in self._partitions if part.holds(tick)]

        rank = np.zeros(len(live), dtype=np.intp)  # the k-th packet of its sender in this batch
        seen: dict[int, int] = collections.defaultdict(int)
        for i, s in enumerate(sender_ix.tolist()):
            rank[i] = seen[s]
            seen[s] += 1

        n = len(ids)
        columns = np.arange(n)
        reasons = np.empty((len(live), n), dtype=np.int8)
        if self._loss.needs_step_draws:
            rounds = [np.flatnonzero(rank == k) for k in range(int(rank.max()) + 1)]
        else:
            # no loss chain to step between rounds: all rounds in one pass, in round order,
            # so the loss draws come out of the generator exactly as round by round
            rounds = [np.argsort(rank, kind="stable")]
        for in_round in rounds:
            for lo in range(0, len(in_round), _BLOCK_PACKETS):
                rows = in_round[lo : lo + _BLOCK_PACKETS]
                s_ix, d_ix = sender_ix[rows], dest_ix[rows]
                recipient = np.where(
                    (d_ix < 0)[:, None],
                    columns[None, :] != s_ix[:, None],
                    columns[None, :] == d_ix[:, None],
                )
                shape = recipient.shape
                cut_blackout = np.broadcast_to(blacked[s_ix][:, None] | blacked[None, :], shape)
                cut_partition = np.zeros(shape, dtype=bool)
                for label in labels:
                    cut_partition |= label[s_ix][:, None] != label[None, :]
                sender_ids = ids[s_ix]
                reasons[rows] = r = gate(
                    medium=medium[rows],
                    recipient=recipient,
                    distance_m=distance_m[row_of[rows]],
                    walls_crossed=walls_crossed[row_of[rows]],
                    receiver_alive=receiver_alive,
                    blackout=cut_blackout,
                    partitioned=cut_partition,
                    loss_p=self._loss.loss_p(sender_ids, ids),
                    u=self._rng_loss.random(shape) if self._draw_loss else None,
                    params=p,
                )
                if self._loss.needs_step_draws:
                    self._loss.step(sender_ids, ids, offered(r), self._rng_loss.random(shape))
        return reasons

    def _blacked_out(self, tick: int, ids: np.ndarray, xyz: np.ndarray) -> np.ndarray:
        """(N,) robots whose radio is out at `tick`."""
        out = np.zeros(len(ids), dtype=bool)
        for b in self._blackouts:
            if not b.holds(tick):
                continue
            if b.robots is None and b.area_m is None:
                out[:] = True
            if b.robots is not None:
                out |= np.isin(ids, list(b.robots))
            if b.area_m is not None:
                x0, y0, x1, y1 = b.area_m
                out |= (xyz[:, 0] >= x0) & (xyz[:, 0] <= x1) & (xyz[:, 1] >= y0) & (xyz[:, 1] <= y1)
        return out

    @staticmethod
    def _labels(part: _Partition, ids: np.ndarray) -> np.ndarray:
        rest = max(part.group_of.values(), default=-1) + 1
        return np.fromiter((part.group_of.get(k, rest) for k in ids.tolist()), dtype=np.int64, count=len(ids))

    def _count_and_log(
        self, tick: int, live: list[_Packet], reasons: np.ndarray, ids: np.ndarray, index: dict[int, int]
    ) -> None:
        counts = np.bincount(reasons.ravel(), minlength=len(Reason)).tolist()
        for code, label in _COUNTED:
            if counts[code]:
                self.counters[label] += counts[code]
        dest_col = np.fromiter(
            (-1 if q.dest == wire.BROADCAST else index[q.dest] for q in live),
            dtype=np.intp,
            count=len(live),
        )
        addressed = np.flatnonzero(dest_col >= 0)
        logged = np.zeros(reasons.shape, dtype=bool)
        logged[addressed, dest_col[addressed]] = reasons[addressed, dest_col[addressed]] != DELIVERED
        broadcast = dest_col < 0
        b = reasons[broadcast]
        logged[broadcast] = (b == BLACKOUT) | (b == PARTITIONED) | (b == LOST)
        rows, cols = np.nonzero(logged)
        if not len(rows):
            return
        room = max(0, self.drop_log_max - len(self._drops))
        self.counters["drops_unlogged"] += max(0, len(rows) - room)
        rows, cols = rows[:room], cols[:room]
        senders = [q.sender for q in live]
        self._drops += [
            (tick, senders[p], k, _LABELS[r])
            for p, k, r in zip(rows.tolist(), ids[cols].tolist(), reasons[rows, cols].tolist(), strict=True)
        ]

    def _drop(self, tick: int, sender: int, receiver: int, reason: Reason, count: bool = True) -> str:
        if count:
            self.counters[reason.label] += 1
        if len(self._drops) < self.drop_log_max:
            self._drops.append((tick, sender, receiver, reason.label))
        else:
            self.counters["drops_unlogged"] += 1
        return reason.label

    def drain_drops(self) -> list[tuple[int, int, int, str]]:
        """(tick, sender, receiver or -1, reason) of every logged drop since the last call."""
        out, self._drops = self._drops, []
        return out

    @property
    def in_flight(self) -> int:
        """Packets accepted but not yet delivered (queued, on air, or due)."""
        return (
            sum(len(q) for q in self._queues.values())
            + sum(len(v) for v in self._on_air.values())
            + sum(len(v) for v in self._due.values())
        )


def _check_window(what: str, start_tick: int, end_tick: int | None) -> None:
    if end_tick is not None and end_tick <= start_tick:
        raise ValueError(f"{what}: end_tick {end_tick} must be after start_tick {start_tick} (or None: for ever)")
