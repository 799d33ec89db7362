"""Test-family figures beside development figures (issue 15): detection,
quantification, the model check and the probability's reliability.

The ``test`` column comes from the test family (evaluation/, ranges frozen in
evaluation/ranges.json, never tuned on: a rule changed after looking at one of
these figures moves that case into development and a new seed range replaces
it). The ``development`` column is computed the same way from the suites the
engine was developed on (bench/bench_isdb.py SUITES, and the hidden-cause cases
of tests/engine/test_model_check.py for the model check).

Run: ``.venv/bin/python bench/bench_family.py`` (about 5 minutes on one core);
``--classes a_limit_cycle,h_model_check``, ``--per-class N``, ``--seed-offset K``
(seeds stay inside each class's frozen range), ``--dev-suites thesis,other``
(``none`` to skip; ``model_check_tests`` is the model-check development set).

Scoring: a sticky loop is right when the verdict is "stiction", a healthy one
when it is "no_stiction"; inconclusive counts as not right and is reported as
its own rate. Balanced accuracy is the mean of the sticky and healthy rates.
Loops whose PV never moves while OP travels (class f) are scored apart: named
when the report's cause is "stuck_valve_or_dead_instrument". S is right within
15 % of the truth, J within 40 % (loops with J >= 1); a sticky loop without an
S counts as a miss. The model check is right when the hidden cause is the top
finding with gain > 0.05; a control with nothing hidden is right with no finding.
"""

from __future__ import annotations

import argparse
import math
import pathlib
import re
import sys
import time
import traceback
from collections import defaultdict
from dataclasses import dataclass, field

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from engine.diagnose import diagnose  # noqa: E402
from evaluation.family import family, ranges, ranges_sha256  # noqa: E402
from evaluation.stats import Rate, balanced_accuracy, rate  # noqa: E402

STUCK = "stuck_valve_or_dead_instrument"
DEFAULT_DEV = ("thesis", "other", "stuck", "model_check_tests")
MIN_GAIN = 0.05


@dataclass
class Row:
    """One diagnosed loop: its truth and what the report said."""

    group: str                 # test class or development suite
    label: str                 # sticky | healthy | stuck_valve_or_dead_instrument | unknown
    verdict: str = ""
    cause: str = ""
    S_true: float = math.nan
    J_true: float = math.nan
    S: float = math.nan
    J: float = math.nan
    valve: str = ""
    process: str = ""
    effect: str = ""           # hidden cause (model check) or scenario
    size: float = math.nan
    top: tuple = ()            # (cause, gain) of the model check's top finding
    n_findings: int = 0
    probability: float | None = None
    S_source: str = ""         # where the report's S and J come from (LoopDiagnosis.S_source, J_source)
    J_source: str = ""
    mv: str = ""               # "with MV" | "no MV": whether the valve position was given
    seconds: float = 0.0
    error: str = ""
    extra: dict = field(default_factory=dict)


def _run(loop, row: Row) -> Row:
    t0 = time.perf_counter()
    try:
        d = diagnose(loop)
    except Exception:  # noqa: BLE001 - an internal error is a bug: count it, print it, go on
        row.error = traceback.format_exc(limit=3).strip().splitlines()[-1]
        row.verdict = "error"
        row.seconds = time.perf_counter() - t0
        return row
    row.seconds = time.perf_counter() - t0
    row.verdict, row.cause = d.verdict, d.cause
    row.S, row.J = float(d.S), float(d.J)
    row.S_source, row.J_source = d.S_source or "none", d.J_source or "none"
    row.mv = "with MV" if loop.mv is not None else "no MV"
    mc = d.model_check
    if mc is not None and mc.findings:
        # the top finding by the gain it is chosen by (the validation part's, as
        # diagnose's cause): findings are listed by test gain, which must not choose
        top = max(mc.findings, key=lambda f: f.gain_validation)
        row.top = (top.cause, float(top.gain))
        row.n_findings = len(mc.findings)
    p = getattr(d, "probability", None)
    row.probability = None if p is None else float(p)
    return row


# --------------------------------------------------------------------------- test family

def run_test(classes: list[str] | None, per_class: int | None, offset: int) -> tuple[list[Row], float]:
    t0 = time.perf_counter()
    cases = family(classes, per_class, offset)
    t_gen = time.perf_counter() - t0
    rows = []
    for c in cases:
        tr = c.truth
        row = Row(group=c.cls, label=tr["label"], S_true=float(tr["S"]), J_true=float(tr["J"]),
                  valve=tr["valve"], process=tr["process"], effect=tr["effect"], size=float(tr["size"]),
                  extra=dict(name=c.name, n=c.loop.n))
        rows.append(_run(c.loop, row))
    return rows, t_gen


