"""The paper's experiment as a user runs it: `swarmbed run paper_corridor --trials 2`, then
`swarmbed report`, through the real processes.

What the report must hold: metrics.json with every figure of Sect. V beside the
paper's, report.md with the side-by-side table and the verdicts, and the Fig. 6 plot. Two
trials, so that the figures across trials (attach-point spread, the rank-sum test) exist;
the table still says that the paper's figures are over its 15 trials.
"""

import json
import subprocess
import sys
from pathlib import Path

import pytest

from swarmbed.tools import paper_metrics

ROOT = Path(__file__).resolve().parents[2]
PNG = b"\x89PNG\r\n\x1a\n"


def swarmbed(*args, timeout):
    return subprocess.run(
        [sys.executable, "-m", "swarmbed.cli", *args], cwd=ROOT, capture_output=True, text=True, timeout=timeout
    )


@pytest.mark.timeout(400)
def test_two_paper_trials_give_the_figures_the_table_and_fig6(tmp_path):
    out = tmp_path / "paper"
    r = swarmbed("run", "paper_corridor", "--trials", "2", "--out", str(out), "--quiet", timeout=300)
    assert r.returncode == 0, r.stdout + r.stderr
    for trial in ("trial-01", "trial-02"):
        assert json.loads((out / trial / "summary.json").read_text())["success"] is True

    r = swarmbed("report", str(out), timeout=120)
    assert r.returncode == 0, r.stdout + r.stderr
    group = json.loads((out / "metrics.json").read_text())["groups"]["."]
    ours, verdicts = group["paper"], group["paper_in_band"]
    figures = [name for name in paper_metrics.PAPER if name != "trials"]
    assert set(verdicts) == set(figures)
    assert ours["trials"] == 2 and ours["success_count"] == 2
    # every figure computed, the two that need several trials included
    missing = [name for name in figures if ours.get(name) is None]
    assert not missing, missing
    assert all(isinstance(v, bool) for v in verdicts.values()), verdicts
    # plausible flight, whatever the band: a metre up, a few tenths of a m/s, 5-15 m flown
    assert 0.5 < ours["mean_height_m"] < 1.5 and 0.2 < ours["mean_velocity_ms"] < 1.5
    assert 5.0 < ours["travel_distance_m"] < 15.0

    md = (out / "report.md").read_text()
    assert "| figure | ours | paper | band | in band |" in md
    for name in figures:
        assert f"| {name} |" in md, name
    # the rank sum of 2 trials against the paper's 15: 209 x (2 * 5 / 2) / (15 * 31 / 2) = 4.49
    scaled = (
        paper_metrics.PAPER["switch_ranksum"] * paper_metrics.expected_rank_sum(2) / paper_metrics.expected_rank_sum(15)
    )
    assert f"| {scaled:.3g} (the paper's 209 of 15 trials, scaled to 2 by n(2n + 1)/2) |" in md
    assert f"{sum(verdicts.values())} of {len(figures)} figures inside their band." in md
    assert "over its 15 trials" in md and "--trials 15" in md
    assert (out / "fig6_trajectories.png").read_bytes()[:8] == PNG
