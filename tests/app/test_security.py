"""Security of the service (issue 8.6), mostly against real ``loopscope serve`` processes.

* Hostile upload file names (path traversal, NUL and control bytes, absurd
  lengths, names of only dots) and hostile tag names inside a file are
  neutralised: nothing is written outside the data directory, stored names are
  short and plain, the loop directories are generated names.
* Oversized parts, too many parts, an overlong part header or form field and a
  declared oversized body are refused EARLY: the 413 arrives while the client is
  still sending, after a small fraction of the body (raw socket, chunked body).
* Repeated bad tokens are rate limited (429 with Retry-After) for every failing
  credential from the address, never for a valid token, and the block lifts after the window.
* Tokens never reach a log: a server is used with tokens in the header and in
  ``?token=`` (dashboard and API URLs, good and bad ones), then its whole
  stdout/stderr is scanned; the last test scans every server log this test
  session wrote (all files under pytest's base temp directory).
"""

from __future__ import annotations

import pathlib
import re
import select
import socket
import time
import uuid

import httpx
import pytest

from tests.app.conftest import ADMIN, VENV_BIN, app_client, noise_csv, stiction_csv, wait_job

# --------------------------------------------------------------------------- raw HTTP


def multipart(parts: list[tuple[str, str | None, bytes]], boundary: str) -> bytes:
    """A multipart/form-data body of (field name, file name or None, content), names raw."""
    out = bytearray()
    for name, filename, content in parts:
        out += f"--{boundary}\r\n".encode()
        disp = f'form-data; name="{name}"'.encode()
        if filename is not None:
            disp += b'; filename="' + filename.encode("utf-8", "surrogateescape") + b'"'
        out += b"Content-Disposition: " + disp + b"\r\n"
        if filename is not None:
            out += b"Content-Type: text/csv\r\n"
        out += b"\r\n" + content + b"\r\n"
    out += f"--{boundary}--\r\n".encode()
    return bytes(out)


class RawUpload:
    """A POST /api/v1/datasets written byte by byte on a socket (chunked unless a length is given)."""

    def __init__(self, port: int, token: str = ADMIN, *, boundary: str | None = None,
                 content_length: int | None = None, path: str = "/api/v1/datasets") -> None:
        self.boundary = boundary or uuid.uuid4().hex
        # A small send buffer and paced sends (below): what the client got out is close to
        # what the server read, so "refused after k bytes" measures the server, not the kernel.
        self.sock = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
        self.sock.setsockopt(socket.SOL_SOCKET, socket.SO_SNDBUF, 16384)
        self.sock.settimeout(30)
        self.sock.connect(("127.0.0.1", port))
        self.chunked = content_length is None
        self.sent = 0
        head = [f"POST {path} HTTP/1.1", f"Host: 127.0.0.1:{port}", f"Authorization: Bearer {token}",
                f"Content-Type: multipart/form-data; boundary={self.boundary}"]
        head.append("Transfer-Encoding: chunked" if self.chunked else f"Content-Length: {content_length}")
        self.sock.sendall(("\r\n".join(head) + "\r\n\r\n").encode())

    def send(self, data: bytes) -> bool:
        """Send body bytes; False once the server has answered or closed."""
        if self.answered():
            return False
        frame = (f"{len(data):x}\r\n".encode() + data + b"\r\n") if self.chunked else data
        try:
            self.sock.sendall(frame)
        except (BrokenPipeError, ConnectionResetError):
            return False
        self.sent += len(data)
        return True

    def end(self) -> None:
        if self.chunked:
            self.sock.sendall(b"0\r\n\r\n")

    def answered(self, wait: float = 0.0) -> bool:
        r, _, _ = select.select([self.sock], [], [], wait)
        return bool(r)

    def response(self, timeout: float = 30.0) -> tuple[int, bytes]:
        """Status code and raw reply (headers and body) once the server answers."""
        self.sock.settimeout(timeout)
        data = b""
        deadline = time.monotonic() + timeout
        while b"\r\n\r\n" not in data and time.monotonic() < deadline:
            try:
                chunk = self.sock.recv(65536)
            except ConnectionResetError:
                break
            if not chunk:
                break
            data += chunk
        try:
            self.sock.settimeout(0.5)
            data += self.sock.recv(65536)
        except (TimeoutError, OSError):
            pass
        m = re.match(rb"HTTP/1\.[01] (\d{3})", data)
        assert m, data[:500]
        return int(m.group(1)), data

    def close(self) -> None:
        self.sock.close()


