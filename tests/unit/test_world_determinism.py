"""Same scenario, seed and commands: bit-identical truth (digest); another seed: another truth."""

from __future__ import annotations

import math
import subprocess
import sys
from pathlib import Path

import numpy as np

from swarmbed.core import wire
from swarmbed.core.scenario import load
from swarmbed.world.world import World

ON = wire.CMD_MOTORS_ON


def drive(w: World, ticks: int, seed: int = 7, sense: bool = False) -> str:
    """A fixed, busy command schedule: take-offs, tilts, yaw, a perch request, some collisions."""
    cmd_rng = np.random.default_rng(seed)
    for t in range(ticks):
        for k in w.ids:
            pitch, roll, yaw = cmd_rng.normal(0.0, 0.08, 3)
            thrust = 1.25 if t < 40 else 1.0 + 0.02 * math.sin(t / 20 + k)
            w.apply(k, wire.Cmd(k, w.tick, float(pitch), float(roll), float(yaw), thrust, ON, 0))
        w.step()
        if sense:
            w.sense_all()
        w.drain_events()
    return w.digest()


def scenario(seed=1):
    return load("paper_corridor").with_robot_count(8).replace(seed=seed)


def test_same_seed_same_digest_other_seed_other_digest():
    a = drive(World(scenario(1)), 300)
    b = drive(World(scenario(1)), 300)
    c = drive(World(scenario(2)), 300)
    assert a == b
    assert a != c


def test_interleaved_worlds_do_not_share_state():
    w1, w2 = World(scenario(1)), World(scenario(1))
    ref = drive(World(scenario(1)), 100)
    rng1, rng2 = np.random.default_rng(7), np.random.default_rng(7)
    for t in range(100):
        for w, rng in ((w1, rng1), (w2, rng2)):
            for k in w.ids:
                pitch, roll, yaw = rng.normal(0.0, 0.08, 3)
                thrust = 1.25 if t < 40 else 1.0 + 0.02 * math.sin(t / 20 + k)
                w.apply(k, wire.Cmd(k, w.tick, float(pitch), float(roll), float(yaw), thrust, ON, 0))
            w.step()
    assert w1.digest() == w2.digest() == ref


def test_reading_the_sensors_does_not_change_the_truth():
    assert drive(World(scenario(1)), 150, sense=True) == drive(World(scenario(1)), 150, sense=False)


def test_sensor_frames_are_reproducible():
    def frames():
        w = World(scenario(3))
        out = []
        for _ in range(60):
            w.step()
            out.append(wire.encode(w.sense(2)))
        return out

    assert frames() == frames()


def test_digest_is_the_same_in_another_process():
    code = (
        f"import sys; sys.path.insert(0, {str(Path(__file__).parent)!r});"
        "import test_world_determinism as t; from swarmbed.world.world import World;"
        "print(t.drive(World(t.scenario(1)), 200))"
    )
    out = subprocess.run([sys.executable, "-c", code], capture_output=True, text=True, timeout=120, check=True)
    assert out.stdout.strip() == drive(World(scenario(1)), 200)


def test_digest_changes_every_tick_and_covers_the_start():
    w1, w2 = World(scenario(1)), World(scenario(5))
    assert w1.digest() == w2.digest()  # the same start: the seeded trims are not part of the truth
    seen = {w1.digest()}
    for _ in range(5):
        w1.step()
        seen.add(w1.digest())
    assert len(seen) == 6
