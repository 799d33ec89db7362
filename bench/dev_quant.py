"""Where S and J go wrong, on development data (issue 16 deliverable 4, step 1).

Each sticky development loop -- bench/dev_family.py's sticky classes (the test
family's generators on shifted ranges, seeds < 1,000,000) and
bench/dev_friction.py's Kano / Choudhury / He loops read from the start-up or
mid-record -- is diagnosed once and the report's S and J set beside the truth,
with what may explain the error: the valve model, the process family, whether
MV was given, whether the loop oscillates, the S and J sources the report
used, the whole-record ellipse's S and the seed the identification started
from. These are development data only; the test family is not read here.

Run: ``.venv/bin/python bench/dev_quant.py [--per-class 8] [--friction-per-cell 1] [-v]``;
``--save F`` writes the rows (JSON) for another breakdown without re-running.
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time
from collections import defaultdict

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from engine.diagnose import DiagnoseConfig, diagnose  # noqa: E402

STICKY_CLASSES = ("a_limit_cycle", "b_sp_steps_no_cycle", "c_drift", "e_onoff_load")


#: The identification's own S and J (whether or not the report kept them): the
#: last fit engine.diagnose ran, recorded by a wrapper around its import.
_LAST_FIT: list = []


def _record_fits() -> None:
    dg = sys.modules["engine.diagnose"]  # the package re-exports the function under the module's name

    inner = dg.identify_hammerstein

    def wrapped(*args, **kw):
        fit = inner(*args, **kw)
        _LAST_FIT.append((fit, kw.get("S0")))
        return fit

    dg.identify_hammerstein = wrapped


def _row(loop, truth: dict, cfg: DiagnoseConfig) -> dict:
    _LAST_FIT.clear()
    t0 = time.process_time()
    d = diagnose(loop, cfg)
    cpu = time.process_time() - t0
    hf, S0 = _LAST_FIT[0] if _LAST_FIT else (None, None)
    q = d.quantification
    osc = d.oscillation
    return dict(truth, verdict=d.verdict, S=float(d.S), J=float(d.J), S_source=d.S_source, J_source=d.J_source,
                S_ellipse=float(q.S) if q is not None else math.nan,
                oscillating=bool(osc is not None and osc.detected), with_mv=loop.mv is not None, cpu=cpu,
                S_id=float(hf.S) if hf is not None else math.nan,
                S_seed=float(S0) if S0 is not None else math.nan, J_id=float(hf.J) if hf is not None else math.nan)


def family_rows(per_class: int, cfg: DiagnoseConfig) -> list[dict]:
    from dev_family import DEV_CLASSES, DEV_SEED0, dev_ranges, generate_dev

    R = dev_ranges()
    rows = []
    for k, cls in enumerate(DEV_CLASSES):
        if cls not in STICKY_CLASSES:
            continue
        for i in range(per_class):
            case = generate_dev(cls, DEV_SEED0 + 10_000 * k + i, R)
            tr = case.truth
            if tr["label"] != "sticky" or not (np.isfinite(tr["S"]) and tr["S"] > 0):
                continue
            rows.append(_row(case.loop, dict(set="dev_family", name=case.name, valve=tr["valve"],
                                             process=tr["process"], window="after_warmup",
                                             S_true=float(tr["S"]), J_true=float(tr["J"])), cfg))
    return rows


def friction_rows(per_cell: int, seed: int, cfg: DiagnoseConfig) -> list[dict]:
    from dev_friction import PROCESSES, VALVES, draw, simulate

    rng = np.random.default_rng(seed)
    rows = []
    for proc in PROCESSES:
        for valve in VALVES:
            for window in ("start", "mid"):
                for i in range(per_cell):
                    c = draw(rng, proc, valve, window)
                    rows.append(_row(simulate(c), dict(set="dev_friction", name=f"{proc}/{valve}/{window}/{i}",
                                                       valve=valve, process=proc, window=window,
                                                       S_true=c["S"], J_true=c["J"]), cfg))
    return rows


def _err(r: dict, key: str) -> float:
    t = r[f"{key}_true"]
    return (r[key] - t) / t if np.isfinite(r[key]) and t > 0 else math.nan


def summary(rows: list[dict], label: str) -> str:
    eS = np.array([_err(r, "S") for r in rows])
    s_ok = int(np.sum(np.abs(eS[np.isfinite(eS)]) <= 0.15))
    jr = [r for r in rows if r["J_true"] >= 1.0]
    eJ = np.array([_err(r, "J") for r in jr])
    j_ok = int(np.sum(np.abs(eJ[np.isfinite(eJ)]) <= 0.4))
    fin = eS[np.isfinite(eS)]
    med = float(np.median(fin)) if fin.size else math.nan
    lo = int(np.sum(fin < -0.15))
    hi = int(np.sum(fin > 0.15))
    nos = int(np.sum(~np.isfinite(eS)))
    return (f"  {label:34s} n={len(rows):3d} S ok {s_ok:3d} ({s_ok / max(len(rows), 1):.2f}) low {lo:3d} high {hi:3d} "
            f"none {nos:3d} median err {med:+.2f} | J ok {j_ok:3d}/{len(jr):3d} ({j_ok / max(len(jr), 1):.2f})")


def report(rows: list[dict]) -> None:
    print(summary(rows, "all"))
    for key in ("set", "valve", "process", "window", "with_mv", "oscillating", "S_source", "J_source", "verdict"):
        groups: dict[str, list[dict]] = defaultdict(list)
        for r in rows:
            groups[f"{key}={r[key]}"].append(r)
        for g in sorted(groups):
            print(summary(groups[g], g))
    eE = np.array([_err(dict(r, S=r["S_ellipse"]), "S") for r in rows])
    fin = eE[np.isfinite(eE)]
    eI = np.array([_err(dict(r, S=r.get("S_id", math.nan)), "S") for r in rows])
    fin_i = eI[np.isfinite(eI)]
    if fin_i.size:
        print(f"  the identification's own S: within 15 % {int(np.sum(np.abs(fin_i) <= 0.15))} of {len(rows)}"
              f" ({fin_i.size} identified), median err {np.median(fin_i):+.2f}")
    print(f"  whole-record ellipse S (the report's quantification): within 15 % {int(np.sum(np.abs(fin) <= 0.15))}"
          f" of {len(rows)}, median err {np.median(fin):+.2f}" if fin.size else "  no ellipse")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-class", type=int, default=8)
    ap.add_argument("--friction-per-cell", type=int, default=1)
    ap.add_argument("--friction-seed", type=int, default=70001)
    ap.add_argument("--load", help="read the rows saved by --save instead of diagnosing")
    ap.add_argument("--save")
    ap.add_argument("-v", action="store_true")
    a = ap.parse_args(argv)
    cfg = DiagnoseConfig(compensation=False)
    _record_fits()
    if a.load:
        rows = json.loads(pathlib.Path(a.load).read_text())
    else:
        t0 = time.process_time()
        rows = family_rows(a.per_class, cfg) + friction_rows(a.friction_per_cell, a.friction_seed, cfg)
        print(f"{len(rows)} sticky development loops, {time.process_time() - t0:.0f} s CPU")
    if a.save:
        pathlib.Path(a.save).write_text(json.dumps(rows))
    if a.v:
        for r in rows:
            print(f"  {r['name']:34s} {r['valve']:9s} {r['process']:12s} mv{int(r['with_mv'])} osc{int(r['oscillating'])} "
                  f"S {r['S_true']:5.2f} -> {r['S']:6.2f} ({100 * _err(r, 'S'):+5.0f}%) ell {r['S_ellipse']:6.2f} "
                  f"J {r['J_true']:5.2f} -> {r['J']:6.2f} id S {r.get('S_id', math.nan):6.2f} J {r.get('J_id', math.nan):6.2f} "
                  f"{r['S_source']:15s} {r['J_source']:14s} {r['verdict']}")
    report(rows)


if __name__ == "__main__":
    main()