def stream_until_refused(up: RawUpload, chunk: bytes, most: int) -> int:
    """Send ``chunk`` repeatedly until the server answers or ``most`` bytes went; bytes sent."""
    while up.sent < most and up.send(chunk):
        if up.answered(wait=0.002):
            break
    return up.sent


def _files_under(root: pathlib.Path) -> set[pathlib.Path]:
    return {p for p in root.rglob("*") if p.is_file()}


# --------------------------------------------------------------------------- names

HOSTILE = [
    "../../../../../tmp/ls-evil-{u}.csv",
    "..\\..\\..\\ls-evil-{u}.csv",
    "/etc/ls-evil-{u}.csv",
    "a\x00b-{u}.csv",
    "bell\x07\x1b[31mred-{u}.csv",
    "x" * 4096 + "-{u}.csv",
    "..",
    "....csv",
    "<script>alert(1)</script>-{u}.csv",
    "CON-{u}.csv",
]


def test_hostile_file_and_tag_names_are_neutralised(tmp_path: pathlib.Path) -> None:
    u = uuid.uuid4().hex[:8]
    before = _files_under(tmp_path)
    with app_client(tmp_path, f"sqlite:///{tmp_path / 'db' / 'ls.db'}") as c:
        boundary = uuid.uuid4().hex
        parts = [("files", n.format(u=u), noise_csv(i)) for i, n in enumerate(HOSTILE)]
        # Hostile tags inside a wide file: the loop name is data, its directory must not be.
        wide = b"t,../../../ls-tag-%s.PV,../../../ls-tag-%s.OP\n" % (u.encode(), u.encode())
        wide += b"".join(b"%d,%.3f,%.3f\n" % (i, 50 + (i % 7) * 0.1, 40 + (i % 5) * 0.1) for i in range(600))
        parts.append(("files", f"wide-{u}.csv", wide))
        r = c.post("/api/v1/datasets", content=multipart(parts, boundary),
                   headers={"Content-Type": f"multipart/form-data; boundary={boundary}"})
        assert r.status_code == 202, r.text
        body = r.json()
        shown = [f["file"] for f in body["files"]]
        for s in shown:
            assert s and len(s) <= 100, s
            assert "/" not in s and "\\" not in s and ".." not in s.strip(".") or s.strip(".") == "", s
            assert not re.search(r"[\x00-\x1f\x7f<>]", s), s
        for name in body["loops"]:
            assert "\x00" not in name and len(name) <= 200, name
        assert wait_job(c, body["job_id"], timeout=120)["state"] in ("done", "failed")
        data = (tmp_path / "data").resolve()
        for d in (data / "loops").iterdir():  # generated, plain directory names
            assert re.fullmatch(r"[A-Za-z0-9_.-]+-[0-9a-f]{10}", d.name), d.name
        for p in data.rglob("*"):
            assert p.resolve().is_relative_to(data), p
    new = _files_under(tmp_path) - before
    outside = [p for p in new if not p.resolve().is_relative_to((tmp_path / "data").resolve())
               and not p.resolve().is_relative_to((tmp_path / "db").resolve())]
    assert outside == []
    for pattern in (f"ls-evil-{u}", f"ls-tag-{u}"):
        for root in (pathlib.Path("/tmp"), pathlib.Path("/etc"), tmp_path.parent, pathlib.Path.cwd()):
            assert not list(root.glob(f"*{pattern}*")), (root, pattern)


# --------------------------------------------------------------------------- early refusal

LIMIT = 200_000


@pytest.fixture
def limited_server(server_factory):  # noqa: ANN001, ANN201
    return server_factory(env={"LOOPSCOPE_MAX_UPLOAD_BYTES": str(LIMIT)}).start()


