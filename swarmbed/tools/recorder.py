"""`swarmbed record`: every message of a run, into `OUT/run.mcap`.

The recorder is a privileged Zenoh user that subscribes to `swarmbed/<run>/**` and
writes each message it receives, as it receives it:

  1. peek and decode the wire record (a malformed one is counted, logged, skipped);
  2. count sequence gaps per publisher and key (each publisher numbers its messages per
     key; the publishers of `events` are told apart by the event's source);
  3. write it as JSON on the channel named after its key (`robot/3/sense`, ...), with
     log_time = receive time and publish_time = simulated time (tick × 20 ms);
  4. write the viewer views: `/tf` and `/robots/points` from each truth frame, `/log`
     from each event, `/robots` when a robot's role changes (`mcap_schemas` says what
     each holds).

The file is chunked (zstd, or lz4 without the zstandard package): a chunk is closed and
flushed when the clock starts a new simulated second, or after a second of wall time,
whichever comes first, so a SIGKILL loses at most the last second. SIGTERM or SIGINT
finalises it (summary, indexes), after taking what is still in flight. The first
records, flushed before any message, are the metadata (`swarmbed`: run, seed, resolved
scenario TOML, versions) and the room. At exit `OUT/parts/recorder.json` holds the
counters: messages per channel kind, gaps per key, malformed messages, bytes written,
and the recorder's own cost per message.

`Recorder` is the core (bytes and times in, MCAP out; no Zenoh); `run()` is the shell.
"""

from __future__ import annotations

import json
import logging
import struct
import sys
import threading
import time
import zlib
from collections import Counter
from dataclasses import dataclass, field
from pathlib import Path
from typing import BinaryIO

import msgspec
import numpy as np
from mcap import records
from mcap.data_stream import RecordBuilder

from swarmbed.core import mcap_schemas as ms
from swarmbed.core import wire
from swarmbed.core.scenario import TICK_HZ, TICK_S, Scenario

log = logging.getLogger("swarmbed.tools.recorder")

EPILOG = """The launcher starts it with every run; by hand:
  swarmbed record --scenario runs/x/scenario.toml --run r1234abcd \\
      --connect tcp/127.0.0.1:7447 --secret runs/x/secrets/recorder.json --out runs/x
"""

METADATA_NAME = "swarmbed"
COUNTERS_NAME = "swarmbed.recorder"
PROFILE = "swarmbed"
CHUNK_S = 1.0  # a chunk per second of run: what a SIGKILL may lose
CHUNK_BYTES_MAX = 64 << 20  # backstop for a huge swarm; 200 robots write ~40 MB of JSON a second
TICK_NS = round(TICK_S * 1e9)
_SEQ_MOD = 1 << 32
# A step in a key's sequence numbers larger than this is not a run of lost messages but a
# publisher that started over or lies (a forged seq = 0xC0FFEE once made 12.6 M "gaps"):
# counted as a jump, not as gaps. 4096 is 80 s of a 50 Hz key lost at once.
SEQ_JUMP_MAX = 4096
# Nor can more be missing between two messages than a publisher sends in the ticks between
# them: this many per key per tick (a robot's tx at most its radio budget and queue, the
# servers' events a few dozen).
SEQ_GAPS_PER_TICK = 64
# The most messages a robot's key may bring per clock tick before the recorder drops the rest
# unwritten (counted per robot, reason "rate_limited"): a robot sends one cmd and one telemetry
# per tick, and at most its budget plus queue of packets (swarmbed.core.radio_params).
ROBOT_MESSAGES_PER_TICK = {"cmd": 4, "telemetry": 4, "tx": 32}
ROBOT_KINDS = {"cmd": wire.Kind.CMD, "telemetry": wire.Kind.TELEMETRY, "tx": wire.Kind.TX}
SERVER_KINDS = {
    "clock": wire.Kind.CLOCK,
    "truth": wire.Kind.TRUTH,
    "events": wire.Kind.EVENT,
    "control": wire.Kind.CONTROL,
    "barrier": wire.Kind.BARRIER,
    "radio/tick": wire.Kind.RADIO_TICK,
    "sense": wire.Kind.SENSE,
    "rx": wire.Kind.RX,
}
_PUBLISH_NS_MAX = (1 << 64) - 1


