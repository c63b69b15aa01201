"""A user's controller folder in containers: baked into an image (`deploy image --with DIR`)
or mounted into the robots' containers of a compose run (`--controller-path DIR`), and
importable there through SWARMBED_CONTROLLER_PATH, as the agent imports it."""

from __future__ import annotations

import os
import subprocess

import yaml

from swarmbed.core.scenario import load
from swarmbed.tools.deploy import compose
from swarmbed.tools.deploy import image as deploy_image

# what the agent does with the variable: each folder first on sys.path
PROBE = (
    "import os, sys; sys.path[:0] = [p for p in os.environ.get('SWARMBED_CONTROLLER_PATH', '').split(os.pathsep) "
    "if p]; import tiny; print(tiny.NAME, tiny.__file__)"
)


def _controllers(tmp_path):
    folder = tmp_path / "my_controllers"
    folder.mkdir()
    (folder / "tiny.py").write_text(f"NAME = 'tiny-{os.getpid()}'\n")
    folder.chmod(0o700)  # the image makes it readable by whoever the containers run as
    (folder / "tiny.py").chmod(0o600)
    return folder


def test_an_image_built_with_a_controller_folder_imports_it(image, tmp_path):
    ctl = _controllers(tmp_path)
    tag = f"swarmbed-test-with:{os.getpid()}"
    try:
        built, times = deploy_image.build_image(tag=tag, with_dirs=[ctl])  # the session image's layers, plus one
        print(f"build --with: {times}")
        out = subprocess.run(
            [
                "docker",
                "run",
                "--rm",
                "--read-only",
                "--user",
                "12345:12345",
                "--entrypoint",
                "python3",
                built,
                "-c",
                PROBE,
            ],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert out.returncode == 0, out.stderr[-2000:]
        assert out.stdout.split() == [f"tiny-{os.getpid()}", "/opt/swarmbed/controllers/my_controllers/tiny.py"]
        # the image names its folders, so a run's warm rebuild (`swarmbed run --backend docker`) keeps them
        assert deploy_image.baked_dirs(built) == [ctl.resolve()]
        # and the image without --with has no such thing
        plain = subprocess.run(
            ["docker", "run", "--rm", "--entrypoint", "python3", image, "-c", PROBE],
            capture_output=True,
            text=True,
            timeout=120,
        )
        assert plain.returncode != 0 and "No module named 'tiny'" in plain.stderr
    finally:
        subprocess.run(["docker", "rmi", tag], capture_output=True)


def test_a_mounted_controller_folder_is_importable_in_a_robot_container(image, tmp_path, containers):
    ctl = _controllers(tmp_path)
    ctl.chmod(0o755)
    (ctl / "tiny.py").chmod(0o644)  # a bind mount keeps the host's modes: the caller's uid reads it
    rd, path = compose.write_compose(
        load("minimal").with_robot_count(2), tmp_path / "run", image=image, controller_paths=[ctl]
    )
    project = yaml.safe_load(path.read_text())["x-swarmbed"]["project"]
    base = compose.compose_command() + ["-p", project, "-f", str(path)]
    try:
        out = subprocess.run(
            base + ["run", "--rm", "--no-deps", "--entrypoint", "python3", "robot-1", "-c", PROBE],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert out.returncode == 0, out.stderr[-2000:]
        assert out.stdout.split()[-2:] == [f"tiny-{os.getpid()}", "/mnt/swarmbed/controllers/my_controllers/tiny.py"]
        # read-only: the robot cannot change the user's folder
        write = subprocess.run(
            base
            + [
                "run",
                "--rm",
                "--no-deps",
                "--entrypoint",
                "sh",
                "robot-1",
                "-c",
                "echo x > /mnt/swarmbed/controllers/my_controllers/tiny.py",
            ],
            capture_output=True,
            text=True,
            timeout=300,
        )
        assert write.returncode != 0 and "Read-only" in write.stderr + write.stdout
        assert (ctl / "tiny.py").read_text() == f"NAME = 'tiny-{os.getpid()}'\n"
    finally:
        subprocess.run(base + ["down", "--volumes", "--remove-orphans", "-t", "5"], capture_output=True, timeout=180)
        containers.remove(rd.run)
    assert containers.leftovers(rd.run) == []


def test_the_wanderer_example_flies_in_containers_from_its_mounted_folder(image, tmp_path, containers):
    """The user's way in docker: `swarmbed run examples/wanderer/wanderer.toml --backend docker
    --controller-path examples/wanderer`; its robots run the wanderer, not the built-in swarm."""
    import json
    from pathlib import Path

    import numpy as np

    from swarmbed.core import wire
    from swarmbed.tools.mcap_read import read_run

    examples = Path(__file__).resolve().parents[2] / "examples"
    sc = load(str(examples / "wanderer" / "wanderer.toml")).replace(duration_s=8.0)
    out = tmp_path / "run"
    try:
        code = compose.run_scenario_docker(sc, out, controller_paths=[examples / "wanderer"])
    finally:
        meta = out / "run.json"
        if meta.exists():
            containers.remove(json.loads(meta.read_text())["run"])
    logs = {p.name: p.read_text()[-1500:] for p in (out / "logs").glob("*.log")}
    assert code == 0, logs
    log = read_run(out / "run.mcap")
    for k in (0, 1):
        assert {"cruise", "turn"} <= set(log.telemetry[k].mode), set(log.telemetry[k].mode)  # the wanderer's modes
        track = log.truth[k]
        assert not (track.state == wire.RobotState.CRASHED).any()
        assert float(np.hypot(np.diff(track.x_m), np.diff(track.y_m)).sum()) > 1.0
    summary = json.loads((out / "summary.json").read_text())
    robots = {name: rc for name, rc in summary["exit_codes"].items() if name.startswith("robot-")}
    assert robots == {"robot-0": 0, "robot-1": 0}, summary["exit_codes"]  # no controller failed (that is exit 3)
