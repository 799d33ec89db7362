"""Threshold sensitivity (issue 15, deliverable 4): how many verdicts flip when
one threshold of DiagnoseConfig or ModelCheckConfig moves by 10 % either way.

For every numeric setting (each element of a two-element range on its own),
the loops are diagnosed with the setting at 0.9 and 1.1 times its value and
the verdicts compared with the default's. Development loops are the
bench/bench_isdb.py suites and the model check's development cases
(tests/engine/test_model_check.py); test loops the frozen test family
(evaluation/, generated as bench/bench_family.py does; never tuned on).

Cheap where possible: thresholds only :func:`engine.diagnose.decide` reads
re-run ``decide`` on the stored evidence; every other one re-runs
:func:`engine.diagnose.diagnose` with the moved config, but each part of it
(oscillation, bicoherence, Yamashita, the discriminators, the stick-slip
episodes, the identification, the model check) is memoised on its inputs, so a
moved setting re-runs only the parts whose inputs it changes. The compensation
advice is off (it comes after the verdict). Settings of the model check are
passed to :func:`engine.model_check.check_model` by wrapping the call diagnose
makes.

A verdict flip counts the loops whose verdict differs; "cause" counts the
loops whose model-check top cause (the first finding with gain > 0.05, as
bench_family scores it) differs. Integer settings the code needs as integers
(counts) are rounded to whole steps, as the report's flag does; where 10 % is
less than one step the row says so. The last lines
check the report's ``marginal`` flag: every development loop a decide-level or
evidence-builder threshold flips must be flagged; flips by a test's own
setting (detectors, the model check) are listed, flagged or not.

Run: ``.venv/bin/python bench/bench_sensitivity.py`` (a subset: every suite,
the sweeps subsampled, 3 loops per test-family class; about 10 minutes on one
core); ``--all`` for every development loop and the whole test family (hours): split it
with ``--shard I/K --save PATH`` over K processes (each writes its outcomes after
every loop) and print the table with ``--merge PATH.dev PATH.test ...`` (of the
loops finished so far, counted in the head).
"""

from __future__ import annotations

import argparse
import dataclasses
import hashlib
import math
import pathlib
import pickle
import sys
import time
from collections.abc import Callable
from typing import Any

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))
sys.path.insert(0, str(ROOT / "bench"))

from engine import discriminators as disc  # noqa: E402
from engine.diagnose import (  # noqa: E402
    BUILDER_THRESHOLDS,
    DECIDE_THRESHOLDS,
    LoopDiagnosis,
    LoopState,
    decide,
    diagnose,
)
from engine.evidence import DiagnoseConfig  # noqa: E402
from engine.model_check import ModelCheckConfig  # noqa: E402
from engine.types import Loop  # noqa: E402

MARGIN = 0.1
MIN_GAIN = 0.05  # a model-check finding counts as named above this gain (bench_family's rule)
#: Every 1 in k loops of each development suite in the default run (all with --all).
DEV_STRIDE = {"isdb": 1, "thesis": 4, "thesis_nomv": 4, "other": 3, "short": 6, "stuck": 1,
              "sweep_sinus": 20, "sweep_tuning": 12, "sweep_sticky": 10, "sweep_level": 33, "dev_level": 32,
              "model_check_tests": 3}
TEST_PER_CLASS = 3
#: The module (``engine.diagnose`` the attribute is the function, re-exported by engine/__init__).
dg = sys.modules["engine.diagnose"]

# --------------------------------------------------------------------------- memo of the parts


def _key(x: Any) -> Any:
    if isinstance(x, np.ndarray):
        return ("a", x.shape, hashlib.blake2b(np.ascontiguousarray(x).tobytes(), digest_size=16).digest())
    if isinstance(x, Loop):
        return ("loop", id(x))
    if isinstance(x, (list, tuple)):
        return tuple(_key(v) for v in x)
    if isinstance(x, float):
        return repr(x)
    if dataclasses.is_dataclass(x):
        return repr(x)
    return x


_CACHE: dict[Any, Any] = {}
_MCC: list[ModelCheckConfig | None] = [None]


def _memo(name: str, fn: Callable[..., Any]) -> Callable[..., Any]:
    def wrapped(*args: Any, **kw: Any) -> Any:
        k = (name, _key(args), _key(tuple(sorted(kw.items()))))
        if k not in _CACHE:
            _CACHE[k] = fn(*args, **kw)
        return _CACHE[k]
    return wrapped


