"""What every channel of a run's MCAP log holds, in schemas that tools read without our code.

A run's log has two kinds of channels:

* one per Zenoh key, named after the key without its `swarmbed/<run>/` prefix
  (`clock`, `truth`, `robot/3/sense`, `radio/rx/3`, `events`, ...): every wire message
  as JSON objects (field names, not the wire's positional arrays), with a JSON Schema
  (`jsonschema` encoding, named `swarmbed.<Message>`) derived from the wire structs.
  Any MCAP reader decodes them; `mcap_read` decodes them straight into typed structs.
* a few views for viewers, as Foxglove well-known protobuf schemas:
  `/tf` (`foxglove.FrameTransforms`: each robot's true pose, parent `world`, child
  `robot/K`), `/robots/points` (`foxglove.PointCloud`: the robots' positions coloured by
  role), `/room` (`foxglove.SceneUpdate`: walls, ceiling perch areas, floor,
  targets), `/robots` (`foxglove.SceneUpdate`: a body per robot, locked to its frame,
  coloured by role) and `/log` (`foxglove.Log`: the events). Foxglove draws them as
  they are; `rerun run.mcap` turns `/tf` into `Transform3D`s, `/robots/points` into
  `Points3D` and `/log` into a `TextLog` (it has no `SceneUpdate` decoder).

This module builds the schemas and converts messages; it opens no file.
"""

from __future__ import annotations

import functools
import json
import math
import types
import typing
from collections.abc import Callable
from typing import Any

import msgspec
import numpy as np
from foxglove_schemas_protobuf.Color_pb2 import Color
from foxglove_schemas_protobuf.FrameTransforms_pb2 import FrameTransforms
from foxglove_schemas_protobuf.Log_pb2 import Log
from foxglove_schemas_protobuf.PackedElementField_pb2 import PackedElementField
from foxglove_schemas_protobuf.PointCloud_pb2 import PointCloud
from foxglove_schemas_protobuf.Pose_pb2 import Pose
from foxglove_schemas_protobuf.SceneUpdate_pb2 import SceneUpdate
from mcap_protobuf.schema import build_file_descriptor_set

from swarmbed.core import wire
from swarmbed.core.scenario import Room, Scenario, Target

JSON_ENCODING = "json"
JSONSCHEMA_ENCODING = "jsonschema"
PROTOBUF_ENCODING = "protobuf"

TOPIC_TF = "/tf"
TOPIC_ROOM = "/room"
TOPIC_ROBOTS = "/robots"
TOPIC_POINTS = "/robots/points"
TOPIC_LOG = "/log"
WORLD_FRAME = "world"

# Every wire message, by kind. A kind added to `wire` without a line here fails the tests.
WIRE_TYPES: dict[wire.Kind, type] = {
    cls.KIND: cls
    for cls in (
        wire.Clock,
        wire.Sense,
        wire.Cmd,
        wire.Tx,
        wire.Rx,
        wire.RadioTick,
        wire.Barrier,
        wire.Truth,
        wire.Telemetry,
        wire.Event,
        wire.Control,
    )
}

# The "channel kind" of a wire kind, as counted in recorder.json and RunLog.counts.
CHANNEL_KIND: dict[wire.Kind, str] = {
    wire.Kind.CLOCK: "clock",
    wire.Kind.SENSE: "sense",
    wire.Kind.CMD: "cmd",
    wire.Kind.TX: "tx",
    wire.Kind.RX: "rx",
    wire.Kind.RADIO_TICK: "radio_tick",
    wire.Kind.BARRIER: "barrier",
    wire.Kind.TRUTH: "truth",
    wire.Kind.TELEMETRY: "telemetry",
    wire.Kind.EVENT: "events",
    wire.Kind.CONTROL: "control",
}

ROLE_NAMES = ("base", "beacon", "explorer")  # wire.Role order
ROLE_RGBA: dict[str, tuple[float, float, float, float]] = {
    "base": (0.85, 0.2, 0.2, 1.0),
    "beacon": (0.95, 0.65, 0.1, 1.0),
    "explorer": (0.2, 0.45, 0.95, 1.0),
}
STATE_NAMES = tuple(s.name.lower() for s in wire.RobotState)


# -- JSON mirrors of the wire structs --------------------------------------------------
#
# The wire structs are msgpack *arrays* (array_like=True) to keep the bus compact; a JSON
# reader wants named fields. A mirror is the same struct without array_like, built from
# the wire struct's own fields, so the two cannot drift apart.

_MIRRORS: dict[type, type] = {}


