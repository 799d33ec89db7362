"""Load on a real ``loopscope serve`` process on 127.0.0.1 (issue 8.4): prints the figures.

Phases, each bounded in count and time and stopping by itself:

1. ``--clients`` concurrent API clients (each its own connection) doing
   ``--requests`` requests each, alternating ``GET /api/v1/loops`` and
   ``GET /api/v1/loops/{loop}/report`` over the seeded loops;
2. ``--uploads`` concurrent uploads of small CSVs (``--rows`` rows each), every
   one a 202 committed to disk and database before the reply; then the time until
   all their analyses are done.

With ``--idle N`` both phases run while N stalled connections (half a request line
each, from the loopback address 127.0.0.2, issue 20) sit open: the clients must see
no error; how many of the stalled ones the server closed is printed.

Reports p50/p99/max latency per phase, errors (any non-2xx, timeout or
connection error; must be 0), requests/s, and the server's RSS before, after
the API phase and after the uploads (psutil, else /proc/PID/status).

    .venv/bin/python bench/bench_load.py                # 200 clients x 10, 50 uploads
    .venv/bin/python bench/bench_load.py --url http://127.0.0.1:8000 --token ...   # a running server

Loopback only: a ``--url`` that is not 127.0.0.1/localhost is refused.
"""

from __future__ import annotations

import argparse
import asyncio
import io
import os
import pathlib
import secrets
import shutil
import sys
import tempfile
import time
from dataclasses import dataclass, field

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from tests.serverproc import Server  # noqa: E402 - the one launcher of real server processes


def loop_csv(seed: int, n: int) -> bytes:
    """A small wide CSV: an oscillating loop with noise (t, sp, pv, op)."""
    rng = np.random.default_rng(seed)
    t = np.arange(n, dtype=float)
    period = rng.uniform(30, 120)
    op = 50 + 5 * np.sign(np.sin(2 * np.pi * t / period)) + 0.2 * rng.standard_normal(n)
    pv = 50 + 2 * np.sin(2 * np.pi * t / period - 1.0) + 0.1 * rng.standard_normal(n)
    buf = io.StringIO()
    np.savetxt(buf, np.column_stack([t, np.full(n, 50.0), pv, op]), delimiter=",", header="t,sp,pv,op",
               comments="", fmt="%.5g")
    return buf.getvalue().encode()


class IdleConnections:
    """``n`` connections from ``source`` that send half a request line and then nothing
    (a slowloris client); ``closed()`` counts those the server has dropped."""

    def __init__(self, url: str, n: int, source: str = "127.0.0.2") -> None:
        import socket
        from urllib.parse import urlparse

        port = urlparse(url).port or 80
        self.socks: list[socket.socket] = []
        for _ in range(n):
            s = socket.socket(socket.AF_INET, socket.SOCK_STREAM)
            s.bind((source, 0))
            s.connect(("127.0.0.1", port))
            try:
                s.sendall(b"GET /healthz HTTP/1.1\r\nHost: 127.0.0.1\r\nX-Slow: ")
            except OSError:
                pass
            s.setblocking(False)
            self.socks.append(s)

    def closed(self) -> int:
        n = 0
        for s in self.socks:
            try:
                n += s.recv(65536, 0x40) == b""  # MSG_DONTWAIT; b"" = closed by the server
            except BlockingIOError:
                pass
            except OSError:
                n += 1
        return n

    def close(self) -> None:
        for s in self.socks:
            s.close()


def rss_mb(pid: int) -> float:
    """Resident set size of ``pid`` and its children in MB (the Dask worker threads live in it)."""
    try:
        import psutil

        p = psutil.Process(pid)
        return (p.memory_info().rss + sum(c.memory_info().rss for c in p.children(recursive=True))) / 2**20
    except ImportError:
        for line in pathlib.Path(f"/proc/{pid}/status").read_text().splitlines():
            if line.startswith("VmRSS:"):
                return int(line.split()[1]) / 1024
    return float("nan")


@dataclass
class Phase:
    """Latencies (s) and errors of one phase."""

    name: str
    latencies: list[float] = field(default_factory=list)
    errors: list[str] = field(default_factory=list)
    wall_s: float = 0.0

    def figures(self) -> dict:
        lat = np.asarray(self.latencies) if self.latencies else np.array([np.nan])
        return {"phase": self.name, "requests": len(self.latencies) + len(self.errors),
                "errors": len(self.errors), "p50_ms": 1000 * float(np.percentile(lat, 50)),
                "p99_ms": 1000 * float(np.percentile(lat, 99)), "max_ms": 1000 * float(np.max(lat)),
                "wall_s": self.wall_s,
                "rps": (len(self.latencies) / self.wall_s) if self.wall_s > 0 else float("nan")}


