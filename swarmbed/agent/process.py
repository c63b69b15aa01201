"""`swarmbed agent --id K`: one robot, its own OS process with its own asyncio event loop.

It knows only `scenario.agent_view(K)` (its id, role, start state, parameters, seed)
and what arrives on its own topics: `robot/K/sense` and `radio/rx/K`. Each sense frame
is one control cycle: gather the radio batch due at that tick (lockstep: the frame
says whether one is coming), run the brain, send its packets on `radio/tx/K`, then its
command on `robot/K/cmd` (the command carries the packet count, so the radio knows when
it has them all), and telemetry on `robot/K/telemetry` for the log.

Two threads, on purpose (measured: an agent's cycle costs least this way):
  - the control thread blocks on the sense subscription, which keeps only the newest
    frame (`bus.newest`): Zenoh wakes it straight from its network thread, and a robot
    that falls behind in realtime flies on the newest frame instead of a backlog;
  - the asyncio event loop owns the process's life: signals, shut-down, and the
    failsafe report when the world falls silent.
The controller (agent/runner.py) is the user's: one that raises or returns garbage is
reported and flies the fail-safe; one that hangs past `CYCLE_BUDGET_S` is caught by the
event loop's watch (`shell.watch`, once a second), which answers the stuck frame with the fail-safe
and starts a fresh control thread (the stuck one is abandoned: what it sends, if it ever
returns, is dropped). The process then ends with `CONTROLLER_FAILED_EXIT` at the end of
the run. Radio batches arrive on a Zenoh callback that files them under a condition variable,
where a frame that was promised one waits for it. Zenoh's own I/O runs on one thread
(`bus.one_runtime_thread`): only the control thread and the event loop put, no callback
does. Nothing here imports the world, the radio or another robot.
"""

from __future__ import annotations

import argparse
import asyncio
import logging
import signal
import threading
import time
from collections.abc import Callable
from typing import TYPE_CHECKING

from swarmbed.agent.runner import CONTROLLER_FAILED_EXIT, CYCLE_BUDGET_S, Runner
from swarmbed.agent.shell import (
    RX_WAIT_S,
    failsafe_telemetry,
    send_decision,
    watch,
)
from swarmbed.core import bus, credentials, wire
from swarmbed.core.outbox import Outbox
from swarmbed.core.scenario import AgentView, agent_view, load
from swarmbed.core.shell import add_process_arguments

if TYPE_CHECKING:
    import zenoh

    from swarmbed.agent.pack import PackProcess

log = logging.getLogger("swarmbed.agent")


def _ids(text: str) -> list[int]:
    try:
        ids = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected robot ids like 3,4,5") from None
    if not ids or min(ids) < 0 or len(set(ids)) != len(ids):
        raise argparse.ArgumentTypeError(f"{text!r}: expected distinct robot ids >= 0, like 3,4,5")
    return ids


def add_arguments(p: argparse.ArgumentParser) -> None:
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--id", type=int, help="this robot's id K")
    who.add_argument("--ids", type=_ids, help="a pack: these robots in one process, each its own brain (K,K,...)")
    p.add_argument(
        "--floor",
        action="store_true",
        help="no brain: answer every frame with motors off (the messaging floor `swarmbed bench --floor` measures)",
    )
    p.add_argument(
        "--control-fd",
        type=int,
        default=None,
        help="a pack: the fd the launcher writes its robots' faults to (kill|freeze|thaw|restart K per line)",
    )
    add_process_arguments(p)


