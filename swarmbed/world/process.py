"""`swarmbed world`: the world server process — the thin shell around `swarmbed.world.world.World`.

One tick, lockstep (docs/architecture.md, Time):
  0. faults due at n (`swarmbed.core.faults`): sensor failures and battery drains from the
     schedule and from `swarmbed fault`; a scheduled kill or restart takes its robot out
     of the world at exactly this tick (`robot_lost`); a restart's return tick puts it
     back, landed where it fell;
  1. publish truth n and clock n; a robot put back waits here for its new process
     (its liveliness token, a newer one than the one that died); then every live
     robot's sense n (with how many radio batches it will find for tick n);
  2. wait until every live robot has answered tick n with its cmd (a robot whose
     liveliness token vanishes leaves the barrier: `robot_lost`; one that stays silent
     past the watchdog is declared hung: `robot_hung`, and the run is marked
     non-deterministic; a hung one that answers again, or a lost one whose process is
     back, rejoins: `rejoined`);
  3. tell the radio which robots answered and how many packets each sent (Barrier n);
  4. apply the cmds and step the physics by 20 ms, while the radio gates tick n against
     truth n; then wait for the radio to have gated them (RadioTick n: who finds a batch
     at n + 1), before step 1 of tick n + 1 publishes.

Realtime: the same, paced by the wall clock at 50 Hz; a tick never waits. Commands
that arrive after their tick closed are counted as late and still applied (the newest
command of each robot is the one that flies; one older than it is refused as stale),
latency sense→cmd is measured. A world more than MAX_LAG_S behind the clock drops the
debt rather than run ticks back to back that no robot could answer in time.

Either way, a robot whose newest command is stale (hung, frozen, late) flies what its
firmware would (`failsafe`): it holds after 0.5 s and lands after 1 s of simulated time.
"""

from __future__ import annotations

import argparse
import itertools
import json
import logging
import math
import threading
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import msgspec
import numpy as np

from swarmbed.core import bus, credentials, faults, shutdown, wire
from swarmbed.core.outbox import Outbox
from swarmbed.core.scenario import TICK_S, Scenario, load
from swarmbed.core.shell import add_process_arguments
from swarmbed.world import failsafe
from swarmbed.world.world import World

if TYPE_CHECKING:
    import zenoh

log = logging.getLogger("swarmbed.world")

START_TIMEOUT_S = 120.0  # every robot and the radio must be up by then
RADIO_TIMEOUT_S = 30.0
RESTART_TIMEOUT_S = 60.0  # lockstep: how long a scheduled restart's new process may take to come up
# realtime: how far the world may fall behind the wall clock and still catch up. Past it (a
# stalled machine, a flood's backlog) it drops the debt and paces on from now: ticks run back
# to back to catch up close before any robot could answer them, so a 3 s stall cost 3 s of
# ticks nobody answered on time after it. The time dropped is counted (`lag_dropped_s`).
MAX_LAG_S = 0.1


def add_arguments(p: argparse.ArgumentParser) -> None:
    add_process_arguments(p, out=True)


class _Inbox:
    """What the zenoh callback threads hand to the tick loop, under one condition variable."""

    def __init__(self) -> None:
        self.cond = threading.Condition()
        self.tick = -1  # the tick whose cmds are being collected
        self.cmds: dict[int, wire.Cmd] = {}
        # lockstep: the barrier's robots that have not answered yet; the tick loop wakes when
        # it empties, not at every command (N wake-ups of the loop per tick, each a
        # GIL hand-over with the callback thread)
        self.waiting: set[int] = set()
        self.latest: dict[int, wire.Cmd] = {}
        self.alive: set[str] = set()
        self.lost: set[str] = set()
        self.born: dict[int, int] = {}  # robot -> liveliness tokens seen: a restarted process is a new one
        self.radio_ack = -1
        self.rx_next: set[int] = set()
        self.controls: list[wire.Control] = []
        self.bad = 0
        self.forged = 0
        self.late = 0
        self.sent_at: dict[int, float] = {}
        self.latency_s: list[float] = []
        self.refused: dict[int, dict[str, int]] = {}  # robot -> reason -> cmds refused or corrected

    def refuse(self, k: int, reason: str) -> None:
        """(lock held) count what robot k sent that the world did not take as it came."""
        d = self.refused.setdefault(k, {})
        d[reason] = d.get(reason, 0) + 1


