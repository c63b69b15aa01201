"""The bus: every process's Zenoh session set-up, publishers, subscribers and liveliness.

This is the only module that spells Zenoh configuration and enums; the world server,
the radio, the agents, the recorder and the launcher call these helpers instead.

- `open_session(connect, secret)` opens a *client* session on a run's router with the
  process's user and password: no multicast scouting, no gossip, so a process talks
  to exactly the router it was given and nothing else on the network. It says clearly
  whether the router was unreachable or refused the password.
- `publisher(session, key)` is reliable with congestion control BLOCK by default: with
  DROP and express publishers a lockstep barrier lost frames at 10 agents (docs/architecture.md),
  with BLOCK it lost none. Pass `block=False` only for data that may be lost. It is not
  a Zenoh declared publisher (see `Publisher`): declare none anywhere else either, since
  a declared publisher makes the session drop puts on keys whose subscribers the ACL
  hides from it.
- `subscribe(session, key, callback)` hands `callback(key, payload_bytes)` plain values
  and logs (never propagates) an exception raised in it: callbacks run on Zenoh's own
  threads, where an exception would vanish or kill the subscription.
  `subscribe_msgs(session, key, schema, callback)` also decodes: `callback(key, message)`,
  a malformed sample dropped, logged and counted in one place for every process.
- `newest(session, key)` keeps only the newest sample of a key (a ring of one) for a
  thread that blocks in `recv()`: a control loop that falls behind flies on the newest
  frame instead of working through a backlog, and needs no other thread to hand it over.
- `one_runtime_thread()` puts the process's Zenoh I/O on one thread (agents: fewer
  thread hand-overs per control cycle).
- `alive(session, keys, who)` and `watch_alive(session, keys, callback)` are the
  liveliness tokens that tell who is up (`alive/world`, `alive/robot/K`, ...) and who
  disappeared (a killed process's token goes when its TCP link drops, a frozen one's
  when its lease of `LEASE_S` runs out).
"""

from __future__ import annotations

import json
import logging
import os
import socket
import time
from collections.abc import Callable
from typing import Any

import zenoh

from swarmbed.core.credentials import Secret
from swarmbed.core.wire import Keys, M, WireError, decode

log = logging.getLogger(__name__)

DEFAULT_ENDPOINT = "tcp/127.0.0.1:7447"
OPEN_TIMEOUT_S = 10.0  # how long open_session waits for a router that is not up yet
LINK_OPEN_TIMEOUT_MS = 3000  # a router that accepts TCP but stalls the handshake
LEASE_S = 10.0  # Zenoh's default lease, made explicit: the router drops a frozen (SIGSTOP) client after this

PRIORITIES = {
    "real_time": zenoh.Priority.REAL_TIME,
    "interactive_high": zenoh.Priority.INTERACTIVE_HIGH,
    "interactive_low": zenoh.Priority.INTERACTIVE_LOW,
    "data_high": zenoh.Priority.DATA_HIGH,
    "data": zenoh.Priority.DATA,
    "data_low": zenoh.Priority.DATA_LOW,
    "background": zenoh.Priority.BACKGROUND,
}

_log_initialised = False


class BusError(RuntimeError):
    """A session that cannot be opened: says which endpoint, which user, and what to check.

    `summary` is that message alone; `str()` adds Zenoh's own reason in brackets (for the
    logs), which names Zenoh's source files: a command-line user is shown the summary.
    """

    def __init__(self, summary: str, zenoh_reason: str = ""):
        super().__init__(f"{summary} [{zenoh_reason}]" if zenoh_reason else summary)
        self.summary = summary


def init_log() -> None:
    """Zenoh's own log at 'error' unless RUST_LOG says otherwise; once per process."""
    global _log_initialised
    if not _log_initialised:
        zenoh.init_log_from_env_or("error")
        _log_initialised = True


