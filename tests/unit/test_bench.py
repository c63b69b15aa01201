"""`swarmbed bench`'s own arithmetic and output: sizes, cost per robot-tick, the table and the plot."""

from __future__ import annotations

import pytest

from swarmbed.tools import bench


def test_cost_per_robot_tick_sums_the_agents_and_ignores_unknown_processes():
    cpu_s = {
        "world": 1.0,
        "radio": 0.5,
        "router": 2.0,
        "recorder": 0.25,
        "robot-0": 3.0,
        "robot-17": 1.0,
        "viewer": 9.0,
    }
    per = bench.cost_per_robot_tick(cpu_s, ticks=100, robots=4)  # 400 robot-ticks
    assert per["world"] == pytest.approx(2500.0)
    assert per["agents"] == pytest.approx(10_000.0)
    assert per["router"] == pytest.approx(5000.0)
    assert per["total"] == pytest.approx((1.0 + 0.5 + 2.0 + 0.25 + 4.0) / 400 * 1e6)
    assert set(per) == set(bench.KINDS) | {"total"}


def _row(n: int, rtf: float | None) -> dict:
    per = {k: 10.0 * n for k in bench.KINDS}
    per["total"] = sum(per.values())
    return {
        "robots": n,
        "clock": "lockstep",
        "realtime_factor": rtf,
        "ticks_on_time_frac": 1.0,
        "latency_p50_ms": 1.5,
        "latency_p99_ms": 9.0,
        "cpu_us_per_robot_tick": per,
        "rss_mb_per_agent_mean": 50.0,
        "router_msgs_per_s": 1e4,
        "radio_packets_per_s": 12.0,
        "inprocess_us_per_robot_tick": 100.0,
        "distributed_over_inprocess": 5.0,
        "load_avg": [1.0, 2.5],
    }


def test_the_table_has_a_line_per_size_and_shows_missing_figures_as_dashes():
    text = bench.table([_row(10, 2.0), _row(200, None)])
    lines = text.splitlines()
    assert len(lines) == 3
    assert lines[0].split()[:3] == ["N", "clock", "RTF"]
    assert lines[1].split()[0] == "10" and lines[2].split()[0] == "200"
    assert "—" in lines[2]  # no real-time factor for that size
    assert lines[1].split()[-1] == "2.5"  # the busier of the two load averages


def test_the_plot_is_a_png(tmp_path):
    path = bench.plot([_row(10, 2.0), _row(50, 0.8)], tmp_path / "b.png")
    assert path.read_bytes()[:8] == b"\x89PNG\r\n\x1a\n"


def test_a_sample_missing_processes_of_the_first_does_not_close_the_window():
    from swarmbed.tools.bench import _covers

    first = {"world": 1.0, "robot-0": 0.5}
    assert _covers({"world": 2.0, "robot-0": 0.9, "router": 0.1}, first)
    assert not _covers({}, first)  # every process gone as the run stopped: 50 realtime robots gave 0 CPU
    assert not _covers({"world": 2.0}, first)
