"""Upload memory and request latency of a real ``loopscope serve`` process. Prints figures.

1. Memory: a CSV of ``--mb`` MB (default 200; one loop, t,sp,pv,op) is uploaded as
   multipart from a file (the client streams it); the server's resident memory is
   sampled every 20 ms from before the request until the 202 reply. The upload is
   streamed to disk and a file this large is parsed in a short-lived child process,
   whose peak is printed separately. Target: server RSS rises by < 100 MB.
2. Latency: ``--clients`` concurrent clients (default 50) GET the triage list and
   /healthz for ``--requests`` requests each; p50 / p99 / max and errors are printed.

Usage: ``python bench/bench_upload_memory.py [--mb 200] [--clients 50] [--requests 20]``
"""

from __future__ import annotations

import argparse
import concurrent.futures
import pathlib
import sys
import tempfile
import threading
import time

import httpx
import numpy as np
import psutil

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
from tests.serverproc import Server  # noqa: E402 - the one launcher of real server processes

TOKEN = "bench-admin-token-" + "b" * 24


def _write_csv(path: pathlib.Path, mb: float) -> int:
    """A sticky-looking loop (square-ish OP, PV lagging) of about ``mb`` megabytes."""
    rng = np.random.default_rng(0)
    rows_per_block = 200_000
    k = 0
    with open(path, "w") as fh:
        fh.write("t,sp,pv,op\n")
        while path.stat().st_size < mb * 1e6:
            t = np.arange(k, k + rows_per_block, dtype=float)
            op = 50 + 5 * np.sign(np.sin(2 * np.pi * t / 200)) + 0.1 * rng.standard_normal(t.size)
            pv = 50 + 3 * np.sin(2 * np.pi * t / 200 - 0.5) + 0.05 * rng.standard_normal(t.size)
            block = np.column_stack([t, np.full(t.size, 50.0), pv, op])
            np.savetxt(fh, block, delimiter=",", fmt=["%.0f", "%.1f", "%.5f", "%.5f"])
            fh.flush()
            k += rows_per_block
    return k


def _rss(p: psutil.Process) -> tuple[float, float]:
    """(server RSS, RSS of its children) in MB."""
    try:
        own = p.memory_info().rss
        kids = sum(c.memory_info().rss for c in p.children(recursive=True))
    except psutil.Error:
        return 0.0, 0.0
    return own / 1e6, kids / 1e6


class _Server:
    """A real server (tests.serverproc, the one launcher) with this benchmark's upload limit."""

    def __init__(self, tmp: pathlib.Path, name: str, size: int, scheduler: str | None) -> None:
        (tmp / name).mkdir()
        extra = ("--no-examples", *(("--scheduler", scheduler) if scheduler else ()))
        self.srv = Server(tmp / name, f"sqlite:///{tmp / name / 'db.sqlite'}", extra=extra, admin=TOKEN,
                          env={"LOOPSCOPE_MAX_UPLOAD_BYTES": str(size + 10_000_000)}).start()
        self.base = self.srv.url
        self.ps = psutil.Process(self.srv.proc.pid)
        self.h = {"Authorization": f"Bearer {TOKEN}"}

    def stop(self) -> None:
        self.srv.stop()


class _Peak:
    """Samples the server's RSS (and its children's) every 20 ms in a thread."""

    def __init__(self, ps: psutil.Process) -> None:
        self.ps = ps
        self.base = _rss(ps)[0]
        self.own = self.base
        self.kids = 0.0
        self._done = threading.Event()
        self._th = threading.Thread(target=self._run, daemon=True)
        self._th.start()

    def _run(self) -> None:
        while not self._done.is_set():
            own, kids = _rss(self.ps)
            self.own, self.kids = max(self.own, own), max(self.kids, kids)
            time.sleep(0.02)

    def stop(self) -> None:
        self._done.set()
        self._th.join()


def _upload(srv: _Server, csv: pathlib.Path) -> tuple[httpx.Response, float]:
    t = time.perf_counter()
    with open(csv, "rb") as fh:
        r = httpx.post(f"{srv.base}/api/v1/datasets", headers=srv.h, files={"files": (csv.name, fh, "text/csv")},
                       timeout=900)
    return r, time.perf_counter() - t


def _warm(srv: _Server) -> None:
    small = "t,sp,pv,op\n" + "".join(f"{i},50,{50 + np.sin(i / 9):.3f},{50 + np.sin(i / 9 - 1):.3f}\n"
                                       for i in range(2000))
    r = httpx.post(f"{srv.base}/api/v1/datasets", headers=srv.h, files={"files": ("WARM.csv", small)}, timeout=60)
    _wait_job(srv, r.json()["job_id"], 120)
    time.sleep(0.5)


