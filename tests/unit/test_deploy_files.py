"""`swarmbed deploy` without Docker: compose files and manifests generated from a scenario,
checked for what they promise (who sees which secret, who connects where) and validated
against the vendored Compose and Kubernetes schemas."""

from __future__ import annotations

import copy
import json
import os
import shutil
import subprocess
import sys
from pathlib import Path

import pytest
import yaml

from swarmbed.cli import main
from swarmbed.core.scenario import load
from swarmbed.core.schema import ConfigError
from swarmbed.tools import rundir
from swarmbed.tools.deploy import (
    compose,
    containers,
    files,
    image,
    kubernetes,
    layout,
    validate,
)
from swarmbed.tools.deploy.host import DeployError


@pytest.fixture
def corridor():
    return load("paper_corridor")


def _compose(scenario, tmp_path, **kw):
    rd = rundir.prepare(scenario, tmp_path / "run", "t1")
    return rd, compose.compose_spec(scenario, rd, image="swarmbed:test", user="1000:1000", **kw)


def visible_files(spec: dict, name: str, run_dir: Path) -> set[str]:
    """The run-folder files (names relative to it) that a container of service `name` can read.

    Docker's rule: of the mounts covering a container path, the deepest wins. A tmpfs hides
    what lies under it, `/dev/null` over a file hides the file, a compose secret is a file
    mount at /run/secrets/<target>.
    """
    svc = spec["services"][name]
    mounts: list[tuple[Path, Path | None]] = []  # (container path, host path or None: masked)
    for v in svc.get("volumes", []):
        host, target = v.split(":")[:2]
        mounts.append((Path(target), None if host == "/dev/null" else Path(host)))
    mounts += [(Path(t), None) for t in svc.get("tmpfs", [])]
    for s in svc.get("secrets", []):
        mounts.append((Path("/run/secrets") / s["target"], Path(spec["secrets"][s["source"]]["file"])))

    def winner(path: Path) -> tuple[Path, Path | None]:
        covering = [m for m in mounts if path == m[0] or path.is_relative_to(m[0])]
        return max(covering, key=lambda m: len(m[0].parts))

    seen = set()
    for f in run_dir.rglob("*"):
        if not f.is_file():
            continue
        for target, host in mounts:
            if host is None:
                continue
            if host.is_dir() and f.is_relative_to(host):
                inside = target / f.relative_to(host)
            elif host == f:
                inside = target
            else:
                continue
            if winner(inside) == (target, host):
                seen.add(str(f.relative_to(run_dir)))
    return seen


def test_services_commands_and_network(corridor, tmp_path):
    rd, spec = _compose(corridor, tmp_path)
    ids = corridor.robot_ids
    assert set(spec["services"]) == {"router", "world", "radio", "recorder"} | {f"robot-{k}" for k in ids}
    net = spec["networks"]["swarm"]
    assert net["internal"] is True
    for name, svc in spec["services"].items():
        assert svc["image"] == "swarmbed:test"
        assert svc["user"] == "1000:1000"
        assert svc["init"] is True and svc["read_only"] is True
        assert "swarm" in svc["networks"]
        if name != "router":
            assert svc["depends_on"]["router"] == {"condition": "service_healthy"}
            assert svc["networks"] == ["swarm"]  # only the router is reachable from the host
    world = spec["services"]["world"]["command"]
    assert world == [
        "world",
        "--scenario",
        "/run/scenario.toml",
        "--run",
        "t1",
        "--connect",
        "tcp/router:7447",
        "--secret",
        "/run/secrets/world.json",
        "--out",
        "/run",
    ]
    assert spec["services"]["recorder"]["command"][0] == "record"
    router = spec["services"]["router"]["command"]
    assert router == [
        "router",
        "--scenario",
        "/run/scenario.toml",
        "--run",
        "t1",
        "--credentials",
        "/run/secrets/credentials.json",
        "--listen",
        "tcp/0.0.0.0:7447",
        "--index",
        "0",
    ]
    assert spec["services"]["router"]["ports"] == ["127.0.0.1::7447"]
    for k in ids:
        assert spec["services"][f"robot-{k}"]["command"] == [
            "agent",
            "--id",
            str(k),
            "--scenario",
            "/run/scenario.toml",
            "--run",
            "t1",
            "--connect",
            "tcp/router:7447",
            "--secret",
            f"/run/secrets/robot-{k}.json",
        ]
        assert spec["services"][f"robot-{k}"]["labels"]["swarmbed.robot"] == str(k)
    assert set(spec["services"]["world"]["depends_on"]) == {"router", "recorder", "radio"}
    assert spec["x-swarmbed"]["run"] == "t1" and spec["x-swarmbed"]["run_dir"] == str(rd.path.resolve())