def expected_kind(topic: str) -> tuple[wire.Kind | None, int | None, str]:
    """(the schema a topic carries, the robot that writes it or None, its short name): a
    message of another schema on a key is garbage, whoever sent it."""
    parts = topic.split("/")
    if len(parts) == 3 and parts[0] == "robot" and parts[1].isdigit():
        name = parts[2]
        if name in ROBOT_KINDS:
            return ROBOT_KINDS[name], int(parts[1]), name
        return SERVER_KINDS.get(name), None, name
    if len(parts) == 3 and parts[0] == "radio" and parts[2].isdigit():
        if parts[1] == "tx":
            return wire.Kind.TX, int(parts[2]), "tx"
        if parts[1] == "rx":
            return wire.Kind.RX, None, "rx"
    return SERVER_KINDS.get(topic), None, topic


@dataclass
class KeyStats:
    """Sequence bookkeeping of one key (one publisher)."""

    last_seq: int = -1
    received: int = 0
    gaps: int = 0  # messages missing between two received ones, or before the first
    restarts: int = 0  # the publisher started over at 0 (a restarted process)
    reordered: int = 0  # a seq at or before the last one (duplicate or out of order)
    jumps: int = 0  # a step too large to be lost messages (SEQ_JUMP_MAX): a publisher that lies
    last_tick: int = 0  # the run's tick when this key was last seen

    def see(self, seq: int, tick: int = 0) -> None:
        self.received += 1
        # at most SEQ_GAPS_PER_TICK lost per tick since this key was last seen: the bound on
        # what a publisher can have sent, whatever number it writes
        most = SEQ_GAPS_PER_TICK * (max(0, tick - self.last_tick) + 1)
        self.last_tick = max(self.last_tick, tick)
        if self.last_seq < 0:
            missing = seq  # a publisher's first message is seq 0
        else:
            step = (seq - self.last_seq) % _SEQ_MOD
            if step == 0 or step >= _SEQ_MOD // 2:
                if seq == 0:
                    self.restarts += 1
                else:
                    self.reordered += 1
                    return  # keep the high-water mark
                missing = 0
            else:
                missing = step - 1
        if missing > min(SEQ_JUMP_MAX, most):
            self.jumps += 1
        else:
            self.gaps += missing
        self.last_seq = seq


@dataclass
class RecorderStats:
    messages: Counter = field(default_factory=Counter)  # by channel kind ("sense", "truth", ...)
    views: Counter = field(default_factory=Counter)  # by view topic ("/tf", "/log", ...)
    keys: dict[str, KeyStats] = field(default_factory=dict)  # by key ('key#source' for events)
    malformed: int = 0
    malformed_by_key: Counter = field(default_factory=Counter)
    # messages received and not written, by reason ("rate_limited", "wrong_kind", "error"), and
    # of those the robots' by robot and reason; messages written with a tick that cannot be
    # (beyond the run), at the run's time instead, by key
    dropped: Counter = field(default_factory=Counter)
    dropped_by_robot: dict[int, Counter] = field(default_factory=dict)
    bad_tick_by_key: Counter = field(default_factory=Counter)
    robot_keys: dict[str, int] = field(default_factory=dict)  # the robot-written keys seen -> robot
    bus_messages: int = 0  # as they came over Zenoh (a command with its telemetry inside is one)
    chunks: int = 0
    bytes_written: int = 0
    last_tick: int = -1

    @property
    def gaps_total(self) -> int:
        return sum(k.gaps for k in self.keys.values())

    def _robot_gaps(self) -> dict[str, dict[str, int]]:
        """Per robot: messages missing on its own keys (never reached the recorder: the router's
        rate limit, or lost) and sequence jumps (a robot that numbers its messages wrongly)."""
        out: dict[str, dict[str, int]] = {}
        for key, k in sorted(self.robot_keys.items(), key=lambda kv: (kv[1], kv[0])):
            s = self.keys.get(key)
            if s is None:
                continue
            if s.gaps or s.jumps:
                d = out.setdefault(str(k), {"gaps": 0, "seq_jumps": 0})
                d["gaps"] += s.gaps
                d["seq_jumps"] += s.jumps
        return out

    def drop(self, reason: str, robot: int | None) -> None:
        self.dropped[reason] += 1
        if robot is not None:
            self.dropped_by_robot.setdefault(robot, Counter())[reason] += 1

    def server_losses(self) -> dict[str, int]:
        """What the log lost of the servers' messages (the run's record), by kind of loss; the
        robots' own keys are the robots' business (their gaps and drops are counted per robot)."""
        robot_keys = self.robot_keys
        keys = {k: s for k, s in self.keys.items() if k not in robot_keys}
        robot_drops = sum(sum(c.values()) for c in self.dropped_by_robot.values())
        out = {
            "gaps": sum(s.gaps for s in keys.values()),
            "seq_jumps": sum(s.jumps for s in keys.values()),
            "dropped": sum(self.dropped.values()) - robot_drops,
            "malformed": sum(n for k, n in self.malformed_by_key.items() if k not in robot_keys),
        }
        return {k: v for k, v in out.items() if v}

    def to_json(self) -> dict:
        return {
            "messages": dict(sorted(self.messages.items())),
            "messages_total": sum(self.messages.values()),
            "bus_messages_total": self.bus_messages,
            "views": dict(sorted(self.views.items())),
            "keys": len(self.keys),
            "gaps_total": self.gaps_total,
            "seq_jumps_by_key": {k: s.jumps for k, s in sorted(self.keys.items()) if s.jumps},
            "dropped": dict(sorted(self.dropped.items())),
            "dropped_total": sum(self.dropped.values()),
            "dropped_by_robot": {str(k): dict(sorted(c.items())) for k, c in sorted(self.dropped_by_robot.items())},
            "bad_tick_by_key": dict(sorted(self.bad_tick_by_key.items())),
            "robot_gaps": self._robot_gaps(),
            "server_losses": self.server_losses(),
            "gaps_by_key": {k: s.gaps for k, s in sorted(self.keys.items()) if s.gaps},
            "restarts_by_key": {k: s.restarts for k, s in sorted(self.keys.items()) if s.restarts},
            "reordered_by_key": {k: s.reordered for k, s in sorted(self.keys.items()) if s.reordered},
            "malformed": self.malformed,
            "malformed_by_key": dict(sorted(self.malformed_by_key.items())),
            "chunks": self.chunks,
            "bytes_written": self.bytes_written,
            "last_tick": self.last_tick,
        }


