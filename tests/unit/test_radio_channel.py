"""The stateful channel: timing, budget, faults, addressing, determinism (swarmbed.radio.channel)."""

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from swarmbed.core import wire
from swarmbed.core.radio_params import Loss, RadioParams
from swarmbed.radio.channel import Channel

RADIO, IR, ALL = wire.Medium.RADIO, wire.Medium.IR, wire.BROADCAST


def tx(dest=ALL, medium=RADIO, payload=b"x", tick=0):
    return wire.Tx(tick, medium, dest, payload)


def line(n: int, spacing_m: float = 2.0):
    """Robots 0..n-1 on the x axis at flight height."""
    return np.arange(n), np.c_[np.arange(n) * spacing_m, np.zeros(n), np.ones(n)]


def run(ch, ids, xyz, sends, ticks, alive=None):
    """Lockstep: deliver at t, then submit what `sends[t]` lists; {tick: deliveries} and the submit results."""
    got, results = {}, []
    for t in range(ticks):
        got[t] = ch.deliver(t, ids, xyz, alive)
        for sender, packet in sends.get(t, []):
            results.append(ch.submit(sender, packet, t))
    return got, results


def heard(got, k):
    """[(delivery tick, sender, payload)] robot k heard."""
    return [(t, p.sender_id, p.payload) for t, out in sorted(got.items()) for p in out.get(k, [])]


# -- timing and ordering ---------------------------------------------------------------


def test_packets_of_tick_n_arrive_at_n_plus_latency():
    ids, xyz = line(2)
    for latency in (1, 3):
        ch = Channel(RadioParams(latency_ticks=latency), [], 1)
        got, _ = run(ch, ids, xyz, {2: [(0, tx(payload=b"a"))]}, 10)
        assert heard(got, 1) == [(2 + latency, 0, b"a")]
        assert got[2 + latency][1][0].tick_sent == 2


def test_jitter_spreads_arrivals_but_never_before_the_next_tick():
    ids, xyz = line(2)
    ch = Channel(RadioParams(latency_ticks=1, jitter_ticks=2), [], 3)
    sends = {t: [(0, tx(payload=bytes([t])))] for t in range(200)}
    got, _ = run(ch, ids, xyz, sends, 210)
    delays = [t - payload[0] for t, _, payload in heard(got, 1)]  # the payload holds the tick sent
    assert len(delays) == 200
    assert min(delays) == 1 and max(delays) == 3  # 1 + U{-2..2}, clamped to at least 1
    assert set(delays) == {1, 2, 3}


def test_each_receiver_gets_its_packets_in_tick_sender_sequence_order():
    ids, xyz = line(4, 1.0)
    ch = Channel(RadioParams(latency_ticks=2, jitter_ticks=1), [], 5)
    sends = {t: [(s, tx(payload=bytes([s, t, i]))) for s in (3, 0, 2) for i in range(2)] for t in range(30)}
    got, _ = run(ch, ids, xyz, sends, 40)
    for out in got.values():
        assert list(out) == sorted(out)
        for packets in out.values():
            keys = [(p.tick_sent, p.sender_id, p.payload[2]) for p in packets]
            assert keys == sorted(keys)


def test_receivers_hear_the_id_of_the_key_never_themselves_and_addressed_packets_only_reach_their_addressee():
    ids, xyz = line(4, 1.0)
    ch = Channel(RadioParams(), [], 1)
    got, _ = run(ch, ids, xyz, {0: [(2, tx()), (1, tx(dest=3, payload=b"to3"))]}, 3)
    out = got[1]
    assert sorted(out) == [0, 1, 3]  # everyone but 2 hears 2's broadcast; 3 also hears 1's packet
    assert [p.sender_id for p in out[0]] == [2]
    assert [(p.sender_id, p.payload) for p in out[3]] == [(1, b"to3"), (2, b"x")]
    assert all(p.sender_id != k for k, ps in out.items() for p in ps)


