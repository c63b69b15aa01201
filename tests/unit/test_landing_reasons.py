"""Why an explorer landed, from its brain's modes (swarmbed/tools/summary.py): summary.json and the floor sweep."""

from types import SimpleNamespace

from swarmbed.tools.summary import landings_by_reason


def landed(tick, *robots):
    return SimpleNamespace(kind="landed", tick=tick, robots=list(robots))


def test_a_landing_is_named_by_the_mode_that_says_why_else_by_what_it_was_doing():
    modes = {
        1: [(10, "takeoff"), (20, "waypoint"), (30, "idle"), (40, "idle")],  # no signal: idle
        2: [(10, "waypoint"), (20, "failsafe"), (25, "landing")],  # nothing heard: fail-safe
        3: [(10, "waypoint"), (20, "perch_climb"), (30, "landing"), (35, "down")],  # e.g. a low battery
        4: [(10, "waypoint"), (20, "idle"), (30, "waypoint"), (40, "landing")],  # idle once, then flew again
    }

    def modes_of(k, tick):
        return [m for t, m in modes.get(k, []) if t <= tick]

    events = [landed(45, 1), landed(30, 2), landed(40, 3), landed(45, 4), landed(5, 9)]
    events.append(SimpleNamespace(kind="perched", tick=50, robots=[5]))
    assert landings_by_reason(events, modes_of) == {
        "failsafe (no beacon heard)": 1,
        "idle (its beacon had no signal)": 1,
        "perch_climb": 1,
        "unknown": 1,  # no telemetry before it touched down
        "waypoint": 1,
    }
