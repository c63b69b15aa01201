"""The run folder: what a run leaves behind, and the files its processes start from.

    OUT/
      scenario.toml        the scenario as resolved (defaults filled in, --robots/--seed/... applied)
      run.json             the run's name (the <run> of every key), clock, created time, versions
      credentials.json     user -> password of every process of the run (mode 0600); containers only
      secrets/<user>.json  one process's own user and password (mode 0600); a local run writes
                           control's alone (`swarmbed fault`), and viewer's with --view
      zenoh-router.json5   the router's generated config (also usable as `zenohd -c`)
      run.mcap             the log: every message of the run
      parts/<proc>.json    each server's final counters, merged into summary.json
      logs/<proc>.log      each process's stderr
      summary.json         success, metrics, counters, the ground-truth digest

`prepare()` writes the first four; the launcher and `swarmbed deploy compose` both use it.
A folder that holds an earlier run is reused: `prepare()` first removes what swarmbed
wrote there for it (`OUTPUTS`: its log, summary, parts, logs, secrets, and what
`swarmbed replay` and `swarmbed report` made of it), so nothing stale sits beside the
new run; any other file in the folder is the user's and is left alone. A run is over
once its summary.json is written (`RunDir.finished`).
"""

from __future__ import annotations

import contextlib
import json
import logging
import os
import secrets as _secrets
import time
from dataclasses import dataclass
from pathlib import Path

from swarmbed.core import credentials
from swarmbed.core.scenario import Scenario

log = logging.getLogger("swarmbed.tools.rundir")

# What swarmbed writes into a run folder, as glob patterns relative to it: what an
# earlier run leaves and `prepare()` removes before the next (scenario.toml, run.json and
# credentials.json it writes anew). report.py's plots and replay's default -o are here too.
OUTPUTS = (
    "run.mcap",
    "summary.json",
    "zenoh-router.json5",
    "zenoh-users.txt",
    "compose.yaml",
    "parts/*.json",
    "logs/*.log",
    "secrets/*.json",
    "run.rrd",  # swarmbed replay
    "metrics.json",
    "report.md",
    "fig6_trajectories.png",
    "coverage.png",
    "network.png",
    "network_*.png",
    "sweep_energy.png",  # swarmbed report
)


@dataclass(frozen=True)
class RunDir:
    path: Path
    run: str

    @property
    def scenario(self) -> Path:
        return self.path / "scenario.toml"

    @property
    def credentials(self) -> Path:
        return self.path / "credentials.json"

    def secret(self, user: str) -> Path:
        return self.path / "secrets" / f"{user}.json"

    @property
    def mcap(self) -> Path:
        return self.path / "run.mcap"

    @property
    def summary(self) -> Path:
        return self.path / "summary.json"

    @property
    def parts(self) -> Path:
        return self.path / "parts"

    @property
    def logs(self) -> Path:
        return self.path / "logs"

    @property
    def finished(self) -> bool:
        """The run is over: the launcher writes summary.json when everything has stopped."""
        return self.summary.exists()

    @property
    def meta(self) -> dict:
        """run.json: the run's name, clock, seed, and once it runs its router endpoint and backend."""
        return json.loads((self.path / "run.json").read_text())

    def part(self, name: str) -> dict:
        p = self.parts / f"{name}.json"
        return json.loads(p.read_text()) if p.exists() else {}


def new_run_name() -> str:
    return "r" + _secrets.token_hex(4)


def prepare(
    scenario: Scenario,
    out_dir: str | Path,
    run_name: str | None = None,
    *,
    creds: dict[str, str] | None = None,
    on_disk: tuple[str, ...] | None = None,
) -> RunDir:
    """Write the resolved scenario, run.json and fresh credentials into `out_dir`, after
    removing what an earlier run left there (`remove_outputs`).

    `creds` are the run's passwords (default: fresh ones). `on_disk` names the users whose
    secret files are written; None writes every one and credentials.json (containers mount
    them). A local run keeps the passwords in the launcher and hands each process its own
    through a pipe: on disk only what a user's command needs (`swarmbed fault`: control)."""
    path = Path(out_dir)
    path.mkdir(parents=True, exist_ok=True)
    removed = remove_outputs(path)
    if removed:
        log.warning(
            "%s held an earlier run: replaced (removed %d of its files: %s)",
            path,
            len(removed),
            ", ".join(str(p.relative_to(path)) for p in removed[:4]) + (", ..." if len(removed) > 4 else ""),
        )
    for sub in ("parts", "logs"):
        (path / sub).mkdir(exist_ok=True)
    rd = RunDir(path, run_name or new_run_name())
    rd.scenario.write_text(scenario.to_toml())
    (path / "run.json").write_text(
        json.dumps(
            {
                "run": rd.run,
                "scenario": scenario.name,
                "clock": scenario.clock,
                "seed": scenario.seed,
                "created_unix_s": time.time(),
            },
            indent=2,
        )
        + "\n"
    )
    creds = creds if creds is not None else credentials.generate(scenario)
    if on_disk is None:
        credentials.write(path, creds)
    else:
        credentials.write(path, {u: creds[u] for u in on_disk}, with_credentials_file=False)
        (path / "credentials.json").unlink(missing_ok=True)
    return rd


def remove_run(path: str | Path) -> None:
    """Remove a run folder that is not wanted any more: every file swarmbed wrote there
    (`remove_outputs`, and what `prepare` writes), and the folder itself once empty; a
    file the user put there stays, and so does the folder holding it."""
    path = Path(path)
    remove_outputs(path)
    for name in ("run.json", "scenario.toml", "credentials.json"):
        (path / name).unlink(missing_ok=True)
    for sub in (path / "parts", path / "logs", path / "secrets", path):
        with contextlib.suppress(OSError):
            sub.rmdir()  # only when empty


def remove_outputs(path: str | Path) -> list[Path]:
    """Remove the files swarmbed wrote for an earlier run in folder `path` (`OUTPUTS`);
    the files removed. Nothing else is touched: a file the user put there stays."""
    path = Path(path)
    removed = []
    for pattern in OUTPUTS:
        for p in sorted(path.glob(pattern)):
            if p.is_file() or p.is_symlink():
                p.unlink()
                removed.append(p)
    return removed


def update_meta(rd: RunDir, **fields) -> dict:
    """Add fields to run.json (the router endpoint, the backend) for `swarmbed fault` and others.

    Written whole and renamed into place: a reader (`swarmbed fault`, a test watching the
    run) that opens run.json while it is rewritten sees the old file or the new one, never
    an empty one (a truncating write let a watcher read "" and fail on the JSON)."""
    meta = rd.meta
    meta.update(fields)
    tmp = rd.path / "run.json.tmp"
    tmp.write_text(json.dumps(meta, indent=2) + "\n")
    os.replace(tmp, rd.path / "run.json")
    return meta


def open_run(out_dir: str | Path) -> RunDir:
    path = Path(out_dir)
    meta = path / "run.json"
    if not path.is_dir():
        raise FileNotFoundError(f"{path}: no such run folder (the --out of `swarmbed run`)")
    if not meta.exists():
        raise FileNotFoundError(f"{path}: not a run folder (no run.json)")
    return RunDir(path, json.loads(meta.read_text())["run"])
