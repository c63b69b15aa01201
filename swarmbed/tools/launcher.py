"""`swarmbed run`: a scenario as real OS processes, watched from start to stop.

describe → build → start → stop, as Mininet does it:
  1. describe: load the scenario, apply the command line (--robots, --seed, --clock,
     --duration), write the run folder (resolved scenario, credentials; `rundir`);
  2. start the router and wait for its READY line; start the recorder and wait for its
     liveliness token; start the radio and the N agents and wait for theirs; start the
     world server last — it waits for everyone too, then ticks;
  3. watch: a progress bar of simulated time from the clock; a server that dies stops
     the run (exit 1, saying which and why, with the tail of its log); an agent that
     dies is a robot lost, which the swarm must survive; process faults (kill,
     freeze/thaw, restart: `swarmbed.core.faults`), scheduled at their simulated tick or
     sent live by `swarmbed fault`, are carried out on the robots' processes
     (`ProcessRobots`) by the fault runner (`swarmbed.tools.faults.FaultRunner`);
  4. stop: when the world finishes (or on Ctrl-C or SIGTERM), stop agents, world, radio,
     recorder (which finalises the MCAP) and router in that order, SIGKILL whatever
     lingers, and write `summary.json`; a second Ctrl-C meanwhile is ignored, so the
     ordered stop (bounded by STOP_TIMEOUT_S) and the summary always complete. No child outlives the
     launcher (each dies with its parent).

Trials (`--trials K`) run one after another with seeds S, S+1, ...; sweeps
(`--robots 10,20,40`, `--launch-interval 5,10`) run one sub-run per point.
"""

from __future__ import annotations

import contextlib
import ctypes
import json
import logging
import math
import os
import signal
import socket
import subprocess
import sys
import threading
import time
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from pathlib import Path

from swarmbed.core import bus, credentials, faults, shutdown, wire
from swarmbed.core.agent_params import RoleControllers, check_controller
from swarmbed.core.scenario import Scenario, controller_of, load
from swarmbed.core.schema import ConfigError
from swarmbed.tools import cli_types, rundir
from swarmbed.tools.faults import SCHEDULED_KINDS, FaultRunner

log = logging.getLogger("swarmbed.tools.launcher")

EPILOG = """examples:
  swarmbed run paper_corridor --out runs/corridor
  swarmbed run paper_corridor --trials 15 --out runs/paper
  swarmbed run office --robots 20 --out runs/office
  swarmbed run office --robots 10,20,40 --launch-interval 5,10 --out runs/sweep
  swarmbed run paper_corridor --clock realtime --duration 20 --out runs/rt
"""

SERVERS = ("router", "recorder", "radio", "world")
READY_TIMEOUT_S = 120.0
STOP_TIMEOUT_S = 15.0


def add_arguments(p):
    p.add_argument("scenario", help="a scenario file, or the name of a shipped one (scenarios/*.toml)")
    p.add_argument(
        "--robots",
        type=cli_types.sizes,
        default=None,
        help="robots in all (explorers fill up), or a list to sweep: 10,20,40",
    )
    p.add_argument(
        "--launch-interval",
        type=cli_types.numbers,
        default=None,
        help="explorer launch interval in s, or a list to sweep: 5,10",
    )
    p.add_argument(
        "--seed", type=cli_types.seed, default=None, help="the scenario's seed (trials use seed, seed+1, ...)"
    )
    p.add_argument("--trials", type=int, default=1, help="independent trials with consecutive seeds")
    p.add_argument("--clock", choices=("lockstep", "realtime"), default=None)
    p.add_argument("--duration", type=cli_types.duration, default=None, metavar="SECONDS", help="simulated seconds")
    p.add_argument(
        "--pack",
        type=int,
        default=None,
        metavar="K",
        help="K robots per agent process, each its own brain (default: the scenario's pack, 1; README: Packing)",
    )
    p.add_argument(
        "--out",
        default=None,
        help="the run folder (default runs/<scenario>-<time>); an earlier run there is replaced: "
        "the files swarmbed wrote for it are removed first, others are kept",
    )
    p.add_argument("--backend", choices=("local", "docker", "swarm"), default="local")
    p.add_argument(
        "--view",
        nargs="?",
        const="native",
        default=None,
        choices=("native", "web"),
        help="stream the live run to a Rerun viewer, if one is reachable; `--view web`: serve it in "
        "Rerun's web viewer and print the URL to open (after the run, until Ctrl-C)",
    )
    from swarmbed.tools import webview

    webview.add_arguments(p, prefix="web-")
    p.add_argument(
        "--listen", type=cli_types.endpoint, default=None, help="router endpoint (default: a free loopback port)"
    )
    p.add_argument(
        "--max-robots",
        type=int,
        default=None,
        metavar="N",
        help="allow swarms of up to N robots, above what this machine is judged to hold "
        "(see `swarm_size_limit`): at your own risk",
    )
    p.add_argument("--quiet", action="store_true", help="no progress bar")
    p.add_argument(
        "--controller",
        default=None,
        metavar="SPEC",
        help="every robot's controller, 'package.module:ClassName' or a built-in ('swarm', 'paper'); "
        "overrides the scenario's [agent] controller (docs/controllers.md)",
    )
    p.add_argument(
        "--controller-path",
        action="append",
        default=[],
        metavar="DIR",
        help="a folder the agents import controllers from (repeatable): SWARMBED_CONTROLLER_PATH",
    )