def test_oversized_parts_and_bodies_are_refused_early(limited_server) -> None:  # noqa: ANN001
    srv = limited_server
    port = srv.port
    data_tmp = srv.tmp / "data" / "tmp"

    # A file part that never ends: 413 after about LIMIT bytes, while 50 MB were on offer.
    up = RawUpload(port)
    up.send(f'--{up.boundary}\r\nContent-Disposition: form-data; name="files"; filename="big.csv"\r\n'
            "Content-Type: text/csv\r\n\r\nt,pv,op\n".encode())
    sent = stream_until_refused(up, b"1,2,3\n" * 2_000, 50_000_000)
    status, reply = up.response()
    up.close()
    assert status == 413 and b"limit" in reply, reply[:300]
    assert sent < LIMIT + 2_000_000, f"refused only after {sent} bytes"
    print(f"endless file part: 413 after {sent} bytes sent (limit {LIMIT})")

    # Too many parts (64 is the service's limit): refused while they keep coming.
    up = RawUpload(port)
    field = f'--{up.boundary}\r\nContent-Disposition: form-data; name="ts"\r\n\r\n1\r\n'.encode()
    sent = stream_until_refused(up, field * 10, 50_000_000)
    status, reply = up.response()
    up.close()
    assert status == 413 and b"too many parts" in reply, reply[:300]
    assert sent < 1_000_000, sent
    print(f"endless parts: 413 after {sent} bytes")

    # A form field that never ends (mapping over 64 KiB).
    up = RawUpload(port)
    up.send(f'--{up.boundary}\r\nContent-Disposition: form-data; name="mapping"\r\n\r\n'.encode())
    sent = stream_until_refused(up, b"x" * 8192, 50_000_000)
    status, reply = up.response()
    up.close()
    assert status == 413 and b"mapping" in reply, reply[:300]
    assert sent < 1_000_000, sent
    print(f"endless form field: 413 after {sent} bytes")

    # A part header block that never ends.
    up = RawUpload(port)
    up.send(f'--{up.boundary}\r\nContent-Disposition: form-data; name="files"; filename="h.csv"\r\n'.encode())
    sent = stream_until_refused(up, b"X-Padding: " + b"p" * 1000 + b"\r\n", 50_000_000)
    status, reply = up.response()
    up.close()
    assert status in (400, 413), reply[:300]
    assert sent < 1_000_000, sent
    print(f"endless part header: {status} after {sent} bytes")

    # A declared body over the limit: answered from the headers alone, no body sent.
    up = RawUpload(port, content_length=10 * LIMIT)
    assert up.answered(wait=10), "no reply to an oversized Content-Length"
    status, reply = up.response()
    up.close()
    assert status == 413, reply[:300]
    assert up.sent == 0

    # The same streams without a token: 401 before any of it is stored.
    up = RawUpload(port, token="not-a-token")
    stream_until_refused(up, b"z" * 65536, 5_000_000)
    status, _ = up.response()
    up.close()
    assert status == 401

    # Nothing of the refused uploads is left, and the server still works.
    deadline = time.monotonic() + 5
    while time.monotonic() < deadline and any(data_tmp.iterdir()):
        time.sleep(0.1)
    assert list(data_tmp.iterdir()) == []
    with srv.client() as c:
        assert c.get("/api/v1/loops").json()["total"] == 0
        r = c.post("/api/v1/datasets", files=[("files", ("ok.csv", noise_csv(1), "text/csv"))])
        assert r.status_code == 202, r.text


# --------------------------------------------------------------------------- rate limit

