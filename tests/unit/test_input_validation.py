"""Bad input to `swarmbed run` refused before anything starts, and the
swarm-size limit (item 1): the pure checks, without processes."""

from __future__ import annotations

import argparse
import math

import pytest

from swarmbed.core.scenario import load, loads, placement_problems
from swarmbed.core.schema import ConfigError
from swarmbed.tools import cli_types, launcher


@pytest.mark.parametrize("text", ["-5", "-1", str(2**63), "x", "1.5"])
def test_bad_seeds_are_refused(text):
    with pytest.raises(argparse.ArgumentTypeError):
        cli_types.seed(text)


def test_good_seeds_pass():
    assert cli_types.seed("0") == 0 and cli_types.seed(str(2**63 - 1)) == 2**63 - 1


@pytest.mark.parametrize("text", ["nan", "inf", "-inf", "0", "-3", "1e999", "x"])
def test_bad_durations_are_refused(text):
    with pytest.raises(argparse.ArgumentTypeError):
        cli_types.duration(text)


@pytest.mark.parametrize(
    "text",
    [
        "foo/bar",
        "tcp/127.0.0.1",
        "tcp/127.0.0.1:0",
        "tcp/127.0.0.1:70000",
        "tcp/:7447",
        "http/127.0.0.1:80",
        "tcp/bad host:7447",
        "127.0.0.1:7447",
    ],
)
def test_bad_endpoints_are_refused(text):
    with pytest.raises(argparse.ArgumentTypeError):
        cli_types.endpoint(text)


@pytest.mark.parametrize("text", ["tcp/127.0.0.1:7447", "udp/localhost:1", "tcp/[::1]:7447", "quic/router.lan:7447"])
def test_good_endpoints_pass(text):
    assert cli_types.endpoint(text) == text


def test_resolve_refuses_a_negative_seed_and_a_non_finite_duration():
    sc = load("minimal")
    with pytest.raises(ConfigError, match="seed"):
        launcher.resolve(sc, seed=-5)
    for bad in (math.nan, math.inf, 0.0):
        with pytest.raises(ConfigError, match="duration"):
            launcher.resolve(sc, duration_s=bad)


def test_out_that_is_a_file_or_under_one_is_refused(tmp_path):
    f = tmp_path / "a-file"
    f.write_text("mine\n")
    with pytest.raises(ConfigError, match="is a file"):
        launcher.check_out(f)
    with pytest.raises(ConfigError, match="under"):
        launcher.check_out(f / "deeper" / "run")
    with pytest.raises(ConfigError, match="choose another"):
        launcher.check_out(tmp_path / ("x" * 300))
    launcher.check_out(tmp_path / "new" / "run")  # a folder to create is fine
    assert f.read_text() == "mine\n"


def test_listen_on_a_port_in_use_is_refused():
    import socket

    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        s.listen()
        port = s.getsockname()[1]
        with pytest.raises(ConfigError, match="cannot listen"):
            launcher.check_listen(f"tcp/127.0.0.1:{port}")
    launcher.check_listen(f"tcp/127.0.0.1:{port}")


MINIMAL = load("minimal").to_toml()


@pytest.mark.parametrize("name", ["../escape", "a/b", "x" * 300, "", ".hidden", "two words"])
def test_scenario_names_that_cannot_name_a_run_folder_are_refused(name):
    text = MINIMAL.replace('name = "minimal"', f'name = "{name}"')
    assert text != MINIMAL
    with pytest.raises(ConfigError, match="name"):
        loads(text, "bad.toml")


def test_robots_outside_the_room_or_inside_a_wall_are_refused():
    sc = load("minimal")
    radius = sc.world.airframe.radius_m
    moved = [r for r in sc.robots]
    outside = [moved[0], type(moved[1])(id=1, x_m=9.0, y_m=0.0)]
    in_wall = [moved[0], type(moved[1])(id=1, x_m=5.9, y_m=0.0)]
    assert placement_problems(sc.robots, sc.room, radius) == []
    assert "outside the room" in placement_problems(outside, sc.room, radius)[0]
    assert "inside a wall" in placement_problems(in_wall, sc.room, radius)[0]
    with pytest.raises(ConfigError, match="outside the room"):
        loads(MINIMAL.replace("x_m = 1.2", "x_m = 9.0"), "bad.toml")
    with pytest.raises(ConfigError, match="inside a wall"):
        loads(MINIMAL.replace("x_m = 1.2", "x_m = 5.9"), "bad.toml")


@pytest.mark.parametrize("name", ["paper_corridor", "office", "office_few", "hall", "hall_kills", "minimal"])
def test_shipped_scenarios_place_every_robot_in_the_room(name):
    sc = load(name)
    assert placement_problems(sc.all_robots, sc.room, sc.world.airframe.radius_m) == []


def test_generated_explorers_that_spill_out_of_the_room_are_refused():
    # more than the room holds: the cluster runs out of it along its rows
    sc = launcher.resolve(load("minimal"), robots=100)
    with pytest.raises(ConfigError, match="do not fit in the room.*runs out of it.*cluster_columns"):
        launcher.check_generated_placement(sc)
    launcher.check_generated_placement(launcher.resolve(load("minimal"), robots=3))


def test_a_large_cluster_leaves_out_the_slots_past_the_walls_and_grows_longer():
    sc = launcher.resolve(load("hall"), robots=200)  # 28 of them stood outside the hall's walls once
    assert placement_problems(sc.all_robots, sc.room, sc.world.airframe.radius_m) == []
    assert len(sc.all_robots) == 200


def test_the_swarm_size_limit_follows_memory_and_cores():
    n, why = launcher.swarm_size_limit(available_bytes=8 << 30, cores=64)
    assert n == int((8 << 30) * launcher.MEMORY_SHARE // launcher.AGENT_MEMORY_BYTES) and "GiB" in why
    n, why = launcher.swarm_size_limit(available_bytes=1 << 40, cores=2)
    assert n == 2 * launcher.ROBOTS_PER_CORE and "core" in why


def test_a_swarm_over_the_limit_is_refused_unless_max_robots_allows_it():
    limit, _ = launcher.swarm_size_limit()
    with pytest.raises(ConfigError, match="--max-robots"):
        launcher.check_swarm_size(limit + 1, None)
    launcher.check_swarm_size(limit + 1, limit + 1)
    with pytest.raises(ConfigError, match="above --max-robots"):
        launcher.check_swarm_size(limit + 2, limit + 1)
    launcher.check_swarm_size(limit, None)
