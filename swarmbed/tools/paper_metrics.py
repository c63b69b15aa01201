"""The figures of the paper's Sect. V, computed from the explorer's trajectories the way the paper does.

Input: one `Trial` per flight, the explorer's ground truth as arrays (time, x, y, z and
the world's robot state) and the desired attachment point. x runs along the room from its
start end, as in the paper's Fig. 6 (the base beacon at x = 0 in
`scenarios/paper_corridor.toml`), y across it. The point we track is the truth's robot
position, whose z is the bottom of the airframe; the paper tracked a prism 40 cm above the
robot's base, so its heights read 0.4 m higher than ours would for the same flight.

Definitions (the paper's words in quotes):

- the segment: "the trajectories were analysed between 1 m and 6 m", the samples from the
  first time x reaches 1 m to the first time it reaches 6 m;
- `mean_height_m`, `mean_y_m`: the mean over trials of each trial's mean z, y in the segment;
  `mean_height_sd_m`, `mean_y_sd_m`: the mean over trials of each trial's s.d. ("the mean
  s.d."); `max_abs_y_m`: the largest |y| of any trial in the segment ("the maximum
  distance was -0.40 m");
- `segment_time_s`: the mean time to fly the segment ("the flight over these 5 m took
  7.4 s"); `mean_velocity_ms`: the mean over trials of each trial's mean speed in it (the
  horizontal path length over the time, the path sampled at the tracker's ≈ 5 Hz);
  `max_velocity_ms`, `min_velocity_ms`: the fastest and slowest of those trial means;
- `total_flight_time_s`: take-off (the first FLYING sample) to attachment (the first
  PERCHED sample after it), mean over the trials that attached;
- `attach_sd_m`: the s.d. of the attachment points about their mean (the root of the sum
  of the x and y variances); `attach_max_error_m`: the largest distance from the desired
  point;
- `travel_distance_m`: the mean 3-D path length from take-off to attachment (5 Hz);
- `switch_ranksum`, `switch_p`: the Wilcoxon rank-sum test of the per-trial s.d. of y with
  1.0 m ≤ x ≤ 2.0 m (the first waypoint) against 5.0 m ≤ x ≤ 6.0 m (where the reference
  switches): the rank sum of the first group in the pooled ranks (the paper's
  "ranksum = 209") and the two-sided p value (scipy's Mann-Whitney U, the same test).

`PAPER` holds the paper's values and `compare` sets ours beside them with the bands of
the issue: ±35 %, or ±0.1 m for the means near zero, and p > 0.05.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np
from scipy import stats

FLYING = 1  # wire.RobotState values, kept here so this module needs nothing but numpy and scipy
PERCHED = 2
CRASHED = 3

TRACKER_HZ = 5.0  # the Leica TS30 of the paper tracked at ≈ 5 Hz
TRACKED_ABOVE_BASE_M = 0.4  # ...a prism "40 cm above the robot base": heights are compared there


@dataclass(frozen=True)
class Trial:
    t_s: np.ndarray
    x_m: np.ndarray
    y_m: np.ndarray
    z_m: np.ndarray
    state: np.ndarray  # wire.RobotState per sample
    target_xy_m: tuple[float, float] | None = None  # where it should attach

    def __post_init__(self):
        n = len(self.t_s)
        for name in ("x_m", "y_m", "z_m", "state"):
            if len(getattr(self, name)) != n:
                raise ValueError(f"Trial.{name} has {len(getattr(self, name))} samples, t_s has {n}: expected the same")

    @property
    def takeoff_index(self) -> int | None:
        idx = np.flatnonzero(self.state == FLYING)
        return int(idx[0]) if len(idx) else None

    @property
    def attach_index(self) -> int | None:
        """The first PERCHED sample after the take-off."""
        t0 = self.takeoff_index
        if t0 is None:
            return None
        idx = np.flatnonzero(self.state[t0:] == PERCHED)
        return t0 + int(idx[0]) if len(idx) else None

    @property
    def crashed(self) -> bool:
        return bool((self.state == CRASHED).any())

    def attach_xy(self) -> tuple[float, float] | None:
        i = self.attach_index
        return None if i is None else (float(self.x_m[i]), float(self.y_m[i]))


def succeeded(trial: Trial, tolerance_m: float = 1.0) -> bool:
    """Attached to the ceiling without a crash, within `tolerance_m` of the desired point (if any)."""
    xy = trial.attach_xy()
    if xy is None or trial.crashed:
        return False
    if trial.target_xy_m is None:
        return True
    return math.dist(xy, trial.target_xy_m) <= tolerance_m


def _flight(trial: Trial) -> slice:
    """Samples from take-off to attachment (or the end)."""
    t0 = trial.takeoff_index or 0
    t1 = trial.attach_index
    return slice(t0, (t1 + 1) if t1 is not None else len(trial.t_s))


def segment(trial: Trial, x0_m: float = 1.0, x1_m: float = 6.0) -> slice | None:
    """Samples from the first time x reaches x0 to the first time it reaches x1 (in flight)."""
    f = _flight(trial)
    x = trial.x_m[f]
    a = np.flatnonzero(x >= x0_m)
    if not len(a):
        return None
    b = np.flatnonzero(x[a[0] :] >= x1_m)
    if not len(b):
        return None
    return slice(f.start + int(a[0]), f.start + int(a[0]) + int(b[0]) + 1)


def _decimate(trial: Trial, s: slice) -> np.ndarray:
    """Indices of the slice sampled at the tracker's rate."""
    t = trial.t_s[s]
    if len(t) < 2:
        return np.arange(s.start, s.stop)
    dt = float(np.median(np.diff(t)))
    step = max(1, round(1.0 / (TRACKER_HZ * dt)))
    idx = np.arange(s.start, s.stop, step)
    if idx[-1] != s.stop - 1:
        idx = np.append(idx, s.stop - 1)
    return idx


