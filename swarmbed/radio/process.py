"""`swarmbed radio`: the radio emulator process — the thin shell around `swarmbed.radio.channel.Channel`.

It hears every robot's `radio/tx/K` (the key, not the packet, says who sent it), keeps
the newest ground truth from the world server, and publishes on `radio/rx/J` what
robot J hears.

Lockstep, one tick: the world's `Barrier n` names the robots that answered tick n and
how many packets each sent; once all of those packets are in, the channel gates
them against truth n, every robot that hears something at n + 1 gets one `Rx` batch,
and `RadioTick n` tells the world which robots those are. Realtime: every truth frame
delivers whatever is due, without waiting.

Faults (`swarmbed.core.faults`): the schedule's radio blackouts, area blackouts and
partitions, and live ones from `swarmbed fault` on the control key, open a window on
the channel at the tick being gated; each is a "fault" event when it opens and
another when it closes.
"""

from __future__ import annotations

import argparse
import json
import logging
import math
import threading
import time
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from swarmbed.core import bus, credentials, faults, shutdown, wire
from swarmbed.core.outbox import Outbox
from swarmbed.core.scenario import TICK_HZ, Scenario, load
from swarmbed.core.shell import add_process_arguments
from swarmbed.radio.channel import Channel

if TYPE_CHECKING:
    import zenoh

    from swarmbed.core.radio_params import RadioParams

log = logging.getLogger("swarmbed.radio")

PACKETS_TIMEOUT_S = 10.0  # a robot's packets named in a barrier must arrive within this
# A robot whose packets once failed to come (it claimed more than it sent) is waited for this
# long from then on: one lie costs the run PACKETS_TIMEOUT_S once, not every tick.
UNTRUSTED_WAIT_S = 0.02
FLOOD_FACTOR = 2  # packets a robot may hand in per tick before they are refused unseen: this x the most it can use


def max_packets_per_tick(params: RadioParams) -> int:
    """The most packets a robot can have on the air or queued for one tick: a tick of its
    budget and a full queue (`Channel.submit`); the world clamps a Cmd's n_tx to it too."""
    return math.ceil(params.budget_pps / TICK_HZ) + params.queue_packets


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_process_arguments(p, out=True)


