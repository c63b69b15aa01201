"""`swarmbed deploy`: the same run in containers — one image, a compose file, cluster manifests.

    swarmbed deploy image                         build swarmbed:<version> here, from nothing
    swarmbed deploy compose SCENARIO -o FILE      run folder + compose file for one machine
    swarmbed deploy up FILE                       run that compose file to the end, then clean up
    swarmbed deploy manifests SCENARIO -o DIR     Kubernetes manifests for several hosts (zones)
    swarmbed deploy stack SCENARIO -o DIR [--up]  a Docker Swarm stack for several hosts (swarmbed/stack.py)

The image. No registry is reachable where this project is built, so the base image is made
from Debian's own packages: `mmdebstrap` writes a bookworm root file system with python3
into a tarball and `docker import` turns it into `swarmbed-base:<key>`, the key being a hash
of that recipe. The project's runtime dependencies — pinned to exactly the versions of the
lock, constraints.txt, that `make test` installs, less the viewer and the plots, which no process of a run imports
(`IMAGE_LEAVES_OUT`) — are fetched once into a wheel cache on the host, copied into the
build context and installed with `pip install --no-index`. Layers: the dependencies in one
(cached until a pin changes), the project's own wheel in the next (a code change rebuilds
only that). Everything cached lives under `~/.cache/swarmbed` (or `$SWARMBED_CACHE`), one build at a
time per cache (a file lock). With a registry, `--base-image python:3.11-slim` skips the
Debian step.

The compose file is generated from the same `Scenario` object as the local launcher's
processes: a router, the world server, the radio emulator, the recorder and one service per
robot, on a private (internal) network. Each service sees only its own credentials: robots
get their secret file and the resolved scenario, nothing else of the run folder; world,
radio and recorder get the run folder with every other process's secret masked. Containers
run as the calling user, so the run folder's files stay the user's.

The manifests split the robots into zones (one per host): a router per zone, the routers
meshed, each zone's robots a StatefulSet whose pod index is the robot id, the servers a Job
in zone 0. They are validated against vendored Kubernetes schemas (`deploy/schemas/`).
"""

from __future__ import annotations

import contextlib
import hashlib
import importlib.metadata as metadata
import json
import os
import re
import shutil
import subprocess
import sys
import tempfile
import time
from collections.abc import Callable, Iterable
from dataclasses import dataclass
from pathlib import Path
from typing import TYPE_CHECKING

from swarmbed.core import faults
from swarmbed.core.scenario import Scenario, load
from swarmbed.core.schema import ConfigError
from swarmbed.tools.faults import FaultRunner

if TYPE_CHECKING:  # the run folder (and its credentials) are needed by compose and manifests, not by the image
    from swarmbed.tools.rundir import RunDir

EPILOG = """examples:
  swarmbed deploy image                                  # build swarmbed:<version> (cold: minutes; warm: seconds)
  swarmbed deploy image --base-image python:3.11-slim    # where a registry is reachable
  swarmbed deploy compose paper_corridor -o runs/corridor-docker/compose.yaml --out runs/corridor-docker
  docker compose -f runs/corridor-docker/compose.yaml up --abort-on-container-exit --exit-code-from world
  swarmbed deploy up runs/corridor-docker/compose.yaml   # the same, but robots may be killed on purpose
  swarmbed deploy manifests office --robots 20 --zones 2 -o runs/k8s
  swarmbed deploy stack hall --robots 12 --zones 2 -o runs/hall-swarm --up   # on Docker Swarm mode
"""

REPO = Path(__file__).resolve().parents[2]
DEPLOY_DIR = REPO / "deploy"
SCHEMA_DIR = DEPLOY_DIR / "schemas"
K8S_SCHEMAS = SCHEMA_DIR / "k8s-v1.31"
ROUTER_PORT = 7447
DEFAULT_BASE = "python:3.11-slim"  # what deploy/Dockerfile uses where a registry is reachable


def version() -> str:
    return metadata.version("swarmbed")


def image_tag() -> str:
    return f"swarmbed:{version()}"


def cache_root() -> Path:
    return Path(os.environ.get("SWARMBED_CACHE") or Path.home() / ".cache" / "swarmbed")


def _say(text: str) -> None:
    print(f"swarmbed deploy: {text}", file=sys.stderr, flush=True)


def _run(argv: list[str], *, what: str, fix: str = "", **kw) -> subprocess.CompletedProcess:
    """Run a host command; on failure, say which step failed, its output's tail, and the fix."""
    proc = subprocess.run(argv, text=True, capture_output=True, **kw)
    if proc.returncode != 0:
        tail = "\n".join((proc.stderr or proc.stdout or "").strip().splitlines()[-15:])
        raise DeployError(f"{what} failed (exit {proc.returncode}): {' '.join(argv[:6])} ...\n{tail}"
                          + (f"\nfix: {fix}" if fix else ""))
    return proc


class DeployError(RuntimeError):
    pass


# -- the image ---------------------------------------------------------------------------


@dataclass(frozen=True)
class BaseRecipe:
    """The Debian root file system the image starts from; its hash names the cached base."""

    mirror: str
    suite: str = "bookworm"  # python3 is 3.11 there, the project's interpreter
    variant: str = "apt"
    include: tuple[str, ...] = ("python3", "python3-venv", "ca-certificates")
    # docs, man pages and translations are a fifth of the tarball and nobody reads them in a container
    dpkg_opts: tuple[str, ...] = (
        "path-exclude=/usr/share/doc/*",
        "path-exclude=/usr/share/man/*",
        "path-exclude=/usr/share/locale/*",
        "path-exclude=/usr/share/info/*",
    )

    repository: str = "swarmbed-base"  # the image's name; not part of the key

    @property
    def key(self) -> str:
        text = json.dumps([self.mirror, self.suite, self.variant, self.include, self.dpkg_opts, _arch()])
        return hashlib.sha256(text.encode()).hexdigest()[:12]

    @property
    def tag(self) -> str:
        return f"{self.repository}:{self.key}"

    def mmdebstrap_argv(self, tarball: Path) -> list[str]:
        return (
            ["mmdebstrap", f"--variant={self.variant}", "--include=" + ",".join(self.include)]
            + [f"--dpkgopt={o}" for o in self.dpkg_opts]
            + [self.suite, str(tarball), self.mirror]
        )


def _arch() -> str:
    return os.uname().machine


def debian_mirror(sources_dir: Path = Path("/etc/apt")) -> str:
    """The Debian archive this machine's apt uses (the only one reachable here), or deb.debian.org."""
    candidates: list[str] = []
    for f in sorted((sources_dir / "sources.list.d").glob("*.sources")):
        for stanza in f.read_text().split("\n\n"):
            fields = dict(
                line.split(":", 1) for line in stanza.splitlines() if ":" in line and not line.startswith("#")
            )
            fields = {k.strip(): v.strip() for k, v in fields.items()}
            if fields.get("Enabled", "yes") == "no":
                continue
            suites = fields.get("Suites", "").split()
            if any(s in ("bookworm", "trixie", "stable") for s in suites):
                candidates += fields.get("URIs", "").split()
    lst = sources_dir / "sources.list"
    if lst.exists():
        for line in lst.read_text().splitlines():
            parts = line.split()
            if len(parts) >= 3 and parts[0] == "deb" and not parts[1].startswith("["):
                candidates.append(parts[1])
    debian = [u for u in candidates if "security" not in u]
    return debian[0] if debian else "http://deb.debian.org/debian"


