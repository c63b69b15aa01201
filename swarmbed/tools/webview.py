"""Rerun's web viewer, served from this machine: `replay --web` and `run --view web`.

A lab server, a container host or CI has no display; a browser elsewhere does. The `rerun`
binary that rerun-sdk ships serves two things: the viewer's page (HTTP, `--port`) and the
gRPC proxy that the page reads the data from (`--grpc-port`). It serves either a recording
(`replay --web`: the `.rrd` it wrote) or, with no file, whatever an SDK streams into the
proxy (`run --view web`: the live view of `replay.stream_live`). Both ports are bound to
127.0.0.1 unless `--bind` says otherwise: a run is never on the network by default.

Why the binary and not `rr.serve_grpc()` + `rr.serve_web_viewer()` in-process: in
rerun-sdk 0.46.1 both bind every interface (0.0.0.0) and take no address; the CLI takes
`--bind`. The server runs in its own session (Ctrl-C reaches swarmbed, which stops it) and
dies with its parent (PR_SET_PDEATHSIG) however swarmbed ends.

From another machine, an SSH tunnel of both ports, then the same URL in its browser:

    ssh -N -L 9090:127.0.0.1:9090 -L 9877:127.0.0.1:9877 USER@THIS-HOST
"""

from __future__ import annotations

import contextlib
import ctypes
import ipaddress
import os
import signal
import socket
import subprocess
import tempfile
import threading
import time
from dataclasses import dataclass, field
from pathlib import Path
from typing import IO
from urllib.parse import quote

from swarmbed.core.errors import UserError
from swarmbed.core.shutdown import terminate

DEFAULT_WEB_PORT = 9090  # Rerun's own default for the page
DEFAULT_GRPC_PORT = 9877  # not 9876: that is where a native viewer listens (`--view`)
READY_TIMEOUT_S = 60.0
STOP_TIMEOUT_S = 10.0


def add_arguments(p, prefix: str = "") -> None:
    """--port, --grpc-port, --bind (with `prefix`: --web-port, ... for `swarmbed run`)."""
    p.add_argument(
        f"--{prefix}port",
        type=int,
        default=None,
        metavar="P",
        help=f"the web viewer's HTTP port (default {DEFAULT_WEB_PORT}, or a free one if taken; 0: a free one)",
    )
    p.add_argument(
        f"--{prefix}grpc-port",
        type=int,
        default=None,
        metavar="G",
        help=f"the gRPC port the page reads the data from (default {DEFAULT_GRPC_PORT}, or a free one)",
    )
    p.add_argument(
        f"--{prefix}bind",
        default="127.0.0.1",
        metavar="ADDR",
        help="the address to serve on (default 127.0.0.1: this machine only; reach it from "
        "another one with an SSH tunnel; 0.0.0.0 opens it to the network)",
    )


def rerun_binary() -> Path:
    """The `rerun` executable inside rerun-sdk (the `rerun` script on PATH is a Python wrapper
    that runs it as a child: stopping the wrapper would leave the server behind)."""
    if os.environ.get("RERUN_CLI_PATH"):
        return Path(os.environ["RERUN_CLI_PATH"])
    import rerun_cli

    path = Path(rerun_cli.__file__).with_name("rerun")
    if not path.exists():
        raise UserError(
            f"{path}: rerun-sdk's viewer binary is missing; reinstall rerun-sdk "
            "(pip install -c constraints.txt --force-reinstall rerun-sdk)"
        )
    return path


def _is_loopback(addr: str) -> bool:
    if addr == "localhost":
        return True
    try:
        return ipaddress.ip_address(addr).is_loopback
    except ValueError:
        return False


def _is_wildcard(addr: str) -> bool:
    return addr in ("0.0.0.0", "::", "")


def _family(addr: str) -> int:
    return socket.AF_INET6 if ":" in addr else socket.AF_INET