class WorldServer:
    def __init__(self, scenario: Scenario, run: str, session: zenoh.Session, out: Path) -> None:
        self.sc = scenario
        self.keys = wire.Keys(run)
        self.session = session
        self.out = out
        self.world = World(scenario)
        self.lockstep = scenario.clock == "lockstep"
        # the most packets a robot can have handed the radio for one tick: a tick of its send
        # budget and a full queue (swarmbed.radio.channel); a Cmd claiming more (n_tx = 10**6)
        # made the radio wait its timeout every tick
        self.max_tx_per_tick = math.ceil(scenario.radio.budget_pps * TICK_S) + scenario.radio.queue_packets
        self.inbox = _Inbox()
        self.outbox = Outbox(session)
        self.robots = list(self.world.ids)
        self.robot_set = frozenset(self.robots)
        self.in_barrier: set[int] = set(self.robots)
        self.hung: set[int] = set()
        self.hung_ever: set[int] = set()
        self.failsafe_mode: dict[int, str] = {}
        self.hung_at: dict[int, int] = {}  # the tick a hung robot did not answer
        self._pending_removal: list[int] = []
        self._pending_hung: list[int] = []
        self._pending_back: list[int] = []
        self.removed: set[int] = set()  # out of the world: killed, or its process gone
        self.dead_gen: dict[int, int] = {}  # removed robot -> its process's token count then
        self.returning: dict[int, int] = {}  # put back by a scheduled restart, its new process awaited
        self.down_until: dict[int, int] = {}  # robot -> the tick a scheduled restart puts it back
        self.lost_ever: set[int] = set()
        self.rejoined: dict[int, int] = {}
        self.stop = shutdown.Stop()  # set by SIGTERM/SIGINT in run(): no lock in the handler
        self.events_published = 0
        self.on_time = bytearray()  # realtime: 1 for a tick every robot answered in time
        self.lag_dropped_s = 0.0
        # the world's share of the schedule: sensors and batteries, and the tick of every
        # scheduled kill and restart (see swarmbed.core.faults: that keeps lockstep reproducible)
        self.plan = faults.schedule(scenario, faults.WORLD_KINDS + ("kill", "restart"))
        self.ends: list[tuple[int, int, Callable[[], None]]] = []  # (tick, order, end of a fault)
        self._end_order = itertools.count()
        for k in self.robots:
            self.outbox.declare(self.keys.sense(k))
        for key in (self.keys.truth, self.keys.clock, self.keys.events, self.keys.barrier):
            self.outbox.declare(key)
        self._subs = [
            bus.subscribe_msgs(session, self.keys.cmd("*"), wire.Cmd, self._on_cmd, on_malformed=self._on_bad_cmd),
            bus.subscribe_msgs(session, self.keys.radio_tick, wire.RadioTick, self._on_radio_tick),
            bus.subscribe_msgs(session, self.keys.control, wire.Control, self._on_control),
        ]
        self._watch = bus.watch_alive(session, self.keys, self._on_alive)
        self._token = bus.alive(session, self.keys, "world")

    # -- zenoh callbacks (other threads) ---------------------------------------------

    def _on_bad_cmd(self) -> None:
        with self.inbox.cond:
            self.inbox.bad += 1

    def _on_cmd(self, key: str, cmd: wire.Cmd) -> None:
        ib = self.inbox
        k = self.keys.robot_of(key)  # a WireError here is a malformed cmd too (bus.subscribe_msgs)
        now = time.perf_counter()
        with ib.cond:
            if cmd.robot_id != k:
                ib.forged += 1  # the key is the identity; the body's claim is not trusted
            if k not in self.robot_set:
                ib.refuse(k, "not_a_robot")  # a key of no robot of the run (the ACL lets no one write there)
                return
            if cmd.tick > ib.tick or cmd.tick < 0:
                # a tick not yet sent out (or none): it would make the command look fresh to the
                # fail-safe and let a hung robot rejoin without answering
                ib.refuse(k, "cmd_bad_tick")
                return
            if cmd.tick == ib.tick and k in ib.cmds:
                ib.refuse(k, "cmd_repeated")  # one answer per tick: the first counts
                return
            last = ib.latest.get(k)
            if last is not None and cmd.tick <= last.tick:
                # late, and no newer than what flies: taking it would fly an older command (a
                # replayed or reordered one) in place of the robot's newest
                ib.refuse(k, "cmd_stale")
                return
            if not 0 <= cmd.n_tx <= self.max_tx_per_tick:
                ib.refuse(k, "n_tx_clamped")
                cmd = msgspec.structs.replace(cmd, n_tx=min(max(cmd.n_tx, 0), self.max_tx_per_tick))
            sent = ib.sent_at.get(cmd.tick)
            if sent is not None:
                ib.latency_s.append(now - sent)
            ib.latest[k] = cmd
            if cmd.tick == ib.tick:
                ib.cmds[k] = cmd
                ib.waiting.discard(k)
                if not ib.waiting:
                    ib.cond.notify_all()
            else:
                ib.late += 1

    def _on_radio_tick(self, _key: str, msg: wire.RadioTick) -> None:
        with self.inbox.cond:
            self.inbox.radio_ack = max(self.inbox.radio_ack, msg.tick)
            self.inbox.rx_next = set(msg.delivered_to)
            self.inbox.cond.notify_all()

    def _on_control(self, _key: str, msg: wire.Control) -> None:
        with self.inbox.cond:
            self.inbox.controls.append(msg)

    def _on_alive(self, who: str, is_alive: bool) -> None:
        with self.inbox.cond:
            if is_alive:
                self.inbox.alive.add(who)
                self.inbox.lost.discard(who)
                if who.startswith("robot/"):
                    k = int(who.split("/")[1])
                    self.inbox.born[k] = self.inbox.born.get(k, 0) + 1
            else:
                self.inbox.alive.discard(who)
                self.inbox.lost.add(who)
            self.inbox.cond.notify_all()

    # -- the tick loop ---------------------------------------------------------------

    def wait_for_start(self) -> None:
        need = {f"robot/{k}" for k in self.robots} | {"radio"}
        deadline = time.monotonic() + START_TIMEOUT_S
        with self.inbox.cond:
            while not need <= self.inbox.alive:
                if self.stop.is_set():  # stopped before the start: a stop, not a failure
                    log.info("stopped before the start")
                    return
                left = deadline - time.monotonic()
                if left <= 0:
                    missing = sorted(need - self.inbox.alive)
                    raise RuntimeError(f"not up after {START_TIMEOUT_S:.0f} s: {', '.join(missing)}")
                self.inbox.cond.wait(min(left, 0.5))
        log.info("all %d robots and the radio are up; starting (%s)", len(self.robots), self.sc.clock)

    def event(self, kind: str, robots: list[int], **detail: str | int | float) -> None:
        self.outbox.send(
            self.keys.events,
            wire.Event(self.world.tick, self.world.sim_time_s, "world", kind, robots, detail),
        )
        self.events_published += 1

    def publish_tick(self) -> None:
        w = self.world
        ib = self.inbox
        with ib.cond:
            rx_next = ib.rx_next
            ib.rx_next = set()
            ib.tick = w.tick
            ib.cmds = {}
            ib.sent_at[w.tick] = time.perf_counter()
            ib.sent_at.pop(w.tick - 200, None)
        self.outbox.send(self.keys.truth, w.truth())
        self.outbox.send(
            self.keys.clock,
            wire.Clock(w.tick, w.sim_time_s, int(not self.lockstep), int(wire.RunState.RUNNING)),
        )
        # after the clock: the launcher starts a restarted robot's process when it sees this tick
        self._await_returning()
        senses = w.sense_all()
        for k in self.robots:
            if k in self.removed or k in self.returning:
                continue
            s = senses[k]
            if k in rx_next:
                s.rx_expected = 1
            self.outbox.send(self.keys.sense(k), s)

    def _handle_lost(self) -> None:
        """Robots whose process is gone leave the world's barrier (call with the lock held)."""
        for who in list(self.inbox.lost):
            if who.startswith("robot/"):
                k = int(who.split("/")[1])
                self.inbox.lost.discard(who)
                if k in self.in_barrier or k in self.hung:
                    self.in_barrier.discard(k)
                    self.hung.discard(k)
                    self.removed.add(k)
                    self.dead_gen[k] = self.inbox.born.get(k, 0)
                    self._pending_removal.append(k)
            elif who == "radio" and not self.stop.is_set():
                # while stopping, the launcher stops the radio right after the world: its
                # token going then is that stop (this raised, and a clean Ctrl-C exited 1)
                raise RuntimeError("the radio emulator's liveliness token vanished: it died")

    def collect_lockstep(self) -> dict[int, wire.Cmd]:
        ib = self.inbox
        deadline = time.monotonic() + self.sc.world.watchdog_s
        with ib.cond:
            while True:
                self._handle_lost()
                waiting = self.in_barrier - ib.cmds.keys()
                if not waiting or self.stop.is_set():
                    break
                ib.waiting = set(waiting)
                left = deadline - time.monotonic()
                if left <= 0:
                    for k in sorted(waiting):
                        self.in_barrier.discard(k)
                        self.hung.add(k)
                        self.hung_at[k] = ib.tick
                        self.hung_ever.add(k)
                        self._pending_hung.append(k)
                    break
                ib.cond.wait(left)
            cmds = dict(ib.cmds)
            # a hung robot that answers again (the tick it hung at, or later) and has caught up
            # rejoins the barrier (the run stays non-deterministic)
            for k in list(self.hung):
                if k in ib.latest and ib.latest[k].tick >= max(self.hung_at[k], ib.tick - 1):
                    self.hung.discard(k)
                    self.in_barrier.add(k)
                    self._pending_back.append(k)
            return cmds

    def collect_realtime(self) -> dict[int, wire.Cmd]:
        with self.inbox.cond:
            self._handle_lost()
            on_time = self.in_barrier <= self.inbox.cmds.keys()
            self.on_time.append(on_time)
            return dict(self.inbox.latest)

    def radio_barrier(self, tick: int, cmds: dict[int, wire.Cmd]) -> None:
        """Tell the radio which robots answered tick n and how many packets each sent."""
        robots = sorted(cmds)
        self.outbox.send(self.keys.barrier, wire.Barrier(tick, robots, [cmds[k].n_tx for k in robots]))

    def await_radio(self, tick: int) -> None:
        """Lockstep: wait until the radio has gated tick n (its RadioTick says who gets a batch at n + 1)."""
        if not self.lockstep:
            return
        deadline = time.monotonic() + RADIO_TIMEOUT_S
        with self.inbox.cond:
            while self.inbox.radio_ack < tick and not self.stop.is_set():
                self._handle_lost()
                left = deadline - time.monotonic()
                if left <= 0:
                    raise RuntimeError(f"the radio emulator did not gate tick {tick} within {RADIO_TIMEOUT_S:.0f} s")
                self.inbox.cond.wait(left)

    def apply_faults(self, tick: int) -> None:
        """The schedule's faults that start or end at `tick`, then the live ones that arrived."""
        while self.plan and self.plan[0].tick <= tick:
            self._start(self.plan.pop(0))
        self.ends.sort(key=lambda e: (e[0], e[1]))
        while self.ends and self.ends[0][0] <= tick:
            self.ends.pop(0)[2]()
        with self.inbox.cond:
            controls, self.inbox.controls = self.inbox.controls, []
        for c in controls:
            self._control(c)

    def _until(self, end_tick: int | None, end: Callable[[], None]) -> None:
        if end_tick is not None:
            self.ends.append((end_tick, next(self._end_order), end))

    def _start(self, p: faults.Planned) -> None:
        f, robots = p.fault, list(p.robots)
        if p.kind == "sensor_failure":
            self._sensors(robots, f.sensor, f.corrupt, True, index=p.index, end_tick=p.end_tick)
            self._until(p.end_tick, lambda: self._sensors(robots, f.sensor, f.corrupt, False, index=p.index))
        elif p.kind == "battery_drain":
            self._battery(robots, f.battery_frac, index=p.index)
        elif p.kind in ("kill", "restart"):
            # the launcher's SIGKILL (and its "fault" event) follows when it sees this tick
            for k in robots:
                self._remove_now(k, f"fault: {p.kind}")
            if p.kind == "restart":
                back = p.end_tick
                assert back is not None  # faults.schedule gives every restart its return tick
                self.down_until.update({k: back for k in robots})
                self._until(p.end_tick, lambda: self._put_back(robots))

    def _sensors(self, robots: list[int], sensor: str, corrupt: bool, active: bool, **detail: Any) -> None:
        for k in robots:
            self.world.set_sensor_failure(k, sensor, corrupt, active)
        self.event(
            "fault",
            robots,
            **faults.detail("sensor_failure", active=active, sensor=sensor, corrupt=int(corrupt), **detail),
        )

    def _battery(self, robots: list[int], frac: float, **detail: Any) -> None:
        for k in robots:
            self.world.set_battery(k, frac)
        self.event("fault", robots, **faults.detail("battery_drain", battery_frac=frac, **detail))

    def _remove_now(self, k: int, reason: str) -> None:
        """Robot k leaves the world at this tick, whatever its process still does."""
        if k in self.removed:
            return
        with self.inbox.cond:
            self.in_barrier.discard(k)
            self.hung.discard(k)
            self.returning.pop(k, None)
            self.dead_gen[k] = self.inbox.born.get(k, 0)
        self.removed.add(k)
        self.lost_ever.add(k)
        self.world.remove(k, reason)
        self.event("robot_lost", [k], reason=reason)

    def _put_back(self, robots: list[int]) -> None:
        """A scheduled restart's return tick: landed where it fell; served once its new process is up
        (the launcher starts it at the kill; a new process before then waits, unserved)."""
        for k in robots:
            self.down_until.pop(k, None)
            if k in self.removed:
                self.removed.discard(k)
                self.world.restart(k)
                self.returning[k] = self.dead_gen.get(k, 0)

    def _is_back(self, k: int, gen: int) -> bool:
        """(lock held) a process of robot k newer than the one that died holds its token."""
        return f"robot/{k}" in self.inbox.alive and self.inbox.born.get(k, 0) > gen

    def _await_returning(self) -> None:
        """Returning robots whose new process is up join the barrier; lockstep waits for them."""
        if not self.returning:
            return
        deadline = time.monotonic() + RESTART_TIMEOUT_S
        with self.inbox.cond:
            while self.lockstep and not self.stop.is_set():
                if all(self._is_back(k, g) for k, g in self.returning.items()):
                    break
                left = deadline - time.monotonic()
                if left <= 0:
                    break
                self.inbox.cond.wait(left)
            back = sorted(k for k, g in self.returning.items() if self._is_back(k, g))
            late = sorted(set(self.returning) - set(back)) if self.lockstep else []
            for k in back:
                del self.returning[k]
                self.in_barrier.add(k)
        for k in back:
            self.rejoined[k] = self.rejoined.get(k, 0) + 1
            self.event("rejoined", [k], reason="restarted")
        for k in late:
            log.warning("robot %d: its restarted process was not up after %.0f s", k, RESTART_TIMEOUT_S)
            del self.returning[k]
            self._remove_now(k, f"restart: no new process within {RESTART_TIMEOUT_S:.0f} s")

    def _control(self, c: wire.Control) -> None:
        """A live fault from `swarmbed fault` (the radio and the launcher act on the others)."""
        cid = str(c.params.get("id", ""))
        robots = [k for k in c.robots if k in self.world.ids]
        dur = faults.control_duration_ticks(c)
        end = None if dur is None else self.world.tick + dur
        if c.kind == "sensor_failure":
            sensor = str(c.params.get("sensor", "all"))
            corrupt = bool(c.params.get("corrupt", 0))
            active = bool(c.params.get("active", 1))
            self._sensors(robots, sensor, corrupt, active, live=True, control_id=cid, end_tick=end if active else None)
            if active:
                self._until(end, lambda: self._sensors(robots, sensor, corrupt, False, live=True, control_id=cid))
        elif c.kind == "battery_drain":
            self._battery(robots, float(c.params.get("battery_frac", 0.0)), live=True, control_id=cid)

    def _onboard_failsafe(self, tick: int) -> None:
        """Robots whose newest command is stale (hung, frozen, late) fly their firmware's link-loss
        behaviour: hold, then land (`failsafe`); an event when that starts and when it ends."""
        with self.inbox.cond:
            latest = dict(self.inbox.latest)
        for k in self.robots:
            last = latest.get(k)
            if k in self.removed or last is None:
                continue
            age_s = (tick - last.tick) * TICK_S
            mode = failsafe.mode(age_s)
            if mode != self.failsafe_mode.get(k, "commanded"):
                self.event("failsafe", [k], mode=mode, command_age_s=round(age_s, 3))
                self.failsafe_mode[k] = mode
            cmd = failsafe.onboard_command(last, age_s)
            if cmd is not None:
                self.world.apply(k, cmd)

    def _rejoin(self) -> None:
        """A robot whose process was lost and is back (a new token: restarted) rejoins the world."""
        with self.inbox.cond:
            back = sorted(
                k for k in self.removed if k not in self.down_until and self._is_back(k, self.dead_gen.get(k, 0))
            )
            self.in_barrier.update(back)
        for k in back:
            self.removed.discard(k)
            self.world.restart(k)
            self.rejoined[k] = self.rejoined.get(k, 0) + 1
            self.event("rejoined", [k], reason="restarted")

    def run(self) -> dict[str, Any]:
        self.wait_for_start()
        ticks = self.sc.ticks
        t0 = time.perf_counter()
        cpu0 = time.process_time()
        next_deadline = t0
        while self.world.tick < ticks and not self.stop.is_set():
            n = self.world.tick
            self.apply_faults(n)
            self._rejoin()
            self.publish_tick()
            if self.lockstep:
                cmds = self.collect_lockstep()
            else:
                next_deadline += TICK_S
                now = time.perf_counter()
                if next_deadline < now - MAX_LAG_S:
                    self.lag_dropped_s += now + TICK_S - next_deadline
                    next_deadline = now + TICK_S
                delay = next_deadline - now
                if delay > 0:
                    self.stop.wait(delay)
                cmds = self.collect_realtime()
            for k in self._pending_removal:
                self.lost_ever.add(k)
                self.world.remove(k, "process gone")
                self.event("robot_lost", [k], reason="liveliness token gone")
            for k in self._pending_hung:
                self.event("robot_hung", [k], watchdog_s=self.sc.world.watchdog_s)
            for k in self._pending_back:
                self.rejoined[k] = self.rejoined.get(k, 0) + 1
                self.event("rejoined", [k], reason="answered again")
            self._pending_removal.clear()
            self._pending_hung.clear()
            self._pending_back.clear()
            for k, cmd in cmds.items():
                if k not in self.removed:
                    self.world.apply(k, cmd)
            self._onboard_failsafe(n)
            self.radio_barrier(n, {k: c for k, c in cmds.items() if c.tick == n})
            # the radio gates tick n against truth n while the physics steps to n + 1 (the
            # gate needs nothing of the step, the step nothing of the gate): the wait for
            # its answer moves off the critical path, to before sense n + 1 goes out
            self.world.step()
            for ev in self.world.drain_events():
                self.outbox.send(self.keys.events, ev)
                self.events_published += 1
            self.await_radio(n)
        wall = time.perf_counter() - t0
        self.outbox.send(self.keys.truth, self.world.truth())
        self.outbox.send(
            self.keys.clock,
            wire.Clock(self.world.tick, self.world.sim_time_s, int(not self.lockstep), int(wire.RunState.FINISHED)),
        )
        lat = np.asarray(self.inbox.latency_s) if self.inbox.latency_s else np.zeros(1)
        return {
            "ticks": self.world.tick,
            "sim_time_s": self.world.sim_time_s,
            "wall_time_s": wall,
            "realtime_factor": self.world.sim_time_s / wall if wall > 0 else None,
            "cpu_s": time.process_time() - cpu0,
            "clock": self.sc.clock,
            "digest": self.world.digest(),
            "deterministic": self.lockstep and not self.hung_ever,
            "robots_hung": sorted(self.hung_ever),
            "robots_lost": sorted(self.lost_ever),
            "robots_out_at_end": sorted(self.removed | set(self.returning)),
            "rejoined": {str(k): v for k, v in sorted(self.rejoined.items())},
            "ticks_on_time_frac": (sum(self.on_time) / self.world.tick)
            if not self.lockstep and self.world.tick
            else 1.0,
            "on_time_by_s": self._on_time_by_s(),
            "lag_dropped_s": round(self.lag_dropped_s, 3),
            "latency_ms": {"p50": float(np.percentile(lat, 50) * 1e3), "p99": float(np.percentile(lat, 99) * 1e3)},
            "refused_by_robot": {str(k): dict(sorted(d.items())) for k, d in sorted(self.inbox.refused.items())},
            "counters": {
                "cmds_refused": sum(sum(d.values()) for d in self.inbox.refused.values()),
                "cmds_malformed": self.inbox.bad,
                "cmds_forged_id": self.inbox.forged,
                "cmds_late": self.inbox.late,
                "events": self.events_published,
                "messages_sent": self.outbox.sent,
            },
            "energy": {str(k): v for k, v in self.world.energy_report().items()},
        }

    def _on_time_by_s(self) -> list[float]:
        """Realtime: the share of each simulated second's ticks every robot answered in time."""
        per_s = round(1 / TICK_S)
        t = np.frombuffer(bytes(self.on_time), dtype=np.uint8)
        return [round(float(t[i : i + per_s].mean()), 3) for i in range(0, len(t), per_s)]

    def close(self) -> None:
        for s in self._subs:
            s.undeclare()
        self.outbox.close()


def run(args: argparse.Namespace) -> int:
    logging.basicConfig(level=logging.INFO, format="%(asctime)s world %(levelname)s %(message)s")
    scenario = load(args.scenario)
    out = Path(args.out)
    secret = credentials.load_secret(args.secret)
    session = bus.open_session(args.connect, secret)
    server = WorldServer(scenario, args.run, session, out)
    shutdown.on_signals(server.stop)
    try:
        result = server.run()
    finally:
        server.close()
        session.close()
    (out / "parts").mkdir(parents=True, exist_ok=True)
    (out / "parts" / "world.json").write_text(json.dumps(result, indent=2) + "\n")
    log.info(
        "finished %d ticks in %.1f s (%.2fx real time), digest %s",
        result["ticks"],
        result["wall_time_s"],
        result["realtime_factor"] or 0,
        result["digest"][:16],
    )
    return 0