def no_scouting() -> dict[str, Any]:
    """The scouting section every swarmbed session uses: explicit endpoints only."""
    return {"multicast": {"enabled": False}, "gossip": {"enabled": False}}


def client_config_dict(connect: list[str], secret: Secret | None) -> dict[str, Any]:
    """The client configuration as plain data (what `client_config` loads)."""
    if not connect:
        raise BusError("no router endpoint given: pass --connect ENDPOINT, e.g. --connect " + DEFAULT_ENDPOINT)
    cfg: dict[str, Any] = {
        "mode": "client",
        # Fail fast inside Zenoh; open_session does the waiting, so that it can tell an
        # unreachable router from a refused password.
        "connect": {"endpoints": list(connect), "timeout_ms": 0, "exit_on_failure": True},
        "scouting": no_scouting(),
        "transport": {
            "unicast": {"open_timeout": LINK_OPEN_TIMEOUT_MS},
            "link": {"tx": {"lease": int(LEASE_S * 1000)}},
            # Zenoh puts messages over 3 kB (a crowd's sense frames) into shared memory by
            # default; through the router that saved nothing here and cost every agent 20 MB
            # of resident pool pages and 20 % more CPU (100 robots).
            "shared_memory": {"enabled": False},
        },
        "adminspace": {"enabled": False},
    }
    if secret is not None:
        cfg["transport"]["auth"] = {"usrpwd": {"user": secret.user, "password": secret.password}}
    return cfg


def client_config(connect: list[str], secret: Secret | None) -> zenoh.Config:
    return zenoh.Config.from_json5(json.dumps(client_config_dict(connect, secret)))


def _tcp_address(endpoint: str) -> tuple[str, int] | None:
    """(host, port) of a TCP-based endpoint such as 'tcp/127.0.0.1:7447' or 'tls/[::1]:7447#...'; None otherwise."""
    proto, _, rest = endpoint.partition("/")
    if proto not in ("tcp", "tls", "ws"):
        return None
    addr = rest.split("?")[0].split("#")[0]
    host, _, port = addr.rpartition(":")
    try:
        return host.strip("[]"), int(port)
    except ValueError:
        return None


def reachable(endpoint: str) -> bool | None:
    """Whether something accepts TCP connections at the endpoint (None: cannot tell for this protocol)."""
    addr = _tcp_address(endpoint)
    if addr is None:
        return None
    try:
        with socket.create_connection(addr, timeout=1.0):
            return True
    except OSError:
        return False


# Every Zenoh runtime (tx, rx, accept, net) handed over to one "app" worker thread.
ONE_THREAD_RUNTIME = (
    "(rx: (handover: app), tx: (handover: app), acc: (handover: app), net: (handover: app), app: (worker_threads: 1))"
)


def one_runtime_thread() -> None:
    """Run this process's Zenoh I/O on one thread instead of five; call before the first session.

    An agent's frame, packets and command then go in and out on one thread with no
    hand-over between Zenoh's rx, tx and app threads; at 20 robots its Zenoh threads spent
    about half the CPU. Only for a process whose subscriber callbacks never put: a
    callback runs on that same thread, and a put that blocks there (congestion control
    BLOCK) would wait for the tx task it holds up. ZENOH_RUNTIME in the environment wins.
    """
    os.environ.setdefault("ZENOH_RUNTIME", ONE_THREAD_RUNTIME)