async def _timed(phase: Phase, coro_fn, ok: tuple[int, ...]) -> None:  # noqa: ANN001
    import httpx

    t = time.perf_counter()
    try:
        r = await coro_fn()
    except (httpx.HTTPError, OSError) as e:
        phase.errors.append(f"{type(e).__name__}: {e}")
        return
    dt = time.perf_counter() - t
    if r.status_code in ok:
        phase.latencies.append(dt)
    else:
        phase.errors.append(f"{r.status_code}: {r.text[:200]}")


async def api_phase(url: str, token: str, loops: list[str], clients: int, per_client: int,
                    timeout_s: float) -> Phase:
    import httpx

    phase = Phase(f"{clients} API clients x {per_client}")
    headers = {"Authorization": f"Bearer {token}"}

    async def client(i: int) -> None:
        limits = httpx.Limits(max_connections=1, max_keepalive_connections=1)
        async with httpx.AsyncClient(base_url=url, headers=headers, timeout=60, limits=limits) as c:
            for k in range(per_client):
                if (i + k) % 2 == 0 or not loops:
                    await _timed(phase, lambda: c.get("/api/v1/loops", params={"limit": 50}), (200,))
                else:
                    lp = loops[(i + k) % len(loops)]
                    await _timed(phase, lambda lp=lp: c.get(f"/api/v1/loops/{lp}/report"), (200,))

    t = time.perf_counter()
    await asyncio.wait_for(asyncio.gather(*(client(i) for i in range(clients))), timeout_s)
    phase.wall_s = time.perf_counter() - t
    return phase


async def upload_phase(url: str, token: str, uploads: int, rows: int, timeout_s: float) -> tuple[Phase, list[str]]:
    import httpx

    phase = Phase(f"{uploads} concurrent uploads of {rows} rows")
    headers = {"Authorization": f"Bearer {token}"}
    bodies = [loop_csv(1000 + i, rows) for i in range(uploads)]
    jobs: list[str] = []

    async def one(i: int) -> None:
        async with httpx.AsyncClient(base_url=url, headers=headers, timeout=120) as c:
            async def post():  # noqa: ANN202
                r = await c.post("/api/v1/datasets", files=[("files", (f"LOAD{i:03d}.csv", bodies[i], "text/csv"))])
                if r.status_code == 202:
                    jobs.append(r.json()["job_id"])
                return r
            await _timed(phase, post, (202,))

    t = time.perf_counter()
    await asyncio.wait_for(asyncio.gather(*(one(i) for i in range(uploads))), timeout_s)
    phase.wall_s = time.perf_counter() - t
    return phase, jobs


def wait_jobs(url: str, token: str, jobs: list[str], timeout_s: float) -> tuple[float, dict[str, int]]:
    """Seconds until every job is done or failed, and the count per final state.

    Jobs are asked in order, up to the first one still open (the queue serves the oldest job
    first): one request per poll, not one per pending job, so that the poller's own load on the
    server does not count against the service being measured."""
    import httpx

    t = time.perf_counter()
    states: dict[str, str] = {}
    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=60) as c:
        pending = list(jobs)
        while pending and time.perf_counter() - t < timeout_s:
            for j in list(pending):
                s = c.get(f"/api/v1/jobs/{j}").json()["state"]
                if s not in ("done", "failed"):
                    break
                states[j] = s
                pending.remove(j)
            else:
                break
            time.sleep(0.25)
        for j in pending:
            states[j] = "timeout"
    counts: dict[str, int] = {}
    for s in states.values():
        counts[s] = counts.get(s, 0) + 1
    return time.perf_counter() - t, counts


def seed(url: str, token: str, k: int, rows: int = 2000) -> list[str]:
    """Upload ``k`` loops and wait for their analyses; returns their names."""
    import httpx

    with httpx.Client(base_url=url, headers={"Authorization": f"Bearer {token}"}, timeout=120) as c:
        r = c.post("/api/v1/datasets", files=[("files", (f"SEED{i:02d}.csv", loop_csv(i, rows), "text/csv"))
                                              for i in range(k)])
        r.raise_for_status()
        body = r.json()
    wait_jobs(url, token, [body["job_id"]], 300)
    return list(body["loops"])


def measure(url: str, token: str, pid: int | None, *, clients: int = 200, per_client: int = 10,
            uploads: int = 50, rows: int = 2000, seed_loops: int = 5, timeout_s: float = 300.0,
            loops: list[str] | None = None, idle: int = 0) -> dict:
    """Run both phases against ``url`` (with ``idle`` stalled connections open); returns all
    figures (see the module notes)."""
    loops = list(loops or []) + (seed(url, token, seed_loops) if seed_loops else [])
    stalled = IdleConnections(url, idle) if idle else None
    try:
        out = _phases(url, token, pid, loops, clients, per_client, uploads, rows, timeout_s)
        out["idle"] = {"opened": idle, "closed_by_server": stalled.closed() if stalled else 0}
    finally:
        if stalled is not None:
            stalled.close()
    return out


