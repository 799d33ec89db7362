"""Closed-loop simulation speed and compensation-advice time (issue 2 item 5, issue 5).

Prints:
- the compiled closed loop (thesis loop, PI, valve model) for 1000 (S, J) candidates x
  20,000 samples in one kernel call, on one core, per valve model;
- the same with 1000 compensator rows (knocker grid) on one valve;
- ``engine.advise.advise`` per loop (all scenarios in one kernel call);
- the thesis chapter 5 figures: OP/PV variance without and with each compensator on
  S = 10, J = 7 and S = 12, J = 5 (thesis Table 5.1 style).

Usage: ``.venv/bin/python bench/bench_simulate.py``
"""

from __future__ import annotations

import os

# one core: numba kernels here are serial, and BLAS must not spread either
os.environ.setdefault("OMP_NUM_THREADS", "1")
os.environ.setdefault("NUMBA_NUM_THREADS", "1")

import time  # noqa: E402
from types import SimpleNamespace  # noqa: E402

import numpy as np  # noqa: E402

from engine.advise import advise  # noqa: E402
from engine.compensators import AdaptiveInverse, BacklashInverse, Knocker  # noqa: E402
from engine.simulate import PI, simulate_batch, simulate_loop, thesis_process  # noqa: E402
from engine.valves import Choudhury, Kano  # noqa: E402


def best_of(fn, repeat: int = 3) -> float:  # noqa: ANN001
    fn()  # compile / warm
    times = []
    for _ in range(repeat):
        t0 = time.perf_counter()
        fn()
        times.append(time.perf_counter() - t0)
    return min(times)


def main() -> None:
    try:
        os.sched_setaffinity(0, {min(os.sched_getaffinity(0))})
    except (AttributeError, OSError):
        pass
    p, c = thesis_process(), PI(0.15, 1.0, 1.0)
    k, n = 1000, 20_000
    rng = np.random.default_rng(0)
    S = rng.uniform(0.5, 12.0, k)
    J = rng.uniform(0.0, 1.2, k) * S
    for name, model in (("choudhury", Choudhury), ("kano", Kano)):
        v = model(S, J)
        t = best_of(lambda v=v: simulate_batch(p, c, v, n, noise_var=0.05, rng=1))
        print(f"closed loop, {k} ({name}) valve candidates x {n} samples, one core: {t:.3f} s "
              f"({t / (k * n) * 1e9:.1f} ns per sample)")
    a = np.linspace(0.5, 8.0, 1000)
    t = best_of(lambda: simulate_batch(p, c, Kano(10.0, 7.0), n, compensators=Knocker(a, 1.0, 3.0),
                                       noise_var=0.05, rng=1))
    print(f"closed loop, {k} knocker settings x {n} samples, one core: {t:.3f} s")

    times = []
    for S0, J0 in ((10.0, 7.0), (12.0, 5.0), (6.0, 4.0), (4.0, 2.0)):
        sim = simulate_loop(p, c, Kano(S0, J0), 3000, noise_var=0.05, rng=2)
        fit = SimpleNamespace(S=S0, J=J0, num=p.num, den=p.den, delay=p.delay, ts=p.ts)
        times.append(best_of(lambda sim=sim, fit=fit: advise(sim.to_loop(), fit), repeat=5))
    print(f"advise per loop (controller identification, {len(times)} loops, ~80 scenarios in one kernel "
          f"call each): median {np.median(times) * 1e3:.1f} ms, max {max(times) * 1e3:.1f} ms")

    print("\nthesis chapter 5 on the thesis loop (Kano valve, noise var 0.05, samples 1000-4000):")
    print(f"  {'S':>4} {'J':>4}  {'compensator':<22} {'var OP':>8} {'var PV':>8} {'var MV':>8} {'IAE':>9}")
    for S0, J0 in ((10.0, 7.0), (12.0, 5.0)):
        comps = [None, BacklashInverse.from_S(S0), Knocker(2.0, 1.0, 2.0), AdaptiveInverse(),
                 AdaptiveInverse("rls")]
        names = ["none", "backlash inverse S/2", "knocker 2 %, h, 2h", "adaptive NLMS", "adaptive RLS"]
        r = simulate_batch(p, c, Kano(S0, J0), 4000, compensators=comps, noise_var=0.05, skip=1000, rng=1)
        for i, nm in enumerate(names):
            print(f"  {S0:4g} {J0:4g}  {nm:<22} {r.var_op[i]:8.2f} {r.var_pv[i]:8.2f} {r.var_mv[i]:8.2f} "
                  f"{r.iae[i]:9.0f}")
        print(f"  -> inverse cuts var OP {r.var_op[0] / r.var_op[1]:.1f}x; default knocker "
              f"{r.var_op[0] / r.var_op[2]:.1f}x")


if __name__ == "__main__":
    main()
