"""P(stiction) of a loop from its evidence table: a calibrated logistic combination of the votes.

features              -- the evidence table as indicators (one per test and vote) and the loop's state
stiction_probability  -- P(stiction) = logistic(intercept + sum coef * feature)
ProbabilityModel      -- intercept, coefficients and the verdict thresholds p_lo, p_hi
STICTION_MODEL        -- the calibrated model (fitted on development data only)

Each coefficient is the log-likelihood ratio a test's vote carries once the other votes are
known (a logistic regression is naive Bayes with the dependence between tests fitted away):
``logit P = intercept + sum_t coef[t:vote]`` (Hosmer & Lemeshow, Applied Logistic Regression,
ch. 1; the naive-Bayes reading: Ng & Jordan 2002).
"""

from __future__ import annotations

import math
from collections.abc import Iterable, Mapping
from dataclasses import dataclass, field

from engine.evidence import Evidence

__all__ = ["FEATURES", "STICTION_MODEL", "ProbabilityModel", "features", "stiction_probability"]

#: Tests whose votes enter the probability; Yamashita's is split by the pair it read.
TESTS = ("bicoherence", "bicoherence_cubic", "yamashita_mv", "yamashita_pv", "horch_xcorr", "area_ratio",
         "curve_fit_index", "op_curve_fit", "level_curve_fit", "level_kink_kurtosis", "stickslip_mv",
         "stickslip", "stickslip_ramp", "model_slip_jump", "valve_stuck", "linear_relation", "sp_step_response",
         "model_witness")
#: The feature names, in the order of the fit.
#: (Episodes the stick-slip gates judged chance holds are no feature: fitted as one, they
#: pushed healthy quiet loops with a few chance holds to P 0.45, undoing the gates'
#: physical reading -- a sticky valve without a limit cycle holds for a visible share.)
FEATURES = tuple(f"{t}:{v}" for t in TESTS for v in ("stiction", "no_stiction")) + ("oscillating", "swing")


@dataclass(frozen=True)
class ProbabilityModel:
    """A calibrated logistic model of P(stiction).

    Attributes
    ----------
    intercept : float
        Log-odds of stiction with every feature zero (no vote, no oscillation).
    coef : dict
        ``{feature: coefficient}`` (features of :data:`FEATURES`; absent ones are 0).
    p_lo, p_hi : float
        The verdict: "stiction" at ``P >= p_hi``, "no_stiction" at ``P <= p_lo``,
        "inconclusive" between (the evidence truly balanced).
    fitted_on : str
        What the coefficients were fitted on, and how.
    """

    intercept: float
    coef: Mapping[str, float] = field(default_factory=dict)
    p_lo: float = 0.3
    p_hi: float = 0.7
    fitted_on: str = ""


def _test_key(ev: Evidence) -> str:
    if ev.test == "yamashita":
        return "yamashita_mv" if "op-mv" in ev.reason else "yamashita_pv"
    return ev.test


def features(evidence: Iterable[Evidence], *, oscillating: bool, swing: bool) -> dict[str, float]:
    """The evidence table as the model's features (each 0 or 1).

    Parameters
    ----------
    evidence : iterable of Evidence
        The tests' votes (:mod:`engine.evidence`).
    oscillating : bool
        A regular oscillation was detected.
    swing : bool
        No regular oscillation, but a swing too slow for the record to confirm.

    Returns
    -------
    dict
        ``{name: 0.0 or 1.0}`` for every name in :data:`FEATURES`.
    """
    f = dict.fromkeys(FEATURES, 0.0)
    for ev in evidence:
        key = f"{_test_key(ev)}:{ev.says}"
        if key in f:
            f[key] = 1.0
    f["oscillating"] = float(bool(oscillating))
    f["swing"] = float(bool(swing) and not oscillating)
    return f


def stiction_probability(evidence: Iterable[Evidence], *, oscillating: bool, swing: bool,
                         model: ProbabilityModel | None = None) -> float:
    """P(stiction) = 1 / (1 + exp(-(intercept + sum coef * feature))).

    Examples
    --------
    >>> from engine.evidence import Evidence
    >>> row = Evidence("stickslip_mv", 3.0, 2.0, "stiction", 2.0, "valve position: 3 episodes")
    >>> stiction_probability([row], oscillating=True, swing=False) > 0.9
    True
    """
    m = model or STICTION_MODEL
    f = features(evidence, oscillating=oscillating, swing=swing)
    z = m.intercept + sum(m.coef.get(k, 0.0) * v for k, v in f.items())
    return 1.0 / (1.0 + math.exp(-max(-50.0, min(50.0, z))))


