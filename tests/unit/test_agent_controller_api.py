"""The controller API and the shell's side of it (agent/controller.py, agent/runner.py):
finding a controller, choosing it per robot, checking what it returns, failing safe."""

import math
import os
import textwrap
from pathlib import Path

import pytest

from swarmbed.agent import runner
from swarmbed.agent.brain import PaperController, SwarmController
from swarmbed.agent.controller import BROADCAST, Command, Outgoing
from swarmbed.core import scenario, wire
from swarmbed.core.schema import ConfigError
from swarmbed.tools.inprocess import Lockstep, run_inprocess
from swarmbed.tools.launcher import resolve

PAPER = scenario.load("paper_corridor")


def sense(k=1, tick=0, flags=0, altitude_m=1.0):
    return wire.Sense(k, tick, tick * 0.02, [], [3.0] * 8, altitude_m, 1.5, flags, 1.0, 0)


def view(controller="", role="explorer"):
    return scenario.AgentView(1, role, "landed", None, PAPER.agent, 7, 0, controller=controller)


@pytest.fixture
def user_module(tmp_path, monkeypatch):
    """A controller module in a folder of its own, on SWARMBED_CONTROLLER_PATH."""
    (tmp_path / "my_ctl.py").write_text(
        textwrap.dedent("""
        from swarmbed.agent.controller import Command, Outgoing
        from swarmbed.core import wire

        class Hover:
            def __init__(self, robot):
                self.robot = robot
            def step(self, sense, heard):
                return Command(thrust_frac=1.0, flags=wire.CMD_MOTORS_ON, mode="hover", telemetry={"n": len(heard)})

        class Raises:
            def __init__(self, robot):
                self.calls = 0
            def step(self, sense, heard):
                self.calls += 1
                raise RuntimeError("boom")

        class BadInit:
            def __init__(self, robot):
                raise ValueError("no")

        class Garbage:
            def __init__(self, robot):
                pass
            def step(self, sense, heard):
                return Command(pitch_rad=float("nan"), thrust_frac=1.0, flags=wire.CMD_MOTORS_ON,
                               tx=[Outgoing(wire.Medium.RADIO, 3, b"x" * 11)])
    """)
    )
    monkeypatch.setenv(runner.PATH_ENV, str(tmp_path))
    return tmp_path


# -- finding a controller ---------------------------------------------------------------


def test_builtins_by_short_name_and_the_default():
    assert runner.load("swarm") is SwarmController
    assert runner.load("paper") is PaperController
    assert runner.load("") is SwarmController  # nothing set: today's behaviour


def test_a_user_controller_from_the_path_folder(user_module):
    cls = runner.load("my_ctl:Hover")
    assert cls.__name__ == "Hover"


def test_errors_name_the_fix(monkeypatch):
    monkeypatch.delenv(runner.PATH_ENV, raising=False)
    with pytest.raises(runner.ControllerError, match="SWARMBED_CONTROLLER_PATH"):
        runner.load("no_such_module_anywhere:X")
    with pytest.raises(runner.ControllerError, match="has no class 'Nope'"):
        runner.load("swarmbed.agent.brain:Nope")
    with pytest.raises(runner.ControllerError, match="package.module:ClassName"):
        runner.load("just.a.module")


# -- choosing it ------------------------------------------------------------------------


def test_a_robot_s_own_choice_beats_its_role_s_which_beats_the_agent_s():
    sc = scenario.loads(
        textwrap.dedent("""
        [agent]
        controller = "a:All"
        [agent.role_controller]
        explorer = "e:Explorers"
        [[robots]]
        id = 0
        role = "base"
        [[robots]]
        id = 1
        x_m = 1.0
        [[robots]]
        id = 2
        x_m = 2.0
        controller = "mine:Mine"
    """)
    )
    assert [scenario.agent_view(sc, k).controller for k in (0, 1, 2)] == ["a:All", "e:Explorers", "mine:Mine"]
    # what the run folder keeps loads back the same
    again = scenario.loads(sc.to_toml())
    assert [scenario.agent_view(again, k).controller for k in (0, 1, 2)] == ["a:All", "e:Explorers", "mine:Mine"]
    # --controller says what runs, for every robot
    cli = resolve(sc, controller="paper")
    assert [scenario.agent_view(cli, k).controller for k in (0, 1, 2)] == ["paper"] * 3


def test_a_malformed_choice_is_a_config_error():
    with pytest.raises(ConfigError, match="controller"):
        scenario.loads('[agent]\ncontroller = "not a spec!"')
    with pytest.raises(ConfigError, match="--controller"):
        resolve(PAPER, controller="x:")


# -- what it returns --------------------------------------------------------------------


