"""Fleet throughput through the service (issue 19.3): a real ``loopscope serve`` fed as a historian would.

``--loops`` loops of ``--samples`` samples at 1 s (default: a day, 86,400) are
uploaded to ``POST /api/v1/datasets`` in batches of ``--batch`` files, one
batch after another without waiting for analyses; the clock runs from the first
upload to the last verdict. Printed beside it: the numpy floor
(bench/numpy_floor.py) on the same files in the same run, and the time 1000
loop-days would take at the measured rate (an extrapolation, said so).

Targets: <= 0.3 s per loop-day (1000 loop-days in under 5 minutes on 2 cores),
<= 6x the floor, every loop with a verdict.

    .venv/bin/python bench/bench_fleet.py [--loops 60] [--batch 10] [--samples 86400]
    .venv/bin/python bench/bench_fleet.py --scheduler tcp://127.0.0.1:8786   # a Dask cluster
    .venv/bin/python bench/bench_fleet.py --in-process 12   # the worker's own path, no server

``--in-process K`` runs, in this one process and on the first K of the same files, what a
worker does with each (app.jobs.parse_file, the stored loop read back, app.jobs.analyse_loop)
and prints its CPU seconds per loop-day by step: read (app.ingest.read_loops), store (the
Parquet part), load, engine (engine.diagnose.diagnose), report (app.report with plots), encode
(the JSON text). Thread CPU, so the machine's other work moves it little; run it beside the
unchanged tree in the same minutes.

The load average is printed before and after (the machine is shared). Wall seconds
move with the load; CPU seconds much less: per run the CPU seconds per loop-day of
each process type (server, its worker processes; psutil, from the first upload to
the last verdict) are printed, with the service's own accounting by step and by
server thread (``loopscope_cpu_seconds_total`` and
``loopscope_server_thread_cpu_seconds`` of ``GET /metrics``, app/metrics.py), and
what that CPU would allow on otherwise idle cores.
"""

from __future__ import annotations

import argparse
import json
import os
import pathlib
import secrets
import shutil
import sys
import tempfile
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.bench_load import wait_jobs  # noqa: E402 - the one job poller of the service benches
from bench.numpy_floor import floor_seconds  # noqa: E402
from tests.serverproc import Server  # noqa: E402 - the one launcher of real server processes


def load() -> str:
    return "load average " + " ".join(f"{x:.2f}" for x in os.getloadavg())


def _role(cmdline: list[str]) -> str:
    """What a process of the service is, from its command line."""
    text = " ".join(cmdline)
    if "resource_tracker" in text:
        return "other"
    if "forkserver" in text:
        return "parse child"
    if "multiprocessing" in text or " worker " in f" {text} " or "dask-worker" in text:
        return "worker"
    if " scheduler " in f" {text} ":
        return "scheduler"
    return "other"


def cpu_seconds(roots: dict[str, int] | list[tuple[str, int]]) -> dict[str, float]:
    """User+system CPU seconds so far of each root process (by its role: ``{role: pid}`` or
    ``[(role, pid), ...]``) and of every descendant (a worker's or the scheduler's as their
    root's, the server's by :func:`_role`): the service's cost per process type, whatever the load."""
    import psutil

    out: dict[str, float] = {}
    for role, pid in (roots.items() if isinstance(roots, dict) else roots):
        try:
            p = psutil.Process(pid)
            t = p.cpu_times()
            out[role] = out.get(role, 0.0) + t.user + t.system
            kids = p.children(recursive=True)
        except psutil.NoSuchProcess:
            continue
        for c in kids:
            try:
                t = c.cpu_times()
                r = role if role in ("worker", "scheduler") else _role(c.cmdline())
                out[r] = out.get(r, 0.0) + t.user + t.system
            except psutil.NoSuchProcess:
                pass
    return out


def settle(roots: dict[str, int] | list[tuple[str, int]], quiet_s: float = 1.0, timeout_s: float = 120.0) -> dict[str, float]:
    """Wait until the processes stop using CPU (workers warming up), then their CPU seconds."""
    before = cpu_seconds(roots)
    deadline = time.monotonic() + timeout_s
    while time.monotonic() < deadline:
        time.sleep(quiet_s)
        now = cpu_seconds(roots)
        if sum(now.values()) - sum(before.values()) < 0.1 * quiet_s:
            return now
        before = now
    return before


def cpu_used(before: dict[str, float], after: dict[str, float]) -> dict[str, float]:
    return {k: after.get(k, 0.0) - before.get(k, 0.0) for k in sorted(set(before) | set(after))}