#: The calibrated model. Fitted by ``bench/calibrate_probability.py --collect --fit --per-class 24
#: --class-weights`` (L2 1.0, Newton's method on the penalised log-likelihood, each vote's
#: coefficient held on its own side: a vote against cannot raise P) on development data only: the
#: simulated suites and the 12 labelled ISDB loops of bench/bench_isdb.py (isdb, thesis,
#: thesis_nomv, short, other, sweep_tuning, sweep_sticky, sweep_sinus, dev_level) and 24 loops a
#: class of the development family (bench/dev_family.py: evaluation's generator functions on
#: shifted ranges, seeds 100000-179999), each development-family loop weighted by its class's
#: share of the judged family (the classes' default_count in evaluation/ranges.json, the family's
#: design); never on the test family. Stuck valves (PV frozen) are left out: their verdict is not
#: the probability's. Refitted in full for issue 17 with every row as it now is (the model_witness
#: row added, stickslip_mv counting only real holds, sp_step_response fitted with the rest); two
#: votes the data give no evidence of their own are held at 0 by the sign rule
#: (yamashita_mv:no_stiction, fitted +0.24 without it: Yamashita's op-mv "no" is also what a
#: noisy position transmitter gives a sticky valve; bicoherence:stiction, -0.02). The script
#: prints the fit and its reliability table. Refitted again (acc17b) after Yamashita's op-mv
#: reading was repaired (one-sample valve slips kept, a noisy OP low-passed alone, an undecided
#: reading n/a instead of a zero-weight vote): yamashita_mv:no_stiction now fits -0.535 on its own
#: side (it was held at 0). On the same 770 loops (in-sample): P in [0.8, 1] 260 loops, mean 0.968,
#: sticky 0.992; [0.6, 0.8) 20, 0.703, 1.000; [0.4, 0.6) 22, 0.548, 0.409; [0.2, 0.4) 168, 0.288,
#: 0.268; [0, 0.2) 300, 0.048, 0.020. p_lo / p_hi 0.35 / 0.65 (chosen with an earlier fit: 0.30 /
#: 0.70 left the quiet loops, no vote and no oscillation, inconclusive): sticky found 0.808,
#: healthy cleared 0.958, inconclusive 3.9 %, 2 false alarms of 432 (in-sample).
#: Fourth session: model_witness:stiction alone refitted (``--only model_witness:stiction
#: --class-weights``, the rest held) on 1057 development loops that now include 24 class-h-like
#: loops of the development ranges (dev_family_h): 1.089 -> 1.457. The witness is the one vote a
#: quiet sticky loop without a cycle has (issue 17 class 1); the full refit on the same loops
#: cleared fewer healthy loops (0.78 against 0.96 in-sample) and was not taken. In-sample: sticky
#: found 0.796 -> 0.815, false alarms 2 -> 7 of 576, inconclusive 4.3 -> 2.9 %.
STICTION_MODEL = ProbabilityModel(
    intercept=-0.795,
    coef={
        "bicoherence:stiction": 0.006,
        "bicoherence:no_stiction": -0.502,
        "bicoherence_cubic:stiction": 1.176,
        "yamashita_mv:stiction": 2.099,
        "yamashita_mv:no_stiction": -0.535,
        "horch_xcorr:stiction": 1.038,
        "horch_xcorr:no_stiction": -0.649,
        "area_ratio:stiction": 1.584,
        "area_ratio:no_stiction": -1.57,
        "curve_fit_index:stiction": 1.369,
        "curve_fit_index:no_stiction": -0.346,
        "op_curve_fit:stiction": 1.392,
        "op_curve_fit:no_stiction": -0.893,
        "level_curve_fit:stiction": 3.265,
        "level_curve_fit:no_stiction": -1.926,
        "level_kink_kurtosis:no_stiction": -0.686,
        "stickslip_mv:stiction": 1.589,
        "stickslip_mv:no_stiction": -0.871,
        "stickslip:stiction": 1.549,
        "stickslip_ramp:stiction": 1.324,
        "model_slip_jump:stiction": 0.502,
        "valve_stuck:stiction": 0.053,
        "linear_relation:no_stiction": -0.747,
        "sp_step_response:stiction": 0.402,
        "model_witness:stiction": 1.457,
        "model_witness:no_stiction": -0.734,
        "oscillating": -0.542,
        "swing": -0.22,
    },
    p_lo=0.35,
    p_hi=0.65,
    fitted_on=("bench/calibrate_probability.py --class-weights (L2 1.0, signs held) on 770 development loops "
               "(338 sticky, 432 healthy): bench_isdb suites isdb, thesis, thesis_nomv, short, other, "
               "sweep_tuning, sweep_sticky, sweep_sinus, dev_level and 24 loops a class of "
               "bench/dev_family.py; never the test family"),
)
