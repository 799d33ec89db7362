"""Fit the calibration of P(stiction) (engine.probability.STICTION_MODEL) on development data.

Development data only (never the test family of evaluation/): the simulated suites and the
ISDB loops of bench/bench_isdb.py, and the development family of bench/dev_family.py (evaluation's
generator functions on shifted ranges, seeds below 1,000,000). Each loop is diagnosed once and
its evidence table kept (``--collect``, cached as JSON); the fit (``--fit``) is an L2-penalised
logistic regression of the label (sticky 1, healthy 0; stuck valves and unlabelled loops left
out) on the features of :func:`engine.probability.features`: one indicator per test and vote
(its log-likelihood ratio is the coefficient), whether the loop oscillates or swings slowly.

Prints the coefficients as the Python literal of the constant, a reliability table (observed
sticky share per probability bin) and the verdict figures at the chosen p_lo / p_hi.

Run: ``.venv/bin/python bench/calibrate_probability.py --collect --fit --per-class 24 --class-weights``; ``--only F1,F2`` fits
those features' coefficients alone with the rest of the calibrated model held fixed (a new row's
weight without refitting the others).
(``--per-class N`` development-family loops a class, default 12; ``--cache FILE``).
"""

from __future__ import annotations

import argparse
import json
import math
import pathlib
import sys
import time

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from bench_isdb import SUITES  # noqa: E402
from dev_family import DEV_CLASSES, DEV_SEED0, dev_family, dev_ranges, generate_dev  # noqa: E402

from engine.diagnose import diagnose  # noqa: E402
from engine.probability import FEATURES, features  # noqa: E402

CACHE = pathlib.Path("/tmp/loopscope_calibration.json")
#: The label of a development loop: 1 sticky, 0 healthy, None (stuck valve, unknown) left out.
LABEL = {"stiction": 1, "sticky": 1, "no_stiction": 0, "healthy": 0}


def _record(group: str, name: str, loop, label: str) -> dict:
    d = diagnose(loop)
    osc = d.oscillation
    return {"group": group, "name": name, "label": LABEL.get(label),
            "oscillating": bool(osc is not None and osc.detected),
            "swing": bool(osc is not None and not osc.detected and math.isfinite(osc.swing_period_samples)),
            "pv_frozen": bool(d.stickslip is not None and d.stickslip.pv_frozen),
            "rows": [[e.test, e.says, e.value if math.isfinite(e.value) else None,
                      "op-mv" in e.reason] for e in d.evidence],
            "verdict": d.verdict}


def dev_model_check(per_class: int) -> list[tuple[str, object, str]]:
    """``per_class`` development loops of the test family's class h (one hidden effect on a
    sticky valve, or none), on the development ranges and seeds of their own (``DEV_SEED0 +
    10_000 * len(DEV_CLASSES) + i``, below the test family's): the family the probability is
    judged on is 44 % class h (its default_count), which bench/dev_family.py's classes do not
    hold, so without it the fitted prior of a quiet loop is that of the other classes."""
    R = dev_ranges()
    seed0 = DEV_SEED0 + 10_000 * len(DEV_CLASSES)
    out = []
    for i in range(per_class):
        case = generate_dev("h_model_check", seed0 + i, R)
        out.append((f"dev/{case.name}", case.loop, case.truth["label"]))
    return out


def collect(per_class: int, cache: pathlib.Path, only: list[str] | None = None,
            dev_classes: tuple[str, ...] = DEV_CLASSES) -> list[dict]:
    out = []
    t0 = time.perf_counter()
    groups = [(s, SUITES[s]) for s in SUITES] + [("dev_family", lambda: dev_family(per_class, dev_classes)),
                                                 ("dev_family_h", lambda: dev_model_check(per_class))]
    groups = [g for g in groups if only is None or g[0] in only]
    for group, make in groups:
        for name, loop, label in make():
            out.append(_record(group, name, loop, label))
        print(f"collected {group}: {sum(r['group'] == group for r in out)} loops "
              f"({time.perf_counter() - t0:.0f} s)", file=sys.stderr)
        cache.write_text(json.dumps(out))
    return out


