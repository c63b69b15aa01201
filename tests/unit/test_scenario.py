"""Scenario loading: typed, frozen, defaults filled, errors that name file, field and expectation."""

import dataclasses
from pathlib import Path

import pytest

from swarmbed.core import scenario as sc
from swarmbed.core.schema import ConfigError

SHIPPED = sorted(Path(sc.SCENARIO_DIR).glob("*.toml"))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_scenario_loads_and_round_trips(path):
    s = sc.load(path)
    assert s.robot_ids, "a scenario without robots"
    again = sc.loads(s.to_toml(), "resolved")
    assert again == s


def test_scenarios_are_frozen():
    s = sc.load("minimal")
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.seed = 3
    with pytest.raises(dataclasses.FrozenInstanceError):
        s.world.ir.range_m = 1.0


@pytest.mark.parametrize(
    "text, message",
    [
        ("[room]\nceling_z_m = 3", "unknown field 'room.celing_z_m'"),
        ("[world.ir]\nrange_m = 'far'", "field 'world.ir.range_m' is 'far', expected a number"),
        ("duration_s = -1", "duration_s = -1"),
        ("[[robots]]\nid = 1\nrole = 'pilot'", "expected 'base' or 'beacon' or 'explorer'"),
        ("[[robots]]\nrole = 'base'", "field 'robots[0].id' is missing"),
        ("[[robots]]\nid = 1\n[[robots]]\nid = 1", "unique"),
        ("[world]\nphysics_hz = 100", "physics_hz"),
        ("[radio]\nmax_payload_bytes = 1.5", "expected an integer"),
        ("seed = true", "expected an integer"),
        ("[[faults]]\ntime_s = 1\nkind = 'kill'\nrobots = [42]", "unknown robots [42]"),
        ("[room\n", "not valid TOML"),
        ("[agent.navigation]\nhold_command_s = 2.0", "0 <= hold_command_s <= lost_reference_s"),
        ("[agent.swarm]\nmin_new_floor_m2 = -1", "min_new_floor_m2 >= 0"),
    ],
)
def test_bad_fields_name_the_file_the_field_and_the_expectation(text, message):
    with pytest.raises(ConfigError) as err:
        sc.loads(text, "bad.toml")
    assert "bad.toml" in str(err.value)
    assert message in str(err.value)


def test_a_missing_scenario_lists_the_shipped_ones():
    with pytest.raises(ConfigError, match="paper_corridor"):
        sc.load("no_such_scenario")


def test_robot_count_fills_with_explorers_clustered_at_the_base():
    s = sc.load("paper_corridor").with_robot_count(10)
    assert len(s.robot_ids) == 10 and len(set(s.robot_ids)) == 10
    generated = s.all_robots[3:]
    assert all(r.role == "explorer" and r.state == "landed" for r in generated)
    base = s.base
    assert all(abs(r.x_m - base.x_m) < 4 for r in generated)
    # and it survives the round trip through the run folder
    assert sc.loads(s.to_toml()).robot_ids == s.robot_ids


def test_agent_view_holds_only_the_robots_own_part():
    s = sc.load("paper_corridor")
    v = sc.agent_view(s, 2)
    assert v.robot_id == 2 and v.role == "explorer" and v.launch_slot == 0
    names = {f.name for f in dataclasses.fields(v)}
    assert not names & {"room", "robots", "world", "radio", "faults", "targets"}
    assert sc.agent_view(s, 1).seed != v.seed


def test_room_segments_include_polygon_edges():
    s = sc.load("paper_corridor")
    assert len(s.room.segments) == 4
    assert s.room.bounds == (-0.5, -1.7, 11.5, 1.7)