def test_a_claimed_future_or_past_tick_cannot_move_the_clock():
    ids, xyz = line(3)
    ch = Channel(RadioParams(), [], 1)
    ch.deliver(5, ids, xyz)
    assert ch.submit(0, tx(payload=b"future"), 10**9) is None
    assert ch.submit(1, tx(payload=b"past"), 2) is None
    assert ch.submit(2, tx(payload=b"now"), 5) is None
    first = ch.deliver(6, ids, xyz)
    assert [p.payload for p in first[0]] == [b"past", b"now"]
    assert [p.tick_sent for p in first[0]] == [5, 5]
    assert [p.payload for p in ch.deliver(7, ids, xyz)[1]] == [b"future"]  # sent at 6 at the latest


# -- size gate ---------------------------------------------------------------------------


@given(st.integers(0, 40))
@settings(max_examples=30, deadline=None)
def test_payloads_over_ten_bytes_never_arrive(n):
    ids, xyz = line(2)
    ch = Channel(RadioParams(), [], 1)
    got, results = run(ch, ids, xyz, {0: [(0, tx(payload=bytes(n)))]}, 3)
    assert results == [None if n <= 10 else "oversized"]
    assert len(heard(got, 1)) == (1 if n <= 10 else 0)
    assert ch.counters["oversized"] == (n > 10)


def test_eleven_bytes_are_dropped_and_logged_ten_arrive():
    ids, xyz = line(2)
    ch = Channel(RadioParams(), [], 1)
    got, results = run(ch, ids, xyz, {0: [(0, tx(payload=bytes(11))), (0, tx(payload=bytes(10)))]}, 3)
    assert results == ["oversized", None]
    assert heard(got, 1) == [(1, 0, bytes(10))]
    assert ch.drain_drops() == [(0, 0, -1, "oversized")]
    assert ch.drain_drops() == []


# -- media and walls ----------------------------------------------------------------------


def test_a_wall_blocks_ir_and_halves_the_radio_range():
    ids = np.arange(3)
    xyz = np.array([[0.0, 0.0, 1.0], [2.0, 0.0, 1.0], [9.0, 0.0, 1.0]])
    wall = [(1.0, -5.0, 1.0, 5.0)]  # between 0 and everyone else
    ch = Channel(RadioParams(radio_range_m=15.0, radio_wall_factor=0.5, ir_range_m=7.0), wall, 1)
    got, _ = run(ch, ids, xyz, {0: [(0, tx(medium=IR)), (0, tx(medium=RADIO))]}, 2)
    assert [p.medium for p in got[1][1]] == [RADIO]  # 2 m through a wall: radio yes, IR no
    assert 2 not in got[1]  # 9 m through a wall: radio's range is 7.5 m there
    assert ch.counters["blocked_by_wall"] == 2  # IR to 1, radio to 2
    assert ch.counters["out_of_range"] == 1  # IR to 2: beyond 7 m, walls or not
    free = Channel(RadioParams(), [], 1)
    got, _ = run(free, ids, xyz, {0: [(0, tx(medium=IR))]}, 2)
    assert sorted(got[1]) == [1]  # without the wall IR reaches 2 m, not 9 m
    assert free.counters["out_of_range"] == 1


def gated_deliveries(d_m, walls_x, seed, loss):
    """Which of 30 packets a receiver d_m away from robot 0 gets, walls at the given x."""
    ids = np.arange(2)
    xyz = np.array([[0.0, 0.0, 1.0], [d_m, 0.0, 1.0]])
    walls = [(x, -5.0, x, 5.0) for x in walls_x]
    ch = Channel(RadioParams(loss=loss), walls, seed)
    got, _ = run(ch, ids, xyz, {t: [(0, tx(payload=bytes([t])))] for t in range(30)}, 32)
    return {p for _, _, p in heard(got, 1)}


