"""Hop-count gradients (Sect. III-B, Fig. 4 top) on small graphs, to the exact values."""

from swarmbed.agent.hop_counts import (
    FLAG_BASE,
    FLAG_EDGE,
    FLAG_LEAVING,
    UNKNOWN,
    HopCounts,
    HopPacket,
    downhill,
)
from swarmbed.core.agent_params import SwarmParams

P = SwarmParams(rh_max=8, fwd_max=20, silent_neighbour_s=3.0)
PERIOD_S = 0.2  # hop_period_ticks = 10 at 50 Hz


class Net:
    """Beacons on a graph exchanging hop packets in synchronous rounds (one hop period each)."""

    def __init__(self, edges, base=0, edge_nodes=(), targets=(), params=P):
        self.adj: dict[int, set[int]] = {}
        for a, b in edges:
            self.adj.setdefault(a, set()).add(b)
            self.adj.setdefault(b, set()).add(a)
        self.nodes = {k: HopCounts(k, params, is_base=(k == base)) for k in sorted(self.adj)}
        self.edge_nodes = set(edge_nodes)
        self.targets = set(targets)
        self.silent: set[int] = set()
        self.leaving: set[int] = set()
        self.now_s = 0.0
        self.last = {}

    def round(self):
        self.now_s += PERIOD_S
        out = {}
        for k, h in self.nodes.items():
            out[k] = h.update(
                self.now_s, edge=k in self.edge_nodes, event_source=k in self.targets, leaving=k in self.leaving
            )
        for k, packet in out.items():  # sent at this round, heard before the next one
            if k in self.silent:
                continue
            for j in sorted(self.adj[k]):
                self.nodes[j].hear(packet, self.now_s)
        self.last = out

    def run(self, rounds):
        for _ in range(rounds):
            self.round()
        return self

    def fwd(self):
        return {k: h.fwd for k, h in self.nodes.items()}

    def rev(self):
        return {k: h.rev for k, h in self.nodes.items()}

    def demand(self):
        return {k: h.demand for k, h in self.nodes.items()}


def test_downhill_is_one_more_than_the_smallest_known_count():
    assert downhill([3, UNKNOWN, 2, 7], limit=8) == 3
    assert downhill([UNKNOWN, UNKNOWN], limit=8) == UNKNOWN
    assert downhill([8], limit=8) == UNKNOWN  # 9 passes the limit: propagation stops
    assert downhill([9, 4], limit=8) == 5  # a value past the limit is never used


def test_chain_gradients_are_the_hop_distances():
    net = Net([(0, 1), (1, 2), (2, 3), (3, 4)], edge_nodes=[4]).run(6)
    assert net.fwd() == {0: 1, 1: 2, 2: 3, 3: 4, 4: 5}
    assert net.rev() == {0: 5, 1: 4, 2: 3, 3: 2, 4: 1}
    assert net.demand() == net.rev()
    assert net.last[0].flags & FLAG_BASE and net.last[4].flags & FLAG_EDGE
    assert not net.last[2].flags & (FLAG_BASE | FLAG_EDGE)


def test_chain_needs_one_round_per_hop():
    net = Net([(0, 1), (1, 2), (2, 3), (3, 4)], edge_nodes=[4]).run(3)
    assert net.fwd() == {0: 1, 1: 2, 2: 3, 3: UNKNOWN, 4: UNKNOWN}


def test_tree_takes_the_nearest_edge():
    #        0 (base)
    #       / \
    #      1   2 (edge)
    #     / \
    #    3   4
    #   (edge)
    net = Net([(0, 1), (0, 2), (1, 3), (1, 4)], edge_nodes=[2, 3]).run(6)
    assert net.fwd() == {0: 1, 1: 2, 2: 2, 3: 3, 4: 3}
    assert net.rev() == {0: 2, 1: 2, 2: 1, 3: 1, 4: 3}


def test_ring_goes_both_ways_round():
    ring = [(k, (k + 1) % 6) for k in range(6)]
    net = Net(ring, edge_nodes=[3]).run(8)
    assert net.fwd() == {0: 1, 1: 2, 2: 3, 3: 4, 4: 3, 5: 2}
    assert net.rev() == {0: 4, 1: 3, 2: 2, 3: 1, 4: 2, 5: 3}


def test_without_an_edge_reverse_counts_climb_past_rh_max_and_stop():
    ring = [(k, (k + 1) % 6) for k in range(6)]
    net = Net(ring, edge_nodes=[3]).run(8)
    net.edge_nodes.clear()  # the last empty space is filled
    peaks = []
    for _ in range(40):
        net.round()
        known = [v for v in net.rev().values() if v != UNKNOWN]
        peaks.append(max(known) if known else UNKNOWN)
        assert all(v <= P.rh_max for v in known)
    # They climbed (count to infinity) up to RH_MAX, then every count stopped...
    assert P.rh_max in peaks
    assert set(net.rev().values()) == {UNKNOWN}
    # ...and stays stopped: no count comes back without a source.
    net.run(20)
    assert set(net.rev().values()) == {UNKNOWN}
    assert net.fwd() == {0: 1, 1: 2, 2: 3, 3: 4, 4: 3, 5: 2}  # the forwards gradient is untouched
    # A new edge re-creates the exact gradient.
    net.edge_nodes.add(1)
    net.run(6)
    assert net.rev() == {0: 2, 1: 1, 2: 2, 3: 3, 4: 4, 5: 3}


