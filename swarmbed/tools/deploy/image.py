"""`swarmbed deploy image`: the one image of every process of a run, built here from nothing.

No registry is reachable where this project is built, so the base image is made from
Debian's own packages: `mmdebstrap` writes a bookworm root file system with python3 into
a tarball and `docker import` turns it into `swarmbed-base:<key>`, the key a hash of that
recipe. The runtime dependencies, pinned (by the checkout's lock, constraints.txt, or to
what this venv holds when swarmbed runs from a wheel), less the viewer and the plots
(`IMAGE_LEAVES_OUT`), are fetched once into a wheel cache and installed with `pip install
--no-index`. Layers: the dependencies (cached until a pin changes), the project's wheel (a
code change rebuilds only that), then any `--with` controller folders. The project's wheel
is built from the source checkout, or, installed from a wheel, repacked from the installed
files. Everything cached lives under ~/.cache/swarmbed (or $SWARMBED_CACHE), one build at a
time per cache (a file lock). docs/deploy.md tells the rest and the timings.
"""

from __future__ import annotations

import base64
import contextlib
import fcntl
import hashlib
import importlib.metadata as metadata
import json
import os
import shutil
import subprocess
import sys
import tempfile
import time
import zipfile
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

from packaging.requirements import Requirement
from packaging.utils import canonicalize_name, parse_wheel_filename

from swarmbed.tools.deploy import files
from swarmbed.tools.deploy.host import (
    DeployError,
    cache_root,
    image_id,
    image_tag,
    run_host,
    say,
    version,
)
from swarmbed.tools.deploy.layout import (
    CONTROLLER_PATH_ENV,
    IMAGE_CONTROLLERS,
    controller_folders,
    controller_path,
)

DEFAULT_BASE = "python:3.11-slim"  # what the Dockerfile uses where a registry is reachable


def _checkout() -> Path | None:
    """The source checkout this code runs from, or None when it runs from an installed wheel."""
    root = Path(__file__).resolve().parents[3]
    return root if (root / "pyproject.toml").is_file() and (root / "swarmbed" / "cli.py").is_file() else None


CHECKOUT = _checkout()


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
        say(f"base {recipe.tag}: cached")
        return recipe.tag
    tarball = cache / "base" / f"{recipe.key}.tar"
    if not tarball.exists():
        _ensure_mmdebstrap()
        tarball.parent.mkdir(parents=True, exist_ok=True)
        partial = tarball.with_suffix(".partial.tar")
        t0 = time.monotonic()
        say(f"making the Debian {recipe.suite} root file system from {recipe.mirror} (once; ~30 s)")
        run_host(
            recipe.mmdebstrap_argv(partial),
            what="mmdebstrap",
            fix="check that the mirror in /etc/apt/sources.list* answers (apt-get update)",
        )
        partial.rename(tarball)  # only a complete tarball is ever cached
        say(f"root file system: {tarball.stat().st_size / 1e6:.0f} MB in {time.monotonic() - t0:.0f} s")
    digest = _sha256(tarball)
    run_host(
        [
            "docker",
            "import",
            "--change",
            "ENV PATH=/usr/local/sbin:/usr/local/bin:/usr/sbin:/usr/bin:/sbin:/bin",
            "--change",
            'CMD ["/bin/sh"]',
            "--message",
            f"mmdebstrap {recipe.suite} rootfs sha256:{digest}",
            str(tarball),
            recipe.tag,
        ],
        what="docker import",
        fix="is the Docker engine running? (docker info)",
    )
    say(f"base {recipe.tag}: imported")
    return recipe.tag


def _ensure_mmdebstrap() -> None:
    """mmdebstrap, installed from Debian's packages when we are root (as CI is), else the fix."""
    if shutil.which("mmdebstrap"):
        return
    fix = (
        "apt-get update && apt-get install -y mmdebstrap "
        f"(or pass --base-image {DEFAULT_BASE} where a registry is reachable)"
    )
    if os.geteuid() != 0 or shutil.which("apt-get") is None:
        raise DeployError(f"mmdebstrap is needed to make the base image without a registry.\nfix: {fix}")
    say("installing mmdebstrap (apt-get)")
    env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
    run_host(["apt-get", "update", "-qq"], what="apt-get update", fix=fix, env=env)
    run_host(["apt-get", "install", "-y", "-qq", "mmdebstrap"], what="apt-get install mmdebstrap", fix=fix, env=env)


def _sha256(path: Path) -> str:
    h = hashlib.sha256()
    with open(path, "rb") as f:
        for block in iter(lambda: f.read(1 << 20), b""):
            h.update(block)
    return h.hexdigest()