def _install_memo() -> None:
    for name in ("assess_quality", "detect_oscillation", "bicoherence_test", "yamashita", "quantify",
                 "find_stickslip", "identify_hammerstein", "fill_gaps"):
        setattr(dg, name, _memo(name, getattr(dg, name)))
    check = dg.check_model
    memo_check = _memo("check_model", lambda loop, S, mcc: check(loop, S, config=mcc))
    dg.check_model = lambda loop, S, **kw: memo_check(loop, S, _MCC[0])  # type: ignore[assignment]
    for name in ("controller_phase", "horch_xcorr", "area_ratio", "level_curve_fit_index", "level_kink_kurtosis",
                 "curve_fit_index", "op_curve_fit_index"):
        setattr(disc, name, _memo(name, getattr(disc, name)))


# --------------------------------------------------------------------------- the settings


@dataclasses.dataclass(frozen=True)
class Knob:
    """One setting moved: which config, which field (and element), its value."""

    owner: str            # "DiagnoseConfig" | "ModelCheckConfig"
    field: str
    index: int | None     # element of a range, or None
    value: float
    integer: bool = False  # a count: moved by whole steps only (10 % of 2 is no move)

    @property
    def label(self) -> str:
        return self.field + (f"[{self.index}]" if self.index is not None else "")

    def moved(self, f: float) -> Any:
        v = self.value * f
        if self.integer:
            v = int(round(v))
        return v

    def config(self, base: Any, f: float) -> Any:
        v = self.moved(f)
        if self.index is not None:
            cur = list(getattr(base, self.field))
            cur[self.index] = v
            v = tuple(cur)
        return dataclasses.replace(base, **{self.field: v})


def knobs(cfg: Any, owner: str) -> tuple[list[Knob], list[str]]:
    """Every numeric setting of a config (each element of a two-element range), and those skipped."""
    out, skipped = [], []
    for f in dataclasses.fields(cfg):
        v = getattr(cfg, f.name)
        if isinstance(v, bool) or isinstance(v, str) or v is None:
            skipped.append(f.name)
        elif isinstance(v, (int, float)):
            out.append(Knob(owner, f.name, None, float(v), isinstance(v, int)))
        elif isinstance(v, tuple) and len(v) == 2 and all(isinstance(x, (int, float)) for x in v):
            out.extend(Knob(owner, f.name, i, float(x)) for i, x in enumerate(v))
        else:
            skipped.append(f.name)  # a grid, not a threshold
    return out, skipped


# --------------------------------------------------------------------------- the loops


def dev_loops(everything: bool) -> list[tuple[str, Loop]]:
    from bench_family import _model_check_dev
    from bench_isdb import SUITES

    out = []
    for suite, stride in DEV_STRIDE.items():
        if suite == "model_check_tests":
            cases = [(f"{row.effect} {i}", loop) for i, (row, loop) in enumerate(_model_check_dev())]
        else:
            cases = [(name, loop) for name, loop, _ in SUITES[suite]()]
        out.extend((f"{suite}: {name}", loop) for name, loop in cases[::1 if everything else stride])
    return out


def test_loops(everything: bool) -> list[tuple[str, Loop]]:
    from evaluation.family import family

    return [(f"{c.cls}: {c.name}", c.loop) for c in family(None, None if everything else TEST_PER_CLASS)]


# --------------------------------------------------------------------------- the runs


def _state(d: LoopDiagnosis) -> LoopState | None:
    """The state decide saw (None: the loop never reached decide)."""
    if d.oscillation is None and "oscillation" not in d.failures:
        return None
    osc = d.oscillation
    return LoopState(bool(osc is not None and osc.detected), bool(d.stickslip is not None and d.stickslip.pv_frozen),
                     float(osc.swing_period_samples) if osc is not None else math.nan,
                     d.failures.get("oscillation", ""))


def _top(d: LoopDiagnosis) -> str:
    mc = d.model_check
    return mc.findings[0].cause if mc is not None and mc.findings and mc.findings[0].gain > MIN_GAIN else "none"


@dataclasses.dataclass
class Outcome:
    name: str
    verdict: str
    cause: str
    marginal: bool
    reasons: tuple[str, ...]
    flips: dict[tuple[str, float], tuple[bool, bool]]   # (knob, f) -> (verdict flipped, cause flipped)


