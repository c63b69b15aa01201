"""Scenarios: one TOML file → one frozen, typed `Scenario`, loaded once.

A scenario is the room, the robots, every component's parameters, the fault schedule,
the targets, the duration and seed, and the success criteria. Every
field has a default; an unknown or ill-typed field is a `ConfigError` naming the file,
the field and what was expected. `Scenario.to_toml()` writes the resolved scenario back,
which is what a run folder keeps and what every process of a run loads.

Robots learn only their own part: `agent_view(scenario, k)` is all an agent process
gets (its id, role, start state, its pre-programmed navigation signal if any, the agent
parameters and its seed), never the room or the other robots.
"""

from __future__ import annotations

import dataclasses
import functools
import math
import re
import tomllib
from collections.abc import Iterable
from dataclasses import dataclass, field
from pathlib import Path
from typing import Any, Literal

from swarmbed.core.agent_params import AgentParams, check_controller
from swarmbed.core.radio_params import RadioParams
from swarmbed.core.schema import ConfigError, build, to_toml
from swarmbed.core.world_params import WorldParams

# The shipped scenarios (`load("hall")`): installed from a wheel (the docker image), the
# top-level scenarios/ folder is package data in swarmbed/scenarios/ (pyproject.toml); in a
# source checkout, or an editable install of one, it is the folder itself.
SCENARIO_DIRS = (
    Path(__file__).resolve().parent.parent / "scenarios",
    Path(__file__).resolve().parent.parent.parent / "scenarios",
)
SCENARIO_DIR = next((d for d in SCENARIO_DIRS if d.is_dir()), SCENARIO_DIRS[-1])
TICK_HZ = 50  # the paper's 50 Hz control cycle, T_s = 20 ms
TICK_S = 1.0 / TICK_HZ
NAME_MAX = 100  # a scenario's name is the run folder's (runs/<name>-<time>): one path component
NAME_RE = re.compile(rf"^[A-Za-z0-9][A-Za-z0-9_.-]{{0,{NAME_MAX - 1}}}$")

Segment = tuple[float, float, float, float]  # x1, y1, x2, y2 in metres
Rect = tuple[float, float, float, float]  # x_min, y_min, x_max, y_max in metres

ROLES = ("base", "beacon", "explorer")
FAULT_KINDS = (
    "kill",
    "freeze",
    "restart",
    "radio_blackout",
    "area_blackout",
    "partition",
    "sensor_failure",
    "battery_drain",
)


@dataclass(frozen=True)
class Room:
    floor_z_m: float = 0.0
    ceiling_z_m: float = 2.5
    walls: tuple[Segment, ...] = ()  # static segments (thin walls, the outline)
    polygons: tuple[tuple[tuple[float, float], ...], ...] = ()  # closed outlines, added as segments
    perch_areas: tuple[Rect, ...] = ()  # where the ceiling holds a robot; empty: everywhere
    free_area: tuple[
        Rect, ...
    ] = ()  # floor the robots are meant to cover (coverage metric); empty: the walls' bounding box

    def __post_init__(self) -> None:
        if self.ceiling_z_m <= self.floor_z_m:
            raise ValueError(f"ceiling_z_m {self.ceiling_z_m} must be above floor_z_m {self.floor_z_m}")
        for poly in self.polygons:
            if len(poly) < 3:
                raise ValueError(f"a polygon needs at least 3 corners, got {len(poly)}")

    @property
    def segments(self) -> tuple[Segment, ...]:
        """Walls and polygon edges as one list of segments."""
        out = list(self.walls)
        for poly in self.polygons:
            out += [(*poly[i], *poly[(i + 1) % len(poly)]) for i in range(len(poly))]
        return tuple(out)

    @property
    def bounds(self) -> Rect:
        segs = self.segments
        if not segs:
            return (-10.0, -10.0, 10.0, 10.0)
        xs = [c for s in segs for c in (s[0], s[2])]
        ys = [c for s in segs for c in (s[1], s[3])]
        return (min(xs), min(ys), max(xs), max(ys))

    @property
    def height_m(self) -> float:
        return self.ceiling_z_m - self.floor_z_m


