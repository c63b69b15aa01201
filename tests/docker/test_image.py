"""The image: built from nothing here (no registry), cached when warm, every verb inside."""

from __future__ import annotations

import json
import os
import subprocess
import time

import pytest

from swarmbed.tools.deploy import host
from swarmbed.tools.deploy import image as deploy_image

VERBS = ("router", "world", "radio", "agent", "record")


def _image_id(tag: str) -> str:
    return subprocess.run(
        ["docker", "image", "inspect", "-f", "{{.Id}}", tag], capture_output=True, text=True, check=True
    ).stdout.strip()


@pytest.mark.slow
@pytest.mark.timeout(1200)
@pytest.mark.skipif(os.environ.get("SWARMBED_SKIP_COLD_BUILD") == "1", reason="SWARMBED_SKIP_COLD_BUILD=1")
def test_image_builds_from_nothing(built, tmp_path):
    """An empty cache: mmdebstrap, docker import, wheels fetched, docker build.

    Where the session's own build started from an empty cache (CI), that build is the one
    checked; otherwise one is made here, with a cache, a tag and a base name of its own,
    removed afterwards. Measured on this machine (2 cores, shared): 3 to 3.5 minutes.
    """
    made: list[str] = []
    try:
        if built.cold:
            tag, times, cache = built.tag, built.times, host.cache_root()
        else:
            tag = f"swarmbed-test:cold-{os.getpid()}"
            base = deploy_image.BaseRecipe(deploy_image.debian_mirror(), repository=f"swarmbed-test-base-{os.getpid()}")
            made += [tag, base.tag]
            cache = tmp_path / "cache"
            t0 = time.monotonic()
            built_tag, times = deploy_image.build_image(tag=tag, cache=cache, base_repository=base.repository)
            print(f"cold build: {time.monotonic() - t0:.0f} s {times}")
            assert built_tag == tag
        assert times["base_s"] > 5  # mmdebstrap ran: the base was made here, not found
        assert list((cache / "base").glob("*.tar")) and list((cache / "wheels").glob("*.whl"))
        out = subprocess.run(["docker", "run", "--rm", tag, "--help"], capture_output=True, text=True, timeout=60)
        assert out.returncode == 0 and "swarmbed" in out.stdout
        py = subprocess.run(
            [
                "docker",
                "run",
                "--rm",
                "--entrypoint",
                "python3",
                tag,
                "-c",
                "import sys, zenoh, numpy, scipy, mcap, swarmbed; print(sys.version_info[:2])",
            ],
            capture_output=True,
            text=True,
            timeout=60,
        )
        assert py.returncode == 0 and py.stdout.strip() == "(3, 11)", py.stderr
    finally:
        if made:
            _remove_build(*made)


def _remove_build(tag: str, base_tag: str) -> None:
    """What the test's build made, and only that: every image descending from the base it
    imported (the image, the dependency stage's, the intermediate ones), then the base."""
    base_id = subprocess.run(
        ["docker", "image", "inspect", "-f", "{{.Id}}", base_tag], capture_output=True, text=True
    ).stdout.strip()
    subprocess.run(["docker", "rmi", tag], capture_output=True)
    if not base_id:
        return
    ids = subprocess.run(["docker", "images", "-aq", "--no-trunc"], capture_output=True, text=True).stdout.split()
    lines = subprocess.run(
        ["docker", "image", "inspect", "-f", "{{.Id}} {{.Parent}}", *ids], capture_output=True, text=True
    ).stdout.splitlines()
    parent = dict((ln.split() + [""])[:2] for ln in lines if ln.strip())

    def depth(i: str) -> int:  # steps down to the test's base; -1: not built on it
        n = 0
        while i and i != base_id:
            i, n = parent.get(i, ""), n + 1
        return n if i == base_id else -1

    for i in sorted((i for i in parent if i != base_id and depth(i) > 0), key=depth, reverse=True):
        subprocess.run(["docker", "rmi", i], capture_output=True)  # children first; some went with a child
    subprocess.run(["docker", "rmi", base_tag], capture_output=True)
    left = [
        i
        for i in subprocess.run(
            ["docker", "images", "-aq", "--no-trunc"], capture_output=True, text=True
        ).stdout.split()
        if i == base_id or depth(i) > 0
    ]
    assert not left, f"the cold build's images were not all removed: {left}"


def _layers(tag: str) -> list[str]:
    out = subprocess.run(
        ["docker", "image", "inspect", "-f", "{{json .RootFS.Layers}}", tag], capture_output=True, text=True, check=True
    ).stdout
    return json.loads(out)


def test_warm_build_reuses_the_base_and_dependency_layers(image):
    """A warm build takes the base and the dependency venv from the cache; only the
    project's own layer may change (it does when someone edited the source meanwhile)."""
    before = _layers(image)
    t0 = time.monotonic()
    tag, times = deploy_image.build_image()
    print(f"warm build: {time.monotonic() - t0:.1f} s {times}")
    after = _layers(tag)
    assert tag == image and len(after) == len(before) == 4  # base, dependency venv, project wheel, its install
    assert after[:2] == before[:2]
    assert times["base_s"] < 5  # the base came from the cache, not from mmdebstrap


@pytest.mark.parametrize("verb", VERBS)
def test_every_process_verb_starts_in_the_image(image, verb):
    out = subprocess.run(
        ["docker", "run", "--rm", "--read-only", "--user", "12345:12345", image, verb, "--help"],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    assert "--scenario" in out.stdout


def test_image_has_no_wheels_or_credentials(image):
    out = subprocess.run(
        [
            "docker",
            "run",
            "--rm",
            "--entrypoint",
            "sh",
            image,
            "-c",
            "ls /tmp/build /tmp/project 2>&1; find / -xdev -name 'credentials.json' 2>/dev/null",
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert "No such file" in out.stdout and "credentials.json" not in out.stdout


def test_shipped_scenarios_load_by_name_in_the_image(image):
    """`swarmbed run hall` in a container: the image's wheel carries scenarios/*.toml, and
    the loader finds them there, with no source checkout in the image."""
    names = sorted(p.stem for p in (deploy_image.CHECKOUT / "scenarios").glob("*.toml"))
    probe = (
        "import sys; from swarmbed.core import scenario as s; print(s.SCENARIO_DIR); "
        "print(' '.join(s.resolve_path(n).stem for n in sys.argv[1:] if s.load(n).robot_ids))"
    )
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
            image,
            "-c",
            probe,
            *names,
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    assert out.returncode == 0, out.stderr[-2000:]
    folder, loaded = out.stdout.splitlines()[:2]
    assert folder.startswith("/opt/swarmbed/") and folder.endswith("/swarmbed/scenarios")
    assert loaded.split() == names and "hall" in names