def _phases(url: str, token: str, pid: int | None, loops: list[str], clients: int, per_client: int,
            uploads: int, rows: int, timeout_s: float) -> dict:
    out: dict = {"rss_mb_before": rss_mb(pid) if pid else float("nan")}
    api = asyncio.run(api_phase(url, token, loops, clients, per_client, timeout_s))
    out["api"] = api.figures()
    out["rss_mb_after_api"] = rss_mb(pid) if pid else float("nan")
    up, jobs = asyncio.run(upload_phase(url, token, uploads, rows, timeout_s))
    out["upload"] = up.figures()
    out["analysis_s"], out["job_states"] = wait_jobs(url, token, jobs, timeout_s)
    out["rss_mb_after_uploads"] = rss_mb(pid) if pid else float("nan")
    out["errors"] = api.errors[:5] + up.errors[:5]
    out["loops"] = loops
    return out


def report(fig: dict) -> str:
    lines = []
    for k in ("api", "upload"):
        f = fig[k]
        lines.append(f"{f['phase']}: {f['requests']} requests, {f['errors']} errors, "
                     f"p50 {f['p50_ms']:.0f} ms, p99 {f['p99_ms']:.0f} ms, max {f['max_ms']:.0f} ms, "
                     f"{f['rps']:.0f} req/s over {f['wall_s']:.1f} s")
    lines.append(f"analyses of the uploads finished {fig['analysis_s']:.1f} s after the last 202: {fig['job_states']}")
    lines.append(f"server RSS: {fig['rss_mb_before']:.0f} MB before, {fig['rss_mb_after_api']:.0f} MB after the "
                 f"API phase, {fig['rss_mb_after_uploads']:.0f} MB after the uploads")
    if fig.get("idle", {}).get("opened"):
        lines.append(f"stalled connections open during both phases: {fig['idle']['opened']} from 127.0.0.2, "
                     f"{fig['idle']['closed_by_server']} of them closed by the server")
    if fig["errors"]:
        lines.append("first errors: " + " | ".join(fig["errors"]))
    la = os.getloadavg()
    lines.append(f"machine: {os.cpu_count()} CPUs, load average {la[0]:.1f} / {la[1]:.1f} / {la[2]:.1f} "
                 "(client and server share them)")
    return "\n".join(lines)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--url", help="a running server on loopback (default: start one)")
    ap.add_argument("--token", help="its admin token (with --url)")
    ap.add_argument("--pid", type=int, help="its process id, for RSS (with --url)")
    ap.add_argument("--clients", type=int, default=200)
    ap.add_argument("--requests", type=int, default=10, help="requests per API client")
    ap.add_argument("--uploads", type=int, default=50)
    ap.add_argument("--rows", type=int, default=2000, help="rows per uploaded CSV")
    ap.add_argument("--timeout", type=float, default=300.0, help="bound of each phase, s")
    ap.add_argument("--rounds", type=int, default=1, help="repeat both phases (RSS must plateau)")
    ap.add_argument("--idle", type=int, default=0, help="stalled connections open meanwhile (slowloris)")
    args = ap.parse_args(argv)
    server = None
    if args.url:
        from urllib.parse import urlparse

        if urlparse(args.url).hostname not in ("127.0.0.1", "localhost", "::1"):
            print("bench_load: loopback only (--url must be 127.0.0.1 or localhost)", file=sys.stderr)
            return 2
        url, token, pid = args.url, args.token, args.pid
    else:
        token = "bench-" + secrets.token_urlsafe(24)
        workdir = pathlib.Path(tempfile.mkdtemp(prefix="ls-load-"))
        server = Server(workdir, f"sqlite:///{workdir / 'var' / 'loopscope.db'}", admin=token).start(timeout=90)
        url, pid = server.url, server.proc.pid
    failed = False
    loops: list[str] = []
    try:
        for k in range(args.rounds):
            fig = measure(url, token, pid, clients=args.clients, per_client=args.requests, uploads=args.uploads,
                          rows=args.rows, timeout_s=args.timeout, seed_loops=5 if k == 0 else 0,
                          loops=loops, idle=args.idle)
            loops = fig["loops"]
            if args.rounds > 1:
                print(f"-- round {k + 1} of {args.rounds}")
            print(report(fig), flush=True)
            failed = failed or fig["api"]["errors"] > 0 or fig["upload"]["errors"] > 0
    finally:
        if server is not None:
            server.stop()
            shutil.rmtree(server.tmp, ignore_errors=True)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
