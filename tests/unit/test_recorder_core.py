"""The recorder core without Zenoh: a synthetic lockstep run in, an MCAP file out, read back.

The synthetic run (`synthetic_run`) is what a lockstep run publishes, tick by tick:
clock, sense, cmd, tx, barrier, radio tick, rx, telemetry, truth, events. It is read back
both by `mcap_read.read_run` and by the plain `mcap` reader with the protobuf decoder,
the independent check that other tools can read the log.
"""

from __future__ import annotations

import io
import json
import math
import os
import subprocess
import sys
from collections import Counter
from pathlib import Path

import jsonschema
import numpy as np
import pytest
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from mcap.reader import make_reader
from mcap_protobuf.decoder import DecoderFactory

from swarmbed.core import mcap_schemas as ms
from swarmbed.core import wire
from swarmbed.core.scenario import TICK_S, load
from swarmbed.tools import mcap_read
from swarmbed.tools.recorder import KeyStats, Recorder

T0_NS = 1_800_000_000_000_000_000
VERSIONS = {"swarmbed": "test", "zenoh": "none", "python": sys.version.split()[0]}


def synthetic_messages(run: str, n_robots: int, ticks: int, seed: int = 1, skip: set | None = None):
    """(key, payload, receive time) of a small lockstep run; `skip` = {(key, seq)} to leave out."""
    rng = np.random.default_rng(seed)
    keys = wire.Keys(run)
    seqs: Counter = Counter()
    skip = skip or set()
    ids = list(range(n_robots))
    roles = {k: (wire.Role.BASE if k == 0 else wire.Role.EXPLORER) for k in ids}
    out = []

    def put(key, msg, t_ns):
        # one sequence per publisher and key: the world and the radio both publish events
        pub = (key, msg.source) if isinstance(msg, wire.Event) else key
        seq = seqs[pub]
        seqs[pub] += 1
        if (key, seq) not in skip:
            out.append((key, wire.encode(msg, seq), t_ns))

    for tick in range(ticks):
        t = tick * TICK_S
        t_ns = T0_NS + int(t * 1e9)
        pos = {
            k: (1.0 + k * 0.8 + 0.5 * math.cos(t + k), 0.5 * math.sin(t + k), min(1.0, 0.05 * tick) * (k > 0))
            for k in ids
        }
        yaw = {k: 0.3 * t + k for k in ids}
        put(keys.clock, wire.Clock(tick, t, int(wire.ClockMode.LOCKSTEP), int(wire.RunState.RUNNING)), t_ns)
        for k in ids:
            dets = []
            for j in ids:
                d = math.dist(pos[k][:2], pos[j][:2])
                if j != k and d < 3.0:
                    b = math.atan2(pos[j][1] - pos[k][1], pos[j][0] - pos[k][0]) - yaw[k]
                    dets.append(wire.IrDetection(j, d + rng.normal(0, 0.05), -b, 0.0))
            prox = [float(x) for x in rng.uniform(0.3, 3.0, 8)]
            put(
                keys.sense(k),
                wire.Sense(k, tick, t, dets, prox, pos[k][2], 2.5 - pos[k][2], 0, 1 - t / 100, 1),
                t_ns + 1000,
            )
        for k in ids:
            put(keys.cmd(k), wire.Cmd(k, tick, 0.01, -0.01, 0.0, 1.0, wire.CMD_MOTORS_ON, 1), t_ns + 2000)
            put(keys.tx(k), wire.Tx(tick, int(wire.Medium.RADIO), wire.BROADCAST, bytes([k, tick % 256])), t_ns + 2100)
            if tick == 50 and k == 1:
                roles[k] = wire.Role.BEACON
            put(
                keys.telemetry(k),
                wire.Telemetry(
                    k,
                    tick,
                    int(roles[k]),
                    "waypoint",
                    0 if k else -1,
                    [1.0, 0.0, 1.0],
                    k,
                    n_robots - k,
                    -1,
                    {"pitch_v": 0.01 * k, "yaw_pd": -0.02},
                ),
                t_ns + 2200,
            )
        put(keys.barrier, wire.Barrier(tick, ids, [1] * n_robots), t_ns + 3000)
        put(keys.radio_tick, wire.RadioTick(tick, ids), t_ns + 3100)
        for k in ids:
            pk = [
                wire.RxPacket(j, int(wire.Medium.RADIO), wire.BROADCAST, tick, bytes([j, tick % 256]))
                for j in ids
                if j != k
            ]
            put(keys.rx(k), wire.Rx(k, tick + 1, pk), t_ns + 3200)
        robots = [
            wire.RobotTruth(
                k,
                *pos[k],
                yaw[k],
                0.0,
                0.0,
                0.0,
                0.02,
                -0.01,
                1 - t / 100,
                3.0 * t,
                int(wire.RobotState.FLYING if k else wire.RobotState.LANDED),
            )
            for k in ids
        ]
        put(keys.truth, wire.Truth(tick, t, robots), t_ns + 4000)
        if tick % 25 == 10:
            put(keys.events, wire.Event(tick, t, "radio", "dropped", [0, 1], {"reason": "range"}), t_ns + 4100)
    put(
        keys.events,
        wire.Event(ticks - 1, (ticks - 1) * TICK_S, "world", "perched", [1], {"x_m": 2.0}),
        T0_NS + int(ticks * TICK_S * 1e9),
    )
    sent: Counter = Counter()
    for pub, n in seqs.items():
        sent[pub[0] if isinstance(pub, tuple) else pub] += n
    return out, sent