class RadioServer:
    def __init__(self, scenario: Scenario, run: str, session: zenoh.Session, out: Path) -> None:
        self.sc = scenario
        self.keys = wire.Keys(run)
        self.out = out
        self.lockstep = scenario.clock == "lockstep"
        self.channel = Channel(scenario.radio, scenario.room.segments, scenario.seed, robot_ids=scenario.robot_ids)
        self.outbox = Outbox(session)
        self.cond = threading.Condition()
        self.tx_count: dict[tuple[int, int], int] = {}  # (robot, tick) -> packets received
        self.barriers: list[wire.Barrier] = []
        self.truth: wire.Truth | None = None
        self.truth_arrays: tuple[np.ndarray, np.ndarray, set[int]] | None = None
        self.stop = shutdown.Stop()  # set by SIGTERM/SIGINT in run(): no lock in the handler
        self.finished = threading.Event()
        self.malformed = 0
        self.max_tx = max_packets_per_tick(scenario.radio)
        self.robot_set = frozenset(scenario.robot_ids)
        self.last_gated = -1
        self.tx_this_tick: dict[int, tuple[int, int]] = {}  # robot -> (tick, packets handed in at it)
        self.refused: dict[int, dict[str, int]] = {}  # robot -> reason -> packets (or claims) refused
        self.untrusted: set[int] = set()
        self.gated_ticks = 0
        self.gate_cpu_s = 0.0
        self.controls: list[wire.Control] = []
        self.plan = faults.schedule(scenario, faults.RADIO_KINDS)
        self.fault_ends: list[tuple[int, str, list[int], dict[str, Any]]] = []  # logged when the window closes
        for k in scenario.robot_ids:
            self.outbox.declare(self.keys.rx(k))
        self.outbox.declare(self.keys.radio_tick)
        self.outbox.declare(self.keys.events)
        self._subs = [
            bus.subscribe_msgs(session, self.keys.tx("*"), wire.Tx, self._on_tx, on_malformed=self._on_bad_tx),
            bus.subscribe_msgs(session, self.keys.truth, wire.Truth, self._on_truth),
            bus.subscribe_msgs(session, self.keys.barrier, wire.Barrier, self._on_barrier),
            bus.subscribe_msgs(session, self.keys.clock, wire.Clock, self._on_clock),
            bus.subscribe_msgs(session, self.keys.control, wire.Control, self._on_control),
        ]
        self._token = bus.alive(session, self.keys, "radio")

    # -- callbacks -------------------------------------------------------------------

    def _on_bad_tx(self) -> None:
        with self.cond:
            self.malformed += 1

    def _refuse(self, k: int, reason: str, n: int = 1) -> None:
        """(lock held) count what robot k sent that the radio did not take."""
        d = self.refused.setdefault(k, {})
        d[reason] = d.get(reason, 0) + n

    def _on_tx(self, key: str, tx: wire.Tx) -> None:
        sender = self.keys.robot_of(key)  # a WireError here is a malformed packet too (bus.subscribe_msgs)
        with self.cond:
            now = self.last_gated + 1 if self.lockstep else (self.truth.tick if self.truth else 0)
            if self.lockstep and not self.last_gated - 50 < tx.tick <= self.last_gated + 2:
                # no robot sends for a tick the world has not reached, nor for one long gated:
                # kept, each would be a count never cleared (a flood of forged ticks, memory)
                self._refuse(sender, "tx_bad_tick")
                return
            seen_tick, n = self.tx_this_tick.get(sender, (now, 0))
            n = n + 1 if seen_tick == now else 1
            self.tx_this_tick[sender] = (now, n)
            if n > FLOOD_FACTOR * self.max_tx:
                self._refuse(sender, "tx_flood")  # refused before the channel: no drop event per packet
                return
            tick = tx.tick if self.lockstep else now
            self.channel.submit(sender, tx, tick)
            if self.lockstep and tx.tick > self.last_gated:
                counted = (sender, tx.tick)
                self.tx_count[counted] = self.tx_count.get(counted, 0) + 1
            self.cond.notify_all()

    def _on_truth(self, _key: str, truth: wire.Truth) -> None:
        ids = np.array([r.robot_id for r in truth.robots], dtype=int)
        xyz = np.array([(r.x_m, r.y_m, r.z_m) for r in truth.robots], dtype=float).reshape(-1, 3)
        alive = {r.robot_id for r in truth.robots if r.state not in (wire.RobotState.DEAD, wire.RobotState.CRASHED)}
        with self.cond:
            self.truth = truth
            self.truth_arrays = (ids, xyz, alive)
            self.cond.notify_all()
        if not self.lockstep:
            self._gate(truth.tick)

    def _on_barrier(self, _key: str, b: wire.Barrier) -> None:
        if not self.lockstep:
            return  # realtime gates on truth frames: kept, the barriers would only pile up
        with self.cond:
            self.barriers.append(b)
            self.cond.notify_all()

    def _on_clock(self, _key: str, c: wire.Clock) -> None:
        if c.state == wire.RunState.FINISHED:
            self.finished.set()
            with self.cond:
                self.cond.notify_all()

    def _on_control(self, _key: str, c: wire.Control) -> None:
        with self.cond:
            self.controls.append(c)

    # -- gating ----------------------------------------------------------------------

    def _faults(self, tick: int) -> None:
        """Blackouts and partitions of the schedule and of `swarmbed fault` that start at `tick`."""
        while self.plan and self.plan[0].tick <= tick:
            p = self.plan.pop(0)
            f = p.fault
            area = f.area_m if p.kind == "area_blackout" else None
            groups = [list(g) for g in f.groups] if p.kind == "partition" else None
            self._open(tick, p.kind, list(p.robots), p.end_tick, area, groups, index=p.index)
        with self.cond:
            controls, self.controls = self.controls, []
        for c in controls:
            if c.kind not in faults.RADIO_KINDS:
                continue
            dur = faults.control_duration_ticks(c)
            area = faults.control_area(c) if c.kind == "area_blackout" else None
            groups = faults.control_groups(c) if c.kind == "partition" else None
            self._open(
                tick,
                c.kind,
                list(c.robots),
                None if dur is None else tick + dur,
                area,
                groups,
                live=True,
                control_id=str(c.params.get("id", "")),
            )
        for end in [e for e in self.fault_ends if e[0] <= tick]:
            self.fault_ends.remove(end)
            _, kind, robots, detail = end
            self._event(tick, "fault", robots, **faults.detail(kind, active=False, **detail))

    def _open(
        self,
        tick: int,
        kind: str,
        robots: list[int],
        end: int | None,
        area: tuple[float, float, float, float] | None,
        groups: list[list[int]] | None,
        **detail: Any,
    ) -> None:
        """One fault window on the channel, its "fault" event now and another when it closes.

        The window cuts every delivery due at ticks tick + 1 .. end (this gate delivers
        tick + 1): with one tick of latency, the packets sent during [tick, end).
        """
        start, stop = tick + 1, None if end is None else end + 1
        if kind == "radio_blackout":
            self.channel.blackout(robots, None, start, stop)
        elif kind == "area_blackout":
            self.channel.blackout(None, area, start, stop)
        else:
            assert groups is not None  # a partition always has its groups (_faults)
            self.channel.partition(groups, start, stop)
        extra: dict[str, Any] = {}  # area bounds (float), groups (JSON)
        if area is not None:
            extra.update(zip(("x_min", "y_min", "x_max", "y_max"), (float(v) for v in area), strict=True))
        if groups is not None:
            extra["groups"] = json.dumps(groups)
        self._event(tick, "fault", robots, **faults.detail(kind, end_tick=end, **detail, **extra))
        if end is not None:
            self.fault_ends.append((end, kind, robots, {**detail, **extra}))

    def _event(self, tick: int, kind: str, robots: list[int], **detail: str | int | float) -> None:
        self.outbox.send(self.keys.events, wire.Event(tick, tick / TICK_HZ, "radio", kind, robots, detail))

    def _gate(self, tick: int) -> list[int]:
        """Deliver everything due at tick + 1 against the newest truth; the receivers."""
        t0 = time.process_time()
        self._faults(tick)
        with self.cond:
            if self.truth_arrays is None:  # lockstep: the wait for packets and truth timed out or stopped
                raise RuntimeError(f"tick {tick}: no truth from the world yet, nothing to gate against")
            ids, xyz, alive = self.truth_arrays
            batches = self.channel.deliver(tick + 1, ids, xyz, alive)
            drops = self.channel.drain_drops()
        for k, packets in batches.items():
            self.outbox.send(self.keys.rx(k), wire.Rx(k, tick + 1, packets))
        # one event per (tick, reason): the log keeps every drop's sender without N² events
        by_reason: dict[tuple[int, str], list[int]] = {}
        for d_tick, sender, _receiver, reason in drops:
            by_reason.setdefault((d_tick, reason), []).append(sender)
        for (d_tick, reason), senders in sorted(by_reason.items()):
            self._event(d_tick, "dropped", senders, reason=reason, count=len(senders))
        self.gated_ticks += 1
        self.gate_cpu_s += time.process_time() - t0
        return sorted(batches)

    def run_lockstep(self) -> None:
        while not self.stop.is_set():
            with self.cond:
                while not self.barriers and not self.stop.is_set() and not self.finished.is_set():
                    self.cond.wait(0.5)
                if not self.barriers:
                    return
                b = self.barriers.pop(0)
                self._await_packets(b)
                for k in b.robots:
                    self.tx_count.pop((k, b.tick), None)
                self.last_gated = max(self.last_gated, b.tick)
                for key in [key for key in self.tx_count if key[1] <= self.last_gated]:
                    del self.tx_count[key]  # packets of robots the barrier did not name
            receivers = self._gate(b.tick)
            self.outbox.send(self.keys.radio_tick, wire.RadioTick(b.tick, receivers))

    def _await_packets(self, b: wire.Barrier) -> None:
        """(lock held) Until every packet the barrier names is in and truth n is here; a robot
        whose packets do not come within PACKETS_TIMEOUT_S is untrusted from then on: waited
        for UNTRUSTED_WAIT_S, and what it claimed and did not send is counted (tx_missing)."""
        t0 = time.monotonic()
        while True:
            missing = self._missing(b)
            have_truth = self.truth is not None and self.truth.tick >= b.tick
            if have_truth and not missing:
                return
            elapsed = time.monotonic() - t0
            lied = missing and missing <= self.untrusted and elapsed >= UNTRUSTED_WAIT_S
            if (have_truth and lied) or elapsed >= PACKETS_TIMEOUT_S or self.stop.is_set():
                if elapsed >= PACKETS_TIMEOUT_S:
                    log.error(
                        "tick %d: packets named in the barrier never arrived from robots %s; gating "
                        "what is here, and waiting only %.0f ms for them from now on",
                        b.tick,
                        sorted(missing),
                        UNTRUSTED_WAIT_S * 1e3,
                    )
                    self.untrusted |= missing
                for k in missing:
                    self._refuse(k, "tx_missing", self._claimed(b, k) - self.tx_count.get((k, b.tick), 0))
                return
            short = missing and missing <= self.untrusted
            self.cond.wait((UNTRUSTED_WAIT_S if short else PACKETS_TIMEOUT_S) - elapsed)

    @staticmethod
    def _claimed(b: wire.Barrier, k: int) -> int:
        return next(n for r, n in zip(b.robots, b.n_tx, strict=True) if r == k)

    def _missing(self, b: wire.Barrier) -> set[int]:
        """The barrier's robots whose packets are not all in (a claim beyond what a robot can send is cut)."""
        return {
            k
            for k, n in zip(b.robots, b.n_tx, strict=True)
            if self.tx_count.get((k, b.tick), 0) < min(max(n, 0), self.max_tx)
        }

    def summary(self) -> dict[str, Any]:
        return {
            "counters": dict(sorted(self.channel.counters.items())),
            "malformed": self.malformed,
            "refused_by_robot": {str(k): dict(sorted(d.items())) for k, d in sorted(self.refused.items())},
            "robots_untrusted": sorted(self.untrusted),
            "gated_ticks": self.gated_ticks,
            "gate_cpu_s": self.gate_cpu_s,
            "cpu_s": time.process_time(),
        }

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.outbox.close()


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s radio %(levelname)s %(message)s")
    scenario = load(args.scenario)
    out = Path(args.out)
    session = bus.open_session(args.connect, credentials.load_secret(args.secret))
    server = RadioServer(scenario, args.run, session, out)
    shutdown.on_signals(server.stop)
    try:
        if server.lockstep:
            server.run_lockstep()
        else:
            while not server.stop.is_set() and not server.finished.is_set():
                server.stop.wait(0.2)
    finally:
        server.close()
        session.close()
    (out / "parts").mkdir(parents=True, exist_ok=True)
    (out / "parts" / "radio.json").write_text(json.dumps(server.summary(), indent=2) + "\n")
    log.info("radio finished: %s", server.channel.counters)
    return 0