class Recorder:
    """Bytes and receive times in, an MCAP file out. Not thread-safe: the shell holds a lock.

    `out` is a binary stream the recorder owns from now on; `finish()` finalises it and
    flushes it (closing it is the caller's).
    """

    def __init__(
        self,
        out: BinaryIO,
        *,
        run: str,
        scenario: Scenario,
        scenario_toml: str,
        versions: dict[str, str],
        start_ns: int,
        chunk_s: float = CHUNK_S,
        compression: str = "auto",
    ):
        self.keys = wire.Keys(run)
        self.scenario = scenario
        self.stats = RecorderStats()
        self._out = out
        self._chunk_ns = round(chunk_s * 1e9)
        self._chunk_ticks = max(1, round(chunk_s / TICK_S))
        self._writer = McapWriter(
            out,
            compression=compression,
            profile=PROFILE,
            library=f"swarmbed-recorder/{versions.get('swarmbed', '?')}",
        )
        self._schemas: dict[object, int] = {}
        self._channels: dict[str, tuple[int, wire.Kind]] = {}
        self._roles = ms.scenario_roles(scenario)
        self._chunk_open_ns: int | None = None  # wall time of the first message of the open chunk
        self._next_chunk_tick = self._chunk_ticks  # the clock tick that closes the open chunk
        self._finished = False
        self._robot_ids = set(scenario.robot_ids)
        # the FINISHED clock carries `ticks`; an hour's margin beyond that is still a time the
        # publish field holds, 10**12 is not
        self._tick_max = scenario.ticks + TICK_HZ * 3600
        self._topics: dict[str, tuple[wire.Kind | None, int | None, str]] = {}
        self._robot_rate: dict[str, tuple[tuple[int, int], int]] = {}  # robot key -> ((tick, wall tick), messages)

        self._writer.add_metadata(
            METADATA_NAME,
            {
                "run": run,
                "scenario_name": scenario.name,
                "seed": str(scenario.seed),
                "clock": scenario.clock,
                "tick_s": repr(TICK_S),
                "start_unix_ns": str(start_ns),
                "scenario_toml": scenario_toml,
                **{f"version_{k}": v for k, v in sorted(versions.items())},
            },
        )
        self._write_view(ms.TOPIC_ROOM, ms.room_scene(scenario.room, scenario.targets, start_ns), start_ns, 0)
        self._write_view(ms.TOPIC_ROBOTS, self._robot_scene(self._roles, start_ns), start_ns, 0)
        self.close_chunk()  # the metadata and the room survive even a SIGKILL in the first second

    # -- the hot path ------------------------------------------------------------------

    def on_message(self, key: str, payload: bytes, recv_ns: int, *, inside: wire.Kind | None = None) -> None:
        """Record one message received at `recv_ns` (wall clock, ns since the epoch).

        Never raises: whatever a publisher sends, the message is written, or counted as
        dropped with its reason (and its robot, on a robot's key), and the next one is too.
        A command that carries its robot's telemetry (`Cmd.telemetry`) is logged as two
        messages, the telemetry on robot/K/telemetry as if it had come there by itself
        (`inside`: the kind it must be), so the log reads the same either way."""
        if inside is None:
            self.stats.bus_messages += 1
        try:
            self._on_message(key, payload, recv_ns, inside)
        except Exception as exc:  # a bug or a value nothing foresaw: one message lost, counted, not the log
            robot = self.stats.robot_keys.get(key)
            self.stats.drop("error", robot)
            if self.stats.dropped["error"] <= 3:
                log.warning(
                    "could not record a message on %s (%d bytes): %s: %s", key, len(payload), type(exc).__name__, exc
                )

    def _on_message(self, key: str, payload: bytes, recv_ns: int, inside: wire.Kind | None) -> None:
        stats = self.stats
        try:
            topic = ms.topic_of(key, self.keys)
        except wire.WireError as exc:
            stats.malformed += 1
            stats.malformed_by_key[key] += 1
            if stats.malformed_by_key[key] <= 3:
                log.warning("malformed message on %s (%d bytes): %s", key, len(payload), exc)
            return
        want, robot, name = self._topic_info(key, topic)
        if robot is not None:
            # a robot's key: at most ROBOT_MESSAGES_PER_TICK a tick reach the log, and a tick's
            # worth of wall time (a stalled run's robots still report their fail-safe every
            # second), before decoding: a flood must cost the recorder as little as possible
            tick_now = (max(stats.last_tick, 0), recv_ns // TICK_NS)
            seen_tick, n = self._robot_rate.get(key, (tick_now, 0))
            n = n + 1 if seen_tick == tick_now else 1
            self._robot_rate[key] = (tick_now, n)
            if n > ROBOT_MESSAGES_PER_TICK[name]:
                stats.drop("rate_limited", robot)
                return
        try:
            msg, seq = wire.decode_any(payload)
            if inside is not None and msg.KIND != inside:
                raise wire.WireError(f"a {msg.KIND.name} inside a command, expected {inside.name}")
        except wire.WireError as exc:
            stats.malformed += 1
            stats.malformed_by_key[key] += 1
            if robot is not None:
                stats.drop("malformed", robot)
            if stats.malformed_by_key[key] <= 3:  # a broken publisher must not flood the log
                log.warning("malformed message on %s (%d bytes): %s", key, len(payload), exc)
            return
        kind = msg.KIND
        if want is not None and kind != want:
            # a Clock or a Truth on a robot's telemetry key would move the log's time or draw
            # robots that are not there: the key says what may be on it
            stats.drop("wrong_kind", robot)
            return
        if kind == wire.Kind.CMD and msg.telemetry:
            # the telemetry first: it was encoded before the command that carries it
            self.on_message(key.rpartition("/")[0] + "/telemetry", msg.telemetry, recv_ns, inside=wire.Kind.TELEMETRY)
            msg = msgspec.structs.replace(msg, telemetry=b"")
        tick = getattr(msg, "tick", None)
        if tick is not None and not -1 <= tick <= self._tick_max:
            # a tick beyond the run (10**12 once overflowed the publish time and poisoned every
            # later message): written at the run's time, counted
            stats.bad_tick_by_key[key] += 1
            tick = None
        if tick is None or tick < 0:
            # a control order, or a robot's fail-safe report (tick -1: it has no clock): the run's time now
            tick = max(stats.last_tick, 0)
        elif robot is None and tick > stats.last_tick:
            stats.last_tick = tick  # the run's time is the servers' clock, never a robot's word
        publish_ns = min(tick * TICK_NS, _PUBLISH_NS_MAX)

        # numbered per publisher per key; `events` has several publishers, told apart by source
        publisher = f"{key}#{str(msg.source)[:40]}" if kind == wire.Kind.EVENT else key
        ks = stats.keys.get(publisher)
        if ks is None:  # the ACL bounds the keys (a robot writes three); events' sources are the servers'
            ks = stats.keys[publisher] = KeyStats(last_tick=max(stats.last_tick, 0))
        ks.see(seq, max(stats.last_tick, 0))

        if kind == wire.Kind.CLOCK and tick >= self._next_chunk_tick:
            # a new simulated second starts: its messages open the next chunk
            if self._chunk_open_ns is not None:
                self.close_chunk()
            self._next_chunk_tick = (tick // self._chunk_ticks + 1) * self._chunk_ticks

        channel = self._channels.get(topic)
        if channel is None or channel[1] != kind:
            channel = self._channels[topic] = (self._register_json(topic, kind, key), kind)
        data = ms.to_json(msg)  # before anything is written: a message that cannot be is dropped whole
        self._writer.add_message(channel[0], recv_ns, publish_ns, seq, data)
        stats.messages[ms.CHANNEL_KIND[kind]] += 1

        if kind == wire.Kind.TRUTH:
            self._write_view(ms.TOPIC_TF, ms.frame_transforms(msg, recv_ns), recv_ns, publish_ns)
            self._write_view(ms.TOPIC_POINTS, ms.robot_points(msg, self._roles, recv_ns), recv_ns, publish_ns)
        elif kind == wire.Kind.EVENT:
            self._write_view(ms.TOPIC_LOG, ms.event_log(msg, recv_ns), recv_ns, publish_ns)
        elif kind == wire.Kind.TELEMETRY:
            role = ms.ROLE_NAMES[msg.role] if 0 <= msg.role < len(ms.ROLE_NAMES) else "unknown"
            k = robot if robot is not None else msg.robot_id  # the key is the identity, not the body's claim
            if self._roles.get(k) != role:
                self._roles[k] = role
                self._write_view(ms.TOPIC_ROBOTS, self._robot_scene({k: role}, recv_ns), recv_ns, publish_ns)

        if self._chunk_open_ns is None:
            self._chunk_open_ns = recv_ns
        elif self._writer.open_bytes > CHUNK_BYTES_MAX:
            self.close_chunk()

    def _topic_info(self, key: str, topic: str) -> tuple[wire.Kind | None, int | None, str]:
        info = self._topics.get(topic)
        if info is None:
            info = expected_kind(topic)
            if info[1] is not None and info[1] not in self._robot_ids:
                info = (info[0], None, info[2])  # not a robot of the run: the ACL lets no one write there
            self._topics[topic] = info
            if info[1] is not None:
                self.stats.robot_keys[key] = info[1]
        return info

    def on_wall_clock(self, now_ns: int) -> None:
        """Close the open chunk if it has been open a second of wall time (a slow run)."""
        if self._chunk_open_ns is not None and now_ns - self._chunk_open_ns >= self._chunk_ns:
            self.close_chunk()

    def close_chunk(self) -> None:
        """Write the open chunk and flush it to the OS: from now on a SIGKILL cannot lose it."""
        self._writer.close_chunk()
        self._out.flush()
        self._chunk_open_ns = None
        self.stats.chunks = self._writer.chunk_count
        self.stats.bytes_written = self._out.tell()

    def finish(self) -> RecorderStats:
        """Finalise the file: the counters as a metadata record, then summary and indexes."""
        if self._finished:
            return self.stats
        self._finished = True
        self.close_chunk()
        self._writer.add_metadata(COUNTERS_NAME, {"counters_json": json.dumps(self.stats.to_json())})
        self._writer.finish()
        self._out.flush()
        self.stats.bytes_written = self._out.tell()
        return self.stats

    # -- channels ------------------------------------------------------------------------

    def _register_json(self, topic: str, kind: wire.Kind, key: str) -> int:
        sid = self._schemas.get(kind)
        if sid is None:
            sid = self._schemas[kind] = self._writer.add_schema(
                ms.schema_name(kind), ms.JSONSCHEMA_ENCODING, ms.json_schema(kind)
            )
        return self._writer.add_channel(topic, ms.JSON_ENCODING, sid, {"zenoh_key": key})

    def _write_view(self, topic: str, data: bytes, log_ns: int, publish_ns: int) -> None:
        channel = self._channels.get(topic)
        if channel is None:
            cls = ms.PROTO_TYPES[topic]
            sid = self._schemas.get(cls)
            if sid is None:
                name, fds = ms.proto_schema(cls)
                sid = self._schemas[cls] = self._writer.add_schema(name, ms.PROTOBUF_ENCODING, fds)
            channel = self._channels[topic] = (self._writer.add_channel(topic, ms.PROTOBUF_ENCODING, sid, {}), None)
        self._writer.add_message(channel[0], log_ns, publish_ns, 0, data)
        self.stats.views[topic] += 1

    def _robot_scene(self, roles: dict[int, str], stamp_ns: int) -> bytes:
        air = self.scenario.world.airframe
        return ms.robot_scene(roles, air.radius_m, air.height_m, stamp_ns)


class McapWriter:
    """A chunked MCAP writer whose chunks end when the caller says so.

    mcap-python's `Writer` ends a chunk only when it outgrows `chunk_size` (there is no
    public call for it: foxglove/mcap PR #1839) and spends ~10 µs a message building
    record objects; a 200-robot run sends 50 000 messages a second. This one packs
    message records straight into the open chunk and leaves the other records, all
    rare, to `mcap.records`. It writes what mcap's writer writes: schemas and channels
    inside the chunk that first uses them (a reader of a cut file needs them there), a
    message index after each chunk, and at `finish()` the summary (schemas, channels,
    statistics, chunk and metadata indexes, summary offsets) and the footer.
    """

    def __init__(self, stream: BinaryIO, *, compression: str = "auto", profile: str = "", library: str = ""):
        if compression == "auto":
            compression = "zstd" if _has_zstd() else "lz4"
        if compression == "lz4":
            import lz4.frame

            self._compress = lz4.frame.compress
        elif compression == "zstd":
            try:
                import zstandard
            except ImportError:
                raise RuntimeError("--compression zstd needs the zstandard package: pip install zstandard") from None
            # level 1: 5x on a run's JSON at ~110 MB/s, against lz4's 3x at ~150 MB/s (measured here)
            self._compress = zstandard.ZstdCompressor(level=1).compress
        elif compression == "none":
            self._compress = bytes
        else:
            raise ValueError(f"compression {compression!r}: expected auto, zstd, lz4 or none")
        self._compression = "" if compression == "none" else compression
        self._out = stream
        self._schemas: list[records.Schema] = []
        self._channels: list[records.Channel] = []
        self._chunk = bytearray()
        self._index: dict[int, list[int]] = {}  # channel id -> [log_time, offset, log_time, offset, ...]
        self._chunk_start = self._chunk_end = None
        self._counts: Counter = Counter()
        self._first_ns: int | None = None
        self._last_ns = 0
        self._chunk_indexes: list[records.ChunkIndex] = []
        self._metadata_indexes: list[records.MetadataIndex] = []
        self._out.write(MCAP_MAGIC)
        self._write_record(records.Header(profile=profile, library=library))

    @property
    def chunk_count(self) -> int:
        return len(self._chunk_indexes)

    @property
    def open_bytes(self) -> int:
        return len(self._chunk)

    def add_schema(self, name: str, encoding: str, data: bytes) -> int:
        schema = records.Schema(id=len(self._schemas) + 1, name=name, encoding=encoding, data=data)
        self._schemas.append(schema)
        self._chunk += _record_bytes(schema)
        return schema.id

    def add_channel(self, topic: str, message_encoding: str, schema_id: int, metadata: dict[str, str]) -> int:
        ch = records.Channel(
            id=len(self._channels) + 1,
            topic=topic,
            message_encoding=message_encoding,
            schema_id=schema_id,
            metadata=metadata,
        )
        self._channels.append(ch)
        self._chunk += _record_bytes(ch)
        return ch.id

    def add_message(self, channel_id: int, log_ns: int, publish_ns: int, sequence: int, data: bytes) -> None:
        chunk = self._chunk
        idx = self._index.get(channel_id)
        if idx is None:
            idx = self._index[channel_id] = []
        head = _MESSAGE_HEAD.pack(
            OP_MESSAGE, _MESSAGE_HEAD.size - 9 + len(data), channel_id, sequence, log_ns, publish_ns
        )
        idx += (log_ns, len(chunk))  # only once the record packed: the index never points at nothing
        chunk += head
        chunk += data
        if self._chunk_start is None:
            self._chunk_start = self._chunk_end = log_ns
        elif log_ns < self._chunk_start:
            self._chunk_start = log_ns
        elif log_ns > self._chunk_end:
            self._chunk_end = log_ns

    def add_metadata(self, name: str, data: dict[str, str]) -> None:
        raw = _record_bytes(records.Metadata(name=name, metadata=data))
        self._metadata_indexes.append(records.MetadataIndex(offset=self._out.tell(), length=len(raw), name=name))
        self._out.write(raw)

    def close_chunk(self) -> None:
        """Write the open chunk and its message index (nothing if it holds no message)."""
        if not self._index:
            return
        data = bytes(self._chunk)
        compressed = self._compress(data)
        start = self._out.tell()
        chunk_raw = _record_bytes(
            records.Chunk(
                compression=self._compression,
                data=compressed,
                message_start_time=self._chunk_start,
                message_end_time=self._chunk_end,
                uncompressed_crc=zlib.crc32(data),
                uncompressed_size=len(data),
            )
        )
        self._out.write(chunk_raw)
        index_start = self._out.tell()
        offsets: dict[int, int] = {}
        parts = []
        pos = index_start
        for cid in sorted(self._index):
            pairs = np.asarray(self._index[cid], dtype="<u8").tobytes()
            self._counts[cid] += len(pairs) // 16
            head = _INDEX_HEAD.pack(OP_MESSAGE_INDEX, 2 + 4 + len(pairs), cid, len(pairs))
            offsets[cid] = pos
            pos += len(head) + len(pairs)
            parts += (head, pairs)
        self._out.write(b"".join(parts))
        self._chunk_indexes.append(
            records.ChunkIndex(
                message_start_time=self._chunk_start,
                message_end_time=self._chunk_end,
                chunk_start_offset=start,
                chunk_length=len(chunk_raw),
                message_index_offsets=offsets,
                message_index_length=pos - index_start,
                compression=self._compression,
                compressed_size=len(compressed),
                uncompressed_size=len(data),
            )
        )
        if self._first_ns is None or self._chunk_start < self._first_ns:
            self._first_ns = self._chunk_start
        self._last_ns = max(self._last_ns, self._chunk_end)
        self._chunk = bytearray()
        self._index = {}
        self._chunk_start = self._chunk_end = None

    def finish(self) -> None:
        """The last chunk, the data end, the summary and the footer."""
        self.close_chunk()
        # schemas or channels no message used are left out of the data, but in the summary
        self._write_record(records.DataEnd(data_section_crc=0))
        summary_start = self._out.tell()
        groups: list[tuple[int, list]] = [
            (records.Opcode.SCHEMA, self._schemas),
            (records.Opcode.CHANNEL, self._channels),
            (
                records.Opcode.STATISTICS,
                [
                    records.Statistics(
                        message_count=sum(self._counts.values()),
                        schema_count=len(self._schemas),
                        channel_count=len(self._channels),
                        attachment_count=0,
                        metadata_count=len(self._metadata_indexes),
                        chunk_count=len(self._chunk_indexes),
                        message_start_time=self._first_ns or 0,
                        message_end_time=self._last_ns,
                        channel_message_counts=dict(sorted(self._counts.items())),
                    )
                ],
            ),
            (records.Opcode.CHUNK_INDEX, self._chunk_indexes),
            (records.Opcode.METADATA_INDEX, self._metadata_indexes),
        ]
        summary = bytearray()
        offsets = []
        for opcode, group in groups:
            raw = b"".join(_record_bytes(r) for r in group)
            offsets.append(
                records.SummaryOffset(
                    group_opcode=opcode, group_start=summary_start + len(summary), group_length=len(raw)
                )
            )
            summary += raw
        summary_offset_start = summary_start + len(summary)
        summary += b"".join(_record_bytes(o) for o in offsets)
        crc = zlib.crc32(summary)
        crc = zlib.crc32(struct.pack("<BQQQ", records.Opcode.FOOTER, 20, summary_start, summary_offset_start), crc)
        self._out.write(summary)
        self._write_record(
            records.Footer(summary_start=summary_start, summary_offset_start=summary_offset_start, summary_crc=crc)
        )
        self._out.write(MCAP_MAGIC)

    def _write_record(self, record) -> None:
        self._out.write(_record_bytes(record))


def _has_zstd() -> bool:
    try:
        import zstandard  # noqa: F401
    except ImportError:
        return False
    return True


MCAP_MAGIC = b"\x89MCAP0\r\n"
OP_MESSAGE, OP_MESSAGE_INDEX = 0x05, 0x07
_MESSAGE_HEAD = struct.Struct("<BQHIQQ")  # opcode, length, channel, sequence, log_time, publish_time
_INDEX_HEAD = struct.Struct("<BQHI")  # opcode, length, channel, byte length of the (log_time, offset) pairs


def _record_bytes(record) -> bytes:
    b = RecordBuilder()
    record.write(b)
    return b.end()


def versions() -> dict[str, str]:
    from importlib.metadata import PackageNotFoundError, version

    out = {"python": sys.version.split()[0]}
    for name, dist in (("swarmbed", "swarmbed"), ("zenoh", "eclipse-zenoh"), ("mcap", "mcap")):
        try:
            out[name] = version(dist)
        except PackageNotFoundError:
            out[name] = "unknown"
    return out


# -- the process shell ---------------------------------------------------------------------


def add_arguments(p) -> None:
    from swarmbed.core.shell import add_process_arguments

    add_process_arguments(p, out=True)
    p.add_argument(
        "--compression",
        choices=("auto", "zstd", "lz4", "none"),
        default="auto",
        help="chunk compression; auto: zstd if the zstandard package is installed, else lz4",
    )
    p.add_argument(
        "--chunk-s",
        type=float,
        default=CHUNK_S,
        help="seconds of run per chunk: at most this much is lost to a SIGKILL",
    )
    p.add_argument(
        "--linger-s",
        type=float,
        default=0.5,
        help="on SIGTERM, keep recording until the bus has been quiet this long (at most 10x)",
    )


def run(args) -> int:
    from swarmbed.core import bus, credentials, shutdown
    from swarmbed.core.scenario import loads

    logging.basicConfig(level=logging.INFO, format="%(asctime)s recorder %(levelname)s %(message)s")
    scenario_path = Path(args.scenario)
    scenario_toml = scenario_path.read_text()
    scenario = loads(scenario_toml, str(scenario_path))
    out_dir = Path(args.out)
    (out_dir / "parts").mkdir(parents=True, exist_ok=True)
    keys = wire.Keys(args.run)

    stop = shutdown.on_signals()  # no lock in the handler: see swarmbed.core.shutdown

    session = bus.open_session(args.connect, credentials.load_secret(args.secret))
    mcap_path = out_dir / "run.mcap"
    f = open(mcap_path, "wb")
    t_wall0 = time.time_ns()
    core = Recorder(
        f,
        run=args.run,
        scenario=scenario,
        scenario_toml=scenario_toml,
        versions=versions(),
        start_ns=t_wall0,
        chunk_s=args.chunk_s,
        compression=args.compression,
    )
    lock = threading.Lock()
    busy_ns = 0  # time spent recording: the recorder's own cost per message
    last_rx = [time.monotonic()]

    def on_sample(key: str, payload: bytes) -> None:
        nonlocal busy_ns
        now = time.time_ns()
        with lock:
            t0 = time.perf_counter_ns()
            core.on_message(key, payload, now)
            busy_ns += time.perf_counter_ns() - t0
            last_rx[0] = time.monotonic()

    # Blocking in this callback is deliberate back-pressure: publishers use BLOCK, so a
    # slow disk slows the run down instead of losing messages.
    sub = bus.subscribe(session, keys.all, on_sample)
    token = bus.alive(session, keys, "recorder")  # the launcher's "ready": after the subscriber
    log.info("recording %s to %s", keys.all, mcap_path)
    try:
        while not stop.wait(0.2):
            with lock:
                core.on_wall_clock(time.time_ns())
        # The launcher stops everyone at once: take what is still in flight until the bus
        # has been quiet for a moment (bounded), then close.
        deadline = time.monotonic() + args.linger_s * 10
        while time.monotonic() < deadline and time.monotonic() - last_rx[0] < args.linger_s:
            time.sleep(args.linger_s / 5)  # the shell, not the core: waiting for the bus to drain
    finally:
        sub.undeclare()
        with lock:
            stats = core.finish()
        f.close()
        wall_s = (time.time_ns() - t_wall0) / 1e9
        counters = stats.to_json()
        total = counters["messages_total"]
        counters |= {
            "path": str(mcap_path),
            "wall_s": round(wall_s, 3),
            "busy_s": round(busy_ns / 1e9, 3),
            "us_per_message": round(busy_ns / 1e3 / total, 2) if total else None,
            "messages_per_s": round(total / wall_s, 1) if wall_s > 0 else None,
        }
        (out_dir / "parts" / "recorder.json").write_text(json.dumps(counters, indent=2) + "\n")
        log.info(
            "finalised %s: %d messages, %d gaps, %d malformed, %.1f MB",
            mcap_path,
            total,
            stats.gaps_total,
            stats.malformed,
            stats.bytes_written / 1e6,
        )
        try:
            token.undeclare()
        finally:
            session.close()
    return 0
