"""Two routers of one run meshed on loopback (the multi-host zones' layout on one machine).

Router A (index 0) has the world server and robot 0; router B (index 1, `--connect` A)
has robot 1 and the recorder. Sense and cmd cross the mesh both ways, and the ACL
still holds for the robot on B: each router applies it to its own clients.
"""

from __future__ import annotations

import json
import threading

import pytest
import zenoh

from swarmbed.core import bus, credentials, wire
from swarmbed.core.wire import Keys
from swarmbed.tools import router as router_mod

NEAR, FAR = 0, 1  # robot 0 on router A with the world, robot 1 on router B


@pytest.fixture
def mesh(start_router, run_dir):
    a = start_router()
    b = start_router(connect=[a.endpoint])  # index defaults to 1: one --connect
    return a.endpoint, b.endpoint, Keys(run_dir.run)


def test_sense_and_cmd_cross_the_mesh(mesh, open_as, inbox_factory, warm_up):
    a, b, keys = mesh
    world = open_as("world", a)
    near, far = open_as(f"robot-{NEAR}", a), open_as(f"robot-{FAR}", b)
    at_world, at_near, at_far = inbox_factory(), inbox_factory(), inbox_factory()
    _subs = [
        bus.subscribe(world, keys.cmd("*"), at_world),
        bus.subscribe(near, keys.sense(NEAR), at_near),
        bus.subscribe(far, keys.sense(FAR), at_far),
    ]
    sense = {k: bus.publisher(world, keys.sense(k)) for k in (NEAR, FAR)}
    cmd = {NEAR: bus.publisher(near, keys.cmd(NEAR)), FAR: bus.publisher(far, keys.cmd(FAR))}
    assert warm_up(lambda: sense[FAR].put(b"s"), at_far, keys.sense(FAR)), "world (A) -> robot on B"
    assert warm_up(lambda: sense[NEAR].put(b"s"), at_near, keys.sense(NEAR))
    assert warm_up(lambda: cmd[FAR].put(b"c"), at_world, keys.cmd(FAR)), "robot on B -> world (A)"
    assert warm_up(lambda: cmd[NEAR].put(b"c"), at_world, keys.cmd(NEAR))

    # and in order, without loss, over the router-to-router link
    at_world.clear()
    for i in range(200):
        cmd[FAR].put(i.to_bytes(2, "little"))
    assert at_world.wait_for(lambda ib: len(ib.payloads(keys.cmd(FAR))) == 200, timeout_s=10)
    assert [int.from_bytes(p, "little") for p in at_world.payloads(keys.cmd(FAR))] == list(range(200))


def test_acl_holds_across_the_mesh(mesh, open_as, inbox_factory, warm_up):
    a, b, keys = mesh
    world, radio = open_as("world", a), open_as("radio", a)
    near, far = open_as(f"robot-{NEAR}", a), open_as(f"robot-{FAR}", b)
    # a second session of the far robot listens, so that its own puts (delivered inside
    # the publishing session) do not count as received
    far_ears = open_as(f"robot-{FAR}", b)
    at_world, at_far, at_near = inbox_factory(), inbox_factory(), inbox_factory()
    _subs = [bus.subscribe(world, keys.cmd("*"), at_world), bus.subscribe(near, keys.sense(NEAR), at_near)]
    _subs += [bus.subscribe(far_ears, k, at_far) for k in (keys.all, keys.sense(FAR), keys.sense(NEAR), keys.truth)]

    assert warm_up(lambda: world.put(keys.sense(FAR), b"s"), at_far, keys.sense(FAR))
    assert warm_up(lambda: world.put(keys.sense(NEAR), b"s"), at_near, keys.sense(NEAR))  # flows on A
    assert warm_up(lambda: far.put(keys.cmd(FAR), b"c"), at_world, keys.cmd(FAR))
    at_far.clear()
    at_world.clear()

    world.put(keys.truth, b"forbidden")
    world.put(keys.sense(NEAR), b"forbidden")
    radio.put(keys.rx(NEAR), b"forbidden")
    far.put(keys.cmd(NEAR), b"forged")
    far.put(keys.clock, b"forged")
    world.put(keys.sense(FAR), b"marker")
    far.put(keys.cmd(FAR), b"marker")
    assert at_far.wait_key(keys.sense(FAR)) and at_world.wait_key(keys.cmd(FAR))
    assert [k for k, p in at_far.samples if p == b"forbidden"] == [] and at_far.keys() == {keys.sense(FAR)}
    assert [k for k, p in at_world.samples if p == b"forged"] == [] and at_world.keys() == {keys.cmd(FAR)}


