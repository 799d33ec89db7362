"""The model check's detection rate against effect size, per cause (issue 16 deliverable 1).

TEST figure: loops of the frozen test family's class h (evaluation/, ranges.json:
one hidden effect on a sticky Kano, Choudhury or He valve, FOPDT / second-order /
lag-dominant or integrating processes, SIMC tunings, three noise levels, with and
without setpoint steps), on seeds the headline figure (bench/bench_family.py,
offset 0) does not use. Every loop runs through the whole pipeline
(engine.diagnose, as bench_family); a hidden cause is named when it is the top
finding with test-part gain > 0.05, a control when it gets no finding. Prints,
per cause, the rate in each of five equal bins of the frozen size range (Wilson
95 % intervals) and the smallest bin from which every bin is named in >= 90 %.
Nothing is chosen on these figures.

Run: ``.venv/bin/python bench/bench_model_check_sizes.py [--per-class N] [--seed-offset K]``
(defaults 140 loops, offset 100000).
"""

from __future__ import annotations

import argparse
import pathlib
import sys
from collections import defaultdict

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_family import Row, _fmt, _mc_right, _run  # noqa: E402

from evaluation.family import family, ranges  # noqa: E402
from evaluation.stats import rate  # noqa: E402

N_BINS = 5
#: The effect size each cause's truth carries (evaluation.family._gen_model_check) and its range key.
SIZE_KEYS = dict(quantization="q_over_sd", historian_compression="E_over_range", slip_jump="J_over_S",
                 external_disturbance="amp_ratio", valve_nonlinearity="curvature", stiction_drift="drift")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--per-class", type=int, default=140)
    ap.add_argument("--seed-offset", type=int, default=100_000)
    a = ap.parse_args(argv)
    spec = ranges()["classes"]["h_model_check"]["causes"]
    rows: list[Row] = []
    for c in family(["h_model_check"], a.per_class, a.seed_offset):
        tr = c.truth
        row = Row(group=c.cls, label=tr["label"], valve=tr["valve"], process=tr["process"],
                  effect=tr["effect"], size=float(tr["size"]), extra=dict(name=c.name, n=c.loop.n))
        rows.append(_run(c.loop, row))
    rows = [r for r in rows if r.verdict != "error"]
    print(f"TEST (evaluation/ class h, {len(rows)} loops, seed offset {a.seed_offset}): hidden cause the "
          "top finding with test gain > 0.05; controls without a finding")
    by = defaultdict(list)
    for r in rows:
        by[r.effect].append(r)
    for cause in spec:
        rs = by.get(cause, [])
        print(f"\n{cause}: {_fmt(rate(sum(map(_mc_right, rs)), len(rs)))}")
        key = SIZE_KEYS.get(cause)
        if key is None or key not in spec[cause]:
            continue
        lo, hi = spec[cause][key]
        edges = np.linspace(lo, hi, N_BINS + 1)
        rates = []
        for i in range(N_BINS):
            b = [r for r in rs if edges[i] <= r.size < edges[i + 1] or (i == N_BINS - 1 and r.size == hi)]
            k = sum(map(_mc_right, b))
            rates.append(k / len(b) if b else float("nan"))
            print(f"  {key} {edges[i]:6.3f}-{edges[i + 1]:6.3f}  {_fmt(rate(k, len(b)))}")
        ok = [i for i in range(N_BINS) if all(np.isfinite(x) and x >= 0.9 for x in rates[i:])]
        print(f"  smallest size named in >= 90 % (every bin from it on): "
              f"{f'{edges[ok[0]]:.3g}' if ok else 'none'}")
    fails = [r for r in rows if r.error]
    if fails:
        print(f"\n{len(fails)} loops raised: {fails[0].error}")


if __name__ == "__main__":
    main()