@dataclass(frozen=True)
class RobotSpec:
    id: int
    role: Literal["base", "beacon", "explorer"] = "explorer"
    x_m: float = 0.0
    y_m: float = 0.0
    yaw_deg: float = 0.0  # world frame, counter-clockwise from +x
    state: Literal["landed", "perched"] = "landed"
    nav_m: tuple[float, float, float] | None = None  # a beacon's pre-programmed navigation signal d^b, in its own frame
    scanner: bool = False  # carries the distance scanner (beacons, the paper's improvement)
    controller: str = ""  # this robot's controller ("": its role's, else [agent] controller)

    def __post_init__(self) -> None:
        if self.id < 0 or self.id > 65_000:
            raise ValueError(f"robot id {self.id}: expected 0..65000")
        check_controller(self.controller, f"robot {self.id} controller")

    @property
    def yaw_rad(self) -> float:
        return math.radians(self.yaw_deg)


@dataclass(frozen=True)
class Swarm:
    """Explorers generated in a cluster near the base (Sect. III: they start clustered underneath it)."""

    explorers: int = 0
    cluster_spacing_m: float = 0.7
    scanner: bool = True  # generated robots carry the distance scanner (used once they are beacons)
    cluster_offset_m: tuple[float, float] = (0.8, 0.0)  # the first row's centre from the base, world frame
    cluster_columns: int = 0  # robots per row, across the base's heading; 0: a square cluster


@dataclass(frozen=True)
class Fault:
    time_s: float
    kind: Literal[
        "kill", "freeze", "restart", "radio_blackout", "area_blackout", "partition", "sensor_failure", "battery_drain"
    ]
    robots: tuple[int, ...] = ()
    fraction: float | None = None  # instead of robots: this share of the explorers and beacons, drawn from the seed
    area_m: Rect | None = None
    duration_s: float | None = None  # None: for the rest of the run
    groups: tuple[tuple[int, ...], ...] = ()  # partition: robots in different groups cannot hear each other
    sensor: Literal["ir", "proximity", "all"] = "all"
    corrupt: bool = False  # sensor_failure: corrupt the readings instead of stopping them
    battery_frac: float = 0.0  # battery_drain: set the battery to this


@dataclass(frozen=True)
class Target:
    x_m: float
    y_m: float
    z_m: float = 0.0
    name: str = ""


@dataclass(frozen=True)
class Success:
    all_explorers_perched: bool = False
    attach_point_m: tuple[float, float] | None = None  # where the explorer should attach (paper experiment)
    attach_tolerance_m: float = 1.0
    coverage_min_frac: float | None = None
    coverage_radius_m: float = 3.0  # floor in line of sight within this of a perched beacon counts as covered
    no_crash: bool = True


