"""Fixtures of the service tests: databases (SQLite and PostgreSQL), apps, real servers.

PostgreSQL: set LOOPSCOPE_TEST_PG_URL (CI: postgresql+psycopg://postgres@127.0.0.1:5432/test).
Each test run gets a fresh schema, dropped at the end. Under CI=true a missing or
unreachable PostgreSQL FAILS the PostgreSQL tests; they are never skipped silently.
"""

from __future__ import annotations

import contextlib
import io
import os
import pathlib
import shutil
import subprocess
import sys
import time
import uuid
import warnings
from collections.abc import Iterator

import numpy as np
import pytest

from tests.serverproc import Server as _ServerProcess
from tests.serverproc import free_port  # noqa: F401 - re-exported for the tests

with warnings.catch_warnings():
    # Starlette nags about httpx vs httpx2 at import; the TestClient works the same.
    warnings.simplefilter("ignore")
    from fastapi.testclient import TestClient

ROOT = pathlib.Path(__file__).resolve().parents[2]
VENV_BIN = pathlib.Path(sys.executable).parent
ADMIN = "test-admin-token-" + "x" * 24
IN_CI = os.environ.get("CI", "").lower() in ("1", "true", "yes")


# --------------------------------------------------------------------------- data

def stiction_csv(seed: int = 0, n: int = 2000, S: float = 5.0, J: float = 2.0, *, t0: float = 0.0) -> bytes:
    """A simulated sticky loop (thesis loop, Choudhury valve) as a wide CSV."""
    from engine.simulate import PI, simulate_loop, thesis_process
    from engine.valves import Choudhury

    sim = simulate_loop(thesis_process(), PI(0.15, 1.0, 1.0), Choudhury(S, J), n, noise_var=0.01, rng=seed)
    return _csv(sim.t + t0, sim.sp + 50, sim.pv + 50, sim.op)


def _csv(t: np.ndarray, sp: np.ndarray, pv: np.ndarray, op: np.ndarray) -> bytes:
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack([t, sp, pv, op]), delimiter=",", header="t,sp,pv,op", comments="",
               fmt="%.6g")
    return buf.getvalue().encode()


def noise_csv(seed: int = 0, n: int = 2000) -> bytes:
    """A quiet loop: PV and OP noise about 50 (no oscillation)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=float)
    return _csv(t, np.full(n, 50.0), 50 + 0.1 * rng.standard_normal(n), 40 + 0.1 * rng.standard_normal(n))


# --------------------------------------------------------------------------- databases

def _pg_base() -> str | None:
    url = os.environ.get("LOOPSCOPE_TEST_PG_URL")
    if not url:
        if IN_CI:
            pytest.fail("CI=true but LOOPSCOPE_TEST_PG_URL is not set: the PostgreSQL suite must run in CI")
        return None
    return url


@pytest.fixture(scope="session")
def pg_schema_url() -> Iterator[str]:
    """A fresh PostgreSQL schema for this run (search_path set in the URL), dropped at the end."""
    url = _pg_base()
    if url is None:
        pytest.skip("LOOPSCOPE_TEST_PG_URL not set (CI sets it; these tests then run)")
    import sqlalchemy as sa

    schema = f"ls_test_{uuid.uuid4().hex[:10]}"
    try:
        eng = sa.create_engine(url)
        with eng.begin() as conn:
            conn.execute(sa.text(f'CREATE SCHEMA "{schema}"'))
    except Exception as e:  # noqa: BLE001
        msg = f"PostgreSQL at LOOPSCOPE_TEST_PG_URL is not reachable: {type(e).__name__}: {e}"
        if IN_CI:
            pytest.fail(msg)
        pytest.skip(msg)
    sep = "&" if "?" in url else "?"
    try:
        yield f"{url}{sep}options=-csearch_path%3D{schema}"
    finally:
        with eng.begin() as conn:
            conn.execute(sa.text(f'DROP SCHEMA IF EXISTS "{schema}" CASCADE'))
        eng.dispose()


def _fresh_pg(pg_schema_url: str) -> str:
    """Empty the run's schema (a fresh database for one app)."""
    import sqlalchemy as sa

    eng = sa.create_engine(pg_schema_url)
    with eng.begin() as conn:
        for t in ("analyses", "job_items", "jobs", "loops", "datasets", "meta", "tokens", "tunings",
                  "alembic_version"):
            conn.execute(sa.text(f'DROP TABLE IF EXISTS "{t}" CASCADE'))
    eng.dispose()
    return pg_schema_url


