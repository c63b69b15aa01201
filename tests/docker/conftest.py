"""Docker tests: they need the engine (present on this project's machines) and clean up
every container and network they create, by the run's label, even when they fail."""

from __future__ import annotations

import subprocess
from dataclasses import dataclass

import pytest

from swarmbed.tools.deploy import host
from swarmbed.tools.deploy import image as deploy_image


def _docker_ok() -> bool:
    try:
        return subprocess.run(["docker", "info"], capture_output=True, timeout=20).returncode == 0
    except (FileNotFoundError, subprocess.TimeoutExpired):
        return False


def pytest_collection_modifyitems(config, items):
    here = [i for i in items if "tests/docker/" in str(i.fspath)]
    # These run first in the session. The session's image build is then the first, from an
    # empty cache in CI, and test_image_builds_from_nothing checks that one; tests/browser,
    # first in name order, built it cold through `swarmbed run --backend docker`, and the
    # check had to pay for a second build from nothing (187 s of a suite run here that began
    # with an empty cache, as CI's does).
    items[:] = here + [i for i in items if "tests/docker/" not in str(i.fspath)]
    for item in here:
        item.add_marker(pytest.mark.docker)
        # the first test to ask for the image may pay for a cold build (3-4 min here)
        if item.get_closest_marker("timeout") is None:
            item.add_marker(pytest.mark.timeout(1200))
    if here and not _docker_ok():
        skip = pytest.mark.skip(reason="no Docker engine answers `docker info`")
        for item in here:
            item.add_marker(skip)


@dataclass(frozen=True)
class Built:
    tag: str
    times: dict[str, float]
    cold: bool  # the cache was empty: this build made the base with mmdebstrap, from nothing


def _image_exists(tag: str) -> bool:
    return subprocess.run(["docker", "image", "inspect", tag], capture_output=True).returncode == 0


@pytest.fixture(scope="session")
def built() -> Built:
    """swarmbed:<version>, built once per session: seconds when warm, a build from nothing
    when the cache is empty (as in CI), which test_image_builds_from_nothing then checks
    instead of paying for a second one."""
    recipe = deploy_image.BaseRecipe(deploy_image.debian_mirror())
    tarball = host.cache_root() / "base" / f"{recipe.key}.tar"
    cold = not _image_exists(recipe.tag) and not tarball.exists()
    tag, times = deploy_image.build_image()
    print(f"image {tag} ({'cold' if cold else 'warm'}): {times}")
    return Built(tag, times, cold)


@pytest.fixture(scope="session")
def image(built) -> str:
    return built.tag


def remove_run(run: str) -> None:
    """Every container and network labelled with this run: ours, and only ours."""
    ids = subprocess.run(
        ["docker", "ps", "-aq", "--filter", f"label=swarmbed.run={run}"], capture_output=True, text=True
    ).stdout.split()
    if ids:
        subprocess.run(["docker", "rm", "-f", *ids], capture_output=True)
    nets = subprocess.run(
        ["docker", "network", "ls", "-q", "--filter", f"label=swarmbed.run={run}"], capture_output=True, text=True
    ).stdout.split()
    if nets:
        subprocess.run(["docker", "network", "rm", *nets], capture_output=True)


def leftovers(run: str) -> list[str]:
    out = subprocess.run(
        ["docker", "ps", "-aq", "--filter", f"label=swarmbed.run={run}"], capture_output=True, text=True
    ).stdout.split()
    out += subprocess.run(
        ["docker", "network", "ls", "-q", "--filter", f"label=swarmbed.run={run}"], capture_output=True, text=True
    ).stdout.split()
    return out


class RunContainers:
    """`remove(run)` and `leftovers(run)` for a test's runs (a fixture: tests/ is not a package)."""

    remove = staticmethod(remove_run)
    leftovers = staticmethod(leftovers)


@pytest.fixture
def containers() -> RunContainers:
    return RunContainers()
