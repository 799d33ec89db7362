"""docker-compose.yml run whole: the app, PostgreSQL, a Dask scheduler and two Dask
workers. One upload is analysed, and the workers' own task logs show that a worker
(not the app process) computed it; then the stack goes down with its volumes."""

from __future__ import annotations

import json
import os
import secrets

import pytest

from tests.docker.conftest import EXAMPLES, ROOT, analyse_upload, run, wait_for
from tests.serverproc import free_port

pytestmark = [pytest.mark.docker, pytest.mark.timeout(900)]

LOOP = EXAMPLES / "SIM_STICKY_FC101.csv"

# Run inside the scheduler container: which analysis tasks each worker was given to compute.
WORKER_TASKS = """
import json
from distributed import Client
def computed(dask_worker):
    return sorted({e[0] for e in dask_worker.state.log
                   if len(e) > 1 and e[1] == "compute-task" and str(e[0]).startswith("analyse-")})
with Client("tcp://127.0.0.1:8786", timeout="20s") as c:
    print(json.dumps(c.run(computed)))
"""


def test_compose_stack_analyses_on_a_worker(compose: list[str], image: str, db_image: str) -> None:
    project = f"loopscope-test-{secrets.token_hex(4)}"
    token = f"docker-test-{secrets.token_urlsafe(18)}"
    port = free_port()
    env = {**os.environ, "LOOPSCOPE_IMAGE": image, "LOOPSCOPE_DB_IMAGE": db_image,
           "LOOPSCOPE_HTTP_PORT": str(port), "LOOPSCOPE_ADMIN_TOKEN": token,
           "POSTGRES_PASSWORD": secrets.token_urlsafe(18)}
    dc = [*compose, "-p", project, "-f", str(ROOT / "docker-compose.yml")]

    def logs() -> str:
        p = run(*dc, "logs", "--no-color", "--tail", "40", env=env, check=False)
        return f"--- compose logs {project} ---\n{p.stdout[-6000:]}{p.stderr[-2000:]}"

    try:
        run(*dc, "up", "-d", "--no-build", env=env, timeout=300)
        base = f"http://127.0.0.1:{port}"
        wait_for(f"{base}/healthz", timeout=240, logs=logs)
        ready = wait_for(f"{base}/readyz", timeout=180, logs=logs).json()
        assert ready["database"] == "ok", ready
        assert ready["scheduler"].endswith("(2 workers)"), ready

        _, report = analyse_upload(base, token, LOOP, logs=logs)
        assert report["loop"] == LOOP.stem
        assert report["verdict"] in ("stiction", "no_stiction", "inconclusive"), report["verdict"]

        out = run(*dc, "exec", "-T", "scheduler", "python", "-c", WORKER_TASKS, env=env, timeout=120).stdout
        by_worker = json.loads(out.strip().splitlines()[-1])
        assert len(by_worker) == 2, by_worker
        computed = [w for w, keys in by_worker.items() if keys]
        assert computed, f"no worker computed the analysis: {by_worker}\n{logs()}"
    finally:
        run(*dc, "down", "-v", "--remove-orphans", "--timeout", "20", env=env, timeout=300, check=False)
