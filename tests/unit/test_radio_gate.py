"""The pure gate: packet-level admission and per-link reasons (swarmbed.radio.gate)."""

import ast
import importlib
import math
from pathlib import Path

import numpy as np
import pytest
from hypothesis import given
from hypothesis import strategies as st

from swarmbed.core.radio_params import Loss, RadioParams
from swarmbed.core.scenario import ConfigError, loads
from swarmbed.core.wire import Medium
from swarmbed.radio.gate import COUNTED, Reason, admit, gate, offered
from swarmbed.radio.loss import make_loss

P = RadioParams()
CORE = (
    "swarmbed.core.radio_params",
    "swarmbed.radio.propagation",
    "swarmbed.radio.loss",
    "swarmbed.radio.gate",
    "swarmbed.radio.channel",
)


def one_link(**over):
    """Reasons of one packet to three receivers: [sender itself, a near one, a far one]."""
    args = dict(
        medium=np.array([Medium.RADIO]),
        recipient=np.array([[False, True, True]]),
        distance_m=np.array([[0.0, 3.0, 20.0]]),
        walls_crossed=np.zeros((1, 3), dtype=int),
        receiver_alive=np.ones(3, dtype=bool),
        blackout=np.zeros((1, 3), dtype=bool),
        partitioned=np.zeros((1, 3), dtype=bool),
        loss_p=np.zeros((1, 3)),
        u=None,
        params=P,
    )
    args.update(over)
    return [Reason(r) for r in gate(**args)[0]]


@given(st.integers(0, 64))
def test_payload_over_max_is_never_admitted(n):
    assert (admit(n, Medium.RADIO, P) is None) == (n <= 10)
    assert admit(n, Medium.IR, P) == (None if n <= 10 else Reason.OVERSIZED)


def test_unknown_medium_is_refused():
    assert admit(4, 7, P) == Reason.BAD_MEDIUM


def test_reasons_in_free_space():
    assert one_link() == [Reason.NOT_RECIPIENT, Reason.DELIVERED, Reason.OUT_OF_RANGE]


def test_a_wall_blocks_ir_but_only_attenuates_radio():
    walls = np.array([[0, 1, 1]])
    assert one_link(medium=np.array([Medium.IR]), walls_crossed=walls)[1] == Reason.BLOCKED_BY_WALL
    assert one_link(walls_crossed=walls)[1] == Reason.DELIVERED  # 3 m < 15 m × 0.5
    opaque = RadioParams(radio_wall_factor=0.0)
    assert one_link(walls_crossed=walls, params=opaque)[1] == Reason.BLOCKED_BY_WALL


def test_faults_are_blamed_only_for_links_the_medium_reached():
    cut = np.ones((1, 3), dtype=bool)
    assert one_link(blackout=cut) == [Reason.NOT_RECIPIENT, Reason.BLACKOUT, Reason.OUT_OF_RANGE]
    assert one_link(partitioned=cut) == [
        Reason.NOT_RECIPIENT,
        Reason.PARTITIONED,
        Reason.OUT_OF_RANGE,
    ]
    dead = np.array([True, False, False])
    assert one_link(receiver_alive=dead, blackout=cut) == [
        Reason.NOT_RECIPIENT,
        Reason.DEAD_RECEIVER,
        Reason.OUT_OF_RANGE,
    ]


def test_loss_draw_against_the_link_probability():
    p = np.full((1, 3), 0.3)
    assert one_link(loss_p=p, u=np.array([[0.0, 0.29, 0.0]]))[1] == Reason.LOST
    assert one_link(loss_p=p, u=np.array([[0.0, 0.31, 0.0]]))[1] == Reason.DELIVERED


