"""Office floors nobody tuned for: a seeded generator of floor plans, written as scenarios.

The shipped `office` was drawn around the algorithm (doors where 4 m-spaced beacons hang);
a user's building is not. `generate(seed, size)` draws one floor from a seed, so a floor
is named by its seed:

  - a lobby at the west end (4-6 m deep, the floor's whole height), where the base beacon
    stands and the explorers wait, clustered, as in Sect. III;
  - a main corridor 1.6-3 m wide along the floor, from the lobby to the east wall;
  - on each side of it, rooms 3-8 m on a side, each behind one door 0.9-1.6 m wide that
    stands anywhere along the room's corridor wall (at least 0.35 m from its corners);
  - sometimes a cross corridor (1.6-3 m) through both sides, ending at the outer walls;
  - sometimes a dead-end wing: the corridor's east end turns into a passage (1.6-2.5 m)
    down one side to the outer wall;
  - sometimes an open hall: two or three rooms of one side in one, behind an opening
    2-4 m wide.

Every space is an axis-aligned rectangle of free floor (`Space`); their union is the
scenario's `room.free_area`, so coverage is measured on the floor a person would call the
floor. `Floor.to_toml(robots, duration_s)` writes a scenario every other verb takes
(`swarmbed run FILE`), with every agent parameter at its default.

Pure: numpy's generator from the seed, no I/O but what the caller writes.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarmbed.core.errors import UserError

Rect = tuple[float, float, float, float]  # x_min, y_min, x_max, y_max in metres
Segment = tuple[float, float, float, float]

KINDS = ("office",)
DEFAULT_SIZE_M = (24.0, 16.0)
CORRIDOR_WIDTH_M = (1.6, 3.0)
ROOM_SIDE_M = (3.0, 8.0)
DOOR_WIDTH_M = (0.9, 1.6)
DOOR_CORNER_M = 0.35  # a door's edge from the room's corner: the door frame and a wall stub
LOBBY_DEPTH_M = (4.0, 6.0)
WING_WIDTH_M = (1.6, 2.5)
HALL_OPENING_M = (2.0, 4.0)
HALL_MAX_M = 14.0
BASE_X_M = 0.8  # the base stands by the lobby's west wall, the explorers' cluster east of it
CLUSTER_SPACING_M = 0.6
CLUSTER_OFFSET_M = 0.9  # the cluster's first row from the base
P_CROSS = 0.5  # a floor with a cross corridor
P_WING = 0.6  # a floor whose corridor ends in a dead-end wing
P_HALL = 0.35  # a floor with an open hall
SIZE_RANGE_M = ((16.0, 60.0), (9.2, 19.0))  # what fits a lobby, rooms and a corridor (x; y)


@dataclass(frozen=True)
class Space:
    """One rectangle of free floor: what it is and how it opens onto the rest."""

    name: str  # "lobby", "corridor", "cross", "wing", "room-3", "hall-1"
    kind: str  # lobby, corridor, cross, wing, room, hall
    rect: Rect
    door_m: float | None = None  # a room's door width, a hall's opening; None for open spaces

    @property
    def area_m2(self) -> float:
        x0, y0, x1, y1 = self.rect
        return (x1 - x0) * (y1 - y0)


@dataclass(frozen=True)
class Floor:
    kind: str
    seed: int
    size_m: tuple[float, float]
    walls: tuple[Segment, ...]  # inner walls; the outline is the size's rectangle
    spaces: tuple[Space, ...]
    base_xy_m: tuple[float, float]

    @property
    def free_area_m2(self) -> float:
        return sum(s.area_m2 for s in self.spaces)

    @property
    def rooms(self) -> tuple[Space, ...]:
        """The spaces behind a door or an opening: what "every room visited" counts."""
        return tuple(s for s in self.spaces if s.door_m is not None)

    @property
    def name(self) -> str:
        w, h = self.size_m
        return f"{self.kind}-{w:g}x{h:g}-seed{self.seed}"

    def describe(self) -> str:
        doors = sorted(s.door_m for s in self.rooms)
        extra = sorted({s.kind for s in self.spaces if s.kind in ("cross", "wing", "hall")})
        return (
            f"{self.name}: {self.free_area_m2:.0f} m² free, {len(self.rooms)} rooms behind doors "
            f"{doors[0]:.2f}-{doors[-1]:.2f} m" + (f", with {', '.join(extra)}" if extra else "")
        )

    def plot(self, path, robots_xy_m=None) -> None:
        """The plan as a PNG: walls, each space shaded and named, the base (and robots if given)."""
        import matplotlib

        matplotlib.use("Agg")
        import matplotlib.pyplot as plt

        w, h = self.size_m
        fig, ax = plt.subplots(figsize=(w / 2.5, h / 2.5 + 0.6), dpi=100)
        self.draw(ax)
        if robots_xy_m is not None and len(robots_xy_m):
            ax.scatter(*np.asarray(robots_xy_m).T, s=8, color="navy", label="robots")
        ax.legend(loc="upper right", fontsize=7)
        fig.tight_layout()
        fig.savefig(path)
        plt.close(fig)

    def draw(self, ax, shade: bool = True) -> None:
        """The plan on a matplotlib axis: spaces (shaded, named), walls, the base; title and limits."""
        import matplotlib.pyplot as plt

        w, h = self.size_m
        colours = {
            "lobby": "#e8f0e0",
            "corridor": "#eeeeee",
            "cross": "#eeeeee",
            "wing": "#f6e7d0",
            "room": "#dde8f5",
            "hall": "#f0dde8",
        }
        for s in self.spaces:
            x0, y0, x1, y1 = s.rect
            if shade:
                ax.add_patch(plt.Rectangle((x0, y0), x1 - x0, y1 - y0, color=colours[s.kind], lw=0, zorder=0))
            label = s.name + (f"\ndoor {s.door_m:.2f} m" if s.door_m else "")
            ax.text((x0 + x1) / 2, (y0 + y1) / 2, label, ha="center", va="center", fontsize=7, zorder=5)
        for x0, y0, x1, y1 in self.walls + ((0, 0, w, 0), (w, 0, w, h), (w, h, 0, h), (0, h, 0, 0)):
            ax.plot([x0, x1], [y0, y1], color="black", lw=2, zorder=4)
        ax.plot(*self.base_xy_m, marker="*", color="crimson", ms=12, label="base", ls="none", zorder=6)
        ax.set_aspect("equal")
        ax.set_xlim(-0.3, w + 0.3)
        ax.set_ylim(-0.3, h + 0.3)
        ax.set_title(self.describe(), fontsize=9)

    def to_toml(self, robots: int, duration_s: float = 600.0) -> str:
        """A scenario of this floor: the base in the lobby, `robots - 1` explorers around it."""
        if robots < 2:
            raise UserError(f"--robots {robots}: a floor needs the base and at least one explorer")
        w, h = self.size_m
        bx, by = self.base_xy_m
        lobby_m = next(s.rect[2] for s in self.spaces if s.kind == "lobby")
        # as many rows as fit in the lobby (a body's radius from its east wall), then columns across it
        rows = max(1, math.floor((lobby_m - 0.3 - bx - CLUSTER_OFFSET_M) / CLUSTER_SPACING_M) + 1)
        cols = math.ceil((robots - 1) / rows)
        if (cols - 1) * CLUSTER_SPACING_M > h - 1.0:
            raise UserError(
                f"--robots {robots}: more explorers than the lobby of {self.name} holds "
                f"({rows * math.floor((h - 1.0) / CLUSTER_SPACING_M + 1)} at most)"
            )
        lines = [
            f"# Generated: swarmbed scenario generate {self.kind} --seed {self.seed} --size {w:g}x{h:g}"
            f" --robots {robots}",
            f"# {self.describe()}.",
            "# Every agent parameter is at its default: nothing here is tuned to this floor.",
            f'name = "{self.name}"',
            f'description = "generated {self.kind} floor, seed {self.seed}: {len(self.rooms)} rooms, '
            f'{self.free_area_m2:.0f} m² free"',
            f"duration_s = {_f(duration_s)}",
            f"seed = {self.seed}",
            "",
            "[room]",
            "ceiling_z_m = 2.5",
            f"polygons = [[[0.0, 0.0], [{_f(w)}, 0.0], [{_f(w)}, {_f(h)}], [0.0, {_f(h)}]]]",
            "walls = [",
            *(f"  [{_f(a)}, {_f(b)}, {_f(c)}, {_f(d)}]," for a, b, c, d in self.walls),
            "]",
            "# the spaces, in order: " + ", ".join(s.name for s in self.spaces),
            "free_area = [",
            *(
                f"  [{_f(a)}, {_f(b)}, {_f(c)}, {_f(d)}],  # {s.name}"
                + (f", door {s.door_m:.2f} m" if s.door_m else "")
                for s in self.spaces
                for a, b, c, d in [s.rect]
            ),
            "]",
            "",
            "[[robots]]",
            "id = 0",
            'role = "base"',
            f"x_m = {_f(bx)}",
            f"y_m = {_f(by)}",
            "scanner = true",
            "",
            "[swarm]",
            f"explorers = {robots - 1}",
            f"cluster_offset_m = [{CLUSTER_OFFSET_M}, 0.0]",
            f"cluster_spacing_m = {CLUSTER_SPACING_M}",
            f"cluster_columns = {cols}",
            "",
            "[success]",
            "coverage_min_frac = 0.9",
            "coverage_radius_m = 3.0",
            "",
        ]
        return "\n".join(lines)


def _f(v: float) -> str:
    return repr(round(float(v), 3))  # 24.0, 5.547: TOML floats, millimetres


def parse_size(text: str) -> tuple[float, float]:
    """'24x16' -> (24.0, 16.0), within SIZE_RANGE_M."""
    try:
        w, h = (float(v) for v in text.lower().split("x"))
    except ValueError:
        raise UserError(f"--size {text!r}: expected WIDTHxHEIGHT in metres, e.g. 24x16") from None
    (wlo, whi), (hlo, hhi) = SIZE_RANGE_M
    if not (wlo <= w <= whi and hlo <= h <= hhi):
        raise UserError(
            f"--size {text}: expected a width of {wlo:g}-{whi:g} m and a height of {hlo:g}-{hhi:g} m "
            "(a lobby, rooms 3-8 m deep on both sides and a corridor must fit)"
        )
    return w, h


def _u(rng: np.random.Generator, lo_hi: tuple[float, float]) -> float:
    return float(rng.uniform(*lo_hi))


def _widths(rng: np.random.Generator, length_m: float) -> list[float]:
    """`length_m` cut into room widths within ROOM_SIDE_M, at random."""
    lo, hi = ROOM_SIDE_M
    n = int(rng.integers(math.ceil(length_m / hi - 1e-9), math.floor(length_m / lo + 1e-9) + 1))
    for _ in range(200):
        cuts = np.sort(rng.uniform(0.0, length_m, n - 1))
        widths = np.diff(np.concatenate([[0.0], cuts, [length_m]]))
        if widths.min() >= lo and widths.max() <= hi:
            return [float(v) for v in widths]
    return [length_m / n] * n  # rejection failed (a tight length): equal rooms, still within bounds


def _wall_with_gaps(x0: float, x1: float, y: float, gaps: list[tuple[float, float]]) -> list[Segment]:
    """A horizontal wall from x0 to x1 at y, open over each (a, b) of `gaps`."""
    out, x = [], x0
    for a, b in sorted(gaps):
        if a - x > 1e-6:
            out.append((x, y, a, y))
        x = max(x, b)
    if x1 - x > 1e-6:
        out.append((x, y, x1, y))
    return out


def generate(seed: int, size_m: tuple[float, float] = DEFAULT_SIZE_M, kind: str = "office") -> Floor:
    """One floor plan, the same for the same seed and size."""
    if kind not in KINDS:
        raise UserError(f"floor kind {kind!r}: expected one of {', '.join(KINDS)}")
    if seed < 0:
        raise UserError(f"--seed {seed}: expected a non-negative integer")
    w, h = size_m
    rng = np.random.default_rng([seed, 0x0F100E])
    cw = _u(rng, CORRIDOR_WIDTH_M)
    lo_y = max(ROOM_SIDE_M[0], h - cw - ROOM_SIDE_M[1])
    hi_y = min(ROOM_SIDE_M[1], h - cw - ROOM_SIDE_M[0])
    if lo_y > hi_y:  # too narrow for rooms on both sides at this corridor width
        cw = max(CORRIDOR_WIDTH_M[0], h - 2 * ROOM_SIDE_M[0])
        lo_y = hi_y = (h - cw) / 2
    y0 = float(rng.uniform(lo_y, hi_y))
    y1 = y0 + cw
    lobby = _u(rng, LOBBY_DEPTH_M)
    bands = {"south": (0.0, y0, y0), "north": (y1, h, y1)}  # (y_min, y_max, the corridor wall's y)

    spaces = [Space("lobby", "lobby", (0.0, 0.0, lobby, h)), Space("corridor", "corridor", (lobby, y0, w, y1))]
    walls: list[Segment] = []
    gaps = {"south": [], "north": []}  # openings in each corridor wall
    runs = {"south": [(lobby, w)], "north": [(lobby, w)]}  # x-intervals left for rooms

    if rng.random() < P_WING:
        side = "south" if rng.random() < 0.5 else "north"
        ww = _u(rng, WING_WIDTH_M)
        ylo, yhi, yc = bands[side]
        spaces.append(Space("wing", "wing", (w - ww, ylo, w, yhi)))
        gaps[side].append((w - ww, w))
        walls.append((w - ww, ylo, w - ww, yhi))
        runs[side] = [(lobby, w - ww)]

    if rng.random() < P_CROSS:
        ccw = _u(rng, CORRIDOR_WIDTH_M)
        end = min(x1 for _a, x1 in runs["south"] + runs["north"])
        if end - lobby - ccw >= 2 * ROOM_SIDE_M[0]:
            xc = float(rng.uniform(lobby + ROOM_SIDE_M[0], end - ROOM_SIDE_M[0] - ccw))
            for side, (ylo, yhi, _yc) in bands.items():
                spaces.append(Space(f"cross-{side}", "cross", (xc, ylo, xc + ccw, yhi)))
                gaps[side].append((xc, xc + ccw))
                walls += [(xc, ylo, xc, yhi), (xc + ccw, ylo, xc + ccw, yhi)]
                runs[side] = [piece for a, b in runs[side] for piece in ((a, xc), (xc + ccw, b))]

    rooms: dict[str, list[tuple[float, float]]] = {}
    for side, pieces in runs.items():
        rooms[side] = []
        for a, b in pieces:
            x = a
            for width in _widths(rng, b - a):
                rooms[side].append((x, x + width))
                x += width
    hall = None
    if rng.random() < P_HALL:
        side = "south" if rng.random() < 0.5 else "north"
        row = rooms[side]
        for _ in range(20):
            i = int(rng.integers(0, len(row)))
            j = min(len(row), i + int(rng.integers(2, 4)))
            if (
                j - i >= 2
                and row[j - 1][1] - row[i][0] <= HALL_MAX_M
                and all(row[m][1] == row[m + 1][0] for m in range(i, j - 1))
            ):
                hall = (side, row[i][0], row[j - 1][1])
                rooms[side] = row[:i] + row[j:]
                break

    count = 0
    for side, (ylo, yhi, _yc) in bands.items():
        boxes = [(a, b, "room") for a, b in rooms[side]]
        if hall and hall[0] == side:
            boxes.append((hall[1], hall[2], "hall"))
        for a, b, what in sorted(boxes):
            count += 1
            door = _u(rng, HALL_OPENING_M if what == "hall" else DOOR_WIDTH_M)
            door = min(door, b - a - 2 * DOOR_CORNER_M)
            c = float(rng.uniform(a + DOOR_CORNER_M + door / 2, b - DOOR_CORNER_M - door / 2))
            gaps[side].append((c - door / 2, c + door / 2))
            spaces.append(Space(f"{what}-{count}", what, (a, ylo, b, yhi), door_m=round(door, 3)))
            walls += [(a, ylo, a, yhi), (b, ylo, b, yhi)]  # dividers, the lobby's east wall; the outline's go
    for side, (_ylo, _yhi, yc) in bands.items():
        walls += _wall_with_gaps(lobby, w, yc, gaps[side])
    walls = sorted({tuple(round(v, 3) for v in s) for s in walls if not (s[0] == s[2] and s[0] in (0.0, w))})
    # millimetres, as the scenario file writes them: the Floor is what a run of that file sees
    spaces = [Space(s.name, s.kind, tuple(round(v, 3) for v in s.rect), s.door_m) for s in spaces]
    spaces.sort(key=lambda s: (("lobby", "corridor", "cross", "wing", "room", "hall").index(s.kind), s.rect))
    return Floor(kind, seed, (w, h), tuple(walls), tuple(spaces), (BASE_X_M, h / 2))


# -- the `swarmbed scenario` verb ------------------------------------------------------


def add_arguments(p) -> None:
    sub = p.add_subparsers(dest="action", metavar="ACTION", required=True)
    g = sub.add_parser(
        "generate",
        help="write a generated floor as a scenario file",
        description="Write a floor plan drawn from a seed as a scenario: "
        "swarmbed scenario generate office --seed 7 --robots 40 -o runs/floors/office-7.toml",
    )
    g.add_argument("kind", choices=KINDS, help="the kind of floor")
    g.add_argument("--seed", type=int, default=1, help="the floor's seed: the same seed, the same floor (default 1)")
    g.add_argument("--size", default="24x16", help="WIDTHxHEIGHT in metres (default 24x16: about 380 m²)")
    g.add_argument("--robots", type=int, default=40, help="robots in all, the base included (default 40)")
    g.add_argument("--duration", type=float, default=600.0, help="simulated seconds (default 600)")
    g.add_argument("-o", "--out", required=True, help="the scenario file to write")
    g.add_argument("--plot", action="store_true", help="also write the plan as a PNG beside it (FILE.png)")
    from swarmbed.tools import floor_sweep

    floor_sweep.add_arguments(sub)


def run(args) -> int:
    from pathlib import Path

    from swarmbed.core import scenario
    from swarmbed.tools import floor_sweep

    if args.action == "sweep":
        return floor_sweep.run(args)

    floor = generate(args.seed, parse_size(args.size), args.kind)
    if not (math.isfinite(args.duration) and args.duration > 0):
        raise UserError(f"--duration {args.duration}: expected a positive number of seconds")
    text = floor.to_toml(args.robots, args.duration)
    scenario.loads(text, args.out)  # what we write must load: a generator bug is ours, not the user's
    out = Path(args.out)
    out.parent.mkdir(parents=True, exist_ok=True)
    out.write_text(text)
    print(f"{floor.describe()} → {out}")
    if args.plot:
        sc = scenario.loads(text, args.out)
        floor.plot(out.with_suffix(".png"), [(r.x_m, r.y_m) for r in sc.all_robots])
        print(f"plan → {out.with_suffix('.png')}")
    return 0