def open_session(connect: list[str], secret: Secret | None, *, timeout_s: float = OPEN_TIMEOUT_S) -> zenoh.Session:
    """A client session on the run's router.

    Waits up to `timeout_s` for a router that is not listening yet (containers start in
    any order), but gives up as soon as a router that is listening refuses the user: no
    amount of waiting fixes a wrong password. A refusal is a failed attempt with a router
    listening both before and after it. An attempt that failed because the router was not
    up yet, with the router up by the time it is asked, is retried after the usual wait:
    that was a router starting, not refusing.
    """
    init_log()
    config = client_config(connect, secret)
    who = f"user {secret.user!r}" if secret else "no user"
    deadline = time.monotonic() + timeout_s
    delay_s = 0.05
    listening_before: set[str] = set()  # endpoints up after the last failed attempt, so before this one
    while True:
        try:
            return zenoh.open(config)
        except zenoh.ZError as exc:
            up = {ep for ep in connect if reachable(ep)}
            listening = [ep for ep in connect if ep in up and ep in listening_before]
            listening_before = up  # a router that came up during this attempt gets another
            if listening:
                raise BusError(
                    f"the router at {', '.join(listening)} refused {who}: wrong password or unknown user "
                    f"(use the secret file of this run, OUT/secrets/<user>.json; the router's credentials "
                    f"are that run's OUT/credentials.json)",
                    str(exc),
                ) from None
            if time.monotonic() + delay_s > deadline:
                raise BusError(
                    f"no Zenoh router reachable at {', '.join(connect)} after {timeout_s:g} s ({who}): "
                    f"is `swarmbed router` running and listening there?",
                    str(exc),
                ) from None
            time.sleep(delay_s)  # process shell, not core: waiting for a router to come up
            delay_s = min(delay_s * 2, 0.5)


class Publisher:
    """Puts on one key with fixed options: what `publisher()` returns (`put(payload)`, `undeclare()`).

    Not a Zenoh declared publisher, on purpose. A declared publisher filters on the
    writer's side: it asks the router who subscribes and drops its puts while it knows of
    nobody. The router's ACL does not tell a robot about other users' subscriptions (the
    world's `robot/*/cmd`, the recorder's `**`: none of a robot's business), so a declared
    publisher in a robot would drop everything. This one puts through the session on a
    declared key expression (a numeric id on the wire, as a declared publisher would use)
    and lets the router route and filter. Reliability is Zenoh's default, reliable.
    """

    def __init__(self, session: zenoh.Session, key: str, options: dict[str, Any]):
        self.key = key
        self._session = session
        self._keyexpr = session.declare_keyexpr(key)
        self._options = options

    def put(self, payload: bytes) -> None:
        self._session.put(self._keyexpr, payload, **self._options)

    def undeclare(self) -> None:
        if not self._session.is_closed():
            self._session.undeclare(self._keyexpr)


def publisher(
    session: zenoh.Session,
    key: str,
    *,
    block: bool = True,
    express: bool = False,
    priority: str | None = None,
) -> Publisher:
    """A reliable publisher on `key`.

    block: congestion control BLOCK (default; never loses a message, slows the sender
        instead) or DROP (may lose messages under load; for data nobody waits on).
    express: send at once instead of batching (lower latency, more packets).
    priority: one of PRIORITIES ('real_time' ... 'background'); None: Zenoh's default 'data'.
    """
    if priority is not None and priority not in PRIORITIES:
        raise ValueError(f"priority {priority!r}: expected one of {', '.join(PRIORITIES)}")
    options: dict[str, Any] = {
        "congestion_control": zenoh.CongestionControl.BLOCK if block else zenoh.CongestionControl.DROP,
        "express": express,
    }
    if priority is not None:
        options["priority"] = PRIORITIES[priority]
    return Publisher(session, key, options)


def subscribe(
    session: zenoh.Session, key: str, callback: Callable[[str, bytes], None], *, direct: bool = False
) -> zenoh.Subscriber[None]:
    """A subscriber calling `callback(key, payload)` on Zenoh's thread; exceptions are logged, not raised.

    `direct`: on Zenoh's network thread itself, not on a Python thread of its own per
    subscriber (a pack's 2K subscribers would be 2K threads and a hand-over per frame);
    only for a callback that files the sample and returns, and never puts.
    """

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            callback(str(sample.key_expr), sample.payload.to_bytes())
        except Exception:
            log.exception("subscriber callback on %s failed", key)

    return session.declare_subscriber(key, zenoh.handlers.Callback(on_sample, indirect=False) if direct else on_sample)