def synthetic_run(path: Path, n_robots: int = 4, ticks: int = 120, *, skip=None, finish=True, chunk_s=1.0):
    """Record a synthetic run into `path`; (recorder stats, {key: messages published})."""
    scenario = load("minimal").with_robot_count(n_robots)
    msgs, seqs = synthetic_messages("synth", n_robots, ticks, skip=skip)
    f = open(path, "wb")
    rec = Recorder(
        f,
        run="synth",
        scenario=scenario,
        scenario_toml=scenario.to_toml(),
        versions=VERSIONS,
        start_ns=T0_NS - 10**8,
        chunk_s=chunk_s,
    )
    for key, payload, t_ns in msgs:
        rec.on_message(key, payload, t_ns)
    if finish:
        rec.finish()
    f.close()
    return rec.stats, seqs


@pytest.fixture(scope="module")
def small_run(tmp_path_factory):
    path = tmp_path_factory.mktemp("rec") / "run.mcap"
    stats, seqs = synthetic_run(path)
    return path, stats, seqs


def test_every_message_is_recorded_with_no_gaps(small_run):
    path, stats, seqs = small_run
    assert stats.gaps_total == 0 and stats.malformed == 0
    assert sum(stats.messages.values()) == sum(seqs.values())
    assert stats.messages["sense"] == 4 * 120 and stats.messages["truth"] == 120
    assert (
        stats.messages["barrier"] == 120 and stats.messages["events"] == 5 + 1
    )  # drops at ticks 10, 35, 60, 85, 110; one perch
    assert stats.views["/tf"] == 120 and stats.views["/log"] == stats.messages["events"]
    assert stats.chunks >= 120 * TICK_S  # at least one chunk per simulated second