def _image_exists(tag: str) -> bool:
    return image_id(tag) is not None


def _drop_replaced(image_id: str) -> None:
    """The image a rebuild took the tag from, if nothing else names or uses it.

    Each code change would otherwise leave a nameless image behind. One with another tag is
    left alone, and `docker rmi` without -f refuses one a container (even a stopped one) uses.
    """
    out = subprocess.run(
        ["docker", "image", "inspect", "-f", "{{len .RepoTags}}", image_id], capture_output=True, text=True
    )
    if out.returncode == 0 and out.stdout.strip() == "0":
        subprocess.run(["docker", "rmi", image_id], capture_output=True)


# What a run's processes never import: the viewer (rerun-sdk, with pyarrow: 660 MB) and the
# plots (matplotlib); `swarmbed replay` and `report` run on the host, on the run folder.
# Left out, the image is a third of the size and builds in half the time.
IMAGE_LEAVES_OUT = ("rerun-sdk", "matplotlib")


def runtime_requirements(
    dist: str = "swarmbed", leave_out: Iterable[str] = (), extras: Iterable[str] = ()
) -> list[str]:
    """`name==version` for every runtime dependency of `dist` (and of its `extras`), as
    installed in this venv, but for `leave_out` and what only they need.

    The image gets exactly what the tests ran against, not whatever the index serves today.
    """
    skip = {canonicalize_name(n) for n in leave_out}
    pins: dict[str, str] = {}
    todo: list[tuple[Requirement, frozenset[str]]] = [
        (Requirement(r), frozenset({"", *extras}))
        for r in metadata.requires(dist) or []
        if canonicalize_name(Requirement(r).name) not in skip
    ]
    while todo:
        req, active_extras = todo.pop()
        if req.marker is not None and not any(req.marker.evaluate({"extra": e}) for e in active_extras):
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


def wheel_matches(path: Path, pin: str) -> bool:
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
    missing = [p for p in pins if not any(wheel_matches(w, p) for w in have)]
    if missing:
        say(f"fetching {len(missing)} wheels into {wheel_dir} (once)")
        # --no-deps: the pins are already the whole closure; pip wheel builds any sdist-only pin
        run_host(
            [sys.executable, "-m", "pip", "wheel", "--no-deps", "--wheel-dir", str(wheel_dir), *missing],
            what="pip wheel",
            fix="the package index must be reachable once to fill the wheel cache",
        )
        have = list(wheel_dir.glob("*.whl"))
    chosen = []
    for p in pins:
        match = [w for w in have if wheel_matches(w, p)]
        if not match:
            raise DeployError(f"no wheel for {p} in {wheel_dir} after pip wheel")
        chosen.append(sorted(match)[-1])
    return chosen


# what of a source checkout never goes into the project's wheel (its clean copy leaves it out)
SOURCE_IGNORE = shutil.ignore_patterns(
    ".git",
    ".venv",
    "runs",
    ".cache",
    "__pycache__",
    "*.egg-info",
    "build",
    "dist",
    ".pytest_cache",
    ".ruff_cache",
    ".hypothesis",
    ".mypy_cache",
    ".grimp_cache",
    ".import_linter_cache",
    "*.rrd",
)


def build_project_wheel(out_dir: Path, cache: Path, source: Path | None = None) -> Path:
    """The project's own wheel, reproducibly: built from a clean copy of the source checkout
    `source` (default: the one this code runs from), or, with no checkout, repacked from
    the installed distribution (`repack_installed`).

    SOURCE_DATE_EPOCH pins the zip timestamps, so unchanged source gives the same bytes and
    Docker reuses the layer; the build backend comes from the wheel cache, so a warm build
    needs no index.
    """
    source = source or CHECKOUT
    if source is None:
        return repack_installed(out_dir)
    if not (source / "pyproject.toml").exists():
        raise DeployError(f"{source}: no pyproject.toml; --source names a source checkout of swarmbed")
    backend = cache / "build-backend"
    backend.mkdir(parents=True, exist_ok=True)
    if not list(backend.glob("setuptools-*.whl")):
        run_host(
            [sys.executable, "-m", "pip", "download", "--only-binary=:all:", "--dest", str(backend), "setuptools>=68"],
            what="pip download setuptools",
        )
    out_dir.mkdir(parents=True, exist_ok=True)
    with tempfile.TemporaryDirectory(prefix="swarmbed-src-") as tmp:
        src = Path(tmp) / "src"
        shutil.copytree(source, src, ignore=SOURCE_IGNORE, symlinks=True)
        env = dict(os.environ, SOURCE_DATE_EPOCH="315532800", PIP_FIND_LINKS=str(backend))
        run_host(
            [
                sys.executable,
                "-m",
                "pip",
                "wheel",
                "--no-deps",
                "--no-index",
                "--find-links",
                str(backend),
                "--wheel-dir",
                str(out_dir),
                str(src),
            ],
            what="pip wheel (the project)",
            env=env,
        )
    wheels = sorted(out_dir.glob("swarmbed-*.whl"))
    if len(wheels) != 1:
        raise DeployError(f"expected one swarmbed wheel in {out_dir}, found {[w.name for w in wheels]}")
    return wheels[0]