def service_cpu(url: str) -> dict[str, float]:
    """The service's own CPU accounting (app.metrics, ``GET /metrics``): ``process step`` -> seconds,
    and ``server thread <kind>`` -> seconds (empty for a server without it)."""
    import re

    import httpx

    out: dict[str, float] = {}
    text = httpx.get(f"{url}/metrics", timeout=30).text
    for m in re.finditer(r'^loopscope_cpu_seconds_total\{process="([^"]+)",step="([^"]+)"\} (\S+)$', text, re.M):
        out[f"{m[1]} {m[2]}"] = float(m[3])
    for m in re.finditer(r'^loopscope_server_thread_cpu_seconds\{thread="([^"]+)"\} (\S+)$', text, re.M):
        out[f"thread {m[1]}"] = float(m[2])
    return out


def print_cpu(used: dict[str, float], steps: dict[str, float], days: float) -> None:
    """CPU seconds per loop-day by process type (the processes' own counters) and, where the
    server counts them, by step of the service path and by thread of the server."""
    total = sum(used.values())
    parts = ", ".join(f"{k} {v / days:.3f}" for k, v in used.items() if abs(v) > 0.0005)
    print(f"  CPU s per loop-day (user+sys, from first upload to last verdict): {parts}; total {total / days:.3f} "
          f"(on {os.cpu_count()} otherwise idle cores at best {total / days / (os.cpu_count() or 1):.3f} s per "
          "loop-day)", flush=True)
    for what in ("server", "worker", "thread"):
        got = {k[len(what) + 1:]: v for k, v in steps.items() if k.startswith(what + " ") and abs(v) > 0.0005}
        if got:
            print(f"    {'server threads' if what == 'thread' else what + ' steps'}: "
                  + ", ".join(f"{k} {v / days:.3f}" for k, v in got.items()), flush=True)


def write_loops(folder: pathlib.Path, k: int, n: int) -> list[pathlib.Path]:
    """k wide CSVs (t, sp, pv, op) of n samples at 1 s: sticky, healthy and disturbed loops in turn."""
    from engine.simulate import PI, Sinusoid, fopdt, simulate_loop
    from engine.valves import Choudhury, Linear

    folder.mkdir(parents=True, exist_ok=True)
    out = []
    for i in range(k):
        kind = i % 3
        valve = Choudhury(3.0 + i % 4, 1.0) if kind != 1 else Linear()
        dist = (Sinusoid(1.0, 300.0 + 10 * i),) if kind == 2 else ()
        s = simulate_loop(fopdt(1.0, 20.0 + i % 7, 5.0), PI(1.0, 20.0), valve, n, noise_var=0.02,
                          disturbances=dist, rng=i)
        p = folder / f"FLEET{i:04d}.csv"
        np.savetxt(p, np.column_stack([np.arange(n, dtype=float), s.sp, s.pv, s.op]), delimiter=",",
                   header="t,sp,pv,op", comments="", fmt=("%d", "%.5g", "%.5g", "%.5g"))
        out.append(p)
    return out


def feed(url: str, token: str, files: list[pathlib.Path], batch: int, timeout_s: float) -> dict:
    """Upload ``files`` in batches, then wait for every job; seconds to the last verdict and the counts."""
    import httpx

    headers = {"Authorization": f"Bearer {token}"}
    t0 = time.perf_counter()
    jobs: list[str] = []
    with httpx.Client(base_url=url, headers=headers, timeout=600) as c:
        for i in range(0, len(files), batch):
            part = [("files", (p.name, p.read_bytes(), "text/csv")) for p in files[i:i + batch]]
            r = c.post("/api/v1/datasets", files=part)
            if r.status_code != 202:
                raise SystemExit(f"upload of batch {i // batch} answered {r.status_code}: {r.text[:500]}")
            jobs.append(r.json()["job_id"])
        t_uploaded = time.perf_counter() - t0
        _, states = wait_jobs(url, token, jobs, max(timeout_s - t_uploaded, 0.0))
        t_done = time.perf_counter() - t0
        rows = c.get("/api/v1/loops", params={"limit": 1000, "q": "FLEET"}).json()["loops"]
    verdicts: dict[str, int] = {}
    for r in rows:
        verdicts[str(r["verdict"])] = verdicts.get(str(r["verdict"]), 0) + 1
    return {"uploaded_s": t_uploaded, "total_s": t_done, "pending": states.pop("timeout", 0), "verdicts": verdicts,
            "jobs": states}


def print_figures(label: str, out: dict, n_loops: int, samples: int, floor_s: float) -> float:
    days = n_loops * samples / 86400.0
    per_day = out["total_s"] / days
    fl = floor_s / days
    print(f"{label}: {n_loops} loops x {samples} samples ({days:g} loop-days): uploads {out['uploaded_s']:.1f} s, "
          f"last verdict at {out['total_s']:.1f} s", flush=True)
    print(f"  {per_day:.3f} s per loop-day = {60 / per_day:.0f} loop-days per minute (target <= 0.3 s); "
          f"numpy floor {fl:.3f} s per loop-day ({60 / fl:.0f} per minute); {per_day / fl:.1f}x the floor "
          f"(target <= 6)")
    print(f"  1000 loop-days at this rate (extrapolated): {1000 * per_day / 60:.1f} min (target < 5)")
    print(f"  verdicts {out['verdicts']}, jobs {out['jobs']}, unfinished {out['pending']}")
    return per_day


