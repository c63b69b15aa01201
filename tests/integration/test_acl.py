"""The router's authentication and access-control list, with real sessions on loopback.

Every "receives nothing" check has a positive control: the forbidden message is sent
first and an allowed one after it on the same path, and the test waits for the allowed
one; Zenoh keeps the order of one publisher's messages, so once the allowed message is
in, the forbidden one would have been too.
"""

from __future__ import annotations

import statistics
import threading
import time

import pytest

from swarmbed.core import bus, credentials, wire
from swarmbed.core.scenario import load
from swarmbed.core.wire import Keys
from swarmbed.tools import router as router_mod

ROBOT, OTHER = 1, 0  # the minimal scenario's explorer and base


def test_wrong_password_is_refused_and_says_who_and_where(router, open_as):
    endpoint, _run, _rd = router
    t0 = time.perf_counter()
    with pytest.raises(bus.BusError) as err:
        open_as(f"robot-{ROBOT}", endpoint, password="not-the-password")
    assert time.perf_counter() - t0 < 5.0, "a refused password must fail fast, not wait for the open timeout"
    assert "refused" in str(err.value) and f"robot-{ROBOT}" in str(err.value) and endpoint in str(err.value)
    open_as(f"robot-{ROBOT}", endpoint)  # positive control: the right password gets in


def test_unknown_user_is_refused(router, open_as, run_dir):
    endpoint, _run, _rd = router
    with pytest.raises(bus.BusError, match="refused"):
        bus.open_session([endpoint], bus.Secret("robot-99", "whatever"), timeout_s=1.0)


def test_unreachable_router_is_named(unused_endpoint):
    ep = unused_endpoint
    with pytest.raises(bus.BusError, match="no Zenoh router reachable at " + ep):
        bus.open_session([ep], bus.Secret("world", "x"), timeout_s=0.3)


def test_robot_receives_only_its_own_inbound_keys(router, open_as, inbox_factory, warm_up):
    endpoint, run, _rd = router
    keys = Keys(run)
    world, radio = open_as("world", endpoint), open_as("radio", endpoint)
    robot = open_as(f"robot-{ROBOT}", endpoint)
    inbox = inbox_factory()
    # It asks for everything: the router must still give it only its own keys.
    _subs = [bus.subscribe(robot, k, inbox) for k in (keys.all, keys.sense(ROBOT), keys.rx(ROBOT), keys.clock)]

    assert warm_up(lambda: world.put(keys.sense(ROBOT), b"s"), inbox, keys.sense(ROBOT))
    assert warm_up(lambda: radio.put(keys.rx(ROBOT), b"r"), inbox, keys.rx(ROBOT))
    assert warm_up(lambda: world.put(keys.clock, b"c"), inbox, keys.clock)
    inbox.clear()

    world.put(keys.truth, b"forbidden")
    world.put(keys.sense(OTHER), b"forbidden")
    world.put(keys.events, b"forbidden")
    radio.put(keys.rx(OTHER), b"forbidden")
    radio.put(keys.radio_tick, b"forbidden")
    world.put(keys.sense(ROBOT), b"marker")
    radio.put(keys.rx(ROBOT), b"marker")
    assert inbox.wait_for(lambda ib: ib.payloads(keys.sense(ROBOT)) and ib.payloads(keys.rx(ROBOT)))
    # (warm-up messages still in flight may arrive after the clear: judge by payload)
    assert [k for k, p in inbox.samples if p == b"forbidden"] == []


