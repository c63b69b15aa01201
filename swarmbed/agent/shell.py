"""What the two agent shells share (agent/process.py: one robot; agent/pack.py: several).

Sending one cycle's decision on the bus, the watch on the world's silence (the fail-safe
report), and the watch on hung controller cycles.
"""

from __future__ import annotations

import asyncio
import time
from typing import Protocol

from swarmbed.agent.runner import Decision
from swarmbed.core import wire
from swarmbed.core.outbox import Outbox

RX_WAIT_S = 2.0  # lockstep: how long a frame waits for the radio batch it was promised
WORLD_SILENT_S = 1.0  # wall time without a sense frame before the robot reports failsafe
WATCH_S = 1.0  # how often the shell looks for a hung controller and a silent world


class Watched(Protocol):
    """What the watches below read and call on a shell (AgentProcess or PackProcess)."""

    steps: int
    last_frame_s: float

    def _failsafe_telemetry(self) -> None: ...

    def check_cycle(self, now_s: float) -> None: ...


def send_decision(outbox: Outbox, k: int, keys: tuple[str, str, str], tick: int, d: Decision, with_cmd: bool) -> None:
    """A brain's decision on the bus: its packets, then its command (with its telemetry inside
    when `with_cmd`: one message instead of two), else the telemetry after it."""
    key_tx, key_cmd, key_tel = keys
    send = outbox.send
    for out in d.tx:
        send(key_tx, wire.Tx(tick, int(out.medium), out.dest, out.payload))
    tel = b""
    if d.telemetry is not None and with_cmd:
        tel = outbox.encode_for(key_tel, d.telemetry)
    send(key_cmd, wire.Cmd(k, tick, d.pitch_rad, d.roll_rad, d.yaw_rad, d.thrust_frac, d.flags, len(d.tx), tel))
    if d.telemetry is not None and not with_cmd:
        send(key_tel, d.telemetry)


async def watch(stop: asyncio.Event, agent: Watched) -> None:
    """Until `stop`, once every WATCH_S of wall time: a controller cycle under way for more than
    CYCLE_BUDGET_S is declared hung (`agent.check_cycle`: caught within CYCLE_BUDGET_S + WATCH_S),
    and a world silent for WORLD_SILENT_S after `agent` stepped at least once is reported
    (`agent._failsafe_telemetry()`: one robot, or every robot of a pack).

    One timer for both, at 1 Hz: a wake-up of the event loop costs tens of µs, which a slow
    lockstep run (0.1x at 200 robots) divides among few ticks; at 10 Hz the cycle watch alone
    cost a 200-robot run about a third of its agents' CPU.
    """
    while not stop.is_set():
        try:
            await asyncio.wait_for(stop.wait(), WATCH_S)
        except TimeoutError:
            now = time.monotonic()
            agent.check_cycle(now)
            if agent.steps and now - agent.last_frame_s > WORLD_SILENT_S:
                agent._failsafe_telemetry()


def failsafe_telemetry(k: int, last_tick: int) -> wire.Telemetry:
    """Robot k's report that the world fell silent after `last_tick` (its firmware flies the fail-safe)."""
    return wire.Telemetry(k, last_tick, 0, "failsafe", -1, [], -1, -1, -1, {"world_silent_s": WORLD_SILENT_S})