def class_weights(recs: list[dict], per_class_weight: bool) -> np.ndarray:
    """A weight per record: 1, or with ``per_class_weight`` each development-family loop
    weighted by its class's share of the family the tool is judged on (the classes'
    ``default_count`` in evaluation/ranges.json: the family's design, not a figure measured
    on it), so the fitted prior matches that mix of loops; the development-only class bh
    (healthy twins of class b) takes class b's weight, the suites weight 1."""
    if not per_class_weight:
        return np.ones(len(recs))
    from evaluation import family as fam

    counts = {k: float(v.get("default_count", 0)) for k, v in fam.ranges()["classes"].items()}
    counts["bh_sp_steps_healthy"] = counts["b_sp_steps_no_cycle"]
    dev = [r for r in recs if r["group"].startswith("dev_family")]
    per = {}
    for r in dev:
        cls = r["name"].split("/")[1]
        per[cls] = per.get(cls, 0) + 1
    mean_count = float(np.mean([counts[c] for c in per])) if per else 1.0
    return np.array([counts[r["name"].split("/")[1]] / mean_count * (len(dev) / len(per)) / per[r["name"].split("/")[1]]
                     if r["group"].startswith("dev_family") else 1.0 for r in recs])


def _design(recs: list[dict]) -> tuple[np.ndarray, np.ndarray]:
    from engine.evidence import Evidence

    X, y = [], []
    for r in recs:
        if r["label"] is None or r["pv_frozen"]:
            continue
        ev = tuple(Evidence(t, math.nan if v is None else v, 0.0, s, 1.0, "op-mv" if mv else "")
                   for t, s, v, mv in r["rows"])
        f = features(ev, oscillating=r["oscillating"], swing=r["swing"])
        X.append([f[k] for k in FEATURES])
        y.append(r["label"])
    return np.asarray(X, float), np.asarray(y, float)


