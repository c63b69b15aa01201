"""The argparse types of the list-valued options: the value, or a message saying what was wrong."""

from __future__ import annotations

import argparse

import pytest

from swarmbed.tools import cli_types as t


@pytest.mark.parametrize(
    ("fn", "text", "value"),
    [
        (t.robot_ids, "3,4, 5", (3, 4, 5)),
        (t.robot_ids, "", ()),
        (t.sizes, "10,50,100", [10, 50, 100]),
        (t.numbers, "5,7.5", [5.0, 7.5]),
        (t.area, "0,-1.5,4,4", (0.0, -1.5, 4.0, 4.0)),
        (t.groups, "0,1,2/3,4", [[0, 1, 2], [3, 4]]),
    ],
)
def test_a_good_option_parses(fn, text, value):
    assert fn(text) == value


@pytest.mark.parametrize(
    ("fn", "text", "says"),
    [
        (t.robot_ids, "abc", "'abc' is not a robot id"),
        (t.robot_ids, "3,-1", "-1 is negative"),
        (t.sizes, "abc", "expected sizes like 10,50,100"),
        (t.sizes, "10,0", "0 robots"),
        (t.sizes, "", "no size"),
        (t.numbers, "5,nan", "not a finite number"),
        (t.numbers, "5,-2", "expected numbers > 0"),
        (t.area, "0,0,4", "has 3 number(s), expected 4"),
        (t.area, "0,0,4,x", "'x' is not a number"),
        (t.area, "0,5,4,4", "y_min 5 > y_max 4"),
        (t.groups, "0,1//2", "an empty group"),
        (t.groups, "0,1/1,2", "robot 1 is in more than one group"),
    ],
)
def test_a_bad_option_says_what_was_wrong(fn, text, says):
    with pytest.raises(argparse.ArgumentTypeError) as e:
        fn(text)
    assert says in str(e.value) and repr(text) in str(e.value)
