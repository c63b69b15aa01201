"""The router of a run: a Zenoh router with user/password authentication and an ACL from the scenario.

Every other process of a run is a Zenoh *client* of this router, so the router is where
the robots' isolation is enforced (docs/architecture.md): it authenticates each session by the
user and password of the run's credentials and then applies an access-control list,
default deny, generated from the scenario:

    robot-K    subscribe robot/K/sense, radio/rx/K, clock
               publish   robot/K/cmd, radio/tx/K, robot/K/telemetry
               token     alive/robot/K
    pack-J     the same for each robot of agent process J of a packed run (`pack` > 1)
    world      publish   robot/*/sense, clock, truth, events, barrier
               subscribe robot/*/cmd, radio/tick, control
               token     alive/world;     watches alive/**
    radio      publish   radio/rx/*, radio/tick, events
               subscribe radio/tx/*, truth, clock, control, barrier, robot/*/cmd
               token     alive/radio;     watches alive/**
    recorder   subscribe everything of the run;  publish events
               token     alive/recorder;  watches alive/**
    control    publish   control, events;  subscribe events, clock, control
               token     alive/control;   watches alive/**   (the launcher, `swarmbed fault`)
    viewer     subscribe truth, events, clock, robot/*/telemetry;  watches alive/**
               (a live Rerun view: reads, never writes)
    router     everything of the run, both ways (router-to-router links of a mesh)

(all under `swarmbed/<run>/`). A subscription is allowed twice over: the declaration on
the way in (ingress `declare_subscriber`) and every sample on the way out (egress
`put`), so a robot that declares `swarmbed/<run>/**` still receives only its own keys.
Nobody is told of anyone else's subscriptions (egress `declare_subscriber` is denied):
a robot must not learn which robots are up from their subscriptions. The price is that
a Zenoh *declared* publisher, which drops puts while it knows of no subscriber, cannot
be used; `bus.publisher` puts through the session instead.

A `low_pass_filter` on `radio/tx/*` drops, at the router, any packet larger than the
largest valid Tx: the second line behind the radio emulator's exact size gate.

Meshing (`--connect` other routers: zones on several hosts): Zenoh's user/password exchange is one-way,
so the router that *accepts* a link knows the other is user `router`, while the one that
*opens* it learns nothing but the peer's Zenoh id. Each router therefore takes its Zenoh
id from its `--index` and the router password (`router_zid`), and trusts the ids of the
other indices as routers. The index defaults to the number of `--connect` routers,
which is unique in a chain where each router connects to those started before it (the
compose mesh); other layouts pass `--index` explicitly. An id is self-declared, so this
relies on the ids being unknown to robots not connected to that router, and on Zenoh
refusing a second session with the id of a router that is connected (it does, tested);
TLS with client certificates would make the reverse direction as strong as the forward.

The same configuration runs in `zenohd`: `swarmbed router ... --config-out router.json5`
writes it (mode 0600: it holds the router password), then `zenohd -c router.json5`.
"""

from __future__ import annotations

import argparse
import hashlib
import hmac
import json
import os
import sys
import time
from pathlib import Path
from typing import Any

from swarmbed.core import bus, credentials, shutdown, wire
from swarmbed.core.scenario import Scenario, load
from swarmbed.core.wire import Keys

DICTIONARY_FILE = "zenoh-users.txt"  # written next to credentials.json
MAX_MESH_ROUTERS = 16  # indices 0..15 are recognised as routers of the same run
LPF_SLACK_BYTES = 8  # headroom above the largest valid Tx: a byte more must not drop every packet
CONNECT_WAIT_S = 10.0  # how long READY waits for the --connect routers before saying so and going on

ALL_MESSAGES = [
    "put",
    "delete",
    "declare_subscriber",
    "query",
    "declare_queryable",
    "reply",
    "liveliness_token",
    "declare_liveliness_subscriber",
    "liveliness_query",
]

EPILOG = """examples:
  swarmbed router --scenario runs/x/scenario.toml --run x --credentials runs/x/credentials.json
  swarmbed router ... --listen tcp/0.0.0.0:7448 --index 1 --connect tcp/host-a:7447
  swarmbed router ... --config-out runs/x/router.json5   # then: zenohd -c runs/x/router.json5
"""


# -- the access-control list -------------------------------------------------------------


