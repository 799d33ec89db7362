"""A real ``loopscope serve`` process on a loopback port, for tests and benchmarks.

One launcher for the service and browser tests (``tests/app/conftest.py``,
``tests/browser/conftest.py``) and the benchmarks that need a server
(``bench/bench_load.py``, ``bench/bench_upload_memory.py``): start the console
script, wait for ``/healthz``, talk to it over HTTP, make tokens, stop it (or
kill -9 it).
"""

from __future__ import annotations

import os
import pathlib
import signal
import socket
import subprocess
import sys
import time
from types import EllipsisType

VENV_BIN = pathlib.Path(sys.executable).parent


def free_port() -> int:
    with socket.socket() as s:
        s.bind(("127.0.0.1", 0))
        return s.getsockname()[1]


class Server:
    """A real ``loopscope serve`` process on a loopback port."""

    def __init__(self, tmp: pathlib.Path, db_url: str, *, extra: tuple[str, ...] = ("--no-examples",),
                 env: dict[str, str] | None = None, admin: str | None = None,
                 log_dir: pathlib.Path | None = None) -> None:
        self.tmp = tmp
        self.log_dir = log_dir or tmp
        self.db_url = db_url
        self.extra = extra
        self.port = free_port()
        self.url = f"http://127.0.0.1:{self.port}"
        self.env = {**os.environ, "LOOPSCOPE_DATA_DIR": str(tmp / "data"), "LOOPSCOPE_ROLLING_DEBOUNCE_S": "0",
                    "PYTHONUNBUFFERED": "1", **(env or {})}
        self.admin = admin
        if admin:
            self.env["LOOPSCOPE_ADMIN_TOKEN"] = admin
        else:
            self.env.pop("LOOPSCOPE_ADMIN_TOKEN", None)
        self.proc: subprocess.Popen | None = None
        self.logs: list[pathlib.Path] = []

    def start(self, timeout: float = 60.0) -> Server:
        import httpx

        log = self.log_dir / f"server-{self.port}-{len(self.logs)}.log"
        self.logs.append(log)
        self.proc = subprocess.Popen(
            [str(VENV_BIN / "loopscope"), "serve", "--host", "127.0.0.1", "--port", str(self.port),
             "--db", self.db_url, *self.extra],
            cwd=self.tmp, env=self.env, stdout=open(log, "wb"), stderr=subprocess.STDOUT)  # noqa: SIM115
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            if self.proc.poll() is not None:
                raise RuntimeError(f"server exited with {self.proc.returncode}:\n{log.read_text()[-3000:]}")
            try:
                if httpx.get(f"{self.url}/healthz", timeout=1).status_code == 200:
                    return self
            except httpx.HTTPError:
                pass
            time.sleep(0.1)
        raise RuntimeError(f"server did not answer /healthz in {timeout} s:\n{log.read_text()[-3000:]}")

    def client(self, token: str | None | EllipsisType = ...):  # noqa: ANN201 - httpx.Client
        """An HTTP client with the admin token (default), another token, or none (``None``)."""
        import httpx

        token = self.admin if token is ... else token
        headers = {"Authorization": f"Bearer {token}"} if token else {}
        return httpx.Client(base_url=self.url, headers=headers, timeout=60)

    def token(self, read_only: bool = False) -> str:
        """A new token from ``loopscope token create`` on the server's database."""
        cmd = [str(VENV_BIN / "loopscope"), "token", "create", "--db", self.db_url]
        out = subprocess.run(cmd + (["--read-only"] if read_only else []), env=self.env, cwd=self.tmp,
                             capture_output=True, text=True, timeout=60, check=True)
        return out.stdout.strip().splitlines()[-1].strip()

    def kill9(self) -> None:
        assert self.proc is not None
        self.proc.send_signal(signal.SIGKILL)
        self.proc.wait(10)

    def stop(self) -> None:
        if self.proc is not None and self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
            try:
                self.proc.wait(20)
            except subprocess.TimeoutExpired:
                self.proc.kill()
                self.proc.wait(5)

    def output(self) -> str:
        return "".join(p.read_text(errors="replace") for p in self.logs if p.exists())