# what an installer adds to a distribution's files and a wheel must not carry
_INSTALLER_FILES = ("INSTALLER", "REQUESTED", "direct_url.json", "RECORD")


def repack_installed(out_dir: Path, dist: str = "swarmbed") -> Path:
    """The wheel of the installed distribution `dist`, written back from its installed files.

    Installed from a wheel there is no source to build, and no index to fetch the wheel
    from: but the files pip installed (its RECORD) are the wheel's, less the compiled
    caches and the scripts pip made. Fixed timestamps and order: the same install gives
    the same bytes. An editable install has no files to repack: build from its checkout.
    """
    d = metadata.distribution(dist)
    site = Path(str(d.locate_file("")))
    info = next((f.parts[0] for f in d.files or [] if f.name == "METADATA" and f.parts[0].endswith(".dist-info")), None)
    if info is None:
        raise DeployError(f"{dist}: no .dist-info among its installed files; reinstall it")
    entries = []
    for f in d.files or []:
        rel = f.as_posix()
        if rel.startswith("..") or "__pycache__" in rel or rel.endswith(".pyc"):
            continue  # scripts outside site-packages, compiled caches
        if rel.startswith(info + "/") and rel.split("/", 1)[1] in _INSTALLER_FILES:
            continue
        entries.append(rel)
    if not any(e.endswith("/cli.py") for e in entries):
        raise DeployError(
            f"{dist} is not installed from a wheel here (an editable install?): "
            "pass --source CHECKOUT to build from the source"
        )
    tags = [
        line.split(":", 1)[1].strip() for line in (d.read_text("WHEEL") or "").splitlines() if line.startswith("Tag:")
    ]
    wheel_tags = tags[0] if tags else "py3-none-any"
    name = f"{canonicalize_name(dist).replace('-', '_')}-{d.version}-{wheel_tags}.whl"
    out_dir.mkdir(parents=True, exist_ok=True)
    path = out_dir / name
    record = []
    stamp = (1980, 1, 1, 0, 0, 0)
    with zipfile.ZipFile(path, "w", zipfile.ZIP_DEFLATED) as z:
        for rel in sorted(entries):
            data = (site / rel).read_bytes()
            z.writestr(zipfile.ZipInfo(rel, stamp), data)
            digest = base64.urlsafe_b64encode(hashlib.sha256(data).digest()).rstrip(b"=").decode()
            record.append(f"{rel},sha256={digest},{len(data)}")
        record.append(f"{info}/RECORD,,")
        z.writestr(zipfile.ZipInfo(f"{info}/RECORD", stamp), "\n".join(record) + "\n")
    return path


def write_context(context: Path, cache: Path, source: Path | None = None, with_dirs: Iterable[str | Path] = ()) -> Path:
    """The build context the Dockerfile expects: requirements.txt, wheels/, project/, and
    controllers/ with each `--with` folder (the Dockerfile then copies them in last)."""
    source = source or CHECKOUT
    baked = controller_folders(with_dirs, IMAGE_CONTROLLERS)  # before anything is written
    if context.exists():
        shutil.rmtree(context)
    (context / "wheels").mkdir(parents=True)
    pins = runtime_requirements(leave_out=IMAGE_LEAVES_OUT)
    lock = source / "constraints.txt" if source is not None else None
    if lock is not None and lock.exists():
        pins = locked_pins(pins, lock)
        pinned_by = "constraints.txt"
    else:
        pinned_by = "the versions installed where it was written"
    for w in ensure_wheels(pins, cache / "wheels"):
        _link_or_copy(w, context / "wheels" / w.name)
    (context / "requirements.txt").write_text(
        f"# the runtime closure of swarmbed but {', '.join(IMAGE_LEAVES_OUT)}, pinned by {pinned_by}\n"
        + "\n".join(pins)
        + "\n"
    )
    build_project_wheel(context / "project", cache, source)
    dockerfile = files.data("Dockerfile").read_text()
    if baked:
        for host, target in baked:
            shutil.copytree(
                host,
                context / "controllers" / Path(target).name,
                ignore=shutil.ignore_patterns("__pycache__", "*.pyc", ".git"),
            )
        # the last layer, so a controller change rebuilds only it; readable by any uid the
        # containers run as (the caller's, or 10001 on a cluster)
        dockerfile += (
            "\n# the controller folders of `swarmbed deploy image --with DIR`\n"
            f"COPY controllers/ {IMAGE_CONTROLLERS}/\n"
            f"RUN chmod -R a+rX {IMAGE_CONTROLLERS}\n"
            f"ENV {CONTROLLER_PATH_ENV}={controller_path(t for _h, t in baked)}\n"
        )
    (context / "Dockerfile").write_text(dockerfile)
    return context


