"""Which beacon the explorer references (paper, Sect. III-A.3).

The closest beacon has the best signal, but the IR sensor is unreliable when one robot is
nearly straight above the other, so an explorer references "the closest beacon in the
opposite direction of the flight", never the one overhead. When it passes in front of
another beacon (that beacon falls behind it along the flight), that beacon becomes the
closest one behind, and the explorer switches to it and takes its navigation signal.

Everything here is in the explorer's own frame, from its own IR detections: a beacon at
range r, bearing α, elevation ε lies at p^e = (r_h cos α, -r_h sin α) (eq. 2). The flight
direction u^e is the current leg's direction rotated into the explorer frame.
"""

from __future__ import annotations

import math
from dataclasses import dataclass

import numpy as np

from swarmbed.agent.frames import beacon_in_explorer


@dataclass(frozen=True)
class Sighting:
    """One IR detection of a robot known to be a beacon."""

    beacon_id: int
    range_m: float
    bearing_rad: float
    elevation_rad: float

    @property
    def p_e(self) -> np.ndarray:
        return beacon_in_explorer(self.range_m, self.bearing_rad, self.elevation_rad)


def overhead(s: Sighting, max_elevation_rad: float) -> bool:
    """Nearly straight above or below: its bearing cannot be trusted."""
    return abs(s.elevation_rad) > max_elevation_rad


def along_flight_m(s: Sighting, flight_dir_e: np.ndarray) -> float:
    """How far ahead (> 0) or behind (< 0) the beacon lies along the flight direction."""
    r_h = s.range_m * math.cos(s.elevation_rad)
    return r_h * math.cos(s.bearing_rad) * float(flight_dir_e[0]) - r_h * math.sin(s.bearing_rad) * float(
        flight_dir_e[1]
    )


def select_reference(
    current: int | None,
    sightings: list[Sighting],
    flight_dir_e: np.ndarray | None,
    *,
    switch_margin_m: float,
    max_elevation_rad: float,
) -> int | None:
    """The beacon to reference now.

    - Overhead beacons never qualify.
    - Without a flight direction (not yet flying a leg): the closest beacon.
    - Otherwise the closest beacon behind the explorer; a beacon other than the current one
      must be at least `switch_margin_m` behind (the explorer has passed in front of it),
      so noise at the switching line does not flip the reference back and forth.
    - With none behind: keep the current one if it is seen, else the closest seen.
    """
    seen = [s for s in sightings if not overhead(s, max_elevation_rad)]
    if not seen:
        return current if any(s.beacon_id == current for s in sightings) else None
    if flight_dir_e is None or math.hypot(float(flight_dir_e[0]), float(flight_dir_e[1])) < 1e-9:
        return min(seen, key=lambda s: s.range_m).beacon_id
    behind = [
        s for s in seen if along_flight_m(s, flight_dir_e) <= (0.0 if s.beacon_id == current else -switch_margin_m)
    ]
    if behind:
        return min(behind, key=lambda s: s.range_m).beacon_id
    if any(s.beacon_id == current for s in seen):
        return current
    return min(seen, key=lambda s: s.range_m).beacon_id