@pytest.mark.parametrize(
    "bad, why",
    [
        (None, "expected a swarmbed.agent.controller.Command"),
        (Command(pitch_rad=math.nan), "pitch_rad = nan"),
        (Command(roll_rad=math.inf), "roll_rad"),
        (Command(yaw_rad=2.0), "attitude"),
        (Command(thrust_frac=-0.1), "thrust_frac"),
        (Command(flags=1 << 5), "flags"),
        (Command(flags=wire.CMD_CONTROLLER_FAILED), "flags"),  # the shell's to set, not a controller's
        (Command(tx=[Outgoing(wire.Medium.RADIO, BROADCAST, b"x" * 11)]), "11 bytes"),
        (Command(tx=[Outgoing(wire.Medium.RADIO, BROADCAST, b"")]), "0 bytes"),
        (Command(tx=[Outgoing(wire.Medium.RADIO, -5, b"x")]), "dest"),
        (Command(tx=[Outgoing(7, BROADCAST, b"x")]), "medium"),
        (Command(tx=[b"raw"]), "Outgoing packets"),
        (Command(telemetry={"a": "text"}), "telemetry"),
        (Command(tx=[Outgoing(wire.Medium.RADIO, BROADCAST, b"x")] * 65), "65 packets"),
        # the built-ins' telemetry fields, which a user's controller may fill too
        (Command(hops=(1, 2)), "hops"),
        (Command(hops=(1, 2, "3")), "hops"),
        (Command(waypoint_b=[0.0, math.nan]), "waypoint_b"),
        (Command(waypoint_b=(1.0, 2.0)), "waypoint_b"),
        (Command(ref_beacon=1.5), "ref_beacon"),
        (Command(role=2), "role"),
    ],
)
def test_garbage_is_refused_with_what_is_wrong(bad, why):
    with pytest.raises(runner.ControllerError, match=why.replace("(", r"\(")):
        runner.check(bad)


def test_a_good_command_passes_as_it_is():
    cmd = Command(
        0.1,
        -0.1,
        0.2,
        1.1,
        wire.CMD_MOTORS_ON,
        [Outgoing(wire.Medium.IR, 3, b"0123456789")],
        mode="m",
        telemetry={"x": 1.0, "n": 2},
    )
    assert runner.check(cmd) is cmd


# -- failing safe -----------------------------------------------------------------------


def test_a_controller_that_raises_is_out_and_the_robot_sinks_then_stops(user_module):
    r = runner.Runner(view("my_ctl:Raises"))
    ctl = r.controller
    d = r.step(sense(tick=10), [])
    assert r.failed and "RuntimeError: boom" in r.failed and r.failed_tick == 10
    assert d.flags == wire.CMD_MOTORS_ON | wire.CMD_CONTROLLER_FAILED and d.thrust_frac == runner.SINK_THRUST_FRAC
    assert (d.pitch_rad, d.roll_rad, d.yaw_rad, d.tx) == (0.0, 0.0, 0.0, [])
    assert d.telemetry.mode == runner.FAILED_MODE and d.telemetry.terms["controller_error"] == 1.0
    landed = r.step(sense(tick=11, flags=wire.FLAG_LANDED, altitude_m=0.0), [])
    assert landed.flags == wire.CMD_CONTROLLER_FAILED and landed.thrust_frac == 0.0  # on the floor: motors off
    assert ctl.calls == 1  # never called again


def test_garbage_is_never_sent_the_fail_safe_answers_that_very_cycle(user_module):
    r = runner.Runner(view("my_ctl:Garbage"))
    d = r.step(sense(tick=7), [])
    assert "pitch_rad = nan" in r.failed and r.failed_tick == 7
    assert (d.pitch_rad, d.tx, d.thrust_frac) == (0.0, [], runner.SINK_THRUST_FRAC)
    assert d.flags == wire.CMD_MOTORS_ON | wire.CMD_CONTROLLER_FAILED


def test_a_bad_telemetry_field_fails_the_controller_not_the_process(user_module):
    (user_module / "bad_hops.py").write_text(
        "from swarmbed.agent.controller import Command\n"
        "class BadHops:\n"
        "    def __init__(self, robot): pass\n"
        "    def step(self, sense, heard): return Command(thrust_frac=1.0, hops=(1, 2))\n"
    )
    r = runner.Runner(view("bad_hops:BadHops"))
    d = r.step(sense(tick=4), [])  # the telemetry cycle: a tuple of 2 would not fit the log's record
    assert "hops" in r.failed and d.telemetry.mode == runner.FAILED_MODE
    assert d.flags & wire.CMD_CONTROLLER_FAILED


