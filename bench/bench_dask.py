"""Scale-out on Dask (issue 19.4): the service with a separate ``dask scheduler`` and 1, 2, 4 workers.

One ``dask scheduler`` process; for each worker count k, k ``dask worker
--nthreads 1`` processes (their engine imported before the clock starts, as a
long-running cluster's would be), a fresh ``loopscope serve`` pointed at the
scheduler, and the same feed as bench/bench_fleet.py: ``--loops`` loops of
``--samples`` samples uploaded in batches of ``--batch``, timed to the last
verdict. Prints loop-days per minute per worker count and the speed-up over one
worker, side by side in one run. Target: 2 workers >= 1.8x 1 worker.

On a 2-core machine 4 workers cannot beat 2; the figure shows the cost of
oversubscription. Run: ``.venv/bin/python bench/bench_dask.py [--workers 1 2 4] [--loops 24]``.

The scheduler and workers run with the settings the server gives its own cluster
(``app.jobs.OWN_CLUSTER_CONFIG`` as ``DASK_*`` variables; ``--dask-defaults`` runs
distributed's defaults instead). Per worker count the CPU seconds per loop-day of
each process type (server, scheduler, workers) are printed, and from them what a
larger cluster would give: the workers' CPU per loop-day divides over k workers,
the server's and the scheduler's do not (each one process), so k workers analyse at
most ``min(k / W, 1 / S, 1 / D)`` loop-days per second (W, S, D: CPU seconds per
loop-day of the workers together, the server, the scheduler; k cores for the
workers and one each for server and scheduler, the data directory shared, the
database not the bottleneck). The bound is printed for 16 workers.
"""

from __future__ import annotations

import argparse
import os
import pathlib
import secrets
import shutil
import signal
import subprocess
import sys
import tempfile
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from bench.bench_fleet import cpu_seconds, cpu_used, feed, load, service_cpu, settle, write_loops  # noqa: E402
from tests.serverproc import VENV_BIN, Server, free_port  # noqa: E402


def _warm() -> int:
    from app.jobs import _warm_worker  # what the service does for its own workers

    _warm_worker()
    return os.getpid()


def cluster_env(defaults: bool) -> dict[str, str]:
    """The environment of the scheduler and worker processes: the server's own cluster settings
    (app.jobs.OWN_CLUSTER_CONFIG) as DASK_* variables, unless ``defaults``."""
    env = dict(os.environ)
    if not defaults:
        from app.jobs import OWN_CLUSTER_CONFIG

        for key, value in OWN_CLUSTER_CONFIG.items():
            env["DASK_" + key.upper().replace(".", "__").replace("-", "_")] = str(value)
    return env


def start_workers(addr: str, k: int, log: pathlib.Path, env: dict[str, str]) -> list[subprocess.Popen]:
    from distributed import Client

    procs = [subprocess.Popen([str(VENV_BIN / "dask"), "worker", addr, "--nthreads", "1", "--no-dashboard",
                               "--name", f"w{i}"], cwd=ROOT, stdout=open(log, "ab"),  # noqa: SIM115
                              stderr=subprocess.STDOUT, env=env) for i in range(k)]
    with Client(addr, timeout="30s") as c:
        c.wait_for_workers(k, timeout=120)
        c.run(_warm)
    return procs