def test_robot_cannot_subscribe_to_another_robots_topics(router, open_as, inbox_factory, warm_up):
    endpoint, run, _rd = router
    keys = Keys(run)
    world, radio = open_as("world", endpoint), open_as("radio", endpoint)
    robot, other = open_as(f"robot-{ROBOT}", endpoint), open_as(f"robot-{OTHER}", endpoint)
    spy = inbox_factory()
    _spies = [
        bus.subscribe(robot, k, spy)
        for k in (keys.sense(OTHER), keys.rx(OTHER), keys.telemetry(OTHER), keys.cmd(OTHER), keys.truth)
    ]
    control = inbox_factory()
    _controls = [bus.subscribe(other, k, control) for k in (keys.sense(OTHER), keys.rx(OTHER))]
    # the other robot does get them, so they are flowing through the router
    assert warm_up(lambda: world.put(keys.sense(OTHER), b"s"), control, keys.sense(OTHER))
    assert warm_up(lambda: radio.put(keys.rx(OTHER), b"r"), control, keys.rx(OTHER))
    other.put(keys.telemetry(OTHER), b"t")
    other.put(keys.cmd(OTHER), b"c")
    world.put(keys.truth, b"t")
    control.clear()
    world.put(keys.sense(OTHER), b"marker")
    radio.put(keys.rx(OTHER), b"marker")
    assert control.wait_for(lambda ib: len(ib.keys()) == 2)
    assert spy.samples == []


def test_robot_publishes_only_on_its_own_outbound_keys(router, open_as, inbox_factory, warm_up):
    endpoint, run, _rd = router
    keys = Keys(run)
    world, radio, recorder = open_as("world", endpoint), open_as("radio", endpoint), open_as("recorder", endpoint)
    robot = open_as(f"robot-{ROBOT}", endpoint)
    at_world, at_radio, at_recorder = inbox_factory(), inbox_factory(), inbox_factory()
    _subs = [
        bus.subscribe(world, keys.cmd("*"), at_world),
        bus.subscribe(radio, keys.tx("*"), at_radio),
        bus.subscribe(recorder, keys.all, at_recorder),
    ]
    own_tx = wire.encode(wire.Tx(tick=1, medium=wire.Medium.RADIO, dest=wire.BROADCAST, payload=b"hello"))
    # declared publishers, as the agent process uses them
    cmd, tx, telemetry = (bus.publisher(robot, k) for k in (keys.cmd(ROBOT), keys.tx(ROBOT), keys.telemetry(ROBOT)))
    assert warm_up(lambda: cmd.put(b"own"), at_world, keys.cmd(ROBOT))
    assert warm_up(lambda: tx.put(own_tx), at_radio, keys.tx(ROBOT))
    assert warm_up(lambda: telemetry.put(b"own"), at_recorder, keys.telemetry(ROBOT))
    for ib in (at_world, at_radio, at_recorder):
        ib.clear()

    forged_cmd = bus.publisher(robot, keys.cmd(OTHER))
    forged_cmd.put(b"forged")
    for forged in (
        keys.cmd(OTHER),
        keys.tx(OTHER),
        keys.telemetry(OTHER),
        keys.sense(OTHER),
        keys.clock,
        keys.truth,
        keys.events,
        keys.control,
        keys.radio_tick,
        keys.rx(OTHER),
    ):
        robot.put(forged, own_tx)
    cmd.put(b"marker")
    tx.put(own_tx)
    telemetry.put(b"marker")
    assert at_world.wait_key(keys.cmd(ROBOT)) and at_radio.wait_key(keys.tx(ROBOT))
    assert at_recorder.wait_for(lambda ib: {keys.cmd(ROBOT), keys.tx(ROBOT), keys.telemetry(ROBOT)} <= ib.keys())
    assert at_world.keys() == {keys.cmd(ROBOT)}
    assert at_radio.keys() == {keys.tx(ROBOT)}
    assert at_recorder.keys() == {keys.cmd(ROBOT), keys.tx(ROBOT), keys.telemetry(ROBOT)}, at_recorder.keys()


def test_low_pass_filter_drops_an_oversized_tx_at_the_router(router, open_as, inbox_factory, warm_up):
    endpoint, run, rd = router
    keys = Keys(run)
    radio, robot = open_as("radio", endpoint), open_as(f"robot-{ROBOT}", endpoint)
    inbox = inbox_factory()
    _sub = bus.subscribe(radio, keys.tx("*"), inbox)
    max_payload = load(rd.scenario).radio.max_payload_bytes

    def tx(n: int, tick: int) -> bytes:
        return wire.encode(wire.Tx(tick=tick, medium=wire.Medium.IR, dest=OTHER, payload=bytes(n)))

    limit = router_mod.tx_size_limit_bytes(max_payload)
    assert len(tx(max_payload, 2**40)) <= limit < len(tx(max_payload + 64, 1))
    assert warm_up(lambda: robot.put(keys.tx(ROBOT), tx(max_payload, 1)), inbox, keys.tx(ROBOT))
    inbox.clear()
    robot.put(keys.tx(ROBOT), tx(max_payload + 64, 2))  # too big: dropped by the router
    robot.put(keys.tx(ROBOT), tx(max_payload, 3))  # the largest legal packet still passes
    assert inbox.wait_key(keys.tx(ROBOT))
    ticks = [wire.decode(p, wire.Tx).tick for p in inbox.payloads(keys.tx(ROBOT))]
    assert 3 in ticks and 2 not in ticks  # (tick 1: a warm-up still in flight)


