"""The development family of issue 17: loops like the test family's, on ranges and seeds of its own.

The test family (evaluation/, ranges frozen in evaluation/ranges.json, seeds >= 1,000,000) is
never tuned on. This development family reuses its generator functions with a different ranges
dict (every class's ranges shifted: other record lengths, noise levels, stiction sizes, tunings)
and seeds below 1,000,000 (class k draws seeds ``DEV_SEED0 + 10_000 k + i``), so the rules and
the probability's calibration are chosen on loops of the same kinds that the test figures never
saw. Class h (the model check's hidden causes) is left out: it is the model check's own family.

``dev_family(per_class)`` returns ``[(name, Loop, label)]`` with label "sticky", "healthy" or
"stuck_valve_or_dead_instrument" (the test family's truth labels).
"""

from __future__ import annotations

import copy
import pathlib
import sys

import numpy as np

ROOT = pathlib.Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from evaluation import family as fam  # noqa: E402

#: First development seed (far below the test family's 1,000,000).
DEV_SEED0 = 100_000
#: Classes drawn (h, the model check's family, is not a detection class).
DEV_CLASSES = ("a_limit_cycle", "b_sp_steps_no_cycle", "c_drift", "d_level_p_only", "e_onoff_load",
               "f_stuck", "g_healthy_other", "bh_sp_steps_healthy")
#: Development-only classes: class b's loops (flow, setpoint steps, slow integral action) with a
#: healthy valve, the twins the setpoint-step reading must clear (the test family's class b is all
#: sticky; its healthy loops with steps are spread over the other classes).
DEV_ONLY = {"bh_sp_steps_healthy": ("b_sp_steps_no_cycle", {"sticky_share": 0.0})}


def _shift(spec, factor: float):
    """A log range moved by ``factor`` (other values, the same kind of loop)."""
    if isinstance(spec, dict) and "log" in spec:
        lo, hi = spec["log"]
        return {"log": [lo * factor, hi * factor]}
    return spec


def dev_ranges() -> dict:
    """The test ranges with the common draws shifted: records 0.8x, noise 1.25x, S 0.9x,
    tunings (lambda ratio) 1.1x, sampling 0.9x."""
    R = copy.deepcopy(fam.ranges())
    for where in [R["common"], *R["classes"].values()]:
        for key, factor in (("n", 0.8), ("noise_sd", 1.25), ("S", 0.9), ("lambda_ratio", 1.1), ("ts", 0.9)):
            if key in where:
                where[key] = _shift(where[key], factor)
    for cls, (base, changes) in DEV_ONLY.items():
        R["classes"][cls] = {**copy.deepcopy(R["classes"][base]), **changes}
    return R


def generate_dev(cls: str, seed: int, R: dict | None = None) -> fam.Case:
    """Development loop ``seed`` (< 1,000,000) of class ``cls``, on :func:`dev_ranges`."""
    if seed >= 1_000_000:
        raise ValueError(f"seed {seed}: development seeds lie below 1,000,000 (the test family's)")
    R = R or dev_ranges()
    d = fam._Drawer(R, cls, np.random.default_rng(seed))
    return fam._GENERATORS[R["classes"][cls]["kind"]](d, cls, seed)


def dev_family(per_class: int = 12, classes: tuple[str, ...] = DEV_CLASSES) -> list[tuple[str, object, str]]:
    """``per_class`` development loops of each class as (name, Loop, label)."""
    R = dev_ranges()
    out = []
    for k, cls in enumerate(DEV_CLASSES):
        if cls not in classes:
            continue
        for i in range(per_class):
            case = generate_dev(cls, DEV_SEED0 + 10_000 * k + i, R)
            out.append((f"dev/{case.name}", case.loop, case.truth["label"]))
    return out


def main(argv: list[str] | None = None) -> None:
    """Print each development loop's verdict, cause, P(stiction) and the votes (``-v``), and the
    figures per class: the loop for watching a rule on development data, never on the test family.

    Run: ``.venv/bin/python bench/dev_family.py --classes b_sp_steps_no_cycle --per-class 24 -v``
    """
    import argparse
    import time

    from engine.diagnose import diagnose

    ap = argparse.ArgumentParser()
    ap.add_argument("--classes", default=",".join(DEV_CLASSES))
    ap.add_argument("--per-class", type=int, default=12)
    ap.add_argument("-v", "--verbose", action="store_true")
    args = ap.parse_args(argv)
    classes = tuple(args.classes.split(","))
    R = dev_ranges()
    for k, cls in enumerate(DEV_CLASSES):
        if cls not in classes:
            continue
        right = inc = n = 0
        t0 = time.perf_counter()
        for i in range(args.per_class):
            case = generate_dev(cls, DEV_SEED0 + 10_000 * k + i, R)
            d = diagnose(case.loop)
            label = case.truth["label"]
            want = {"sticky": "stiction", "healthy": "no_stiction"}.get(label)
            ok = d.cause == label if want is None else d.verdict == want
            right += ok
            inc += d.verdict == "inconclusive"
            n += 1
            if args.verbose:
                votes = " ".join(f"{e.test}:{'+' if e.says == 'stiction' else '-'}" for e in d.evidence
                                 if e.says in ("stiction", "no_stiction"))
                print(f"{'  ' if ok else 'XX'} {case.name:28s} {label:8.8s} {d.verdict:12s} {d.cause:14.14s} "
                      f"P {d.probability:.2f} | {votes}")
        print(f"{cls}: {right}/{n} right, {inc} inconclusive ({time.perf_counter() - t0:.0f} s)")


if __name__ == "__main__":
    main()
