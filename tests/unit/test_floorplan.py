"""The floor generator: seeded, within the stated sizes, every room reachable, a valid scenario."""

from __future__ import annotations

import math

import numpy as np
import pytest

from swarmbed.cli import main
from swarmbed.core import geometry, scenario
from swarmbed.core.errors import UserError
from swarmbed.tools import floorplan

SEEDS = range(1, 41)


def _overlap(a, b) -> float:
    w = min(a[2], b[2]) - max(a[0], b[0])
    h = min(a[3], b[3]) - max(a[1], b[1])
    return max(0.0, w) * max(0.0, h)


def test_same_seed_same_floor_other_seed_other_floor():
    assert floorplan.generate(3) == floorplan.generate(3)
    assert floorplan.generate(3).walls != floorplan.generate(4).walls
    assert floorplan.generate(3, (30.0, 14.0)).size_m == (30.0, 14.0)


@pytest.mark.parametrize("seed", SEEDS)
def test_spaces_tile_the_floor_and_keep_their_sizes(seed):
    f = floorplan.generate(seed)
    w, h = f.size_m
    assert math.isclose(f.free_area_m2, w * h, rel_tol=1e-9)  # the spaces tile the floor...
    for i, a in enumerate(f.spaces):
        for b in f.spaces[i + 1 :]:
            assert _overlap(a.rect, b.rect) < 1e-9, (a.name, b.name)  # ...without overlapping
    lo, hi = floorplan.ROOM_SIDE_M
    corridor = next(s for s in f.spaces if s.kind == "corridor")
    assert floorplan.CORRIDOR_WIDTH_M[0] <= corridor.rect[3] - corridor.rect[1] <= floorplan.CORRIDOR_WIDTH_M[1]
    for s in f.spaces:
        x0, y0, x1, y1 = s.rect
        if s.kind == "room":
            assert lo - 1e-9 <= x1 - x0 <= hi + 1e-9 and lo - 1e-9 <= y1 - y0 <= hi + 1e-9, s
            assert floorplan.DOOR_WIDTH_M[0] <= s.door_m <= floorplan.DOOR_WIDTH_M[1], s
        if s.kind == "hall":
            assert x1 - x0 <= floorplan.HALL_MAX_M + 1e-9
    assert f.rooms and all(s.kind in ("room", "hall") for s in f.rooms)


@pytest.mark.parametrize("seed", SEEDS)
def test_every_room_opens_onto_the_corridor_through_its_door(seed):
    """From each room's centre, some point on the corridor's centre line is in plain sight
    through the door, and the room is closed elsewhere: a straight line to the corridor from
    every point of the room's corridor wall but the door crosses a wall."""
    f = floorplan.generate(seed)
    walls = np.array(
        f.walls
        + ((0, 0, f.size_m[0], 0), (f.size_m[0], 0, *f.size_m), (*f.size_m, 0, f.size_m[1]), (0, f.size_m[1], 0, 0)),
        dtype=float,
    )
    corridor = next(s for s in f.spaces if s.kind == "corridor").rect
    cy = (corridor[1] + corridor[3]) / 2
    xs = np.linspace(corridor[0] + 0.05, corridor[2] - 0.05, 2000)
    for room in f.rooms:
        x0, y0, x1, y1 = room.rect
        inner_y = y1 - 0.05 if y1 <= corridor[1] + 1e-9 else y0 + 0.05  # just inside the corridor wall
        starts = np.column_stack([np.linspace(x0 + 0.05, x1 - 0.05, 400), np.full(400, inner_y)])
        ends = starts.copy()
        ends[:, 1] = cy
        open_ = geometry.line_of_sight(starts, ends, walls)
        width = open_.sum() / 400 * (x1 - x0 - 0.1)
        assert abs(width - room.door_m) < 0.1, (room.name, width, room.door_m)  # one gap, the door's width
        centre = np.array([[(x0 + x1) / 2, (y0 + y1) / 2]] * len(xs))
        assert geometry.line_of_sight(centre, np.column_stack([xs, np.full(len(xs), cy)]), walls).any(), room.name


@pytest.mark.parametrize("seed", [1, 2, 5, 7, 17])
def test_the_scenario_loads_and_its_robots_stand_in_the_lobby_clear_of_walls(seed):
    f = floorplan.generate(seed)
    sc = scenario.loads(f.to_toml(40, 600.0), f"seed {seed}")
    assert len(sc.all_robots) == 40 and sc.base.id == 0 and sc.duration_s == 600.0
    assert sc.room.free_area == tuple(s.rect for s in f.spaces)
    lobby = f.spaces[0].rect
    assert f.spaces[0].kind == "lobby"
    xy = np.array([(r.x_m, r.y_m) for r in sc.all_robots])
    assert (xy[:, 0] > lobby[0] + 0.3).all() and (xy[:, 0] < lobby[2] - 0.3).all()
    assert (xy[:, 1] > 0.3).all() and (xy[:, 1] < f.size_m[1] - 0.3).all()
    d = np.hypot(*(xy[:, None, :] - xy[None, :, :]).transpose(2, 0, 1))
    assert d[np.triu_indices(len(xy), 1)].min() >= 0.55  # no two bodies of 0.25 m radius touch


def test_bad_sizes_and_seeds_are_refused_with_the_fix():
    with pytest.raises(UserError, match="WIDTHxHEIGHT"):
        floorplan.parse_size("big")
    with pytest.raises(UserError, match="height of 9.2-19 m"):
        floorplan.parse_size("24x40")
    with pytest.raises(UserError, match="non-negative"):
        floorplan.generate(-1)
    with pytest.raises(UserError, match="base and at least one explorer"):
        floorplan.generate(1).to_toml(1)
    with pytest.raises(UserError, match="lobby .* holds"):
        floorplan.generate(1).to_toml(5000)


def test_cli_writes_a_scenario_that_loads_and_a_plan(tmp_path, capsys):
    out = tmp_path / "floors" / "f.toml"
    assert main(["scenario", "generate", "office", "--seed", "9", "--robots", "12", "-o", str(out), "--plot"]) == 0
    sc = scenario.load(out)
    assert sc.name == "office-24x16-seed9" and len(sc.all_robots) == 12
    assert out.with_suffix(".png").stat().st_size > 10_000
    assert "rooms behind doors" in capsys.readouterr().out
    assert main(["scenario", "generate", "office", "--size", "3x3", "-o", str(out)]) == 2
    assert "--size 3x3" in capsys.readouterr().err
