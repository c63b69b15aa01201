"""Per-run credentials: one Zenoh user per process of a run, with a fresh random password.

The router authenticates every session by user and password and then applies the
access-control list to that user, so a robot's password is what makes it robot K and
nothing more. The users of a run:

    router      router-to-router links of a mesh (`swarmbed router --connect`)
    world       the world server
    radio       the radio emulator
    recorder    the recorder (reads everything)
    control     the launcher and `swarmbed fault`
    viewer      a live view of the run (`swarmbed run --view`): reads truth, events, telemetry
    robot-K     robot K, for each K in `scenario.robot_ids`
    pack-J      agent process J of a packed run (`pack` > 1): the robots of `scenario.packs()[J]`

`write(out_dir, creds)` lays them out as

    OUT/credentials.json          every user -> password (mode 0600), for the launcher and audits
    OUT/secrets/<user>.json       {"user": ..., "password": ...} (mode 0600, folder 0700),
                                  the one file each process is given (`--secret`)

so a process only ever reads its own secret, and the same files serve as compose secrets.
"""

from __future__ import annotations

import json
import os
import secrets
from dataclasses import dataclass
from pathlib import Path

from swarmbed.core.scenario import Scenario
from swarmbed.core.schema import ConfigError

SERVER_USERS = ("router", "world", "radio", "recorder", "control", "viewer")
CREDENTIALS_FILE = "credentials.json"
SECRETS_DIR = "secrets"
PASSWORD_BYTES = (
    24  # 192 bits; token_urlsafe never yields ':' or newlines, which Zenoh's dictionary file would split on
)


class CredentialsError(ConfigError):
    """A credentials or secret file that cannot be used: says which file and what was expected."""


@dataclass(frozen=True)
class Secret:
    user: str
    password: str

    def __repr__(self) -> str:  # never print a password into a log
        return f"Secret(user={self.user!r}, password='***')"


def robot_user(k: int) -> str:
    return f"robot-{k}"


def pack_user(j: int) -> str:
    """The user of agent process j of a packed run (`Scenario.packs()`): its robots' rights only."""
    return f"pack-{j}"


def users(scenario: Scenario) -> list[str]:
    """Every user of a run: the servers, then one per robot, by id (and one per pack when packed)."""
    packs = [pack_user(j) for j in range(len(scenario.packs()))] if scenario.pack > 1 else []
    return [*SERVER_USERS, *(robot_user(k) for k in scenario.robot_ids), *packs]


def generate(scenario: Scenario) -> dict[str, str]:
    """A fresh random password for every user of the run."""
    return {user: secrets.token_urlsafe(PASSWORD_BYTES) for user in users(scenario)}


def write_private(path: Path, text: str) -> None:
    # Created 0600 from the start (not chmod-ed after) so the password is never world-readable.
    fd = os.open(path, os.O_WRONLY | os.O_CREAT | os.O_TRUNC, 0o600)
    with os.fdopen(fd, "w") as f:
        f.write(text)
    os.chmod(path, 0o600)  # O_CREAT does not change the mode of a file that already existed


def write(out_dir: str | Path, creds: dict[str, str], *, with_credentials_file: bool = True) -> Path:
    """OUT/credentials.json (unless told not to) and OUT/secrets/<user>.json; returns the
    credentials.json path."""
    out = Path(out_dir)
    out.mkdir(parents=True, exist_ok=True)
    secret_dir = out / SECRETS_DIR
    secret_dir.mkdir(mode=0o700, exist_ok=True)
    os.chmod(secret_dir, 0o700)
    for user, password in creds.items():
        write_private(secret_dir / f"{user}.json", json.dumps({"user": user, "password": password}) + "\n")
    path = out / CREDENTIALS_FILE
    if with_credentials_file:
        write_private(path, json.dumps(creds, indent=2, sort_keys=True) + "\n")
    return path


# -- secrets through an inherited pipe (local runs) -------------------------------------------
#
# Every process of a local run runs as the same user, so a file mode cannot keep one robot
# from reading another's secret file. The launcher therefore writes no secret file for them:
# it keeps the passwords in memory and hands each child its own through a pipe, which the
# child reads as `--secret /dev/fd/N` (never on the command line, never in the environment).
# Before reading it the child makes itself non-dumpable, which makes its /proc/<pid> root's:
# another process of the same user can then no longer open /proc/<pid>/fd/N; the launcher
# writes the secret only once it sees that (`wait_undumpable`).

FD_PREFIX = "/dev/fd/"
PR_SET_DUMPABLE = 4


def is_pipe_path(path: str | Path) -> bool:
    return str(path).startswith(FD_PREFIX)


def make_undumpable() -> bool:
    """This process's memory and /proc/<pid>/fd closed to other processes of its user (Linux)."""
    try:
        import ctypes

        return ctypes.CDLL("libc.so.6", use_errno=True).prctl(PR_SET_DUMPABLE, 0, 0, 0, 0) == 0
    except (OSError, AttributeError):
        return False


def wait_undumpable(pid: int, timeout_s: float) -> bool:
    """Until process `pid` has made itself non-dumpable (its /proc/<pid> turns root's), or it
    has gone, or `timeout_s`; True when it did. A root launcher cannot tell and need not:
    as root nothing stops it, and no one else can read a root process's pipes."""
    import time

    if os.geteuid() == 0:
        return True
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        try:
            if os.stat(f"/proc/{pid}").st_uid != os.geteuid():
                return True
        except FileNotFoundError:
            return False
        time.sleep(0.01)  # polling the kernel's view of the child: no event to wait on
    return False


def secret_path(out_dir: str | Path, user: str) -> Path:
    return Path(out_dir) / SECRETS_DIR / f"{user}.json"


def _read_json(path: Path, what: str) -> object:
    if is_pipe_path(path):
        make_undumpable()  # before the secret is in this process: see above
    try:
        return json.loads(path.read_text())
    except FileNotFoundError:
        raise CredentialsError(
            f"{path}: no such {what} file (the launcher writes it; `swarmbed run` or credentials.write)"
        ) from None
    except json.JSONDecodeError as exc:
        raise CredentialsError(f"{path}: not valid JSON ({exc}); expected {what}") from None


def load_secret(path: str | Path) -> Secret:
    """The user and password in a secret file written by `write`."""
    p = Path(path)
    data = _read_json(p, 'secret ({"user": ..., "password": ...})')
    if not isinstance(data, dict) or set(data) != {"user", "password"}:
        got = sorted(data) if isinstance(data, dict) else type(data).__name__
        raise CredentialsError(f'{p}: expected {{"user": ..., "password": ...}}, got {got}')
    user, password = data["user"], data["password"]
    if not (isinstance(user, str) and user and isinstance(password, str) and password):
        raise CredentialsError(f"{p}: user and password must be non-empty strings")
    return Secret(user, password)


def load(path: str | Path) -> dict[str, str]:
    """A credentials.json: user -> password."""
    p = Path(path)
    data = _read_json(p, "credentials (user -> password)")
    if (
        not isinstance(data, dict)
        or not data
        or not all(isinstance(u, str) and u and isinstance(pw, str) and pw for u, pw in data.items())
    ):
        raise CredentialsError(f"{p}: expected a JSON object of user -> password (non-empty strings)")
    for user, pw in data.items():
        if any(c in user + pw for c in ":\n\r"):
            raise CredentialsError(f"{p}: user {user!r}: ':' and newlines cannot appear in a Zenoh user or password")
    return data
