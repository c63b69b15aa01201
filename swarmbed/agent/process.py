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
Radio batches arrive on a Zenoh callback that files them under a condition variable,
where a frame that was promised one waits for it. Zenoh's own I/O runs on one thread
(`bus.one_runtime_thread`): only the control thread and the event loop put, no callback
does. Nothing here imports the world, the radio or another robot.
"""

from __future__ import annotations

import asyncio
import logging
import signal
import threading
import time

from swarmbed.agent.brain import Brain
from swarmbed.core import bus, credentials, wire
from swarmbed.core.outbox import Outbox
from swarmbed.core.scenario import AgentView, agent_view, load
from swarmbed.core.shell import add_process_arguments

log = logging.getLogger("swarmbed.agent")

RX_WAIT_S = 2.0  # lockstep: how long a frame waits for the radio batch it was promised
WORLD_SILENT_S = 1.0  # wall time without a sense frame before the robot reports failsafe


def _ids(text: str) -> list[int]:
    import argparse

    try:
        ids = [int(t) for t in text.split(",") if t.strip()]
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r}: expected robot ids like 3,4,5") from None
    if not ids or min(ids) < 0 or len(set(ids)) != len(ids):
        raise argparse.ArgumentTypeError(f"{text!r}: expected distinct robot ids >= 0, like 3,4,5")
    return ids


def add_arguments(p):
    who = p.add_mutually_exclusive_group(required=True)
    who.add_argument("--id", type=int, help="this robot's id K")
    who.add_argument("--ids", type=_ids, help="a pack: these robots in one process, each its own brain (K,K,...)")
    p.add_argument("--floor", action="store_true",
                   help="no brain: answer every frame with motors off (the messaging floor `swarmbed bench --floor` measures)")
    p.add_argument("--control-fd", type=int, default=None,
                   help="a pack: the fd the launcher writes its robots' faults to (kill|freeze|thaw|restart K per line)")
    add_process_arguments(p)


def send_decision(outbox: Outbox, k: int, keys: tuple[str, str, str], tick: int, d, with_cmd: bool) -> None:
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


class AgentProcess:
    def __init__(self, view: AgentView, run: str, session, *, floor: bool = False):
        self.view = view
        self.k = view.robot_id
        self.name = f"robot {self.k}"
        self.keys = wire.Keys(run)
        self.floor = floor  # no brain: the messaging floor (`swarmbed bench --floor`)
        self.brain = None if floor else Brain(view)
        self.outbox = Outbox(session)
        self.cond = threading.Condition()  # guards rx, between the rx callback and the control thread
        self.rx: dict[int, list[wire.RxPacket]] = {}
        self.malformed = 0
        self.rx_missing = 0
        self.steps = 0
        self.last_tick = 0  # the failsafe report carries the last tick this robot flew
        self.failed = False
        self._on_failure = None  # set by run(): stops the event loop from the control thread
        self.last_frame_s = time.monotonic()
        self._key_tx, self._key_cmd, self._key_tel = self.keys.tx(self.k), self.keys.cmd(self.k), self.keys.telemetry(self.k)
        for key in (self._key_cmd, self._key_tx, self._key_tel):
            self.outbox.declare(key)
        self._frames = bus.newest(session, self.keys.sense(self.k))
        self._rx_sub = bus.subscribe_msgs(session, self.keys.rx(self.k), wire.Rx, self._on_rx, on_malformed=self._on_bad_rx)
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

    def _control_loop(self) -> None:
        try:
            while (data := self._frames.recv()) is not None:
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
                self._cycle(sense)
        except Exception:
            # a brain that raises is a bug: the process ends (a robot lost, which the swarm
            # survives) rather than fly on with the world holding its last command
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

    def _cycle(self, sense: wire.Sense) -> None:
        d = self.brain.step(sense, self._packets_for(sense))
        keys = (self._key_tx, self._key_cmd, self._key_tel)
        send_decision(self.outbox, self.k, keys, sense.tick, d, self.view.params.telemetry_with_cmd)
        self.last_tick = sense.tick
        self.steps += 1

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
        await watch_world(stop, self)

    def _failsafe_telemetry(self) -> None:
        self.outbox.send(self._key_tel, failsafe_telemetry(self.k, self.last_tick))

    def close(self) -> None:
        self._frames.undeclare()  # the control thread's recv() returns None
        self._thread.join(timeout=RX_WAIT_S + 1.0)
        self._rx_sub.undeclare()
        self.outbox.close()


async def _main(args) -> int:
    scenario = load(args.scenario)
    view = agent_view(scenario, args.id) if args.ids is None else None
    bus.one_runtime_thread()
    session = bus.open_session(args.connect, credentials.load_secret(args.secret))
    loop = asyncio.get_running_loop()
    stop = asyncio.Event()
    for sig in (signal.SIGTERM, signal.SIGINT):
        loop.add_signal_handler(sig, stop.set)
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
    return 1 if proc.failed else 0


def run(args) -> int:
    who = f"robot-{args.id}" if args.ids is None else f"pack-{','.join(map(str, args.ids))}"
    logging.basicConfig(level=logging.WARNING, format=f"%(asctime)s {who} %(levelname)s %(message)s")
    return asyncio.run(_main(args))


async def watch_world(stop: asyncio.Event, agent) -> None:
    """Until `stop`: whenever the world has been silent for WORLD_SILENT_S after `agent` stepped
    at least once, `agent._failsafe_telemetry()` reports it (one robot, or every robot of a pack)."""
    while not stop.is_set():
        try:
            await asyncio.wait_for(stop.wait(), WORLD_SILENT_S)
        except TimeoutError:
            if agent.steps and time.monotonic() - agent.last_frame_s > WORLD_SILENT_S:
                agent._failsafe_telemetry()


def failsafe_telemetry(k: int, last_tick: int) -> wire.Telemetry:
    """Robot k's report that the world fell silent after `last_tick` (its firmware flies the fail-safe)."""
    return wire.Telemetry(k, last_tick, 0, "failsafe", -1, [], -1, -1, -1, {"world_silent_s": WORLD_SILENT_S})
