"""Stalled connections cannot take the service down (issue 20, finding 1), on real servers.

uvicorn has no header timeout and answers 503 once ``limit_concurrency`` connections are
open: 1010 connections that send half a request line and sit idle made every request,
``/healthz`` included, answer 503 until they closed. Here, against a real ``loopscope
serve`` on loopback (the Linux loopback answers every 127.x.y.z address, so "other
clients" are other source addresses, nothing leaves the machine):

* 1010 idle connections from one address: the ones over the per-address cap are closed
  at once, and ``/healthz`` from a new client answers 200 within 1 s;
* 1010 idle connections from 1010 addresses (no cap applies): the header timeout drops
  them (408) and ``/healthz`` answers 200 within 1 s once it has passed;
* a request body that stalls is dropped after the body timeout, and the upload leaves
  nothing behind.
"""

from __future__ import annotations

import contextlib
import socket
import time
from collections.abc import Iterator

import httpx
import pytest

from tests.app.conftest import ADMIN

IDLE = 1010
HALF_REQUEST = b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: "


@contextlib.contextmanager
def idle_connections(port: int, sources: list[str]) -> Iterator[list[socket.socket]]:
    """One connection per source address, each having sent an unfinished request head."""
    socks: list[socket.socket] = []
    try:
        for src in sources:
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind((src, 0))
            s.settimeout(5)
            s.connect(("127.0.0.1", port))
            try:
                s.sendall(HALF_REQUEST)
            except OSError:  # already closed by the server (over the per-address cap)
                pass
            socks.append(s)
        yield socks
    finally:
        for s in socks:
            s.close()


def closed_by_server(s: socket.socket, wait: float) -> bytes | None:
    """What the server wrote before closing ``s`` (None: still open after ``wait`` s)."""
    s.settimeout(wait)
    got = b""
    try:
        while True:
            chunk = s.recv(4096)
            if not chunk:
                return got
            got += chunk
    except TimeoutError:
        return None
    except OSError:  # reset
        return got


def healthz_within(url: str, seconds: float) -> tuple[int, float]:
    t = time.monotonic()
    r = httpx.get(f"{url}/healthz", timeout=seconds)
    return r.status_code, time.monotonic() - t


@pytest.mark.slow
def test_idle_connections_from_one_address_do_not_block_others(server_factory) -> None:  # noqa: ANN001
    srv = server_factory(env={"LOOPSCOPE_HEADER_TIMEOUT_S": "30"}).start()
    with idle_connections(srv.port, ["127.0.0.2"] * IDLE) as socks:
        time.sleep(0.5)  # let the server see them all
        status, took = healthz_within(srv.url, 1.0)
        assert status == 200 and took < 1.0, (status, took)
        # The cap (256 by default) was applied: the rest were closed without a reply.
        closed = sum(closed_by_server(s, 0.01) is not None for s in socks)
        assert closed >= IDLE - 256, closed
    with srv.client() as c:  # and the API works
        assert c.get("/api/v1/loops").status_code == 200


@pytest.mark.slow
def test_idle_connections_from_many_addresses_are_dropped_by_the_header_timeout(server_factory) -> None:  # noqa: ANN001
    timeout = 2.0
    srv = server_factory(env={"LOOPSCOPE_HEADER_TIMEOUT_S": str(timeout)}).start()
    sources = [f"127.0.{1 + i // 250}.{1 + i % 250}" for i in range(IDLE)]
    t_open = time.monotonic()
    with idle_connections(srv.port, sources) as socks:
        # The header timeout has passed for every one of them: all dropped, with a 408.
        time.sleep(max(0.0, timeout + 1.5 - (time.monotonic() - t_open)))
        status, took = healthz_within(srv.url, 1.0)
        assert status == 200 and took < 1.0, (status, took)
        replies = [closed_by_server(s, 2.0) for s in socks[:50]]
        assert all(r is not None and r.startswith(b"HTTP/1.1 408") for r in replies), replies[:3]
    with srv.client(ADMIN) as c:
        assert c.get("/api/v1/loops").status_code == 200


def test_a_stalled_request_body_is_dropped(server_factory) -> None:  # noqa: ANN001
    srv = server_factory(env={"LOOPSCOPE_BODY_TIMEOUT_S": "1.5"}).start()
    s = socket.create_connection(("127.0.0.1", srv.port))
    boundary = "b" * 16
    head = (f"POST /api/v1/datasets HTTP/1.1\r\nHost: 127.0.0.1\r\nAuthorization: Bearer {ADMIN}\r\n"
            f"Content-Type: multipart/form-data; boundary={boundary}\r\nContent-Length: 100000\r\n\r\n")
    s.sendall(head.encode() + f'--{boundary}\r\nContent-Disposition: form-data; name="files"; '
              'filename="slow.csv"\r\n\r\nt,pv,op\n1,2,3\n'.encode())
    t = time.monotonic()
    got = closed_by_server(s, 15.0)
    s.close()
    assert got is not None, "a stalled body was not dropped within 15 s"
    assert time.monotonic() - t < 10
    # Nothing of it stored, the server still serves.
    deadline = time.monotonic() + 5
    tmp = srv.tmp / "data" / "tmp"
    while time.monotonic() < deadline and any(tmp.iterdir()):
        time.sleep(0.1)
    assert list(tmp.iterdir()) == []
    with srv.client() as c:
        assert c.get("/api/v1/loops").json()["total"] == 0