def test_network_with_no_edge_ever_has_no_reverse_count():
    net = Net([(0, 1), (1, 2), (2, 3)]).run(30)
    assert set(net.rev().values()) == {UNKNOWN} and set(net.demand().values()) == {UNKNOWN}
    assert net.fwd() == {0: 1, 1: 2, 2: 3, 3: 4}


def test_demand_climbs_to_fwd_max_and_stops_too():
    net = Net([(0, 1), (1, 2), (2, 3)], edge_nodes=[3]).run(6)
    net.edge_nodes.clear()
    peaks = []
    for _ in range(3 * P.fwd_max):
        net.round()
        known = [v for v in net.demand().values() if v != UNKNOWN]
        peaks.append(max(known, default=UNKNOWN))
    assert max(peaks) == P.fwd_max and set(net.demand().values()) == {UNKNOWN}


def test_far_edge_beyond_rh_max_leaves_reverse_unknown_but_demand_exact():
    chain = [(k, k + 1) for k in range(12)]  # 0 (base) .. 12 (edge)
    net = Net(chain, edge_nodes=[12]).run(20)
    assert net.demand() == {k: 13 - k for k in range(13)}
    assert net.rev() == {k: (13 - k if 13 - k <= P.rh_max else UNKNOWN) for k in range(13)}


def test_gradients_reform_after_a_neighbour_falls_silent():
    ring = [(k, (k + 1) % 6) for k in range(6)]
    net = Net(ring, edge_nodes=[3]).run(8)
    net.silent.add(1)  # killed: it sends nothing any more
    net.run(int(P.silent_neighbour_s / PERIOD_S) - 1)
    assert net.fwd()[2] == 3  # not forgotten yet: 1's last word still counts
    net.run(12)
    fwd = net.fwd()
    assert 1 not in net.nodes[0].neighbours.by_id and 1 not in net.nodes[2].neighbours.by_id
    assert {k: fwd[k] for k in (0, 2, 3, 4, 5)} == {0: 1, 2: 5, 3: 4, 4: 3, 5: 2}  # the long way round
    assert net.rev()[0] == 4 and net.rev()[2] == 2


def test_a_cut_off_part_stops_counting_forwards():
    net = Net([(0, 1), (1, 2), (2, 3)], edge_nodes=[3]).run(6)
    net.silent.add(0)  # the base is gone
    net.run(int(P.silent_neighbour_s / PERIOD_S) + 2 * P.fwd_max)
    assert net.fwd() == {0: 1, 1: UNKNOWN, 2: UNKNOWN, 3: UNKNOWN}
    assert net.rev() == {0: 4, 1: 3, 2: 2, 3: 1}  # the reverse gradient does not need the base


def test_a_leaving_neighbour_is_dropped_at_once_and_reported():
    net = Net([(0, 1), (1, 2), (2, 3)], edge_nodes=[1]).run(6)
    net.leaving.add(3)
    net.round()
    assert 3 not in net.nodes[2].neighbours.by_id
    assert net.nodes[2].neighbours.drain_departed() == [3]
    net.run(3)
    assert net.nodes[2].neighbours.drain_departed() == []  # reported once, however often it repeats
    # Back as a beacon somewhere else: heard again.
    net.leaving.clear()
    net.round()
    assert 3 in net.nodes[2].neighbours.by_id


def test_only_the_tip_may_leave_and_never_the_base():
    net = Net([(0, 1), (1, 2), (2, 3), (1, 4)]).run(6)
    tips = {k for k, h in net.nodes.items() if h.is_tip()}
    assert tips == {3, 4}
    # The tip gone, its parent becomes the tip: the chain empties from its far end.
    net.leaving.add(3)
    net.run(2)
    assert {k for k, h in net.nodes.items() if h.is_tip() and k not in net.leaving} == {2, 4}


def test_a_neighbour_without_a_forward_count_yet_depends_on_me():
    h = HopCounts(5, P)
    h.hear(HopPacket(4, fwd=3), 0.0)
    h.update(0.0, edge=False)
    assert h.fwd == 4 and h.is_tip()
    h.hear(HopPacket(6, fwd=UNKNOWN), 0.1)  # has just perched next to me
    assert not h.is_tip()


def test_event_gradient_from_a_beacon_that_sees_a_target():
    net = Net([(0, 1), (1, 2), (2, 3), (3, 4)], targets=[3]).run(6)
    assert {k: h.event for k, h in net.nodes.items()} == {0: 4, 1: 3, 2: 2, 3: 1, 4: 2}
    net.targets.clear()  # the target is gone: the event counts climb and stop like any other
    net.run(3 * P.fwd_max)
    assert {h.event for h in net.nodes.values()} == {UNKNOWN}


def test_own_packets_are_ignored():
    h = HopCounts(2, P)
    h.hear(HopPacket(2, fwd=1, rev=1), 0.0)
    assert h.neighbours.by_id == {}


def test_flags_say_what_the_sender_is():
    h = HopCounts(2, P)
    assert h.update(0.0, edge=False, leaving=True).flags == FLAG_LEAVING
    assert h.update(0.0, edge=True).flags == FLAG_EDGE
    assert HopCounts(0, P, is_base=True).update(0.0, edge=False).flags == FLAG_BASE
