"""Development set for S and J across friction models, processes and record windows (issue 16, item 4).

Closed loops of a PI controller, a sticky valve and one of four process
families -- first order plus dead time, second order plus dead time,
lag-dominant, integrating with a lag -- with Kano (2004), Choudhury (2005) and
He et al. (2007) valves (evaluation.friction's kernels: written apart from
engine.valves, so the engine is not scored on its own valve), noise, and
constant setpoint. Each loop is read from the start-up (the valve at rest, the
loop not yet cycling) or from a window that starts mid-record (the first 300
to 1300 samples dropped). The report's S and J (engine.diagnose) are compared
with the truth: S within 15 %, J within 40 % where J >= 1.

These are development data (own seeds and ranges, not evaluation/ranges.json's).

Run: ``.venv/bin/python bench/dev_friction.py [--n 96] [--seed 70001] [-v]``.
"""

from __future__ import annotations

import argparse
import pathlib
import statistics
import sys
import time
from collections import defaultdict

import numba
import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from engine.diagnose import DiagnoseConfig, diagnose  # noqa: E402
from engine.types import Loop  # noqa: E402
from evaluation.friction import CHOUDHURY, HE, KANO, N_STATE, valve_init, valve_step  # noqa: E402

VALVES = {"kano": KANO, "choudhury": CHOUDHURY, "he": HE}
PROCESSES = ("fopdt", "second_order", "lag_dominant", "integrating")


@numba.njit(cache=True)
def _loop(n, kc, ti, K, a1, a2, delay, integ, code, S, J, x0, sp, noise):
    """Velocity-form PI, valve, dead time, two lags (a2 = 0: one), optional integrator."""
    op = np.empty(n)
    pv = np.empty(n)
    st = np.zeros(N_STATE)
    p = np.zeros(1)
    valve_init(code, p, st, x0)
    buf = np.zeros(delay + 1)
    x1 = 0.0
    x2 = 0.0
    y = 0.0
    u = x0
    e_prev = 0.0
    for k in range(n):
        meas = y + noise[k]
        pv[k] = meas
        e = sp - meas
        u = u + kc * (e - e_prev) + kc / ti * e
        u = min(max(u, 0.0), 100.0)
        e_prev = e
        op[k] = u
        w = valve_step(code, p, S, J, st, u) - x0
        buf[k % (delay + 1)] = w
        wd = buf[(k + 1) % (delay + 1)] if delay > 0 else w
        x1 = a1 * x1 + (1.0 - a1) * wd
        x2 = a2 * x2 + (1.0 - a2) * x1
        if integ:
            y += K * x2
        else:
            y = K * x2
    return op, pv


def draw(rng: np.random.Generator, proc: str, valve: str, window: str) -> dict:
    """One development loop's parameters (own ranges)."""
    K = float(np.exp(rng.uniform(np.log(0.6), np.log(2.5))))
    integ = proc == "integrating"
    if proc == "fopdt":
        tau = float(np.exp(rng.uniform(np.log(5), np.log(50))))
        theta = tau * float(np.exp(rng.uniform(np.log(0.08), np.log(1.5))))
        tau2 = 0.0
    elif proc == "second_order":
        tau = float(np.exp(rng.uniform(np.log(5), np.log(35))))
        tau2 = tau * float(rng.uniform(0.25, 1.0))
        theta = tau * float(np.exp(rng.uniform(np.log(0.08), np.log(0.8))))
    elif proc == "lag_dominant":
        tau = float(np.exp(rng.uniform(np.log(50), np.log(250))))
        theta = tau * float(np.exp(rng.uniform(np.log(0.05), np.log(0.18))))
        tau2 = 0.0
    else:
        tau = float(np.exp(rng.uniform(np.log(0.8), np.log(8))))   # the integrator's lag
        theta = float(np.exp(rng.uniform(np.log(1), np.log(8))))
        tau2 = 0.0
        K = 1.0 / float(np.exp(rng.uniform(np.log(25), np.log(400))))  # 1 / reset time, per %
    delay = max(1, int(round(theta)))
    # SIMC PI (Skogestad 2003), tau_c = r theta with r in [0.7, 2]: a stiff to a soft loop
    tc = float(rng.uniform(0.7, 2.0)) * theta
    if integ:
        kc = 1.0 / (K * (tc + theta + tau))
        ti = 4.0 * (tc + theta + tau)
    else:
        kc = (tau + tau2) / (K * (tc + theta))
        ti = min(tau + tau2, 4.0 * (tc + theta))
    S = float(rng.uniform(2.0, 10.0))
    J = S * float(rng.uniform(0.2, 1.3))
    skip = int(rng.integers(300, 1300)) if window == "mid" else 0
    n = int(rng.integers(3000, 8001))
    return dict(proc=proc, valve=valve, window=window, K=K, tau=tau, tau2=tau2, delay=delay, integ=integ,
                kc=kc, ti=ti, S=S, J=J, skip=skip, n=n, noise=float(np.exp(rng.uniform(np.log(0.02), np.log(0.2)))),
                seed=int(rng.integers(1 << 30)))