def ensure_base_image(recipe: BaseRecipe, cache: Path) -> str:
    """`swarmbed-base:<key>`: imported from the cached tarball, made first if need be."""
    if _image_exists(recipe.tag):
        _say(f"base {recipe.tag}: cached")
        return recipe.tag
    tarball = cache / "base" / f"{recipe.key}.tar"
    if not tarball.exists():
        _ensure_mmdebstrap()
        tarball.parent.mkdir(parents=True, exist_ok=True)
        partial = tarball.with_suffix(".partial.tar")
        t0 = time.monotonic()
        _say(f"making the Debian {recipe.suite} root file system from {recipe.mirror} (once; ~30 s)")
        _run(recipe.mmdebstrap_argv(partial), what="mmdebstrap",
             fix="check that the mirror in /etc/apt/sources.list* answers (apt-get update)")
        partial.rename(tarball)  # only a complete tarball is ever cached
        _say(f"root file system: {tarball.stat().st_size / 1e6:.0f} MB in {time.monotonic() - t0:.0f} s")
    digest = _sha256(tarball)
    _run(
        ["docker", "import",
         "--change", "ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
         "--change", 'CMD ["/bin/sh"]',
         "--message", f"mmdebstrap {recipe.suite} rootfs sha256:{digest}",
         str(tarball), recipe.tag],
        what="docker import", fix="is the Docker engine running? (docker info)",
    )
    _say(f"base {recipe.tag}: imported")
    return recipe.tag


def _ensure_mmdebstrap() -> None:
    """mmdebstrap, installed from Debian's packages when we are root (as CI is), else the fix."""
    if shutil.which("mmdebstrap"):
        return
    fix = ("apt-get update && apt-get install -y mmdebstrap "
           f"(or pass --base-image {DEFAULT_BASE} where a registry is reachable)")
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        raise DeployError(f"mmdebstrap is needed to make the base image without a registry.\nfix: {fix}")
    _say("installing mmdebstrap (apt-get)")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    _run(["apt-get", "update", "-qq"], what="apt-get update", fix=fix, env=env)
    _run(["apt-get", "install", "-y", "-qq", "mmdebstrap"], what="apt-get install mmdebstrap", fix=fix, env=env)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _image_id(tag: str) -> str | None:
    out = subprocess.run(["docker", "image", "inspect", "-f", "{{.Id}}", tag], capture_output=True, text=True)
    return out.stdout.strip() if out.returncode == 0 else None


def _image_exists(tag: str) -> bool:
    return _image_id(tag) is not None


def _drop_replaced(image_id: str) -> None:
    """The image a rebuild took the tag from, if nothing else names or uses it.

    Each code change would otherwise leave a nameless image behind. One with another tag is
    left alone, and `docker rmi` without -f refuses one a container (even a stopped one) uses.
    """
    out = subprocess.run(["docker", "image", "inspect", "-f", "{{len .RepoTags}}", image_id],
                         capture_output=True, text=True)
    if out.returncode == 0 and out.stdout.strip() == "0":
        subprocess.run(["docker", "rmi", image_id], capture_output=True)


# What a run's processes never import: the viewer (rerun-sdk, with pyarrow: 660 MB) and the
# plots (matplotlib); `swarmbed replay` and `report` run on the host, on the run folder.
# Left out, the image is a third of the size and builds in half the time.
IMAGE_LEAVES_OUT = ("rerun-sdk", "matplotlib")


def runtime_requirements(dist: str = "swarmbed", leave_out: Iterable[str] = ()) -> list[str]:
    """`name==version` for every runtime dependency of `dist`, as installed in this venv,
    but for `leave_out` and what only they need.

    The image gets exactly what the tests ran against, not whatever the index serves today.
    """
    from packaging.requirements import Requirement
    from packaging.utils import canonicalize_name

    skip = {canonicalize_name(n) for n in leave_out}
    pins: dict[str, str] = {}
    todo: list[tuple[Requirement, frozenset[str]]] = [
        (Requirement(r), frozenset({""})) for r in metadata.requires(dist) or []
        if canonicalize_name(Requirement(r).name) not in skip
    ]
    while todo:
        req, extras = todo.pop()
        if req.marker is not None and not any(req.marker.evaluate({"extra": e}) for e in extras):
            continue
        name = canonicalize_name(req.name)
        try:
            d = metadata.distribution(req.name)
        except metadata.PackageNotFoundError:
            raise DeployError(f"{req.name} (needed by {dist}) is not installed: pip install -e . first") from None
        new_extras = frozenset(req.extras) | {""}
        if name in pins and not req.extras:
            continue
        pins[name] = d.version
        todo += [(Requirement(r), new_extras) for r in d.requires or []]
    return [f"{n}=={v}" for n, v in sorted(pins.items())]


def locked_pins(pins: list[str], lock: Path) -> list[str]:
    """`pins` with each version taken from the lock file (`constraints.txt`, `name==version`
    a line): the image installs what `make test` and CI installed, whatever this venv holds.
    A runtime dependency the lock does not name is an error: the lock is stale."""
    from packaging.utils import canonicalize_name

    locked = {}
    for line in lock.read_text().splitlines():
        line = line.split("#", 1)[0].strip()
        if "==" in line:
            name, version = line.split("==", 1)
            locked[canonicalize_name(name)] = version.strip()
    out = []
    for pin in pins:
        name = pin.split("==")[0]
        if name not in locked:
            raise DeployError(f"{lock}: no pin for {name}, a runtime dependency: regenerate it with `make lock`")
        out.append(f"{name}=={locked[name]}")
    return out


def _wheel_matches(path: Path, pin: str) -> bool:
    from packaging.utils import canonicalize_name, parse_wheel_filename

    name, want = pin.split("==")
    try:
        wname, wver, _build, _tags = parse_wheel_filename(path.name)
    except Exception:
        return False
    return wname == canonicalize_name(name) and str(wver) == want


def ensure_wheels(pins: list[str], wheel_dir: Path) -> list[Path]:
    """A wheel for every pin in `wheel_dir`, fetched from the index only for the missing ones."""
    wheel_dir.mkdir(parents=True, exist_ok=True)
    have = list(wheel_dir.glob("*.whl"))
    missing = [p for p in pins if not any(_wheel_matches(w, p) for w in have)]
    if missing:
        _say(f"fetching {len(missing)} wheels into {wheel_dir} (once)")
        # --no-deps: the pins are already the whole closure; pip wheel builds any sdist-only pin
        _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--wheel-dir", str(wheel_dir), *missing],
             what="pip wheel", fix="the package index must be reachable once to fill the wheel cache")
        have = list(wheel_dir.glob("*.whl"))
    chosen = []
    for p in pins:
        match = [w for w in have if _wheel_matches(w, p)]
        if not match:
            raise DeployError(f"no wheel for {p} in {wheel_dir} after pip wheel")
        chosen.append(sorted(match)[-1])
    return chosen


# what of a source checkout never goes into the project's wheel (its clean copy leaves it out)
SOURCE_IGNORE = shutil.ignore_patterns(".git", ".venv", "runs", ".cache", "__pycache__", "*.egg-info", "build",
                                       "dist", ".pytest_cache", ".ruff_cache", ".hypothesis", "*.rrd")


def build_project_wheel(out_dir: Path, cache: Path, source: Path = REPO) -> Path:
    """The project's own wheel, built from a clean copy of the source, reproducibly.

    SOURCE_DATE_EPOCH pins the zip timestamps, so unchanged source gives the same bytes and
    Docker reuses the layer; the build backend comes from the wheel cache, so a warm build
    needs no index.
    """
    if not (source / "pyproject.toml").exists():
        raise DeployError(f"{source}: no pyproject.toml; `swarmbed deploy image` builds from a source checkout")
    backend = cache / "build-backend"
    backend.mkdir(parents=True, exist_ok=True)
    if not list(backend.glob("setuptools-*.whl")):
        _run([sys.executable, "-m", "pip", "download", "--only-binary=:all:", "--dest", str(backend),
              "setuptools>=68"], what="pip download setuptools")
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="swarmbed-src-") as tmp:
        src = Path(tmp) / "src"
        shutil.copytree(source, src, ignore=SOURCE_IGNORE, symlinks=True)
        env = dict(os.environ, SOURCE_DATE_EPOCH="315532800", PIP_FIND_LINKS=str(backend))
        _run([sys.executable, "-m", "pip", "wheel", "--no-deps", "--no-index", "--find-links", str(backend),
              "--wheel-dir", str(out_dir), str(src)], what="pip wheel (the project)", env=env)
    wheels = sorted(out_dir.glob("swarmbed-*.whl"))
    if len(wheels) != 1:
        raise DeployError(f"expected one swarmbed wheel in {out_dir}, found {[w.name for w in wheels]}")
    return wheels[0]


