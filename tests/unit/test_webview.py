"""swarmbed.tools.webview: the ports it picks, the URL and the tunnel it prints, and the real
`rerun --serve-web` it starts: on loopback only by default, gone after stop()."""

from __future__ import annotations

import socket
from urllib.parse import unquote

import psutil
import pytest

from swarmbed.core.errors import UserError
from swarmbed.tools import webview


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def test_an_explicit_port_in_use_is_an_error_that_says_what_to_do():
    with socket.socket() as taken:
        taken.bind(("127.0.0.1", 0))
        taken.listen()
        port = taken.getsockname()[1]
        with pytest.raises(UserError, match=f"--port {port}: the port is in use.*0 for a free one"):
            webview.choose_port("127.0.0.1", port, webview.DEFAULT_WEB_PORT, "--port")
        # the default taken: a free one instead, quietly
        assert webview.choose_port("127.0.0.1", None, port, "--port") != port


def test_port_zero_is_a_free_port_and_never_the_other_one():
    web = free_port()
    assert webview.choose_port("127.0.0.1", 0, 0, "--grpc-port", avoid=web) not in (0, web)
    assert webview.choose_port("127.0.0.1", None, web, "--grpc-port", avoid=web) != web
    with pytest.raises(UserError, match="expected a TCP port"):
        webview.choose_port("127.0.0.1", 70000, 0, "--port")


def _viewer(bind: str, web: int = 9090, grpc: int = 9877) -> webview.WebViewer:
    return webview.WebViewer(bind, web, grpc, None, None)  # the URLs need no process


def test_the_url_tells_the_page_where_its_data_is():
    v = _viewer("127.0.0.1", 8080, 8081)
    assert v.url.startswith("http://127.0.0.1:8080/?url=")
    assert unquote(v.url.split("?url=", 1)[1]) == "rerun+http://127.0.0.1:8081/proxy"
    assert v.sdk_url == "rerun+http://127.0.0.1:8081/proxy"


def test_loopback_prints_the_ssh_tunnel_of_both_ports():
    text = _viewer("127.0.0.1", 8080, 8081).instructions()
    assert "ssh -N -L 8080:127.0.0.1:8080 -L 8081:127.0.0.1:8081" in text
    assert "Ctrl-C" in text


def test_every_interface_names_this_machine_and_warns():
    v = _viewer("0.0.0.0", 8080, 8081)
    assert v.url.startswith(f"http://{socket.gethostname()}:8080/")
    assert v.sdk_url == "rerun+http://127.0.0.1:8081/proxy"  # the live view streams over loopback all the same
    assert "anyone who can reach this machine" in v.instructions()
    assert "SSH tunnel" in v.instructions()  # and says how to keep it private


def test_the_server_binds_loopback_only_and_stop_leaves_nothing(tmp_path):
    """A real `rerun --serve-web` with the defaults: both ports on 127.0.0.1, nothing on
    another address; after stop() the process is gone and the ports closed."""
    web, grpc = free_port(), free_port()
    viewer = webview.start(bind="127.0.0.1", web_port=web, grpc_port=grpc)
    try:
        proc = psutil.Process(viewer.popen.pid)
        listening = {
            (c.laddr.ip, c.laddr.port) for c in proc.net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN
        }
        assert listening == {("127.0.0.1", web), ("127.0.0.1", grpc)}
        with socket.create_connection(("127.0.0.1", web), timeout=5) as s:  # the page is served
            s.sendall(b"GET / HTTP/1.0\r\nHost: 127.0.0.1\r\n\r\n")
            head = s.recv(4096)
        assert head.startswith(b"HTTP/1.") and b" 200 " in head.split(b"\r\n", 1)[0]
    finally:
        viewer.stop()
    assert not proc.is_running() or proc.status() == psutil.STATUS_ZOMBIE
    for port in (web, grpc):
        with socket.socket() as s:
            assert s.connect_ex(("127.0.0.1", port)) != 0


def test_a_server_that_cannot_start_is_an_error_with_its_output(tmp_path):
    with pytest.raises(UserError, match="exited"):
        webview.start(tmp_path / "no-such.rrd", web_port=0, grpc_port=0, ready_timeout_s=30)
