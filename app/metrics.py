"""Prometheus metrics of one app instance (``GET /metrics``).

A registry per app (not the process-global default) so that several apps in
one test process do not collide. Request labels use the route template
(``/api/v1/loops/{loop}/report``), never the raw path, to bound cardinality
and keep loop names and query strings (tokens) out of the metrics.

CPU accounting of the service path (issue 19.3): ``loopscope_cpu_seconds_total``
counts the CPU time (the thread's own, ``time.thread_time``) of each step, by the
process that ran it: the server (``receive`` the upload body, ``parse`` files read
on the server, ``accept`` the upload's commit, ``load`` loop data read to ship it,
``store`` the finished analysis) and the Dask workers (``parse``, ``load``,
``analyse`` = the engine and the report, ``encode`` the report's text), whose
figures come back with each task. ``loopscope_server_thread_cpu_seconds`` is the
server process's CPU by thread (the event loop, request threads, the job runner,
Dask's loop with the client and, without a separate scheduler, the scheduler and
the nannies), read from ``/proc`` at each scrape; what no step counts is there.
"""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Iterator
from contextlib import contextmanager

from prometheus_client import CollectorRegistry, Counter, Gauge, Histogram, generate_latest
from starlette.types import ASGIApp, Message, Receive, Scope, Send

__all__ = ["Metrics", "CONTENT_TYPE", "thread_cpu", "server_threads_cpu"]

CONTENT_TYPE = "text/plain; version=0.0.4; charset=utf-8"

#: Server threads by what they do (threading names; the rest is "other").
_THREADS = {"MainThread": "event loop", "AnyIO worker thread": "request threads", "loopscope-jobs": "job runner",
            "IO loop": "dask loop"}


@contextmanager
def thread_cpu(into: dict[str, float], step: str) -> Iterator[None]:
    """Add the CPU seconds this thread spends in the block to ``into[step]``."""
    t = time.thread_time()
    try:
        yield
    finally:
        into[step] = into.get(step, 0.0) + time.thread_time() - t


def server_threads_cpu() -> dict[str, float]:
    """CPU seconds (user+system) of this process so far: per live thread kind, and "ended threads"
    (the process's total less the live threads': request threads come and go)."""
    tick = os.sysconf("SC_CLK_TCK")
    out: dict[str, float] = {}
    for th in threading.enumerate():
        try:
            with open(f"/proc/self/task/{th.native_id}/stat") as fh:
                fields = fh.read().rpartition(")")[2].split()
        except (OSError, TypeError):  # not Linux, or the thread just ended
            continue
        kind = _THREADS.get(th.name, "other")
        out[kind] = out.get(kind, 0.0) + (int(fields[11]) + int(fields[12])) / tick
    if out:
        t = os.times()
        out["ended threads"] = max(t.user + t.system - sum(out.values()), 0.0)
    return out


class Metrics:
    """The service's counters, gauges and histograms."""

    def __init__(self) -> None:
        r = self.registry = CollectorRegistry()
        self.requests = Counter("loopscope_http_requests_total", "HTTP requests",
                                ["method", "route", "status"], registry=r)
        self.latency = Histogram("loopscope_http_request_seconds", "HTTP request latency",
                                 ["method", "route"], registry=r,
                                 buckets=(0.005, 0.01, 0.025, 0.05, 0.1, 0.25, 0.5, 1, 2.5, 5, 10, 30))
        self.jobs = Counter("loopscope_jobs_total", "Jobs created", ["kind"], registry=r)
        self.items = Counter("loopscope_loop_analyses_total", "Loop analyses finished",
                             ["outcome"], registry=r)
        self.analysis_seconds = Histogram("loopscope_analysis_seconds", "Time to analyse one loop",
                                          registry=r,
                                          buckets=(0.1, 0.25, 0.5, 1, 2, 5, 10, 20, 60, 120, 300))
        self.queue = Gauge("loopscope_jobs_by_state", "Jobs by state", ["state"], registry=r)
        self.upload_bytes = Counter("loopscope_upload_bytes_total", "Bytes accepted by uploads and appends",
                                    registry=r)
        self.auth_failures = Counter("loopscope_auth_failures_total", "Failed authentications", registry=r)
        self.cpu = Counter("loopscope_cpu_seconds", "CPU seconds of the service path by process and step",
                           ["process", "step"], registry=r)
        self.server_threads = Gauge("loopscope_server_thread_cpu_seconds",
                                    "CPU seconds of the server process so far, by thread", ["thread"], registry=r)

    def count_cpu(self, process: str, steps: dict[str, float]) -> None:
        """Add ``{step: CPU seconds}`` spent by ``process`` ("server" or "worker")."""
        for step, s in steps.items():
            if s > 0:
                self.cpu.labels(process, step).inc(s)

    def render(self) -> bytes:
        for kind, s in server_threads_cpu().items():
            self.server_threads.labels(kind).set(s)
        return generate_latest(self.registry)

    def asgi(self, app: ASGIApp) -> ASGIApp:
        """Wrap ``app``: count and time every HTTP request by its route template.

        A plain ASGI wrapper (not BaseHTTPMiddleware) so streamed upload bodies pass untouched.
        """

        async def wrapped(scope: Scope, receive: Receive, send: Send) -> None:
            if scope["type"] != "http":
                await app(scope, receive, send)
                return
            t = time.perf_counter()
            status = [500]

            async def send_wrapper(message: Message) -> None:
                if message["type"] == "http.response.start":
                    status[0] = message["status"]
                await send(message)

            try:
                await app(scope, receive, send_wrapper)
            finally:
                route = scope.get("route")
                path = scope.get("path", "")
                name = getattr(route, "path", None) or ("static" if path.startswith("/static") else "other")
                self.requests.labels(scope.get("method", ""), name, str(status[0])).inc()
                self.latency.labels(scope.get("method", ""), name).observe(time.perf_counter() - t)
                if status[0] == 401:
                    self.auth_failures.inc()

        return wrapped