@dataclass(frozen=True)
class Scenario:
    name: str = "unnamed"
    description: str = ""
    duration_s: float = 20.0
    seed: int = 1
    clock: Literal["lockstep", "realtime"] = "lockstep"
    room: Room = field(default_factory=Room)
    robots: tuple[RobotSpec, ...] = ()
    swarm: Swarm = field(default_factory=Swarm)
    world: WorldParams = field(default_factory=WorldParams)
    agent: AgentParams = field(default_factory=AgentParams)
    radio: RadioParams = field(default_factory=RadioParams)
    faults: tuple[Fault, ...] = ()
    targets: tuple[Target, ...] = ()
    success: Success = field(default_factory=Success)
    # robots per agent process: 1, the default, is one OS process per robot; K > 1
    # runs robots in id order K to a process, each its own brain (`packs()`, README "Packing")
    pack: int = 1

    def __post_init__(self) -> None:
        if not NAME_RE.match(self.name) or ".." in self.name:
            raise ValueError(
                f"name = {self.name[:80]!r}{'...' if len(self.name) > 80 else ''}: expected 1 to "
                f"{NAME_MAX} letters, digits, '_', '-' or '.' (not '..'), starting with a letter or "
                "digit: it names the run folder"
            )
        if not math.isfinite(self.duration_s) or self.duration_s <= 0:
            raise ValueError(f"duration_s = {self.duration_s}: expected a finite number > 0")
        if not 0 <= self.seed < 2**63:
            raise ValueError(f"seed = {self.seed}: expected 0 .. 2**63 - 1")
        problems = placement_problems(self.robots, self.room, self.world.airframe.radius_m)
        if problems:
            raise ValueError(f"robot {problems[0]}" + (f" (and {len(problems) - 1} more)" if len(problems) > 1 else ""))
        if not isinstance(self.pack, int) or self.pack < 1:
            raise ValueError(f"pack = {self.pack!r}: expected a whole number of robots per process, >= 1")
        ids = [r.id for r in self.robots]
        if len(set(ids)) != len(ids):
            raise ValueError(f"robot ids must be unique, got {ids}")
        bases = [r.id for r in self.robots if r.role == "base"]
        if len(bases) > 1:
            raise ValueError(f"at most one base beacon, got ids {bases}")
        known = set(ids) | set(range(max(ids, default=-1) + 1, max(ids, default=-1) + 1 + self.swarm.explorers))
        for f in self.faults:
            missing = [k for k in f.robots if k not in known]
            if missing:
                raise ValueError(f"fault at {f.time_s} s names unknown robots {missing}")

    # -- derived ---------------------------------------------------------------------

    @property
    def ticks(self) -> int:
        return round(self.duration_s * TICK_HZ)

    @property
    def base(self) -> RobotSpec | None:
        return next((r for r in self.robots if r.role == "base"), None)

    @functools.cached_property
    def all_robots(self) -> tuple[RobotSpec, ...]:
        """The listed robots and the generated explorer cluster, by id."""
        return self.robots + self._generated()

    @property
    def robot_ids(self) -> tuple[int, ...]:
        return tuple(r.id for r in self.all_robots)

    def packs(self) -> tuple[tuple[int, ...], ...]:
        """The robots of each agent process, in id order, `pack` to a process (the last may hold fewer)."""
        ids = self.robot_ids
        return tuple(ids[i : i + self.pack] for i in range(0, len(ids), self.pack))

    def robot(self, k: int) -> RobotSpec:
        for r in self.all_robots:
            if r.id == k:
                return r
        raise KeyError(f"scenario {self.name!r} has no robot {k} (ids: {list(self.robot_ids)})")

    def _generated(self) -> tuple[RobotSpec, ...]:
        n = self.swarm.explorers
        if n <= 0:
            return ()
        anchor = self.base or (self.robots[0] if self.robots else RobotSpec(id=0))
        first = max((r.id for r in self.robots), default=-1) + 1
        cols = self.swarm.cluster_columns or max(1, math.ceil(math.sqrt(n)))
        s = self.swarm.cluster_spacing_m
        cx = anchor.x_m + self.swarm.cluster_offset_m[0]
        cy = anchor.y_m + self.swarm.cluster_offset_m[1]
        taken = [(r.x_m, r.y_m) for r in self.robots]
        # the room's outline, a body's radius in: a large cluster leaves out the slots past it
        # (200 robots in the hall: the columns nearest the wall), and gets longer instead
        margin = self.world.airframe.radius_m + 0.05
        bx0, by0, bx1, by1 = self.room.bounds if self.room.segments else (-math.inf,) * 2 + (math.inf,) * 2
        out: list[RobotSpec] = []
        slot = 0
        while len(out) < n:
            row, col = divmod(slot, cols)
            slot += 1
            x = cx + row * s
            y = cy + (col - (cols - 1) / 2) * s
            if not (bx0 + margin <= x <= bx1 - margin):
                if x > bx1 - margin:
                    raise ConfigError(
                        f"{self.name}: {n} generated explorers do not fit in the room (their "
                        f"cluster runs out of it at x = {x:.1f} m); run fewer robots, or set [swarm] "
                        "cluster_columns, cluster_spacing_m or cluster_offset_m so that it fits"
                    )
                continue
            if not by0 + margin <= y <= by1 - margin:
                continue
            # never on top of a listed robot (two bodies of 0.25 m radius need 0.5 m)
            if any(math.hypot(x - tx, y - ty) < max(s, 0.55) for tx, ty in taken):
                continue
            out.append(
                RobotSpec(
                    id=first + len(out),
                    role="explorer",
                    x_m=x,
                    y_m=y,
                    yaw_deg=anchor.yaw_deg,
                    scanner=self.swarm.scanner,
                )
            )
        return tuple(out)

    # -- variants --------------------------------------------------------------------

    def replace(self, **changes: Any) -> Scenario:
        return dataclasses.replace(self, **changes)

    def with_robot_count(self, n: int) -> Scenario:
        """The same scenario with `n` robots in all: the listed ones first, explorers to fill."""
        if n < 1:
            raise ConfigError(f"--robots {n}: expected at least 1")
        listed = self.robots[:n]
        return self.replace(robots=listed, swarm=dataclasses.replace(self.swarm, explorers=n - len(listed)))

    def to_toml(self) -> str:
        return to_toml(self)


