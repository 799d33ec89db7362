"""The service image run as a plant would: one container, a loop uploaded through the
REST API with the admin token, its report read back; the image's HEALTHCHECK and
non-root user checked on the running container."""

from __future__ import annotations

import json
import os
import secrets
import time

import pytest

from tests.docker.conftest import EXAMPLES, analyse_upload, run, wait_for
from tests.serverproc import free_port

pytestmark = [pytest.mark.docker, pytest.mark.timeout(900)]

LOOP = EXAMPLES / "SIM_STICKY_FC101.csv"


def test_container_analyses_an_upload(docker: str, image: str) -> None:
    name = f"loopscope-test-{secrets.token_hex(4)}"
    token = f"docker-test-{secrets.token_urlsafe(18)}"
    port = free_port()
    # The token reaches the container through the environment, never on a command line.
    env = {**os.environ, "LOOPSCOPE_ADMIN_TOKEN": token}
    run(docker, "run", "-d", "--name", name, "-p", f"127.0.0.1:{port}:8000",
        "-e", "LOOPSCOPE_ADMIN_TOKEN", "-e", "LOOPSCOPE_EXAMPLES=0", image, env=env)

    def logs() -> str:
        p = run(docker, "logs", "--tail", "60", name, check=False)
        return f"--- docker logs {name} ---\n{p.stdout}{p.stderr}"

    try:
        base = f"http://127.0.0.1:{port}"
        wait_for(f"{base}/healthz", timeout=180, logs=logs)
        assert run(docker, "exec", name, "id", "-u").stdout.strip() != "0", "the service runs as root"

        job, report = analyse_upload(base, token, LOOP, logs=logs)
        assert report["loop"] == LOOP.stem
        assert report["n"] == sum(1 for _ in LOOP.open()) - 1  # every row analysed
        assert report["verdict"] in ("stiction", "no_stiction", "inconclusive"), report["verdict"]

        # The data are on the /data volume, and the HEALTHCHECK (every 30 s) finds /healthz.
        mounts = json.loads(run(docker, "inspect", "--format", "{{json .Mounts}}", name).stdout)
        assert any(m["Destination"] == "/data" for m in mounts), mounts
        deadline = time.monotonic() + 120
        while (health := run(docker, "inspect", "--format", "{{.State.Health.Status}}", name)
               .stdout.strip()) != "healthy":
            assert health == "starting" and time.monotonic() < deadline, f"health {health!r}\n{logs()}"
            time.sleep(2)
    finally:
        run(docker, "rm", "-f", "-v", name, check=False)