def _grants(keys: Keys, scenario: Scenario) -> dict[str, dict[str, list[str]]]:
    """Per user: publish / subscribe / token / watch key expressions."""
    grants: dict[str, dict[str, list[str]]] = {
        "world": {
            "publish": [keys.sense("*"), keys.clock, keys.truth, keys.events, keys.barrier],
            "subscribe": [keys.cmd("*"), keys.radio_tick, keys.control],
            "token": [keys.alive("world")],
            "watch": [keys.alive("**")],
        },
        "radio": {
            "publish": [keys.rx("*"), keys.radio_tick, keys.events],
            "subscribe": [keys.tx("*"), keys.truth, keys.clock, keys.control, keys.barrier, keys.cmd("*")],
            "token": [keys.alive("radio")],
            "watch": [keys.alive("**")],
        },
        "recorder": {
            "publish": [keys.events],
            "subscribe": [keys.all],
            "token": [keys.alive("recorder")],
            "watch": [keys.alive("**")],
        },
        "control": {
            "publish": [keys.control, keys.events],
            "subscribe": [keys.events, keys.clock, keys.control],
            "token": [keys.alive("control")],
            "watch": [keys.alive("**")],
        },
        "viewer": {
            "publish": [],
            "subscribe": [keys.truth, keys.events, keys.clock, keys.telemetry("*")],
            "token": [],
            "watch": [keys.alive("**")],
        },
    }
    for k in scenario.robot_ids:
        grants[credentials.robot_user(k)] = _robot_grant(keys, [k])
    if scenario.pack > 1:
        # one user per agent process of a packed run: exactly its robots' keys, nobody else's
        for j, robots in enumerate(scenario.packs()):
            grants[credentials.pack_user(j)] = _robot_grant(keys, robots)
    return grants


def _robot_grant(keys: Keys, robots) -> dict[str, list[str]]:
    return {
        "publish": [key for k in robots for key in (keys.cmd(k), keys.tx(k), keys.telemetry(k))],
        "subscribe": [key for k in robots for key in (keys.sense(k), keys.rx(k))] + [keys.clock],
        "token": [keys.alive(f"robot/{k}") for k in robots],
        "watch": [],
    }


def _rules_of(user: str, grant: dict[str, list[str]]) -> list[dict[str, Any]]:
    def rule(what: str, messages: list[str], flows: list[str], key_exprs: list[str]) -> dict[str, Any]:
        return {
            "id": f"{user}:{what}",
            "permission": "allow",
            "messages": messages,
            "flows": flows,
            "key_exprs": key_exprs,
        }

    out = []
    if grant["publish"]:
        out.append(rule("publish", ["put"], ["ingress"], grant["publish"]))
    if grant["subscribe"]:
        out.append(rule("subscribe", ["declare_subscriber"], ["ingress"], grant["subscribe"]))
        out.append(rule("receive", ["put"], ["egress"], grant["subscribe"]))
    if grant["token"]:
        out.append(rule("token", ["liveliness_token"], ["ingress"], grant["token"]))
    if grant["watch"]:
        # The subscription goes in; the tokens it learns of (history and changes) come out.
        out.append(rule("watch", ["declare_liveliness_subscriber", "liveliness_query"], ["ingress"], grant["watch"]))
        out.append(rule("watch-tokens", ["liveliness_token", "reply"], ["egress"], grant["watch"]))
    return out


def router_zid(router_password: str, run: str, index: int) -> str:
    """The Zenoh id of mesh router `index` of a run: known to every router, not guessable without the router password."""
    if not 0 <= index < MAX_MESH_ROUTERS:
        raise ValueError(f"router index {index}: expected 0..{MAX_MESH_ROUTERS - 1}")
    digest = hmac.new(router_password.encode(), f"swarmbed-router/{run}/{index}".encode(), hashlib.sha256).hexdigest()
    return "8" + digest[:31]  # 128 bits, lowercase hex, no leading zero (Zenoh rejects one)


def access_control(scenario: Scenario, run: str, creds: dict[str, str], index: int = 0) -> dict[str, Any]:
    """The `access_control` section of the router's config: default deny, one subject and policy per user."""
    keys = Keys(run)
    grants = _grants(keys, scenario)
    missing = sorted(set(grants) - set(creds))
    if missing:
        raise credentials.CredentialsError(
            f"the credentials have no password for {missing}: they were generated for another scenario "
            f"(regenerate them with credentials.generate for this one)"
        )
    rules, subjects, policies = [], [], []
    for user, grant in grants.items():
        user_rules = _rules_of(user, grant)
        rules += user_rules
        subjects.append({"id": user, "usernames": [user]})
        policies.append({"id": user, "rules": [r["id"] for r in user_rules], "subjects": [user]})

    router_rule = {
        "id": "router:all",
        "permission": "allow",
        "messages": ALL_MESSAGES,
        "flows": ["ingress", "egress"],
        "key_exprs": [keys.all],
    }
    peer_zids = [router_zid(creds["router"], run, i) for i in range(MAX_MESH_ROUTERS) if i != index]
    rules.append(router_rule)
    subjects += [{"id": "router", "usernames": ["router"]}, {"id": "router-zids", "zids": peer_zids}]
    policies.append({"id": "router", "rules": ["router:all"], "subjects": ["router", "router-zids"]})
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }


def tx_size_limit_bytes(max_payload_bytes: int) -> int:
    """Largest encoded Tx with a `max_payload_bytes` payload (widest tick, medium, dest), plus slack."""
    widest = wire.Tx(tick=2**64 - 1, medium=max(wire.Medium), dest=65_000, payload=bytes(max_payload_bytes))
    return len(wire.encode(widest, seq=2**32 - 1)) + LPF_SLACK_BYTES


# Telemetry is for the log only (no robot reads it); the paper's controller's is under 1 kB of
# JSON. 30 incompressible ~0.93 MB telemetry messages once cut the log: one robot's own key
# must not carry more than a user's controller plausibly reports.
TELEMETRY_LIMIT_BYTES = 16 << 10


def cmd_size_limit_bytes() -> int:
    """Largest encoded Cmd (widest ids, ticks, counts) with the largest telemetry it may carry
    inside (`Cmd.telemetry`, `TELEMETRY_LIMIT_BYTES`), plus slack."""
    big = 2**64 - 1
    widest = wire.Cmd(
        robot_id=big,
        tick=big,
        pitch_rad=1e300,
        roll_rad=1e300,
        yaw_rad=1e300,
        thrust_frac=1e300,
        flags=big,
        n_tx=big,
        telemetry=bytes(TELEMETRY_LIMIT_BYTES),
    )
    return len(wire.encode(widest, seq=2**32 - 1)) + LPF_SLACK_BYTES


# Zenoh's downsampling interceptor does not fit a robot's keys, and swarmbed does not use it:
# it drops any put closer than 1/freq to the last one passed on its key, and Zenoh batches a
# client's puts, so on a loaded machine two puts sent 10-20 ms apart reach the router together.
# Measured here (load 10-27): a 2 kHz cap dropped 1-10 % of puts sent 10-20 ms apart, a 10 kHz
# cap 0-7 % (a 100 Hz publisher in a busy process), while cutting a 20,000-put flood to 256.
# A lost cmd is a robot flying a stale command; on radio/tx/K, where a robot sends several
# packets a tick back to back, it would lose packets outright. The servers cap each robot per
# tick instead (world: one cmd a tick; radio: FLOOD_FACTOR x its budget; recorder: a few a tick).


def low_pass_filter(scenario: Scenario, run: str) -> list[dict[str, Any]]:
    keys = Keys(run)
    return [
        {
            "id": "radio-tx-size",
            "flows": ["ingress"],
            "messages": ["put"],
            "key_exprs": [keys.tx("*")],
            "size_limit": tx_size_limit_bytes(scenario.radio.max_payload_bytes),
        },
        {
            "id": "robot-cmd-size",
            "flows": ["ingress"],
            "messages": ["put"],
            "key_exprs": [keys.cmd("*")],
            "size_limit": cmd_size_limit_bytes(),
        },
        {
            "id": "robot-telemetry-size",
            "flows": ["ingress"],
            "messages": ["put"],
            "key_exprs": [keys.telemetry("*")],
            "size_limit": TELEMETRY_LIMIT_BYTES,
        },
    ]


def router_config(
    scenario: Scenario,
    run: str,
    creds: dict[str, str],
    dictionary_file: Path,
    *,
    listen: str = bus.DEFAULT_ENDPOINT,
    connect: list[str] = (),
    index: int = 0,
) -> dict[str, Any]:
    """The whole router configuration as plain data (JSON5 for `zenohd -c`)."""
    return {
        "id": router_zid(creds["router"], run, index),
        "mode": "router",
        "listen": {"endpoints": [listen], "exit_on_failure": True},
        "connect": {"endpoints": list(connect)},
        "scouting": bus.no_scouting(),
        "adminspace": {"enabled": False},
        "transport": {
            "auth": {
                "usrpwd": {
                    # user/password: what this router presents when it opens a link to a peer router;
                    # dictionary_file: whom it accepts.
                    "user": "router",
                    "password": creds["router"],
                    "dictionary_file": str(Path(dictionary_file).resolve()),
                }
            }
        },
        "access_control": access_control(scenario, run, creds, index),
        "low_pass_filter": low_pass_filter(scenario, run),
    }


REDACTED = "<left out: the launcher holds it; `swarmbed router --credentials FILE --config-out` writes it>"