# --------------------------------------------------------------------------- development

_SJ = re.compile(r"S(\d+(?:\.\d+)?)J(\d+(?:\.\d+)?)")


def _dev_truth(suite: str, name: str) -> tuple[float, float, str, str]:
    """S, J, valve and process of a development case, read from its name."""
    m = _SJ.search(name)
    S, J = (float(m.group(1)), float(m.group(2))) if m else (math.nan, math.nan)
    valve = "choudhury" if ("Choudhury" in name or name.startswith("T4.1") or " T4.1" in name) else "kano"
    if "level" in name or suite == "dev_level":
        process = "integrating"
    elif "2nd-order" in name:
        process = "second_order"
    elif "fopdt" in name or "750 single" in name:
        process = "fopdt"
    else:
        process = "thesis"
    return S, J, valve, process


def _model_check_dev() -> list[tuple[Row, object]]:
    """The hidden-cause and clean cases of tests/engine/test_model_check.py."""
    from tests.engine.test_model_check import CLEAN, HIDDEN, _loop

    out = []
    for cause, kw in list(HIDDEN) + [("control", k) for k in CLEAN]:
        k = dict(kw)
        k.pop("S_given", None)
        loop = _loop(**k)
        S = float(k.get("S", 4.0))
        size = math.nan
        if cause == "slip_jump":
            size = k.get("J", 0.0) / S
        elif cause == "stiction_drift":
            a, b = S, float(k["S_end"])
            size = max(a, b) / min(a, b) - 1.0
        elif cause == "quantization":
            size = float(k["q"]) / float(np.std(loop.pv))
        elif cause == "historian_compression":
            size = float(k["E"]) / float(np.ptp(loop.pv))
        row = Row(group="model_check_tests", label="sticky", effect=cause, size=size,
                  S_true=S if cause != "stiction_drift" else math.nan,
                  J_true=float(k.get("J", 0.0)) if cause != "stiction_drift" else math.nan,
                  valve="choudhury", process=k.get("process", "fopdt"))
        out.append((row, loop))
    return out


def run_dev(suites: list[str]) -> list[Row]:
    from bench_isdb import SUITES

    rows = []
    for suite in suites:
        if suite == "model_check_tests":
            try:
                cases = _model_check_dev()
            except Exception as exc:  # noqa: BLE001 - the test module may have moved on
                print(f"development suite model_check_tests not available: {exc}")
                continue
            rows.extend(_run(loop, row) for row, loop in cases)
            continue
        if suite not in SUITES:
            print(f"no development suite {suite!r} (have: {', '.join(SUITES)})")
            continue
        for name, loop, label in SUITES[suite]():
            lab = {"stiction": "sticky", "no_stiction": "healthy", "inconclusive": STUCK}.get(label, "unknown")
            S, J, valve, process = _dev_truth(suite, name)
            row = Row(group=suite, label=lab, S_true=S if lab == "sticky" else math.nan,
                      J_true=J if lab == "sticky" else math.nan, valve=valve if lab == "sticky" else "linear",
                      process=process, effect=suite, extra=dict(name=name, n=loop.n))
            rows.append(_run(loop, row))
    return rows


# --------------------------------------------------------------------------- tables

def _detection(rows: list[Row]) -> dict[str, Rate]:
    sticky = [r for r in rows if r.label == "sticky"]
    healthy = [r for r in rows if r.label == "healthy"]
    tp = sum(r.verdict == "stiction" for r in sticky)
    tn = sum(r.verdict == "no_stiction" for r in healthy)
    scored = sticky + healthy
    return dict(ba=balanced_accuracy(tp, len(sticky), tn, len(healthy)),
                sens=rate(tp, len(sticky)), spec=rate(tn, len(healthy)),
                inconc=rate(sum(r.verdict == "inconclusive" for r in scored), len(scored)),
                false_alarm=rate(sum(r.verdict == "stiction" for r in healthy), len(healthy)))


def _fmt(r: Rate | None) -> str:
    return f"{'-':>26s}" if r is None or r.n == 0 else f"{str(r):>26s}"


