"""Compensation advice on the 14 ISDB loops: predicted only where the loop model reproduces the loop.

Issue 18, "what must show": no compensation prediction whose simulated "none"
variance is off the measured by more than a factor of 2, unless it is
withheld with a reason. Per loop (the full report path, engine.diagnose, as
the service runs it): the verdict, the measured var PV (control error about
its mean, engine.advise.CycleStats), the loop model's var PV without
compensation, their ratio, the measured and simulated period, and whether
the prediction is given or withheld and why. A loop without a stiction
verdict gets no advice at all (nothing to compensate). The bench asserts
that every prediction given has its ratio within 2.

For the loops not judged sticky it also runs :func:`engine.advise.advise`
directly with the report's S where there is one (``--all``), to show the
gate on more real loops. These ISDB loops are development data: the
tolerances of AdviceConfig were looked at on them.

Run: ``.venv/bin/python bench/bench_advice.py`` (``--all`` as above).
"""

from __future__ import annotations

import argparse
import math
import pathlib
import sys
import time

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_isdb import isdb_loops  # noqa: E402

from engine.advise import advise  # noqa: E402
from engine.diagnose import diagnose  # noqa: E402


def _f(x: float, spec: str = ".3g") -> str:
    return "-" if x is None or not math.isfinite(x) else format(x, spec)


def main(argv: list[str] | None = None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--all", action="store_true", help="advise on non-sticky loops with an S too")
    args = ap.parse_args(argv)
    print("ISDB loops (development data): measured vs simulated 'none' row, prediction given or withheld")
    print(f"{'loop':8} {'label':12} {'verdict':13} {'var_pv meas':>11} {'var_pv sim':>11} {'ratio':>9} "
          f"{'T meas':>7} {'T sim':>7} {'ctrl':10} {'s':>5}  advice")
    bad = []
    n_pred = n_withheld = 0
    for name, loop, label in isdb_loops():
        t0 = time.perf_counter()
        d = diagnose(loop)
        comp, how = d.compensation, "report"
        if comp is None and args.all and math.isfinite(d.S) and d.S > 0:
            comp, how = advise(loop, None, S=d.S), "direct"
        dt = time.perf_counter() - t0
        if comp is None:
            why = d.failures.get("compensation") or f"no advice (verdict {d.verdict})"
            print(f"{name:8} {label:12} {d.verdict:13} {'':>11} {'':>11} {'':>9} {'':>7} {'':>7} {'':10} "
                  f"{dt:5.1f}  {why}")
            continue
        m, s = comp.measured, comp.simulated
        ratio = s.var_pv / m.var_pv if m.var_pv > 0 else float("inf")
        if comp.withheld is None:
            n_pred += 1
            text = f"predicted ({how})"
            if not 0.5 <= ratio <= 2.0:
                bad.append(name)
        else:
            n_withheld += 1
            text = f"withheld ({how}): {comp.withheld.removeprefix('no prediction: ')}"
        print(f"{name:8} {label:12} {d.verdict:13} {_f(m.var_pv):>11} {_f(s.var_pv):>11} {_f(ratio):>9} "
              f"{_f(m.period, '.0f'):>7} {_f(s.period, '.0f'):>7} {comp.loop_model.controller_source:10} "
              f"{dt:5.1f}  {text}")
    print(f"predicted {n_pred}, withheld {n_withheld}; predictions off by more than 2x in var PV: "
          f"{bad or 'none'}")
    assert not bad, f"predictions given on a model off by more than 2x in var PV: {bad}"
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