def mirror(cls: type) -> type:
    """The named-field (JSON object) twin of a wire struct, nested structs mirrored too."""
    if cls in _MIRRORS:
        return _MIRRORS[cls]
    hints = typing.get_type_hints(cls)
    fields: list[tuple[Any, ...]] = []
    for f in msgspec.structs.fields(cls):
        t = _mirror_type(hints[f.name])
        if f.default is not msgspec.NODEFAULT:
            fields.append((f.name, t, f.default))
        elif f.default_factory is not msgspec.NODEFAULT:
            fields.append((f.name, t, msgspec.field(default_factory=f.default_factory)))
        else:
            fields.append((f.name, t))
    m = msgspec.defstruct(cls.__name__, fields, module=__name__)
    m.__doc__ = cls.__doc__
    _MIRRORS[cls] = m
    return m


def _mirror_type(t: Any) -> Any:
    if issubclass_struct(t):
        return mirror(t)
    if typing.get_origin(t) is list:
        # GenericAlias, what list[...] makes, written out: the argument is computed here
        return types.GenericAlias(list, (_mirror_type(typing.get_args(t)[0]),))
    if typing.get_origin(t) is dict:
        k, v = typing.get_args(t)
        return types.GenericAlias(dict, (k, _mirror_type(v)))
    if t is float:
        # JSON has no NaN or infinity: msgspec writes them as null, so a float may read back as
        # null (None; numpy turns it into NaN) — a telemetry term that is NaN must not make a log unreadable
        return float | None
    return t


def _converter(cls: type) -> Callable[[Any], Any]:
    """wire struct -> its mirror, by position (the fields are the same, in the same order).

    Twice as fast as `msgspec.convert(..., from_attributes=True)`, and the wire message
    was validated when it was decoded.
    """
    m = mirror(cls)
    hints = typing.get_type_hints(cls)
    nested = []
    for i, f in enumerate(msgspec.structs.fields(cls)):
        t = hints[f.name]
        if typing.get_origin(t) is list and issubclass_struct(typing.get_args(t)[0]):
            nested.append((i, _converter(typing.get_args(t)[0])))
    astuple = msgspec.structs.astuple
    if not nested:
        return lambda msg: m(*astuple(msg))

    def convert(msg: Any) -> Any:
        values = list(astuple(msg))
        for i, conv in nested:
            values[i] = [conv(x) for x in values[i]]
        return m(*values)

    return convert


def issubclass_struct(t: Any) -> bool:
    return isinstance(t, type) and issubclass(t, msgspec.Struct)


JSON_TYPES: dict[wire.Kind, type] = {kind: mirror(cls) for kind, cls in WIRE_TYPES.items()}
_TO_MIRROR = {kind: _converter(cls) for kind, cls in WIRE_TYPES.items()}
_JSON_ENCODER = msgspec.json.Encoder()
JSON_DECODERS: dict[wire.Kind, msgspec.json.Decoder[Any]] = {
    kind: msgspec.json.Decoder(t) for kind, t in JSON_TYPES.items()
}


def to_json(msg: Any) -> bytes:
    """A decoded wire message as one JSON object (what the log stores)."""
    return _JSON_ENCODER.encode(_TO_MIRROR[msg.KIND](msg))


def schema_name(kind: wire.Kind) -> str:
    return f"swarmbed.{WIRE_TYPES[kind].__name__}"


def json_schema(kind: wire.Kind) -> bytes:
    """A self-contained JSON Schema of one message kind (no `$ref`: some viewers ignore them)."""
    raw = msgspec.json.schema(JSON_TYPES[kind])
    defs = raw.get("$defs", {})

    def inline(node: Any) -> Any:
        if isinstance(node, dict):
            if "$ref" in node:
                return inline(defs[node["$ref"].rsplit("/", 1)[-1]])
            return {k: inline(v) for k, v in node.items()}
        if isinstance(node, list):
            return [inline(v) for v in node]
        return node

    schema = inline(raw)
    schema["$schema"] = "https://json-schema.org/draft/2020-12/schema"
    schema["title"] = schema_name(kind)
    return json.dumps(schema, sort_keys=True).encode()


def topic_of(key: str, keys: wire.Keys) -> str:
    """The MCAP topic of a Zenoh key: the key without `swarmbed/<run>/`."""
    prefix = keys.prefix + "/"
    if not key.startswith(prefix):
        raise wire.WireError(f"key {key!r} is not under {prefix!r}")
    return key[len(prefix) :]


# -- Foxglove protobuf views -------------------------------------------------------------