def _link_or_copy(src: Path, dst: Path) -> None:
    try:
        os.link(src, dst)  # same file system: no copy of 200 MB of wheels per build
    except OSError:
        shutil.copy2(src, dst)


WITH_LABEL = "swarmbed.with"  # the image's --with folders, so a run's rebuild keeps them


def baked_dirs(tag: str | None = None) -> list[Path]:
    """The controller folders the image `tag` was built `--with` (its label), those still on
    this host: `swarmbed run --backend docker|swarm` rebuilds the image with them, so that an
    image made with `deploy image --with DIR` keeps DIR through the runs' warm rebuilds."""
    out = subprocess.run(
        [
            "docker",
            "image",
            "inspect",
            "--format",
            '{{ index .Config.Labels "' + WITH_LABEL + '" }}',
            tag or image_tag(),
        ],
        capture_output=True,
        text=True,
        timeout=60,
    )
    if out.returncode != 0:
        return []
    dirs = [Path(d) for d in out.stdout.strip().split(os.pathsep) if d and d != "<no value>"]
    gone = [d for d in dirs if not d.is_dir()]
    if gone:
        say(f"the image was built --with {', '.join(map(str, gone))}, no longer on this host: rebuilt without it")
    return [d for d in dirs if d.is_dir()]


def build_image(
    *,
    tag: str | None = None,
    base_image: str | None = None,
    cache: Path | None = None,
    mirror: str | None = None,
    base_repository: str = "swarmbed-base",
    source: Path | None = None,
    with_dirs: Iterable[str | Path] = (),
) -> tuple[str, dict[str, float]]:
    """Build `swarmbed:<version>` from the source checkout `source` (default: this one, or
    the installed wheel), with the controller folders `with_dirs` in it; returns the tag
    and the seconds each step took."""
    cache = cache or cache_root()
    tag = tag or image_tag()
    times: dict[str, float] = {}
    t = time.monotonic()
    with _build_lock(cache):
        waited = time.monotonic() - t
        if waited > 1.0:
            say(f"waited {waited:.0f} s for another build with the cache {cache}")
        t = time.monotonic()
        if base_image is None:
            base_image = ensure_base_image(BaseRecipe(mirror or debian_mirror(), repository=base_repository), cache)
        times["base_s"] = time.monotonic() - t
        t = time.monotonic()
        context = write_context(cache / "context", cache, source, with_dirs)
        times["wheels_s"] = time.monotonic() - t
        t = time.monotonic()
        say(f"docker build {tag} from {base_image}")
        before = image_id(tag)
        # the legacy builder: this engine has no buildx, and the Dockerfile needs nothing newer
        run_host(
            [
                "docker",
                "build",
                "--build-arg",
                f"BASE_IMAGE={base_image}",
                "--label",
                f"org.opencontainers.image.version={version()}",
                "--label",
                f"{WITH_LABEL}={os.pathsep.join(str(Path(d).resolve()) for d in with_dirs)}",
                "-t",
                tag,
                str(context),
            ],
            what="docker build",
            env=dict(os.environ, DOCKER_BUILDKIT="0"),
            fix="see the build output above; `docker info` must answer",
        )
        times["docker_build_s"] = time.monotonic() - t
        if before is not None and before != image_id(tag):
            _drop_replaced(before)
    times["total_s"] = sum(times.values())
    return tag, times


@contextlib.contextmanager
def _build_lock(cache: Path):
    """One build at a time per cache folder: two test sessions (or a session and a user) on
    one machine share ~/.cache/swarmbed, and one's context must not be rewritten under the
    other's `docker build`. The second build then finds every layer cached."""
    cache.mkdir(parents=True, exist_ok=True)
    with open(cache / "build.lock", "w") as f:
        fcntl.flock(f, fcntl.LOCK_EX)
        try:
            yield
        finally:
            fcntl.flock(f, fcntl.LOCK_UN)