def print_detection(test: list[Row], dev: list[Row]) -> None:
    print("\n== detection: balanced accuracy, sticky found, healthy passed, inconclusive, false alarms"
          " (95 % Wilson)")
    print(f"{'column':12s} {'class / suite':24s} {'balanced accuracy':>26s} {'sticky -> stiction':>26s} "
          f"{'healthy -> no_stiction':>26s} {'inconclusive':>26s} {'false alarm':>26s}")
    for col, rows in (("test", test), ("development", dev)):
        groups = list(dict.fromkeys(r.group for r in rows))
        for g in groups + ["overall"]:
            sel = [r for r in rows if g == "overall" or r.group == g]
            if not any(r.label in ("sticky", "healthy") for r in sel):
                continue
            m = _detection(sel)
            print(f"{col:12s} {g:24s} {_fmt(m['ba'])} {_fmt(m['sens'])} {_fmt(m['spec'])} "
                  f"{_fmt(m['inconc'])} {_fmt(m['false_alarm'])}")
    print("\nPV never moves while OP travels (label stuck_valve_or_dead_instrument): named as that cause; verdicts")
    for col, rows in (("test", test), ("development", dev)):
        sel = [r for r in rows if r.label == STUCK]
        if not sel:
            print(f"{col:12s} -")
            continue
        named = rate(sum(r.cause == STUCK for r in sel), len(sel))
        verdicts = defaultdict(int)
        for r in sel:
            verdicts[r.verdict] += 1
        print(f"{col:12s} named {named}   verdicts {dict(verdicts)}")
    print("\nby effect (test):")
    by = defaultdict(list)
    for r in test:
        if r.label in ("sticky", "healthy"):
            by[(r.group, r.label, r.effect)].append(r)
    for (g, lab, eff), sel in sorted(by.items()):
        right = sum((r.verdict == "stiction") if lab == "sticky" else (r.verdict == "no_stiction") for r in sel)
        inc = sum(r.verdict == "inconclusive" for r in sel)
        print(f"  {g:22s} {lab:8s} {eff:24s} right {_fmt(rate(right, len(sel)))}  inconclusive {inc}/{len(sel)}")


def print_sticky_by_kind(test: list[Row], dev: list[Row]) -> None:
    print("\nsticky loops called stiction, by valve model and by process family:")
    for key in ("valve", "process"):
        vals = sorted({getattr(r, key) for r in test + dev if r.label == "sticky"})
        for v in vals:
            t = [r for r in test if r.label == "sticky" and getattr(r, key) == v]
            d = [r for r in dev if r.label == "sticky" and getattr(r, key) == v]
            print(f"  {key:8s} {v:14s} test {_fmt(rate(sum(r.verdict == 'stiction' for r in t), len(t)))}   "
                  f"development {_fmt(rate(sum(r.verdict == 'stiction' for r in d), len(d)))}")


def _quant(rows: list[Row]) -> tuple[Rate, Rate]:
    sel = [r for r in rows if r.label == "sticky" and np.isfinite(r.S_true) and r.S_true > 0]
    s_ok = sum(np.isfinite(r.S) and abs(r.S - r.S_true) <= 0.15 * r.S_true for r in sel)
    jsel = [r for r in sel if np.isfinite(r.J_true) and r.J_true >= 1.0]
    j_ok = sum(np.isfinite(r.J) and abs(r.J - r.J_true) <= 0.4 * r.J_true for r in jsel)
    return rate(s_ok, len(sel)), rate(j_ok, len(jsel))


def print_quantification(test: list[Row], dev: list[Row]) -> None:
    print("\n== quantification: S within 15 % of the truth; J within 40 % (loops with J >= 1)")
    print(f"{'by':9s} {'group':14s} {'test S':>26s} {'test J':>26s}   {'development S':>26s} "
          f"{'development J':>26s}")
    # what explains an error: the valve model, the process, whether MV was
    # given, and which estimate the report's S and J are
    for key in ("valve", "process", "mv", "S_source", "J_source"):
        vals = sorted({getattr(r, key) for r in test + dev if r.label == "sticky"})
        for v in vals + ["all"]:
            ts, tj = _quant([r for r in test if v == "all" or getattr(r, key) == v])
            ds, dj = _quant([r for r in dev if v == "all" or getattr(r, key) == v])
            print(f"{key:9s} {v:14s} {_fmt(ts)} {_fmt(tj)}   {_fmt(ds)} {_fmt(dj)}")
    errs = [(r.S - r.S_true) / r.S_true for r in test
            if r.label == "sticky" and np.isfinite(r.S_true) and r.S_true > 0 and np.isfinite(r.S)]
    if errs:
        e = np.abs(errs)
        print(f"test: S relative error median {np.median(e):.3f}, 90th percentile {np.percentile(e, 90):.3f}"
              f" (n={len(e)} with an S)")


