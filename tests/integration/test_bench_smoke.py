"""CI smoke test: `swarmbed bench --robots 5 --duration 3 --json F` runs real processes and writes every field.

No timing assertion (the machine is shared); only that the run happened, the JSON is
complete and its figures are of the right kind, and the plot was drawn beside it. Also
the newest-frame subscription the agents' control loop (the bench's largest cost) runs on.
"""

from __future__ import annotations

import json
import math
import subprocess
import sys
from pathlib import Path

import pytest

from swarmbed.tools.bench import FIELDS, KINDS

ROOT = Path(__file__).resolve().parents[2]


@pytest.mark.timeout(600)
def test_bench_writes_valid_json_with_every_field(tmp_path):
    out = tmp_path / "bench.json"
    r = subprocess.run(
        [sys.executable, "-m", "swarmbed.cli", "bench", "--robots", "5", "--duration", "3", "--json", str(out)],
        cwd=ROOT,
        capture_output=True,
        text=True,
        timeout=540,
    )
    assert r.returncode == 0, r.stdout[-3000:] + r.stderr[-3000:]
    doc = json.loads(out.read_text())
    assert doc["fields"] == list(FIELDS)
    assert doc["machine"]["cpus"] >= 1 and doc["scenario"] == "hall"
    (row,) = doc["results"]
    missing = [f for f in FIELDS if f not in row]
    assert not missing, missing
    assert row["robots"] == 5 and row["clock"] == "realtime"
    assert row["ticks"] == 150  # 3 s at 50 Hz
    # the CPU figures come from the ticking window, not from start-up
    assert 0 < row["window_ticks"] < row["ticks"]
    per = row["cpu_us_per_robot_tick"]
    assert set(per) == set(KINDS) | {"total"}
    assert all(math.isfinite(v) and v >= 0 for v in per.values())
    assert per["agents"] > 0 and per["world"] > 0 and per["router"] > 0
    assert per["total"] == pytest.approx(sum(per[k] for k in KINDS))
    assert 0.0 <= row["ticks_on_time_frac"] <= 1.0
    assert row["latency_p50_ms"] <= row["latency_p99_ms"]
    assert row["rss_mb_per_agent_mean"] > row["pss_mb_per_agent_mean"] > row["uss_mb_per_agent_mean"] > 0
    assert row["router_msgs_per_s"] > 0 and row["gaps"] == 0 and row["robots_hung"] == 0
    assert row["inprocess_us_per_robot_tick"] > 0
    assert row["distributed_over_inprocess"] == pytest.approx(per["total"] / row["inprocess_us_per_robot_tick"])
    assert len(row["load_avg"]) == 2
    assert out.with_suffix(".png").read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"
    assert "RTF" in r.stdout and "\n        5  realtime" in r.stdout  # the table on the terminal


def test_the_agents_frame_subscription_keeps_the_newest_frame_and_lets_its_reader_go():
    """What the agent's control loop stands on (bus.newest): a backlog collapses to its newest
    frame, and undeclaring wakes a reader blocked in recv() with None (how an agent stops)."""
    import threading

    import zenoh

    from swarmbed.core import bus

    bus.init_log()
    conf = {"mode": "peer", "scouting": bus.no_scouting(), "listen": {"endpoints": []}}
    session = zenoh.open(zenoh.Config.from_json5(json.dumps(conf)))
    try:
        frames = bus.newest(session, "t/robot/1/sense")
        for i in range(5):
            session.put("t/robot/1/sense", bytes([i]))
        assert frames.recv() == bytes([4])
        got: list[bytes | None] = []
        reader = threading.Thread(target=lambda: got.append(frames.recv()))
        reader.start()
        session.put("t/robot/1/sense", b"\x09")
        reader.join(5.0)
        assert got == [b"\x09"]
        reader = threading.Thread(target=lambda: got.append(frames.recv()))
        reader.start()
        frames.undeclare()
        reader.join(5.0)
        assert not reader.is_alive() and got[-1] is None
    finally:
        session.close()
