"""`swarmbed agent --ids 3,4,5`: several robots in one agent process (`pack` > 1).

Each robot keeps what makes it a robot: its own controller (`Runner`: its own state and random
stream), only its own frames (`robot/K/sense`, `radio/rx/K`), its own command, packets and
telemetry keys, and its own liveliness token `alive/robot/K`. The process's Zenoh user
(`pack-J`) is allowed exactly its robots' keys by the router's ACL. What the robots share
is the process: one Zenoh session, one control thread that steps them one after another,
one interpreter. A controller that raises or returns garbage flies its own robot's fail-safe
(agent/runner.py); one that hangs past `CYCLE_BUDGET_S` is declared failed by the cycle watch,
its robot answered with the fail-safe, and a fresh control thread steps the others (their
frames of the stuck wake-up filed again).

The control thread waits for frames; the subscribers' callbacks file the newest frame of
each robot (realtime: a robot that falls behind flies on its newest frame, as an unpacked
one does), and one wake-up steps every robot whose frame is in, in id order. In lockstep the
world sends all frames in a burst, so a pack's K frames are mostly handled on one wake-up,
and its K commands leave in one batch.

Faults act on one robot, not on the process (the launcher writes them to `--control-fd`,
one `ACTION K` per line): `kill K` ends robot K's brain, its subscriptions and its token
(the world sees the robot lost); `freeze K` stops stepping it, its token kept and its
newest frame held (the world's watchdog or the firmware's failsafe sees a silent robot);
`thaw K` answers that frame and goes on; `restart K` gives it a fresh brain and a new token (a new process, to the
world).
"""

from __future__ import annotations

import asyncio
import logging
import os
import threading
import time
from collections.abc import Callable, Iterable
from typing import TYPE_CHECKING

from swarmbed.agent.runner import CYCLE_BUDGET_S, Decision, Runner
from swarmbed.agent.shell import (
    RX_WAIT_S,
    failsafe_telemetry,
    send_decision,
    watch,
)
from swarmbed.core import bus, wire
from swarmbed.core.outbox import Outbox
from swarmbed.core.scenario import Scenario, agent_view

if TYPE_CHECKING:
    import zenoh

log = logging.getLogger("swarmbed.agent")

ACTIONS = ("kill", "freeze", "thaw", "restart")


class PackedRobot:
    """One robot of a pack: its brain, its radio batches, its keys, its token."""

    def __init__(self, pack: PackProcess, k: int):
        self.pack = pack
        self.k = k
        self.view = agent_view(pack.scenario, k)
        self.brain = None if pack.floor else Runner(self.view)
        keys = pack.keys
        self.out_keys = (keys.tx(k), keys.cmd(k), keys.telemetry(k))
        for key in self.out_keys:
            pack.outbox.declare(key)
        self.rx: dict[int, list[wire.RxPacket]] = {}  # guarded by pack.cond
        self.frozen = False
        self.last_tick = 0
        s = pack.session
        self._subs = [
            bus.subscribe(s, keys.sense(k), self._on_frame, direct=True),
            bus.subscribe_msgs(s, keys.rx(k), wire.Rx, self._on_rx, on_malformed=pack.count_malformed, direct=True),
        ]
        self._token = bus.alive(s, keys, f"robot/{k}")

    def _on_frame(self, _key: str, payload: bytes) -> None:
        p = self.pack
        with p.cond:
            p.frames[self.k] = payload  # the newest frame of this robot wins
            p.cond.notify_all()

    def _on_rx(self, _key: str, rx: wire.Rx) -> None:
        with self.pack.cond:
            self.rx.setdefault(rx.tick, []).extend(rx.packets)
            self.pack.cond.notify_all()

    def packets_for(self, sense: wire.Sense) -> list[wire.RxPacket]:
        p = self.pack
        with p.cond:
            if sense.rx_expected and sense.tick not in self.rx:
                if not p.cond.wait_for(lambda: sense.tick in self.rx, RX_WAIT_S):
                    p.rx_missing += 1
                    log.warning("robot %d, tick %d: the promised radio batch never came", self.k, sense.tick)
            packets: list[wire.RxPacket] = []
            for t in sorted(t for t in self.rx if t <= sense.tick):
                packets += self.rx.pop(t)
            return packets

    def cycle(self, data: bytes, generation: int = 0) -> None:
        p = self.pack
        if self.brain is None:  # the floor: one frame in, one command out
            _, tick = wire.sense_head(data)
            p.outbox.send(self.out_keys[1], wire.Cmd(self.k, tick, 0.0, 0.0, 0.0, 0.0, 0, 0))
        else:
            sense = wire.decode(data, wire.Sense)
            tick = sense.tick
            rx = self.packets_for(sense)
            p.cycle_robot, p.cycle_sense, p.cycle_started_s = self, sense, time.monotonic()
            d = self.brain.step(sense, rx)
            with p.cycle_lock:
                if generation != p.generation:
                    return  # hung and replaced: too late
                p.cycle_started_s = None
            self.send(tick, d)
        self.last_tick = tick
        p.steps += 1

    def send(self, tick: int, d: Decision) -> None:
        send_decision(self.pack.outbox, self.k, self.out_keys, tick, d, self.view.params.telemetry_with_cmd)

    def close(self) -> None:
        for sub in self._subs:
            sub.undeclare()
        self._token.undeclare()


