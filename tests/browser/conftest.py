"""Browser tests: Rerun's web viewer as served by swarmbed, in a real headless Chromium.

The viewer draws everything on a wgpu canvas (WebGL through Chromium's software
rasterizer, SwiftShader, here), so the page has no text to read. What proves that the
run reached the browser is the viewer's own store: the page keeps its `WebHandle` as
`window._handle`, whose `save_recording()` encodes the active recording as RRD bytes; the
tests read those back with rerun's `RrdReader` (entities, the tick timeline, the events).
A screenshot, compared with the viewer's empty start page, shows that it was drawn.

Prerequisites, as the docker tests get theirs: Debian's `chromium` and `chromium-driver`,
installed with apt-get when missing and we are root (as CI is), and selenium (the test
extra). Where they cannot be had, the tests skip and say why; under CI (CI=true) they fail
instead, so a machine that lost them cannot pass by skipping.
"""

from __future__ import annotations

import base64
import os
import shutil
import socket
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import pytest

CHROMIUM, CHROMEDRIVER = "chromium", "chromedriver"
PAGE_TIMEOUT_S = 240.0  # the 20 MB wasm under a software rasterizer on two busy cores: 20-60 s here


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def _missing(reason: str) -> None:
    if os.environ.get("CI"):
        pytest.fail(f"{reason} (CI=true: a browser test must run in CI, not skip)")
    pytest.skip(reason)


def _ensure_chromium() -> tuple[str, str]:
    """(chromium, chromedriver) paths; apt-get installs them when they are missing and we are root."""
    if not (shutil.which(CHROMIUM) and shutil.which(CHROMEDRIVER)):
        fix = "apt-get update && apt-get install -y chromium chromium-driver"
        if os.geteuid() != 0 or shutil.which("apt-get") is None:
            _missing(f"no headless Chromium here (`chromium`, `chromedriver`); as root: {fix}")
        env = dict(os.environ, DEBIAN_FRONTEND="noninteractive")
        for argv in (["apt-get", "update", "-qq"], ["apt-get", "install", "-y", "-qq", "chromium", "chromium-driver"]):
            proc = subprocess.run(argv, capture_output=True, text=True, env=env, timeout=1200)
            if proc.returncode != 0:
                _missing(f"{' '.join(argv)} failed (exit {proc.returncode}): {proc.stderr.strip()[-400:]}; fix: {fix}")
    return shutil.which(CHROMIUM), shutil.which(CHROMEDRIVER)


@pytest.fixture(scope="session")
def chromium_paths() -> tuple[str, str]:
    try:
        import selenium  # noqa: F401
    except ImportError:
        _missing('selenium is not installed: pip install -c constraints.txt -e ".[test]"')
    return _ensure_chromium()


@dataclass
class Page:
    driver: object

    def open_viewer(self, url: str, timeout_s: float = PAGE_TIMEOUT_S) -> None:
        """Load the page and wait until the viewer app runs (its WebHandle is up, not crashed)."""
        self.driver.get(url)
        deadline = time.monotonic() + timeout_s
        state = None
        while time.monotonic() < deadline:
            state = self.driver.execute_script(
                "const h = window._handle; if (!h) return 'loading';"
                "return h.has_panicked() ? 'panicked: ' + h.panic_message() : 'running';"
            )
            if state == "running":
                return
            if state.startswith("panicked"):
                raise AssertionError(f"the web viewer crashed: {state}")
            time.sleep(0.5)  # polling the page; the viewer has no event to wait on from here
        raise AssertionError(f"the web viewer did not start in {timeout_s:.0f} s (last state: {state})")

    def recording(self, into: Path) -> Path | None:
        """The viewer's active recording as the browser holds it, written to `into` (None if it has none yet)."""
        b64 = self.driver.execute_script(
            "try { const b = window._handle.save_recording(); let s = '';"
            "  for (let i = 0; i < b.length; i += 0x8000) s += String.fromCharCode.apply(null, b.subarray(i, i + 0x8000));"
            "  return btoa(s); } catch (e) { return null; }"
        )
        if not b64:
            return None
        into.write_bytes(base64.b64decode(b64))
        return into

    def wait_recording(self, into: Path, ready, timeout_s: float = PAGE_TIMEOUT_S) -> dict[str, dict]:
        """The browser's recording (`rrd_contents`) once `ready(contents)` holds; fails after `timeout_s`."""
        deadline = time.monotonic() + timeout_s
        contents: dict[str, dict] = {}
        pause_s = 1.0
        while time.monotonic() < deadline:
            if self.recording(into) is not None:
                contents = rrd_contents(into)
                if ready(contents):
                    return contents
            # polling the page, the data streams in over seconds; each look encodes the whole
            # recording in the page and decodes it here, so look less often as time goes by
            time.sleep(min(pause_s, max(0.0, deadline - time.monotonic())))
            pause_s = min(2 * pause_s, 8.0)
        raise AssertionError(
            f"the run did not reach the browser in {timeout_s:.0f} s; it holds {sorted(contents)[:20]}"
        )

    def screenshot(self, path: Path) -> Path:
        self.driver.save_screenshot(str(path))
        return path

    @staticmethod
    def differing_fraction(a: Path, b: Path) -> float:
        return differing_fraction(a, b)


@pytest.fixture
def page(chromium_paths):
    """A headless Chromium page (1600 x 1000), quit at teardown with its driver."""
    from selenium import webdriver
    from selenium.webdriver.chrome.service import Service

    chromium, chromedriver = chromium_paths
    options = webdriver.ChromeOptions()
    options.binary_location = chromium
    for arg in (
        "--headless=new",
        "--no-sandbox",
        "--disable-dev-shm-usage",
        "--window-size=1600,1000",
        "--use-angle=swiftshader",
        "--enable-unsafe-swiftshader",
        "--ignore-gpu-blocklist",
        "--no-first-run",
        "--disable-extensions",
        "--disable-background-networking",
    ):
        options.add_argument(arg)
    service = Service(chromedriver, port=free_port())
    driver = webdriver.Chrome(service=service, options=options)
    driver.set_script_timeout(60)
    try:
        yield Page(driver)
    finally:
        driver.quit()


def rrd_contents(rrd: Path) -> dict[str, dict]:
    """entity path -> {"rows": temporal rows, "ticks": set of `tick` values, "static": bool}."""
    from rerun.chunk import RrdReader

    out: dict[str, dict] = {}
    for ch in RrdReader(rrd).stream():
        e = out.setdefault(ch.entity_path, {"rows": 0, "ticks": set(), "static": False})
        if ch.is_static:
            e["static"] = True
            continue
        e["rows"] += ch.num_rows
        rb = ch.to_record_batch()
        if "tick" in rb.schema.names:
            e["ticks"].update(t for t in rb.column("tick").to_pylist() if t is not None)
    return out


def differing_fraction(a: Path, b: Path, threshold: int = 24) -> float:
    """The fraction of pixels whose colour differs by more than `threshold` (of 255) between two PNGs."""
    import numpy as np
    from PIL import Image

    x = np.asarray(Image.open(a).convert("RGB"), np.int16)
    y = np.asarray(Image.open(b).convert("RGB"), np.int16)
    h, w = min(x.shape[0], y.shape[0]), min(x.shape[1], y.shape[1])
    return float((np.abs(x[:h, :w] - y[:h, :w]).max(axis=2) > threshold).mean())
