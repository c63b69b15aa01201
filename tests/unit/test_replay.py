"""The Rerun replay of a synthetic run: `rerun rrd verify`, read back with Rerun's own reader,
and Rerun's own MCAP import of the same log."""

from __future__ import annotations

import math
import subprocess
import sys
import time
import types
from pathlib import Path

import numpy as np
import pytest
from mcap.reader import make_reader
from rerun.chunk import RrdReader

from swarmbed import cli
from swarmbed.tools import replay

sys.path.insert(0, str(Path(__file__).parent))
from test_recorder_core import synthetic_run  # noqa: E402

RERUN = str(Path(sys.executable).with_name("rerun"))
N, TICKS = 4, 150


@pytest.fixture(scope="module")
def replayed(tmp_path_factory):
    d = tmp_path_factory.mktemp("replay")
    mcap, rrd = d / "run.mcap", d / "run.rrd"
    synthetic_run(mcap, n_robots=N, ticks=TICKS)
    stats = replay.replay(mcap, rrd)
    return mcap, rrd, stats


def _chunks(rrd: Path) -> dict[str, list]:
    out: dict[str, list] = {}
    for ch in RrdReader(rrd).stream():
        out.setdefault(ch.entity_path, []).append(ch)
    return out


def _truth_messages(mcap: Path) -> int:
    with open(mcap, "rb") as f:
        summary = make_reader(f).get_summary()
    cid = next(c.id for c in summary.channels.values() if c.topic == "truth")
    return summary.statistics.channel_message_counts[cid]