def test_each_service_sees_only_its_own_secret(corridor, tmp_path):
    rd, spec = _compose(corridor, tmp_path)
    every_secret = {str(p.relative_to(rd.path)) for p in (rd.path / "secrets").glob("*.json")}
    assert len(every_secret) >= len(corridor.robot_ids) + 3
    for name in spec["services"]:
        seen = visible_files(spec, name, rd.path)
        if name == "router":
            assert seen == {"scenario.toml", "credentials.json"}  # the whole credentials, and no folder
            assert "/run/secrets" in spec["services"]["router"]["tmpfs"]  # where its dictionary goes
            continue
        user = name
        assert seen & every_secret == {f"secrets/{user}.json"}, name
        assert "credentials.json" not in seen, name
        if name.startswith("robot-"):
            assert seen == {"scenario.toml", f"secrets/{user}.json"}  # nothing else of the run folder
        else:
            assert {"scenario.toml", "run.json"} <= seen
    # and the masks are what make it so: without them the world would see everything
    unmasked = copy.deepcopy(spec)
    world = unmasked["services"]["world"]
    world["tmpfs"] = ["/tmp"]
    world["volumes"] = [v for v in world["volumes"] if not v.startswith("/dev/null")]
    assert every_secret | {"credentials.json"} <= visible_files(unmasked, "world", rd.path)


def test_secret_files_point_into_the_run_folder(corridor, tmp_path):
    rd, spec = _compose(corridor, tmp_path)
    assert Path(spec["secrets"].pop("credentials")["file"]) == rd.credentials.resolve()
    for user, s in spec["secrets"].items():
        assert Path(s["file"]) == rd.secret(user).resolve()
        assert json.loads(Path(s["file"]).read_text())  # the file exists and is JSON


def test_compose_validates_against_the_compose_spec(corridor, tmp_path):
    _rd, spec = _compose(corridor, tmp_path, zones=1)
    assert validate.validate_compose(spec) == []
    bad = copy.deepcopy(spec)
    bad["services"]["world"]["depends_onn"] = ["router"]
    bad["services"]["radio"]["init"] = "yes"
    errors = validate.validate_compose(bad)
    assert any("depends_onn" in e for e in errors) and any("services/radio/init" in e for e in errors)


def test_two_zones_mesh_the_routers(corridor, tmp_path):
    sc = corridor.with_robot_count(6)
    _rd, spec = _compose(sc, tmp_path, zones=2)
    assert validate.validate_compose(spec) == []
    r1 = spec["services"]["router-1"]["command"]
    assert r1[r1.index("--connect") + 1] == "tcp/router:7447"
    assert r1[r1.index("--index") + 1] == "1"
    assert "--connect" not in spec["services"]["router"]["command"]
    zone_of = {
        k: spec["services"][f"robot-{k}"]["command"][spec["services"][f"robot-{k}"]["command"].index("--connect") + 1]
        for k in sc.robot_ids
    }
    assert sorted(zone_of.values()) == ["tcp/router-1:7447"] * 3 + ["tcp/router:7447"] * 3
    assert spec["services"]["router-1"]["networks"] == ["swarm"]  # only zone 0 is published


@pytest.mark.parametrize("n,zones,sizes", [(3, 1, [3]), (7, 2, [4, 3]), (10, 3, [4, 3, 3]), (2, 2, [1, 1])])
def test_zones_split_contiguously(n, zones, sizes):
    groups = layout.zones_of(range(n), zones)
    assert [len(g) for g in groups] == sizes
    assert [k for g in groups for k in g] == list(range(n))


