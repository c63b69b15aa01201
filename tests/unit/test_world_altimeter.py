"""The altimeter: the IR sensor's own reflection off the floor and the ceiling, its noise growing with the distance."""

from __future__ import annotations

import numpy as np
import pytest

from swarmbed.core import scenario
from swarmbed.core.scenario import RobotSpec, Room, Scenario
from swarmbed.core.world_params import Altimeter, WorldParams
from swarmbed.world.world import World

BOX = (((0.0, -2.0), (6.0, -2.0), (6.0, 2.0), (0.0, 2.0)),)
HEIGHT_M = 0.566  # Airframe.height_m: the ceiling distance is measured from the robot's top


def readings(altimeter: Altimeter, z_m: float, n: int = 1500) -> tuple[np.ndarray, np.ndarray]:
    w = World(
        Scenario(room=Room(polygons=BOX), robots=(RobotSpec(id=0, x_m=3.0),), world=WorldParams(altimeter=altimeter))
    )
    alt, ceil = [], []
    for _ in range(n):
        w.place(0, 3.0, 0.0, z_m)  # a fresh frame each time: fresh noise
        s = w.sense(0)
        alt.append(s.altitude_m)
        ceil.append(s.ceiling_m)
    return np.array(alt), np.array(ceil)


@pytest.mark.parametrize("z_m", [0.6, 1.5])
def test_noise_grows_with_the_distance_read(z_m):
    a = Altimeter(sd_m=0.01, sd_per_m=0.04)
    alt, ceil = readings(a, z_m)
    ceiling_m = 2.5 - z_m - HEIGHT_M
    assert alt.mean() == pytest.approx(z_m, abs=0.005)
    assert alt.std() == pytest.approx(0.01 + 0.04 * z_m, rel=0.1)
    assert ceil.mean() == pytest.approx(ceiling_m, abs=0.005)
    assert ceil.std() == pytest.approx(0.01 + 0.04 * ceiling_m, rel=0.1)


def test_without_growth_the_noise_is_constant():
    alt_low, _ = readings(Altimeter(sd_m=0.02), 0.3)
    alt_high, _ = readings(Altimeter(sd_m=0.02), 1.8)
    assert alt_low.std() == pytest.approx(0.02, rel=0.1)
    assert alt_high.std() == pytest.approx(0.02, rel=0.1)


def test_the_paper_corridor_gives_its_robots_the_growing_noise():
    a = scenario.load("paper_corridor").world.altimeter
    assert a.sd_per_m > 0.0
    assert 0.02 < a.sd_m + a.sd_per_m * 0.6 < 0.05  # a few cm at the flight height


def test_negative_noise_is_an_error():
    with pytest.raises(ValueError, match="sd_per_m"):
        Altimeter(sd_per_m=-0.01)