def write_context(context: Path, cache: Path, source: Path = REPO) -> Path:
    """The build context deploy/Dockerfile expects: requirements.txt, wheels/, project/."""
    if context.exists():
        shutil.rmtree(context)
    (context / "wheels").mkdir(parents=True)
    pins = runtime_requirements(leave_out=IMAGE_LEAVES_OUT)
    if (source / "constraints.txt").exists():
        pins = locked_pins(pins, source / "constraints.txt")
    for w in ensure_wheels(pins, cache / "wheels"):
        _link_or_copy(w, context / "wheels" / w.name)
    (context / "requirements.txt").write_text(
        f"# the runtime closure of swarmbed but {', '.join(IMAGE_LEAVES_OUT)}, pinned by constraints.txt\n" + "\n".join(pins) + "\n"
    )
    build_project_wheel(context / "project", cache, source)
    shutil.copy2(DEPLOY_DIR / "Dockerfile", context / "Dockerfile")
    return context


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)  # same file system: no copy of 200 MB of wheels per build
    except OSError:
        shutil.copy2(src, dst)


def build_image(*, tag: str | None = None, base_image: str | None = None, cache: Path | None = None,
                mirror: str | None = None, base_repository: str = "swarmbed-base",
                source: Path = REPO) -> tuple[str, dict[str, float]]:
    """Build `swarmbed:<version>` from the source checkout `source` (this one by default);
    returns the tag and the seconds each step took."""
    cache = cache or cache_root()
    tag = tag or image_tag()
    times: dict[str, float] = {}
    t = time.monotonic()
    with _build_lock(cache):
        waited = time.monotonic() - t
        if waited > 1.0:
            _say(f"waited {waited:.0f} s for another build with the cache {cache}")
        t = time.monotonic()
        if base_image is None:
            base_image = ensure_base_image(BaseRecipe(mirror or debian_mirror(), repository=base_repository), cache)
        times["base_s"] = time.monotonic() - t
        t = time.monotonic()
        context = write_context(cache / "context", cache, source)
        times["wheels_s"] = time.monotonic() - t
        t = time.monotonic()
        _say(f"docker build {tag} from {base_image}")
        before = _image_id(tag)
        # the legacy builder: this engine has no buildx, and the Dockerfile needs nothing newer
        _run(["docker", "build", "--build-arg", f"BASE_IMAGE={base_image}", "--label",
              f"org.opencontainers.image.version={version()}", "-t", tag, str(context)],
             what="docker build", env=dict(os.environ, DOCKER_BUILDKIT="0"),
             fix="see the build output above; `docker info` must answer")
        times["docker_build_s"] = time.monotonic() - t
        if before is not None and before != _image_id(tag):
            _drop_replaced(before)
    times["total_s"] = sum(times.values())
    return tag, times