def test_plain_mcap_reader_and_protobuf_decoder_find_every_channel(small_run):
    path, stats, seqs = small_run
    with open(path, "rb") as f:
        reader = make_reader(f, decoder_factories=[DecoderFactory()])
        summary = reader.get_summary()
        topics = {c.topic: c for c in summary.channels.values()}
        expected = {k.removeprefix("swarmbed/synth/") for k in seqs}
        assert expected | {"/tf", "/robots/points", "/room", "/robots", "/log"} == set(topics)
        by_topic = {
            topics_c.topic: summary.statistics.channel_message_counts[cid] for cid, topics_c in summary.channels.items()
        }
        for key, n in seqs.items():
            assert by_topic[key.removeprefix("swarmbed/synth/")] == n, key
        assert all(c.compression in ("zstd", "lz4") for c in summary.chunk_indexes)

        meta = {m.name: m.metadata for m in reader.iter_metadata()}
        info = meta["swarmbed"]
        assert info["run"] == "synth" and info["seed"] == "1" and "[room]" in info["scenario_toml"]
        assert {"version_swarmbed", "version_zenoh", "version_python"} <= set(info)
        assert json.loads(meta["swarmbed.recorder"]["counters_json"])["gaps_total"] == 0

        n_tf = 0
        for schema, _channel, _message, proto in reader.iter_decoded_messages(topics=["/tf"]):
            assert schema.name == "foxglove.FrameTransforms"
            assert [t.child_frame_id for t in proto.transforms] == [f"robot/{k}" for k in range(4)]
            assert {t.parent_frame_id for t in proto.transforms} == {"world"}
            n_tf += 1
        assert n_tf == 120
        clouds = [p for _, _, _, p in reader.iter_decoded_messages(topics=["/robots/points"])]
        assert len(clouds) == 120 and clouds[0].frame_id == "world"
        pts = np.frombuffer(clouds[7].data, dtype=[("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("rgba", "<u4")])
        assert pts["x"] == pytest.approx([1.0 + k * 0.8 + 0.5 * math.cos(7 * TICK_S + k) for k in range(4)], abs=1e-6)
        assert [f.name for f in clouds[0].fields] == ["x", "y", "z", "red", "green", "blue", "alpha"]
        _, _, _, room = next(reader.iter_decoded_messages(topics=["/room"]))
        assert {e.id for e in room.entities} >= {"walls", "floor", "perch_areas"}
        assert len(next(e for e in room.entities if e.id == "walls").cubes) == 4
        logs = [p for _, _, _, p in reader.iter_decoded_messages(topics=["/log"])]
        assert any("dropped" in p.message and "reason=range" in p.message for p in logs)


def test_json_channels_follow_their_schema_and_keep_field_names(small_run):
    path, _, _ = small_run
    seen = set()
    with open(path, "rb") as f:
        reader = make_reader(f)
        for schema, channel, message in reader.iter_messages():
            if channel.message_encoding != "json" or schema.name in seen:
                continue
            seen.add(schema.name)
            assert schema.encoding == "jsonschema"
            doc = json.loads(message.data)
            jsonschema.validate(doc, json.loads(schema.data))
            if schema.name == "swarmbed.Sense":
                assert message.publish_time == doc["tick"] * 20_000_000
                assert set(doc) >= {"robot_id", "detections", "proximity_m", "altitude_m"}
    assert len(seen) == len(ms.WIRE_TYPES) - 1  # every kind but Control


def test_read_run_gives_arrays_metadata_and_counts(small_run):
    path, stats, seqs = small_run
    run = mcap_read.read_run(path, frames=True)
    assert not run.truncated and run.warnings == []
    assert run.run == "synth" and run.seed == 1
    assert run.scenario().name == "minimal"
    assert run.robot_ids == [0, 1, 2, 3]
    tr = run.truth[2]
    assert len(tr) == 120 and list(tr.tick[:3]) == [0, 1, 2]
    assert tr.t_s[10] == pytest.approx(0.2)
    assert tr.x_m[0] == pytest.approx(1.0 + 2 * 0.8 + 0.5 * math.cos(2))
    assert tr.state.dtype == np.int8 and set(tr.state) == {int(wire.RobotState.FLYING)}
    tel = run.telemetry[1]
    assert len(tel) == 120 and tel.role[49] == wire.Role.EXPLORER and tel.role[50] == wire.Role.BEACON
    assert tel.terms["pitch_v"][0] == pytest.approx(0.01)
    assert [e.kind for e in run.events].count("dropped") == 5
    assert run.events[-1].kind == "perched" and run.events[-1].detail == {"x_m": 2.0}
    assert run.counts["sense"] == 480 and run.counts["/tf"] == 120
    assert sum(v for k, v in run.counts.items() if not k.startswith("/")) == sum(seqs.values())
    assert len(run.clock_tick) == 120
    assert run.recorder_counters["messages_total"] == sum(seqs.values())
    s = run.sense[3]
    assert s.proximity_m.shape == (120, 8) and len(s.det_tick) > 0
    assert run.packets is not None and len(run.packets.tick) == 120 * 4 * 3


def test_gaps_are_counted_per_key(tmp_path):
    keys = wire.Keys("synth")
    skip = {(keys.sense(2), 7), (keys.sense(2), 8), (keys.truth, 30), (keys.clock, 0)}
    stats, _ = synthetic_run(tmp_path / "gaps.mcap", ticks=60, skip=skip)
    assert stats.gaps_total == 4
    assert stats.keys[keys.sense(2)].gaps == 2 and stats.keys[keys.truth].gaps == 1
    assert stats.keys[keys.clock].gaps == 1  # the first message seen was seq 1
    assert stats.to_json()["gaps_by_key"] == {keys.clock: 1, keys.sense(2): 2, keys.truth: 1}


def test_key_stats_restart_and_reorder():
    ks = KeyStats()
    for seq in (0, 1, 2, 5, 4, 5, 0, 1):
        ks.see(seq)
    assert (ks.gaps, ks.reordered, ks.restarts, ks.received) == (2, 2, 1, 8)
    wrap = KeyStats()
    for seq in (2**32 - 2, 2**32 - 1, 0, 1):
        wrap.see(seq)
    # a first seq of 2**32 - 2 is no run of lost messages but a jump; no restart at the wrap
    assert (wrap.gaps, wrap.jumps, wrap.restarts) == (0, 1, 0)


@pytest.mark.parametrize("compression", ["zstd", "lz4", "none"])
def test_every_compression_reads_back(tmp_path, compression):
    scenario = load("minimal")
    path = tmp_path / f"{compression}.mcap"
    msgs, sent = synthetic_messages("synth", 2, 60)
    with open(path, "wb") as f:
        rec = Recorder(
            f,
            run="synth",
            scenario=scenario,
            scenario_toml="",
            versions=VERSIONS,
            start_ns=T0_NS,
            compression=compression,
        )
        for key, payload, t_ns in msgs:
            rec.on_message(key, payload, t_ns)
        rec.finish()
    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    assert {c.compression for c in summary.chunk_indexes} == {"" if compression == "none" else compression}
    assert summary.statistics.message_count - sum(rec.stats.views.values()) == sum(sent.values())
    assert len(mcap_read.read_run(path).truth[1]) == 60


def test_malformed_messages_are_counted_and_skipped(tmp_path):
    scenario = load("minimal")
    buf = io.BytesIO()
    rec = Recorder(buf, run="synth", scenario=scenario, scenario_toml="", versions=VERSIONS, start_ns=T0_NS)
    keys = wire.Keys("synth")
    rec.on_message(keys.sense(1), b"\x02\x01\x00", T0_NS)  # truncated header
    rec.on_message(keys.sense(1), b"\x63\x01\x00\x00\x00\x00", T0_NS)  # unknown kind
    rec.on_message(keys.sense(1), wire.encode(wire.Clock(1, 0.02, 0, 1))[:-1], T0_NS)  # cut body
    rec.on_message("swarmbed/other/clock", wire.encode(wire.Clock(1, 0.02, 0, 1)), T0_NS)  # another run
    rec.on_message(keys.clock, wire.encode(wire.Clock(1, 0.02, 0, 1)), T0_NS)
    rec.finish()
    assert rec.stats.malformed == 4 and sum(rec.stats.messages.values()) == 1


def test_frame_transforms_match_the_protobuf_classes():
    rng = np.random.default_rng(3)
    robots = [
        wire.RobotTruth(int(k), *rng.normal(size=4), 0, 0, 0, *rng.normal(size=2) * 0.2, 0.5, 1.0, 1)
        for k in (0, 7, 130, 4000)
    ]
    data = ms.frame_transforms(wire.Truth(5, 0.1, robots), T0_NS + 123)
    msg = FrameTransforms.FromString(data)
    assert len(msg.transforms) == 4
    for t, r in zip(msg.transforms, robots, strict=True):
        assert t.child_frame_id == f"robot/{r.robot_id}" and t.parent_frame_id == "world"
        assert t.timestamp.ToNanoseconds() == T0_NS + 123
        assert (t.translation.x, t.translation.y, t.translation.z) == (r.x_m, r.y_m, r.z_m)
        q = (t.rotation.x, t.rotation.y, t.rotation.z, t.rotation.w)
        assert q == pytest.approx(ms.quaternion_xyzw(r.roll_rad, r.pitch_rad, r.yaw_rad))
    assert ms.frame_transforms(wire.Truth(5, 0.1, []), T0_NS) == b""


def test_quaternion_rotates_the_nose_to_the_yaw():
    x, y, z, w = ms.quaternion_xyzw(0.0, 0.0, math.pi / 2)
    # rotating +x by a quarter turn about +z gives +y: q = (0, 0, sin 45°, cos 45°)
    assert (x, y, z, w) == pytest.approx((0, 0, math.sqrt(0.5), math.sqrt(0.5)))
    q = ms.quaternions_xyzw(np.array([0.1]), np.array([-0.2]), np.array([2.0]))
    assert [v[0] for v in q] == pytest.approx(ms.quaternion_xyzw(0.1, -0.2, 2.0))


def test_every_wire_kind_has_a_json_schema():
    assert set(ms.WIRE_TYPES) == set(wire.Kind) == set(ms.CHANNEL_KIND)
    for kind in wire.Kind:
        schema = json.loads(ms.json_schema(kind))
        assert schema["type"] == "object" and "$ref" not in json.dumps(schema)


def test_sigkill_loses_at_most_the_last_chunk(tmp_path):
    """A recorder process killed mid-run: every closed chunk is still read."""
    path = tmp_path / "killed.mcap"
    script = f"""
import os, signal, sys
sys.path.insert(0, {str(Path(__file__).parent)!r})
from test_recorder_core import synthetic_messages, VERSIONS, T0_NS
from swarmbed.tools.recorder import Recorder
from swarmbed.core.scenario import load
sc = load("minimal").with_robot_count(4)
msgs, _ = synthetic_messages("synth", 4, 400)
f = open({str(path)!r}, "wb")
rec = Recorder(f, run="synth", scenario=sc, scenario_toml=sc.to_toml(), versions=VERSIONS, start_ns=T0_NS)
for key, payload, t in msgs:
    rec.on_message(key, payload, t)
    if key.endswith("/truth") and payload and rec.stats.messages["truth"] == 330:
        print(rec.stats.chunks, rec.stats.messages["truth"], flush=True)
        os.kill(os.getpid(), signal.SIGKILL)
"""
    proc = subprocess.run(
        [sys.executable, "-c", script],
        capture_output=True,
        text=True,
        timeout=120,
        env=dict(os.environ, PYTHONPATH=os.pathsep.join(sys.path)),
    )
    assert proc.returncode == -9, proc.stderr
    chunks_closed, truth_sent = map(int, proc.stdout.split())
    run = mcap_read.read_run(path)
    assert run.truncated and run.warnings
    assert run.info["run"] == "synth"
    n = len(run.truth[0])
    # six chunks of 50 ticks closed (plus the one with the metadata and room)
    assert chunks_closed == 7 and n == 300
    assert truth_sent - n <= 1 / TICK_S  # lost at most the last chunk: one second
    assert run.counts["sense"] == 4 * n


def test_cut_files_read_up_to_the_cut(tmp_path):
    """Every byte length of a finished file reads, and loses at most one chunk (~50 ticks)."""
    path = tmp_path / "full.mcap"
    synthetic_run(path, n_robots=2, ticks=260)
    data = path.read_bytes()
    full = mcap_read.read_run(path)
    assert len(full.truth[0]) == 260
    with open(path, "rb") as f:
        first = make_reader(f).get_summary().chunk_indexes[0]
    first_end = first.chunk_start_offset + first.chunk_length
    cut = tmp_path / "cut.mcap"
    for frac in np.linspace(0.01, 0.9995, 97):
        cut.write_bytes(data[: int(len(data) * frac)])
        if int(len(data) * frac) < first_end:  # not even the room: nothing to read, and it says so
            with pytest.raises(mcap_read.McapReadError, match="no complete chunk"):
                mcap_read.read_run(cut)
            continue
        run = mcap_read.read_run(cut)
        assert run.truncated
        n = len(run.truth[0]) if 0 in run.truth else 0
        assert n % 50 == 0 or n == 260  # whole chunks only, never a torn one
        assert run.counts.get("sense", 0) == 2 * n


def test_not_an_mcap_file_says_so(tmp_path):
    bad = tmp_path / "x.mcap"
    bad.write_bytes(b"hello world, not mcap")
    with pytest.raises(mcap_read.McapReadError, match="not an MCAP file"):
        mcap_read.read_run(bad)


def test_a_log_from_another_version_still_gives_its_room(tmp_path):
    """A field renamed since the run was recorded: the viewer still gets the room and the robots."""
    from swarmbed.core.schema import ConfigError

    scenario = load("paper_corridor")
    old_toml = scenario.to_toml() + "\n[agent.renamed_since]\nsome_gain = 1.0\n"
    path = tmp_path / "old.mcap"
    with open(path, "wb") as f:
        rec = Recorder(f, run="old", scenario=scenario, scenario_toml=old_toml, versions=VERSIONS, start_ns=T0_NS)
        rec.on_message(wire.Keys("old").clock, wire.encode(wire.Clock(0, 0.0, 0, 1)), T0_NS)
        rec.finish()
    run = mcap_read.read_run(path)
    with pytest.raises(ConfigError, match="renamed_since"):
        run.scenario(strict=True)
    sc = run.scenario()
    assert sc.room == scenario.room and sc.robot_ids == scenario.robot_ids
    assert any("does not load" in w for w in run.warnings)
