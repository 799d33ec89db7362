"""Docker tests: the service image and the compose stack, built and run for real.

``.ci/run`` installs Debian's ``docker.io`` and ``docker-compose``, starts
``dockerd`` and builds the images without any registry
(``docker/build-images.sh``): ``LOOPSCOPE_IMAGE`` (default ``loopscope:ci``) and
``LOOPSCOPE_DB_IMAGE`` (default ``loopscope-postgres:ci``). Under CI
(``CI=true``) a missing Docker or image FAILS these tests; elsewhere they are
skipped with the reason and the command that fixes it.
"""

from __future__ import annotations

import os
import pathlib
import shutil
import subprocess
import time

import httpx
import pytest

ROOT = pathlib.Path(__file__).resolve().parents[2]
EXAMPLES = ROOT / "app" / "examples"
IN_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")
BUILD_HINT = "build them with `bash docker/build-images.sh` (needs root, debootstrap and dockerd)"


def unavailable(reason: str) -> None:
    """Fail under CI (the Docker tests must run there), skip with the reason elsewhere."""
    if IN_CI:
        pytest.fail(f"CI=true but {reason}")
    pytest.skip(reason)


def run(*cmd: str, timeout: float = 120, env: dict[str, str] | None = None,
        check: bool = True) -> subprocess.CompletedProcess[str]:
    """A docker command; its output in the error when it fails."""
    p = subprocess.run(cmd, capture_output=True, text=True, timeout=timeout, env=env)
    if check and p.returncode != 0:
        raise AssertionError(f"{' '.join(cmd[:4])} ... exited {p.returncode}:\n{p.stdout[-3000:]}\n{p.stderr[-3000:]}")
    return p


@pytest.fixture(scope="session")
def docker() -> str:
    """The docker client, with a daemon that answers."""
    exe = shutil.which("docker")
    if exe is None:
        unavailable("docker is not installed (`apt-get install docker.io`; .ci/run does it)")
    p = subprocess.run([exe, "info", "--format", "{{.ServerVersion}}"], capture_output=True, text=True,
                       timeout=60)
    if p.returncode != 0:
        unavailable(f"the Docker daemon does not answer ({p.stderr.strip()[:200]}); start dockerd")
    return exe


def _image(docker: str, env_name: str, default: str) -> str:
    name = os.environ.get(env_name) or default
    if run(docker, "image", "inspect", name, check=False).returncode != 0:
        unavailable(f"image {name!r} ({env_name}) is not built: {BUILD_HINT}")
    return name


@pytest.fixture(scope="session")
def image(docker: str) -> str:
    """The service image."""
    return _image(docker, "LOOPSCOPE_IMAGE", "loopscope:ci")


@pytest.fixture(scope="session")
def db_image(docker: str) -> str:
    """The PostgreSQL image (docker/postgres, or any with the official image's interface)."""
    return _image(docker, "LOOPSCOPE_DB_IMAGE", "loopscope-postgres:ci")


@pytest.fixture(scope="session")
def compose(docker: str) -> list[str]:
    """``docker compose`` (the v2 plugin) where present, else Debian's ``docker-compose``."""
    if run(docker, "compose", "version", check=False).returncode == 0:
        return [docker, "compose"]
    exe = shutil.which("docker-compose")
    if exe is None:
        unavailable("neither `docker compose` nor `docker-compose` is installed "
                    "(`apt-get install docker-compose`; .ci/run does it)")
    return [exe]


def wait_for(url: str, *, timeout: float, ok: int = 200, logs: callable = lambda: "") -> httpx.Response:
    """GET ``url`` until it answers ``ok``; the container's logs in the error otherwise."""
    deadline = time.monotonic() + timeout
    last = "no answer"
    while time.monotonic() < deadline:
        try:
            r = httpx.get(url, timeout=5)
            if r.status_code == ok:
                return r
            last = f"{r.status_code} {r.text[:300]}"
        except httpx.HTTPError as e:
            last = f"{type(e).__name__}: {e}"
        time.sleep(1)
    raise AssertionError(f"{url} did not answer {ok} within {timeout:.0f} s (last: {last})\n{logs()}")


def analyse_upload(base: str, token: str, csv: pathlib.Path, *, timeout: float = 600,
                   logs: callable = lambda: "") -> tuple[dict, dict]:
    """Upload ``csv`` through the REST API, wait for its job; (job, report) of its loop."""
    auth = {"Authorization": f"Bearer {token}"}
    with csv.open("rb") as fh:
        r = httpx.post(f"{base}/api/v1/datasets", headers=auth, timeout=60,
                       files=[("files", (csv.name, fh, "text/csv"))])
    assert r.status_code == 202, r.text
    accepted = r.json()
    assert accepted["loops"] == [csv.stem], accepted
    deadline = time.monotonic() + timeout
    while True:
        job = httpx.get(f"{base}/api/v1/jobs/{accepted['job_id']}", headers=auth, timeout=30).json()
        if job["state"] in ("done", "failed"):
            break
        if time.monotonic() > deadline:
            raise AssertionError(f"job {job} not finished within {timeout:.0f} s\n{logs()}")
        time.sleep(1)
    assert job["state"] == "done" and not job.get("error"), f"{job}\n{logs()}"
    r = httpx.get(f"{base}/api/v1/loops/{csv.stem}/report", headers=auth, timeout=30)
    assert r.status_code == 200, r.text
    return job, r.json()