def test_repeated_bad_tokens_are_rate_limited(tmp_path: pathlib.Path) -> None:
    with app_client(tmp_path, f"sqlite:///{tmp_path / 'db' / 'ls.db'}", auth_fail_limit=5,
                    auth_fail_window_s=1.5) as c:
        assert c.get("/api/v1/loops").status_code == 200
        codes = [c.get("/api/v1/loops", headers={"Authorization": f"Bearer guess-{i}"}).status_code
                 for i in range(8)]
        assert codes[:5] == [401] * 5 and set(codes[5:]) == {429}, codes
        # The address is blocked for every credential that fails: no form of the header
        # (query token, other scheme, none) gets around it ...
        for headers in ({"Authorization": "Basic eDp5"}, {"Authorization": ""}, {"Authorization": "Bearer x"}):
            r = c.get("/api/v1/loops", headers=headers)
            assert r.status_code == 429 and int(r.headers["Retry-After"]) >= 1
        # ... but the right token from the same address (a reverse proxy's) is served.
        assert c.get("/api/v1/loops").status_code == 200
        assert c.get("/api/v1/loops", params={"token": ADMIN}, headers={"Authorization": ""}).status_code == 429
        # Liveness is not behind the limiter.
        assert c.get("/healthz").status_code == 200
        time.sleep(1.7)
        assert c.get("/api/v1/loops").status_code == 200


# --------------------------------------------------------------------------- logs

def _lsk_tokens(text: str) -> set[str]:
    return set(re.findall(r"lsk_[A-Za-z0-9_-]{20,}", text))


def test_tokens_never_reach_the_server_log(server_factory) -> None:  # noqa: ANN001
    import subprocess

    srv = server_factory(env={"LOOPSCOPE_AUTH_FAIL_LIMIT": "100000"}).start()
    ro = subprocess.run([str(VENV_BIN / "loopscope"), "token", "create", "--read-only", "--db", srv.db_url],
                        capture_output=True, text=True, check=True, cwd=srv.tmp).stdout.strip()
    bad = "lsk_guessed-" + uuid.uuid4().hex + "-guess"
    secrets = [ADMIN, ro, bad]
    with httpx.Client(base_url=srv.url, timeout=60) as h:
        r = h.post("/api/v1/datasets", headers={"Authorization": f"Bearer {ADMIN}"},
                   files=[("files", ("T1.csv", stiction_csv(5), "text/csv"))])
        assert r.status_code == 202
        job = r.json()["job_id"]
        for tok in secrets:
            for path in ("/", "/loops/T1", "/api/v1/loops", f"/api/v1/jobs/{job}", "/api/v1/loops/T1/report",
                         "/static/nope.js", "/no/such/route"):
                h.get(path, params={"token": tok})
                h.get(path, params={"loop": "x", "access_token": tok})
                h.get(path, headers={"Authorization": f"Bearer {tok}"})
                h.get(path, headers={"Authorization": f"bearer   {tok}"})
            h.post("/api/v1/datasets", headers={"Authorization": f"Bearer {tok}"},
                   files=[("files", (f"{tok}.csv", b"junk", "text/csv"))], data={"mapping": "{" + tok})
        h.headers["Authorization"] = f"Bearer {ADMIN}"
        assert wait_job(h, job, timeout=120)["state"] == "done"
    srv.stop()
    log = srv.output()
    assert "GET /api/v1/loops" in log  # the access log was written
    for tok in secrets:
        assert tok not in log, f"token {tok[:8]}... in the server log"
    # The only lsk_ string a log may hold is the one-time startup URL (not used here).
    assert _lsk_tokens(log) == set()


def test_no_token_in_any_server_log_of_this_session(tmp_path_factory: pytest.TempPathFactory) -> None:
    """Scans every ``server-*.log`` (conftest.Server) and ``*.log`` written under the session's
    base temp directory by the tests that ran before this one (API, server, faults, load...)."""
    base = tmp_path_factory.getbasetemp()
    logs = [p for p in base.rglob("*.log") if p.is_file()]
    assert logs, "no server logs found in this session (this test ran alone?)"
    for p in logs:
        text = p.read_text(errors="replace")
        assert ADMIN not in text, p
        for tok in _lsk_tokens(text):
            # A one-time admin token is printed by design in the start-up URL (CONTRACT 1);
            # anywhere else it is a leak.
            lines = [ln for ln in text.splitlines() if tok in ln]
            assert all(ln.startswith("LoopScope is ready: ") for ln in lines), (p, lines[:3])