def _mc_right(r: Row) -> bool:
    if r.effect == "control":
        return r.n_findings == 0
    return bool(r.top) and r.top[0] == r.effect and r.top[1] > MIN_GAIN


def print_model_check(test: list[Row], dev: list[Row]) -> None:
    R = ranges()["classes"].get("h_model_check", {})
    causes_spec = R.get("causes", {})
    size_key = {"quantization": "q_over_sd", "historian_compression": "E_over_range",
                "external_disturbance": "amp_ratio", "valve_nonlinearity": "curvature",
                "slip_jump": "J_over_S", "stiction_drift": "drift"}
    tm = [r for r in test if r.group == "h_model_check" and r.verdict != "error"]
    dm = [r for r in dev if r.group == "model_check_tests" and r.verdict != "error"]
    print(f"\n== model check: hidden cause named as the top finding with gain > {MIN_GAIN}"
          " (controls: no finding)")
    print(f"{'cause':24s} {'test':>26s}   {'development':>26s}")
    causes = [c for c in causes_spec if c != "control"] or sorted({r.effect for r in tm + dm} - {"control"})
    for c in causes:
        t = [r for r in tm if r.effect == c]
        d = [r for r in dm if r.effect == c]
        print(f"{c:24s} {_fmt(rate(sum(map(_mc_right, t)), len(t)))}   {_fmt(rate(sum(map(_mc_right, d)), len(d)))}")
    t = [r for r in tm if r.effect != "control"]
    d = [r for r in dm if r.effect != "control"]
    print(f"{'all hidden causes':24s} {_fmt(rate(sum(map(_mc_right, t)), len(t)))}   "
          f"{_fmt(rate(sum(map(_mc_right, d)), len(d)))}")
    tc = [r for r in tm if r.effect == "control"]
    dc = [r for r in dm if r.effect == "control"]
    print(f"{'controls: any finding':24s} {_fmt(rate(sum(r.n_findings > 0 for r in tc), len(tc)))}   "
          f"{_fmt(rate(sum(r.n_findings > 0 for r in dc), len(dc)))}")
    print("\nby effect size (three equal bins of the frozen range; development where its size is known):")
    for c in causes:
        key = size_key.get(c)
        if key is None or key not in causes_spec.get(c, {}):
            continue
        lo, hi = causes_spec[c][key]
        edges = np.linspace(lo, hi, 4)
        for i in range(3):
            a, b = edges[i], edges[i + 1]

            def inbin(r: Row, a: float = a, b: float = b, last: bool = i == 2, c: str = c) -> bool:
                return r.effect == c and np.isfinite(r.size) and (a <= r.size < b or (last and r.size == b))

            t = [r for r in tm if inbin(r)]
            d = [r for r in dm if inbin(r)]
            print(f"  {c:22s} {key} {a:6.3f}-{b:6.3f} {_fmt(rate(sum(map(_mc_right, t)), len(t)))}   "
                  f"{_fmt(rate(sum(map(_mc_right, d)), len(d)))}")
    print("\nwhat the model check named instead (test, misses):")
    miss = defaultdict(int)
    for r in tm:
        if not _mc_right(r):
            miss[(r.effect, r.top[0] if r.top else "no finding")] += 1
    for (c, got), k in sorted(miss.items()):
        print(f"  {c:22s} -> {got:22s} {k}")


def print_reliability(test: list[Row], dev: list[Row]) -> None:
    print("\n== reliability of P(stiction): observed sticky rate per probability bin")
    have = [r for r in test + dev if r.probability is not None]
    if not have:
        print("probability: not available yet (the diagnosis has no `probability` attribute)")
        return
    edges = (0.0, 0.2, 0.4, 0.6, 0.8, 1.0)
    for col, rows in (("test", test), ("development", dev)):
        sel = [r for r in rows if r.probability is not None and r.label in ("sticky", "healthy")]
        for a, b in zip(edges, edges[1:], strict=False):
            s = [r for r in sel if a <= r.probability < b or (b == 1.0 and r.probability == 1.0)]
            mean_p = float(np.mean([r.probability for r in s])) if s else math.nan
            obs = rate(sum(r.label == "sticky" for r in s), len(s))
            print(f"{col:12s} P in [{a:.1f},{b:.1f}) mean P {mean_p:5.3f}  observed sticky {_fmt(obs)}")


def _warm_up() -> None:
    """Compile / load the kernels outside the timings."""
    from bench_isdb import thesis_cases

    diagnose(thesis_cases(n=600)[0][1])


