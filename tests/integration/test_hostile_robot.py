"""A hostile robot against a live run, in both clocks.

The harness is a Zenoh client with one robot's credentials (robot 1, whose real agent runs
too: a compromised robot process) that does on its own keys everything the ACL lets it do:
floods them, sends garbage, messages of the wrong schema, a tick of 10**12, a forged
sequence number, a Cmd claiming a million packets or a tick to come, telemetry of 0.93 MB.
The run must finish, the other robot (the base, 0) must keep its ticks (lockstep: never
hung, the run within BOUND_S; realtime: back on time after the attack), nothing may be
lost from the servers' record in the log, and what robot 1 sent that was refused or not
logged must be counted, under robot 1 and a reason. It also checks that the run holds no
other process's password anywhere a robot process of the same user could read it.
"""

from __future__ import annotations

import os
import threading
import time
from pathlib import Path

import psutil
import pytest
from conftest import live_run, on_time_share

from swarmbed.core import bus, credentials, wire
from swarmbed.core.scenario import TICK_S, load
from swarmbed.tools import launcher

HOSTILE, OTHER = 1, 0
DURATION_S = {"lockstep": 4.0, "realtime": 13.0}
# lockstep: the one lie about n_tx costs the radio's PACKETS_TIMEOUT_S (10 s) once, then
# 20 ms a tick at most; a 4 s run of the minimal scenario takes 2-8 s here under load
BOUND_S = 90.0
# realtime: a flood on radio/tx/K still reaches the radio and the recorder (Zenoh's downsampling
# would drop a robot's packets sent back to back in one tick), and their Python callbacks take
# the CPU from the tick loop while it lasts: how long depends on the machine's load, not on
# swarmbed (a whole-run share of 0.35 on time passed here at 0.72-0.96 and failed in one CI run
# at 0.30, where 4 busy processes gave 0.28-0.29 side by side). What must hold is that the run
# recovers once the flood is drained, judged against the same run before the attack: the
# attack starts at ATTACK_S, the share of ticks on time in the seconds before it is the
# baseline (the first one, start-up, left out), and the last RECOVERED_S must reach
# RECOVERED_MIN of it. A world that sprints to pay back its lag, or never catches up, stays
# near 0 to the end.
ATTACK_S = {"lockstep": 0.1, "realtime": 3.0}
RECOVERED_S = 3
RECOVERED_MIN = 0.5
KINDS_TRIED = (
    "garbage",
    "wrong_kind",
    "tick_1e12",
    "forged_seq",
    "n_tx_1e6",
    "future_tick",
    "forged_id",
    "oversized_telemetry",
    "oversized_cmd",
    "tx_flood",
    "cmd_flood",
    "tx_forged_tick",
)


class Hostile:
    """Robot 1's credentials, its own keys, and nothing else."""

    def __init__(self, endpoint: str, run: str, password: str):
        self.keys = wire.Keys(run)
        self.session = bus.open_session([endpoint], credentials.Secret(f"robot-{HOSTILE}", password))
        self.cond = threading.Condition()
        self.tick = -1
        self.sent: dict[str, int] = {}
        self._sub = bus.subscribe(self.session, self.keys.clock, self._on_clock)

    def _on_clock(self, _key, payload):
        try:
            c = wire.decode(payload, wire.Clock)
        except wire.WireError:
            return
        with self.cond:
            self.tick = max(self.tick, c.tick)
            self.cond.notify_all()

    def wait_tick(self, n: int, timeout_s: float = 120.0) -> int:
        with self.cond:
            assert self.cond.wait_for(lambda: self.tick >= n, timeout_s), f"the run never reached tick {n}"
            return self.tick

    def put(self, what: str, key: str, payload: bytes, times: int = 1) -> None:
        for _ in range(times):
            self.session.put(key, payload)
        self.sent[what] = self.sent.get(what, 0) + times

    def attack(self) -> None:
        k, keys = HOSTILE, self.keys
        tel = wire.Telemetry(k, 0, int(wire.Role.EXPLORER), "x" * 50, -1, [], -1, -1, -1, {})
        for key in (keys.cmd(k), keys.tx(k), keys.telemetry(k)):
            self.put("garbage", key, os.urandom(37), 50)
            self.put("garbage", key, b"", 5)
        self.put(
            "wrong_kind", keys.telemetry(k), wire.encode(wire.Clock(10**6, 1e4, 0, int(wire.RunState.FINISHED))), 5
        )
        self.put(
            "wrong_kind",
            keys.tx(k),
            wire.encode(wire.Truth(1, 0.02, [wire.RobotTruth(77, 1, 1, 1, 0, 0, 0, 0, 0, 0, 1.0, 0.0, 1)])),
            5,
        )
        self.put(
            "tick_1e12", keys.telemetry(k), wire.encode(wire.Telemetry(k, 10**12, 2, "x", -1, [], 0, 0, 0, {}), 5), 3
        )
        self.put("forged_seq", keys.telemetry(k), wire.encode(tel, 0xC0FFEE), 3)
        now = self.wait_tick(0)
        for t in range(now, now + 5):
            t = self.wait_tick(t)
            self.put("n_tx_1e6", keys.cmd(k), wire.encode(wire.Cmd(k, t, 0, 0, 0, 1.0, 1, 10**6)))
        self.put("future_tick", keys.cmd(k), wire.encode(wire.Cmd(k, 10**9, 0.3, 0.3, 0, 2.0, 1, 0)), 5)
        self.put("forged_id", keys.cmd(k), wire.encode(wire.Cmd(OTHER, self.tick, 0, 0, 0, 0.0, 0, 0)), 5)
        self.put(
            "oversized_telemetry",
            keys.telemetry(k),
            wire.encode(wire.Telemetry(k, self.tick, 2, "x", -1, [], 0, 0, 0, {"pad": 0.0})) + os.urandom(930_000),
            5,
        )
        self.put("oversized_cmd", keys.cmd(k), os.urandom(4000), 5)
        tx = wire.encode(wire.Tx(self.tick, int(wire.Medium.RADIO), wire.BROADCAST, os.urandom(10)))
        self.put("tx_flood", keys.tx(k), tx, 20_000)
        self.put("cmd_flood", keys.cmd(k), wire.encode(wire.Cmd(k, self.tick, 0, 0, 0, 1.0, 1, 3)), 20_000)
        for t in (10**6, 2**40, -5, 10**12):
            self.put("tx_forged_tick", keys.tx(k), wire.encode(wire.Tx(t, 0, -1, b"0123456789")), 250)

    def close(self):
        self._sub.undeclare()
        self.session.close()