def _wait_job(srv: _Server, job_id: str, timeout: float) -> dict:
    deadline = time.monotonic() + timeout
    while True:
        j = httpx.get(f"{srv.base}/api/v1/jobs/{job_id}", headers=srv.h, timeout=30).json()
        if j["state"] in ("done", "failed") or time.monotonic() > deadline:
            return j
        time.sleep(0.2)


def _latency(srv: _Server, path: str, clients: int, requests: int) -> None:
    lat: list[float] = []
    errors: list[int] = []
    lock = threading.Lock()

    def client(_i: int) -> None:
        with httpx.Client(base_url=srv.base, headers=srv.h, timeout=30) as c:
            for _ in range(requests):
                t0 = time.perf_counter()
                try:
                    ok = c.get(path).status_code == 200
                except httpx.HTTPError:
                    ok = False
                dt = time.perf_counter() - t0
                with lock:
                    lat.append(dt)
                    if not ok:
                        errors.append(1)

    t = time.perf_counter()
    with concurrent.futures.ThreadPoolExecutor(clients) as ex:
        list(ex.map(client, range(clients)))
    wall = time.perf_counter() - t
    a = np.array(lat) * 1000
    print(f"GET {path}: {clients} clients x {requests} requests: p50 {np.percentile(a, 50):.1f} ms, "
          f"p99 {np.percentile(a, 99):.1f} ms, max {a.max():.1f} ms, {len(a) / wall:.0f} req/s, "
          f"errors {len(errors)}")


def main() -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--mb", type=float, default=200.0)
    ap.add_argument("--clients", type=int, default=50)
    ap.add_argument("--requests", type=int, default=20)
    args = ap.parse_args()

    with tempfile.TemporaryDirectory(prefix="loopscope-bench-") as tmps:
        tmp = pathlib.Path(tmps)
        csv = tmp / "BIG_FC1.csv"
        t = time.perf_counter()
        rows = _write_csv(csv, args.mb)
        size = csv.stat().st_size
        print(f"test file: {size / 1e6:.1f} MB, {rows} rows (written in {time.perf_counter() - t:.1f} s)")

        # 1. The upload path alone: no scheduler answers, so nothing is analysed meanwhile.
        srv = _Server(tmp, "upload-only", size, scheduler="tcp://127.0.0.1:9")
        try:
            httpx.post(f"{srv.base}/api/v1/datasets", headers=srv.h, files={"files": ("W.csv", "t,pv,op\n" + "".join(
                f"{i},{i % 7},{i % 5}\n" for i in range(200)))}, timeout=60)
            time.sleep(0.5)
            peak = _Peak(srv.ps)
            r, elapsed = _upload(srv, csv)
            peak.stop()
            print(f"[upload path] HTTP {r.status_code} in {elapsed:.1f} s ({size / 1e6 / elapsed:.1f} MB/s "
                  "incl. parse and Parquet)")
            if r.status_code != 202:
                print(r.text[:500])
            print(f"[upload path] server RSS before {peak.base:.0f} MB, peak {peak.own:.0f} MB: "
                  f"+{peak.own - peak.base:.0f} MB (target < +100 MB); parse child peak {peak.kids:.0f} MB")
        finally:
            srv.stop()

        # 2. Upload and analysis, in-process Dask (the default): the analysis takes the latest
        #    LOOPSCOPE_MAX_ANALYSIS_SAMPLES samples, so memory stays bounded too.
        srv = _Server(tmp, "with-analysis", size, scheduler=None)
        try:
            _warm(srv)
            peak = _Peak(srv.ps)
            r, elapsed = _upload(srv, csv)
            up_peak = peak.own
            job = _wait_job(srv, r.json()["job_id"], 900) if r.status_code == 202 else {"state": "n/a"}
            peak.stop()
            print(f"[with analysis] HTTP {r.status_code} in {elapsed:.1f} s; job {job['state']}; server RSS "
                  f"before {peak.base:.0f} MB, peak until the 202 {up_peak:.0f} MB (+{up_peak - peak.base:.0f}), "
                  f"peak until analysed {peak.own:.0f} MB (+{peak.own - peak.base:.0f})")
            for i in range(20):
                httpx.post(f"{srv.base}/api/v1/datasets", headers=srv.h, timeout=60,
                           files={"files": (f"L{i:02d}.csv", "t,pv,op\n" + "".join(
                               f"{k},{np.sin(k / 7 + i):.3f},{np.cos(k / 7):.3f}\n" for k in range(500)))})
            # 3. Latency under concurrent clients (triage list of 22 loops; liveness).
            for path in ("/api/v1/loops", "/healthz"):
                _latency(srv, path, args.clients, args.requests)
            print(f"server RSS at the end {_rss(srv.ps)[0]:.0f} MB")
        finally:
            srv.stop()
    return 0


if __name__ == "__main__":
    sys.exit(main())
