"""Per-run credentials and the router configuration generated from them (no Zenoh session here)."""

from __future__ import annotations

import json
import stat

import pytest

from swarmbed.core import credentials, wire
from swarmbed.core.credentials import CredentialsError, Secret
from swarmbed.core.scenario import load
from swarmbed.core.wire import Keys
from swarmbed.tools import router


@pytest.fixture
def scenario():
    return load("minimal")


def mode(path) -> int:
    return stat.S_IMODE(path.stat().st_mode)


def test_every_process_has_a_user_and_passwords_are_fresh(scenario):
    a, b = credentials.generate(scenario), credentials.generate(scenario)
    assert set(a) == {"router", "world", "radio", "recorder", "control", "viewer"} | {
        f"robot-{k}" for k in scenario.robot_ids
    }
    assert all(len(p) >= 32 for p in a.values())
    assert len(set(a.values())) == len(a), "two users share a password"
    assert not set(a.values()) & set(b.values()), "a second run reuses a password"


def test_write_lays_out_private_files_and_load_secret_reads_them(tmp_path, scenario):
    creds = credentials.generate(scenario)
    path = credentials.write(tmp_path, creds)
    assert path == tmp_path / "credentials.json" and json.loads(path.read_text()) == creds
    assert mode(path) == 0o600
    assert mode(tmp_path / "secrets") == 0o700
    for user, password in creds.items():
        p = credentials.secret_path(tmp_path, user)
        assert mode(p) == 0o600
        assert credentials.load_secret(p) == Secret(user, password)
    assert credentials.load(path) == creds


def test_rewriting_keeps_files_private_even_if_loosened(tmp_path, scenario):
    path = credentials.write(tmp_path, credentials.generate(scenario))
    path.chmod(0o644)
    credentials.write(tmp_path, credentials.generate(scenario))
    assert mode(path) == 0o600


def test_secret_repr_hides_the_password():
    assert "hunter2" not in repr(Secret("world", "hunter2"))


@pytest.mark.parametrize(
    "text, fragment",
    [
        ("not json", "not valid JSON"),
        ('{"user": "world"}', "expected"),
        ('{"user": "world", "password": ""}', "non-empty"),
        ('["world", "pw"]', "expected"),
    ],
)
def test_load_secret_says_what_is_wrong(tmp_path, text, fragment):
    p = tmp_path / "s.json"
    p.write_text(text)
    with pytest.raises(CredentialsError, match=fragment) as err:
        credentials.load_secret(p)
    assert str(p) in str(err.value)


def test_missing_secret_file_names_it(tmp_path):
    with pytest.raises(CredentialsError, match="no such"):
        credentials.load_secret(tmp_path / "nope.json")


def test_credentials_with_a_colon_are_refused(tmp_path):
    p = tmp_path / "credentials.json"
    p.write_text(json.dumps({"world": "a:b"}))
    with pytest.raises(CredentialsError, match="':'"):
        credentials.load(p)


# -- the router configuration generated from the scenario and the credentials -------------


def _rules_for(acl, user):
    policy = next(p for p in acl["policies"] if p["id"] == user)
    by_id = {r["id"]: r for r in acl["rules"]}
    return [by_id[r] for r in policy["rules"]]


def _allowed(acl, user, message, flow):
    return sorted(
        k for r in _rules_for(acl, user) if message in r["messages"] and flow in r["flows"] for k in r["key_exprs"]
    )


def test_acl_is_default_deny_and_a_robot_gets_only_its_own_keys(scenario):
    creds = credentials.generate(scenario)
    acl = router.access_control(scenario, "r", creds)
    k = Keys("r")
    assert acl["enabled"] and acl["default_permission"] == "deny"
    assert _allowed(acl, "robot-1", "put", "ingress") == sorted([k.cmd(1), k.tx(1), k.telemetry(1)])
    assert _allowed(acl, "robot-1", "declare_subscriber", "ingress") == sorted([k.sense(1), k.rx(1), k.clock])
    assert _allowed(acl, "robot-1", "put", "egress") == sorted([k.sense(1), k.rx(1), k.clock])
    assert _allowed(acl, "robot-1", "liveliness_token", "ingress") == [k.alive("robot/1")]
    assert _allowed(acl, "robot-1", "declare_subscriber", "egress") == []  # nobody's subscriptions are told to it
    every_key = [key for r in _rules_for(acl, "robot-1") for key in r["key_exprs"]]
    assert not [key for key in every_key if "*" in key], "a robot's rules must not contain wildcards"


def test_acl_subjects_are_the_users(scenario):
    creds = credentials.generate(scenario)
    acl = router.access_control(scenario, "r", creds)
    names = {s["id"]: s for s in acl["subjects"]}
    for user in credentials.users(scenario):
        assert names[user]["usernames"] == [user]
    assert router.router_zid(creds["router"], "r", 0) not in names["router-zids"]["zids"]
    assert router.router_zid(creds["router"], "r", 1) in names["router-zids"]["zids"]


def test_acl_refuses_credentials_of_another_scenario(scenario):
    creds = credentials.generate(scenario)
    del creds["robot-1"]
    with pytest.raises(CredentialsError, match="robot-1"):
        router.access_control(scenario, "r", creds)


def test_router_zids_are_valid_distinct_and_depend_on_the_password():
    ids = {router.router_zid("pw", "run", i) for i in range(router.MAX_MESH_ROUTERS)}
    assert len(ids) == router.MAX_MESH_ROUTERS
    assert all(len(z) == 32 and z[0] != "0" and int(z, 16) for z in ids)
    assert router.router_zid("other", "run", 0) not in ids


def test_tx_size_limit_passes_every_legal_tx_and_little_more(scenario):
    n = scenario.radio.max_payload_bytes
    limit = router.tx_size_limit_bytes(n)
    widest_legal = wire.encode(wire.Tx(tick=2**64 - 1, medium=wire.Medium.IR, dest=65_000, payload=bytes(n)), 2**32 - 1)
    assert len(widest_legal) <= limit <= len(widest_legal) + router.LPF_SLACK_BYTES
    # the most a sender can smuggle past the filter, with the narrowest other fields
    smallest = [
        p for p in range(n, n + 64) if len(wire.encode(wire.Tx(tick=0, medium=0, dest=0, payload=bytes(p)))) <= limit
    ]
    assert n <= max(smallest) <= n + 20
    lpf = router.low_pass_filter(scenario, "r")[0]
    assert lpf["key_exprs"] == [Keys("r").tx("*")] and lpf["size_limit"] == limit and lpf["flows"] == ["ingress"]


def test_dictionary_file_is_private_and_complete(tmp_path, scenario):
    creds = credentials.generate(scenario)
    p = router.write_dictionary(tmp_path / router.DICTIONARY_FILE, creds)
    assert mode(p) == 0o600
    lines = p.read_text().splitlines()
    assert sorted(lines) == sorted(f"{u}:{pw}" for u, pw in creds.items())
    assert not list(tmp_path.glob(".*tmp")), "the temporary file was left behind"


def test_the_viewer_only_reads(scenario):
    acl = router.access_control(scenario, "r", credentials.generate(scenario))
    assert _allowed(acl, "viewer", "put", "ingress") == []
    assert _allowed(acl, "viewer", "liveliness_token", "ingress") == []
    k = Keys("r")
    assert _allowed(acl, "viewer", "put", "egress") == sorted([k.truth, k.events, k.clock, k.telemetry("*")])