def run_loop(name: str, loop: Loop, dknobs: list[Knob], mknobs: list[Knob]) -> Outcome:
    _CACHE.clear()
    base_cfg = DiagnoseConfig(compensation=False)
    d = diagnose(loop, base_cfg)
    st = _state(d)
    out = Outcome(name, d.verdict, _top(d), d.marginal, d.marginal_reasons, {})
    for k in dknobs + mknobs:
        for f in (1.0 - MARGIN, 1.0 + MARGIN):
            if k.integer and k.moved(f) == k.value:
                continue
            if k.owner == "DiagnoseConfig" and k.field in DECIDE_THRESHOLDS:
                v = decide(d.evidence, k.config(base_cfg, f), st).verdict if st is not None else d.verdict
                out.flips[(k.label, f)] = (v != d.verdict, False)
                continue
            if k.owner == "ModelCheckConfig":
                _MCC[0] = k.config(ModelCheckConfig(), f)
                d2 = diagnose(loop, base_cfg)
                _MCC[0] = None
            else:
                d2 = diagnose(loop, k.config(base_cfg, f))
            out.flips[(k.label, f)] = (d2.verdict != d.verdict, _top(d2) != out.cause)
    return out


def interleaved(loops: list[tuple[str, Loop]]) -> list[tuple[str, Loop]]:
    """The loops round-robin over their suites (test: classes), the name's part
    before ": ", each in its own order: a run stopped early (or one shard of
    it) has measured every suite in proportion."""
    groups: dict[str, list[tuple[str, Loop]]] = {}
    for item in loops:
        groups.setdefault(item[0].split(": ", 1)[0], []).append(item)
    keyed = [((i + 0.5) / len(g), j, item) for j, g in enumerate(groups.values()) for i, item in enumerate(g)]
    return [item for *_, item in sorted(keyed, key=lambda x: (x[0], x[1]))]


def run_set(title: str, loops: list[tuple[str, Loop]], dknobs: list[Knob], mknobs: list[Knob],
            save: pathlib.Path | None = None, total: int | None = None) -> list[Outcome]:
    """Every loop's outcome; with ``save``, the outcomes so far are written
    after each loop (for ``--merge``: a long run can be read before it ends)."""
    t0 = time.perf_counter()
    res = []
    for i, (name, loop) in enumerate(loops):
        res.append(run_loop(name, loop, dknobs, mknobs))
        print(f"  {title} {i + 1}/{len(loops)} {time.perf_counter() - t0:6.0f} s {name}", file=sys.stderr)
        if save is not None:
            tmp = save.with_suffix(".tmp")
            tmp.write_bytes(pickle.dumps({"set": title, "total": total or len(loops), "outcomes": res}))
            tmp.replace(save)
    return res


# --------------------------------------------------------------------------- the table


def _count(res: list[Outcome], label: str, f: float, what: int) -> int:
    return sum(bool(r.flips.get((label, f), (False, False))[what]) for r in res)


def print_table(dev: list[Outcome], test: list[Outcome], ks: list[Knob]) -> None:
    nd, nt = len(dev), len(test)
    print(f"\n{'threshold':34s} {'value':>8s}  {'dev verdict -/+':>17s}  {'test verdict -/+':>17s}"
          f"  {'dev mc cause -/+':>17s}  {'test mc cause -/+':>17s}")
    for k in ks:
        lo, hi = 1.0 - MARGIN, 1.0 + MARGIN
        if k.integer and k.moved(lo) == k.value and k.moved(hi) == k.value:
            print(f"{k.owner[:5]}.{k.label:28s} {k.value:8g}  10 % is less than one step: not moved")
            continue

        cells = [f"{_count(res, k.label, lo, what)}/{_count(res, k.label, hi, what)} of {n}"
                 for what in (0, 1) for res, n in ((dev, nd), (test, nt))]
        print(f"{k.owner[:5]}.{k.label:28s} {k.value:8g}  " + "  ".join(f"{c:>17s}" for c in cells))