def in_process(files: list[pathlib.Path]) -> dict[str, float]:
    """A worker's CPU seconds by step on ``files`` in this process (see the module docstring)."""
    from app import jobs
    from app.ingest import read_loops
    from app.report import report_from_diagnosis
    from app.store import LoopFiles, LoopRecord
    from engine.diagnose import diagnose

    jobs._warm_worker()
    data = pathlib.Path(tempfile.mkdtemp(prefix="ls-fleet-data-"))
    # a worker imports pyarrow's Parquet writer and reader once: not in the first file's steps
    lp0 = read_loops(str(files[0])).loops[0]
    LoopFiles(data).write_part("warm", "v0", "part-000000", lp0)
    cpu: dict[str, float] = {}

    def step(name: str, fn, *a, **k):
        t = time.thread_time()
        try:
            return fn(*a, **k)
        finally:
            cpu[name] = cpu.get(name, 0.0) + time.thread_time() - t

    try:
        for j, p in enumerate(files):
            lp = step("read", read_loops, str(p)).loops[0]
            files_ = LoopFiles(data)
            key = f"fleet{j:04d}"
            step("store", files_.write_part, key, "v1", "part-000000", lp)
            rec = LoopRecord(name=lp.name, key=key, dataset_id=None, ts=float(lp.ts), loop_type=lp.loop_type,
                             t0=float(lp.t0), t_end=float(lp.t0 + lp.ts * (lp.n - 1)), n=int(lp.n), version="v1",
                             parts=1, notes=tuple(lp.notes), updated_at=0.0, ingest=lp.ingest)
            loop = step("load", files_.loop, rec, end=rec.t_end)
            d = step("engine", diagnose, loop)
            report = step("report", report_from_diagnosis, d, plots=True)
            report = step("report", jobs._clean, report)
            report = step("encode", jobs.with_plant_time, report, rec.t0, rec.t_end)
            step("encode", json.dumps, report, allow_nan=False, separators=(",", ":"))
    finally:
        shutil.rmtree(data, ignore_errors=True)
    return cpu


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--loops", type=int, default=60)
    ap.add_argument("--batch", type=int, default=10)
    ap.add_argument("--samples", type=int, default=86400)
    ap.add_argument("--scheduler", help="a Dask scheduler address for the server (default: its own workers)")
    ap.add_argument("--processes", type=int, nargs="*", default=[2, 0],
                    help="LOOPSCOPE_WORKER_PROCESSES per run (0 = the in-process threaded worker), side by side")
    ap.add_argument("--timeout", type=float, default=1800)
    ap.add_argument("--in-process", type=int, metavar="K",
                    help="no server: a worker's CPU by step on the first K files, in this process")
    args = ap.parse_args(argv)
    work = pathlib.Path(tempfile.mkdtemp(prefix="ls-fleet-"))
    try:
        files = write_loops(work / "in", args.in_process or args.loops, args.samples)
        if args.in_process:
            cpu = in_process(files)
            days = len(files) * args.samples / 86400.0
            print(f"[{load()}] a worker's path in one process, {len(files)} files of {args.samples} samples: CPU s "
                  f"per loop-day " + ", ".join(f"{k} {v / days:.3f}" for k, v in cpu.items())
                  + f"; total {sum(cpu.values()) / days:.3f}", flush=True)
            return 0
        print(f"[{load()}] {os.cpu_count()} cores", flush=True)
        floor_s = floor_seconds(files)
        ok = True
        for procs in args.processes:
            token = "bench-" + secrets.token_urlsafe(24)
            env = {"LOOPSCOPE_WORKER_PROCESSES": str(procs)}
            if args.scheduler:
                env["LOOPSCOPE_SCHEDULER"] = args.scheduler
            srv = work / f"srv{procs}"
            srv.mkdir()
            server = Server(srv, f"sqlite:///{srv / 'loopscope.db'}", admin=token, env=env)
            server.start(timeout=180)
            try:
                roots = {"server": server.proc.pid}
                before = settle(roots)
                steps0 = service_cpu(server.url)
                out = feed(server.url, token, files, args.batch, args.timeout)
                used = cpu_used(before, cpu_seconds(roots))
                steps = cpu_used(steps0, service_cpu(server.url))
            finally:
                server.stop()
            floor_s = min(floor_s, floor_seconds(files))
            label = (f"service, {procs} worker processes" if procs else "service, in-process threaded worker")
            print_figures(label, out, args.loops, args.samples, floor_s)
            print_cpu(used, steps, args.loops * args.samples / 86400.0)
            print(f"[{load()}]", flush=True)
            ok = ok and out["pending"] == 0 and "None" not in out["verdicts"]
        return 0 if ok else 1
    finally:
        shutil.rmtree(work, ignore_errors=True)


if __name__ == "__main__":
    sys.exit(main())
