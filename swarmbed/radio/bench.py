"""Throughput of the radio emulator's core: packets gated and delivered per second of wall time.

A square hall with robots on a 2 m grid at flight height and a few interior walls;
every robot sends `packets_per_robot_tick` packets each tick (a mix of radio and IR
broadcasts and addressed radio packets, 10 bytes each), with Gilbert-Elliott loss and
distance-dependent loss on, so every stage of the gate runs. Only `Channel.submit` and
`Channel.deliver` are timed: no bus, no encoding.

    python -m swarmbed.radio.bench            # 10, 100, 500 robots
"""

from __future__ import annotations

import math
import time
from typing import Any

import numpy as np

from swarmbed.core import wire
from swarmbed.core.radio_params import Loss, RadioParams
from swarmbed.radio.channel import Channel

SPACING_M = 2.0
FLIGHT_Z_M = 1.0


def hall(n_robots: int) -> tuple[np.ndarray, np.ndarray, list[tuple[float, float, float, float]]]:
    """(ids, xyz, walls) of a square hall holding n robots on a grid, with an outline and two inner walls."""
    cols = max(1, math.ceil(math.sqrt(n_robots)))
    side_m = cols * SPACING_M
    k = np.arange(n_robots)
    xyz = np.stack(
        [
            (k % cols + 0.5) * SPACING_M,
            (k // cols + 0.5) * SPACING_M,
            np.full(n_robots, FLIGHT_Z_M),
        ],
        axis=1,
    )
    walls = [
        (0.0, 0.0, side_m, 0.0),
        (side_m, 0.0, side_m, side_m),
        (side_m, side_m, 0.0, side_m),
        (0.0, side_m, 0.0, 0.0),
        # inner walls with doorways: some links cross one wall, some two
        (side_m / 3 + 0.1, 0.0, side_m / 3 + 0.1, 0.7 * side_m),
        (2 * side_m / 3 + 0.1, 0.3 * side_m, 2 * side_m / 3 + 0.1, side_m),
    ]
    return k.astype(np.int64), xyz, walls


def bench_radio(n_robots: int, ticks: int, packets_per_robot_tick: int, seed: int = 1) -> dict[str, Any]:
    """Run `ticks` lockstep ticks of the channel and time them; rates are per second of wall time."""
    params = RadioParams(
        budget_pps=max(50.0, 50.0 * packets_per_robot_tick),
        loss=Loss(
            model="gilbert_elliott",
            p_good_to_bad=0.02,
            p_bad_to_good=0.3,
            loss_bad=0.8,
            distance_start_frac=0.8,
        ),
    )
    ids, xyz, walls = hall(n_robots)
    channel = Channel(params, walls, seed, robot_ids=ids.tolist())
    rng = np.random.default_rng(seed)
    media = (wire.Medium.RADIO, wire.Medium.IR)
    payload = bytes(params.max_payload_bytes)
    submitted = delivered = 0
    submit_s = deliver_s = 0.0
    channel.deliver(0, ids, xyz)
    for tick in range(ticks):
        # senders drawn before the clock starts: the bench times the channel, not the generator
        dests = np.where(
            rng.random((n_robots, packets_per_robot_tick)) < 0.2,
            rng.integers(0, n_robots, (n_robots, packets_per_robot_tick)),
            wire.BROADCAST,
        )
        txs = [
            (int(s), wire.Tx(tick, media[(s + i) % 2], int(dests[s, i]), payload))
            for s in range(n_robots)
            for i in range(packets_per_robot_tick)
        ]
        t0 = time.perf_counter()
        for sender, tx in txs:
            channel.submit(sender, tx, tick)
        t1 = time.perf_counter()
        out = channel.deliver(tick + 1, ids, xyz)
        t2 = time.perf_counter()
        submit_s += t1 - t0
        deliver_s += t2 - t1
        submitted += len(txs)
        delivered += sum(len(v) for v in out.values())
        channel.drain_drops()
    total_s = submit_s + deliver_s
    return {
        "n_robots": n_robots,
        "ticks": ticks,
        "packets_per_robot_tick": packets_per_robot_tick,
        "packets_gated": submitted,
        "packets_delivered": delivered,
        "links_gated": submitted * max(0, n_robots - 1),
        "wall_s": total_s,
        "gated_per_s": submitted / total_s,
        "delivered_per_s": delivered / total_s,
        "links_per_s": submitted * max(0, n_robots - 1) / total_s,
        "ms_per_tick": 1000.0 * total_s / ticks,
        "realtime_factor": ticks * 0.02 / total_s,  # > 1: faster than the 50 Hz wall clock
        "submit_share": submit_s / total_s,
        "counters": dict(channel.counters),
    }


def main() -> None:
    print(
        f"{'robots':>6} {'pkt/robot/tick':>14} {'gated/s':>10} {'delivered/s':>12} {'links/s':>11} {'ms/tick':>8} {'x realtime':>10}"
    )
    for n, ticks in ((10, 500), (100, 100), (500, 20)):
        for k in (1, 4):
            r = bench_radio(n, ticks, k)
            print(
                f"{n:>6} {k:>14} {r['gated_per_s']:>10.0f} {r['delivered_per_s']:>12.0f} "
                f"{r['links_per_s']:>11.3g} {r['ms_per_tick']:>8.2f} {r['realtime_factor']:>10.2f}"
            )


if __name__ == "__main__":
    main()