def resolve(
    scenario: Scenario,
    robots: int | None = None,
    seed: int | None = None,
    clock: str | None = None,
    duration_s: float | None = None,
    launch_interval_s: float | None = None,
    pack: int | None = None,
    controller: str | None = None,
) -> Scenario:
    """The scenario with the command line's overrides applied (what the run folder keeps).

    `controller` is every robot's: it replaces [agent] controller, and the role's and robots'
    own choices too (the command line says what runs)."""
    sc = scenario
    if robots is not None:
        sc = sc.with_robot_count(robots)
    changes = {}
    if seed is not None:
        if not 0 <= seed <= cli_types.SEED_MAX:
            raise ConfigError(f"--seed {seed}: expected 0 .. 2**63 - 1")
        changes["seed"] = seed
    if clock is not None:
        changes["clock"] = clock
    if duration_s is not None:
        if not math.isfinite(duration_s) or duration_s <= 0:
            raise ConfigError(f"--duration {duration_s}: expected a finite number of seconds > 0")
        changes["duration_s"] = duration_s
    if launch_interval_s is not None:
        swarm = replace(sc.agent.swarm, launch_interval_s=launch_interval_s)
        changes["agent"] = replace(sc.agent, swarm=swarm)
    if pack is not None:
        if pack < 1:
            raise ConfigError(f"--pack {pack}: expected at least 1 robot per process")
        changes["pack"] = pack
    if controller is not None:
        try:
            check_controller(controller, "--controller")
        except ValueError as exc:
            raise ConfigError(str(exc)) from None
        agent = changes.get("agent", sc.agent)
        changes["agent"] = replace(agent, controller=controller, role_controller=RoleControllers())
        changes["robots"] = tuple(replace(r, controller="") for r in sc.robots)
    return sc.replace(**changes) if changes else sc


def controller_path(folders: list[str]) -> str:
    """SWARMBED_CONTROLLER_PATH for the agents: the folders of --controller-path, absolute, then
    what the environment had."""
    out = []
    for f in folders:
        d = Path(f).expanduser().resolve()
        if not d.is_dir():
            raise ConfigError(f"--controller-path {f}: no such folder")
        out.append(str(d))
    before = os.environ.get("SWARMBED_CONTROLLER_PATH", "")
    return os.pathsep.join(out + ([before] if before else []))


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _die_with_parent() -> None:
    """preexec: the child gets SIGTERM when the launcher dies, however it dies (Linux)."""
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


