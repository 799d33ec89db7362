"""A bounded load on a real server on 127.0.0.1 (issue 8.4); the full figures: bench/bench_load.py.

50 concurrent API clients (triage list and reports) and 10 concurrent uploads:
zero errors, every upload analysed, and the server's memory bounded. The figures
are printed (``-s``); latency is not asserted (a busy CI machine is not a benchmark)
beyond a generous ceiling that only a stall would break.
"""

from __future__ import annotations

import asyncio
import concurrent.futures
import importlib.util
import pathlib
import sys

import pytest

from tests.app.conftest import ADMIN, ROOT

pytestmark = pytest.mark.slow


def _bench():  # noqa: ANN202 - the bench module (bench/ is not a package)
    spec = importlib.util.spec_from_file_location("bench_load", ROOT / "bench" / "bench_load.py")
    mod = importlib.util.module_from_spec(spec)
    sys.modules.setdefault("bench_load", mod)  # dataclasses look their module up by name
    assert spec.loader is not None
    spec.loader.exec_module(mod)
    return mod


def _run_async(coro):  # noqa: ANN001, ANN202
    """asyncio.run in a thread of its own: a session-scoped Playwright (browser tests in the
    same run) keeps an event loop running in the main thread."""
    with concurrent.futures.ThreadPoolExecutor(1) as ex:
        return ex.submit(asyncio.run, coro).result()


def test_concurrent_clients_and_uploads_without_errors(server_factory, tmp_path: pathlib.Path) -> None:  # noqa: ANN001
    bench = _bench()
    srv = server_factory().start()
    pid = srv.proc.pid
    loops = bench.seed(srv.url, ADMIN, 3, rows=1500)
    assert len(loops) == 3
    rss0 = bench.rss_mb(pid)
    api = _run_async(bench.api_phase(srv.url, ADMIN, loops, clients=50, per_client=4, timeout_s=120))
    up, jobs = _run_async(bench.upload_phase(srv.url, ADMIN, uploads=10, rows=1000, timeout_s=120))
    waited, states = bench.wait_jobs(srv.url, ADMIN, jobs, 180)
    rss1 = bench.rss_mb(pid)
    fa, fu = api.figures(), up.figures()
    print(bench.report({"api": fa, "upload": fu, "analysis_s": waited, "job_states": states,
                        "rss_mb_before": rss0, "rss_mb_after_api": float("nan"), "rss_mb_after_uploads": rss1,
                        "errors": api.errors[:5] + up.errors[:5]}))
    assert fa["requests"] == 200 and fa["errors"] == 0, api.errors[:5]
    assert fu["requests"] == 10 and fu["errors"] == 0, up.errors[:5]
    assert states == {"done": 10}, states
    assert fa["p99_ms"] < 60_000 and fu["p99_ms"] < 60_000
    # Bounded: ten small loops analysed do not grow the server by more than a few hundred MB.
    assert rss1 - rss0 < 400, (rss0, rss1)
    with srv.client() as c:
        assert c.get("/api/v1/loops", params={"limit": 100}).json()["total"] == 13


def test_clients_are_served_while_1010_stalled_connections_sit_open(server_factory) -> None:  # noqa: ANN001
    """Issue 20.1 under load: 50 API clients and 5 uploads while 1010 connections from another
    address hold half a request line each (the header timeout is long, so only the per-address
    cap protects the others)."""
    bench = _bench()
    srv = server_factory(env={"LOOPSCOPE_HEADER_TIMEOUT_S": "300"}).start()
    loops = bench.seed(srv.url, ADMIN, 2, rows=1500)
    stalled = bench.IdleConnections(srv.url, 1010)
    try:
        api = _run_async(bench.api_phase(srv.url, ADMIN, loops, clients=50, per_client=4, timeout_s=120))
        up, jobs = _run_async(bench.upload_phase(srv.url, ADMIN, uploads=5, rows=1000, timeout_s=120))
        closed = stalled.closed()
    finally:
        stalled.close()
    fa, fu = api.figures(), up.figures()
    print(f"with 1010 stalled connections ({closed} closed by the server): api {fa}, uploads {fu}")
    assert fa["requests"] == 200 and fa["errors"] == 0, api.errors[:5]
    assert fu["requests"] == 5 and fu["errors"] == 0, up.errors[:5]
    assert closed >= 1010 - 256, closed
    assert bench.wait_jobs(srv.url, ADMIN, jobs, 180)[1] == {"done": 5}