def test_recorder_on_the_far_router_hears_the_near_side(mesh, open_as, inbox_factory, warm_up):
    a, b, keys = mesh
    world, near = open_as("world", a), open_as(f"robot-{NEAR}", a)
    everything = inbox_factory()
    _sub = bus.subscribe(open_as("recorder", b), keys.all, everything)
    for session, key in (
        (world, keys.truth),
        (world, keys.clock),
        (near, keys.telemetry(NEAR)),
        (near, keys.cmd(NEAR)),
    ):
        assert warm_up(lambda s=session, k=key: s.put(k, b"x"), everything, key), key


def test_liveliness_crosses_the_mesh(mesh, open_as):
    a, b, keys = mesh
    seen: dict[str, bool] = {}
    changed = threading.Condition()

    def on_alive(who: str, is_alive: bool) -> None:
        with changed:
            seen[who] = is_alive
            changed.notify_all()

    far = open_as(f"robot-{FAR}", b)
    token = bus.alive(far, keys, f"robot/{FAR}")
    _watch = bus.watch_alive(open_as("world", a), keys, on_alive)
    with changed:
        assert changed.wait_for(
            lambda: seen.get(f"robot/{FAR}") and seen.get("router") and seen.get("router-1"), timeout=10
        ), seen
    token.undeclare()
    with changed:
        assert changed.wait_for(lambda: seen.get(f"robot/{FAR}") is False, timeout=10), seen


def test_a_client_cannot_pose_as_the_peer_router(mesh, run_dir, open_as, inbox_factory, warm_up):
    """The far router trusts router A by its Zenoh id; a robot claiming that id is refused while A is connected."""
    a, b, keys = mesh
    creds = credentials.load(run_dir.credentials)
    far = open_as(f"robot-{FAR}", b)
    at_far = inbox_factory()
    _sub = bus.subscribe(far, keys.sense(FAR), at_far)
    world = open_as("world", a)
    assert warm_up(lambda: world.put(keys.sense(FAR), b"s"), at_far, keys.sense(FAR))  # A is connected to B

    cfg = bus.client_config_dict([b], credentials.load_secret(run_dir.secret(f"robot-{NEAR}")))
    cfg["id"] = router_mod.router_zid(creds["router"], run_dir.run, 0)
    with pytest.raises(zenoh.ZError):
        zenoh.open(zenoh.Config.from_json5(json.dumps(cfg))).close()
    # the mesh is unharmed
    at_far.clear()
    assert warm_up(lambda: world.put(keys.sense(FAR), b"again"), at_far, keys.sense(FAR))


def test_tx_size_filter_applies_on_the_far_router(mesh, run_dir, open_as, inbox_factory, warm_up):
    a, b, keys = mesh
    radio, far = open_as("radio", a), open_as(f"robot-{FAR}", b)
    inbox = inbox_factory()
    _sub = bus.subscribe(radio, keys.tx("*"), inbox)

    def tx(n: int, tick: int) -> bytes:
        return wire.encode(wire.Tx(tick=tick, medium=wire.Medium.RADIO, dest=wire.BROADCAST, payload=bytes(n)))

    assert warm_up(lambda: far.put(keys.tx(FAR), tx(10, 1)), inbox, keys.tx(FAR))
    inbox.clear()
    far.put(keys.tx(FAR), tx(200, 2))
    far.put(keys.tx(FAR), tx(10, 3))
    assert inbox.wait_key(keys.tx(FAR))
    ticks = [wire.decode(p, wire.Tx).tick for p in inbox.payloads(keys.tx(FAR))]
    assert 3 in ticks and 2 not in ticks  # (tick 1: a warm-up still in flight)
