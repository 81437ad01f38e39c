"""The rerun viewers that LiveLogger starts listen on loopback unless asked otherwise.

The bundled ``rerun`` binary binds every interface (0.0.0.0) by default. The web viewer
('serve' mode) runs headless here, so its listening sockets are read from the process
itself (psutil, i.e. /proc/net/tcp of its sockets); the native viewer ('spawn' mode) needs a
display: without one it starts its gRPC server, reports the address in its log and exits,
so that report is checked (and the sockets too when a display exists).
"""

from __future__ import annotations

import os
import socket
import subprocess
import sys
import time

import pytest

pytest.importorskip("rerun")
psutil = pytest.importorskip("psutil")

from ocra_torch.robots import load_robot  # noqa: E402
from ocra_torch.viz import LiveLogger  # noqa: E402
from ocra_torch.viz import recording as vrec  # noqa: E402

LOOPBACK_IPS = ("127.0.0.1", "::1")


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


def listening(pid: int) -> list[tuple[str, int]]:
    """(ip, port) of every listening TCP socket of ``pid`` and its children."""
    procs = [psutil.Process(pid)]
    procs += procs[0].children(recursive=True)
    out = []
    for p in procs:
        out += [(c.laddr.ip, c.laddr.port) for c in p.net_connections(kind="tcp") if c.status == psutil.CONN_LISTEN]
    return out


@pytest.fixture(scope="module")
def rx200():
    return load_robot("rx200")[0]


def test_serve_mode_listens_on_loopback_only(rx200):
    grpc, web = free_port(), free_port()
    live = LiveLogger(rx200, "serve", grpc_port=grpc, web_port=web)
    try:
        deadline = time.monotonic() + 20
        socks = listening(live._server.pid)
        while {grpc, web} - {p for _, p in socks} and time.monotonic() < deadline:
            time.sleep(0.2)
            socks = listening(live._server.pid)
        assert {grpc, web} <= {p for _, p in socks}, f"listening sockets: {socks}"
        assert all(ip in LOOPBACK_IPS for ip, _ in socks), f"a viewer socket is not on loopback: {socks}"
        assert live.url.startswith("rerun+http://127.0.0.1:") and live.web_url.startswith("http://127.0.0.1:")
    finally:
        live.close()


def test_serve_mode_binds_where_asked(rx200):
    """bind_address is passed through (here 127.0.0.2, still loopback: no traffic leaves the machine)."""
    grpc, web = free_port(), free_port()
    live = LiveLogger(rx200, "serve", grpc_port=grpc, web_port=web, bind_address="127.0.0.2")
    try:
        socks = listening(live._server.pid)
        assert (("127.0.0.2", grpc) in socks) and all(ip == "127.0.0.2" for ip, _ in socks), socks
        assert live.url == f"rerun+http://127.0.0.2:{grpc}/proxy"
    finally:
        live.close()


def test_spawned_native_viewer_binds_loopback():
    """The native viewer's command line as LiveLogger runs it: its gRPC server on 127.0.0.1."""
    port = free_port()
    env = {k: v for k, v in os.environ.items() if k not in ("DISPLAY", "WAYLAND_DISPLAY", "WAYLAND_SOCKET")}
    proc = subprocess.Popen(vrec.spawn_command(port), env=env, stdin=subprocess.DEVNULL,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        out, _ = proc.communicate(timeout=60)
    except subprocess.TimeoutExpired:
        proc.kill()
        out, _ = proc.communicate()
    assert f"Listening for gRPC connections on 127.0.0.1:{port}" in out, out[-2000:]
    assert "0.0.0.0" not in out


@pytest.mark.skipif(not os.environ.get("DISPLAY"), reason="the native viewer needs a display")
def test_spawn_mode_listens_on_loopback_only(rx200):
    port = free_port()
    live = LiveLogger(rx200, "spawn", grpc_port=port)
    try:
        pids = [c.pid for c in psutil.net_connections(kind="tcp") if c.laddr and c.laddr.port == port and c.pid]
        socks = [s for pid in set(pids) for s in listening(pid)]
        assert socks and all(ip in LOOPBACK_IPS for ip, _ in socks), socks
    finally:
        live.close()
        for pid in set(pids):
            psutil.Process(pid).terminate()


def test_a_bind_address_that_is_not_an_ip_is_an_error(rx200):
    with pytest.raises(ValueError, match="bind address must be an IP address.*'localhost:9'"):
        LiveLogger(rx200, "serve", bind_address="localhost:9")


def test_live_cli_takes_viewer_bind():
    r = subprocess.run([sys.executable, "-m", "ocra_torch.app.cli", "live", "--source", "synthetic", "--viewer", "serve",
                        "--viewer-bind", "everywhere", "--max-frames", "1"], capture_output=True, text=True, timeout=240)
    assert r.returncode == 2, r.stderr
    assert "ocra live: error: viewer bind address must be an IP address" in r.stderr and "Traceback" not in r.stderr