@given(
    d1=st.floats(0.1, 20.0),
    d2=st.floats(0.1, 20.0),
    seed=st.integers(0, 2**32),
    loss=st.sampled_from(
        [
            Loss(model="bernoulli", p=0.3, distance_start_frac=0.2),
            Loss(
                model="gilbert_elliott",
                p_good_to_bad=0.1,
                p_bad_to_good=0.3,
                distance_start_frac=0.5,
            ),
            Loss(distance_start_frac=0.0),
        ]
    ),
)
@settings(max_examples=25, deadline=None)
def test_delivery_never_increases_with_distance_or_walls(d1, d2, seed, loss):
    near, far = sorted((d1, d2))
    at_near = gated_deliveries(near, [], seed, loss)
    assert gated_deliveries(far, [], seed, loss) <= at_near
    assert gated_deliveries(near, [near / 2], seed, loss) <= at_near
    assert gated_deliveries(near, [near / 3, 2 * near / 3], seed, loss) <= gated_deliveries(
        near, [near / 2], seed, loss
    )


# -- budget and queue ---------------------------------------------------------------------


def test_over_the_budget_packets_wait_in_the_queue_then_are_dropped():
    ids, xyz = line(2)
    ch = Channel(RadioParams(budget_pps=50.0, queue_packets=2), [], 1)  # one packet per 20 ms tick
    got, results = run(ch, ids, xyz, {0: [(0, tx(payload=bytes([i]))) for i in range(5)]}, 6)
    assert results == [None, None, None, "over_budget", "over_budget"]
    assert heard(got, 1) == [(1, 0, b"\x00"), (2, 0, b"\x01"), (3, 0, b"\x02")]
    assert all(p.tick_sent == 0 for out in got.values() for p in out.get(1, []))
    assert ch.counters["over_budget"] == 2 and ch.counters["accepted"] == 3
    assert ch.drain_drops() == [(0, 0, -1, "over_budget")] * 2


def test_budget_is_per_robot_and_refills_at_the_configured_rate():
    ids, xyz = line(3)
    ch = Channel(RadioParams(budget_pps=25.0, queue_packets=0), [], 1)  # one packet every other tick
    sends = {t: [(0, tx(dest=2)), (1, tx(dest=2))] for t in range(10)}
    got, results = run(ch, ids, xyz, sends, 12)
    assert results == [None, None, "over_budget", "over_budget"] * 5
    assert [t for t, s, _ in heard(got, 2) if s == 0] == [1, 3, 5, 7, 9]


def test_a_full_tick_of_budget_goes_out_at_once_and_the_queue_follows_next_tick():
    ids, xyz = line(2)
    ch = Channel(RadioParams(budget_pps=500.0, queue_packets=8), [], 1)  # 10 per tick
    got, results = run(ch, ids, xyz, {0: [(0, tx(payload=bytes([i]))) for i in range(20)]}, 4)
    assert results == [None] * 18 + ["over_budget"] * 2
    assert [len(got[t].get(1, [])) for t in range(4)] == [0, 10, 8, 0]


def test_a_queue_empties_even_when_ticks_are_skipped():
    ids, xyz = line(2)
    ch = Channel(RadioParams(budget_pps=50.0, queue_packets=4), [], 1)
    ch.deliver(0, ids, xyz)
    for i in range(4):
        ch.submit(0, tx(payload=bytes([i])), 0)
    out = ch.deliver(10, ids, xyz)  # realtime: the process fell behind by nine ticks
    assert [p.payload for p in out[1]] == [bytes([i]) for i in range(4)]
    assert ch.in_flight == 0


# -- faults ------------------------------------------------------------------------------