@contextlib.contextmanager
def _build_lock(cache: Path):
    """One build at a time per cache folder: two test sessions (or a session and a user) on
    one machine share ~/.cache/swarmbed, and one's context must not be rewritten under the
    other's `docker build`. The second build then finds every layer cached."""
    import fcntl

    cache.mkdir(parents=True, exist_ok=True)
    with open(cache / "build.lock", "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)


# -- the compose file --------------------------------------------------------------------

def private_entries(run_dir: Path) -> tuple[list[str], list[str]]:
    """(files, folders) of the run folder that only their owner may read (mode 0600 / 0700).

    These are the credentials (credentials.json, secrets/): every container that mounts the
    run folder gets a tmpfs over each such folder and /dev/null over each such file, and
    then, on top, its own secret alone.
    """
    files, dirs = [], []
    for entry in sorted(run_dir.iterdir()):
        if entry.stat().st_mode & 0o077:
            continue
        (dirs if entry.is_dir() else files).append(entry.name)
    return files, dirs


def zones_of(robot_ids: Iterable[int], zones: int) -> list[list[int]]:
    """Robot ids split into `zones` contiguous groups of near-equal size (one per host)."""
    ids = sorted(robot_ids)
    if zones < 1:
        raise ConfigError(f"--zones {zones}: expected at least 1")
    if zones > max(1, len(ids)):
        raise ConfigError(f"--zones {zones}: more zones than the {len(ids)} robots")
    size, extra = divmod(len(ids), zones)
    out, i = [], 0
    for z in range(zones):
        n = size + (1 if z < extra else 0)
        out.append(ids[i:i + n])
        i += n
    return out


def router_name(zone: int) -> str:
    return "router" if zone == 0 else f"router-{zone}"


def compose_project(run: str) -> str:
    return "swarmbed-" + re.sub(r"[^a-z0-9_-]", "", run.lower())


def compose_spec(scenario: Scenario, rd: RunDir, *, image: str | None = None, zones: int = 1,
                 user: str | None = None, publish_router: bool = True) -> dict:
    """The compose file of one run, as a dict (what `write_compose` writes as YAML)."""
    image = image or image_tag()
    user = user or f"{os.getuid()}:{os.getgid()}"
    run_dir = str(rd.path.resolve())
    run = rd.run
    scn = "/run/scenario.toml"
    labels = {"swarmbed.run": run}

    def hardened(service: str, command: list[str], networks, **extra) -> dict:
        return {
            "image": image,
            "command": command,
            "user": user,
            "init": True,  # tini as PID 1: SIGTERM reaches the process, zombies are reaped
            "read_only": True,
            "tmpfs": ["/tmp"],
            "cap_drop": ["ALL"],
            "security_opt": ["no-new-privileges:true"],
            "environment": {"HOME": "/tmp", "PYTHONUNBUFFERED": "1", "RUST_LOG": "error"},
            "networks": networks,
            "labels": {**labels, "swarmbed.service": service, **extra.pop("labels", {})},
            "stop_grace_period": "15s",
            **extra,
        }

    private_files, private_dirs = private_entries(rd.path)

    def client(service: str, argv: list[str], user_name: str, zone: int, *, folder: bool, after=()) -> dict:
        connect = f"tcp/{router_name(zone)}:{ROUTER_PORT}"
        cmd = argv + ["--scenario", scn, "--run", run, "--connect", connect, "--secret",
                      f"/run/secrets/{user_name}.json"] + (["--out", "/run"] if folder else [])
        depends = {router_name(zone): {"condition": "service_healthy"}}
        depends.update({a: {"condition": "service_started"} for a in after})
        svc = hardened(
            service, cmd, ["swarm"],
            secrets=[{"source": user_name, "target": f"{user_name}.json"}],
            depends_on=depends,
        )
        if folder:
            svc["volumes"] = [f"{run_dir}:/run", *(f"/dev/null:/run/{f}:ro" for f in private_files)]
            svc["tmpfs"] = ["/tmp", *(f"/run/{d}" for d in private_dirs)]
        else:
            svc["volumes"] = [f"{rd.scenario.resolve()}:{scn}:ro"]
        return svc

    groups = zones_of(scenario.robot_ids, zones)
    services: dict[str, dict] = {}
    for z in range(zones):
        # the router writes Zenoh's user dictionary next to credentials.json: a tmpfs, so
        # that file never lands in the run folder that world, radio and recorder mount
        cmd = ["router", "--scenario", scn, "--run", run, "--credentials", "/run/secrets/credentials.json",
               "--listen", f"tcp/0.0.0.0:{ROUTER_PORT}", "--index", str(z)]
        # routers mesh: each connects to the ones before it, so zone z reaches zone 0 in one hop
        for other in range(z):
            cmd += ["--connect", f"tcp/{router_name(other)}:{ROUTER_PORT}"]
        nets = ["swarm", "edge"] if (z == 0 and publish_router) else ["swarm"]
        svc = hardened(router_name(z), cmd, nets, labels={"swarmbed.zone": str(z)})
        svc["volumes"] = [f"{rd.scenario.resolve()}:{scn}:ro"]
        svc["tmpfs"] = ["/tmp", "/run/secrets"]
        svc["secrets"] = [{"source": "credentials", "target": "credentials.json"}]
        svc["healthcheck"] = {
            "test": ["CMD", "python3", "-c",
                     f"import socket; socket.create_connection(('127.0.0.1', {ROUTER_PORT}), 1)"],
            "interval": "1s", "timeout": "2s", "retries": 60,
        }
        if z > 0:
            svc["depends_on"] = {router_name(o): {"condition": "service_healthy"} for o in range(z)}
        if z == 0 and publish_router:
            # the host's `swarmbed fault` reaches the run here; loopback only, an ephemeral port
            svc["ports"] = [f"127.0.0.1::{ROUTER_PORT}"]
        services[router_name(z)] = svc
    services["recorder"] = client("recorder", ["record"], "recorder", 0, folder=True)
    services["radio"] = client("radio", ["radio"], "radio", 0, folder=True, after=("recorder",))
    for z, ids in enumerate(groups):
        for k in ids:
            svc = client("robot", ["agent", "--id", str(k)], f"robot-{k}", z, folder=False)
            svc["labels"].update({"swarmbed.robot": str(k), "swarmbed.zone": str(z)})
            services[f"robot-{k}"] = svc
    # the world starts last in the launcher too: it waits for everyone, then ticks
    services["world"] = client("world", ["world"], "world", 0, folder=True, after=("recorder", "radio"))
    users = ["world", "radio", "recorder"] + [f"robot-{k}" for k in scenario.robot_ids]
    networks: dict = {"swarm": {"driver": "bridge", "internal": True, "labels": labels}}
    if publish_router:
        networks["edge"] = {"driver": "bridge", "labels": labels}
    return {
        "x-swarmbed": {"run": run, "run_dir": run_dir, "project": compose_project(run), "scenario": scenario.name,
                       "zones": zones, "image": image, "version": version()},
        "services": services,
        "networks": networks,
        "secrets": {"credentials": {"file": str(rd.credentials.resolve())},
                    **{u: {"file": str(rd.secret(u).resolve())} for u in users}},
    }


def _yaml():
    try:
        import yaml
    except ImportError:
        raise DeployError("writing compose files and manifests needs PyYAML: pip install pyyaml") from None
    return yaml


def _dump(docs: list[dict]) -> str:
    """YAML documents, multi-line strings (the scenario, secrets) as readable `|` blocks."""
    yaml = _yaml()

    class Dumper(yaml.SafeDumper):
        pass

    def text(dumper, value: str):
        style = "|" if "\n" in value else None
        return dumper.represent_scalar("tag:yaml.org,2002:str", value, style=style)

    Dumper.add_representer(str, text)
    return yaml.dump_all(docs, Dumper=Dumper, sort_keys=False, width=200)


def write_compose(scenario: Scenario, out_dir: str | Path, compose_file: str | Path | None = None, *,
                  run_name: str | None = None, image: str | None = None, zones: int = 1,
                  publish_router: bool = True) -> tuple[RunDir, Path]:
    """Prepare the run folder and write its compose file (default OUT/compose.yaml)."""
    from swarmbed.tools import rundir

    rd = rundir.prepare(scenario, out_dir, run_name)
    path = Path(compose_file) if compose_file else rd.path / "compose.yaml"
    spec = compose_spec(scenario, rd, image=image, zones=zones, publish_router=publish_router)
    path.parent.mkdir(parents=True, exist_ok=True)
    header = (f"# swarmbed {version()}: run {rd.run} of scenario {scenario.name!r}, {len(scenario.robot_ids)} robots.\n"
              f"# docker compose -p {compose_project(rd.run)} -f {path} up --abort-on-container-exit --exit-code-from world\n"
              f"# or, surviving robots killed on purpose: swarmbed deploy up {path}\n")
    path.write_text(header + _dump([spec]))
    rundir.update_meta(rd, backend="docker", compose_file=str(path.resolve()), compose_project=compose_project(rd.run))
    return rd, path


def compose_command() -> list[str]:
    """`docker compose` (v2) where it works, else `docker-compose` (v1, as on this machine)."""
    if subprocess.run(["docker", "compose", "version"], capture_output=True).returncode == 0:
        return ["docker", "compose"]
    if shutil.which("docker-compose"):
        return ["docker-compose"]
    raise DeployError("neither `docker compose` nor `docker-compose` works: apt-get install docker-compose")


def _containers(**labels: str) -> list[str]:
    argv = ["docker", "ps", "-aq", "--no-trunc"]
    for k, v in labels.items():
        argv += ["--filter", f"label=swarmbed.{k}={v}"]
    return _run(argv, what="docker ps").stdout.split()


def robot_container(run: str, robot_id: int) -> str:
    """The container id of robot `robot_id` of run `run` (by label, whatever compose named it)."""
    ids = _containers(run=run, robot=str(robot_id))
    if not ids:
        raise DeployError(f"run {run} has no container for robot {robot_id} (docker ps -a --filter label=swarmbed.run={run})")
    return ids[0]


def kill_robot_container(run: str, robot_id: int, signal: str = "KILL") -> str:
    cid = robot_container(run, robot_id)
    _run(["docker", "kill", "--signal", signal, cid], what=f"docker kill robot {robot_id}")
    return cid


def pause_robot_container(run: str, robot_id: int) -> str:
    cid = robot_container(run, robot_id)
    _run(["docker", "pause", cid], what=f"docker pause robot {robot_id}")
    return cid


def unpause_robot_container(run: str, robot_id: int) -> str:
    cid = robot_container(run, robot_id)
    _run(["docker", "unpause", cid], what=f"docker unpause robot {robot_id}")
    return cid


def start_robot_container(run: str, robot_id: int) -> str:
    """Start a killed robot's container again, once it is down (`docker start` on a container
    still going down does nothing): the same container, so the same id, secret and scenario."""
    cid = robot_container(run, robot_id)
    _run(["docker", "wait", cid], what=f"docker wait robot {robot_id}", timeout=30)
    _run(["docker", "start", cid], what=f"docker start robot {robot_id}")
    return cid


def restart_robot_container(run: str, robot_id: int) -> str:
    """Restart: SIGKILL (unless it is dead already), then the same container started again.

    Not `docker restart`: that sends SIGTERM first, and a robot that leaves cleanly is not
    one that died.
    """
    cid = robot_container(run, robot_id)
    subprocess.run(["docker", "kill", cid], capture_output=True)  # "is not running" is fine
    return start_robot_container(run, robot_id)


def docker_fault(run: str, kind: str, robots: Iterable[int]) -> list[str]:
    """A process fault on containers: kill, freeze, thaw, restart or respawn (start a killed
    one again: `LiveProcessFault`'s steps) each robot."""
    act: dict[str, Callable[[str, int], str]] = {
        "kill": kill_robot_container, "freeze": pause_robot_container,
        "thaw": unpause_robot_container, "restart": restart_robot_container,
        "respawn": start_robot_container,
    }
    if kind not in act:
        raise DeployError(f"fault {kind!r} is not a container fault (choose from {', '.join(act)})")
    return [act[kind](run, k) for k in robots]


def _exit_code(container: str, timeout_s: float = 30.0) -> int | None:
    """The container's exit code once it has stopped (`docker wait`); None if it did not."""
    try:
        out = subprocess.run(["docker", "wait", container], capture_output=True, text=True, timeout=timeout_s)
    except subprocess.TimeoutExpired:
        return None
    return int(out.stdout.strip()) if out.returncode == 0 and out.stdout.strip().isdigit() else None


PROCESS_FAULTS = ("kill", "freeze", "restart")


def fault_plan(scenario: Scenario) -> list[faults.Planned]:
    """The scenario's process faults, from the one schedule the local launcher and the world
    use (`faults.schedule`): a docker run loses the same robots at the same ticks."""
    return faults.schedule(scenario, PROCESS_FAULTS)


class ContainerRobots:
    """The process faults on a run's robot containers (`faults.RobotBackend`), one robot at
    a time through `act`: compose's containers (`docker_fault`) or a stack's tasks
    (`stack.swarm_fault`). A robot it cannot act on (dead already, gone) is said and left out."""

    def __init__(self, run: str, act: Callable[[str, str, Iterable[int]], list[str]]):
        self.run, self.act = run, act

    def kill(self, robots) -> dict[int, int | None]:
        # the container's own word that it died of SIGKILL (137), for the run's account; and
        # down before anything starts it again
        return {k: _exit_code(cid) for k, cid in self._each("kill", robots).items()}

    def freeze(self, robots) -> list[int]:
        return list(self._each("freeze", robots))

    def thaw(self, robots) -> list[int]:
        return list(self._each("thaw", robots))

    def respawn(self, robots) -> list[int]:
        return list(self._each("respawn", robots))

    def _each(self, action: str, robots) -> dict[int, str]:
        """{robot: container (or task)} of the robots `action` was done to."""
        done = {}
        for k in robots:
            try:
                done[k] = self.act(self.run, action, [k])[0]
            except DeployError as exc:
                _say(f"fault {action} robot {k}: {exc}")
        return done


class ContainerFaults:
    """The launcher's part of the process faults on a compose run's containers (or a stack's
    tasks: `act`): the scheduled ones and the live ones (`swarmbed fault KIND --run OUT`),
    carried out by the one fault runner of every backend (`swarmbed.tools.faults.FaultRunner`)
    over `ContainerRobots`, as `swarmbed run` does on local processes.

    It reads the clock and the control key through the router's published port (user
    `control`) and logs each step on the run's events. A paused container lives in wall
    time, as a stopped process does: a freeze's `duration_s` is wall time. The world takes a
    scheduled kill's or restart's robot out at its exact tick itself, so lockstep stays
    reproducible however late `docker kill` lands.
    """

    def __init__(self, rd: RunDir, plan: list[faults.Planned], endpoint: str,
                 act: Callable[[str, str, Iterable[int]], list[str]] | None = None):
        from swarmbed.core import bus, credentials, wire

        self.keys = wire.Keys(rd.run)
        self.session = bus.open_session([endpoint], credentials.load_secret(rd.secret("control")))
        events = bus.publisher(self.session, self.keys.events)
        self.runner = FaultRunner(ContainerRobots(rd.run, act or docker_fault), plan,
                                  lambda ev: events.put(wire.encode(ev))).start()
        self.subs = [bus.subscribe(self.session, self.keys.clock, self._on_clock),
                     bus.subscribe(self.session, self.keys.control, self._on_control)]
        self.closed = False

    def _on_clock(self, _key: str, payload: bytes) -> None:
        from swarmbed.core import wire

        self.runner.on_clock(wire.decode(payload, wire.Clock).tick)

    def _on_control(self, _key: str, payload: bytes) -> None:
        from swarmbed.core import wire

        try:
            c = wire.decode(payload, wire.Control)
        except wire.WireError:
            return
        self.runner.on_control(c)

    def close(self) -> list[dict]:
        """Stop acting: the run is over (`run_compose` thaws whatever is still paused).
        Returns what was done, as the summary's `fault_actions`."""
        if self.closed:
            return self.runner.done
        self.closed = True
        done = self.runner.close()
        for sub in self.subs:
            sub.undeclare()
        self.session.close()
        return done


def run_compose(compose_file: str | Path, run_dir: str | Path | None = None, timeout_s: float = 600.0) -> int:
    """Run a generated compose file to the end; returns the world server's exit code."""
    return execute_compose(compose_file, run_dir, timeout_s).code


@dataclass
class ComposeOutcome:
    code: int  # the world server's exit code (124: timeout)
    faults: list[dict]  # the process faults carried out, as the launcher accounts them
    exit_codes: dict[str, int | None]  # each service's container (None: still running when it was saved)


def execute_compose(compose_file: str | Path, run_dir: str | Path | None = None,
                    timeout_s: float = 600.0, view_url: str | None = None) -> ComposeOutcome:
    """run_compose, with the faults carried out and every container's exit code.

    `up -d`, then wait for the world container (not `--abort-on-container-exit`: a robot
    killed on purpose must not end the experiment), stop the rest in the launcher's order,
    keep every container's log in OUT/logs/, and take the containers and networks down —
    also on timeout, error or Ctrl-C. 124 on timeout. The scenario's process faults
    (`[[faults]]` kill, freeze, restart) and the live ones (`swarmbed fault kill|freeze|
    thaw|restart --run OUT`) are carried out on the robots' containers (`ContainerFaults`).
    With `view_url`, the live run is streamed from the host to that Rerun viewer (`run
    --backend docker --view [web]`): rerun is not in the image, the published router is.
    """
    from swarmbed.tools import rundir

    compose_file = Path(compose_file)
    spec = _yaml().safe_load(compose_file.read_text())
    meta = spec.get("x-swarmbed") or {}
    if "run" not in meta:
        raise DeployError(f"{compose_file}: no x-swarmbed section; write it with `swarmbed deploy compose`")
    run_dir = Path(run_dir or meta["run_dir"])
    rd = rundir.open_run(run_dir)
    base = compose_command() + ["-p", meta["project"], "-f", str(compose_file)]
    deadline = time.monotonic() + timeout_s
    code = 124
    plan = fault_plan(load(rd.scenario))
    driver = None
    viewer = None
    if view_url is not None:
        # the viewer's side now, the session once the router is published: rerun's import and
        # set-up hold the GIL for seconds on a busy machine (the import alone 4 s at load 17),
        # which mid-run would starve ContainerFaults' clock callback, and a session that does
        # not read stalls the router (congestion control BLOCK); before `up` it costs nothing
        from swarmbed.tools import replay

        viewer = replay.stream_live(rd, None, url=view_url, attach=False)
    phases: dict[str, float] = {}
    t = time.monotonic()
    try:
        try:
            _run(base + ["up", "-d", "--no-build"], what="compose up", timeout=timeout_s,
                 fix=f"the containers' logs are in {rd.logs}/; a missing image: swarmbed deploy image "
                     f"(this file needs {meta.get('image')})")
        except subprocess.TimeoutExpired:
            _say(f"compose up did not finish in {timeout_s:.0f} s: stopping the run")
            return ComposeOutcome(124, [], {})
        phases["up"] = time.monotonic() - t
        t = time.monotonic()
        endpoint = _publish_endpoint(rd, meta)
        if plan and endpoint is None:
            raise DeployError(f"{compose_file}: the scenario schedules process faults, which need the router "
                              "published on the host: write the file without --no-publish")
        if endpoint is not None:  # the scheduled process faults, and the live ones of `swarmbed fault`
            driver = ContainerFaults(rd, plan, endpoint)
        if viewer is not None:
            viewer = viewer.attach(rd, None, connect=[endpoint] if endpoint else None)
        world = _containers(run=meta["run"], service="world")[0]
        left = max(1.0, deadline - time.monotonic())
        try:
            out = subprocess.run(["docker", "wait", world], capture_output=True, text=True, timeout=left)
            code = int(out.stdout.strip() or 1)
        except subprocess.TimeoutExpired:
            _say(f"the world server did not finish in {timeout_s:.0f} s: stopping the run")
            code = 124
        # the launcher's order: robots and radio, then the recorder (SIGTERM finalises the
        # MCAP: summary and indexes), the routers last, with `down`
        phases["run"] = time.monotonic() - t
        t = time.monotonic()
        if driver is not None:
            driver.close()  # no fault after the end
        # a paused robot (scheduled, or frozen live by `swarmbed fault`) could not take its
        # SIGTERM: thawed, it stops cleanly instead of being killed after the grace period
        paused = _run(["docker", "ps", "-q", "--filter", "status=paused", "--filter", f"label=swarmbed.run={meta['run']}"],
                      what="docker ps").stdout.split()
        if paused:
            subprocess.run(["docker", "unpause", *paused], capture_output=True)
        clients = [n for n in spec["services"] if n.startswith("robot-")] + ["radio"]
        subprocess.run(base + ["stop", "-t", "10", *clients], capture_output=True, timeout=180)
        subprocess.run(base + ["stop", "-t", "30", "recorder"], capture_output=True, timeout=60)
    finally:
        if viewer is not None:
            viewer.close()
        done = driver.close() if driver is not None else []
        exit_codes = _save_logs(meta["run"], rd.logs)
        subprocess.run(base + ["down", "--volumes", "--remove-orphans", "-t", "5"], capture_output=True, timeout=180)
        if "run" in phases:
            phases["stop+down"] = time.monotonic() - t
            _say("compose run " + meta["run"] + ": " + ", ".join(f"{k} {v:.1f} s" for k, v in phases.items()))
    return ComposeOutcome(code, done, exit_codes)


def _publish_endpoint(rd: RunDir, meta: dict) -> str | None:
    """The router's endpoint on the host, also written into run.json for `swarmbed fault --run OUT`."""
    from swarmbed.tools import rundir

    routers = _containers(run=meta["run"], service="router")
    if not routers:
        return None
    out = subprocess.run(["docker", "port", routers[0], f"{ROUTER_PORT}/tcp"], capture_output=True, text=True)
    line = out.stdout.strip().splitlines()[0] if out.returncode == 0 and out.stdout.strip() else ""
    if not line:
        return None
    endpoint = f"tcp/{line}"
    rundir.update_meta(rd, endpoint=endpoint, backend="docker", compose_project=meta["project"])
    return endpoint


def _save_logs(run: str, logs_dir: Path) -> dict[str, int | None]:
    """Every container's log into OUT/logs/<service>.log; returns their exit codes."""
    logs_dir.mkdir(parents=True, exist_ok=True)
    codes: dict[str, int | None] = {}
    for cid in _containers(run=run):
        info = subprocess.run(["docker", "inspect", "-f",
                               '{{index .Config.Labels "com.docker.compose.service"}}|{{.State.Status}}|{{.State.ExitCode}}',
                               cid], capture_output=True, text=True)
        name, status, code = (info.stdout.strip().split("|") + ["", "", ""])[:3]
        name = name or cid[:12]  # not a compose service (or inspect failed): the container's id
        codes[name] = int(code) if status == "exited" and code.lstrip("-").isdigit() else None
        with open(logs_dir / f"{name}.log", "wb") as f:
            subprocess.run(["docker", "logs", cid], stdout=f, stderr=subprocess.STDOUT)
    return dict(sorted(codes.items()))


def run_scenario_docker(scenario: Scenario, out_dir: str | Path, *, timeout_s: float | None = None,
                        zones: int = 1, view: bool = False, view_url: str | None = None) -> int:
    """`swarmbed run --backend docker`: write the compose file, run it, write summary.json."""
    t0 = time.monotonic()
    # the containers must run the code this host runs (the scenario was resolved by it):
    # a warm build is seconds when nothing changed, and only the project layer otherwise
    build_image()
    rd, compose_file = write_compose(scenario, out_dir, zones=zones)
    # generous: lockstep runs faster than real time when it can, slower when N is large
    timeout_s = timeout_s or 120.0 + 10.0 * scenario.duration_s
    if view and view_url is None:
        from swarmbed.tools.replay import viewer_url

        view_url = viewer_url()
    outcome = execute_compose(compose_file, rd.path, timeout_s, view_url=view_url)
    code = outcome.code
    from swarmbed.tools.summary import write_summary

    restarts: dict[str, int] = {}  # new processes per robot, as the launcher counts them
    for f in outcome.faults:
        if f["action"] == "restart" and f.get("active", True):  # not a live restart's return
            for k in f["robots"]:
                restarts[f"robot-{k}"] = restarts.get(f"robot-{k}", 0) + 1
    summary = write_summary(
        rd, scenario, wall_time_s=time.monotonic() - t0,
        failure=None if code == 0 else f"the world server's container exited {code}",
        interrupted=False, faults=outcome.faults, exit_codes={**outcome.exit_codes, "world": code},
        restarts=restarts,
    )
    print(f"{scenario.name}: {'success' if summary.get('success') else 'no success'}; run folder {rd.path}")
    return 0 if code == 0 else 1


# -- Kubernetes manifests ----------------------------------------------------------------


def _contiguous(ids: list[int]) -> list[list[int]]:
    runs: list[list[int]] = []
    for k in ids:
        if runs and k == runs[-1][-1] + 1:
            runs[-1].append(k)
        else:
            runs.append([k])
    return runs


def k8s_manifests(scenario: Scenario, rd: RunDir, *, image: str | None = None, zones: int = 1,
                  namespace: str = "swarmbed", storage_class: str | None = None,
                  zone_label: str = "swarmbed.io/zone") -> tuple[list[dict], list[dict]]:
    """(workloads, secrets): the run on a cluster, one zone per host, as Kubernetes objects.

    Zone z's router runs on the nodes labelled `swarmbed.io/zone=z`; its robots too, so
    their traffic stays on the host until it crosses the router mesh. Zone 0 also runs the
    servers (world, radio, recorder) as one Job sharing the run volume.
    """
    image = image or image_tag()
    run = rd.run
    conf = "/etc/swarmbed"
    common_labels = {"app.kubernetes.io/part-of": "swarmbed", "swarmbed.io/run": run}
    security = {
        "runAsNonRoot": True, "runAsUser": 10001, "runAsGroup": 10001,
        "readOnlyRootFilesystem": True, "allowPrivilegeEscalation": False,
        "capabilities": {"drop": ["ALL"]},
    }
    env = [{"name": "HOME", "value": "/tmp"}, {"name": "PYTHONUNBUFFERED", "value": "1"},
           {"name": "RUST_LOG", "value": "error"}]

    def meta(name: str, **labels: str) -> dict:
        return {"name": name, "namespace": namespace, "labels": {**common_labels, **labels}}

    def container(name: str, args: list[str], mounts: list[dict], **extra) -> dict:
        return {"name": name, "image": image, "args": args, "env": env + extra.pop("env", []),
                "securityContext": security, "volumeMounts": [{"name": "tmp", "mountPath": "/tmp"}, *mounts],
                "resources": {"requests": {"cpu": "50m", "memory": "96Mi"}}, **extra}

    def scenario_volume() -> dict:
        return {"name": "scenario", "configMap": {"name": "scenario"}}

    # 0440 + fsGroup: readable by the pod's group (uid 10001 is not the files' owner), no one else
    def secret_volume(secret: str) -> dict:
        return {"name": "secret", "secret": {"secretName": secret, "defaultMode": 0o440}}

    tmp = {"name": "tmp", "emptyDir": {}}
    scn_mount = {"name": "scenario", "mountPath": conf, "readOnly": True}
    secret_mount = {"name": "secret", "mountPath": f"{conf}/secrets", "readOnly": True}

    def client_args(argv: list[str], zone: int, user: str) -> list[str]:
        return argv + ["--scenario", f"{conf}/scenario.toml", "--run", run,
                       "--connect", f"tcp/{router_name(zone)}:{ROUTER_PORT}", "--secret", f"{conf}/secrets/{user}.json"]

    def node_selector(zone: int) -> dict:
        return {zone_label: str(zone)}

    docs: list[dict] = [
        {"apiVersion": "v1", "kind": "Namespace", "metadata": {"name": namespace, "labels": common_labels}},
        {"apiVersion": "v1", "kind": "ConfigMap", "metadata": meta("scenario"),
         "data": {"scenario.toml": rd.scenario.read_text(), "run.json": (rd.path / "run.json").read_text()}},
        # only routers accept connections, and only on the Zenoh port: the compose file's internal network
        {"apiVersion": "networking.k8s.io/v1", "kind": "NetworkPolicy", "metadata": meta("only-routers-listen"),
         "spec": {"podSelector": {}, "policyTypes": ["Ingress"], "ingress": []}},
        {"apiVersion": "networking.k8s.io/v1", "kind": "NetworkPolicy", "metadata": meta("routers-listen"),
         "spec": {"podSelector": {"matchLabels": {"swarmbed.io/role": "router"}}, "policyTypes": ["Ingress"],
                  "ingress": [{"from": [{"podSelector": {}}], "ports": [{"protocol": "TCP", "port": ROUTER_PORT}]}]}},
    ]
    secrets: list[dict] = [
        {"apiVersion": "v1", "kind": "Secret", "type": "Opaque", "metadata": meta("router-credentials"),
         "stringData": {"credentials.json": rd.credentials.read_text()}},
    ]
    for user in ("world", "radio", "recorder"):
        secrets.append({"apiVersion": "v1", "kind": "Secret", "type": "Opaque", "metadata": meta(user),
                        "stringData": {f"{user}.json": rd.secret(user).read_text()}})

    for z in range(zones):
        name = router_name(z)
        labels = {"swarmbed.io/role": "router", "swarmbed.io/zone": str(z)}
        args = ["router", "--scenario", f"{conf}/scenario.toml", "--run", run,
                "--credentials", "/var/run/swarmbed/credentials.json", "--listen", f"tcp/0.0.0.0:{ROUTER_PORT}",
                "--index", str(z)]
        for other in range(z):
            args += ["--connect", f"tcp/{router_name(other)}:{ROUTER_PORT}"]
        pod = {
            "metadata": {"labels": {**common_labels, **labels}},
            "spec": {
                "nodeSelector": node_selector(z),
                "containers": [container(
                    "router", args,
                    # the router writes its user dictionary beside credentials.json: an in-memory
                    # folder with the secret file mounted into it
                    [scn_mount, {"name": "router-state", "mountPath": "/var/run/swarmbed"},
                     {"name": "credentials", "mountPath": "/var/run/swarmbed/credentials.json",
                      "subPath": "credentials.json", "readOnly": True}],
                    ports=[{"name": "zenoh", "containerPort": ROUTER_PORT, "protocol": "TCP"}],
                    readinessProbe={"tcpSocket": {"port": ROUTER_PORT}, "periodSeconds": 1},
                )],
                "volumes": [tmp, scenario_volume(), {"name": "router-state", "emptyDir": {"medium": "Memory"}},
                            {"name": "credentials", "secret": {"secretName": "router-credentials", "defaultMode": 0o440}}],
                "securityContext": {"fsGroup": 10001},
            },
        }
        docs.append({"apiVersion": "apps/v1", "kind": "Deployment", "metadata": meta(name, **labels),
                     "spec": {"replicas": 1, "selector": {"matchLabels": labels}, "template": pod}})
        docs.append({"apiVersion": "v1", "kind": "Service", "metadata": meta(name, **labels),
                     "spec": {"selector": labels, "ports": [{"name": "zenoh", "port": ROUTER_PORT,
                                                             "targetPort": ROUTER_PORT, "protocol": "TCP"}]}})

    for z, ids in enumerate(zones_of(scenario.robot_ids, zones)):
        for block in _contiguous(ids):
            set_name = f"robots-z{z}" if block == ids else f"robots-z{z}-from-{block[0]}"
            labels = {"swarmbed.io/role": "robot", "swarmbed.io/zone": str(z), "swarmbed.io/set": set_name}
            # a pod sees the secrets of its own set only (a StatefulSet's pods share one template)
            secrets.append({"apiVersion": "v1", "kind": "Secret", "type": "Opaque", "metadata": meta(set_name),
                            "stringData": {f"robot-{k}.json": rd.secret(f"robot-{k}").read_text() for k in block}})
            robot_env = [{"name": "ROBOT_ID", "valueFrom": {"fieldRef": {
                "fieldPath": "metadata.labels['apps.kubernetes.io/pod-index']"}}}]
            args = ["agent", "--id", "$(ROBOT_ID)"] + client_args([], z, "robot-$(ROBOT_ID)")
            pod = {
                "metadata": {"labels": {**common_labels, **labels}},
                "spec": {
                    "nodeSelector": node_selector(z),
                    "containers": [container("agent", args, [scn_mount, secret_mount], env=robot_env)],
                    "volumes": [tmp, scenario_volume(), secret_volume(set_name)],
                    "securityContext": {"fsGroup": 10001},
                    "terminationGracePeriodSeconds": 5,
                },
            }
            docs.append({"apiVersion": "v1", "kind": "Service", "metadata": meta(set_name, **labels),
                         "spec": {"clusterIP": "None", "selector": labels}})
            docs.append({"apiVersion": "apps/v1", "kind": "StatefulSet", "metadata": meta(set_name, **labels),
                         "spec": {"serviceName": set_name, "replicas": len(block),
                                  "ordinals": {"start": block[0]},  # pod index = robot id
                                  "podManagementPolicy": "Parallel",
                                  "selector": {"matchLabels": labels}, "template": pod}})

    pvc_spec: dict = {"accessModes": ["ReadWriteOnce"], "resources": {"requests": {"storage": "2Gi"}}}
    if storage_class:
        pvc_spec["storageClassName"] = storage_class
    docs.append({"apiVersion": "v1", "kind": "PersistentVolumeClaim", "metadata": meta("run"), "spec": pvc_spec})
    run_mount = {"name": "run", "mountPath": "/run"}
    servers = [
        container("recorder", client_args(["record"], 0, "recorder") + ["--out", "/run"],
                  [scn_mount, run_mount, {"name": "recorder", "mountPath": f"{conf}/secrets", "readOnly": True}]),
        container("radio", client_args(["radio"], 0, "radio") + ["--out", "/run"],
                  [scn_mount, run_mount, {"name": "radio", "mountPath": f"{conf}/secrets", "readOnly": True}]),
        container("world", client_args(["world"], 0, "world") + ["--out", "/run"],
                  [scn_mount, run_mount, {"name": "world", "mountPath": f"{conf}/secrets", "readOnly": True}]),
    ]
    labels = {"swarmbed.io/role": "servers", "swarmbed.io/zone": "0"}
    docs.append({
        "apiVersion": "batch/v1", "kind": "Job", "metadata": meta("servers", **labels),
        "spec": {"backoffLimit": 0, "template": {
            "metadata": {"labels": {**common_labels, **labels}},
            "spec": {
                "restartPolicy": "Never",
                "nodeSelector": node_selector(0),
                "containers": servers,
                "volumes": [tmp, scenario_volume(), {"name": "run", "persistentVolumeClaim": {"claimName": "run"}}]
                + [{"name": u, "secret": {"secretName": u, "defaultMode": 0o440}} for u in ("world", "radio", "recorder")],
                "securityContext": {"fsGroup": 10001},
            },
        }},
    })
    return docs, secrets


def write_manifests(scenario: Scenario, out_dir: str | Path, *, run_name: str | None = None, **kw) -> list[Path]:
    """OUT/run/ (the run folder), OUT/swarmbed.yaml (workloads) and OUT/secrets.yaml (credentials)."""
    from swarmbed.tools import rundir

    out = Path(out_dir)
    rd = rundir.prepare(scenario, out / "run", run_name)
    docs, secrets = k8s_manifests(scenario, rd, **kw)
    for d in docs + secrets:
        errors = validate_k8s(d)
        if errors:
            raise DeployError(f"generated {d['kind']} {d['metadata']['name']} is invalid: {errors[0]}")
    head = (f"# swarmbed {version()}: run {rd.run} of {scenario.name!r}, {len(scenario.robot_ids)} robots in "
            f"{kw.get('zones', 1)} zone(s)\n# kubectl apply -f secrets.yaml -f swarmbed.yaml\n")
    work = out / "swarmbed.yaml"
    work.write_text(head + _dump(docs))
    sec = out / "secrets.yaml"
    sec.write_text("# the run's credentials: keep this file out of version control\n" + _dump(secrets))
    sec.chmod(0o600)
    return [work, sec]


# -- validation --------------------------------------------------------------------------


def _validator(schema_file: Path, cls=None):
    import jsonschema

    schema = json.loads(schema_file.read_text())
    return (cls or jsonschema.validators.validator_for(schema))(schema)


def validate_k8s(doc: dict) -> list[str]:
    """Schema errors of one Kubernetes object (empty: valid), against the vendored v1.31 schemas."""
    kind = doc.get("kind")
    schema_file = K8S_SCHEMAS / f"{str(kind).lower()}.json"
    if not schema_file.exists():
        return [f"kind {kind!r} has no vendored schema in {K8S_SCHEMAS} (add it to deploy/schemas/vendor_k8s.py)"]
    return [f"{'/'.join(map(str, e.absolute_path)) or '<root>'}: {e.message}"
            for e in _validator(schema_file).iter_errors(doc)]


def validate_compose(doc: dict) -> list[str]:
    """Schema errors of a compose file against the Compose Specification (docker-compose 1.29's copy)."""
    return [f"{'/'.join(map(str, e.absolute_path)) or '<root>'}: {e.message}"
            for e in _validator(SCHEMA_DIR / "compose-spec.json", _draft4()).iter_errors(doc)]


def _draft4():
    # what docker-compose itself validates with (its schema's $schema names a draft it does not follow)
    from jsonschema import Draft4Validator

    return Draft4Validator


# -- the command line --------------------------------------------------------------------


def _scenario_args(p) -> None:
    p.add_argument("scenario", help="a scenario file, or the name of a shipped one (scenarios/*.toml)")
    p.add_argument("--robots", type=int, default=None, help="robots in all (explorers fill up)")
    p.add_argument("--seed", type=int, default=None)
    p.add_argument("--clock", choices=("lockstep", "realtime"), default=None)
    p.add_argument("--duration", type=float, default=None, metavar="SECONDS", help="simulated seconds")
    p.add_argument("--zones", type=int, default=1, help="routers (one per host); robots split between them")
    p.add_argument("--image", default=None, help="image to run (default swarmbed:<version>)")
    p.add_argument("--run-name", default=None, help="the run's name (default: random)")


def add_arguments(p) -> None:
    sub = p.add_subparsers(dest="what", metavar="WHAT", required=True)
    img = sub.add_parser("image", help="build the swarmbed image here, from Debian packages and cached wheels")
    img.add_argument("--tag", default=None, help="default swarmbed:<version>")
    img.add_argument("--base-image", default=None,
                     help=f"a registry image to start from (e.g. {DEFAULT_BASE}); default: make one with mmdebstrap")
    img.add_argument("--mirror", default=None, help="Debian mirror for mmdebstrap (default: this machine's apt source)")
    img.add_argument("--cache", default=None, help="cache folder (default ~/.cache/swarmbed or $SWARMBED_CACHE)")
    img.add_argument("--source", default=None, help="the source checkout to build (default: this one)")
    img.add_argument("--context-only", metavar="DIR", default=None,
                     help="only write the build context (Dockerfile, requirements, wheels) to DIR")
    comp = sub.add_parser("compose", help="write a run folder and its compose file")
    _scenario_args(comp)
    comp.add_argument("-o", "--output", default=None, help="the compose file (default OUT/compose.yaml)")
    comp.add_argument("--out", default=None, help="the run folder (default runs/<scenario>-docker)")
    comp.add_argument("--no-publish", action="store_true", help="do not publish the router on 127.0.0.1")
    up = sub.add_parser("up", help="run a compose file to the end (robots may be killed on purpose)")
    up.add_argument("compose_file")
    up.add_argument("--timeout", type=float, default=600.0, metavar="SECONDS")
    man = sub.add_parser("manifests", help="write Kubernetes manifests for a multi-host run")
    _scenario_args(man)
    man.add_argument("-o", "--output", required=True, help="folder for swarmbed.yaml, secrets.yaml and run/")
    man.add_argument("--namespace", default="swarmbed")
    man.add_argument("--storage-class", default=None)
    from swarmbed.tools import stack

    stack.add_arguments(sub, _scenario_args)


def _scenario(args) -> Scenario:
    """The scenario with the command line applied, as `swarmbed run` applies it.

    Not `launcher.resolve`: that module brings Zenoh in, and writing files needs none.
    """
    sc = load(args.scenario)
    if args.robots is not None:
        sc = sc.with_robot_count(args.robots)
    if args.duration is not None and args.duration <= 0:
        raise ConfigError(f"--duration {args.duration}: expected > 0")
    changes = {"seed": args.seed, "clock": args.clock, "duration_s": args.duration}
    return sc.replace(**{k: v for k, v in changes.items() if v is not None})


def run(args) -> int:
    try:
        return _dispatch(args)
    except DeployError as exc:
        print(f"swarmbed deploy {args.what}: error: {exc}", file=sys.stderr)
        return 1


def _dispatch(args) -> int:
    if args.what == "image":
        cache = Path(args.cache) if args.cache else cache_root()
        source = Path(args.source).resolve() if args.source else REPO
        if args.context_only:
            ctx = write_context(Path(args.context_only), cache, source)
            print(f"build context in {ctx}: docker build --build-arg BASE_IMAGE={DEFAULT_BASE} -t {image_tag()} {ctx}")
            return 0
        tag, times = build_image(tag=args.tag, base_image=args.base_image, cache=cache, mirror=args.mirror,
                                 source=source)
        steps = ", ".join(f"{k[:-2]} {v:.1f} s" for k, v in times.items())
        print(f"{tag} built ({steps})")
        return 0
    if args.what == "compose":
        sc = _scenario(args)
        out = Path(args.out) if args.out else Path("runs") / f"{sc.name}-docker"
        rd, path = write_compose(sc, out, args.output, run_name=args.run_name, image=args.image, zones=args.zones,
                                 publish_router=not args.no_publish)
        print(f"{path}: run {rd.run}, {len(sc.robot_ids)} robots, {args.zones} zone(s); run folder {rd.path}")
        print(f"  docker compose -p {compose_project(rd.run)} -f {path} up --abort-on-container-exit --exit-code-from world")
        return 0
    if args.what == "up":
        if not Path(args.compose_file).is_file():
            raise FileNotFoundError(f"{args.compose_file}: no such compose file (write one with "
                                    "`swarmbed deploy compose SCENARIO --out DIR`: DIR/compose.yaml)")
        code = run_compose(args.compose_file, None, args.timeout)
        print(f"world server exited {code}")
        return code
    if args.what == "manifests":
        sc = _scenario(args)
        paths = write_manifests(sc, args.output, run_name=args.run_name, image=args.image, zones=args.zones,
                                namespace=args.namespace, storage_class=args.storage_class)
        print("wrote " + ", ".join(str(p) for p in paths) + "; label each host: kubectl label node NODE swarmbed.io/zone=Z")
        return 0
    if args.what == "stack":
        from swarmbed.tools import stack

        return stack.run_cli(args)
    raise DeployError(f"unknown deploy step {args.what!r}")
