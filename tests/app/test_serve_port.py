"""``loopscope serve`` on a port another program listens on (issue 18 finding 9)."""

from __future__ import annotations

import os
import socket
import subprocess
import time

from tests.app.conftest import VENV_BIN


def test_serve_on_a_busy_port_fails_fast_naming_the_port(tmp_path):
    """``make run`` on a busy port printed Dask tracebacks and hung 60 s, with no hint of --port."""
    with socket.socket() as busy:
        busy.bind(("127.0.0.1", 0))
        busy.listen()
        port = busy.getsockname()[1]
        env = {**os.environ, "LOOPSCOPE_DATA_DIR": str(tmp_path)}
        env.pop("LOOPSCOPE_SCHEDULER", None)
        t0 = time.monotonic()
        proc = subprocess.run([str(VENV_BIN / "loopscope"), "serve", "--host", "127.0.0.1", "--port", str(port),
                               "--no-examples", "--db", f"sqlite:///{tmp_path / 'x.db'}"],
                              capture_output=True, text=True, timeout=90, env=env)
        took = time.monotonic() - t0
    assert proc.returncode == 2, proc.stderr
    said = proc.stderr
    assert f"port {port} on 127.0.0.1 is in use" in said and "--port" in said and "make run PORT=" in said, said
    assert "Traceback" not in said + proc.stdout
    assert took < 20, took  # no minute-long hang


def test_the_makefile_passes_port_to_serve():
    text = (VENV_BIN.parents[1] / "Makefile").read_text()
    assert "--port $(PORT)" in text
    out = subprocess.run(["make", "-n", "run", "PORT=18999"], cwd=VENV_BIN.parents[1], capture_output=True,
                         text=True, timeout=60).stdout
    assert "serve --port 18999" in out