class PackProcess:
    """K robots in one process: the robots, the control thread, the faults the launcher sends."""

    def __init__(
        self,
        scenario: Scenario,
        ids: Iterable[int],
        run: str,
        session: zenoh.Session,
        *,
        floor: bool = False,
        control_fd: int | None = None,
    ):
        unknown = sorted(set(ids) - set(scenario.robot_ids))
        if unknown:
            raise ValueError(
                f"--ids: scenario {scenario.name!r} has no robots {unknown} (ids: {list(scenario.robot_ids)})"
            )
        self.scenario = scenario
        self.ids = sorted(ids)
        self.name = f"pack of robots {','.join(map(str, self.ids))}"
        self.keys = wire.Keys(run)
        self.session = session
        self.floor = floor
        self.control_fd = control_fd
        self.outbox = Outbox(session)
        self.cond = threading.Condition()  # guards frames, every robot's rx, and robots
        self.frames: dict[int, bytes] = {}
        self.malformed = 0
        self.rx_missing = 0
        self.steps = 0
        self.failed = False
        self.closed = False
        self._on_failure: Callable[[], object] | None = None
        self.last_frame_s = time.monotonic()
        # the cycle under way (the watch for hung controllers reads them) and the wake-up's frames
        self.cycle_lock = threading.Lock()
        self.cycle_robot: PackedRobot | None = None
        self.cycle_sense: wire.Sense | None = None
        self.cycle_started_s: float | None = None
        self.in_hand: dict[int, bytes] = {}
        self.generation = 0
        self.lost_failed = False  # a robot whose controller had failed was killed (the exit code keeps it)
        self.robots: dict[int, PackedRobot] = {k: PackedRobot(self, k) for k in self.ids}
        self._thread = threading.Thread(target=self._control_loop, name="pack-control", daemon=True)

    def count_malformed(self) -> None:
        with self.cond:
            self.malformed += 1

    # -- the control thread -------------------------------------------------------------

    def _control_loop(self, generation: int = 0) -> None:
        try:
            while self.generation == generation:
                with self.cond:
                    self.cond.wait_for(lambda: self._due() or self.closed)
                    if self.closed or self.generation != generation:
                        return
                    due = self._due()
                    frames = {k: self.frames.pop(k) for k in due}  # a frozen robot's newest frame waits
                    robots = dict(self.robots)
                    self.in_hand = frames
                self.last_frame_s = time.monotonic()
                for k in sorted(frames):
                    r = robots.get(k)
                    with self.cond:
                        if self.generation != generation:
                            return
                        data = frames.pop(k)
                    if r is None:
                        continue  # killed: its frames go unanswered
                    try:
                        r.cycle(data, generation)
                    except wire.WireError as exc:
                        with self.cond:
                            self.malformed += 1
                        log.warning("robot %d: dropped a malformed sense frame: %s", k, exc)
        except Exception:
            log.exception("the control cycle failed; the pack %s stops", self.ids)
            self.failed = True
            if self._on_failure is not None:
                self._on_failure()

    def check_cycle(self, now_s: float) -> None:
        """(event loop) A controller cycle past CYCLE_BUDGET_S: that robot's controller is out and its
        frame answered with the fail-safe; the wake-up's other frames are filed again for a fresh
        control thread."""
        with self.cycle_lock:
            r, sense, started = self.cycle_robot, self.cycle_sense, self.cycle_started_s
            if r is None or sense is None or started is None or now_s - started <= CYCLE_BUDGET_S or r.brain is None:
                return
            self.cycle_started_s = None
            with self.cond:
                self.generation += 1
                for k, data in self.in_hand.items():
                    self.frames.setdefault(k, data)  # a newer frame that came in since wins
                self.in_hand = {}
                self.cond.notify_all()
        r.brain.fail(f"step() hung: no answer after {CYCLE_BUDGET_S:g} s", sense.tick)
        r.send(sense.tick, r.brain.step(sense, []))
        r.last_tick = sense.tick
        self.steps += 1
        self.last_frame_s = now_s  # the world was not silent: this cycle was ours
        self._thread = threading.Thread(
            target=self._control_loop, args=(self.generation,), name=f"pack-control-{self.generation}", daemon=True
        )
        self._thread.start()

    @property
    def controller_failed(self) -> bool:
        with self.cond:
            robots = list(self.robots.values())
        return self.lost_failed or any(r.brain is not None and r.brain.failed is not None for r in robots)

    def _due(self) -> list[int]:
        """(lock held) robots with a frame in that are not frozen: what one wake-up steps."""
        return [k for k in self.frames if k in self.robots and not self.robots[k].frozen]

    # -- faults on one robot --------------------------------------------------------------

    def fault(self, action: str, k: int) -> None:
        """Carry out one fault order on robot k of this pack (see the module's docstring)."""
        if action not in ACTIONS or k not in self.ids:
            log.warning("ignored a fault order %r for robot %r (this pack: %s)", action, k, self.ids)
            return
        killed: PackedRobot | None = None
        with self.cond:
            r = self.robots.get(k)
            if action == "kill" and r is not None:
                killed = r
                del self.robots[k]
                self.frames.pop(k, None)
            elif action in ("freeze", "thaw") and r is not None:
                # frozen, it keeps its newest frame and answers it when thawed, as a stopped
                # process answers what waited in its socket (a short freeze goes unnoticed)
                r.frozen = action == "freeze"
                self.cond.notify_all()
                return
            elif action == "restart" and r is None:
                pass
            else:
                return
        if killed is not None:
            self.lost_failed |= killed.brain is not None and killed.brain.failed is not None
            killed.close()
            log.warning("robot %d killed (its brain, subscriptions and token); the pack goes on", k)
        else:
            fresh = PackedRobot(self, k)
            with self.cond:
                self.frames.pop(k, None)  # a frame of the killed brain's, filed as it went: not the new one's
                self.robots[k] = fresh
            log.warning("robot %d restarted with a fresh brain", k)

    def _read_faults(self, fd: int, buf: list[bytes]) -> None:
        try:
            chunk = os.read(fd, 4096)
        except BlockingIOError:
            return
        if not chunk:  # the launcher closed its end (or died): no more faults
            asyncio.get_running_loop().remove_reader(fd)
            return
        buf.append(chunk)
        lines = b"".join(buf).split(b"\n")
        buf[:] = [lines.pop()]
        for line in lines:
            parts = line.decode(errors="replace").split()
            if len(parts) == 2 and parts[1].lstrip("-").isdigit():
                self.fault(parts[0], int(parts[1]))
            elif parts:
                log.warning("ignored a malformed fault order %r", line[:80])

    # -- the event loop: life and failsafe -----------------------------------------------

    async def run(self, stop: asyncio.Event) -> None:
        loop = asyncio.get_running_loop()
        self._on_failure = lambda: loop.call_soon_threadsafe(stop.set)
        if (fd := self.control_fd) is not None:
            os.set_blocking(fd, False)
            loop.add_reader(fd, self._read_faults, fd, [])
        self._thread.start()
        await watch(stop, self)

    def _failsafe_telemetry(self) -> None:
        with self.cond:
            robots = list(self.robots.values())
        for r in robots:
            if not r.frozen:
                self.outbox.send(r.out_keys[2], failsafe_telemetry(r.k, r.last_tick))

    def close(self) -> None:
        with self.cond:
            self.closed = True
            self.cond.notify_all()
            robots = list(self.robots.values())
        self._thread.join(timeout=RX_WAIT_S + 1.0)
        for r in robots:
            r.close()
        self.outbox.close()