def _can_bind(addr: str, port: int) -> bool:
    with socket.socket(_family(addr), socket.SOCK_STREAM) as s:
        try:
            s.bind((addr, port))
            return True
        except OSError:
            return False


def _free_port(addr: str) -> int:
    with socket.socket(_family(addr), socket.SOCK_STREAM) as s:
        s.bind((addr, 0))
        return s.getsockname()[1]


def choose_port(addr: str, wanted: int | None, default: int, what: str, avoid: int | None = None) -> int:
    """`wanted` if free (else an error that says what to do), a free port for 0, and for
    None the default or, if that is taken, a free one; never `avoid` unless asked for."""
    if wanted is None and default != avoid and _can_bind(addr, default):
        return default
    if wanted is None or wanted == 0:
        port = _free_port(addr)
        while port == avoid:
            port = _free_port(addr)
        return port
    if not 0 < wanted < 65536:
        raise UserError(f"{what} {wanted}: expected a TCP port, 1-65535 (or 0 for a free one)")
    if not _can_bind(addr, wanted):
        raise UserError(
            f"{what} {wanted}: the port is in use on {addr} (or the address is not this "
            f"machine's); pick another, or 0 for a free one"
        )
    return wanted


@dataclass
class WebViewer:
    """A running `rerun --serve-web`: its page, its gRPC proxy, how to reach them."""

    bind: str
    web_port: int
    grpc_port: int
    popen: subprocess.Popen | None  # None only before start() has launched it
    log: IO[bytes] | None = field(repr=False)  # the server's output (a temporary file)

    @property
    def host(self) -> str:
        """The host name a browser uses: loopback stays 127.0.0.1; on every interface, this
        machine's name; otherwise the address served on."""
        if _is_loopback(self.bind):
            return "[::1]" if ":" in self.bind else "127.0.0.1"
        if _is_wildcard(self.bind):
            return socket.gethostname()
        return f"[{self.bind}]" if ":" in self.bind else self.bind

    @property
    def probe_host(self) -> str:
        if _is_wildcard(self.bind):
            return "::1" if ":" in self.bind else "127.0.0.1"
        return self.bind

    @property
    def grpc_url(self) -> str:
        """Where the page reads the data (the browser connects here too, not only the page)."""
        return f"rerun+http://{self.host}:{self.grpc_port}/proxy"

    @property
    def sdk_url(self) -> str:
        """Where a recording stream on this machine connects to send data (the live view)."""
        host = self.probe_host
        return f"rerun+http://{f'[{host}]' if ':' in host else host}:{self.grpc_port}/proxy"

    @property
    def url(self) -> str:
        """The URL to open: the page, told where its data is."""
        return f"http://{self.host}:{self.web_port}/?url={quote(self.grpc_url, safe='')}"

    def instructions(self) -> str:
        lines = [f"web viewer: open {self.url}"]
        if _is_loopback(self.bind):
            lines.append(
                f"  from another machine: ssh -N -L {self.web_port}:127.0.0.1:{self.web_port} "
                f"-L {self.grpc_port}:127.0.0.1:{self.grpc_port} USER@{socket.gethostname()}, "
                "then open the same URL there"
            )
        else:
            lines.append(
                f"  served on {self.bind}, ports {self.web_port} and {self.grpc_port}: "
                "anyone who can reach this machine can watch (--bind 127.0.0.1 and an SSH tunnel keep it private)"
            )
        lines.append("  Ctrl-C stops it")
        return "\n".join(lines)

    def log_tail(self, lines: int = 12) -> str:
        if self.log is None:
            return ""
        try:
            self.log.flush()
            text = Path(self.log.name).read_text(errors="replace")
        except OSError:
            return ""
        return "\n".join(text.strip().splitlines()[-lines:])

    @property
    def alive(self) -> bool:
        return self.popen is not None and self.popen.poll() is None

    def wait_ready(self, timeout_s: float = READY_TIMEOUT_S) -> None:
        """Until both ports accept connections; an error with the server's output otherwise."""
        deadline = time.monotonic() + timeout_s
        pending = [self.web_port, self.grpc_port]
        while pending:
            if not self.alive:
                raise UserError(
                    f"the web viewer (rerun --serve-web) exited {self.popen.returncode}:\n{self.log_tail()}"
                )
            if time.monotonic() > deadline:
                raise UserError(
                    f"the web viewer did not listen on port {pending[0]} within {timeout_s:.0f} s:\n{self.log_tail()}"
                )
            try:
                with socket.create_connection((self.probe_host, pending[0]), timeout=0.5):
                    pending.pop(0)
            except OSError:
                time.sleep(0.1)  # polling the port until the server listens

    def serve_until_interrupted(self) -> int | None:
        """Block until Ctrl-C or SIGTERM (then None), or until the server exits by itself (its code)."""

        def interrupt(_signum, _frame):
            raise KeyboardInterrupt

        saved = {}
        if threading.current_thread() is threading.main_thread():  # signals reach only the main thread
            saved = {sig: signal.signal(sig, interrupt) for sig in (signal.SIGINT, signal.SIGTERM)}
        try:
            while True:
                try:
                    return self.popen.wait(timeout=1.0)
                except subprocess.TimeoutExpired:
                    continue
        except KeyboardInterrupt:
            return None
        finally:
            for sig, handler in saved.items():
                signal.signal(sig, handler)

    def stop(self) -> None:
        """SIGTERM, then SIGKILL after STOP_TIMEOUT_S."""
        if self.alive:
            terminate(self.popen, STOP_TIMEOUT_S)
        if self.log is not None:
            with contextlib.suppress(OSError):
                self.log.close()

    def __enter__(self) -> WebViewer:
        return self

    def __exit__(self, *_exc) -> None:
        self.stop()