def subscribe_msgs(
    session: zenoh.Session,
    key: str,
    schema: type[M],
    callback: Callable[[str, M], None],
    *,
    on_malformed: Callable[[], None] | None = None,
    direct: bool = False,
) -> zenoh.Subscriber[None]:
    """A subscriber calling `callback(key, message)` with each sample decoded as `schema` (a wire type).

    A sample that does not decode (`wire.WireError` from the body, or from the callback
    while it reads the key) is dropped with one warning and `on_malformed()` (to count it);
    it never reaches the callback and never ends the subscription (docs/architecture.md). Any
    `WireError` the callback raises counts so: a callback that decodes or parses more of the
    sample (the key's robot id) is judging the same sample; one that encodes must not let it out.

    The callback runs on the Python thread zenoh-python hands each sample to, not on
    Zenoh's network thread (`indirect=False`): tried (one wake-up less per
    message), it measured no better (lockstep, 10 and 20 robots, 4 alternating runs
    each: 2658 against 2309 µs per robot-tick in all), the network thread then waiting
    for the GIL.
    """
    what = schema.__name__

    def on_payload(k: str, payload: bytes) -> None:
        try:
            callback(k, decode(payload, schema))
        except WireError as exc:
            log.warning("dropped a malformed %s on %s: %s", what, k, exc)
            if on_malformed is not None:
                on_malformed()

    return subscribe(session, key, on_payload, direct=direct)


class Newest:
    """A subscription that keeps only the newest sample of its key: what `newest()` returns."""

    def __init__(self, session: zenoh.Session, key: str):
        self.key = key
        self._sub = session.declare_subscriber(key, zenoh.handlers.RingChannel(1))
        self._handler = self._sub.handler  # recv on the handler: the subscriber itself is borrowed while blocked

    def recv(self) -> bytes | None:
        """The newest payload, waiting for one if there is none; None once undeclared."""
        try:
            return self._handler.recv().payload.to_bytes()
        except zenoh.ZError:  # "channel is empty and closed": undeclared
            return None

    def undeclare(self) -> None:
        """Stop the subscription; a thread blocked in `recv()` gets None."""
        self._sub.undeclare()


def newest(session: zenoh.Session, key: str) -> Newest:
    """Subscribe to `key` keeping only its newest sample, for one thread that blocks in `recv()`.

    The wake-up of that thread is the only hand-over: no callback thread and no event-loop
    hop in between (an agent spent 30 % less CPU per control cycle than when each
    frame went through a callback thread into its asyncio loop).
    """
    return Newest(session, key)


def alive(session: zenoh.Session, keys: Keys, who: str) -> zenoh.LivelinessToken:
    """Declare this process alive as `who` ('world', 'radio', 'recorder', 'robot/K', ...) until the token is dropped."""
    return session.liveliness().declare_token(keys.alive(who))


def who_of(keys: Keys, key: str) -> str:
    """'robot/3' of 'swarmbed/<run>/alive/robot/3'."""
    prefix = keys.alive("")
    if not key.startswith(prefix):
        raise ValueError(f"{key!r} is not a liveliness key of run {keys.run!r} (expected {prefix}...)")
    return key[len(prefix) :]


def watch_alive(session: zenoh.Session, keys: Keys, callback: Callable[[str, bool], None]) -> zenoh.Subscriber[None]:
    """Call `callback(who, is_alive)` for every process that is up now (history) and every later change."""

    def on_sample(sample: zenoh.Sample) -> None:
        try:
            callback(who_of(keys, str(sample.key_expr)), sample.kind == zenoh.SampleKind.PUT)
        except Exception:
            log.exception("liveliness callback failed")

    return session.liveliness().declare_subscriber(keys.alive("**"), on_sample, history=True)