@pytest.fixture(params=["sqlite", pytest.param("postgres", marks=pytest.mark.postgres)])
def db_url(request: pytest.FixtureRequest, tmp_path: pathlib.Path) -> str:
    """Every API test runs on SQLite and on PostgreSQL."""
    if request.param == "sqlite":
        return f"sqlite:///{tmp_path / 'db' / 'loopscope.db'}"
    return _fresh_pg(request.getfixturevalue("pg_schema_url"))


# --------------------------------------------------------------------------- apps

def make_settings(tmp_path: pathlib.Path, db_url: str, **kw: object):  # noqa: ANN201
    from app.settings import Settings

    base = dict(db_url=db_url, data_dir=tmp_path / "data", admin_token=ADMIN, examples=False,
                rolling_debounce_s=0.0, workers_threads=2, job_poll_s=0.05)
    base.update(kw)
    return Settings(**base).with_()  # validated


@contextlib.contextmanager
def app_client(tmp_path: pathlib.Path, db_url: str, **kw: object) -> Iterator[TestClient]:
    from app.main import create_app

    analyse = kw.pop("analyse", None)
    settings = make_settings(tmp_path, db_url, **kw)
    app = create_app(settings, **({"analyse": analyse} if analyse else {}))
    with TestClient(app) as c:
        c.headers["Authorization"] = f"Bearer {ADMIN}"
        yield c


def wait_job(client, job_id: str, timeout: float = 60.0) -> dict:  # noqa: ANN001 - TestClient | httpx.Client
    deadline = time.monotonic() + timeout
    while True:
        j = client.get(f"/api/v1/jobs/{job_id}").json()
        if j["state"] in ("done", "failed") or time.monotonic() > deadline:
            return j
        time.sleep(0.05)


# --------------------------------------------------------------------------- real servers

class Server(_ServerProcess):
    """``loopscope serve`` with the tests' admin token unless told otherwise."""

    def __init__(self, tmp: pathlib.Path, db_url: str, *, admin: str | None = ADMIN, **kw: object) -> None:
        super().__init__(tmp, db_url, admin=admin, **kw)  # type: ignore[arg-type]


@pytest.fixture
def server_factory(tmp_path: pathlib.Path) -> Iterator:
    servers: list[Server] = []

    def make(db_url: str | None = None, **kw: object) -> Server:
        s = Server(tmp_path, db_url or f"sqlite:///{tmp_path / 'var' / 'loopscope.db'}", **kw)  # type: ignore[arg-type]
        servers.append(s)
        return s

    yield make
    for s in servers:
        s.stop()


@pytest.fixture
def proc_group() -> Iterator[list[subprocess.Popen]]:
    """Helper processes (dask scheduler/worker) ended by pid at teardown."""
    procs: list[subprocess.Popen] = []
    yield procs
    for p in procs:
        if p.poll() is None:
            p.terminate()
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()


def copy_example(name: str, dest: pathlib.Path) -> pathlib.Path:
    src = ROOT / "app" / "examples" / name
    shutil.copyfile(src, dest / name)
    return dest / name


def start_dask(proc_group: list[subprocess.Popen], log_dir: pathlib.Path) -> tuple[str, subprocess.Popen]:
    """A separate ``dask scheduler`` and one ``dask worker`` (with its nanny) on loopback.

    Returns the scheduler address and the worker's process; both are in ``proc_group``,
    which the fixture of that name kills at the end of the test.
    """
    port = free_port()
    env = {**os.environ, "PYTHONPATH": str(ROOT)}
    log = open(log_dir / "dask.log", "wb")  # noqa: SIM115 - lives as long as the processes
    proc_group.append(subprocess.Popen(
        [str(VENV_BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port), "--no-dashboard"],
        env=env, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT))
    address = f"tcp://127.0.0.1:{port}"
    worker = subprocess.Popen(
        [str(VENV_BIN / "dask"), "worker", address, "--nthreads", "1", "--nworkers", "1", "--no-dashboard",
         "--host", "127.0.0.1"], env=env, cwd=ROOT, stdout=log, stderr=subprocess.STDOUT)
    proc_group.append(worker)
    return address, worker
