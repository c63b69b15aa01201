"""Where each process of a containerised run goes: zones, router names, what is private,
which controller folders are mounted where. Shared by compose, the Swarm stack and Kubernetes.
"""

from __future__ import annotations

import os
import re
from collections.abc import Iterable
from pathlib import Path

from swarmbed.core.schema import ConfigError

ROUTER_PORT = 7447
# where `--controller-path DIR` mounts DIR (read-only) in the agents' containers
MOUNTED_CONTROLLERS = "/mnt/swarmbed/controllers"
# where `deploy image --with DIR` copies DIR into the image
IMAGE_CONTROLLERS = "/opt/swarmbed/controllers"
CONTROLLER_PATH_ENV = "SWARMBED_CONTROLLER_PATH"  # the agent prepends each of its folders to sys.path


def private_entries(run_dir: Path) -> tuple[list[str], list[str]]:
    """(files, folders) of the run folder that only their owner may read (mode 0600 / 0700).

    These are the credentials (credentials.json, secrets/): every container that mounts the
    run folder gets a tmpfs over each such folder and /dev/null over each such file, and
    then, on top, its own secret alone.
    """
    files, dirs = [], []
    for entry in sorted(run_dir.iterdir()):
        if entry.stat().st_mode & 0o077:
            continue
        (dirs if entry.is_dir() else files).append(entry.name)
    return files, dirs


def zones_of(robot_ids: Iterable[int], zones: int) -> list[list[int]]:
    """Robot ids split into `zones` contiguous groups of near-equal size (one per host)."""
    ids = sorted(robot_ids)
    if zones < 1:
        raise ConfigError(f"--zones {zones}: expected at least 1")
    if zones > max(1, len(ids)):
        raise ConfigError(f"--zones {zones}: more zones than the {len(ids)} robots")
    size, extra = divmod(len(ids), zones)
    out, i = [], 0
    for z in range(zones):
        n = size + (1 if z < extra else 0)
        out.append(ids[i : i + n])
        i += n
    return out


def router_name(zone: int) -> str:
    return "router" if zone == 0 else f"router-{zone}"


def compose_project(run: str) -> str:
    return "swarmbed-" + re.sub(r"[^a-z0-9_-]", "", run.lower())


def controller_folders(dirs: Iterable[str | Path], root: str) -> list[tuple[Path, str]]:
    """(host folder, its place under `root` in a container) for each controller folder,
    named after the folder; two of one name, or a folder that is not there, is an error."""
    out: list[tuple[Path, str]] = []
    for d in dirs:
        host = Path(d).expanduser().resolve()
        if not host.is_dir():
            raise ConfigError(f"controller folder {d}: not a folder (expected a folder of controller modules)")
        target = f"{root}/{host.name}"
        if any(t == target for _h, t in out):
            raise ConfigError(
                f"controller folders {[str(h) for h, _t in out]} and {host}: two named {host.name!r}; rename one"
            )
        out.append((host, target))
    return out


def controller_path(targets: Iterable[str], inherited: str = "") -> str:
    """The value of SWARMBED_CONTROLLER_PATH in a container: `targets` first, then what the
    image already sets (its `--with` folders), so a mounted folder shadows a baked one."""
    return os.pathsep.join([*targets, *(p for p in inherited.split(os.pathsep) if p)])