def test_distance_loss_joins_the_model_loss():
    faded = RadioParams(loss=Loss(distance_start_frac=0.0))  # 3 m of 15: fade 0.2
    p = np.full((1, 3), 0.5)  # together: 1 - 0.5 × 0.8 = 0.6
    assert one_link(loss_p=p, u=np.full((1, 3), 0.59), params=faded)[1] == Reason.LOST
    assert one_link(loss_p=p, u=np.full((1, 3), 0.61), params=faded)[1] == Reason.DELIVERED


def test_offered_is_what_reached_the_loss_draw():
    r = np.array([Reason.DELIVERED, Reason.LOST, Reason.BLACKOUT, Reason.OUT_OF_RANGE, Reason.NOT_RECIPIENT])
    assert offered(r).tolist() == [True, True, False, False, False]


def test_counter_names_are_the_documented_ones():
    labels = {r.label for r in COUNTED}
    assert {
        "delivered",
        "out_of_range",
        "blocked_by_wall",
        "oversized",
        "lost",
        "over_budget",
        "partitioned",
        "blackout",
        "unknown_sender",
        "dead_receiver",
    } <= labels
    assert "not_recipient" not in labels


@pytest.mark.parametrize("module", CORE)
def test_core_imports_no_middleware_clock_or_global_randomness(module):
    src = Path(importlib.import_module(module).__file__).read_text()
    names = set()
    for node in ast.walk(ast.parse(src)):
        if isinstance(node, ast.Import):
            names |= {a.name.split(".")[0] for a in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module.split(".")[0])
    assert not names & {"zenoh", "asyncio", "mcap", "rerun", "time", "random"}, names


@pytest.mark.parametrize(
    "table, field",
    [
        ("latency_ticks = 0", "latency_ticks"),
        ("jitter_ticks = -1", "jitter_ticks"),
        ("radio_wall_factor = 2.0", "radio_wall_factor"),
        ("budget_pps = 0", "budget_pps"),
        ("[radio.loss]\np = 1.5", "radio.loss.p"),
    ],
)
def test_bad_radio_parameters_name_the_field(table, field):
    with pytest.raises(ConfigError, match=field.replace(".", r"\.")):
        loads(f"[radio]\n{table}\n", "bad.toml")


@pytest.mark.parametrize(
    "distance_m, fade_p",
    [
        (9.0, 0.2),  # the fade starts at 0.5 × 15 m = 7.5 m: (9 - 7.5) / 7.5
        (12.0, 0.6),  # (12 - 7.5) / 7.5
    ],
)
def test_distance_loss_delivers_at_the_rate_the_model_says(distance_m, fade_p):
    """Bernoulli p = 0.1 and a linear fade from half the range: a link delivers with
    (1 - p)(1 - fade), within 5 sigma of a binomial over 40 000 seeded links."""
    params = RadioParams(loss=Loss(model="bernoulli", p=0.1, distance_start_frac=0.5))
    model = make_loss(params.loss)
    packets, receivers = 200, 200
    senders, receiver_ids = np.arange(packets), np.arange(packets, packets + receivers)
    shape = (packets, receivers)
    reasons = gate(
        medium=np.full(packets, Medium.RADIO),
        recipient=np.ones(shape, dtype=bool),
        distance_m=np.full(shape, distance_m),
        walls_crossed=np.zeros(shape, dtype=int),
        receiver_alive=np.ones(receivers, dtype=bool),
        blackout=np.zeros(shape, dtype=bool),
        partitioned=np.zeros(shape, dtype=bool),
        loss_p=model.loss_p(senders, receiver_ids),
        u=np.random.default_rng(20260).random(shape),
        params=params,
    )
    assert set(np.unique(reasons).tolist()) == {Reason.DELIVERED, Reason.LOST}
    n = reasons.size
    expected = (1.0 - 0.1) * (1.0 - fade_p)
    sigma = math.sqrt(expected * (1.0 - expected) / n)
    delivered = float(np.mean(reasons == Reason.DELIVERED))
    assert abs(delivered - expected) < 5 * sigma, (delivered, expected, sigma)