@dataclass
class Child:
    name: str
    argv: list[str]
    log_path: Path
    popen: subprocess.Popen | None = None
    frozen: bool = False
    control_fd: int | None = None  # a pack: the write end of its fault pipe (`agent --control-fd`)

    @property
    def alive(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def tail(self, lines: int = 12) -> str:
        try:
            return "\n".join(self.log_path.read_text(errors="replace").splitlines()[-lines:])
        except OSError:
            return ""


class RunFailed(RuntimeError):
    pass


SECRET_FD = "{secret-fd}"  # in a child's argv: the pipe its secret comes through (/dev/fd/N)
SECRET_HANDOVER_S = 60.0  # how long a child may take to start and close itself to others (credentials)


def _hand_secret(pid: int, fd: int, data: bytes) -> None:
    """Write a child's secret into its pipe once the child is closed to other processes of its
    user (`credentials.wait_undumpable`); a child that died first gets nothing."""
    try:
        if credentials.wait_undumpable(pid, SECRET_HANDOVER_S):
            os.write(fd, data) if len(data) < 65536 else _write_all(fd, data)
        else:
            log.warning(
                "process %d did not make itself non-dumpable in %.0f s: its secret not sent", pid, SECRET_HANDOVER_S
            )
    except OSError:
        pass  # it died before reading: the launcher reports its death
    finally:
        os.close(fd)


def _write_all(fd: int, data: bytes) -> None:
    view = memoryview(data)
    while view:
        view = view[os.write(fd, view) :]


class ProcessRobots:
    """The process faults on local processes (`faults.RobotBackend`): a robot's own process
    (robot-K) gets SIGKILL, SIGSTOP or SIGCONT, or is spawned again; a packed robot's pack
    (pack-J) gets the order on its fault pipe and acts on that robot alone
    (`swarmbed.agent.pack`): the process, and the pack's other robots, go on."""

    def __init__(self, children: dict[str, Child], spawn: Callable[[str], Child], pack_of: dict[int, str]):
        self.children, self.spawn, self.pack_of = children, spawn, pack_of  # pack_of: {} unless packed

    def kill(self, robots) -> dict[int, int | None]:
        if self.pack_of:
            return dict.fromkeys(self._order("kill", robots))  # the pack's exit code is not the robot's
        codes = {}
        for k, c in self._processes("kill", robots):
            if c.alive:
                c.frozen = False  # SIGKILL needs no SIGCONT; the process is gone either way
                c.popen.send_signal(signal.SIGKILL)
                codes[k] = c.popen.wait()
        return codes

    def freeze(self, robots) -> list[int]:
        if self.pack_of:
            return self._order("freeze", robots)
        done = []
        for k, c in self._processes("freeze", robots):
            if c.alive:
                c.popen.send_signal(signal.SIGSTOP)
                c.frozen = True
                done.append(k)
        return done

    def thaw(self, robots) -> list[int]:
        if self.pack_of:
            return self._order("thaw", robots)
        done = []
        for k, c in self._processes("thaw", robots):
            if c.alive and c.frozen:
                c.popen.send_signal(signal.SIGCONT)
                c.frozen = False
                done.append(k)
        return done

    def respawn(self, robots) -> list[int]:
        if self.pack_of:
            return self._order("restart", robots)
        done = []
        for k, c in self._processes("respawn", robots):
            if not c.alive:
                # spawned on the fault runner's thread, so its parent-death SIGTERM comes when
                # that thread ends: when the runner is closed, as the run stops
                self.spawn(c.name)
                done.append(k)
        return done

    def _processes(self, action: str, robots):
        for k in robots:
            c = self.children.get(f"robot-{k}")
            if c is None:
                log.warning("fault %s: no robot %s in this run", action, k)
            else:
                yield k, c

    def _order(self, order: str, robots) -> list[int]:
        """`order` (kill, freeze, thaw, restart) to each robot's pack; the robots it took it."""
        done = []
        for k in robots:
            c = self.children.get(self.pack_of.get(k, ""))
            if c is None or not c.alive or c.control_fd is None:
                log.warning("fault %s: robot %s has no live pack in this run", order, k)
                continue
            try:
                os.write(c.control_fd, f"{order} {k}\n".encode())
            except OSError as exc:
                log.warning("fault %s: robot %s's pack did not take the order: %s", order, k, exc)
                continue
            done.append(k)
        return done


@dataclass
class LocalRun:
    """One run of one scenario as local OS processes."""

    scenario: Scenario
    out: Path
    listen: str | None = None
    progress: bool = True
    view: bool = False
    view_url: str | None = None  # the viewer to stream to (--view web: the web viewer's proxy)
    run_name: str | None = None
    floor: bool = False  # agents with no brain (`swarmbed bench --floor`): the messaging floor
    controller_path: str = ""  # SWARMBED_CONTROLLER_PATH for the agents (`controller_path()`)
    children: dict[str, Child] = field(default_factory=dict)
    process_stats: dict[str, dict] = field(default_factory=dict)

    def __post_init__(self):
        if self.view and self.scenario.agent.telemetry_with_cmd:
            # the live view reads robot/*/telemetry: the robots send it there, not inside their commands
            self.scenario = self.scenario.replace(agent=replace(self.scenario.agent, telemetry_with_cmd=False))
        # the passwords stay here: each child gets its own through a pipe (`spawn`); on disk only
        # control's, for `swarmbed fault` (and viewer's for --view, which replay reads)
        self.creds = credentials.generate(self.scenario)
        on_disk = ("control", "viewer") if self.view else ("control",)
        self.rd = rundir.prepare(self.scenario, self.out, self.run_name, creds=self.creds, on_disk=on_disk)
        # a packed run: robot -> the name of its agent process
        self.pack_of = (
            {k: f"pack-{j}" for j, ids in enumerate(self.scenario.packs()) for k in ids}
            if self.scenario.pack > 1
            else {}
        )
        self.keys = wire.Keys(self.rd.run)
        self.endpoint = self.listen or f"tcp/127.0.0.1:{free_port()}"
        rundir.update_meta(self.rd, endpoint=self.endpoint, backend="local")
        self.alive: set[str] = set()
        self.cond = threading.Condition()
        self.tick = 0
        self.finished = False
        self.stopping = threading.Event()
        # the process faults: a bad [[faults]] entry fails here, before anything starts
        self.plan = faults.schedule(self.scenario, SCHEDULED_KINDS)
        self.fault_runner: FaultRunner | None = None  # from the start, when the events can be sent
        self.session = None
        self.py = [sys.executable, "-m", "swarmbed.cli"]
        self.env = dict(os.environ, PYTHONUNBUFFERED="1", RUST_LOG=os.environ.get("RUST_LOG", "error"))
        if self.controller_path:
            self.env["SWARMBED_CONTROLLER_PATH"] = self.controller_path

    # -- processes -------------------------------------------------------------------

    def _common(self, user: str) -> list[str]:
        return [
            "--scenario",
            str(self.rd.scenario),
            "--run",
            self.rd.run,
            "--connect",
            self.endpoint,
            "--secret",
            SECRET_FD,
        ]

    def argv_for(self, name: str) -> list[str]:
        """The child's command line; SECRET_FD stands for the pipe `spawn` hands it its secret in."""
        if name == "router":
            return self.py + [
                "router",
                "--scenario",
                str(self.rd.scenario),
                "--run",
                self.rd.run,
                "--credentials",
                SECRET_FD,
                "--dictionary",
                str(self.out / "zenoh-users.txt"),
                "--listen",
                self.endpoint,
                "--config-out",
                str(self.out / "zenoh-router.json5"),
            ]
        if name in ("world", "radio"):
            return self.py + [name] + self._common(name) + ["--out", str(self.out)]
        if name == "recorder":
            return self.py + ["record"] + self._common("recorder") + ["--out", str(self.out)]
        floor = ["--floor"] if self.floor else []
        if name.startswith("pack-"):
            ids = self.scenario.packs()[int(name.split("-")[1])]
            return self.py + ["agent", "--ids", ",".join(map(str, ids))] + self._common(name) + floor
        k = int(name.split("-")[1])
        return self.py + ["agent", "--id", str(k)] + self._common(name) + floor

    @property
    def agent_names(self) -> list[str]:
        """The agent processes: robot-K, one per robot, or pack-J, one per pack."""
        if self.pack_of:
            return [f"pack-{j}" for j in range(len(self.scenario.packs()))]
        return [f"robot-{k}" for k in self.scenario.robot_ids]

    def spawn(self, name: str) -> Child:
        child = self.children.get(name) or Child(name, self.argv_for(name), self.rd.logs / f"{name}.log")
        self.children[name] = child
        logf = open(child.log_path, "ab")
        secret_r, secret_w = os.pipe()
        argv = [f"/dev/fd/{secret_r}" if a == SECRET_FD else a for a in child.argv]
        pass_fds: tuple[int, ...] = (secret_r,)
        if name.startswith("pack-"):
            r, child.control_fd = os.pipe()  # the launcher's fault orders for the pack's robots
            argv, pass_fds = argv + ["--control-fd", str(r)], (secret_r, r)
        try:
            child.popen = subprocess.Popen(
                argv,
                stdin=subprocess.DEVNULL,
                stdout=subprocess.PIPE if name == "router" else logf,
                stderr=logf,
                env=self.env,
                pass_fds=pass_fds,
                start_new_session=True,  # Ctrl-C reaches the launcher only; it stops the children in order
                preexec_fn=_die_with_parent,
            )
        except BaseException:
            os.close(secret_w)
            raise
        finally:
            for fd in pass_fds:
                os.close(fd)
            logf.close()
        if name == "router":
            secret = json.dumps(self.creds)
        else:
            user = "recorder" if name == "recorder" else name
            secret = json.dumps({"user": user, "password": self.creds[user]})
        threading.Thread(
            target=_hand_secret, args=(child.popen.pid, secret_w, secret.encode()), name=f"secret-{name}", daemon=True
        ).start()
        return child

    def _wait_router(self, child: Child) -> None:
        deadline = time.monotonic() + READY_TIMEOUT_S
        line = b""
        while time.monotonic() < deadline:
            line = child.popen.stdout.readline()
            if line.startswith(b"READY"):
                # keep draining the router's stdout so it can never block on a full pipe
                threading.Thread(target=self._drain, args=(child,), daemon=True).start()
                return
            if not line and child.popen.poll() is not None:
                break
        raise RunFailed(f"the router did not start (exit {child.popen.poll()}):\n{child.tail()}")

    @staticmethod
    def _drain(child: Child) -> None:
        with open(child.log_path, "ab") as f:
            for line in child.popen.stdout:
                f.write(line)

    def _on_alive(self, who: str, is_alive: bool) -> None:
        with self.cond:
            (self.alive.add if is_alive else self.alive.discard)(who)
            self.cond.notify_all()

    def _on_clock(self, sample) -> None:
        try:
            c = wire.decode(sample.payload.to_bytes(), wire.Clock)
        except wire.WireError:
            return
        with self.cond:
            self.tick = c.tick
            self.finished = self.finished or c.state == wire.RunState.FINISHED
            self.cond.notify_all()
        if self.fault_runner is not None:
            self.fault_runner.on_clock(c.tick)

    def _on_control(self, sample) -> None:
        try:
            c = wire.decode(sample.payload.to_bytes(), wire.Control)
        except wire.WireError:
            return
        if self.fault_runner is not None:
            self.fault_runner.on_control(c)

    def _wait_alive(self, names: set[str], what: str) -> None:
        deadline = time.monotonic() + READY_TIMEOUT_S
        with self.cond:
            while not names <= self.alive:
                self._check_children()
                if time.monotonic() > deadline:
                    raise RunFailed(f"{what} not up after {READY_TIMEOUT_S:.0f} s: {sorted(names - self.alive)[:10]}")
                self.cond.wait(0.2)

    def _check_children(self) -> None:
        for name in SERVERS:
            c = self.children.get(name)
            if c is None or c.popen is None:
                continue
            rc = c.popen.poll()
            # the world ends the run; the radio may leave cleanly once it has seen the end
            if rc is not None and not (rc == 0 and (name == "world" or self.finished)):
                raise RunFailed(f"the {name} process died (exit code {rc}); the tail of {c.log_path}:\n{c.tail()}")

    # -- the run ---------------------------------------------------------------------

    def start(self) -> None:
        router = self.spawn("router")
        self._wait_router(router)
        from swarmbed.core.outbox import Outbox

        self.session = bus.open_session([self.endpoint], credentials.Secret("control", self.creds["control"]))
        self.outbox = Outbox(self.session)
        robots = ProcessRobots(self.children, self.spawn, self.pack_of)
        self.fault_runner = FaultRunner(robots, self.plan, lambda ev: self.outbox.send(self.keys.events, ev)).start()
        self._subs = [
            self.session.declare_subscriber(self.keys.clock, self._on_clock),
            self.session.declare_subscriber(self.keys.control, self._on_control),
        ]
        self._watch = bus.watch_alive(self.session, self.keys, self._on_alive)
        self.spawn("recorder")
        self._wait_alive({"recorder"}, "the recorder")
        self.spawn("radio")
        for name in self.agent_names:
            self.spawn(name)
        self._wait_alive({"radio"} | {f"robot/{k}" for k in self.scenario.robot_ids}, "the radio and the agents")
        self.spawn("world")
        self.viewer = None
        if self.view:
            with contextlib.suppress(Exception):
                from swarmbed.tools import replay

                self.viewer = replay.stream_live(self.rd, self.session, url=self.view_url)

    def watch(self) -> None:
        total = self.scenario.ticks
        bar = None
        if self.progress:
            from tqdm import tqdm

            bar = tqdm(total=total, unit="tick", desc=self.scenario.name, leave=False, dynamic_ncols=True)
        try:
            while not self.stopping.is_set():
                with self.cond:
                    self.cond.wait(0.2)
                    tick = self.tick
                self._check_children()
                if bar is not None:
                    bar.update(max(0, tick - bar.n))
                if self.children["world"].popen.poll() == 0:
                    break
        finally:
            if bar is not None:
                bar.close()

    def stop(self) -> None:
        """Agents, world, radio, recorder, then router (after the launcher's own session), in
        that order; SIGKILL what lingers."""
        if self.fault_runner is not None:
            self.fault_runner.close()  # no fault after the end: no new process while the rest stop
        if getattr(self, "viewer", None) is not None:
            with contextlib.suppress(Exception):
                self.viewer.close()
        # the world before the radio: a world already stopping takes the radio's going for
        # the stop it is, not for the radio's death
        order = [n for n in self.children if n.startswith(("robot-", "pack-"))] + ["world", "radio", "recorder"]
        for name in order:
            c = self.children.get(name)
            if c and c.alive:
                if c.frozen:
                    c.popen.send_signal(signal.SIGCONT)
                c.popen.send_signal(signal.SIGTERM)
        deadline = time.monotonic() + STOP_TIMEOUT_S
        for name in order:
            c = self.children.get(name)
            if c and c.popen is not None:
                try:
                    c.popen.wait(max(0.1, deadline - time.monotonic()))
                except subprocess.TimeoutExpired:
                    log.warning("%s did not stop in time: killed", name)
                    c.popen.kill()
                    c.popen.wait()
        for c in self.children.values():
            if c.control_fd is not None:
                with contextlib.suppress(OSError):
                    os.close(c.control_fd)
                c.control_fd = None
        if self.session is not None:
            with contextlib.suppress(Exception):
                for s in self._subs:
                    s.undeclare()
                self.outbox.close()
                self.session.close()
        router = self.children.get("router")
        if router and router.alive:
            shutdown.terminate(router.popen, STOP_TIMEOUT_S)

    def sample_processes(self) -> dict[str, dict]:
        """CPU seconds and RSS of every child still running (the world reports its own at exit)."""
        import psutil

        out = {}
        for name, c in self.children.items():
            if not c.alive:
                continue
            try:
                p = psutil.Process(c.popen.pid)
                cpu = p.cpu_times()
                out[name] = {"cpu_s": cpu.user + cpu.system, "rss_bytes": p.memory_info().rss}
            except psutil.Error:
                pass
        return out

    def execute(self) -> dict:
        from swarmbed.tools.summary import write_summary

        t0 = time.monotonic()
        failure = None
        interrupted = False
        with contextlib.ExitStack() as ending:
            try:
                self.start()
                self.watch()
                self.process_stats = self.sample_processes()
            except RunFailed as exc:
                failure = str(exc)
            except KeyboardInterrupt:
                interrupted = True
            finally:
                # from here a second Ctrl-C loses nothing: the ordered stop, then the summary
                # (which reads the whole log: seconds on a large run)
                ending.enter_context(_interrupts_ignored())
                self.stop()
            return write_summary(
                self.rd,
                self.scenario,
                wall_time_s=time.monotonic() - t0,
                failure=failure,
                interrupted=interrupted,
                faults=self.fault_runner.done if self.fault_runner is not None else [],
                exit_codes={n: c.popen.returncode for n, c in self.children.items() if c.popen is not None},
                restarts={f"robot-{k}": n for k, n in self.fault_runner.restarts.items()}
                if self.fault_runner is not None
                else {},
            )


@contextlib.contextmanager
def _interrupts_ignored():
    """SIGINT and SIGTERM ignored (in the main thread; elsewhere none can arrive): a second
    Ctrl-C must not abort the ordered stop (which STOP_TIMEOUT_S bounds anyway) or the summary."""
    if threading.current_thread() is not threading.main_thread():
        yield
        return
    saved = {sig: signal.signal(sig, signal.SIG_IGN) for sig in shutdown.SIGNALS}
    try:
        yield
    finally:
        for sig, handler in saved.items():
            signal.signal(sig, handler)


def _default_out(sc: Scenario) -> Path:
    return Path("runs") / f"{sc.name}-{time.strftime('%Y%m%d-%H%M%S')}"


# What one local robot costs the machine (README, Benchmark: an agent's PSS is 24-27 MB and its
# RSS 64 MB, of which most is shared; the world, radio, router and recorder grow with N too),
# and how many robots a core can carry at all (200 ran on 2 cores, at 0.1x real time).
AGENT_MEMORY_BYTES = 40 << 20
ROBOTS_PER_CORE = 150
MEMORY_SHARE = 0.8  # of the memory available now: the rest is the machine's own


def swarm_size_limit(available_bytes: int | None = None, cores: int | None = None) -> tuple[int, str]:
    """(robots this machine can hold as local processes, why): the smaller of what the memory
    available now holds at AGENT_MEMORY_BYTES per agent process and ROBOTS_PER_CORE per core."""
    import psutil

    if available_bytes is None:
        available_bytes = psutil.virtual_memory().available
    if cores is None:
        cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else (os.cpu_count() or 1)
    by_memory = int(available_bytes * MEMORY_SHARE // AGENT_MEMORY_BYTES)
    by_cores = cores * ROBOTS_PER_CORE
    why = (
        f"{available_bytes / 2**30:.1f} GiB available x {MEMORY_SHARE:g} / {AGENT_MEMORY_BYTES >> 20} MiB "
        f"per agent process = {by_memory}; {cores} core(s) x {ROBOTS_PER_CORE} = {by_cores}"
    )
    return max(1, min(by_memory, by_cores)), why


def check_swarm_size(n: int, max_robots: int | None) -> None:
    """Refuse a swarm the machine cannot hold (a robot is an OS process), unless --max-robots allows it."""
    if max_robots is not None:
        if n > max_robots:
            raise ConfigError(f"{n} robots: above --max-robots {max_robots}")
        return
    limit, why = swarm_size_limit()
    if n > limit:
        raise ConfigError(
            f"{n} robots: this machine holds about {limit} as local processes ({why}); "
            f"run fewer (--robots {limit}), or pass --max-robots {n} to run them anyway"
        )


def check_generated_placement(sc: Scenario) -> None:
    """The explorers generated to fill the swarm ([swarm] explorers, --robots) must start in the
    room too (the listed robots are checked when the scenario loads)."""
    from swarmbed.core.scenario import placement_problems

    generated = sc.all_robots[len(sc.robots) :]
    problems = placement_problems(generated, sc.room, sc.world.airframe.radius_m)
    if problems:
        raise ConfigError(
            f"{sc.name}, {len(sc.robot_ids)} robots: {len(problems)} generated explorer(s) do not fit "
            f"in the room, e.g. robot {problems[0]}; run fewer robots, or set [swarm] "
            "cluster_columns, cluster_spacing_m or cluster_offset_m so that the cluster fits"
        )


def check_out(out: Path, what: str = "--out") -> None:
    """The run folder must be a folder, or creatable: not a file, nor under one."""
    try:
        for p in (out, *out.parents):
            if p.exists():
                if not p.is_dir():
                    where = "is a file" if p == out else f"is under {p}, which is a file"
                    raise ConfigError(f"{what} {out}: {where}, not a folder (choose another {what})")
                if not os.access(p, os.W_OK | os.X_OK):
                    raise ConfigError(f"{what} {out}: {p} is not writable (choose another {what})")
                return
    except OSError as exc:  # a name too long for the file system, ...
        raise ConfigError(f"{what} {out}: {exc.strerror or exc} (choose another {what})") from None


def check_listen(endpoint: str) -> None:
    """A local router's --listen must be free here: else it fails only after the run folder is written."""
    proto, _, address = endpoint.partition("/")
    host, _, port = address.split("#", 1)[0].rpartition(":")
    host = host.strip("[]")
    kind = socket.SOCK_DGRAM if proto in ("udp", "quic") else socket.SOCK_STREAM
    try:
        infos = socket.getaddrinfo(host, int(port), type=kind)
    except OSError as exc:
        raise ConfigError(f"--listen {endpoint}: cannot resolve {host!r} ({exc.strerror or exc})") from None
    family, _, _, _, sockaddr = infos[0]
    with socket.socket(family, kind) as s:
        try:
            s.bind(sockaddr)
        except OSError as exc:
            raise ConfigError(
                f"--listen {endpoint}: cannot listen there ({exc.strerror or exc}): "
                "is the port in use, or the address not this machine's?"
            ) from None


def plan_runs(args) -> tuple[Path, list[tuple[Path, Scenario]]]:
    base = load(args.scenario)
    out = Path(args.out) if args.out else _default_out(base)
    check_out(out)
    robots = args.robots or [None]
    intervals = args.launch_interval or [None]
    if args.trials < 1:
        raise ConfigError(f"--trials {args.trials}: expected at least 1")
    seed0 = args.seed if args.seed is not None else base.seed
    sweep = len(robots) > 1 or len(intervals) > 1
    runs = []
    for n in robots:
        for li in intervals:
            point = out
            if sweep:
                parts = ([f"robots-{n}"] if n is not None else []) + ([f"li-{li:g}"] if li is not None else [])
                point = out / "_".join(parts)
            for t in range(args.trials):
                sc = resolve(
                    base,
                    n,
                    seed0 + t,
                    args.clock,
                    args.duration,
                    li,
                    getattr(args, "pack", None),
                    getattr(args, "controller", None),
                )
                path = point / f"trial-{t + 1:02d}" if args.trials > 1 else point
                check_out(path)
                if getattr(args, "backend", "local") == "local":
                    check_swarm_size(len(sc.robots) + sc.swarm.explorers, getattr(args, "max_robots", None))
                check_generated_placement(sc)
                runs.append((path, sc))
    if getattr(args, "backend", "local") == "local":
        if getattr(args, "listen", None):
            check_listen(args.listen)
        check_controllers(runs, controller_path(getattr(args, "controller_path", [])))
    return out, runs


def check_controllers(runs: list[tuple[Path, Scenario]], search: str) -> None:
    """Every controller the runs name imports here, as their agents will import it (with
    `search` as SWARMBED_CONTROLLER_PATH): a misspelt name or a module that does not import
    is one line and exit 2 before any process starts, not robots that never come up.
    (Local runs only: a container's controllers may be baked into its image.)"""
    from swarmbed.agent.runner import PATH_ENV, ControllerError, load

    specs = sorted({controller_of(sc, r) for _, sc in runs for r in sc.all_robots})
    before = os.environ.get(PATH_ENV)
    os.environ[PATH_ENV] = search
    try:
        for spec in specs:
            try:
                load(spec)
            except ControllerError as exc:
                raise ConfigError(str(exc)) from None
    finally:
        if before is None:
            del os.environ[PATH_ENV]
        else:
            os.environ[PATH_ENV] = before


def clear_earlier_runs(out: Path, planned: list[Path]) -> None:
    """Before running the plan into `out`: an earlier report there, and earlier trial or
    sweep-point runs below it that this plan will not write again, are removed as
    `rundir.prepare` removes an earlier run (swarmbed's own files only), so `swarmbed report
    OUT` sees only this plan's runs."""
    if not out.is_dir():
        return
    keep = set(planned)
    if out not in keep:  # a planned folder is replaced by rundir.prepare, which says so
        rundir.remove_outputs(out)
    for marker in sorted(out.rglob("run.json"), reverse=True):
        d = marker.parent
        if d != out and d not in keep:
            rundir.remove_run(d)
            log.warning("%s: an earlier run not in this plan, removed", d)


def run(args) -> int:
    """The runs of the plan; with `--view web`, inside a web viewer that outlives them until Ctrl-C."""
    if args.view:
        import rerun  # noqa: F401  (seconds of GIL: before any run's clock ticks, not while it does)
    if args.view != "web":
        if args.web_port is not None or args.web_grpc_port is not None or args.web_bind != "127.0.0.1":
            raise ConfigError("--web-port, --web-grpc-port and --web-bind are the web viewer's: add --view web")
        return _run(args)
    from swarmbed.tools import webview

    with webview.start(bind=args.web_bind, web_port=args.web_port, grpc_port=args.web_grpc_port) as web:
        print(web.instructions(), file=sys.stderr, flush=True)
        rc = _run(args, web.sdk_url)
        if rc == 0 and web.alive:
            print(
                f"swarmbed run: done; the web viewer still serves the run at {web.url} (Ctrl-C stops it)",
                file=sys.stderr,
                flush=True,
            )
            web.serve_until_interrupted()
        return rc


def _run(args, view_url: str | None = None) -> int:
    logging.basicConfig(level=logging.WARNING, format="%(levelname)s %(message)s")
    out, runs = plan_runs(args)
    clear_earlier_runs(out, [p for p, _ in runs])
    if args.backend == "docker":
        from swarmbed.tools.deploy import compose

        if any(sc.pack > 1 for _, sc in runs):
            raise ConfigError("--backend docker runs one container per robot: packing (pack > 1) is for local runs")

        if args.view:  # the live view reads robot/*/telemetry: the robots send it there (as LocalRun does)
            runs = [(p, sc.replace(agent=replace(sc.agent, telemetry_with_cmd=False))) for p, sc in runs]
        rc = 0
        for path, sc in runs:
            rc = max(
                rc,
                compose.run_scenario_docker(
                    sc, path, view=bool(args.view), view_url=view_url, controller_paths=args.controller_path
                ),
            )
        return rc
    if args.backend == "swarm":  # a stack on Docker Swarm mode (one zone; `deploy stack --zones` for more)
        from swarmbed.tools.deploy import stack

        return max(stack.run_scenario_swarm(sc, path, controller_paths=args.controller_path) for path, sc in runs)

    def on_interrupt(_signum, _frame):
        # Ctrl-C, or SIGTERM (which stops the run as Ctrl-C does: interrupted, exit 130); a
        # second one while this one unwinds to the ordered stop would abort it: ignored
        for sig in shutdown.SIGNALS:
            signal.signal(sig, signal.SIG_IGN)
        raise KeyboardInterrupt

    for sig in shutdown.SIGNALS:
        signal.signal(sig, on_interrupt)
    worst = 0
    for i, (path, sc) in enumerate(runs):
        if len(runs) > 1:
            print(
                f"[{i + 1}/{len(runs)}] {sc.name} seed {sc.seed}, {len(sc.robot_ids)} robots → {path}", file=sys.stderr
            )
        lr = LocalRun(
            sc,
            path,
            listen=args.listen,
            progress=not args.quiet and sys.stderr.isatty(),
            view=bool(args.view),
            view_url=view_url,
            controller_path=controller_path(args.controller_path),
        )
        summary = lr.execute()
        line = _one_line(summary)
        print(line, file=sys.stderr if len(runs) > 1 else sys.stdout)
        if summary.get("failure"):
            print(f"swarmbed run: {summary['failure']}", file=sys.stderr)
            return 1
        if summary.get("interrupted"):
            print("swarmbed run: interrupted; everything stopped", file=sys.stderr)
            return 130
        if not summary.get("success", False):
            worst = max(worst, 0)  # an unsuccessful experiment is a result, not an error
    if len(runs) > 1:
        print(f"{len(runs)} runs in {out}; `swarmbed report {out}` compares them")
    return worst


def _one_line(summary: dict) -> str:
    rt = summary.get("realtime_factor")
    rt_text = f"{rt:.2f}x real time" if isinstance(rt, int | float) else "n/a"
    timing = summary.get("timing") or {}
    if summary.get("clock") == "realtime" and timing.get("ticks_on_time_frac") is not None:
        rt_text += f", {timing['ticks_on_time_frac']:.0%} of ticks on time"
        if timing.get("lag_dropped_s"):
            rt_text += f" (fell {timing['lag_dropped_s']:.1f} s behind the clock)"
    failed = summary.get("controller_failed") or []
    failed_text = f"controller failed: robots {', '.join(map(str, failed))}, " if failed else ""
    return (
        f"{summary.get('scenario')}: {'success' if summary.get('success') else 'no success'}, "
        f"{summary.get('ticks', 0)} ticks, {rt_text}, digest {str(summary.get('digest', ''))[:12]}, "
        f"{failed_text}→ {summary.get('run_dir')}"
    )
