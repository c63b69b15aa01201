"""Argparse `type=` functions for the list-valued options of the verbs.

Each turns the option's text into its value or raises `argparse.ArgumentTypeError`
saying what was wrong, so argparse prints the usual `swarmbed VERB: error: argument
--robots: ...` with the usage and exits 2, before the verb does anything.

    robot_ids   --robots 3,4,5          robot ids (>= 0), the empty text: none
    sizes       --robots 10,50,100      swarm sizes (>= 1), at least one
    numbers     --launch-interval 5,10  numbers (> 0), at least one
    area        --area 0,0,4,4          x_min,y_min,x_max,y_max in metres, min <= max
    groups      --groups 0,1,2/3,4      robot ids per group, a robot in one group only
    seed        --seed 3                an integer 0 .. 2**63 - 1
    duration    --duration 20           seconds, finite and > 0
    endpoint    --listen tcp/127.0.0.1:7447   a Zenoh endpoint PROTO/HOST:PORT (IP protocols)
"""

from __future__ import annotations

import argparse
import ipaddress
import math
import re
from collections.abc import Callable


def _items(text: str, convert: Callable[[str], float], kind: str, expected: str) -> list:
    out = []
    for v in text.split(","):
        v = v.strip()
        if not v:
            continue
        where = f"{v!r}" if v == text.strip() else f"{text!r}: {v!r}"
        try:
            x = convert(v)
        except ValueError:
            raise argparse.ArgumentTypeError(f"{where} is not {kind} (expected {expected})") from None
        if isinstance(x, float) and not math.isfinite(x):
            raise argparse.ArgumentTypeError(f"{where} is not a finite number (expected {expected})")
        out.append(x)
    return out


def robot_ids(text: str) -> tuple[int, ...]:
    ids = _items(text, int, "a robot id", "ids like 3,4,5")
    bad = [k for k in ids if k < 0]
    if bad:
        raise argparse.ArgumentTypeError(f"{text!r}: {bad[0]} is negative (expected ids like 3,4,5)")
    return tuple(ids)


def sizes(text: str) -> list[int]:
    vals = _items(text, int, "an integer", "sizes like 10,50,100")
    if not vals:
        raise argparse.ArgumentTypeError(f"{text!r}: no size (expected sizes like 10,50,100)")
    bad = [n for n in vals if n < 1]
    if bad:
        raise argparse.ArgumentTypeError(f"{text!r}: {bad[0]} robots (expected sizes of at least 1, like 10,50,100)")
    return vals


def numbers(text: str) -> list[float]:
    vals = _items(text, float, "a number", "numbers like 5,10")
    if not vals:
        raise argparse.ArgumentTypeError(f"{text!r}: no number (expected numbers like 5,10)")
    bad = [x for x in vals if x <= 0]
    if bad:
        raise argparse.ArgumentTypeError(f"{text!r}: {bad[0]:g} (expected numbers > 0, like 5,10)")
    return vals


AREA_FORM = "x_min,y_min,x_max,y_max in metres, e.g. 0,0,4,4"


def area(text: str) -> tuple[float, float, float, float]:
    vals = _items(text, float, "a number", AREA_FORM)
    if len(vals) != 4:
        raise argparse.ArgumentTypeError(f"{text!r} has {len(vals)} number(s), expected 4: {AREA_FORM}")
    x0, y0, x1, y1 = vals
    for axis, lo, hi in (("x", x0, x1), ("y", y0, y1)):
        if lo > hi:
            raise argparse.ArgumentTypeError(f"{text!r}: {axis}_min {lo:g} > {axis}_max {hi:g} (expected {AREA_FORM})")
    return x0, y0, x1, y1


def groups(text: str) -> list[list[int]]:
    out = [list(robot_ids(g)) for g in text.split("/")]
    if any(not g for g in out):
        raise argparse.ArgumentTypeError(
            f"{text!r}: an empty group (expected ids per group, groups split by /, e.g. 0,1,2/3,4)"
        )
    members = [k for g in out for k in g]
    twice = sorted({k for k in members if members.count(k) > 1})
    if twice:
        raise argparse.ArgumentTypeError(
            f"{text!r}: robot {twice[0]} is in more than one group (a robot may be in one group only)"
        )
    return out


SEED_MAX = 2**63 - 1  # numpy's Generator and the robots' derived seeds take 0 .. 2**63 - 1


def seed(text: str) -> int:
    try:
        v = int(text.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"{text!r} is not an integer (expected a seed 0 .. 2**63 - 1, e.g. 3)"
        ) from None
    if not 0 <= v <= SEED_MAX:
        raise argparse.ArgumentTypeError(f"{v}: expected a seed 0 .. 2**63 - 1 (e.g. 3)")
    return v


def duration(text: str) -> float:
    try:
        v = float(text.strip())
    except ValueError:
        raise argparse.ArgumentTypeError(f"{text!r} is not a number (expected seconds > 0, e.g. 20)") from None
    if not math.isfinite(v) or v <= 0:
        raise argparse.ArgumentTypeError(f"{text!r}: expected a finite number of seconds > 0 (e.g. 20)")
    return v


# The protocols a router of a run can listen on (all over IP: the launcher's clients connect
# to the same endpoint); a typo like `foo/bar` otherwise fails only once the run folder is written.
ENDPOINT_PROTOCOLS = ("tcp", "udp", "tls", "quic")
ENDPOINT_FORM = "PROTO/HOST:PORT, e.g. tcp/127.0.0.1:7447 (PROTO one of tcp, udp, tls, quic)"
_HOSTNAME = re.compile(
    r"^(?=.{1,253}$)[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?(\.[A-Za-z0-9]([A-Za-z0-9-]{0,61}[A-Za-z0-9])?)*$"
)


def endpoint(text: str) -> str:
    proto, sep, address = text.strip().partition("/")
    if not sep or proto not in ENDPOINT_PROTOCOLS:
        raise argparse.ArgumentTypeError(f"{text!r}: expected {ENDPOINT_FORM}")
    address = address.split("#", 1)[0]  # Zenoh's endpoint config (#iface=...) is the user's business
    host, colon, port = address.rpartition(":")
    if not colon or not port.isdigit() or not 1 <= int(port) <= 65535:
        raise argparse.ArgumentTypeError(f"{text!r}: the port must be 1..65535 (expected {ENDPOINT_FORM})")
    bare = host[1:-1] if host.startswith("[") and host.endswith("]") else host
    try:
        ipaddress.ip_address(bare)
    except ValueError:
        if not _HOSTNAME.match(bare):
            raise argparse.ArgumentTypeError(
                f"{text!r}: {host!r} is not an IP address or host name (expected {ENDPOINT_FORM})"
            ) from None
    return text.strip()