def test_rrd_verifies(replayed):
    _, rrd, _ = replayed
    proc = subprocess.run([RERUN, "rrd", "verify", str(rrd)], capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr


def test_rrd_has_every_entity_and_a_pose_per_truth_frame(replayed):
    mcap, rrd, stats = replayed
    chunks = _chunks(rrd)
    expected = {
        "/world/room/walls",
        "/world/room/floor",
        "/world/room/perch_areas",
        "/world/ir_links",
        "/world/beacon_net",
        "/world/radio/delivered",
        "/world/radio/dropped",
        "/events",
        "/run",
    }
    for k in range(N):
        expected |= {
            f"/world/robots/{k}",
            f"/world/robots/{k}/body",
            f"/world/robots/{k}/heading",
            f"/world/robots/{k}/proximity",
            f"/world/trails/{k}",
            f"/plots/altitude/{k}",
            f"/plots/battery/{k}",
            f"/plots/terms/pitch_v/{k}",
        }
    assert expected <= set(chunks)
    n_truth = _truth_messages(mcap)
    assert n_truth == TICKS
    for k in range(N):
        rows = [c for c in chunks[f"/world/robots/{k}"] if not c.is_static]
        assert sum(c.num_rows for c in rows) == n_truth
        rb = rows[0].to_record_batch()
        assert set(rb.schema.names) >= {"tick", "sim_time", "Transform3D:translation", "Transform3D:quaternion"}
        first = rb.column("Transform3D:translation")[0].as_py()[0]
        assert first == pytest.approx((1.0 + k * 0.8 + 0.5 * math.cos(k), 0.5 * math.sin(k), 0.0), abs=1e-5)
    assert stats.pose_frames == N * n_truth


def test_ir_links_join_the_robots_that_see_each_other(replayed):
    _, rrd, _ = replayed
    (chunk,) = [c for c in _chunks(rrd)["/world/ir_links"] if not c.is_static]
    rb = chunk.to_record_batch()
    ticks = rb.column("tick").to_pylist()
    strips = rb.column("LineStrips3D:strips").to_pylist()
    for tick in (0, 77, 149):
        t = tick * 0.02
        pos = [(1.0 + k * 0.8 + 0.5 * math.cos(t + k), 0.5 * math.sin(t + k)) for k in range(N)]
        pairs = sum(1 for i in range(N) for j in range(i + 1, N) if math.dist(pos[i], pos[j]) < 3.0)
        assert len(strips[ticks.index(tick)]) == pairs  # the synthetic IR sensor sees 3 m


def test_role_colour_and_hop_labels_follow_telemetry(replayed):
    _, rrd, _ = replayed
    rows = [c for c in _chunks(rrd)["/world/robots/1/body"] if not c.is_static]
    rb = rows[0].to_record_batch()
    assert rb.column("tick").to_pylist() == [0, 50]  # robot 1 turns beacon at tick 50
    labels = [v[0] for v in rb.column("Cylinders3D:labels").to_pylist()]
    assert labels == [f"1 explorer F1 R{N - 1}", f"1 beacon F1 R{N - 1}"]
    colors = [v[0] for v in rb.column("Cylinders3D:colors").to_pylist()]
    assert colors[0] != colors[1]


def test_rerun_mcap_import_turns_the_poses_into_transforms_and_points(replayed, tmp_path):
    mcap, _, _ = replayed
    out = tmp_path / "converted.rrd"
    proc = subprocess.run(
        [RERUN, "mcap", "convert", str(mcap), "-o", str(out)], capture_output=True, text=True, timeout=120
    )
    assert proc.returncode == 0, proc.stderr
    tf = [c for c in _chunks(out)["/tf"] if not c.is_static]
    assert sum(c.num_rows for c in tf) == N * TICKS  # one Transform3D a robot a truth frame
    rb = tf[0].to_record_batch()
    assert {v[0] for v in rb.column("Transform3D:parent_frame").to_pylist()} == {"world"}
    assert {v[0] for v in rb.column("Transform3D:child_frame").to_pylist()} == {f"robot/{k}" for k in range(N)}
    points = [c for c in _chunks(out)["/robots/points"] if not c.is_static]
    assert sum(c.num_rows for c in points) == TICKS
    first = points[0].to_record_batch().column("Points3D:positions")[0].as_py()
    assert len(first) == N and first[0] == pytest.approx((1.5, 0.0, 0.0), abs=1e-5)  # robot 0 at t = 0
    logs = [c for c in _chunks(out)["/log"] if not c.is_static]
    assert any("TextLog:text" in c.to_record_batch().schema.names for c in logs)


def test_replay_reads_a_log_cut_short(tmp_path):
    full = tmp_path / "full.mcap"
    synthetic_run(full, n_robots=2, ticks=160)
    cut = tmp_path / "cut.mcap"
    cut.write_bytes(full.read_bytes()[: int(full.stat().st_size * 0.7)])
    stats = replay.replay(cut, tmp_path / "cut.rrd")
    assert 0 < stats.pose_frames < 2 * 160 and stats.pose_frames % 100 == 0  # whole seconds only
    proc = subprocess.run([RERUN, "rrd", "verify", str(tmp_path / "cut.rrd")], capture_output=True, timeout=120)
    assert proc.returncode == 0


def test_cli_replay_writes_the_rrd(tmp_path, monkeypatch):
    mcap = tmp_path / "run.mcap"
    synthetic_run(mcap, n_robots=2, ticks=60)
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    assert cli.main(["replay", str(tmp_path)]) == 0  # a run folder: its run.mcap, next to it the .rrd
    assert (tmp_path / "run.rrd").stat().st_size > 0
    assert cli.main(["replay", str(mcap), "-o", str(tmp_path / "x.rrd"), "--every", "5"]) == 0
    assert (tmp_path / "x.rrd").stat().st_size > 0


def test_stream_live_without_a_viewer_does_nothing(tmp_path, monkeypatch):
    from swarmbed.core.scenario import load

    (tmp_path / "scenario.toml").write_text(load("minimal").to_toml())
    rd = types.SimpleNamespace(
        path=tmp_path,
        run="r1",
        scenario=tmp_path / "scenario.toml",
        secret=lambda user: tmp_path / "secrets" / f"{user}.json",
    )
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    t0 = time.monotonic()
    assert replay.stream_live(rd, None, url="rerun+http://127.0.0.1:9/proxy") is None
    assert time.monotonic() - t0 < 5


def test_run_view_without_a_viewer_warns_the_user(tmp_path, monkeypatch, caplog):
    """`swarmbed run --view` with no viewer and no display: a warning (the launcher shows
    warnings and up), naming the viewer's address and the replay to run afterwards."""
    import logging

    from swarmbed.core.scenario import load
    from swarmbed.tools import rundir

    rd = rundir.prepare(load("minimal"), tmp_path / "run")
    monkeypatch.delenv("DISPLAY", raising=False)
    monkeypatch.delenv("WAYLAND_DISPLAY", raising=False)
    caplog.set_level(logging.WARNING)
    url = "rerun+http://127.0.0.1:9/proxy"
    assert replay.stream_live(rd, None, url=url) is None
    (rec,) = [r for r in caplog.records if r.name == "swarmbed.tools.replay"]
    assert rec.levelno == logging.WARNING
    assert "not streaming" in rec.getMessage() and url in rec.getMessage()
    assert f"swarmbed replay {rd.path / 'run.mcap'}" in rec.getMessage()


def test_trails_follow_the_last_seconds(replayed):
    _, rrd, _ = replayed
    (chunk,) = [c for c in _chunks(rrd)["/world/trails/0"] if not c.is_static]
    rb = chunk.to_record_batch()
    ticks = rb.column("tick").to_pylist()
    assert ticks == list(range(0, TICKS, replay.TRAIL_EVERY))
    strip = np.array(rb.column("LineStrips3D:strips")[-1].as_py()[0])
    t = ticks[-1] * 0.02
    assert strip[-1] == pytest.approx((1.0 + 0.5 * math.cos(t), 0.5 * math.sin(t), 0.0), abs=1e-5)
    assert len(strip) == round(replay.TRAIL_S / (replay.TRAIL_EVERY * 0.02))


def test_dropped_packets_mark_the_sender_for_one_tick(replayed):
    _, rrd, _ = replayed
    (chunk,) = [c for c in _chunks(rrd)["/world/radio/dropped"] if not c.is_static]
    rb = chunk.to_record_batch()
    by_tick = dict(zip(rb.column("tick").to_pylist(), rb.column("Points3D:labels").to_pylist(), strict=True))
    assert by_tick[10] == ["range", "range"] and by_tick[11] == []  # senders 0 and 1, cleared next tick
    drops = [t for t in range(TICKS) if t % 25 == 10]  # when the synthetic radio drops
    assert set(by_tick) == set(drops) | {t + 1 for t in drops}


def test_the_live_view_never_waits_on_the_viewer():
    """The Zenoh callbacks only queue: a Rerun call that blocks (a gRPC sink that does not
    drain, which stalled a docker run's router) costs frames, never the callback's time.
    A recording stream that blocks on demand stands in for that sink: a real one cannot be
    made to block at will."""
    import threading

    from swarmbed.core import wire
    from swarmbed.core.scenario import load

    release = threading.Event()

    class StuckRecording:
        def set_time(self, *_a, **_k):
            release.wait(10)

        def log(self, *_a, **_k):
            release.wait(10)

        def flush(self, **_k):
            pass

        def disconnect(self):
            pass

    view = replay.LiveView(StuckRecording(), load("minimal"), wire.Keys("r1"))
    event = wire.Event(1, 0.02, "world", "took_off", [1], {})
    t0 = time.monotonic()
    for _ in range(replay.LiveView.QUEUE + 100):
        view.offer(view.on_event, event)
    assert time.monotonic() - t0 < 1.0  # nothing waited on the stuck viewer
    assert view.dropped >= 99  # the worker holds one, the queue QUEUE; the rest are dropped
    release.set()
    view.close()