def path_length_m(trial: Trial, s: slice, dims: int = 3) -> float:
    idx = _decimate(trial, s)
    pts = np.column_stack([trial.x_m[idx], trial.y_m[idx], trial.z_m[idx]])[:, :dims]
    return float(np.linalg.norm(np.diff(pts, axis=0), axis=1).sum())


def y_sd_between(trial: Trial, x0_m: float, x1_m: float) -> float | None:
    """S.d. of y over the flight's samples with x0 ≤ x ≤ x1 (the perturbation measure)."""
    f = _flight(trial)
    x, y = trial.x_m[f], trial.y_m[f]
    m = (x >= x0_m) & (x <= x1_m)
    return float(np.std(y[m])) if m.sum() >= 2 else None


def rank_sum(a, b) -> tuple[float, float]:
    """(rank sum of a in the pooled ranks, two-sided p) of the Wilcoxon rank-sum test."""
    a, b = np.asarray(a, dtype=float), np.asarray(b, dtype=float)
    ranks = stats.rankdata(np.concatenate([a, b]))
    w = float(ranks[: len(a)].sum())
    p = float(stats.mannwhitneyu(a, b, alternative="two-sided").pvalue)
    return w, p


def metrics(trials: list[Trial], tolerance_m: float = 1.0) -> dict[str, float | int | None]:
    """Every figure of Sect. V over K trials (None where no trial gives it)."""
    out: dict[str, float | int | None] = {"trials": len(trials)}
    out["success_count"] = sum(succeeded(t, tolerance_m) for t in trials)

    segs = [(t, segment(t)) for t in trials]
    segs = [(t, s) for t, s in segs if s is not None and s.stop - s.start >= 2]
    z_mean = [float(np.mean(t.z_m[s])) + TRACKED_ABOVE_BASE_M for t, s in segs]
    z_sd = [float(np.std(t.z_m[s])) for t, s in segs]
    y_mean = [float(np.mean(t.y_m[s])) for t, s in segs]
    y_sd = [float(np.std(t.y_m[s])) for t, s in segs]
    seg_t = [float(t.t_s[s.stop - 1] - t.t_s[s.start]) for t, s in segs]
    speed = [path_length_m(t, s, dims=2) / dt for (t, s), dt in zip(segs, seg_t, strict=True) if dt > 0]

    def mean(v):
        return float(np.mean(v)) if len(v) else None

    out["mean_height_m"] = mean(z_mean)
    out["mean_height_sd_m"] = mean(z_sd)
    out["mean_y_m"] = mean(y_mean)
    out["mean_y_sd_m"] = mean(y_sd)
    out["max_abs_y_m"] = max((float(np.max(np.abs(t.y_m[s]))) for t, s in segs), default=None)
    out["segment_time_s"] = mean(seg_t)
    out["mean_velocity_ms"] = mean(speed)
    out["max_velocity_ms"] = max(speed, default=None)
    out["min_velocity_ms"] = min(speed, default=None)

    attached = [t for t in trials if t.attach_index is not None and t.takeoff_index is not None]
    out["total_flight_time_s"] = mean([float(t.t_s[t.attach_index] - t.t_s[t.takeoff_index]) for t in attached])
    pts = np.array([t.attach_xy() for t in attached]).reshape(-1, 2)
    out["attach_sd_m"] = float(np.sqrt(pts.var(axis=0, ddof=1).sum())) if len(pts) >= 2 else None
    errs = [math.dist(t.attach_xy(), t.target_xy_m) for t in attached if t.target_xy_m is not None]
    out["attach_max_error_m"] = max(errs, default=None)
    out["travel_distance_m"] = mean([path_length_m(t, _flight(t)) for t in attached])

    first = [y_sd_between(t, 1.0, 2.0) for t in trials]
    switch = [y_sd_between(t, 5.0, 6.0) for t in trials]
    pairs = [(a, b) for a, b in zip(first, switch, strict=True) if a is not None and b is not None]
    if len(pairs) >= 2:
        w, p = rank_sum([a for a, _ in pairs], [b for _, b in pairs])
        out["switch_ranksum"], out["switch_p"] = w, p
    else:
        out["switch_ranksum"] = out["switch_p"] = None
    return out


