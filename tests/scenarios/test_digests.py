"""Every shipped scenario's ground-truth digest, against the table in digests.json.

"Same scenario and seed, same truth, bit for bit" is a promise about the code *and* its
dependencies: a bump of numpy or pymunk that moves the physics by one ulp moves a digest.
This test makes such a move visible. The table holds, per shipped scenario, the in-process
lockstep digest (the same as the distributed lockstep run's) after `ticks` ticks with the
scenario's own seed; paper_corridor runs its whole 25 s, so its row is the README's digest.

A move that is meant (a behaviour change, a deliberate bump of constraints.txt) is
recorded by regenerating the table and saying why in the commit:

    .venv/bin/python tests/scenarios/test_digests.py --write
"""

from __future__ import annotations

import json
import sys
from pathlib import Path

import pytest

from swarmbed.core import scenario
from swarmbed.tools.inprocess import run_inprocess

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
    want = json.loads(TABLE.read_text()).get(path.stem)
    assert want is not None, f"{path.stem} has no row in {TABLE.name}: test_digests.py --write"
    got = digest_of(path)
    assert got == want, (
        f"{path.stem}: the truth moved ({got['digest'][:12]} != {want['digest'][:12]}). "
        "If that is meant, regenerate the table (test_digests.py --write) and say why."
    )


if __name__ == "__main__":
    if sys.argv[1:] != ["--write"]:
        sys.exit(f"usage: {sys.argv[0]} --write   (rewrites {TABLE.name})")
    rows = {p.stem: digest_of(p) for p in SHIPPED}
    TABLE.write_text(json.dumps(rows, indent=2, sort_keys=True) + "\n")
    for name, row in rows.items():
        print(f"{name:16s} {row['ticks']:5d} ticks  {row['digest'][:12]}")