def simulate(c: dict) -> Loop:
    rng = np.random.default_rng(c["seed"])
    m = c["n"] + c["skip"]
    a1 = float(np.exp(-1.0 / c["tau"]))
    a2 = float(np.exp(-1.0 / c["tau2"])) if c["tau2"] > 0 else 0.0
    white = rng.standard_normal(m)
    # a setpoint a band's worth of PV away: the loop leaves rest and cycles
    sp = c["S"] * (c["K"] * 50.0 if c["integ"] else c["K"]) * float(rng.choice([-1.0, 1.0]))
    x0 = 50.0 + float(rng.uniform(-10, 10))
    args = (m, c["kc"], c["ti"], c["K"], a1, a2, c["delay"], c["integ"], VALVES[c["valve"]], c["S"], c["J"], x0, sp)
    # noise sd a share of the noise-free loop's PV swing (its std over the record)
    _, pv0 = _loop(*args, np.zeros(m))
    op, pv = _loop(*args, c["noise"] * max(float(np.std(pv0[c["skip"]:])), 1e-9) * white)
    s = c["skip"]
    return Loop(pv=pv[s:], op=op[s:], sp=np.full(m - s, sp), ts=1.0, name="dev")


def main() -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--per-cell", type=int, default=4, help="loops per (process, valve, window)")
    ap.add_argument("--seed", type=int, default=70001)
    ap.add_argument("--only", default="", help="comma-separated process families")
    ap.add_argument("-v", action="store_true")
    a = ap.parse_args()
    rng = np.random.default_rng(a.seed)
    cfg = DiagnoseConfig(compensation=False)
    procs = [p for p in PROCESSES if not a.only or p in a.only.split(",")]
    rows = []
    t0 = time.perf_counter()
    for proc in procs:
        for valve in VALVES:
            for window in ("start", "mid"):
                for _ in range(a.per_cell):
                    c = draw(rng, proc, valve, window)
                    d = diagnose(simulate(c), cfg)
                    eS = (d.S - c["S"]) / c["S"]
                    eJ = (d.J - c["J"]) / c["J"]
                    rows.append((c, d.verdict, float(d.S), float(d.J), eS, eJ, d.S_source))
                    if a.v:
                        print(f"  {proc:12s} {valve:9s} {window:5s} K{c['K']:6.3f} tau{c['tau']:6.1f} "
                              f"d{c['delay']:3d} S{c['S']:5.2f} J{c['J']:5.2f} -> {d.verdict:11s} "
                              f"S {d.S:6.2f} ({100 * eS:+5.0f}%) J {d.J:6.2f} ({100 * eJ:+5.0f}%) {d.S_source}")

    def summary(sel, label):
        s = [r for r in sel if np.isfinite(r[4])]
        s_ok = sum(abs(r[4]) <= 0.15 for r in sel if np.isfinite(r[4]))
        j = [r for r in sel if r[0]["J"] >= 1.0]
        j_ok = sum(np.isfinite(r[5]) and abs(r[5]) <= 0.4 for r in j)
        med = statistics.median(abs(r[4]) for r in s) if s else float("nan")
        print(f"  {label:22s} n={len(sel):3d}  S within 15 %: {s_ok / max(len(sel), 1):.2f}  "
              f"J within 40 % (J>=1): {j_ok / max(len(j), 1):.2f} (n={len(j)})  median |S err| {med:.2f}")

    print(f"\ndev friction set: {len(rows)} loops, seed {a.seed}, {time.perf_counter() - t0:.0f} s")
    summary(rows, "all")
    groups: dict[str, list] = defaultdict(list)
    for r in rows:
        for key in ("valve", "proc", "window"):
            groups[f"{key} {r[0][key]}"].append(r)
    for k in sorted(groups):
        summary(groups[k], k)


if __name__ == "__main__":
    main()