def _die_with_parent() -> None:
    with contextlib.suppress(Exception):
        ctypes.CDLL("libc.so.6", use_errno=True).prctl(1, signal.SIGTERM)  # PR_SET_PDEATHSIG


def start(
    rrd: str | Path | None = None,
    *,
    bind: str = "127.0.0.1",
    web_port: int | None = None,
    grpc_port: int | None = None,
    ready_timeout_s: float = READY_TIMEOUT_S,
) -> WebViewer:
    """Serve `rrd` (or, with None, what SDKs stream into the proxy) in the web viewer; returns
    once both ports listen. Stop it with `stop()` (or use it as a context manager)."""
    bind = bind.strip() or "127.0.0.1"
    web = choose_port(bind, web_port, DEFAULT_WEB_PORT, "--port")
    grpc = choose_port(bind, grpc_port, DEFAULT_GRPC_PORT, "--grpc-port", avoid=web)
    if grpc == web:
        raise UserError(f"--port and --grpc-port are both {web}: the page and the data need a port each")
    argv = [str(rerun_binary())] + ([str(rrd)] if rrd is not None else [])
    argv += ["--serve-web", "--bind", bind, "--port", str(grpc), "--web-viewer-port", str(web)]
    log = tempfile.NamedTemporaryFile(prefix="swarmbed-webview-", suffix=".log")  # noqa: SIM115 (closed by stop)
    viewer = WebViewer(bind, web, grpc, None, log)
    if not _is_loopback(bind):
        # the gRPC proxy answers pages from localhost by default: allow the page's own origin
        argv += ["--cors-allow-origin", f"http://{viewer.host}:{web}"]
    viewer.popen = subprocess.Popen(
        argv,
        stdin=subprocess.DEVNULL,
        stdout=log,
        stderr=subprocess.STDOUT,
        start_new_session=True,
        preexec_fn=_die_with_parent,
    )
    try:
        viewer.wait_ready(ready_timeout_s)
    except BaseException:
        viewer.stop()
        raise
    return viewer