PROTO_TYPES = {
    TOPIC_TF: FrameTransforms,
    TOPIC_ROOM: SceneUpdate,
    TOPIC_ROBOTS: SceneUpdate,
    TOPIC_POINTS: PointCloud,
    TOPIC_LOG: Log,
}


def proto_schema(message_class: Any) -> tuple[str, bytes]:
    """(schema name, serialized FileDescriptorSet) of a protobuf message class."""
    return message_class.DESCRIPTOR.full_name, build_file_descriptor_set(message_class).SerializeToString()


def quaternion_xyzw(roll_rad: float, pitch_rad: float, yaw_rad: float) -> tuple[float, float, float, float]:
    """Rz(yaw)·Ry(pitch)·Rx(roll) as a unit quaternion (x, y, z, w); world z up, yaw CCW from +x."""
    cr, sr = math.cos(roll_rad / 2), math.sin(roll_rad / 2)
    cp, sp = math.cos(pitch_rad / 2), math.sin(pitch_rad / 2)
    cy, sy = math.cos(yaw_rad / 2), math.sin(yaw_rad / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def quaternions_xyzw(roll_rad: np.ndarray, pitch_rad: np.ndarray, yaw_rad: np.ndarray) -> tuple[np.ndarray, ...]:
    """`quaternion_xyzw` over arrays."""
    cr, sr = np.cos(roll_rad / 2), np.sin(roll_rad / 2)
    cp, sp = np.cos(pitch_rad / 2), np.sin(pitch_rad / 2)
    cy, sy = np.cos(yaw_rad / 2), np.sin(yaw_rad / 2)
    return (
        sr * cp * cy - cr * sp * sy,
        cr * sp * cy + sr * cp * sy,
        cr * cp * sy - sr * sp * cy,
        cr * cp * cy + sr * sp * sy,
    )


def robot_frame(robot_id: int) -> str:
    return f"robot/{robot_id}"


def frame_transforms(truth: Any, stamp_ns: int) -> bytes:
    """`foxglove.FrameTransforms`: every robot's true pose in `world`, serialized.

    Stamped with the receive time (the message's log_time) because Foxglove looks
    transforms up at its playback time, which is log time; the simulated time is in the
    message's publish_time and in the `truth` channel.

    Written straight in protobuf wire format: the generated classes take ~7 µs a robot,
    this ~1 µs, which matters at 200 robots × 50 Hz. `tests/unit/test_recorder_core.py`
    checks it against the protobuf parser.
    """
    robots = truth.robots
    if not robots:
        return b""
    sec, nsec = divmod(stamp_ns, 1_000_000_000)
    ts = b"\x08" + _varint(sec) + b"\x10" + _varint(nsec)
    head = b"\x0a" + _varint(len(ts)) + ts + _PARENT_FIELD
    pose = np.array([(r.x_m, r.y_m, r.z_m, r.roll_rad, r.pitch_rad, r.yaw_rad) for r in robots], np.float64)
    rec = np.empty(len(robots), _POSE_DTYPE)
    rec[...] = _POSE_TEMPLATE  # the constant tags and lengths
    rec["x"], rec["y"], rec["z"] = pose[:, 0], pose[:, 1], pose[:, 2]
    rec["qx"], rec["qy"], rec["qz"], rec["qw"] = quaternions_xyzw(pose[:, 3], pose[:, 4], pose[:, 5])
    raw = rec.tobytes()
    n = _POSE_DTYPE.itemsize
    parts = []
    for i, r in enumerate(robots):
        body = head + _child_field(r.robot_id) + raw[i * n : (i + 1) * n]
        parts.append(b"\x0a" + _varint(len(body)) + body)
    return b"".join(parts)


def _varint(n: int) -> bytes:
    if n < 0x80:
        return _SMALL_VARINTS[n]
    out = bytearray()
    while True:
        low, n = n & 0x7F, n >> 7
        if n:
            out.append(low | 0x80)
        else:
            out.append(low)
            return bytes(out)


_SMALL_VARINTS = [bytes((i,)) for i in range(0x80)]
_PARENT_FIELD = b"\x12" + _varint(len(WORLD_FRAME)) + WORLD_FRAME.encode()
# translation (field 4, a Vector3 of 3 doubles) and rotation (field 5, a Quaternion of
# 4 doubles) of one FrameTransform, as a packed record: tag, length, then tag + double each.
_POSE_DTYPE = np.dtype(
    [
        ("t4", "u1"),
        ("l4", "u1"),
        ("tx", "u1"),
        ("x", "<f8"),
        ("ty", "u1"),
        ("y", "<f8"),
        ("tz", "u1"),
        ("z", "<f8"),
        ("t5", "u1"),
        ("l5", "u1"),
        ("tqx", "u1"),
        ("qx", "<f8"),
        ("tqy", "u1"),
        ("qy", "<f8"),
        ("tqz", "u1"),
        ("qz", "<f8"),
        ("tqw", "u1"),
        ("qw", "<f8"),
    ]
)
_POSE_TEMPLATE = np.zeros((), _POSE_DTYPE)
for _name, _tag in (
    ("t4", 0x22),
    ("l4", 27),
    ("tx", 0x09),
    ("ty", 0x11),
    ("tz", 0x19),
    ("t5", 0x2A),
    ("l5", 36),
    ("tqx", 0x09),
    ("tqy", 0x11),
    ("tqz", 0x19),
    ("tqw", 0x21),
):
    _POSE_TEMPLATE[_name] = _tag


@functools.lru_cache(maxsize=4096)
def _child_field(robot_id: int) -> bytes:
    name = robot_frame(robot_id).encode()
    return b"\x1a" + _varint(len(name)) + name


_POINT_DTYPE = np.dtype(
    [("x", "<f4"), ("y", "<f4"), ("z", "<f4"), ("red", "u1"), ("green", "u1"), ("blue", "u1"), ("alpha", "u1")]
)
assert _POINT_DTYPE.names is not None and _POINT_DTYPE.fields is not None  # a structured dtype
_POINT_FIELDS = [
    PackedElementField(
        name=name,
        offset=_POINT_DTYPE.fields[name][1],
        type=PackedElementField.FLOAT32 if name in "xyz" else PackedElementField.UINT8,
    )
    for name in _POINT_DTYPE.names
]
_ROLE_RGBA8 = {role: tuple(round(255 * c) for c in rgba) for role, rgba in ROLE_RGBA.items()}


def robot_points(truth: Any, roles: dict[int, str], stamp_ns: int) -> bytes:
    """`foxglove.PointCloud` of every robot's position, coloured by role.

    Redundant with `/tf`, on purpose: transforms alone draw nothing in Rerun's MCAP
    import, this cloud shows the swarm moving in `rerun run.mcap` and in Foxglove alike.
    """
    pts = np.zeros(len(truth.robots), _POINT_DTYPE)
    if len(pts):
        xyz = np.array([(r.x_m, r.y_m, r.z_m) for r in truth.robots], np.float32)
        pts["x"], pts["y"], pts["z"] = xyz[:, 0], xyz[:, 1], xyz[:, 2]
        rgba = np.array(
            [_ROLE_RGBA8.get(roles.get(r.robot_id, ""), (128, 128, 128, 255)) for r in truth.robots], np.uint8
        )
        pts["red"], pts["green"], pts["blue"], pts["alpha"] = rgba.T
    out = PointCloud(frame_id=WORLD_FRAME, point_stride=_POINT_DTYPE.itemsize, fields=_POINT_FIELDS, data=pts.tobytes())
    out.pose.orientation.w = 1.0
    _stamp(out, stamp_ns)
    return out.SerializeToString()


def _color(rgba: tuple[float, float, float, float]) -> Color:
    return Color(r=rgba[0], g=rgba[1], b=rgba[2], a=rgba[3])


def _pose(x: float, y: float, z: float, yaw_rad: float = 0.0) -> Pose:
    p = Pose()
    p.position.x, p.position.y, p.position.z = x, y, z
    q = p.orientation
    q.x, q.y, q.z, q.w = quaternion_xyzw(0.0, 0.0, yaw_rad)
    return p


def _stamp(entity: Any, stamp_ns: int) -> None:
    entity.timestamp.seconds, entity.timestamp.nanos = divmod(stamp_ns, 1_000_000_000)


WALL_THICKNESS_M = 0.05
SLAB_M = 0.02  # drawn thickness of the floor and the perch areas


def perch_rects(room: Room) -> tuple[tuple[float, float, float, float], ...]:
    """Where the ceiling holds a robot; an empty list in the scenario means everywhere."""
    return room.perch_areas or (room.bounds,)


def room_scene(room: Room, targets: tuple[Target, ...] = (), stamp_ns: int = 0) -> bytes:
    """`foxglove.SceneUpdate` of the static room: walls, floor, ceiling perch areas, targets."""
    out = SceneUpdate()
    height = room.ceiling_z_m - room.floor_z_m
    walls = out.entities.add(frame_id=WORLD_FRAME, id="walls")
    _stamp(walls, stamp_ns)
    for x1, y1, x2, y2 in room.segments:
        length = math.hypot(x2 - x1, y2 - y1)
        c = walls.cubes.add(color=_color((0.6, 0.6, 0.65, 0.35)))
        c.pose.CopyFrom(_pose((x1 + x2) / 2, (y1 + y2) / 2, room.floor_z_m + height / 2, math.atan2(y2 - y1, x2 - x1)))
        c.size.x, c.size.y, c.size.z = length, WALL_THICKNESS_M, height
    x0, y0, x1, y1 = room.bounds
    floor = out.entities.add(frame_id=WORLD_FRAME, id="floor")
    _stamp(floor, stamp_ns)
    c = floor.cubes.add(color=_color((0.85, 0.85, 0.85, 0.3)))
    c.pose.CopyFrom(_pose((x0 + x1) / 2, (y0 + y1) / 2, room.floor_z_m - SLAB_M / 2))
    c.size.x, c.size.y, c.size.z = x1 - x0, y1 - y0, SLAB_M
    perch = out.entities.add(frame_id=WORLD_FRAME, id="perch_areas")
    _stamp(perch, stamp_ns)
    for ax0, ay0, ax1, ay1 in perch_rects(room):
        c = perch.cubes.add(color=_color((0.2, 0.8, 0.3, 0.25)))
        c.pose.CopyFrom(_pose((ax0 + ax1) / 2, (ay0 + ay1) / 2, room.ceiling_z_m - SLAB_M / 2))
        c.size.x, c.size.y, c.size.z = ax1 - ax0, ay1 - ay0, SLAB_M
    if targets:
        tgt = out.entities.add(frame_id=WORLD_FRAME, id="targets")
        _stamp(tgt, stamp_ns)
        for t in targets:
            s = tgt.spheres.add(color=_color((0.9, 0.1, 0.9, 0.8)))
            s.pose.CopyFrom(_pose(t.x_m, t.y_m, t.z_m))
            s.size.x = s.size.y = s.size.z = 0.2
            if t.name:
                txt = tgt.texts.add(text=t.name, billboard=True, font_size=14, scale_invariant=True)
                txt.pose.CopyFrom(_pose(t.x_m, t.y_m, t.z_m + 0.2))
    return out.SerializeToString()


def robot_scene(roles: dict[int, str], radius_m: float, height_m: float, stamp_ns: int = 0) -> bytes:
    """`foxglove.SceneUpdate`: one body per robot in its own frame (it moves with `/tf`).

    Entity ids are stable (`robot/K`), so a later update with a robot's new role
    replaces its body.
    """
    out = SceneUpdate()
    for k, role in sorted(roles.items()):
        e = out.entities.add(frame_id=robot_frame(k), id=robot_frame(k), frame_locked=True)
        _stamp(e, stamp_ns)
        rgba = ROLE_RGBA.get(role, (0.5, 0.5, 0.5, 1.0))
        body = e.cylinders.add(color=_color((*rgba[:3], 0.6)), bottom_scale=1.0, top_scale=1.0)
        body.size.x = body.size.y = 2 * radius_m
        body.size.z = height_m
        body.pose.orientation.w = 1.0
        nose = e.arrows.add(
            color=_color(rgba), shaft_length=radius_m, shaft_diameter=0.03, head_length=0.1, head_diameter=0.08
        )
        nose.pose.orientation.w = 1.0
        label = e.texts.add(text=f"{k} {role}", billboard=True, font_size=12, scale_invariant=True)
        label.pose.position.z = height_m / 2 + 0.1
        label.pose.orientation.w = 1.0
        label.color.CopyFrom(_color((1, 1, 1, 1)))
    return out.SerializeToString()


def scenario_roles(scenario: Scenario) -> dict[int, str]:
    return {r.id: r.role for r in scenario.all_robots}


# Event kinds that are worth a warning or an error in a log viewer.
_EVENT_LEVEL = {
    "crash": Log.ERROR,
    "robot_lost": Log.WARNING,
    "hung": Log.WARNING,
    "fault": Log.WARNING,
    "dropped": Log.DEBUG,  # routine: the radio drops packets all the time
}


def event_text(event: Any) -> str:
    robots = ",".join(str(k) for k in event.robots)
    detail = " ".join(f"{k}={v}" for k, v in sorted(event.detail.items()))
    return f"t={event.sim_time_s:.2f}s tick={event.tick} {event.kind} robots=[{robots}] {detail}".rstrip()


def event_log(event: Any, stamp_ns: int) -> bytes:
    """`foxglove.Log` of one event: level by kind, the source as the logger's name."""
    out = Log(level=_EVENT_LEVEL.get(event.kind, Log.INFO), message=event_text(event), name=event.source)
    _stamp(out, stamp_ns)
    return out.SerializeToString()