def test_zones_refuse_nonsense():
    with pytest.raises(Exception, match="--zones 0"):
        layout.zones_of(range(3), 0)
    with pytest.raises(Exception, match="more zones"):
        layout.zones_of(range(2), 3)


def test_write_compose_and_cli(tmp_path):
    out = tmp_path / "run"
    file = tmp_path / "c" / "compose.yaml"
    assert (
        main(
            [
                "deploy",
                "compose",
                "minimal",
                "--robots",
                "3",
                "--seed",
                "7",
                "--duration",
                "2",
                "-o",
                str(file),
                "--out",
                str(out),
                "--image",
                "swarmbed:test",
            ]
        )
        == 0
    )
    spec = yaml.safe_load(file.read_text())
    assert validate.validate_compose(spec) == []
    assert {f"robot-{k}" for k in range(3)} <= set(spec["services"])
    meta = json.loads((out / "run.json").read_text())
    assert meta["backend"] == "docker" and meta["compose_project"] == spec["x-swarmbed"]["project"]
    sc = load(out / "scenario.toml")
    assert (sc.seed, sc.duration_s, len(sc.robot_ids)) == (7, 2.0, 3)


def test_manifests_validate_and_map_ordinals_to_robot_ids(tmp_path):
    sc = load("paper_corridor").with_robot_count(7)
    rd = rundir.prepare(sc, tmp_path / "run", "k1")
    docs, secrets = kubernetes.k8s_manifests(sc, rd, image="swarmbed:test", zones=2)
    for d in docs + secrets:
        assert validate.validate_k8s(d) == [], (d["kind"], d["metadata"]["name"])
    sets = [d for d in docs if d["kind"] == "StatefulSet"]
    covered = []
    for s in sets:
        start, n = s["spec"]["ordinals"]["start"], s["spec"]["replicas"]
        covered += list(range(start, start + n))
        secret = next(x for x in secrets if x["metadata"]["name"] == s["metadata"]["name"])
        assert set(secret["stringData"]) == {f"robot-{k}.json" for k in range(start, start + n)}
        args = s["spec"]["template"]["spec"]["containers"][0]["args"]
        assert args[:3] == ["agent", "--id", "$(ROBOT_ID)"]
        zone = s["metadata"]["labels"]["swarmbed.io/zone"]
        assert s["spec"]["template"]["spec"]["nodeSelector"] == {"swarmbed.io/zone": zone}
    assert sorted(covered) == list(sc.robot_ids)
    routers = {d["metadata"]["name"]: d for d in docs if d["kind"] == "Deployment"}
    assert set(routers) == {"router", "router-1"}
    r1 = routers["router-1"]["spec"]["template"]["spec"]["containers"][0]["args"]
    assert r1[r1.index("--connect") + 1] == "tcp/router:7447"
    job = next(d for d in docs if d["kind"] == "Job")
    assert [c["name"] for c in job["spec"]["template"]["spec"]["containers"]] == ["recorder", "radio", "world"]


def test_manifest_validation_catches_mistakes(tmp_path):
    sc = load("minimal")
    rd = rundir.prepare(sc, tmp_path / "run", "k2")
    docs, _secrets = kubernetes.k8s_manifests(sc, rd)
    sts = copy.deepcopy(next(d for d in docs if d["kind"] == "StatefulSet"))
    sts["spec"]["template"]["spec"]["containers"][0]["imagePullPolicyy"] = "Never"
    del sts["spec"]["selector"]
    errors = validate.validate_k8s(sts)
    assert any("imagePullPolicyy" in e for e in errors) and any("selector" in e for e in errors)
    assert validate.validate_k8s({"kind": "CronJob"})[0].startswith("kind 'CronJob' has no vendored schema")


def test_write_manifests_cli(tmp_path):
    out = tmp_path / "k8s"
    assert main(["deploy", "manifests", "minimal", "--zones", "2", "-o", str(out)]) == 0
    docs = list(yaml.safe_load_all((out / "swarmbed.yaml").read_text()))
    secrets = list(yaml.safe_load_all((out / "secrets.yaml").read_text()))
    assert {d["kind"] for d in docs} >= {"Namespace", "ConfigMap", "Deployment", "Service", "StatefulSet", "Job"}
    assert all(d["kind"] == "Secret" for d in secrets)
    assert (out / "secrets.yaml").stat().st_mode & 0o077 == 0
    assert "password" not in (out / "swarmbed.yaml").read_text().lower()


