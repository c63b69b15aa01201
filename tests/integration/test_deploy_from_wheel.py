"""`swarmbed deploy` from the built wheel, installed into a fresh venv outside the checkout:
`deploy image --context-only` and `deploy manifests` find their Dockerfile and schemas as
package data, and the image's project wheel is repacked from the installed files.

Offline once the wheel cache (~/.cache/swarmbed/wheels, or $SWARMBED_CACHE) holds the
dependencies: the image build fills it, or this test does (from the package index, once).
"""

from __future__ import annotations

import os
import subprocess
import venv
import zipfile
from pathlib import Path

import pytest
import yaml

from swarmbed.tools.deploy import host, image


def _sh(argv: list, cwd: Path, env: dict, timeout: float = 600) -> subprocess.CompletedProcess:
    out = subprocess.run([str(a) for a in argv], cwd=cwd, env=env, capture_output=True, text=True, timeout=timeout)
    assert out.returncode == 0, f"{argv[:4]}: {out.stderr[-3000:]}"
    return out


@pytest.mark.slow
@pytest.mark.timeout(1200)
def test_deploy_image_context_and_manifests_from_an_installed_wheel(tmp_path):
    cache = host.cache_root()
    wheel = image.build_project_wheel(tmp_path / "dist", cache)
    assert image.CHECKOUT is not None  # this test runs from the checkout; the venv below does not
    # what `pip install swarmbed[deploy]` brings, less the viewer and the plots, which the
    # image leaves out too and which only `replay` and `report` import
    pins = image.locked_pins(
        image.runtime_requirements(leave_out=image.IMAGE_LEAVES_OUT, extras=("deploy",)),
        image.CHECKOUT / "constraints.txt",
    )
    wheels = image.ensure_wheels(pins, cache / "wheels")
    env = {k: v for k, v in os.environ.items() if not k.startswith(("PYTHON", "VIRTUAL_ENV"))}
    env.update(SWARMBED_CACHE=str(cache), PIP_NO_INDEX="1", PIP_DISABLE_PIP_VERSION_CHECK="1")
    env.pop("PIP_FIND_LINKS", None)
    work = tmp_path / "elsewhere"
    work.mkdir()
    venv.create(tmp_path / "venv", with_pip=True)
    bin_dir = tmp_path / "venv" / "bin"
    _sh([bin_dir / "pip", "install", "-q", "--no-deps", *wheels, wheel], work, env)

    where = _sh([bin_dir / "python", "-c", "import swarmbed; print(swarmbed.__file__)"], work, env).stdout.strip()
    assert Path(where).is_relative_to(tmp_path / "venv") and not Path(where).is_relative_to(image.CHECKOUT)

    ctl = tmp_path / "my_controllers"
    ctl.mkdir()
    (ctl / "tiny.py").write_text("NAME = 'tiny'\n")
    ctx = tmp_path / "context"
    out = _sh([bin_dir / "swarmbed", "deploy", "image", "--context-only", ctx, "--with", ctl], work, env)
    assert f"docker build --build-arg BASE_IMAGE=python:3.11-slim -t swarmbed:{host.version()}" in out.stdout
    dockerfile = (ctx / "Dockerfile").read_text()
    assert 'ENTRYPOINT ["swarmbed"]' in dockerfile  # the packaged Dockerfile
    assert "ENV SWARMBED_CONTROLLER_PATH=/opt/swarmbed/controllers/my_controllers" in dockerfile
    assert (ctx / "controllers" / "my_controllers" / "tiny.py").read_text() == "NAME = 'tiny'\n"
    required = [line for line in (ctx / "requirements.txt").read_text().splitlines() if not line.startswith("#")]
    assert "rerun-sdk" not in " ".join(required) and any(r.startswith("eclipse-zenoh==") for r in required)
    in_context = list((ctx / "wheels").glob("*.whl"))
    assert len(in_context) == len(required)
    assert all(any(image.wheel_matches(w, r) for w in in_context) for r in required)
    # the project's wheel, repacked from the installed files: what the built wheel holds, less nothing
    (repacked,) = (ctx / "project").glob("swarmbed-*.whl")
    with zipfile.ZipFile(wheel) as z:
        original = set(z.namelist())
    with zipfile.ZipFile(repacked) as z:
        names = set(z.namelist())
        assert z.testzip() is None
    assert names == original, (sorted(original - names)[:10], sorted(names - original)[:10])
    assert {
        "swarmbed/cli.py",
        "swarmbed/tools/deploy/data/Dockerfile",
        "swarmbed/scenarios/hall.toml",
        "swarmbed/tools/deploy/data/schemas/k8s-v1.31/statefulset.json",
    } <= names
    # and pip takes it (its RECORD matches its files)
    _sh([bin_dir / "pip", "install", "-q", "--no-deps", "--target", tmp_path / "target", repacked], work, env)
    assert (tmp_path / "target" / "swarmbed" / "tools" / "deploy" / "data" / "Dockerfile").is_file()

    k8s = tmp_path / "k8s"
    _sh([bin_dir / "swarmbed", "deploy", "manifests", "minimal", "--zones", "2", "-o", k8s], work, env)
    kinds = {d["kind"] for d in yaml.safe_load_all((k8s / "swarmbed.yaml").read_text())}
    assert {"Namespace", "ConfigMap", "Deployment", "StatefulSet", "Job"} <= kinds
