"""What every process shell of a run shares (world, radio, recorder, agents): its command-line flags.

The launcher, the compose files and the stack pass them; `swarmbed.cli` only dispatches.
"""

from __future__ import annotations

import argparse


def add_process_arguments(p: argparse.ArgumentParser, *, out: bool = False) -> None:
    """The flags every process of a run takes (the launcher and the compose files pass them)."""
    p.add_argument("--scenario", required=True, help="the run's resolved scenario.toml")
    p.add_argument("--run", required=True, help="the run's name: the <run> of every key expression")
    p.add_argument(
        "--connect",
        action="append",
        default=[],
        metavar="ENDPOINT",
        help="Zenoh router endpoint, e.g. tcp/127.0.0.1:7447 (repeatable)",
    )
    p.add_argument("--secret", required=True, help="JSON file with this process's user and password")
    if out:
        p.add_argument("--out", required=True, help="the run folder")
