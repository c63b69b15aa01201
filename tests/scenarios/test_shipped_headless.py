"""Every shipped scenario runs headless: loads, resolves, steps, and no robot crashes early.

The smoke test Mesa keeps for its examples: a scenario that no longer loads or steps
fails here, whoever changed what.
"""

from pathlib import Path

import numpy as np
import pytest

from swarmbed.core import scenario, wire
from swarmbed.tools.inprocess import run_inprocess

SHIPPED = sorted(Path(scenario.SCENARIO_DIR).glob("*.toml"))


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_every_shipped_scenario_steps_three_seconds_in_process(path):
    sc = scenario.load(path)
    again = scenario.loads(sc.to_toml(), "resolved")
    assert again == sc
    res = run_inprocess(sc, ticks=150)
    assert res.ticks == 150
    assert res.xyz_m.shape == (151, len(sc.robot_ids), 3)
    assert np.isfinite(res.xyz_m).all()
    assert not (res.state == int(wire.RobotState.CRASHED)).any(), f"{path.stem}: a robot crashed in 3 s"
    x0, y0, x1, y1 = sc.room.bounds
    assert (res.xyz_m[..., 0] >= x0 - 0.01).all() and (res.xyz_m[..., 0] <= x1 + 0.01).all()
    assert (res.xyz_m[..., 1] >= y0 - 0.01).all() and (res.xyz_m[..., 1] <= y1 + 0.01).all()