def test_shipped_manifests_are_valid_and_current(tmp_path):
    """swarmbed/tools/deploy/data/k8s/swarmbed.yaml is the example of its README.md beside it: valid, and laid out
    as the generator lays it out today (the scenario text in its ConfigMap may lag behind
    the parameters' defaults: that is data, not layout)."""
    shipped = list(yaml.safe_load_all(files.data("k8s", "swarmbed.yaml").read_text()))
    for d in shipped:
        assert validate.validate_k8s(d) == [], (d["kind"], d["metadata"]["name"])
    kubernetes.write_manifests(load("paper_corridor"), tmp_path, run_name="corridor", zones=2)
    fresh = list(yaml.safe_load_all((tmp_path / "swarmbed.yaml").read_text()))

    def without_meta(docs):
        docs = copy.deepcopy(docs)
        for d in docs:
            if d["kind"] == "ConfigMap":
                d["data"] = sorted(d["data"])
        return docs

    assert without_meta(shipped) == without_meta(fresh), (
        "data/k8s/swarmbed.yaml is stale: regenerate it as data/k8s/README.md says"
    )


def test_debian_mirror_from_apt_sources(tmp_path):
    (tmp_path / "sources.list.d").mkdir()
    (tmp_path / "sources.list.d" / "debian.sources").write_text(
        "Types: deb\n# http://snapshot.example/archive\nURIs: http://mirror.example/debian\n"
        "Suites: bookworm bookworm-updates\nComponents: main\n\n"
        "Types: deb\nURIs: http://mirror.example/debian-security\nSuites: bookworm-security\nComponents: main\n"
    )
    assert image.debian_mirror(tmp_path) == "http://mirror.example/debian"
    empty = tmp_path / "none"
    empty.mkdir()
    assert image.debian_mirror(empty) == "http://deb.debian.org/debian"
    (empty / "sources.list").write_text("deb http://old.example/debian bookworm main\n")
    assert image.debian_mirror(empty) == "http://old.example/debian"


def test_base_recipe_key_follows_the_recipe():
    a = image.BaseRecipe("http://m/debian")
    assert a.key == image.BaseRecipe("http://m/debian").key
    assert a.key != image.BaseRecipe("http://m/debian", include=("python3",)).key
    assert a.tag == f"swarmbed-base:{a.key}"
    argv = a.mmdebstrap_argv(Path("r.tar"))
    assert argv[:3] == ["mmdebstrap", "--variant=apt", "--include=python3,python3-venv,ca-certificates"]
    assert argv[-3:] == ["bookworm", "r.tar", "http://m/debian"]


def test_runtime_requirements_pin_the_venv():
    import importlib.metadata as md

    pins = dict(p.split("==") for p in image.runtime_requirements())
    assert pins["eclipse-zenoh"] == md.version("eclipse-zenoh")
    assert pins["numpy"] == md.version("numpy")
    assert "pytest" not in pins and "swarmbed" not in pins  # test extras and the project itself stay out
    in_image = dict(p.split("==") for p in image.runtime_requirements(leave_out=image.IMAGE_LEAVES_OUT))
    # the viewer and the plots stay out of the image, and what only they need (pyarrow) with them;
    # what a run's processes import stays in, also when only a left-out package named it too
    assert "rerun-sdk" in pins and "pyarrow" in pins
    assert not {"rerun-sdk", "pyarrow", "matplotlib", "pillow"} & set(in_image)
    assert {"eclipse-zenoh", "numpy", "scipy", "mcap", "zstandard", "uvloop", "pymunk"} <= set(in_image)
    assert all(in_image[n] == pins[n] for n in in_image)


def test_image_pins_come_from_the_lock(tmp_path):
    lock = tmp_path / "constraints.txt"
    lock.write_text("# a lock\nNumPy==1.0.0\neclipse_zenoh==0.9  # old\n")
    assert image.locked_pins(["numpy==2.4.6", "eclipse-zenoh==1.10.2"], lock) == ["numpy==1.0.0", "eclipse-zenoh==0.9"]
    with pytest.raises(DeployError, match="no pin for scipy.*make lock"):
        image.locked_pins(["scipy==1.17.1"], lock)
    # the shipped lock names every runtime dependency of the image
    shipped = image.CHECKOUT / "constraints.txt"
    in_image = image.runtime_requirements(leave_out=image.IMAGE_LEAVES_OUT)
    assert image.locked_pins(in_image, shipped) == in_image  # and this venv was installed from it