def test_servers_receive_what_they_need(router, open_as, inbox_factory, warm_up):
    endpoint, run, _rd = router
    keys = Keys(run)
    world, radio, control = open_as("world", endpoint), open_as("radio", endpoint), open_as("control", endpoint)
    robots = {k: open_as(f"robot-{k}", endpoint) for k in (OTHER, ROBOT)}
    at_world, at_radio, at_control = inbox_factory(), inbox_factory(), inbox_factory()
    _subs = [bus.subscribe(world, k, at_world) for k in (keys.cmd("*"), keys.radio_tick, keys.control)]
    _subs += [
        bus.subscribe(radio, k, at_radio)
        for k in (keys.tx("*"), keys.truth, keys.clock, keys.control, keys.barrier, keys.cmd("*"))
    ]
    _subs += [bus.subscribe(control, k, at_control) for k in (keys.events, keys.clock, keys.control)]
    tx = wire.encode(wire.Tx(tick=1, medium=wire.Medium.RADIO, dest=wire.BROADCAST, payload=b"x"))
    pubs = []

    def via(session, key, payload):
        pubs.append(bus.publisher(session, key))  # declared publishers, as the processes use them
        return lambda p=pubs[-1]: p.put(payload)

    for k, session in robots.items():
        assert warm_up(via(session, keys.cmd(k), b"c"), at_world, keys.cmd(k))
        assert warm_up(via(session, keys.tx(k), tx), at_radio, keys.tx(k))
        assert warm_up(via(session, keys.cmd(k), b"c"), at_radio, keys.cmd(k))
    assert warm_up(via(radio, keys.radio_tick, b"t"), at_world, keys.radio_tick)
    assert warm_up(via(control, keys.control, b"stop"), at_world, keys.control)
    assert warm_up(via(control, keys.control, b"stop"), at_radio, keys.control)
    assert warm_up(via(world, keys.truth, b"t"), at_radio, keys.truth)
    assert warm_up(via(world, keys.barrier, b"b"), at_radio, keys.barrier)
    assert warm_up(via(world, keys.clock, b"c"), at_radio, keys.clock)
    assert warm_up(via(world, keys.clock, b"c"), at_control, keys.clock)
    assert warm_up(via(radio, keys.events, b"e"), at_control, keys.events)
    fault = open_as("control", endpoint)  # `swarmbed fault` orders the launcher (both user control)
    assert warm_up(via(fault, keys.control, b"kill"), at_control, keys.control)


def test_recorder_receives_everything(router, open_as, inbox_factory, warm_up):
    endpoint, run, _rd = router
    keys = Keys(run)
    world, radio, control = open_as("world", endpoint), open_as("radio", endpoint), open_as("control", endpoint)
    robot = open_as(f"robot-{ROBOT}", endpoint)
    everything = inbox_factory()
    _sub = bus.subscribe(open_as("recorder", endpoint), keys.all, everything)
    sends = [
        (world, keys.clock),
        (world, keys.truth),
        (world, keys.events),
        (world, keys.sense(ROBOT)),
        (world, keys.sense(OTHER)),
        (world, keys.barrier),
        (radio, keys.rx(ROBOT)),
        (radio, keys.radio_tick),
        (radio, keys.events),
        (robot, keys.cmd(ROBOT)),
        (robot, keys.tx(ROBOT)),
        (robot, keys.telemetry(ROBOT)),
        (control, keys.control),
    ]
    pubs = [bus.publisher(session, key) for session, key in sends]
    for pub, (_session, key) in zip(pubs, sends, strict=True):
        assert warm_up(lambda p=pub: p.put(b"x"), everything, key), key