class AgentProcess:
    def __init__(self, view: AgentView, run: str, session: zenoh.Session, *, floor: bool = False):
        self.view = view
        self.k = view.robot_id
        self.name = f"robot {self.k}"
        self.keys = wire.Keys(run)
        self.floor = floor  # no brain: the messaging floor (`swarmbed bench --floor`)
        self.brain = None if floor else Runner(view)
        self.outbox = Outbox(session)
        self.cond = threading.Condition()  # guards rx, between the rx callback and the control thread
        self.rx: dict[int, list[wire.RxPacket]] = {}
        self.malformed = 0
        self.rx_missing = 0
        self.steps = 0
        self.last_tick = 0  # the failsafe report carries the last tick this robot flew
        self.failed = False
        self._on_failure: Callable[[], object] | None = (
            None  # set by run(): stops the event loop from the control thread
        )
        self.last_frame_s = time.monotonic()
        self.cycle_started_s: float | None = None  # monotonic start of the cycle under way, if any
        self.cycle_sense: wire.Sense | None = None
        self.generation = 0  # a fresh control thread after a hang: the old one's work is dropped
        self._cycle_lock = threading.Lock()  # a cycle's end against the watch declaring it hung
        self._key_tx, self._key_cmd, self._key_tel = (
            self.keys.tx(self.k),
            self.keys.cmd(self.k),
            self.keys.telemetry(self.k),
        )
        for key in (self._key_cmd, self._key_tx, self._key_tel):
            self.outbox.declare(key)
        self._frames = bus.newest(session, self.keys.sense(self.k))
        self._rx_sub = bus.subscribe_msgs(
            session, self.keys.rx(self.k), wire.Rx, self._on_rx, on_malformed=self._on_bad_rx
        )
        self._token = bus.alive(session, self.keys, f"robot/{self.k}")
        self._thread = threading.Thread(target=self._control_loop, name=f"robot-{self.k}-control", daemon=True)

    # -- the radio callback (a Zenoh thread) --------------------------------------------

    def _on_bad_rx(self) -> None:
        with self.cond:
            self.malformed += 1

    def _on_rx(self, _key: str, rx: wire.Rx) -> None:
        with self.cond:
            self.rx.setdefault(rx.tick, []).extend(rx.packets)
            self.cond.notify_all()

    # -- the control thread -------------------------------------------------------------

    def start(self) -> None:
        self._thread.start()

    def _control_loop(self, generation: int = 0) -> None:
        try:
            while self.generation == generation and (data := self._frames.recv()) is not None:
                self.last_frame_s = time.monotonic()
                if self.floor:
                    self._floor_cycle(data)
                    continue
                try:
                    sense = wire.decode(data, wire.Sense)
                except wire.WireError as exc:
                    self.malformed += 1
                    log.warning("dropped a malformed sense frame: %s", exc)
                    continue
                self._cycle(sense, generation)
        except Exception:
            # the shell itself failed (a controller's errors are the runner's, which flies the
            # fail-safe): the process ends (a robot lost, which the swarm survives) rather
            # than fly on with the world holding its last command
            log.exception("the control cycle failed; robot %d stops", self.k)
            self.failed = True
            if self._on_failure is not None:
                self._on_failure()

    def _packets_for(self, sense: wire.Sense) -> list[wire.RxPacket]:
        with self.cond:
            if sense.rx_expected and sense.tick not in self.rx:
                if not self.cond.wait_for(lambda: sense.tick in self.rx, RX_WAIT_S):
                    self.rx_missing += 1
                    log.warning("tick %d: the promised radio batch never came", sense.tick)
            packets: list[wire.RxPacket] = []
            for t in sorted(t for t in self.rx if t <= sense.tick):
                packets += self.rx.pop(t)
            return packets

    def _cycle(self, sense: wire.Sense, generation: int = 0) -> None:
        rx = self._packets_for(sense)
        assert self.brain is not None  # _control_loop answers the floor's frames without one
        self.cycle_sense, self.cycle_started_s = sense, time.monotonic()
        d = self.brain.step(sense, rx)
        with self._cycle_lock:
            if generation != self.generation:
                return  # this thread hung in the controller and was replaced: its answer is too late
            self.cycle_started_s = None
        keys = (self._key_tx, self._key_cmd, self._key_tel)
        send_decision(self.outbox, self.k, keys, sense.tick, d, self.view.params.telemetry_with_cmd)
        self.last_tick = sense.tick
        self.steps += 1

    def check_cycle(self, now_s: float) -> None:
        """(event loop) A controller cycle past CYCLE_BUDGET_S: the controller is out, the stuck
        frame gets the fail-safe's answer, and a fresh control thread takes the next frames."""
        with self._cycle_lock:
            started, sense = self.cycle_started_s, self.cycle_sense
            if started is None or sense is None or now_s - started <= CYCLE_BUDGET_S or self.brain is None:
                return
            self.cycle_started_s = None
            self.generation += 1
        self.brain.fail(f"step() hung: no answer after {CYCLE_BUDGET_S:g} s", sense.tick)
        d = self.brain.step(sense, [])
        keys = (self._key_tx, self._key_cmd, self._key_tel)
        send_decision(self.outbox, self.k, keys, sense.tick, d, self.view.params.telemetry_with_cmd)
        self.last_tick = sense.tick
        self.steps += 1
        self.last_frame_s = now_s  # the world was not silent: this cycle was ours
        self._thread = threading.Thread(
            target=self._control_loop,
            args=(self.generation,),
            name=f"robot-{self.k}-control-{self.generation}",
            daemon=True,
        )
        self._thread.start()

    @property
    def controller_failed(self) -> bool:
        return self.brain is not None and self.brain.failed is not None

    def _floor_cycle(self, data: bytes) -> None:
        """One frame in, one command out, nothing between: motors off, no packets, no telemetry."""
        try:
            _, tick = wire.sense_head(data)
        except wire.WireError:
            self.malformed += 1
            return
        self.outbox.send(self._key_cmd, wire.Cmd(self.k, tick, 0.0, 0.0, 0.0, 0.0, 0, 0))
        self.last_tick = tick
        self.steps += 1

    # -- the event loop: life and failsafe -----------------------------------------------

    async def run(self, stop: asyncio.Event) -> None:
        loop = asyncio.get_running_loop()
        self._on_failure = lambda: loop.call_soon_threadsafe(stop.set)
        self.start()
        await watch(stop, self)

    def _failsafe_telemetry(self) -> None:
        self.outbox.send(self._key_tel, failsafe_telemetry(self.k, self.last_tick))

    def close(self) -> None:
        self._frames.undeclare()  # the control thread's recv() returns None
        self._thread.join(timeout=RX_WAIT_S + 1.0)
        self._rx_sub.undeclare()
        self.outbox.close()


async def _main(args: argparse.Namespace) -> int:
    scenario = load(args.scenario)
    view = agent_view(scenario, args.id) if args.ids is None else None
    bus.one_runtime_thread()
    session = bus.open_session(args.connect, credentials.load_secret(args.secret))
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
    proc: AgentProcess | PackProcess
    if view is None:
        from swarmbed.agent.pack import PackProcess

        proc = PackProcess(scenario, args.ids, args.run, session, floor=args.floor, control_fd=args.control_fd)
    else:
        proc = AgentProcess(view, args.run, session, floor=args.floor)
    try:
        await proc.run(stop)
    finally:
        proc.close()
        session.close()
    log.info("%s stopped after %d steps", proc.name, proc.steps)
    if proc.failed:
        return 1
    return CONTROLLER_FAILED_EXIT if proc.controller_failed else 0


def run(args: argparse.Namespace) -> int:
    who = f"robot-{args.id}" if args.ids is None else f"pack-{','.join(map(str, args.ids))}"
    logging.basicConfig(level=logging.WARNING, format=f"%(asctime)s {who} %(levelname)s %(message)s")
    return asyncio.run(_main(args))