def stop(procs: list[subprocess.Popen]) -> None:
    for p in procs:
        if p.poll() is None:
            p.send_signal(signal.SIGTERM)
    for p in procs:
        try:
            p.wait(20)
        except subprocess.TimeoutExpired:
            p.kill()
            p.wait(5)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser()
    ap.add_argument("--workers", type=int, nargs="*", default=[1, 2, 4])
    ap.add_argument("--loops", type=int, default=24)
    ap.add_argument("--batch", type=int, default=10)
    ap.add_argument("--samples", type=int, default=86400)
    ap.add_argument("--dask-defaults", action="store_true",
                    help="scheduler and workers with distributed's default settings")
    args = ap.parse_args(argv)
    env = cluster_env(args.dask_defaults)
    work = pathlib.Path(tempfile.mkdtemp(prefix="ls-dask-"))
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    log = work / "dask.log"
    sched = subprocess.Popen([str(VENV_BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                              "--no-dashboard"], cwd=ROOT, stdout=open(log, "ab"),  # noqa: SIM115
                             stderr=subprocess.STDOUT, env=env)
    rates: dict[int, float] = {}
    cpus: dict[int, dict[str, float]] = {}
    try:
        files = write_loops(work / "in", args.loops, args.samples)
        days = args.loops * args.samples / 86400.0
        print(f"Dask: {args.loops} loops x {args.samples} samples ({days:g} loop-days), batches of {args.batch}, "
              f"{os.cpu_count()} cores [{load()}]; cluster settings: "
              f"{'distributed defaults' if args.dask_defaults else 'app.jobs.OWN_CLUSTER_CONFIG'}", flush=True)
        for k in args.workers:
            workers = start_workers(addr, k, log, env)
            token = "bench-" + secrets.token_urlsafe(24)
            srv_dir = work / f"srv{k}"
            srv_dir.mkdir()
            server = Server(srv_dir, f"sqlite:///{srv_dir / 'loopscope.db'}", admin=token,
                            env={"LOOPSCOPE_SCHEDULER": addr})
            try:
                server.start(timeout=120)
                roots = [("server", server.proc.pid), ("scheduler", sched.pid), *(("worker", w.pid) for w in workers)]
                before = settle(roots)
                steps0 = service_cpu(server.url)
                out = feed(server.url, token, files, args.batch, 3600)
                used = cpu_used(before, cpu_seconds(roots))
                steps = cpu_used(steps0, service_cpu(server.url))
            finally:
                server.stop()
                stop(workers)
            per_day = out["total_s"] / days
            rates[k] = 60 / per_day
            cpu = {r: used.get(r, 0.0) / days for r in ("server", "scheduler", "worker")}
            cpus[k] = cpu
            print(f"  {k} worker{'s' if k > 1 else ' '}: last verdict at {out['total_s']:.1f} s, {per_day:.3f} s per "
                  f"loop-day, {rates[k]:.1f} loop-days/min, x{rates[k] / rates[args.workers[0]]:.2f} "
                  f"[{load()}] verdicts {out['verdicts']}", flush=True)
            print("    CPU s per loop-day: " + ", ".join(f"{r} {v:.3f}" for r, v in cpu.items())
                  + "; worker steps: " + ", ".join(f"{s[7:]} {v / days:.3f}" for s, v in steps.items()
                                                   if s.startswith("worker ") and v > 0.0005), flush=True)
            time.sleep(1)
    finally:
        stop([sched])
        shutil.rmtree(work, ignore_errors=True)
    if 1 in rates and 2 in rates:
        print(f"  2 workers / 1 worker = {rates[2] / rates[1]:.2f} (target >= 1.8; wall clock, as loaded as the "
              "machine was)")
    if 1 in cpus:
        # the load-free counterpart from CPU seconds: one worker takes a core and the server and the
        # scheduler share the other; two workers, the server and the scheduler share both cores
        w, rest = cpus[1]["worker"], cpus[1]["server"] + cpus[1]["scheduler"]
        print(f"  on 2 otherwise idle cores these CPU figures predict 2 workers / 1 worker = "
              f"{2 * max(w, rest) / (w + rest):.2f} (1 worker: max(W, S + D); 2 workers: (W + S + D) / 2; "
              f"W {w:.3f}, S + D {rest:.3f} CPU s per loop-day)")
    if cpus:
        k0 = min(cpus)  # the fewest workers: the least contended CPU figures
        w, srv, dsk = cpus[k0]["worker"], cpus[k0]["server"], cpus[k0]["scheduler"]
        bound = min(16 / w if w > 0 else float("inf"), 1 / srv if srv > 0 else float("inf"),
                    1 / dsk if dsk > 0 else float("inf"))
        limit = "the workers" if bound == 16 / w else ("the server" if bound == 1 / srv else "the scheduler")
        print(f"  16 workers (a bound from the {k0}-worker CPU figures, not a measurement): at most {60 * bound:.0f} "
              f"loop-days/min, limited by {limit} (workers {w:.3f}, server {srv:.3f}, scheduler {dsk:.3f} CPU s per "
              "loop-day; 16 cores for the workers, one each for server and scheduler, shared data directory); "
              f"one server (or scheduler) process caps the cluster from about {w / max(srv, dsk, 1e-9):.0f} workers")
    return 0


if __name__ == "__main__":
    sys.exit(main())