def test_liveliness_servers_see_robots_robots_cannot_forge_tokens(router, open_as):
    endpoint, run, _rd = router
    keys = Keys(run)
    seen: dict[str, bool] = {}
    changed = threading.Condition()

    def on_alive(who: str, is_alive: bool) -> None:
        with changed:
            seen[who] = is_alive
            changed.notify_all()

    world = open_as("world", endpoint)
    robot = open_as(f"robot-{ROBOT}", endpoint)
    _forged = robot.liveliness().declare_token(keys.alive(f"robot/{OTHER}"))
    _forged_world = robot.liveliness().declare_token(keys.alive("world"))
    own = bus.alive(robot, keys, f"robot/{ROBOT}")
    _watch = bus.watch_alive(world, keys, on_alive)  # after the tokens: they arrive as history
    with changed:
        assert changed.wait_for(lambda: seen.get(f"robot/{ROBOT}") and seen.get("router"), timeout=10), seen
    own.undeclare()
    with changed:
        assert changed.wait_for(lambda: seen.get(f"robot/{ROBOT}") is False, timeout=10), seen
    assert f"robot/{OTHER}" not in seen and "world" not in seen, seen


def test_measure_session_open_and_put_to_callback_latency(router, open_as):
    """The numbers of the report: session open time and one-way put->callback latency via the router."""
    endpoint, run, rd = router
    keys = Keys(run)
    opens = []
    for _ in range(10):
        secret = credentials.load_secret(rd.secret(f"robot-{ROBOT}"))
        t0 = time.perf_counter()
        s = bus.open_session([endpoint], secret)
        opens.append(time.perf_counter() - t0)
        s.close()

    world, robot = open_as("world", endpoint), open_as(f"robot-{ROBOT}", endpoint)
    arrived = threading.Event()
    stamps: list[float] = []

    def on_cmd(_key: str, _payload: bytes) -> None:
        stamps.append(time.perf_counter())
        arrived.set()

    _sub = bus.subscribe(world, keys.cmd(ROBOT), on_cmd)
    deadline = time.monotonic() + 10
    while not arrived.wait(0.05):  # warm-up: until the subscription has reached the robot's session
        robot.put(keys.cmd(ROBOT), b"w")
        assert time.monotonic() < deadline, "the world never received the robot's cmd"
    payload = bytes(48)  # about one encoded Cmd
    print(f"\nsession open: median {statistics.median(opens) * 1e3:.2f} ms, max {max(opens) * 1e3:.2f} ms (n=10)")
    p50s = {}
    for express in (False, True):
        pub = bus.publisher(robot, keys.cmd(ROBOT), express=express)
        lat = []
        for _ in range(500):
            arrived.clear()
            t0 = time.perf_counter()
            pub.put(payload)
            assert arrived.wait(2.0), "a put was lost"
            lat.append(stamps[-1] - t0)
        lat.sort()
        p50s[express] = p50 = statistics.median(lat)
        print(
            f"put->callback via router (BLOCK, express={express}, 48 B): p50 {p50 * 1e6:.0f} us, "
            f"p99 {lat[int(0.99 * len(lat))] * 1e6:.0f} us, max {lat[-1] * 1e6:.0f} us (n={len(lat)})"
        )
        pub.undeclare()
    p50 = max(p50s.values())
    assert statistics.median(opens) < 0.5
    assert p50 < 0.02, "put->callback on loopback should be well under a 20 ms tick"


