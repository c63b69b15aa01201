"""Reading a run's MCAP log back: for replay, for the report and for the tests.

`read_run(path)` gives a `RunLog`: every robot's true trajectory as numpy arrays, each
robot's telemetry, the events, the clock, the metadata (resolved scenario TOML, seed,
versions), the message counts, and `truncated` when the file ends early. With
`frames=True` it also collects the sensor frames and the delivered radio packets
(what the replay draws).

A recorder killed with SIGKILL leaves a file without summary or footer, perhaps with a
chunk cut in half. The reader walks the data section record by record, reads every
complete chunk, and stops at the first incomplete record with a warning: so it never
needs the summary, and a cut file costs at most the chunk being written.

It is its own small MCAP walker rather than `mcap.reader`, for speed: a 200-robot
minute holds ~2 million messages, most of them sensor frames and commands the report
never looks at, and the message index after each chunk lets it count those without
touching them (`mcap.reader` builds an object per message). The tests read the same
files with `mcap.reader` and the protobuf decoder as the independent check.
"""

from __future__ import annotations

import logging
import mmap
import struct
import zlib
from collections import defaultdict
from collections.abc import Callable, Iterator
from dataclasses import dataclass, field
from pathlib import Path

import msgspec
import numpy as np

from swarmbed.core import mcap_schemas as ms
from swarmbed.core import wire
from swarmbed.core.errors import UserError

log = logging.getLogger("swarmbed.tools.mcap_read")

MAGIC = b"\x89MCAP0\r\n"

OP_HEADER, OP_FOOTER, OP_SCHEMA, OP_CHANNEL, OP_MESSAGE, OP_CHUNK = 0x01, 0x02, 0x03, 0x04, 0x05, 0x06
OP_MESSAGE_INDEX, OP_METADATA, OP_DATA_END = 0x07, 0x0C, 0x0F

_REC = struct.Struct("<BQ")  # opcode, record length
_MSG = struct.Struct("<HIQQ")  # channel id, sequence, log_time, publish_time
_CHUNK = struct.Struct("<QQQI")  # start, end, uncompressed size, uncompressed crc
_U16 = struct.Struct("<H")
_U32 = struct.Struct("<I")
_U64 = struct.Struct("<Q")

_KIND_OF_SCHEMA = {ms.schema_name(k): k for k in ms.WIRE_TYPES}


class McapReadError(UserError, ValueError):
    """Not an MCAP file, or damaged before its first complete chunk (bad input: `swarmbed`
    says so in one line and exits 2)."""


@dataclass
class ChannelInfo:
    id: int
    topic: str
    message_encoding: str
    schema_name: str
    kind: wire.Kind | None  # the wire kind of a JSON channel; None for the viewer views
    count: int = 0


Handler = Callable[[ChannelInfo, int, int, int, memoryview], None]  # channel, log_ns, publish_ns, seq, data


@dataclass
class Scan:
    """What a walk over the file found besides the messages."""

    path: Path
    channels: dict[int, ChannelInfo] = field(default_factory=dict)
    metadata: dict[str, dict[str, str]] = field(default_factory=dict)
    chunks: int = 0
    truncated: bool = False  # the recorder did not finalise the file (killed): data may be missing
    damaged_chunks: int = 0
    warnings: list[str] = field(default_factory=list)

    def warn(self, text: str) -> None:
        self.warnings.append(text)
        log.warning("%s: %s", self.path, text)

    @property
    def counts_by_topic(self) -> dict[str, int]:
        out: dict[str, int] = defaultdict(int)
        for c in self.channels.values():
            out[c.topic] += c.count
        return dict(out)


def scan(path: str | Path, wanted: Callable[[ChannelInfo], bool], handler: Handler) -> Scan:
    """Walk the file; call `handler` for every message on a channel `wanted` accepts.

    Messages of one channel arrive in the order they were written; messages of
    different channels may interleave differently (a chunk is read channel by channel
    when its message index allows).
    """
    path = Path(path)
    result = Scan(path)
    with open(path, "rb") as f:
        size = f.seek(0, 2)
        if size < len(MAGIC) or _read_magic(f) != MAGIC:
            raise McapReadError(f"{path}: not an MCAP file (bad magic); expected a swarmbed run.mcap")
        with mmap.mmap(f.fileno(), 0, access=mmap.ACCESS_READ) as buf:
            _Walker(buf, size, result, wanted, handler).walk()
    return result