def test_robot_blackout_window_is_respected_at_its_edges():
    ids, xyz = line(3)
    ch = Channel(RadioParams(), [], 1)
    ch.blackout([1], None, start_tick=5, end_tick=8)
    sends = {t: [(0, tx(payload=bytes([t]))), (1, tx(payload=bytes([100 + t])))] for t in range(12)}
    got, _ = run(ch, ids, xyz, sends, 13)
    assert [t for t, s, _ in heard(got, 1)] == [
        1,
        2,
        3,
        4,
        8,
        9,
        10,
        11,
        12,
    ]  # hears nothing due at 5, 6, 7
    assert [t for t, s, _ in heard(got, 2) if s == 1] == [
        1,
        2,
        3,
        4,
        8,
        9,
        10,
        11,
        12,
    ]  # and is heard by nobody
    assert [t for t, s, _ in heard(got, 2) if s == 0] == list(range(1, 13))  # others unaffected
    assert ch.counters["blackout"] == 3 * 3  # 0→1, 1→0, 1→2 at three ticks


def test_area_blackout_cuts_whoever_is_inside_and_ends_never_when_open():
    ids, xyz = line(3, 5.0)  # at x = 0, 5, 10
    ch = Channel(RadioParams(), [], 1)
    ch.blackout(None, (4.0, -1.0, 6.0, 1.0), start_tick=3, end_tick=None)
    sends = {t: [(0, tx()), (1, tx())] for t in range(10)}
    got, _ = run(ch, ids, xyz, sends, 11)
    assert [t for t, s, _ in heard(got, 1)] == [1, 2]
    assert [t for t, s, _ in heard(got, 2) if s == 1] == [1, 2]
    assert [t for t, s, _ in heard(got, 2) if s == 0] == list(range(1, 11))


def test_blackout_of_everyone():
    ids, xyz = line(3)
    ch = Channel(RadioParams(), [], 1)
    ch.blackout(None, None, 0, None)
    got, _ = run(ch, ids, xyz, {0: [(0, tx()), (2, tx(dest=1))]}, 3)
    assert not any(got.values())
    assert ch.counters["blackout"] == 3


@given(groups=st.lists(st.integers(0, 2), min_size=8, max_size=8), seed=st.integers(0, 99))
@settings(max_examples=30, deadline=None)
def test_a_partition_is_total_and_cuts_nothing_else(groups, seed):
    ids, xyz = line(8, 0.5)
    listed = [[k for k in range(8) if groups[k] == g] for g in (0, 1)]  # group 2: not named, the rest
    ch = Channel(RadioParams(), [], seed)
    ch.partition(listed, start_tick=0, end_tick=None)
    sends = {t: [(k, tx()) for k in range(8)] + [(k, tx(dest=(k + 3) % 8)) for k in range(8)] for t in range(3)}
    got, _ = run(ch, ids, xyz, sends, 4)
    cross = 0
    for r in range(8):
        senders = {s for _, s, _ in heard(got, r)}
        same = {s for s in range(8) if groups[s] == groups[r] and s != r}
        assert senders == same
        cross += sum(groups[s] != groups[r] for s in range(8)) + (groups[(r + 5) % 8] != groups[r])
    assert ch.counters["partitioned"] == 3 * cross


def test_partition_window_edges_and_overlapping_partitions():
    ids, xyz = line(3)
    ch = Channel(RadioParams(), [], 1)
    ch.partition([[0], [1, 2]], start_tick=4, end_tick=6)
    ch.partition([[0, 1], [2]], start_tick=5, end_tick=7)
    sends = {t: [(0, tx()), (1, tx())] for t in range(9)}
    got, _ = run(ch, ids, xyz, sends, 10)
    assert [t for t, s, _ in heard(got, 1) if s == 0] == [1, 2, 3, 6, 7, 8, 9]
    assert [t for t, s, _ in heard(got, 2) if s == 1] == [1, 2, 3, 4, 7, 8, 9]
    assert [t for t, s, _ in heard(got, 0) if s == 1] == [1, 2, 3, 6, 7, 8, 9]


def test_fault_arguments_are_checked():
    ch = Channel(RadioParams(), [], 1)
    with pytest.raises(ValueError, match="end_tick"):
        ch.blackout([1], None, 5, 5)
    with pytest.raises(ValueError, match="x_min"):
        ch.blackout(None, (3.0, 0.0, 1.0, 1.0), 0, None)
    with pytest.raises(ValueError, match="two groups"):
        ch.partition([[1, 2], [2]], 0, None)