def test_config_out_runs_as_is_and_enforces_the_same_acl(start_router, run_dir, open_as, inbox_factory, warm_up):
    """`--config-out` is what `zenohd -c FILE` would run: load it with Zenoh's own file loader and check the ACL."""
    import zenoh

    path = run_dir.path / "zenoh-router.json5"
    r = start_router(extra=["--config-out", str(path)])
    assert r.stop() == 0  # free the port for the same config
    assert path.stat().st_mode & 0o077 == 0, "the config holds the router password: it must be private"
    standalone = zenoh.open(zenoh.Config.from_file(str(path)))
    try:
        keys = Keys(run_dir.run)
        world, robot = open_as("world", r.endpoint), open_as(f"robot-{ROBOT}", r.endpoint)
        with pytest.raises(bus.BusError, match="refused"):
            open_as("world", r.endpoint, password="wrong")
        inbox = inbox_factory()
        _subs = [bus.subscribe(robot, k, inbox) for k in (keys.all, keys.sense(ROBOT))]
        assert warm_up(lambda: world.put(keys.sense(ROBOT), b"s"), inbox, keys.sense(ROBOT))
        inbox.clear()
        world.put(keys.truth, b"forbidden")
        world.put(keys.sense(ROBOT), b"marker")
        assert inbox.wait_key(keys.sense(ROBOT))
        assert inbox.keys() == {keys.sense(ROBOT)}
    finally:
        standalone.close()


def test_viewer_reads_the_view_and_cannot_write(router, open_as, inbox_factory, warm_up):
    endpoint, run, _rd = router
    keys = Keys(run)
    world, robot, viewer = open_as("world", endpoint), open_as(f"robot-{ROBOT}", endpoint), open_as("viewer", endpoint)
    seen, at_world = inbox_factory(), inbox_factory()
    _subs = [bus.subscribe(viewer, k, seen) for k in (keys.all, keys.truth, keys.events, keys.telemetry("*"))]
    _subs += [bus.subscribe(world, k, at_world) for k in (keys.cmd("*"), keys.control)]
    assert warm_up(lambda: world.put(keys.truth, b"t"), seen, keys.truth)
    assert warm_up(lambda: robot.put(keys.telemetry(ROBOT), b"t"), seen, keys.telemetry(ROBOT))
    assert warm_up(lambda: robot.put(keys.cmd(ROBOT), b"c"), at_world, keys.cmd(ROBOT))
    seen.clear()
    at_world.clear()
    world.put(keys.sense(ROBOT), b"forbidden")
    forger = open_as("viewer", endpoint)  # another session: a session's own puts reach its own subscribers
    forger.put(keys.control, b"forged")
    forger.put(keys.cmd(ROBOT), b"forged")
    world.put(keys.truth, b"marker")
    robot.put(keys.cmd(ROBOT), b"marker")
    assert seen.wait_key(keys.truth) and at_world.wait_key(keys.cmd(ROBOT))
    assert [k for k, p in seen.samples if p in (b"forbidden", b"forged")] == []
    assert b"forged" not in at_world.payloads(keys.cmd(ROBOT)) and keys.control not in at_world.keys()


def test_open_session_waits_for_a_router_that_starts_later(start_router, run_dir, unused_endpoint):
    """Containers start in any order: a client started before its router connects once the router is up."""
    result: dict[str, object] = {}

    def connect() -> None:
        try:
            secret = credentials.load_secret(run_dir.secret("world"))
            result["session"] = bus.open_session([unused_endpoint], secret, timeout_s=30)
        except Exception as exc:  # reported below
            result["error"] = exc

    t = threading.Thread(target=connect)
    t.start()
    t.join(0.5)
    assert t.is_alive(), f"open_session returned with no router listening: {result}"
    start_router(port=int(unused_endpoint.rsplit(":", 1)[1]))
    t.join(35)
    assert not t.is_alive() and "error" not in result, result
    result["session"].close()


def test_an_attempt_that_fails_as_the_router_comes_up_is_not_a_refusal(router, run_dir, monkeypatch):
    """The race CI hit: the attempt fails with no router, the router is listening by the check.

    The first attempt is made to fail as it would have with no router yet; the router is
    listening when open_session looks. That is a router starting, and the next attempt
    (the real one) gets in.
    """
    endpoint, _run, _rd = router
    real_open, attempts = bus.zenoh.open, []

    def open_failing_first(config):
        attempts.append(config)
        if len(attempts) == 1:
            raise bus.zenoh.ZError("Unable to connect to any of [tcp/...]")
        return real_open(config)

    monkeypatch.setattr(bus.zenoh, "open", open_failing_first)
    session = bus.open_session([endpoint], credentials.load_secret(run_dir.secret("world")), timeout_s=5.0)
    session.close()
    assert len(attempts) == 2