def test_fault_plan_is_the_launchers(tmp_path):
    """Containers lose the same robots at the same ticks as local processes do: one schedule."""
    from swarmbed.core import faults
    from swarmbed.core.scenario import Fault
    from swarmbed.tools.launcher import LocalRun

    sc = (
        load("minimal")
        .with_robot_count(6)
        .replace(
            faults=(
                Fault(time_s=1.0, kind="kill", robots=(1,)),
                Fault(time_s=2.0, kind="freeze", fraction=0.5, duration_s=1.5),
                Fault(time_s=3.0, kind="restart", robots=(2,)),
                Fault(time_s=1.0, kind="radio_blackout", robots=(3,), duration_s=1.0),
                Fault(time_s=4.0, kind="kill", fraction=0.5),
            )
        )
    )
    plan = containers.fault_plan(sc)
    assert [(p.tick, p.kind) for p in plan] == [(50, "kill"), (100, "freeze"), (150, "restart"), (200, "kill")]
    assert plan[0].robots == (1,) and plan[2].robots == (2,) and plan[2].end_tick == 150 + 50
    freeze = plan[1]
    assert len(freeze.robots) == 2 and 0 not in freeze.robots  # the base is never drawn
    assert freeze.freeze_s == 1.5 and freeze.end_tick is None  # thawed on the wall clock
    # a fraction is drawn per entry: the same robots as faults.targets, hence as a local run
    assert freeze.robots == faults.targets(sc, 1) and plan[3].robots == faults.targets(sc, 4)
    assert LocalRun(sc, tmp_path / "local", listen="tcp/127.0.0.1:1").plan == plan