# -- who may send and receive --------------------------------------------------------------


def test_unknown_senders_are_dropped_at_submit_or_at_delivery():
    ids, xyz = line(2)
    known = Channel(RadioParams(), [], 1, robot_ids=[0, 1])
    assert known.submit(7, tx(), 0) == "unknown_sender"
    unlisted = Channel(RadioParams(), [], 1)
    got, results = run(unlisted, ids, xyz, {0: [(7, tx())]}, 2)  # accepted, but 7 has no position in the truth
    assert results == [None] and not got[1]
    assert unlisted.counters["unknown_sender"] == 1
    assert unlisted.drain_drops() == [(1, 7, -1, "unknown_sender")]


def test_dead_receivers_and_unknown_addressees():
    ids, xyz = line(3)
    ch = Channel(RadioParams(), [], 1)
    got, _ = run(ch, ids, xyz, {0: [(0, tx()), (0, tx(dest=2)), (0, tx(dest=9))]}, 2, alive={0, 1})
    assert sorted(got[1]) == [1]
    assert ch.counters["dead_receiver"] == 2 and ch.counters["unknown_dest"] == 1
    assert sorted(ch.drain_drops()) == [(1, 0, 2, "dead_receiver"), (1, 0, 9, "unknown_dest")]


def test_drop_log_is_bounded_but_counters_stay_exact():
    ids, xyz = line(2)
    ch = Channel(RadioParams(max_payload_bytes=1), [], 1, drop_log_max=3)
    run(ch, ids, xyz, {0: [(0, tx(payload=b"big"))] * 5}, 1)
    assert ch.counters["oversized"] == 5 and ch.counters["drops_unlogged"] == 2
    assert len(ch.drain_drops()) == 3


# -- determinism ---------------------------------------------------------------------------


def noisy_run(seed, order_seed=None):
    """30 ticks of 12 robots sending broadcasts and addressed packets through loss and jitter."""
    ids, xyz = line(12, 1.5)
    params = RadioParams(
        jitter_ticks=2,
        latency_ticks=2,
        budget_pps=100.0,
        queue_packets=2,
        loss=Loss(
            model="gilbert_elliott",
            p_good_to_bad=0.2,
            p_bad_to_good=0.3,
            loss_good=0.1,
            distance_start_frac=0.5,
        ),
    )
    ch = Channel(params, [(8.0, -1.0, 8.0, 1.0)], seed)
    shuffle = None if order_seed is None else np.random.default_rng(order_seed)
    deliveries = []
    for t in range(30):
        out = ch.deliver(t, ids, xyz)
        deliveries.append({k: [(p.sender_id, p.tick_sent, p.medium, p.payload) for p in v] for k, v in out.items()})
        per_sender = [
            [(k, tx(dest=(k + i) % 12 if i else ALL, medium=i % 2, payload=bytes([k, t, i]))) for i in range(3)]
            for k in range(12)
        ]
        if shuffle is not None:  # bus arrival order: senders interleaved at random, each sender's order kept
            queue = [list(p) for p in per_sender]
            sends = []
            while any(queue):
                k = shuffle.choice([i for i, q in enumerate(queue) if q])
                sends.append(queue[k].pop(0))
        else:
            sends = [s for p in per_sender for s in p]
        for sender, packet in sends:
            ch.submit(sender, packet, t)
    return deliveries, dict(ch.counters)


def test_same_seed_same_deliveries_another_seed_different_ones():
    a, b, c = noisy_run(11), noisy_run(11), noisy_run(12)
    assert a == b
    assert a[0] != c[0]
    assert a[1]["lost"] > 0 and a[1]["over_budget"] > 0  # the run exercised loss and the budget


@given(order_seed=st.integers(0, 2**32))
@settings(max_examples=10, deadline=None)
def test_arrival_order_on_the_bus_does_not_change_the_deliveries(order_seed):
    assert noisy_run(11, order_seed) == noisy_run(11)