def test_a_module_that_raises_as_it_is_imported_is_a_controller_error(user_module):
    (user_module / "broken_ctl.py").write_text("raise RuntimeError('half-written')\n")
    with pytest.raises(runner.ControllerError, match="importing 'broken_ctl' raised RuntimeError: half-written"):
        runner.load("broken_ctl:X")


def test_the_path_folders_go_in_front_even_if_already_on_sys_path(user_module, monkeypatch):
    import sys

    monkeypatch.setattr(sys, "path", [*sys.path, str(user_module)])  # already there, but last
    runner.load("my_ctl:Hover")
    assert sys.path[0] == str(user_module) and sys.path.count(str(user_module)) == 1


def test_a_controller_that_fails_to_build_flies_the_fail_safe(user_module):
    r = runner.Runner(view("my_ctl:BadInit"))
    assert "ValueError: no" in r.failed
    assert r.step(sense(), []).telemetry.mode == runner.FAILED_MODE


def test_a_perched_robot_whose_controller_fails_stays_perched():
    d = runner.failsafe_command(sense(flags=wire.FLAG_PERCHED))
    assert d.flags == 0 and not d.flags & wire.CMD_RELEASE


def test_telemetry_of_a_user_controller_on_the_telemetry_cycles(user_module):
    r = runner.Runner(view("my_ctl:Hover"))
    rx = [wire.RxPacket(0, 0, 1, 0, b"\x01")]
    t = r.step(sense(tick=4), rx).telemetry
    assert (t.mode, t.terms, t.role, t.robot_id, t.tick) == ("hover", {"n": 1.0}, int(wire.Role.EXPLORER), 1, 4)
    assert isinstance(t.terms["n"], float)


# -- in-process, as a user tests one ---------------------------------------------------


def test_in_process_loads_the_scenario_s_controllers_and_overrides_them(user_module):
    sc = scenario.loads(
        'duration_s = 0.2\n[[robots]]\nid = 0\nrole = "base"\n[[robots]]\nid = 1\nx_m = 1.0\n'
        '[agent]\ncontroller = "my_ctl:Hover"'
    )
    sim = Lockstep(sc)
    assert {type(r.controller).__name__ for r in sim.brains.values()} == {"Hover"}
    assert type(Lockstep(sc, "paper").brains[1].controller) is PaperController
    res = run_inprocess(sc, keep_telemetry=True)
    assert {t.mode for t in res.telemetry[1]} == {"hover"}


# -- the built-ins' explorer modes ------------------------------------------------------


def test_the_explorer_changes_mode_only_by_its_table():
    import numpy as np

    from swarmbed.agent.explorer_role import TRANSITIONS, ExplorerRole, Mode, TransitionError

    ex = ExplorerRole(view(), np.random.default_rng(0))
    assert ex.mode is Mode.LANDED
    ex.enter(Mode.TAKEOFF)
    ex.enter(Mode.TAKEOFF)  # staying is no change
    with pytest.raises(TransitionError, match="takeoff -> perch_climb"):
        ex.enter(Mode.PERCH_CLIMB)  # it must fly its waypoints first
    assert set(TRANSITIONS) == set(Mode) and not TRANSITIONS[Mode.CRASHED]
    assert all(Mode.CRASHED in nxt for m, nxt in TRANSITIONS.items() if m not in (Mode.CRASHED, Mode.PERCHED))


# -- every shipped example, in-process (a smoke test: they run and do what they say) ----


EXAMPLES = Path(__file__).resolve().parents[2] / "examples"


@pytest.mark.parametrize("name", sorted(p.name for p in EXAMPLES.iterdir() if (p / f"{p.name}.toml").is_file()))
def test_every_example_runs_in_process(name, monkeypatch):
    monkeypatch.setenv(runner.PATH_ENV, str(EXAMPLES / name))
    sc = scenario.load(EXAMPLES / name / f"{name}.toml")
    res = run_inprocess(sc, ticks=250, keep_telemetry=True)
    assert not (res.state == wire.RobotState.CRASHED).any()
    modes = {t.mode for k in res.ids for t in res.telemetry[k]}
    assert runner.FAILED_MODE not in modes and modes - {""}, modes


def test_controller_path_is_absolute_and_keeps_what_the_environment_had(tmp_path, monkeypatch):
    from swarmbed.tools.launcher import controller_path

    monkeypatch.chdir(tmp_path)
    (tmp_path / "mine").mkdir()
    monkeypatch.setenv(runner.PATH_ENV, "/elsewhere")
    assert controller_path(["mine"]).split(os.pathsep) == [str(tmp_path / "mine"), "/elsewhere"]
    with pytest.raises(ConfigError, match="--controller-path nope: no such folder"):
        controller_path(["nope"])