def test_the_wheel_ships_every_module_and_scenario_and_finds_them_installed(tmp_path):
    """What the project's wheel installs — setuptools' build_py makes its contents; run here
    offline on the clean copy `build_project_wheel` makes — holds every module of the
    checkout and every scenarios/*.toml, and installed so, with no checkout beside it (the
    docker image), `load("hall")` finds the shipped scenario."""
    src = tmp_path / "src"
    shutil.copytree(image.CHECKOUT, src, ignore=image.SOURCE_IGNORE, symlinks=True)
    lib = tmp_path / "site-packages"
    out = subprocess.run(
        [sys.executable, "-c", "import setuptools; setuptools.setup()", "-q", "build_py", "-d", str(lib)],
        cwd=src,
        capture_output=True,
        text=True,
        timeout=120,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    built = {p.relative_to(lib).as_posix() for p in lib.rglob("*") if p.is_file()}
    scenarios = sorted(p.name for p in (image.CHECKOUT / "scenarios").glob("*.toml"))
    assert "hall.toml" in scenarios
    assert {f"swarmbed/scenarios/{n}" for n in scenarios} <= built, sorted(built)[:20]
    modules = {p.relative_to(src).as_posix() for p in (src / "swarmbed").rglob("*.py")}
    assert (
        len(modules) > 80 and modules - built == set()
    )  # pyproject.toml lists the packages: a new one must be added there
    assert {name.split("/")[0] for name in built} == {"swarmbed"}  # one top-level package: no `agent` in site-packages

    probe = (
        "import swarmbed, swarmbed.core.scenario as s; print(swarmbed.__file__); print(s.SCENARIO_DIR); "
        "print(s.load('hall').name, len(s.load('paper_corridor.toml').robots))"
    )
    run = subprocess.run(
        [sys.executable, "-c", probe],
        cwd=tmp_path,
        capture_output=True,
        text=True,
        timeout=120,
        env={**os.environ, "PYTHONPATH": str(lib)},
    )
    assert run.returncode == 0, run.stderr[-2000:]
    where, folder, loaded = run.stdout.split("\n")[:3]
    assert Path(where).is_relative_to(lib)  # the installed copy, not the checkout's
    assert Path(folder) == lib / "swarmbed" / "scenarios"
    assert loaded.startswith("hall ")


def _controllers(tmp_path, name="my_controllers"):
    folder = tmp_path / name
    folder.mkdir(parents=True)
    (folder / "tiny.py").write_text("NAME = 'tiny'\n")
    return folder


def test_a_controller_folder_is_mounted_read_only_in_the_robots_alone(corridor, tmp_path):
    ctl = _controllers(tmp_path)
    target = f"/mnt/swarmbed/controllers/{ctl.name}"
    rd, spec = _compose(
        corridor, tmp_path, controller_paths=[ctl], image_controller_path="/opt/swarmbed/controllers/baked"
    )
    assert validate.validate_compose(spec) == []
    for name, svc in spec["services"].items():
        mounts = [v for v in svc.get("volumes", []) if v.startswith(f"{ctl}:")]
        if name.startswith("robot-"):
            assert mounts == [f"{ctl}:{target}:ro"], name
            # the mounted folder first, then what the image bakes in (`deploy image --with`)
            assert svc["environment"]["SWARMBED_CONTROLLER_PATH"] == f"{target}:/opt/swarmbed/controllers/baked"
        else:
            assert not mounts and "SWARMBED_CONTROLLER_PATH" not in svc["environment"], name
    # a robot still sees nothing of the run folder but the scenario and its own secret
    assert visible_files(spec, "robot-1", rd.path) == {"scenario.toml", "secrets/robot-1.json"}
    _rd, plain = _compose(corridor, tmp_path / "plain")
    assert "SWARMBED_CONTROLLER_PATH" not in plain["services"]["robot-1"]["environment"]


def test_controller_folders_that_cannot_be_mounted_are_refused(corridor, tmp_path):
    with pytest.raises(ConfigError, match="not a folder"):
        layout.controller_folders([tmp_path / "missing"], "/x")
    a, b = _controllers(tmp_path / "a", "ctl"), _controllers(tmp_path / "b", "ctl")
    with pytest.raises(ConfigError, match="two named 'ctl'"):
        layout.controller_folders([a, b], "/x")
    out = tmp_path / "run"
    assert main(["deploy", "compose", "minimal", "--out", str(out), "--controller-path", str(tmp_path / "nope")]) == 2
    assert not out.exists()  # refused before the run folder is written


def test_deploy_compose_controller_path_from_the_command_line(tmp_path):
    ctl = _controllers(tmp_path)
    out = tmp_path / "run"
    assert (
        main(
            [
                "deploy",
                "compose",
                "minimal",
                "--robots",
                "2",
                "--out",
                str(out),
                "--image",
                "swarmbed:none-such",
                "--controller-path",
                str(ctl),
            ]
        )
        == 0
    )
    spec = yaml.safe_load((out / "compose.yaml").read_text())
    robot = spec["services"]["robot-1"]
    assert f"{ctl.resolve()}:/mnt/swarmbed/controllers/my_controllers:ro" in robot["volumes"]
    # no such image: nothing baked to keep
    assert robot["environment"]["SWARMBED_CONTROLLER_PATH"] == "/mnt/swarmbed/controllers/my_controllers"


def test_a_stack_mounts_the_controller_folder_in_its_robot_tasks(tmp_path):
    from swarmbed.tools.deploy import stack

    ctl = _controllers(tmp_path)
    sc = load("minimal").with_robot_count(3)
    rd = rundir.prepare(sc, tmp_path / "run", "s1")
    spec = stack.stack_spec(sc, rd, image="swarmbed:test", nodes=["h0"], controller_paths=[ctl])
    bind = {
        "type": "bind",
        "source": str(ctl.resolve()),
        "target": "/mnt/swarmbed/controllers/my_controllers",
        "read_only": True,
    }
    for name, svc in spec["services"].items():
        if name.startswith("robot-"):
            assert bind in svc["volumes"], name
            assert svc["environment"]["SWARMBED_CONTROLLER_PATH"] == "/mnt/swarmbed/controllers/my_controllers"
        else:
            assert bind not in svc["volumes"] and "SWARMBED_CONTROLLER_PATH" not in svc["environment"], name