def fit_logistic(X: np.ndarray, y: np.ndarray, l2: float, sw: np.ndarray | None = None,
                 signs: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """The penalised (sample-weighted) logistic fit, each coefficient on its side: with
    ``signs`` (+1 a vote for stiction, -1 a vote against, 0 free) a coefficient fitted
    on the wrong side is held at 0 and the rest refitted, until none is (an active set:
    a test saying "no stiction" cannot raise P(stiction), one saying "stiction" cannot
    lower it; where the data would have it so the vote carries no evidence of its own)."""
    signs = np.zeros(X.shape[1]) if signs is None else signs
    free = np.ones(X.shape[1], bool)
    while True:
        b0, w_free = _fit_logistic(X[:, free], y, l2, sw)
        w = np.zeros(X.shape[1])
        w[free] = w_free
        wrong = free & (signs * w < 0)
        if not wrong.any():
            return b0, w
        free &= ~wrong


def _fit_logistic(X: np.ndarray, y: np.ndarray, l2: float, sw: np.ndarray | None = None) -> tuple[float, np.ndarray]:
    """Newton (IRLS) for the penalised (sample-weighted) log-likelihood; the intercept is not penalised."""
    A = np.column_stack([np.ones(len(X)), X])
    sw = np.ones(len(X)) if sw is None else sw
    w = np.zeros(A.shape[1])
    pen = np.full(A.shape[1], l2)
    pen[0] = 0.0
    for _ in range(100):
        p = 1.0 / (1.0 + np.exp(-A @ w))
        g = A.T @ (sw * (y - p)) - pen * w
        H = (A * (sw * p * (1 - p))[:, None]).T @ A + np.diag(pen)
        step = np.linalg.solve(H, g)
        w += step
        if np.max(np.abs(step)) < 1e-8:
            break
    return float(w[0]), w[1:]


def fit_new(X: np.ndarray, y: np.ndarray, offset: np.ndarray, l2: float) -> np.ndarray:
    """Newton for the coefficients of new features only, the calibrated model's logit held fixed
    as the offset (a row added to the evidence table, its weight fitted without refitting the rest)."""
    w = np.zeros(X.shape[1])
    for _ in range(100):
        p = 1.0 / (1.0 + np.exp(-(offset + X @ w)))
        g = X.T @ (y - p) - l2 * w
        H = (X * (p * (1 - p))[:, None]).T @ X + l2 * np.eye(X.shape[1])
        step = np.linalg.solve(H, g)
        w += step
        if np.max(np.abs(step)) < 1e-8:
            break
    return w


def rescale(X: np.ndarray, y: np.ndarray, sw: np.ndarray) -> tuple[float, float]:
    """Platt (1999) scaling of the calibrated model's logit: ``logit P' = a z + b`` with ``z``
    :data:`engine.probability.STICTION_MODEL`'s logit, fitted (sample-weighted, unpenalised) on
    the development loops. A monotone map: it keeps every loop's rank and, with ``p_lo`` and
    ``p_hi`` mapped the same way, every verdict, and moves only the probability shown."""
    from engine.probability import STICTION_MODEL as M

    z = M.intercept + X @ np.array([M.coef.get(k, 0.0) for k in FEATURES])
    b, w = _fit_logistic(z[:, None], y, 0.0, sw)
    return float(w[0]), float(b)


def reliability(p: np.ndarray, y: np.ndarray, what: str = "development") -> None:
    print(f"\nreliability ({what}): bin, loops, mean P, observed sticky share")
    for a, b in ((0, .2), (.2, .4), (.4, .6), (.6, .8), (.8, 1.0001)):
        s = (p >= a) & (p < b)
        if s.any():
            print(f"  [{a:.1f}, {min(b, 1):.1f})  {int(s.sum()):4d}  {p[s].mean():.3f}  {y[s].mean():.3f}")


def verdict_figures(p: np.ndarray, y: np.ndarray, p_lo: float, p_hi: float) -> None:
    st, no = p >= p_hi, p <= p_lo
    pos, neg = y == 1, y == 0
    tpr, tnr = float((st & pos).sum() / max(pos.sum(), 1)), float((no & neg).sum() / max(neg.sum(), 1))
    inc = float((~st & ~no).mean())
    print(f"\np_lo {p_lo}, p_hi {p_hi}: sticky found {tpr:.3f}, healthy cleared {tnr:.3f}, "
          f"balanced accuracy {(tpr + tnr) / 2:.3f}, inconclusive {inc:.3f}, "
          f"false alarms {int((st & neg).sum())} of {int(neg.sum())}, missed {int((no & pos).sum())}")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--collect", action="store_true")
    ap.add_argument("--fit", action="store_true")
    ap.add_argument("--per-class", type=int, default=12)
    ap.add_argument("--cache", type=pathlib.Path, action="append",
                    help=f"cache file(s) (default {CACHE}); --collect writes the first")
    ap.add_argument("--groups", help="comma-separated suites (and dev_family) to collect; default all")
    ap.add_argument("--dev-classes", default=",".join(DEV_CLASSES), help="development-family classes collected")
    ap.add_argument("--l2", type=float, default=1.0)
    ap.add_argument("--p-lo", type=float, default=0.35)
    ap.add_argument("--p-hi", type=float, default=0.65)
    ap.add_argument("--class-weights", action="store_true",
                    help="weight the development-family loops by their class's share of the judged family")
    ap.add_argument("--fit-groups", help="comma-separated groups the fit reads (e.g. dev_family,dev_family_h); "
                    "default every collected loop")
    ap.add_argument("--rescale", action="store_true",
                    help="fit only a Platt scaling (a, b) of the calibrated model's logit (verdicts kept: "
                    "p_lo and p_hi mapped the same way)")
    ap.add_argument("--only", help="comma-separated features to fit alone, the calibrated model "
                    "(engine.probability.STICTION_MODEL) held fixed for the rest")
    args = ap.parse_args(argv)
    caches = args.cache or [CACHE]
    only = args.groups.split(",") if args.groups else None
    recs = (collect(args.per_class, caches[0], only, tuple(args.dev_classes.split(","))) if args.collect else
            list({r["name"]: r for c in caches for r in json.loads(c.read_text())}.values()))
    if not args.fit:
        return
    keep = [r for r in recs if r["label"] is not None and not r["pv_frozen"]]
    if args.fit_groups:
        keep = [r for r in keep if r["group"] in args.fit_groups.split(",")]
    X, y = _design(keep)
    sw = class_weights(keep, args.class_weights)
    if args.rescale:
        from engine.probability import STICTION_MODEL as M

        a, b = rescale(X, y, sw)
        lg = lambda q: math.log(q / (1.0 - q))  # noqa: E731
        p_lo, p_hi = (1.0 / (1.0 + math.exp(-(a * lg(q) + b))) for q in (M.p_lo, M.p_hi))
        print(f"{len(y)} development loops ({int(y.sum())} sticky), Platt scaling a {a:.4f}, b {b:.4f}; "
              f"p_lo {M.p_lo} -> {p_lo:.3f}, p_hi {M.p_hi} -> {p_hi:.3f}")
        print(f"intercept={a * M.intercept + b:.3f},")
        print("coef={" + ", ".join(f'"{k}": {a * v:.3f}' for k, v in M.coef.items()) + "}")
        z = M.intercept + X @ np.array([M.coef.get(k, 0.0) for k in FEATURES])
        p = 1.0 / (1.0 + np.exp(-(a * z + b)))
        reliability(p, y)
        verdict_figures(p, y, p_lo, p_hi)
        return
    if args.only:
        from engine.probability import STICTION_MODEL as M

        new = args.only.split(",")
        cols = [FEATURES.index(k) for k in new]
        fixed = np.array([0.0 if k in new else M.coef.get(k, 0.0) for k in FEATURES])
        off = M.intercept + X @ fixed
        w_new = fit_new(X[:, cols], y, off, args.l2)
        print(f"{len(y)} development loops ({int(y.sum())} sticky), L2 {args.l2}; the rest of the model fixed")
        print("coef: " + ", ".join(f'"{k}": {v:.3f} ({int(X[:, c].sum())} loops)'
                                   for k, v, c in zip(new, w_new, cols, strict=True)))
        p = 1.0 / (1.0 + np.exp(-(off + X[:, cols] @ w_new)))
        reliability(p, y)
        verdict_figures(p, y, args.p_lo, args.p_hi)
        return
    signs = np.array([1.0 if k.endswith(":stiction") else -1.0 if k.endswith(":no_stiction") else 0.0
                      for k in FEATURES])
    b0, w = fit_logistic(X, y, args.l2, sw, signs)
    print(f"{len(y)} development loops ({int(y.sum())} sticky, {int((1 - y).sum())} healthy), "
          f"L2 {args.l2}")
    print(f"intercept={b0:.3f},")
    print("coef={" + ", ".join(f'"{k}": {v:.3f}' for k, v in zip(FEATURES, w, strict=True) if abs(v) >= 5e-4) + "}")
    used = X.sum(axis=0)
    print("feature use (loops): " + ", ".join(f"{k} {int(u)}" for k, u in zip(FEATURES, used, strict=True) if u))
    p = 1.0 / (1.0 + np.exp(-(b0 + X @ w)))
    reliability(p, y)
    verdict_figures(p, y, args.p_lo, args.p_hi)
    dev = np.array([r["group"].startswith("dev_family") for r in keep])
    if dev.any():
        reliability(p[dev], y[dev], "development family only, unweighted")
        verdict_figures(p[dev], y[dev], args.p_lo, args.p_hi)


if __name__ == "__main__":
    main()
