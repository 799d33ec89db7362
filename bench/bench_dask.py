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

from bench.bench_fleet import feed, load, write_loops  # noqa: E402
from tests.serverproc import VENV_BIN, Server, free_port  # noqa: E402


def _warm() -> int:
    from app.jobs import _warm_worker  # what the service does for its own workers

    _warm_worker()
    return os.getpid()


def start_workers(addr: str, k: int, log: pathlib.Path) -> list[subprocess.Popen]:
    from distributed import Client

    procs = [subprocess.Popen([str(VENV_BIN / "dask"), "worker", addr, "--nthreads", "1", "--no-dashboard",
                               "--name", f"w{i}"], cwd=ROOT, stdout=open(log, "ab"),  # noqa: SIM115
                              stderr=subprocess.STDOUT) for i in range(k)]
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
    args = ap.parse_args(argv)
    work = pathlib.Path(tempfile.mkdtemp(prefix="ls-dask-"))
    port = free_port()
    addr = f"tcp://127.0.0.1:{port}"
    log = work / "dask.log"
    sched = subprocess.Popen([str(VENV_BIN / "dask"), "scheduler", "--host", "127.0.0.1", "--port", str(port),
                              "--no-dashboard"], cwd=ROOT, stdout=open(log, "ab"),  # noqa: SIM115
                             stderr=subprocess.STDOUT)
    rates: dict[int, float] = {}
    try:
        files = write_loops(work / "in", args.loops, args.samples)
        days = args.loops * args.samples / 86400.0
        print(f"Dask: {args.loops} loops x {args.samples} samples ({days:g} loop-days), batches of {args.batch}, "
              f"{os.cpu_count()} cores [{load()}]", flush=True)
        for k in args.workers:
            workers = start_workers(addr, k, log)
            token = "bench-" + secrets.token_urlsafe(24)
            srv_dir = work / f"srv{k}"
            srv_dir.mkdir()
            server = Server(srv_dir, f"sqlite:///{srv_dir / 'loopscope.db'}", admin=token,
                            env={"LOOPSCOPE_SCHEDULER": addr})
            try:
                server.start(timeout=120)
                out = feed(server.url, token, files, args.batch, 3600)
            finally:
                server.stop()
                stop(workers)
            per_day = out["total_s"] / days
            rates[k] = 60 / per_day
            print(f"  {k} worker{'s' if k > 1 else ' '}: last verdict at {out['total_s']:.1f} s, {per_day:.3f} s per "
                  f"loop-day, {rates[k]:.1f} loop-days/min, x{rates[k] / rates[args.workers[0]]:.2f} "
                  f"[{load()}] verdicts {out['verdicts']}", flush=True)
            time.sleep(1)
    finally:
        stop([sched])
        shutil.rmtree(work, ignore_errors=True)
    if 1 in rates and 2 in rates:
        print(f"  2 workers / 1 worker = {rates[2] / rates[1]:.2f} (target >= 1.8)")
    return 0


if __name__ == "__main__":
    sys.exit(main())
