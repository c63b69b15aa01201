"""The radio throughput benchmark runs and its numbers add up (swarmbed.radio.bench)."""

from swarmbed.radio.bench import bench_radio, hall


def test_hall_places_every_robot_inside_the_outline():
    ids, xyz, walls = hall(50)
    side = walls[1][0]
    assert len(ids) == 50 and (xyz[:, :2] > 0).all() and (xyz[:, :2] < side).all()


def test_bench_counts_what_it_gated_and_delivered():
    r = bench_radio(12, ticks=5, packets_per_robot_tick=2)
    assert r["packets_gated"] == 12 * 5 * 2
    assert 0 < r["packets_delivered"] <= r["links_gated"]
    assert r["counters"]["delivered"] == r["packets_delivered"]
    assert r["counters"]["accepted"] == r["packets_gated"]  # the budget lets the whole load through
    assert r["gated_per_s"] > 0 and r["delivered_per_s"] > 0
