"""Wall time and memory of the whole report per 20,000-sample loop on one core.

Target: <= 0.25 s per loop (issue 3). Prints the total (best and median of
repeats, after a warm-up that compiles the numba kernels) and each part's share.
Run: ``.venv/bin/python bench/bench_pipeline.py [--n 20000] [--repeats 5] [--cpu]``
(``--cpu``: CPU seconds of this process, time.process_time, instead of wall: on a
shared, loaded machine the wall figures measure the other work).
"""

from __future__ import annotations

import argparse
import dataclasses
import importlib
import os
import pathlib
import sys
import time
import tracemalloc

os.environ.setdefault("NUMBA_NUM_THREADS", "1")
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
os.environ.setdefault("MKL_NUM_THREADS", "1")

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

import numpy as np  # noqa: E402

from app.report import report_from_diagnosis  # noqa: E402
from engine.simulate import PI, Sinusoid, fopdt, integrating, simulate_loop, thesis_process  # noqa: E402
from engine.types import Loop  # noqa: E402
from engine.valves import Choudhury, Kano, Linear  # noqa: E402

# engine/__init__ re-exports the function ``diagnose``, which shadows the
# submodule's attribute name: fetch the module itself.
dg = importlib.import_module("engine.diagnose")

#: The clock of every figure (main() swaps in time.process_time for ``--cpu``).
clock = time.perf_counter


def loops(n: int) -> list[tuple[str, Loop]]:
    out = []
    s = simulate_loop(thesis_process(), PI(0.15, 1.0), Choudhury(6.0, 4.0), n, noise_var=0.05, rng=0)
    out.append(("thesis stiction, MV", s.to_loop(name="a")))
    s = simulate_loop(fopdt(1.0, 20.0, 5.0), PI(1.0, 20.0), Kano(4.0, 2.0), n, noise_var=0.01, rng=1)
    out.append(("fopdt stiction, no MV", s.to_loop(name="b", with_mv=False)))
    s = simulate_loop(fopdt(1.0, 20.0, 5.0), PI(1.0, 20.0), Linear(), n, noise_var=0.1, rng=2)
    out.append(("fopdt healthy, no MV", s.to_loop(name="c", with_mv=False)))
    # an oscillating healthy loop runs the identification and the model check too
    s = simulate_loop(fopdt(1.0, 20.0, 5.0), PI(1.0, 20.0), Linear(), n, noise_var=0.01,
                      disturbances=(Sinusoid(2.0, 200.0),), rng=3)
    out.append(("fopdt external sinusoid", s.to_loop(name="d", with_mv=False)))
    # a level loop runs the integrating-process tests (PV's shape, its held slope)
    s = simulate_loop(integrating(0.02, 3.0), PI(1.0, 50.0), Kano(6.0, 2.0), n, noise_var=0.01, rng=4)
    out.append(("level stiction, no MV", dataclasses.replace(s.to_loop(name="e", with_mv=False), loop_type="level")))
    return out


def timed_parts(loop: Loop) -> dict[str, float]:
    """Per-part wall time: wraps the part functions diagnose looks up."""
    times: dict[str, float] = {}
    orig = dg._run

    def run(failures, part, fn, *a, **k):
        t0 = clock()
        try:
            return orig(failures, part, fn, *a, **k)
        finally:
            times[part] = times.get(part, 0.0) + clock() - t0

    dg._run = run
    try:
        t0 = clock()
        d = dg.diagnose(loop)
        t1 = clock()
        report_from_diagnosis(d)
        times["report"] = clock() - t1
        times["total"] = clock() - t0
    finally:
        dg._run = orig
    return times


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--n", type=int, default=20000)
    ap.add_argument("--repeats", type=int, default=5)
    ap.add_argument("--cpu", action="store_true", help="CPU time of this process instead of wall time")
    args = ap.parse_args()
    global clock
    if args.cpu:
        clock = time.process_time
    cases = loops(args.n)
    for _, loop in cases:  # warm-up: numba compilation and caches
        report_from_diagnosis(dg.diagnose(loop))
    print(f"whole report per {args.n}-sample loop, one core (target <= 0.25 s), "
          f"{'CPU' if args.cpu else 'wall'} time [load average {' '.join(f'{x:.2f}' for x in os.getloadavg())}]")
    for name, loop in cases:
        totals = []
        for _ in range(args.repeats):
            t0 = clock()
            report_from_diagnosis(dg.diagnose(loop))
            totals.append(clock() - t0)
        parts = timed_parts(loop)
        tracemalloc.start()
        report_from_diagnosis(dg.diagnose(loop))
        _, peak = tracemalloc.get_traced_memory()
        tracemalloc.stop()
        share = ", ".join(f"{k} {v * 1000:.0f} ms" for k, v in sorted(parts.items(), key=lambda kv: -kv[1])
                          if k != "total" and v > 0.002)
        print(f"  {name:24s} best {min(totals):.3f} s, median {np.median(totals):.3f} s, "
              f"peak python memory {peak / 2**20:.1f} MiB | {share}")


if __name__ == "__main__":
    main()