def _task(task: tuple[str, str, int | None, int]) -> tuple[str, str, list[Row], float, float]:
    """One class of the test family, or one development suite, in a worker process."""
    kind, name, per_class, offset = task
    _warm_up()
    t0 = time.perf_counter()
    if kind == "test":
        rows, t_gen = run_test([name], per_class, offset)
    else:
        rows, t_gen = run_dev([name]), 0.0
    return kind, name, rows, t_gen, time.perf_counter() - t0


def _run_parallel(classes: list[str], dev_suites: list[str],
                  args: argparse.Namespace) -> tuple[list[Row], list[Row], float, float, float]:
    """The same rows as the one-process run (each loop's diagnosis is independent), in the
    same order; the times are sums over the workers' tasks (CPU-like, not wall)."""
    from multiprocessing import get_context

    tasks = ([("dev", d, None, 0) for d in dev_suites]
             + [("test", c, args.per_class, args.seed_offset) for c in classes])
    with get_context("spawn").Pool(args.processes) as pool:
        done = {(k, n): (rows, tg, tt) for k, n, rows, tg, tt in pool.imap_unordered(_task, tasks)}
    test = [r for c in classes for r in done[("test", c)][0]]
    dev = [r for d in dev_suites for r in done[("dev", d)][0]]
    t_gen = sum(done[("test", c)][1] for c in classes)
    t_test = sum(done[("test", c)][2] for c in classes)
    t_dev = sum(done[("dev", d)][2] for d in dev_suites)
    return test, dev, t_gen, t_test, t_dev


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--classes", help="comma-separated test-family classes (default: all)")
    ap.add_argument("--per-class", type=int, help="loops per class (default: each class's default_count)")
    ap.add_argument("--seed-offset", type=int, default=0, help="shift inside each class's frozen seed range")
    ap.add_argument("--dev-suites", default=",".join(DEFAULT_DEV),
                    help="comma-separated development suites (bench_isdb SUITES, model_check_tests; none)")
    ap.add_argument("--processes", type=int, default=1,
                    help="spread the classes and development suites over this many worker processes (default 1)")
    args = ap.parse_args(argv)
    R = ranges()
    classes = args.classes.split(",") if args.classes else list(R["classes"])
    for c in classes:
        if c not in R["classes"]:
            ap.error(f"no class {c!r} in evaluation/ranges.json (have: {', '.join(R['classes'])})")
    dev_suites = [] if args.dev_suites in ("", "none") else args.dev_suites.split(",")

    print(f"test family: evaluation/ranges.json sha256 {ranges_sha256()}, seed offset {args.seed_offset}")
    for c in classes:
        lo = R["classes"][c]["seeds"][0] + args.seed_offset
        k = args.per_class if args.per_class is not None else R["classes"][c]["default_count"]
        print(f"  {c:22s} seeds {lo}..{lo + k - 1}  ({R['classes'][c]['about'][:90]})")
    print(f"development suites: {', '.join(dev_suites) or 'none'}")

    if args.processes > 1:
        test, dev, t_gen, t_test, t_dev = _run_parallel(classes, dev_suites, args)
    else:
        _warm_up()
        t0 = time.perf_counter()
        test, t_gen = run_test(classes, args.per_class, args.seed_offset)
        t_test = time.perf_counter() - t0
        t0 = time.perf_counter()
        dev = run_dev(dev_suites)
        t_dev = time.perf_counter() - t0
    errors = [r for r in test + dev if r.verdict == "error"]
    for r in errors:
        print(f"INTERNAL ERROR {r.group} {r.extra.get('name', '')}: {r.error}")

    print_detection(test, dev)
    print_sticky_by_kind(test, dev)
    print_quantification(test, dev)
    print_model_check(test, dev)
    print_reliability(test, dev)
    secs = np.array([r.seconds for r in test])
    n = np.array([r.extra["n"] for r in test])
    print(f"\ntest family: {len(test)} loops ({int(n.sum())} samples, median n {int(np.median(n))}, "
          f"max {int(n.max())}), generated in {t_gen:.1f} s, diagnosed in {secs.sum():.1f} s "
          f"(median {np.median(secs) * 1000:.0f} ms, max {secs.max():.2f} s); total {t_test:.1f} s; "
          f"development {len(dev)} loops in {t_dev:.1f} s; internal errors {len(errors)}")
    slow = sorted(test, key=lambda r: -r.seconds)[:5]
    print("slowest: " + ", ".join(f"{r.extra['name']} (n={r.extra['n']}) {r.seconds:.2f} s" for r in slow))


if __name__ == "__main__":
    main()