def _read_magic(f) -> bytes:
    f.seek(0)
    return f.read(len(MAGIC))


class _Walker:
    def __init__(self, buf, size: int, result: Scan, wanted, handler):
        self.buf, self.size, self.r = buf, size, result
        self.wanted_fn, self.handler = wanted, handler
        self.schemas: dict[int, str] = {}
        self.wanted: dict[int, bool] = {}

    def walk(self) -> None:
        buf, size, r = self.buf, self.size, self.r
        pos = len(MAGIC)
        while True:
            if pos + 9 > size:
                r.truncated = True
                break
            op, n = _REC.unpack_from(buf, pos)
            body, end = pos + 9, pos + 9 + n
            if end > size:
                r.truncated = True
                break
            if op == OP_CHUNK:
                # the message indexes of this chunk follow it directly
                # the message indexes of this chunk follow it directly; they are whole only if
                # another record starts after them (a cut file may end inside them)
                indexes: dict[int, list[int]] = {}
                nxt, whole = end, False
                while nxt + 9 <= size:
                    op2, n2 = _REC.unpack_from(buf, nxt)
                    if op2 != OP_MESSAGE_INDEX:
                        whole = True
                        break
                    if nxt + 9 + n2 > size:
                        break
                    cid = _U16.unpack_from(buf, nxt + 9)[0]
                    (nbytes,) = _U32.unpack_from(buf, nxt + 11)
                    offs = np.frombuffer(buf, "<u8", nbytes // 8, nxt + 15)[1::2]
                    indexes[cid] = offs.tolist()
                    nxt += 9 + n2
                self._chunk(body, end, indexes if whole else {})
                pos = nxt
                continue
            if op == OP_DATA_END:
                # the data is whole; a file cut in its summary still lacks the closing magic
                footer = size - len(MAGIC) - 29
                if bytes(buf[size - len(MAGIC) :]) != MAGIC or footer < end or buf[footer] != OP_FOOTER:
                    r.truncated = True
                    r.warn(
                        "the file has all its data but no intact summary (the recorder was killed while finalising it)"
                    )
                    return
                break
            if op == OP_METADATA:
                name, p = _string(buf, body)
                r.metadata[name] = _map(buf, p)
            elif op in (OP_SCHEMA, OP_CHANNEL, OP_MESSAGE):
                self._record(op, buf, body, end)
            pos = end
        if r.truncated:
            r.warn(f"the file ends early (the recorder was killed?): read {r.chunks} complete chunks, the rest is lost")
        if r.chunks == 0 and not r.channels:
            raise McapReadError(f"{r.path}: no complete chunk (the recorder died before its first second)")

    def _chunk(self, body: int, end: int, indexes: dict[int, list[int]]) -> None:
        buf, r = self.buf, self.r
        _start, _end, usize, crc = _CHUNK.unpack_from(buf, body)
        compression, p = _string(buf, body + _CHUNK.size)
        (nrec,) = _U64.unpack_from(buf, p)
        data = buf[p + 8 : p + 8 + nrec]
        try:
            if compression == "lz4":
                import lz4.frame

                data = lz4.frame.decompress(data)
            elif compression == "zstd":
                import zstandard

                data = zstandard.ZstdDecompressor().decompress(data, max_output_size=usize)
            elif compression:
                raise McapReadError(f"unknown chunk compression {compression!r}")
            if crc and zlib.crc32(data) != crc:
                raise McapReadError("CRC mismatch")
        except Exception as exc:
            r.damaged_chunks += 1
            r.warn(f"chunk at byte {body - 9} is damaged ({exc}): skipped")
            return
        r.chunks += 1
        mv = memoryview(data)
        if indexes and all(cid in r.channels for cid in indexes):
            for cid, offsets in indexes.items():
                ch = r.channels[cid]
                ch.count += len(offsets)
                if self.wanted[cid]:
                    for off in offsets:
                        n = _U64.unpack_from(mv, off + 1)[0]
                        c, seq, lt, pt = _MSG.unpack_from(mv, off + 9)
                        self.handler(ch, lt, pt, seq, mv[off + 9 + _MSG.size : off + 9 + n])
            return
        # a chunk that declares channels, or whose index is missing: record by record
        pos, size = 0, len(data)
        while pos + 9 <= size:
            op, n = _REC.unpack_from(mv, pos)
            self._record(op, mv, pos + 9, pos + 9 + n)
            pos += 9 + n

    def _record(self, op: int, buf, body: int, end: int) -> None:
        r = self.r
        if op == OP_MESSAGE:
            cid, seq, lt, pt = _MSG.unpack_from(buf, body)
            ch = r.channels.get(cid)
            if ch is None:
                return  # a message before its channel: not written by our recorder
            ch.count += 1
            if self.wanted[cid]:
                self.handler(ch, lt, pt, seq, memoryview(buf)[body + _MSG.size : end])
        elif op == OP_CHANNEL:
            cid, sid = struct.unpack_from("<HH", buf, body)
            topic, p = _string(buf, body + 4)
            enc, p = _string(buf, p)
            name = self.schemas.get(sid, "")
            ch = ChannelInfo(cid, topic, enc, name, _KIND_OF_SCHEMA.get(name))
            r.channels[cid] = ch
            self.wanted[cid] = bool(self.wanted_fn(ch))
        elif op == OP_SCHEMA:
            (sid,) = _U16.unpack_from(buf, body)
            name, _ = _string(buf, body + 2)
            self.schemas[sid] = name


def _string(buf, pos: int) -> tuple[str, int]:
    (n,) = _U32.unpack_from(buf, pos)
    return bytes(buf[pos + 4 : pos + 4 + n]).decode(), pos + 4 + n


def _map(buf, pos: int) -> dict[str, str]:
    (n,) = _U32.unpack_from(buf, pos)
    end, p, out = pos + 4 + n, pos + 4, {}
    while p < end:
        k, p = _string(buf, p)
        v, p = _string(buf, p)
        out[k] = v
    return out


# -- the run, as arrays ------------------------------------------------------------------


@dataclass
class Track:
    """One robot's true state at every truth frame that has it."""

    tick: np.ndarray  # int64
    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    z_m: np.ndarray
    yaw_rad: np.ndarray
    roll_rad: np.ndarray
    pitch_rad: np.ndarray
    vx_ms: np.ndarray
    vy_ms: np.ndarray
    vz_ms: np.ndarray
    battery_frac: np.ndarray
    energy_j: np.ndarray
    state: np.ndarray  # int8, wire.RobotState

    def __len__(self) -> int:
        return len(self.tick)


@dataclass
class TelemetryTrack:
    """One robot's telemetry messages, in tick order."""

    tick: np.ndarray
    role: np.ndarray  # int8, wire.Role
    ref_beacon: np.ndarray
    hops_fwd: np.ndarray
    hops_rev: np.ndarray
    hops_event: np.ndarray
    mode: list[str]
    waypoint_b: list[list[float]]
    terms: dict[str, np.ndarray]  # NaN where a message lacks the term

    def __len__(self) -> int:
        return len(self.tick)


@dataclass
class EventRecord:
    log_ns: int
    tick: int
    sim_time_s: float
    source: str
    kind: str
    robots: list[int]
    detail: dict


@dataclass
class SenseFrames:
    """One robot's sensor frames (`frames=True`)."""

    tick: np.ndarray
    altitude_m: np.ndarray
    ceiling_m: np.ndarray
    battery_frac: np.ndarray
    flags: np.ndarray
    proximity_m: np.ndarray  # (frames, N) ; N = 8 in the paper
    det_tick: np.ndarray  # every IR detection, flat (bearings: `scan` the sense channels)
    det_emitter: np.ndarray
    det_range_m: np.ndarray


@dataclass
class Packets:
    """Every delivered radio packet, flat (`frames=True`)."""

    tick: np.ndarray  # delivery tick
    receiver: np.ndarray
    sender: np.ndarray
    medium: np.ndarray
    tick_sent: np.ndarray
    payload_bytes: np.ndarray


@dataclass
class RunLog:
    path: Path
    metadata: dict[str, dict[str, str]]
    truth: dict[int, Track]
    telemetry: dict[int, TelemetryTrack]
    events: list[EventRecord]
    clock_tick: np.ndarray
    clock_log_ns: np.ndarray
    clock_state: np.ndarray
    counts: dict[str, int]  # messages by channel kind ("sense", "truth", ...) and by view ("/tf", ...)
    topics: dict[str, int]  # messages by channel topic
    truncated: bool
    warnings: list[str]
    chunks: int
    sense: dict[int, SenseFrames] = field(default_factory=dict)
    packets: Packets | None = None

    @property
    def info(self) -> dict[str, str]:
        return self.metadata.get("swarmbed", {})

    @property
    def scenario_toml(self) -> str:
        return self.info.get("scenario_toml", "")

    @property
    def run(self) -> str:
        return self.info.get("run", "")

    @property
    def seed(self) -> int | None:
        s = self.info.get("seed")
        return int(s) if s is not None else None

    @property
    def recorder_counters(self) -> dict:
        """The recorder's own counters (gaps, malformed, ...); empty in a truncated file."""
        import json

        raw = self.metadata.get("swarmbed.recorder", {}).get("counters_json")
        return json.loads(raw) if raw else {}

    def scenario(self, *, strict: bool = False):
        """The run's scenario, from the metadata.

        A log outlives the code that wrote it: when its scenario no longer loads (a field
        renamed since), only the parts a viewer needs are kept (room, robots, swarm,
        targets, airframe), with a warning; `strict=True` raises instead.
        """
        import tomllib

        from swarmbed.core.scenario import Scenario, loads
        from swarmbed.core.schema import ConfigError, build

        where = f"{self.path} (metadata)"
        try:
            return loads(self.scenario_toml, where)
        except ConfigError as exc:
            if strict:
                raise
            self.warnings.append(
                f"the log's scenario does not load with this version ({exc}); using its room and robots only"
            )
            log.warning("%s", self.warnings[-1])
        data = tomllib.loads(self.scenario_toml)
        keep = {
            k: data[k]
            for k in ("name", "description", "duration_s", "seed", "clock", "room", "robots", "swarm", "targets")
            if k in data
        }
        if "airframe" in data.get("world", {}):
            keep["world"] = {"airframe": data["world"]["airframe"]}
        try:
            return build(Scenario, keep, where)
        except ConfigError as exc:
            self.warnings.append(f"not even the room loads ({exc}): drawing the robots in an empty room")
            log.warning("%s", self.warnings[-1])
            return Scenario(name=self.info.get("scenario_name", "unknown"))

    @property
    def robot_ids(self) -> list[int]:
        return sorted(self.truth)

    @property
    def last_tick(self) -> int:
        ticks = [int(t.tick[-1]) for t in self.truth.values() if len(t)]
        return max(ticks, default=-1)


class _DetLite(msgspec.Struct):
    emitter_id: int
    range_m: float


class _SenseLite(msgspec.Struct):
    """The part of a sensor frame the replay draws: decoding less is what makes frames=True fast."""

    robot_id: int
    tick: int
    detections: list[_DetLite]
    proximity_m: list[float]
    altitude_m: float
    ceiling_m: float
    flags: int
    battery_frac: float


class _PacketLite(msgspec.Struct):
    sender_id: int
    medium: int
    tick_sent: int
    payload: str  # base64 in the JSON: only its length is needed


class _RxLite(msgspec.Struct):
    robot_id: int
    tick: int
    packets: list[_PacketLite]


_SENSE_LITE = msgspec.json.Decoder(_SenseLite)
_RX_LITE = msgspec.json.Decoder(_RxLite)


def read_run(path: str | Path, *, frames: bool = False) -> RunLog:
    """The run in `path` as arrays; `frames` adds the sensor frames and radio packets."""
    K = wire.Kind
    dec = dict(ms.JSON_DECODERS)
    dec[K.SENSE], dec[K.RX] = _SENSE_LITE, _RX_LITE
    astuple = msgspec.structs.astuple
    truth_ticks: list[tuple[int, float, int]] = []  # tick, time, robots in the frame
    truth_rows: list[tuple] = []  # one RobotTruth tuple per robot per frame
    tele_rows: dict[int, list] = defaultdict(list)
    events: list[EventRecord] = []
    clock: list[tuple[int, int, int]] = []
    sense_rows: dict[int, list] = defaultdict(list)
    packet_rows: list[tuple] = []
    wanted_kinds = {K.TRUTH, K.TELEMETRY, K.EVENT, K.CLOCK} | ({K.SENSE, K.RX} if frames else set())

    def handle(ch: ChannelInfo, log_ns: int, _pub: int, _seq: int, data: memoryview) -> None:
        kind = ch.kind
        try:
            m = dec[kind].decode(data)
        except msgspec.DecodeError as exc:
            raise McapReadError(f"{path}: bad {kind.name} JSON on {ch.topic}: {exc}") from None
        if kind == K.TRUTH:
            truth_ticks.append((m.tick, m.sim_time_s, len(m.robots)))
            truth_rows.extend(astuple(r) for r in m.robots)
        elif kind == K.TELEMETRY:
            tele_rows[m.robot_id].append(m)
        elif kind == K.SENSE:
            sense_rows[m.robot_id].append(m)
        elif kind == K.RX:
            tick, k = m.tick, m.robot_id
            for p in m.packets:
                b64 = p.payload
                n = len(b64) * 3 // 4 - (2 if b64.endswith("==") else 1 if b64.endswith("=") else 0)
                packet_rows.append((tick, k, p.sender_id, p.medium, p.tick_sent, n))
        elif kind == K.EVENT:
            events.append(EventRecord(log_ns, m.tick, m.sim_time_s, m.source, m.kind, list(m.robots), dict(m.detail)))
        elif kind == K.CLOCK:
            clock.append((m.tick, log_ns, m.state))

    s = scan(path, lambda ch: ch.kind in wanted_kinds, handle)

    counts: dict[str, int] = defaultdict(int)
    for ch in s.channels.values():
        counts[ms.CHANNEL_KIND[ch.kind] if ch.kind is not None else ch.topic] += ch.count
    events.sort(key=lambda e: (e.tick, e.log_ns))
    clock.sort()
    clock_arr = np.array(clock, np.int64).reshape(-1, 3)
    return RunLog(
        path=Path(path),
        metadata=s.metadata,
        truth=_tracks(truth_ticks, truth_rows),
        telemetry={k: _telemetry(rows) for k, rows in sorted(tele_rows.items())},
        events=events,
        clock_tick=clock_arr[:, 0],
        clock_log_ns=clock_arr[:, 1],
        clock_state=clock_arr[:, 2],
        counts=dict(counts),
        topics=s.counts_by_topic,
        truncated=s.truncated,
        warnings=s.warnings,
        chunks=s.chunks,
        sense={k: _sense(rows) for k, rows in sorted(sense_rows.items())} if frames else {},
        packets=_packets(packet_rows) if frames else None,
    )


# RobotTruth's fields, in order, after the frame's tick and time
_TRUTH_FIELDS = [f.name for f in msgspec.structs.fields(wire.RobotTruth)]


def _tracks(frames: list[tuple[int, float, int]], rows: list[tuple]) -> dict[int, Track]:
    """Every robot's rows of all truth frames, split by robot and sorted by tick."""
    if not rows:
        return {}
    a = np.array(rows, np.float64)
    f = np.array(frames, np.float64).reshape(-1, 3)
    n = f[:, 2].astype(np.int64)
    tick, t_s = np.repeat(f[:, 0], n).astype(np.int64), np.repeat(f[:, 1], n)
    col = {name: a[:, i] for i, name in enumerate(_TRUTH_FIELDS)}
    rid = col.pop("robot_id").astype(np.int64)
    order = np.lexsort((tick, rid))
    rid, tick, t_s = rid[order], tick[order], t_s[order]
    col = {name: v[order] for name, v in col.items()}
    bounds = np.flatnonzero(np.diff(rid)) + 1
    out = {}
    for lo, hi in zip(np.r_[0, bounds], np.r_[bounds, len(rid)], strict=True):
        sl = slice(lo, hi)
        out[int(rid[lo])] = Track(
            tick=tick[sl],
            t_s=t_s[sl],
            **{name: v[sl] for name, v in col.items() if name != "state"},
            state=col["state"][sl].astype(np.int8),
        )
    return out


def _telemetry(rows: list) -> TelemetryTrack:
    rows.sort(key=lambda m: m.tick)
    ints = np.array(
        [(m.tick, m.role, m.ref_beacon, m.hops_fwd, m.hops_rev, m.hops_event) for m in rows], np.int64
    ).reshape(-1, 6)
    # messages mostly carry the same terms: group by their names, one array per group
    groups: dict[tuple, list[int]] = defaultdict(list)
    for i, m in enumerate(rows):
        groups[tuple(m.terms)].append(i)
    names = sorted({n for g in groups for n in g})
    terms = {n: np.full(len(rows), np.nan) for n in names}
    for g, idx in groups.items():
        if g:
            vals = np.array([tuple(rows[i].terms.values()) for i in idx], np.float64)
            for j, n in enumerate(g):
                terms[n][idx] = vals[:, j]
    return TelemetryTrack(
        tick=ints[:, 0],
        role=ints[:, 1].astype(np.int8),
        ref_beacon=ints[:, 2],
        hops_fwd=ints[:, 3],
        hops_rev=ints[:, 4],
        hops_event=ints[:, 5],
        mode=[m.mode for m in rows],
        waypoint_b=[list(m.waypoint_b) for m in rows],
        terms=terms,
    )


def _sense(rows: list) -> SenseFrames:
    rows.sort(key=lambda m: m.tick)
    n_prox = max((len(m.proximity_m) for m in rows), default=0)
    try:
        prox = np.array([m.proximity_m for m in rows], np.float64).reshape(len(rows), n_prox)
    except ValueError:  # frames with fewer rays (a failed sensor): pad with NaN
        prox = np.full((len(rows), n_prox), np.nan)
        for i, m in enumerate(rows):
            prox[i, : len(m.proximity_m)] = m.proximity_m
    ticks = np.array([m.tick for m in rows], np.int64)
    n_det = np.array([len(m.detections) for m in rows], np.int64)
    det = np.array([(d.emitter_id, d.range_m) for m in rows for d in m.detections], np.float64).reshape(-1, 2)
    return SenseFrames(
        tick=ticks,
        altitude_m=np.array([m.altitude_m for m in rows]),
        ceiling_m=np.array([m.ceiling_m for m in rows]),
        battery_frac=np.array([m.battery_frac for m in rows]),
        flags=np.array([m.flags for m in rows], np.int64),
        proximity_m=prox,
        det_tick=np.repeat(ticks, n_det),
        det_emitter=det[:, 0].astype(np.int64),
        det_range_m=det[:, 1],
    )


def _packets(rows: list[tuple]) -> Packets:
    a = np.array(rows, np.int64).reshape(-1, 6)
    return Packets(*(a[:, i] for i in range(6)))


def iter_messages(
    path: str | Path, topics: Callable[[str], bool] | None = None
) -> Iterator[tuple[str, int, int, object]]:
    """(topic, log_ns, publish_ns, decoded message) of the JSON channels, for ad-hoc analysis.

    Collects into a list first (the walker is callback-driven); for big runs prefer
    `read_run` or `scan` with a handler.
    """
    out: list = []
    dec = ms.JSON_DECODERS

    def handle(ch, log_ns, pub, _seq, data):
        out.append((ch.topic, log_ns, pub, dec[ch.kind].decode(data)))

    scan(path, lambda ch: ch.kind is not None and (topics is None or topics(ch.topic)), handle)
    return iter(out)