def redacted(cfg: dict[str, Any]) -> dict[str, Any]:
    """The router's config without its password and with the dictionary marked as gone: a
    record of the ACL and the limits for a local run, not a `zenohd -c` file."""
    out = json.loads(json.dumps(cfg))
    usrpwd = out["transport"]["auth"]["usrpwd"]
    usrpwd["password"] = REDACTED
    usrpwd["dictionary_file"] = REDACTED
    return out


def write_dictionary(path: Path, creds: dict[str, str]) -> Path:
    """Zenoh's user:password dictionary, mode 0600, replaced atomically (mesh routers may share a run folder)."""
    tmp = path.with_name(f".{path.name}.{os.getpid()}.tmp")
    fd = os.open(tmp, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write("".join(f"{user}:{password}\n" for user, password in sorted(creds.items())))
    os.replace(tmp, path)
    return path


# -- the process ----------------------------------------------------------------------------


def add_arguments(p: argparse.ArgumentParser) -> None:
    p.add_argument("--scenario", required=True, help="the run's resolved scenario.toml")
    p.add_argument("--run", required=True, help="the run's name: the <run> of every key expression")
    p.add_argument("--credentials", required=True, help="the run's OUT/credentials.json (user -> password)")
    p.add_argument(
        "--listen", default=bus.DEFAULT_ENDPOINT, metavar="ENDPOINT", help="where to listen (default %(default)s)"
    )
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="another router of the run to mesh with (repeatable)",
    )
    p.add_argument(
        "--index",
        type=int,
        default=None,
        help=f"this router's place in a mesh, 0..{MAX_MESH_ROUTERS - 1}, unique per router "
        "(default: the number of --connect routers, unique when each connects to those before it)",
    )
    p.add_argument(
        "--config-out", metavar="FILE", help="also write the generated config here (usable as `zenohd -c FILE`)"
    )
    p.add_argument(
        "--dictionary",
        metavar="FILE",
        default=None,
        help="where to write Zenoh's user:password dictionary (default: beside --credentials); "
        "with --credentials /dev/fd/N (the launcher's pipe) it is removed once the router "
        "has read it, and --config-out leaves the passwords out",
    )


def run(args: argparse.Namespace) -> int:
    index = len(args.connect) if args.index is None else args.index
    if not 0 <= index < MAX_MESH_ROUTERS:
        print(f"swarmbed router: error: --index {index}: expected 0..{MAX_MESH_ROUTERS - 1}", file=sys.stderr)
        return 2
    scenario = load(args.scenario)
    creds = credentials.load(args.credentials)
    # through the launcher's pipe, the passwords are in no file the run's other processes (the
    # same user) could read: the dictionary Zenoh needs lives only until the router has read it
    piped = credentials.is_pipe_path(args.credentials)
    if args.dictionary:
        dictionary_path = Path(args.dictionary)
    elif piped:
        print("swarmbed router: error: --credentials from a pipe needs --dictionary FILE", file=sys.stderr)
        return 2
    else:
        dictionary_path = Path(args.credentials).resolve().parent / DICTIONARY_FILE
    dictionary = write_dictionary(dictionary_path, creds)
    cfg = router_config(scenario, args.run, creds, dictionary, listen=args.listen, connect=args.connect, index=index)
    if args.config_out:
        written = redacted(cfg) if piped else cfg
        credentials.write_private(Path(args.config_out), json.dumps(written, indent=2) + "\n")

    stop = shutdown.on_signals()  # no lock in the handler: see swarmbed.core.shutdown

    bus.init_log()
    import zenoh

    try:
        session = zenoh.open(zenoh.Config.from_json5(json.dumps(cfg)))
    except zenoh.ZError as exc:
        print(f"swarmbed router: error: cannot listen on {args.listen} (is the port in use?): {exc}", file=sys.stderr)
        return 1
    finally:
        if piped:
            dictionary.unlink(missing_ok=True)  # Zenoh has read it at open
    try:
        if args.connect:
            _wait_for_peers(session, len(args.connect), stop)
        token = bus.alive(session, Keys(args.run), "router" if index == 0 else f"router-{index}")
        print(f"READY {args.listen}", flush=True)
        stop.wait()
        token.undeclare()
    finally:
        session.close()
    return 0


def _wait_for_peers(session, n: int, stop: shutdown.Stop) -> None:
    """Until `n` peer routers are connected, or CONNECT_WAIT_S; Zenoh keeps retrying in the background after that."""
    deadline = time.monotonic() + CONNECT_WAIT_S
    while len(list(session.info.routers_zid())) < n:
        if time.monotonic() > deadline:
            print(
                f"swarmbed router: warning: not all of {n} peer router(s) connected after "
                f"{CONNECT_WAIT_S:g} s; still trying (are they up, and is each router's --index unique?)",
                file=sys.stderr,
                flush=True,
            )
            return
        if stop.wait(0.05):
            return
