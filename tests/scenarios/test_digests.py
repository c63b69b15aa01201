"""Every shipped scenario's ground-truth digest, against the table in digests.json.

"Same scenario and seed, same truth, bit for bit" is a promise about the code *and* its
dependencies: a bump of numpy or pymunk that moves the physics by one ulp moves a digest.
This test makes such a move visible. The table holds, per shipped scenario, the in-process
lockstep digest (the same as the distributed lockstep run's) after `ticks` ticks with the
scenario's own seed; paper_corridor runs its whole 25 s, so its row is the README's digest.

Digests hold bit for bit on one kind of machine only (`World.digest`): the table keeps one
per `digest_platform()`. A machine of a kind it has no digest for skips the comparison and
says so; writing the table there adds that kind.

A move that is meant (a behaviour change, a deliberate bump of constraints.txt) is
recorded by regenerating the table and saying why in the commit; the digests of other
kinds of machines are dropped then, as they no longer hold:

    .venv/bin/python tests/scenarios/test_digests.py --write
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from swarmbed.core import scenario
from swarmbed.tools.inprocess import run_inprocess
from swarmbed.world.world import digest_platform

TABLE = Path(__file__).with_name("digests.json")
SHIPPED = sorted(Path(scenario.SCENARIO_DIR).glob("*.toml"))
SHORT_TICKS = 150  # 3 s: enough to take off, sense, send and gate packets in every scenario
FULL = {"paper_corridor", "minimal"}  # cheap enough to run whole


def ticks_for(name: str, sc: scenario.Scenario) -> int:
    return round(sc.duration_s / scenario.TICK_S) if name in FULL else SHORT_TICKS


def digest_of(path: Path) -> dict:
    sc = scenario.load(path)
    ticks = ticks_for(path.stem, sc)
    return {"ticks": ticks, "seed": sc.seed, "digest": run_inprocess(sc, ticks=ticks).digest}


def test_the_table_names_every_shipped_scenario():
    table = json.loads(TABLE.read_text())
    assert sorted(table) == sorted(p.stem for p in SHIPPED), "regenerate: test_digests.py --write"


@pytest.mark.parametrize("path", SHIPPED, ids=lambda p: p.stem)
def test_digest_matches_the_table(path):
    row = json.loads(TABLE.read_text()).get(path.stem)
    assert row is not None, f"{path.stem} has no row in {TABLE.name}: test_digests.py --write"
    here = digest_platform()
    if here not in row["digests"]:
        pytest.skip(f"no digest of {path.stem} for a machine of kind {here} ({sorted(row['digests'])} known)")
    got = digest_of(path)
    want = {"ticks": row["ticks"], "seed": row["seed"], "digest": row["digests"][here]}
    assert got == want, (
        f"{path.stem}: the truth moved ({got['digest'][:12]} != {want['digest'][:12]}). "
        "If that is meant, regenerate the table (test_digests.py --write) and say why."
    )


def write_table() -> None:
    old = json.loads(TABLE.read_text()) if TABLE.exists() else {}
    here = digest_platform()
    rows = {}
    for p in SHIPPED:
        got = digest_of(p)
        prev = old.get(p.stem, {})
        same = {k: prev.get(k) for k in ("ticks", "seed")} == {k: got[k] for k in ("ticks", "seed")}
        mine = prev.get("digests", {}).get(here)
        # a move here makes the other kinds' digests stale: they go; a kind new to the table is added
        kept = dict(prev.get("digests", {})) if same and mine in (None, got["digest"]) else {}
        kept[here] = got["digest"]
        rows[p.stem] = {"ticks": got["ticks"], "seed": got["seed"], "digests": dict(sorted(kept.items()))}
        print(f"{p.stem:16s} {got['ticks']:5d} ticks  {got['digest'][:12]}  ({here}; {len(kept)} kinds)")
    TABLE.write_text(json.dumps(rows, indent=2, sort_keys=True) + "\n")


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit(f"usage: {sys.argv[0]} --write   (rewrites {TABLE.name} for this kind of machine)")
    write_table()
