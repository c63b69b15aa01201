"""The host side of every deploy step: its errors, its messages, the commands it runs.

A step that fails says which command failed, the tail of its output, and the fix.
"""

from __future__ import annotations

import importlib.metadata as metadata
import json
import os
import subprocess
import sys
from pathlib import Path


class DeployError(RuntimeError):
    pass


def version() -> str:
    return metadata.version("swarmbed")


def image_tag() -> str:
    return f"swarmbed:{version()}"


def cache_root() -> Path:
    return Path(os.environ.get("SWARMBED_CACHE") or Path.home() / ".cache" / "swarmbed")


def say(text: str) -> None:
    print(f"swarmbed deploy: {text}", file=sys.stderr, flush=True)


def run_host(argv: list[str], *, what: str, fix: str = "", **kw) -> subprocess.CompletedProcess:
    """Run a host command; on failure, say which step failed, its output's tail, and the fix."""
    proc = subprocess.run(argv, text=True, capture_output=True, **kw)
    if proc.returncode != 0:
        tail = "\n".join((proc.stderr or proc.stdout or "").strip().splitlines()[-15:])
        raise DeployError(
            f"{what} failed (exit {proc.returncode}): {' '.join(argv[:6])} ...\n{tail}"
            + (f"\nfix: {fix}" if fix else "")
        )
    return proc


def image_id(tag: str) -> str | None:
    out = subprocess.run(["docker", "image", "inspect", "-f", "{{.Id}}", tag], capture_output=True, text=True)
    return out.stdout.strip() if out.returncode == 0 else None


def image_env(tag: str, name: str) -> str:
    """The value the image `tag` sets for environment variable `name` ("" if none, or no such image)."""
    out = subprocess.run(
        ["docker", "image", "inspect", "-f", "{{json .Config.Env}}", tag], capture_output=True, text=True
    )
    if out.returncode != 0:
        return ""
    for entry in json.loads(out.stdout or "null") or []:
        key, _, value = entry.partition("=")
        if key == name:
            return value
    return ""
