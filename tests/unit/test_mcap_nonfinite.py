"""A NaN or infinite value in a message must not make the log unreadable.

JSON has no NaN: the recorder writes such floats as null; the reader gives them back as NaN.
"""

import math
import sys

from swarmbed.core import wire
from swarmbed.core.scenario import load
from swarmbed.tools import mcap_read
from swarmbed.tools.recorder import Recorder

T0_NS = 1_800_000_000_000_000_000


def test_nan_telemetry_terms_read_back_as_nan(tmp_path):
    sc = load("minimal")
    keys = wire.Keys("nan")
    path = tmp_path / "run.mcap"
    with open(path, "wb") as f:
        rec = Recorder(
            f,
            run="nan",
            scenario=sc,
            scenario_toml=sc.to_toml(),
            versions={"swarmbed": "test", "python": sys.version.split()[0]},
            start_ns=T0_NS,
        )
        for tick in range(3):
            value = float("nan") if tick == 1 else float(tick)
            tele = wire.Telemetry(1, tick, 2, "waypoint", 0, [float("inf"), 0.0, 1.0], -1, -1, -1, {"dir": value})
            rec.on_message(keys.telemetry(1), wire.encode(tele, tick), T0_NS + tick * 20_000_000)
        rec.finish()
    run = mcap_read.read_run(path)
    track = run.telemetry[1]
    assert list(track.tick) == [0, 1, 2]
    dirs = track.terms["dir"]
    assert dirs[0] == 0.0 and math.isnan(dirs[1]) and dirs[2] == 2.0