# The paper's Sect. V (15 trials). max_abs_y_m: "the maximum distance was -0.40 m".
PAPER: dict[str, float | int] = {
    "success_count": 15,
    "trials": 15,
    "mean_height_m": 1.04,
    "mean_height_sd_m": 0.16,
    "mean_y_m": -0.03,
    "mean_y_sd_m": 0.11,
    "max_abs_y_m": 0.40,
    "segment_time_s": 7.4,
    "mean_velocity_ms": 0.69,
    "max_velocity_ms": 0.92,
    "min_velocity_ms": 0.57,
    "total_flight_time_s": 12.8,
    "attach_sd_m": 0.15,
    "attach_max_error_m": 0.52,
    "travel_distance_m": 7.97,
    "switch_ranksum": 209,
    "switch_p": 0.34,  # "p > 0.34"
}

REL_BAND = 0.35
NEEDS_TWO_TRIALS = ("attach_sd_m", "switch_ranksum", "switch_p")  # a spread or a test across trials
NEAR_ZERO = {"mean_y_m": 0.1}  # means near zero: an absolute band in metres


@dataclass(frozen=True)
class Row:
    name: str
    ours: float | int | None
    paper: float | int
    low: float | None
    high: float | None
    ok: bool
    note: str = ""  # said after the paper's value in the table: where it comes from, when not the paper's own
    comparable: bool = True  # false: this many trials cannot give the figure (no band, no verdict)


def expected_rank_sum(n: int) -> float:
    """The rank sum of one group of n under no difference, two groups of n: n(2n + 1)/2."""
    return n * (2 * n + 1) / 2


def compare(ours: dict, paper: dict = PAPER) -> list[Row]:
    """Each figure beside the paper's, with its band and whether ours is inside it.

    The rank sum depends on the number of trials n (it runs from n(n + 1)/2 to n(3n + 1)/2):
    with other than the paper's 15, the paper's value is scaled by the ratio of the
    no-difference expectations, n(2n + 1)/2, and the note says so. With fewer than 2 trials
    there is no rank-sum test and no spread of attach points: those rows are not comparable.
    """
    rows = []
    n_paper = int(paper.get("trials", 15))
    n_ours = ours.get("trials")
    for name, ref in paper.items():
        v = ours.get(name)
        if name == "trials":
            continue
        if name in NEEDS_TWO_TRIALS and n_ours is not None and n_ours < 2:
            note = f"of {n_paper} trials; needs 2 trials or more" if name != "switch_p" else ""
            rows.append(Row(name, v, ref, None, None, False, note, comparable=False))
            continue
        note = ""
        if name == "switch_ranksum" and n_ours not in (None, n_paper):
            note = f"the paper's {ref} of {n_paper} trials, scaled to {n_ours} by n(2n + 1)/2"
            ref = ref * expected_rank_sum(int(n_ours)) / expected_rank_sum(n_paper)
        if name == "success_count":
            low = high = float(ours.get("trials", ref))
            ok = v is not None and v == ours.get("trials")
        elif name == "switch_p":
            low, high = 0.05, 1.0
            ok = v is not None and v > 0.05
        elif name in NEAR_ZERO:
            low, high = ref - NEAR_ZERO[name], ref + NEAR_ZERO[name]
            ok = v is not None and low <= v <= high
        else:
            low, high = ref * (1 - REL_BAND), ref * (1 + REL_BAND)
            ok = v is not None and low <= v <= high
        rows.append(Row(name, v, ref, low, high, bool(ok), note))
    return rows


def table_markdown(rows: list[Row]) -> str:
    """The side-by-side table of `compare` as Markdown."""
    lines = ["| figure | ours | paper | band | in band |", "|---|---|---|---|---|"]
    for r in rows:
        ours = "—" if r.ours is None else (f"{r.ours:.3g}" if isinstance(r.ours, float) else str(r.ours))
        paper = f"{r.paper:.3g}" if isinstance(r.paper, float) else str(r.paper)
        if r.note:
            paper += f" ({r.note})"
        band = f"{r.low:.3g} – {r.high:.3g}" if r.low is not None else ""
        verdict = "n/a" if not r.comparable else ("yes" if r.ok else "NO")
        lines.append(f"| {r.name} | {ours} | {paper} | {band} | {verdict} |")
    return "\n".join(lines)
