"""Controllers that break the API mid-flight, for tests/integration/test_controllers.py.

Each flies as the example wanderer does (examples/wanderer, on SWARMBED_CONTROLLER_PATH too),
then, from FAIL_S of simulated time, raises, returns garbage, or hangs.
"""

import math
import time

from wanderer import Wanderer

FAIL_S = 3.0


class Raises(Wanderer):
    def step(self, sense, heard):
        if sense.sim_time_s >= FAIL_S:
            raise ZeroDivisionError("a bug in the user's controller")
        return super().step(sense, heard)


class Garbage(Wanderer):
    def step(self, sense, heard):
        cmd = super().step(sense, heard)
        if sense.sim_time_s >= FAIL_S:
            cmd.pitch_rad = math.nan
        return cmd


class Hangs(Wanderer):
    def step(self, sense, heard):
        if sense.sim_time_s >= FAIL_S:
            time.sleep(3600)
        return super().step(sense, heard)


class Oversized(Wanderer):
    def step(self, sense, heard):
        cmd = super().step(sense, heard)
        if sense.sim_time_s >= FAIL_S:
            from swarmbed.agent.controller import BROADCAST, Outgoing
            from swarmbed.core import wire

            cmd.tx.append(Outgoing(wire.Medium.RADIO, BROADCAST, b"x" * 11))
        return cmd