def no_password_readable(out: Path, creds: dict[str, str], pids: list[int]) -> list[str]:
    """Where a robot process of this user could read a password other than control's: a file
    under the run folder, or a child's command line or environment."""
    secret = {u: p for u, p in creds.items() if u != "control"}
    found = []
    for f in out.rglob("*"):
        if f.is_file():
            data = f.read_bytes()
            found += [f"{f}: {u}" for u, p in secret.items() if p.encode() in data]
    for pid in pids:
        try:
            p = psutil.Process(pid)
            text = " ".join(p.cmdline()) + " " + " ".join(f"{k}={v}" for k, v in p.environ().items())
        except psutil.Error:
            continue
        found += [f"pid {pid}: {u}" for u, pw in secret.items() if pw in text]
    return found


@pytest.mark.timeout(400)
@pytest.mark.parametrize("clock", ["lockstep", "realtime"])
def test_a_hostile_robot_cannot_stall_flood_or_corrupt_a_run(tmp_path, clock):
    sc = launcher.resolve(load("minimal"), clock=clock, duration_s=DURATION_S[clock])
    out = tmp_path / "run"
    lr = launcher.LocalRun(sc, out, progress=False)
    t0 = time.monotonic()
    with live_run(lr) as (s, runner):
        hostile = Hostile(lr.endpoint, lr.rd.run, lr.creds[f"robot-{HOSTILE}"])
        try:
            hostile.wait_tick(round(ATTACK_S[clock] / TICK_S))
            leaks = no_password_readable(out, lr.creds, [c.popen.pid for c in lr.children.values() if c.popen])
            hostile.attack()
            runner.join(BOUND_S)
            wall_s = time.monotonic() - t0
        finally:
            hostile.close()
    print(
        f"\n{clock}: {sum(hostile.sent.values())} hostile messages ({len(hostile.sent)} kinds: "
        f"{hostile.sent}); run {wall_s:.1f} s, on time {s['timing']['ticks_on_time_frac']}, "
        f"by s {s['timing']['on_time_by_s']}, dropped {s['timing']['lag_dropped_s']} s, "
        f"log {s['log']}, robot {HOSTILE} limited {s['robots_limited'].get(str(HOSTILE))}"
    )
    assert set(hostile.sent) == set(KINDS_TRIED)
    assert leaks == [], leaks
    # the run finished, every process exited cleanly: 0 crashes
    assert s["failure"] is None and not s["interrupted"], s["failure"]
    assert s["ticks"] == sc.ticks
    assert all(rc == 0 for rc in s["exit_codes"].values()), s["exit_codes"]
    assert wall_s < BOUND_S
    # the other robot kept its ticks
    assert OTHER not in s["robots_hung"] and OTHER not in s["robots_lost"]
    if clock == "realtime":
        by_s = s["timing"]["on_time_by_s"]
        baseline = on_time_share(by_s, slice(1, round(ATTACK_S[clock])))
        recovered = on_time_share(by_s, slice(-RECOVERED_S, None))
        assert recovered >= RECOVERED_MIN * baseline, (baseline, recovered, s["timing"])
    # nothing lost from the servers' record; what robot 1 sent and was refused is counted under it
    assert s["log"]["complete"], s["log"]
    assert s["counters"]["recorder"]["gaps_total"] < 10_000
    limited = s["robots_limited"].get(str(HOSTILE), {})
    assert sum(limited.values()) > 1000, limited
    assert str(OTHER) not in s["robots_limited"], s["robots_limited"]
    if clock == "lockstep":
        assert s["deterministic"] is False  # it lied about its packets: said, not hidden
        assert limited.get("world_n_tx_clamped", 0) + limited.get("world_cmd_repeated", 0) >= 1