@dataclass(frozen=True)
class AgentView:
    """All an agent process may know before it senses anything."""

    robot_id: int
    role: Literal["base", "beacon", "explorer"]
    start_state: Literal["landed", "perched"]
    nav_m: tuple[float, float, float] | None
    params: AgentParams
    seed: int
    launch_slot: int  # this explorer's place in the launch order (0 first); -1 for beacons
    tick_s: float = TICK_S
    controller: str = ""  # the controller it runs, "module:Class" or a built-in's name ("": the default)


def agent_view(scenario: Scenario, k: int) -> AgentView:
    spec = scenario.robot(k)
    explorers = [r.id for r in scenario.all_robots if r.role == "explorer"]
    return AgentView(
        robot_id=k,
        role=spec.role,
        start_state=spec.state,
        nav_m=spec.nav_m,
        params=scenario.agent,
        seed=robot_seed(scenario.seed, k),
        launch_slot=explorers.index(k) if k in explorers else -1,
        controller=controller_of(scenario, spec),
    )


def controller_of(scenario: Scenario, spec: RobotSpec) -> str:
    """The controller robot `spec` runs: its own, else its role's, else [agent] controller."""
    a = scenario.agent
    return spec.controller or getattr(a.role_controller, spec.role) or a.controller


def robot_seed(seed: int, k: int) -> int:
    """A robot's own seed, derived from the scenario seed (robots never share a random stream)."""
    return (seed * 1_000_003 + k * 7_919 + 12_345) % (2**63)


def _distance_to_segment_m(x: float, y: float, seg: Segment) -> float:
    x1, y1, x2, y2 = seg
    dx, dy = x2 - x1, y2 - y1
    length2 = dx * dx + dy * dy
    t = 0.0 if length2 == 0 else max(0.0, min(1.0, ((x - x1) * dx + (y - y1) * dy) / length2))
    return math.hypot(x - (x1 + t * dx), y - (y1 + t * dy))


def placement_problems(robots: Iterable[RobotSpec], room: Room, radius_m: float) -> list[str]:
    """What is wrong with where `robots` start, one line each: outside the room's walls (their
    bounding box), or closer than a body's radius to a wall (in it). A room without walls is
    open everywhere."""
    segs = room.segments
    if not segs:
        return []
    x0, y0, x1, y1 = room.bounds
    out = []
    for r in robots:
        if not (math.isfinite(r.x_m) and math.isfinite(r.y_m)):
            out.append(f"{r.id} at ({r.x_m}, {r.y_m}): not a position")
        elif not (x0 <= r.x_m <= x1 and y0 <= r.y_m <= y1):
            out.append(f"{r.id} at ({r.x_m:g}, {r.y_m:g}) m is outside the room (x {x0:g}..{x1:g}, y {y0:g}..{y1:g} m)")
        else:
            d, seg = min((_distance_to_segment_m(r.x_m, r.y_m, s), s) for s in segs)
            if d < radius_m:
                out.append(
                    f"{r.id} at ({r.x_m:g}, {r.y_m:g}) m is inside a wall: {d:.2f} m from the wall "
                    f"{tuple(round(c, 3) for c in seg)}, closer than its body's radius {radius_m:g} m"
                )
    return out


def resolve_path(name: str | Path) -> Path:
    """A scenario path as given, or the name of a shipped one (in `SCENARIO_DIR`):
    'paper_corridor' or 'paper_corridor.toml'."""
    p = Path(name)
    if p.exists():
        return p
    for cand in (SCENARIO_DIR / p, SCENARIO_DIR / f"{p}.toml"):
        if cand.is_file():
            return cand
    shipped = ", ".join(sorted(q.stem for q in SCENARIO_DIR.glob("*.toml"))) or f"none: {SCENARIO_DIR} is missing"
    raise ConfigError(f"{name}: no such scenario file (shipped scenarios: {shipped})")


def load(path: str | Path) -> Scenario:
    """The scenario in `path` (a file, or a shipped scenario's name)."""
    p = resolve_path(path)
    try:
        data = tomllib.loads(p.read_text())
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{p}: not valid TOML: {exc}") from None
    return build(Scenario, data, str(p))


def loads(text: str, where: str = "<string>") -> Scenario:
    try:
        data = tomllib.loads(text)
    except tomllib.TOMLDecodeError as exc:
        raise ConfigError(f"{where}: not valid TOML: {exc}") from None
    return build(Scenario, data, where)