def print_margin_check(dev: list[Outcome], dknobs: list[Knob]) -> None:
    """Every development verdict a decide-level or builder threshold flips must carry the report's flag."""
    engine_side = set(DECIDE_THRESHOLDS) | set(BUILDER_THRESHOLDS)
    flagged = sum(r.marginal for r in dev)
    unflagged, other = [], []
    for r in dev:
        hit = sorted({lab for (lab, _f), (v, _c) in r.flips.items() if v})
        if not hit:
            continue
        if any(h in engine_side for h in hit) and not r.marginal:
            unflagged.append((r.name, hit))
        elif not any(h in engine_side for h in hit):
            other.append((r.name, hit, r.marginal))
    print(f"\nmarginal flag (the report's): {flagged} of {len(dev)} development loops flagged")
    print(f"development verdicts a decide-level or evidence-builder threshold flips, not flagged: {len(unflagged)}")
    for name, hit in unflagged:
        print(f"  UNFLAGGED {name}: {', '.join(hit)}")
    print(f"development verdicts only a test's own setting flips (detector, model check): {len(other)}")
    for name, hit, m in other:
        print(f"  {'flagged  ' if m else 'unflagged'} {name}: {', '.join(hit)}")
    for r in dev:
        if r.marginal:
            print(f"  marginal {r.name} ({r.verdict}): {'; '.join(r.reasons)}")


def report(dev: list[Outcome], test: list[Outcome], head: str) -> None:
    """The table, the marginal flag's check and the test loops flagged."""
    dknobs, dskip = knobs(DiagnoseConfig(), "DiagnoseConfig")
    mknobs, mskip = knobs(ModelCheckConfig(), "ModelCheckConfig")
    print(head)
    print(f"not moved (flags, names, grids): DiagnoseConfig {', '.join(dskip)}; ModelCheckConfig {', '.join(mskip)}")
    print_table(dev, test, dknobs + mknobs)
    print_margin_check(dev, dknobs)
    print(f"\ntest-family loops flagged marginal: {sum(r.marginal for r in test)} of {len(test)}")


def merge(paths: list[str]) -> None:
    """The report of saved runs (``--save``), shards and sets together; a run
    still going counts the loops it has finished, and the head says so."""
    sets: dict[str, list[Outcome]] = {"dev": [], "test": []}
    totals: dict[str, int] = {"dev": 0, "test": 0}
    for p in paths:
        d = pickle.loads(pathlib.Path(p).read_bytes())
        sets[d["set"]].extend(d["outcomes"])
        totals[d["set"]] += d["total"]
    report(sets["dev"], sets["test"],
           f"threshold sensitivity (merged from {len(paths)} saved runs): each setting at -10 % / +10 %; "
           f"{len(sets['dev'])} of {totals['dev']} development loops, "
           f"{len(sets['test'])} of {totals['test']} test-family loops measured")


def main(argv: list[str] | None = None) -> None:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--all", action="store_true", help="every development loop and the whole test family")
    ap.add_argument("--no-test", action="store_true", help="development loops only")
    ap.add_argument("--no-dev", action="store_true", help="test-family loops only")
    ap.add_argument("--shard", default="0/1", help="I/K: every K-th loop from the I-th (suites interleaved)")
    ap.add_argument("--save", help="write the outcomes after each loop to PATH.dev / PATH.test (for --merge)")
    ap.add_argument("--merge", nargs="+", metavar="PATH", help="print the report of saved runs and exit")
    args = ap.parse_args(argv)
    if args.merge:
        merge(args.merge)
        return
    i, k = (int(x) for x in args.shard.split("/"))
    _install_memo()
    dknobs, _ = knobs(DiagnoseConfig(), "DiagnoseConfig")
    mknobs, _ = knobs(ModelCheckConfig(), "ModelCheckConfig")
    t0 = time.perf_counter()
    diagnose(dev_loops(False)[0][1])  # numba compile/load outside the timings
    runs = {}
    for title, skip, loops in (("dev", args.no_dev, dev_loops), ("test", args.no_test, test_loops)):
        mine = [] if skip else interleaved(loops(args.all))[i::k]
        save = pathlib.Path(f"{args.save}.{title}") if args.save and mine else None
        runs[title] = run_set(title, mine, dknobs, mknobs, save)
    dev, test = runs["dev"], runs["test"]
    report(dev, test,
           f"threshold sensitivity: each setting at -10 % / +10 %; {len(dev)} development loops "
           f"({'all' if args.all else 'subset: every suite, sweeps subsampled ' + str(DEV_STRIDE)}"
           f"{f', shard {args.shard}' if k > 1 else ''}), "
           f"{len(test)} test-family loops ({'all' if args.all else f'{TEST_PER_CLASS} per class'}); "
           f"{time.perf_counter() - t0:.0f} s")


if __name__ == "__main__":
    main()
