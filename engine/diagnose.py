"""The one composition: from a loop's data to a verdict, a cause and a stiction size.

diagnose          -- quality, oscillation, bicoherence, Yamashita, quantification,
                     discriminators, stick-slip, verdict and cause, model check and
                     compensation advice, each part guarded so bad data degrades to
                     "inconclusive" with the reason instead of an exception.
decide            -- the decision rule: the evidence table to a verdict and a score.

The verdict combines the evidence (see :func:`decide`); every test's figure,
threshold, what it says and whether it agrees with the verdict is kept in
``LoopDiagnosis.evidence``. The evidence builders (one per test) and the
thresholds (:class:`DiagnoseConfig`) live in :mod:`engine.evidence`.
"""

from __future__ import annotations

import inspect
from collections.abc import Callable
from dataclasses import dataclass, field, replace
from typing import Any, ParamSpec, TypeVar

import numpy as np

from engine import discriminators as disc
from engine import evidence as evi
from engine.advise import CompensationAdvice, advise
from engine.bicoherence import BicoherenceResult, bicoherence_test
from engine.discriminators import Discrimination
from engine.errors import EngineError, InputError
from engine.evidence import DIRECT_TESTS, DiagnoseConfig, Evidence
from engine.identify import HammersteinFit, ValveReading, identify_hammerstein, identify_valve
from engine.model_check import ModelCheck, check_model
from engine.oscillation import OscillationResult, detect_oscillation
from engine.probability import STICTION_MODEL, ProbabilityModel, stiction_probability
from engine.quality import QualityReport, assess_quality
from engine.quantify import QuantResult, quantify, reversal_travel
from engine.series import fill_gaps
from engine.simulate import PI
from engine.split import Split, make_split
from engine.stickslip import StickSlipConfig, StickSlipResult, find_stickslip
from engine.types import Loop
from engine.yamashita import YamashitaResult, yamashita

__all__ = ["DiagnoseConfig", "Decision", "Evidence", "LoopDiagnosis", "LoopState", "diagnose", "decide", "marginal"]

VERDICTS = ("stiction", "no_stiction", "inconclusive")
CAUSES = ("stiction", "external_disturbance", "tuning", "none", "unknown", "stuck_valve_or_dead_instrument")
#: The cause where PV never moves while OP travels (CONTRACT section 3).
STUCK_CAUSE = "stuck_valve_or_dead_instrument"
#: Its finding, in words an engineer can act on.
STUCK_FINDING = "stuck valve or dead transmitter: check the instrument, then stroke the valve"
#: Parts whose failure an inconclusive verdict names.
CORE_PARTS = ("oscillation", "bicoherence", "yamashita")

_P = ParamSpec("_P")
_T = TypeVar("_T")


@dataclass(frozen=True)
class LoopDiagnosis:
    """Everything :func:`diagnose` found for one loop.

    Attributes
    ----------
    loop : Loop
        The input record.
    verdict, cause : str
        See :data:`VERDICTS` and :data:`CAUSES`.
    reason : str
        One sentence: why this verdict.
    score : float
        Weighted vote of the evidence (positive: stiction).
    probability : float
        P(stiction), calibrated (:mod:`engine.probability`); NaN where there is
        no evidence to weigh (unusable data, PV frozen).
    evidence : tuple of Evidence
        The evidence table.
    quality, oscillation, bicoherence, yamashita, quantification
        Results of the parts (None where a part failed or was skipped).
    discriminators : dict
        ``{name: Discrimination}``.
    stickslip : StickSlipResult or None
        Episodes on PV (and ``stickslip_mv`` on the valve position when MV exists).
    stickslip_mv : StickSlipResult or None
    model_check, compensation : ModelCheck or None, CompensationAdvice or None
    S, J : float
        Stiction size (% of span) and slip jump (NaN where unknown).
    S_source : str
        Where S comes from: "identification" (the Hammerstein fit refined the
        ellipse/cluster estimate), "ellipse_cluster" (thesis 4.5), "pv_reversals" (OP travel
        from OP's reversals to PV's, thesis 3.4.2), "stickslip_mv",
        "stickslip" (episodes' OP travel), "model_check", or "" (no S).
    J_source : str
        Where J comes from: "identification" (the Hammerstein fit, with the
        reported S), "model_check" (its final model's refit), or "" (no J).
    failures : dict
        ``{part: reason}`` for every part that could not run.
    marginal, marginal_reasons : bool, tuple of str
        The verdict flips when one threshold moves by 10 % (:func:`marginal`), and which.
    warnings : tuple of str
        Data-quality warnings and notes for the report.
    """

    loop: Loop
    verdict: str
    cause: str
    reason: str
    score: float
    evidence: tuple[Evidence, ...]
    probability: float = float("nan")
    quality: QualityReport | None = None
    oscillation: OscillationResult | None = None
    bicoherence: BicoherenceResult | None = None
    yamashita: YamashitaResult | None = None
    quantification: QuantResult | None = None
    discriminators: dict[str, Discrimination] = field(default_factory=dict)
    stickslip: StickSlipResult | None = None
    stickslip_mv: StickSlipResult | None = None
    model_check: ModelCheck | None = None
    compensation: CompensationAdvice | None = None
    S: float = float("nan")
    J: float = float("nan")
    S_source: str = ""
    J_source: str = ""
    failures: dict[str, str] = field(default_factory=dict)
    marginal: bool = False
    marginal_reasons: tuple[str, ...] = ()
    warnings: tuple[str, ...] = ()


@dataclass(frozen=True)
class LoopState:
    """What :func:`decide` needs to know besides the votes.

    Attributes
    ----------
    oscillating : bool
        A regular oscillation was detected in the control error.
    pv_frozen : bool
        PV never moves while OP travels.
    swing_period : float
        Period (samples) of a swing too slow for the record to confirm as an
        oscillation (:attr:`OscillationResult.swing_period_samples`); NaN if none.
    oscillation_failure : str
        Why the oscillation test could not run ("" where it ran).
    """

    oscillating: bool
    pv_frozen: bool = False
    swing_period: float = float("nan")
    oscillation_failure: str = ""


@dataclass(frozen=True)
class Decision:
    """Outcome of :func:`decide`: the verdict, the weighted vote, why, and P(stiction)."""

    verdict: str
    score: float
    reason: str
    probability: float = float("nan")


def _run(failures: dict[str, str], part: str, fn: Callable[_P, _T], *args: _P.args,
         **kw: _P.kwargs) -> _T | None:
    """Run one part; an engine error (bad data) is recorded, never raised."""
    try:
        return fn(*args, **kw)
    except (EngineError, ValueError, FloatingPointError, np.linalg.LinAlgError) as exc:
        failures[part] = f"{type(exc).__name__}: {exc}"
        return None
    except Exception as exc:  # noqa: BLE001 - one part's defect must not lose the loop
        failures[part] = f"internal error in {part}: {type(exc).__name__}: {exc}"
        return None


def _finite_view(loop: Loop) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray | None]:
    """PV, OP, error and MV with gaps interpolated (the tests need contiguous data)."""

    def fill(a: np.ndarray) -> np.ndarray:
        a = np.asarray(a, dtype=float)
        return a if not np.isfinite(a).any() else fill_gaps(a)

    def finite(a: np.ndarray) -> np.ndarray:
        # inf is a broken sample, not a value: a gap like NaN
        return np.where(np.isfinite(a), a, np.nan)

    pv_raw = finite(loop.pv)
    if loop.sp is None or not np.isfinite(finite(loop.sp)).any():
        e_raw = (np.nanmean(pv_raw) - pv_raw) if np.isfinite(pv_raw).any() else pv_raw
    else:
        e_raw = finite(loop.sp) - pv_raw
    mv = None if loop.mv is None else fill(finite(loop.mv))
    return fill(pv_raw), fill(finite(loop.op)), fill(e_raw), mv


# --------------------------------------------------------------------------- the rule


def _score(evidence: tuple[Evidence, ...]) -> float:
    return float(sum(ev.weight * (1 if ev.says == "stiction" else -1 if ev.says == "no_stiction" else 0)
                     for ev in evidence))


def _rule(evidence: tuple[Evidence, ...], cfg: DiagnoseConfig, state: LoopState, score: float) -> tuple[str, str]:
    """Rules 1-5 of :func:`decide` (verdict, reason)."""
    # Only tests of full weight count as independent witnesses for rule 2.
    pro = [ev.test for ev in evidence if ev.says == "stiction" and ev.weight >= cfg.witness_weight]
    con = [ev.test for ev in evidence if ev.says == "no_stiction" and ev.weight > 0]
    if state.pv_frozen:
        return "inconclusive", (f"{STUCK_FINDING} (PV never moves while OP travels: a stuck valve or a "
                                "dead instrument; without the valve position the two look the same, "
                                "so the verdict stays inconclusive)")
    direct = [t for t in pro if t in DIRECT_TESTS]
    if score >= cfg.stiction_score and (len(pro) >= cfg.min_stiction_tests or direct):
        return "stiction", f"{len(pro)} tests point to stiction ({', '.join(pro)}); score {score:+.1f}"
    episodes = any(ev.test.startswith("stickslip") and ev.says == "stiction" for ev in evidence)
    if not state.oscillating and not episodes:
        return _quiet_loop(evidence, state.swing_period)
    if state.oscillating and score <= cfg.no_stiction_score:
        return "no_stiction", (f"oscillating, but {len(con)} tests point away from stiction "
                               f"({', '.join(con)}); score {score:+.1f}")
    return "inconclusive", (f"evidence split or too weak (for: {', '.join(pro) or 'none'}; "
                            f"against: {', '.join(con) or 'none'}; score {score:+.1f})")


def _quiet_loop(evidence: tuple[Evidence, ...], swing_period: float) -> tuple[str, str]:
    """Rule 3: no oscillation and no stick-slip episode that counts."""
    if np.isfinite(swing_period):
        return "inconclusive", (f"PV swings with a period of about {swing_period:.0f} samples, too slow "
                                "for this record to show a regular oscillation: analyse a record of at "
                                f"least 3 cycles ({3 * swing_period:.0f} samples or more)")
    chance = [ev for ev in evidence if ev.test == "stickslip" and np.isfinite(ev.value) and ev.value > 0]
    if chance:
        # Say what became of the episodes the report lists beside the verdict.
        return "no_stiction", (f"no regular oscillation, and the {int(chance[0].value)} "
                               "stuck-then-slip episode(s) found are too brief to be a sticky "
                               "valve (chance holds)")
    return "no_stiction", "no regular oscillation and no stuck-then-slip episode"


def decide(evidence: tuple[Evidence, ...], config: DiagnoseConfig, state: LoopState,
           model: ProbabilityModel | None = None) -> Decision:
    """The decision rule: combine the evidence into a verdict.

    Parameters
    ----------
    evidence : tuple of Evidence
        The tests' votes (:mod:`engine.evidence`).
    config : DiagnoseConfig
        Thresholds.
    state : LoopState
        Whether the loop oscillates, PV is frozen, a slow swing, a failed
        oscillation test.
    model : ProbabilityModel, optional
        The calibration of P(stiction) (default
        :data:`engine.probability.STICTION_MODEL`).

    Returns
    -------
    Decision

    Notes
    -----
    ``score = sum(weight * vote)`` with vote +1 (stiction), -1 (no stiction),
    0 (n/a). Votes and weights (set by the builders of :mod:`engine.evidence`,
    weights named in :class:`DiagnoseConfig`):

    ===================  ======  ==================================================
    test                 weight  says
    ===================  ======  ==================================================
    bicoherence          1 / .5  nonlinear: stiction (1); linear: no (0.5 -- failing
                                 to reject on a finite record is weak evidence;
                                 n/a for a level loop, whose stiction cycle is a
                                 symmetric triangle). Nonlinear is Choudhury et al.
                                 2004's quadratic test or LoopScope's 3 f0 coupling
    yamashita op-mv      2*trust rho3 > the result's threshold (0.25): stiction,
                                 else no
    yamashita op-pv      .5*trust the same for stiction; low rho3 says n/a (PV lag
                                 hides the stuck pattern); oscillating loops only
    horch_xcorr          1       odd/even; n/a where the identified controller is
                                 integral-dominant at the cycle (any cycle is odd)
    area_ratio           1       R; n/a on flat-topped half cycles
    curve_fit_index      1       SI; self-regulating loops only
    level_curve_fit      1       integrating loops: SI of PV's half cycles, sine
                                 against trapezoids (PV piecewise linear behind a
                                 sticky valve, sinusoidal under a sinusoidal load)
    level_kink_kurtosis  1       integrating loops: kurtosis of PV's curvature;
                                 <= 1.9 (sinusoidal) no, >= 3 + 2 se (kinks between
                                 ramps) stiction
    op_curve_fit         1       He et al. 2007: SI of OP's half cycles (triangle vs
                                 sine); n/a for integrating loops
    stickslip            1       >= min_episodes episodes covering >= min_coverage
                                 of the half cycles (oscillating loops), or with
                                 stuck phases >= min_stuck_share of the record
                                 (loops without a regular oscillation); level
                                 loops: n/a (and no ramp reading) where
                                 level_curve_fit finds PV sinusoidal
    stickslip_mv         2       the valve position's own episodes (direct), those
                                 in which it moved under half of OP's travel
    stickslip_ramp       2       one long clean OP ramp with PV frozen, then a
                                 jump: an ISA ramp test in the record (direct)
    model_slip_jump      1       the model check keeps a slip jump J > 0 (held-out
                                 gain beats its cost); never "no"; silent for a
                                 proportional-dominant cycle (model_slip_vote)
    valve_stuck          2       the measured position never moves while OP
                                 travels and PV does not follow (rule 0)
    model_witness        1       a Hammerstein model with a stiction valve
                                 against a linear OP -> PV model on the split's
                                 validation part: a clear gain with S above OP's
                                 noise and 0.5 % says stiction; the linear model
                                 predicting well with nothing to gain says no;
                                 n/a on level loops and where OP hardly moves
    ===================  ======  ==================================================

    The verdict follows P(stiction) (:func:`engine.probability.stiction_probability`,
    a logistic combination of the votes calibrated on development data):
    "stiction" at ``model.p_hi`` or above, "no_stiction" at ``model.p_lo`` or
    below, "inconclusive" between; the rules below give the reason where they
    agree, and rules 0, 1 and 6 stand whatever the probability (a stuck
    measured valve, PV frozen, the oscillation test failed). A model without
    coefficients falls back to the rules alone.

    Rules, each with its physical reason:

    0. A ``valve_stuck`` row: "stiction" -- the measured valve position never
       moves while OP travels and PV does not follow; the valve is stuck.
    1. PV frozen while OP travels: "inconclusive" -- a stuck valve and a dead
       transmitter look the same from OP and PV alone.
    2. "stiction" needs ``score >= stiction_score`` *and* at least
       ``min_stiction_tests`` independent tests saying stiction: one test can be
       fooled by its own blind spot (noise for Yamashita, harmonics for the
       bicoherence, the controller's phase for Horch), two different
       properties of the data rarely are at once. Exception: a direct test
       (:data:`engine.evidence.DIRECT_TESTS`: the valve position's own
       stick-slip, or a long clean OP ramp with PV frozen then a jump)
       observes the fault itself.
    3. No oscillation and no stick-slip episode: "no_stiction" -- a sticky
       valve under integral control either limit-cycles or shows stuck-then-slip
       episodes; with neither, there is nothing a valve fault would explain.
       Unless the loop swings with a period the record is too short to
       confirm (under 2.5 cycles, a deep ACF trough): that may be the limit
       cycle itself, so "inconclusive", asking for a longer record (measured:
       the loosely tuned sticky level loops cycle over 600-1200 samples).
    4. An oscillating loop with ``score <= no_stiction_score``: "no_stiction".
    5. Otherwise "inconclusive".
    6. Without the oscillation test (it failed), "no_stiction" becomes
       "inconclusive": "no oscillation" is unknown, not shown.

    Applied in :func:`diagnose` before this rule: unusable data (quality's
    blocking flags) gives "inconclusive" with the reason, except PV and OP
    both at rest ("no_stiction", cause "none": nothing moves, so nothing
    sticks visibly); where OP sits at a limit for ``max_saturation`` of the
    record or more, the stiction votes of :data:`engine.evidence.SHAPE_TESTS`
    are set to n/a (the clipping is a relay that shapes the cycle like a
    sticky valve); where the cycle's shape refutes a sinusoid (f0 locked to
    3 f0, or PV's and OP's half cycles both triangles or relays), the votes
    against stiction that claim one (quadratic bicoherence, area ratio,
    Horch's even correlation, OP's sine) are set to n/a
    (:func:`engine.evidence.silence_symmetric`).
    """
    score = _score(evidence)
    swing = bool(np.isfinite(state.swing_period) and not state.oscillating)
    p = (float("nan") if state.pv_frozen else
         stiction_probability(evidence, oscillating=state.oscillating, swing=swing, model=model))
    stuck = [ev for ev in evidence if ev.test == "valve_stuck" and ev.says == "stiction"]
    if stuck:
        return Decision("stiction", score, stuck[0].reason, p)
    if model is None:
        model = STICTION_MODEL
    verdict, reason = _rule(evidence, config, state, score)
    if not state.pv_frozen and model.coef:
        verdict, reason = _from_probability(evidence, state, p, model, verdict, reason)
    if state.oscillation_failure and verdict == "no_stiction":
        verdict, reason = "inconclusive", f"the oscillation test could not run ({state.oscillation_failure})"
    return Decision(verdict, score, reason, p)


def _from_probability(evidence: tuple[Evidence, ...], state: LoopState, p: float, model: ProbabilityModel,
                      rule_verdict: str, rule_reason: str) -> tuple[str, str]:
    """The verdict from P(stiction): stiction at ``p_hi`` or above, no_stiction at
    ``p_lo`` or below, inconclusive between (the rule's reason where it agrees)."""
    verdict = "stiction" if p >= model.p_hi else "no_stiction" if p <= model.p_lo else "inconclusive"
    pro = [ev.test for ev in evidence if ev.says == "stiction"]
    con = [ev.test for ev in evidence if ev.says == "no_stiction"]
    if np.isfinite(state.swing_period) and not state.oscillating and not pro and not con:
        # evidence missing, not weighed: a swing the record is too short to
        # confirm, and no test could read it (ask for a longer record)
        verdict = rule_verdict
    if verdict == rule_verdict:
        return verdict, f"{rule_reason}; P(stiction) {p:.2f}"
    votes = f"for: {', '.join(pro) or 'none'}; against: {', '.join(con) or 'none'}"
    if verdict == "stiction":
        return verdict, f"P(stiction) {p:.2f} ({votes})"
    if verdict == "no_stiction":
        what = "oscillating" if state.oscillating else "no regular oscillation"
        return verdict, f"{what}, and the evidence points away from stiction: P(stiction) {p:.2f} ({votes})"
    why = f"evidence balanced: P(stiction) {p:.2f} ({votes})"
    if np.isfinite(state.swing_period) and not state.oscillating:
        why += "; " + _quiet_loop(evidence, state.swing_period)[1]
    return verdict, why


#: Thresholds only :func:`decide` reads.
DECIDE_THRESHOLDS = ("stiction_score", "no_stiction_score", "min_stiction_tests", "witness_weight")
#: Thresholds and weights the evidence builders read (:mod:`engine.evidence`): moving
#: them needs the table rebuilt from the tests' results, not the tests re-run; and a
#: level loop's stick-slip settings, whose detector is cheap enough to re-run.
BUILDER_THRESHOLDS = ("min_episodes", "min_coverage", "min_stuck_share", "max_saturation",
                      "model_slip_min_gain", "model_slip_weight", "proportional_phase", "horch_odd_weight",
                      "horch_even_weight", "bicoherence_weight", "linear_bicoherence_weight",
                      "yamashita_mv_weight", "yamashita_pv_weight", "direct_weight", "ramp_samples",
                      "ramp_travel", "follows_correlation", "level_jump_bands", "slope_windows_per_cycle",
                      "no_period_slope_window")
#: Relative move of a threshold within which a verdict counts as marginal (issue 15).
MARGIN = 0.1


def marginal(evidence: tuple[Evidence, ...], config: DiagnoseConfig, state: LoopState, *,
             rebuild: Callable[[DiagnoseConfig], tuple[Evidence, ...]] | None = None,
             margin: float = MARGIN, model: ProbabilityModel | None = None) -> tuple[str, ...]:
    """Which thresholds flip the verdict when moved by ``margin`` either way.

    A verdict that a 10 % move of one threshold changes is not one the data
    settle (issue 15's sensitivity rule). Three checks, each re-running
    :func:`decide` only:

    1. every threshold of :data:`DECIDE_THRESHOLDS` at ``(1 -+ margin)`` times
       its value (counts rounded to whole steps), on the same evidence;
    2. with ``rebuild`` (a config to the evidence table built from the tests'
       stored results), every threshold and weight of :data:`BUILDER_THRESHOLDS`
       (a level loop's stick-slip detector is re-run where its settings move);
    3. every row whose figure lies within ``margin`` of its own threshold
       (``|value - threshold| <= margin |threshold|``): its vote replaced by
       each other vote (a row does not say which vote lies across its
       threshold, so this errs on the side of "marginal").

    The other tests' own settings (oscillation, bands, identification, the
    model check) are measured by ``bench/bench_sensitivity.py``, not here:
    moving them re-runs the costly tests. With a calibrated ``model`` (default
    :data:`engine.probability.STICTION_MODEL`) its verdict thresholds ``p_lo`` and
    ``p_hi`` are moved the same way. Returns one sentence per threshold that flips
    the verdict; empty where none does.
    """
    model = STICTION_MODEL if model is None else model
    base = decide(evidence, config, state, model).verdict
    reasons: list[str] = []
    if model.coef:
        for name in ("p_lo", "p_hi"):
            value = getattr(model, name)
            for f in (1.0 - margin, 1.0 + margin):
                moved_model = replace(model, **{name: min(value * f, 1.0)})
                if decide(evidence, config, state, moved_model).verdict != base:
                    reasons.append(f"the verdict flips if P(stiction)'s {name} moves by {margin:.0%} "
                                   f"({value:g} -> {value * f:g})")
                    break
    for name in DECIDE_THRESHOLDS + (BUILDER_THRESHOLDS if rebuild is not None else ()):
        value = getattr(config, name)
        for f in (1.0 - margin, 1.0 + margin):
            # a count moves by whole steps: 10 % of 2 tests is no move
            to = round(value * f) if isinstance(value, int) else value * f
            changes: dict[str, Any] = {name: to}  # one field of any type: typed for the checker
            moved = replace(config, **changes)
            ev = evidence if rebuild is None or name in DECIDE_THRESHOLDS else rebuild(moved)
            if to != value and decide(ev, moved, state, model).verdict != base:
                reasons.append(f"the verdict flips if {name} moves by {margin:.0%} ({value:g} -> {to:g})")
                break
    for i, row in enumerate(evidence):
        x, t = row.value, row.threshold
        if not (np.isfinite(x) and np.isfinite(t) and t != 0 and abs(x - t) <= margin * abs(t)):
            continue
        for says in ("stiction", "no_stiction", "n/a"):
            ev = evidence[:i] + (replace(row, says=says),) + evidence[i + 1:]
            if says != row.says and decide(ev, config, state, model).verdict != base:
                reasons.append(f"the verdict flips if {row.test} ({x:.3g}) crosses its threshold "
                               f"{t:.3g}, {abs(x - t) / abs(t):.0%} away")
                break
    return tuple(reasons)


def _cause(verdict: str, oscillating: bool, mc: ModelCheck | None, ctrl_phase: float,
           cfg: DiagnoseConfig) -> str:
    """The oscillation's root cause.

    stiction when the verdict is; none without oscillation; unknown when the
    verdict is inconclusive; otherwise the model check's top finding when it
    names an external disturbance; otherwise an oscillation at which the
    identified PI is not integral-dominant (|phase| < ``proportional_phase``)
    is a tuning problem (a loop cycling near its own crossover, where
    proportional action sets the phase), else an external disturbance (a cycle
    slower than the controller's integral time, which the controller merely
    follows). Outside ``pi_phase_range`` the fit of OP on the error is no PI
    (feedforward, cascade, logged SP missing): unknown.
    """
    if verdict == "stiction":
        return "stiction"
    if not oscillating:
        return "none" if verdict == "no_stiction" else "unknown"
    # the top cause by the gain it was chosen by (the validation part's)
    if mc is not None and mc.findings and max(mc.findings, key=lambda f: f.gain_validation).cause \
            == "external_disturbance":
        return "external_disturbance"
    if verdict == "inconclusive":
        return "unknown"
    lo, hi = cfg.pi_phase_range
    if np.isfinite(ctrl_phase) and lo <= ctrl_phase <= hi:
        return "tuning" if abs(ctrl_phase) < cfg.proportional_phase else "external_disturbance"
    return "unknown"


# --------------------------------------------------------------------------- the parts


@dataclass(frozen=True)
class _Tests:
    """The tests' results on one usable loop (None: failed or not run)."""

    osc: OscillationResult | None
    oscillating: bool
    period: float
    swing: float
    bic: BicoherenceResult | None
    yam: YamashitaResult | None
    quant: QuantResult | None
    dres: dict[str, Discrimination]
    ctrl_phase: float
    ss: StickSlipResult | None
    ss_mv: StickSlipResult | None
    linear: Discrimination | None = None
    sp_steps: disc.StepReading | None = None
    mv_held: int | None = None
    hold_offset: float = float("nan")

    @property
    def pv_frozen(self) -> bool:
        """PV never moves while OP travels, or answers none of the setpoint's steps."""
        return bool((self.ss is not None and self.ss.pv_frozen)
                    or (self.sp_steps is not None and self.sp_steps.unanswered))

    @property
    def maybe_sticky(self) -> bool:
        """Oscillating, with stuck-then-slip episodes or setpoint steps answered
        late: worth a valve model."""
        return (self.oscillating or (self.ss is not None and self.ss.count > 0)
                or (self.ss_mv is not None and self.ss_mv.count > 0)
                or (self.sp_steps is not None and self.sp_steps.says == "stiction"))


def _discriminators(op: np.ndarray, pv: np.ndarray, e: np.ndarray, period: float, integrating: bool,
                    cfg: DiagnoseConfig, failures: dict[str, str]) -> tuple[dict[str, Discrimination], float]:
    """The shape discriminators and the controller's phase at the cycle
    (oscillating loops only: each needs cycles)."""
    ctrl_phase = disc.controller_phase(op, e, period)
    found: dict[str, Discrimination | None] = {}
    # Horch's figure is the controller's phase at the cycle seen through the
    # data (OP = -C(jw) PV for any cycle the controller sees): where the
    # identified controller is integral-dominant, any cycle is odd (gate).
    found["horch_xcorr"] = _run(failures, "horch_xcorr", disc.horch_xcorr, op, pv, period_samples=period,
                                integrating=integrating,
                                controller_phase_deg=ctrl_phase if cfg.horch_gate else None)
    found["area_ratio"] = _run(failures, "area_ratio", disc.area_ratio, e, period_samples=period,
                               integrating=integrating)
    if integrating:
        # Behind an integrating process the valve's steps become ramps in PV:
        # a sticky valve makes PV piecewise linear (a trapezoid or triangle
        # per half cycle), never a first-order relay response, so the sine is
        # compared with the trapezoids there.
        found["level_curve_fit"] = _run(failures, "level_curve_fit", disc.level_curve_fit_index, pv,
                                        period_samples=period)
        # Its curvature: zero along the ramps, pulses at the slips (a peaked
        # distribution), against a sinusoid's (the arcsine's 1.5).
        found["level_kink_kurtosis"] = _run(failures, "level_kink_kurtosis", disc.level_kink_kurtosis, pv,
                                            period_samples=period)
    else:
        found["curve_fit_index"] = _run(failures, "curve_fit_index", disc.curve_fit_index, pv,
                                        period_samples=period)
    # He et al. 2007: OP's shape (triangular behind a sticky valve on a
    # self-regulating process, sinusoidal for a linear cycle).
    found["op_curve_fit"] = _run(failures, "op_curve_fit", disc.op_curve_fit_index, op,
                                 period_samples=period, integrating=integrating)
    return {k: v for k, v in found.items() if v is not None}, ctrl_phase


def _slope_window(cycle: float, cfg: DiagnoseConfig) -> int:
    """The moving mean's length (samples) that smooths a level loop's dPV/dt:
    ``slope_windows_per_cycle`` per cycle, ``no_period_slope_window`` without one."""
    return (int(max(cfg.min_slope_window, round(cycle / cfg.slope_windows_per_cycle)))
            if np.isfinite(cycle) else cfg.no_period_slope_window)


def _stickslip(op: np.ndarray, pv: np.ndarray, oscillating: bool, cycle: float, integrating: bool,
               cfg: DiagnoseConfig, failures: dict[str, str]) -> StickSlipResult | None:
    """Stuck-then-slip episodes on PV, or on a level loop's dPV/dt."""
    if integrating:
        # An integrating process: the valve sets PV's rate of change, so the
        # stuck-then-slip pattern shows in dPV/dt (held while OP ramps, then a jump).
        w = _slope_window(cycle, cfg)
        dpv = np.convolve(np.diff(pv), np.ones(w) / w, mode="same")
        return _run(failures, "stickslip", find_stickslip, op[1:], dpv,
                    StickSlipConfig(jump_bands=cfg.level_jump_bands))
    # Coarser scales (block means, for small slips under noise) only where no
    # regular cycle is found: in an oscillating loop the crests of a smooth
    # swing pass for holds on block means (measured: 4-9 false alarms among
    # the 160 sinusoid-sweep loops).
    return _run(failures, "stickslip", find_stickslip, op, pv, StickSlipConfig(scales=(1,)) if oscillating else None)


def _run_tests(loop: Loop, pv: np.ndarray, op: np.ndarray, e: np.ndarray, mv: np.ndarray | None,
               cfg: DiagnoseConfig, failures: dict[str, str]) -> _Tests:
    """Oscillation (Thornhill 2003), bicoherence, Yamashita, quantification,
    the discriminators and the stick-slip episodes.

    The detection: these read the whole record (the verdict is not part of
    the model check, and its tests fit nothing the check or the
    identification use). What seeds those is measured again without the
    test part (:func:`_initial_size`)."""
    integrating = loop.loop_type == "level"
    osc = (_run(failures, "oscillation", detect_oscillation, e, loop.ts, min_crossings=cfg.level_min_crossings)
           if integrating else _run(failures, "oscillation", detect_oscillation, e, loop.ts))
    oscillating = bool(osc is not None and osc.detected)
    period = float(osc.period_samples) if osc is not None else float("nan")
    swing = float(osc.swing_period_samples) if osc is not None else float("nan")
    fundamental = 1.0 / period if np.isfinite(period) and period > 0 else None
    bic = _run(failures, "bicoherence", bicoherence_test, e, fundamental=fundamental)
    use_mv = mv is not None and np.isfinite(mv).sum() >= cfg.min_mv_samples
    y_sig, pair = (mv, "op-mv") if use_mv and mv is not None else (pv, "op-pv")
    yam = _run(failures, "yamashita", yamashita, op, y_sig, pair=pair,
               period_samples=period if np.isfinite(period) else None)
    quant = None
    if oscillating:
        band = bic.band if bic is not None else None
        if band is None and fundamental is not None:
            lo, hi = cfg.band_around_fundamental
            band = (max(cfg.band_floor, lo * fundamental), min(0.5, hi * fundamental))
        quant = _run(failures, "quantification", quantify, op, pv, loop.ts, period, band)
    dres: dict[str, Discrimination] = {}
    ctrl_phase = float("nan")
    if oscillating and np.isfinite(period):
        dres, ctrl_phase = _discriminators(op, pv, e, period, integrating, cfg, failures)
    cycle = period if np.isfinite(period) else swing
    ss = _stickslip(op, pv, oscillating, cycle, integrating, cfg, failures)
    ss_mv = _run(failures, "stickslip_mv", find_stickslip, op, mv) if mv is not None else None
    linear = (_run(failures, "linear_relation", disc.linear_relation, op, e,
                   cycle if np.isfinite(cycle) else None, threshold=cfg.linear_relation_threshold,
                   swing_coherence=(cfg.linear_relation_swing_coherence if loop.sp is not None and not integrating
                                    else float("inf")))
              if not (ss is not None and ss.pv_frozen) else None)
    # the setpoint's steps read as bench tests (a recorded SP only; e = SP - PV)
    sp_steps = (_run(failures, "sp_step_response", disc.setpoint_step_response, op, pv, pv + e)
                if loop.sp is not None and not (ss is not None and ss.pv_frozen) else None)
    held = evi.mv_holds(op, mv, ss_mv, cfg) if ss_mv is not None and mv is not None else None
    # where PV sits during the holds, against SP (a recorded SP, not a level
    # loop's slope holds; read only where the no-cycle episode gates apply)
    hold_offset = (ss.hold_offset(e) if ss is not None and loop.sp is not None and not integrating
                   and not oscillating and ss.count >= cfg.min_episodes else float("nan"))
    return _Tests(osc, oscillating, period, swing, bic, yam, quant, dres, ctrl_phase, ss, ss_mv, linear, sp_steps,
                  held, hold_offset)


def _evidence(t: _Tests, n: int, integrating: bool, quality: QualityReport | None,
              cfg: DiagnoseConfig) -> list[Evidence]:
    """The evidence table of the tests, one builder per test (:mod:`engine.evidence`)."""
    rows: list[Evidence | None] = []
    if t.bic is not None and t.oscillating:
        rows.append(evi.bicoherence_evidence(t.bic, integrating=integrating, cfg=cfg))
        rows.append(evi.bicoherence_cubic_evidence(t.bic, cfg))
    if t.yam is not None:
        rows.append(evi.yamashita_evidence(t.yam, oscillating=t.oscillating, cfg=cfg))
    for k, d in t.dres.items():
        rows.append(evi.horch_evidence(d, cfg) if k == "horch_xcorr" else evi.shape_evidence(k, d))
    if t.ss_mv is not None:
        rows.append(evi.stickslip_mv_evidence(t.ss_mv, cfg, t.mv_held))
    if t.ss is not None and not t.pv_frozen:
        level_fit = t.dres.get("level_curve_fit")
        sine_pv = integrating and level_fit is not None and level_fit.says == "no_stiction"
        rows.append(evi.stickslip_evidence(t.ss, oscillating=t.oscillating, period=t.period, n=n,
                                           sine_pv=sine_pv, cfg=cfg, hold_offset=t.hold_offset))
        rows.append(evi.stickslip_ramp_evidence(t.ss, sine_pv=sine_pv, cfg=cfg, hold_offset=t.hold_offset))
    if t.linear is not None:
        rows.append(evi.linear_relation_evidence(t.linear, cfg))
    if t.sp_steps is not None:
        rows.append(evi.sp_step_evidence(t.sp_steps, cfg))
    sat = quality.saturation_share if quality is not None else 0.0
    return evi.silence_saturated(evi.silence_symmetric([r for r in rows if r is not None],
                                                       ctrl_phase=t.ctrl_phase, cfg=cfg), sat, cfg)


def _part_oscillation(loop: Loop, e: np.ndarray, part: slice, cfg: DiagnoseConfig) -> OscillationResult | None:
    """The oscillation test (Thornhill et al. 2003) on one part of the record:
    the cycle of what is fitted there, read from that part alone."""
    if loop.loop_type == "level":
        return _run({}, "oscillation_fit", detect_oscillation, e[part], loop.ts,
                    min_crossings=cfg.level_min_crossings)
    return _run({}, "oscillation_fit", detect_oscillation, e[part], loop.ts)


def _seed_quantification(loop: Loop, op: np.ndarray, pv: np.ndarray, e: np.ndarray,
                         osc_fit: OscillationResult | None, cfg: DiagnoseConfig,
                         split: Split) -> tuple[QuantResult | None, float]:
    """The ellipse/cluster quantification (thesis 4.5) without the test part
    (``osc_fit``: the oscillation test on the fit part).

    On the split's fit part, or, where that holds too few cycles for the
    ellipse (a slow loop's half record), on fit + validation (the first 70 %,
    CONTRACT section 4). Its period comes from the oscillation test on the
    same part, its filter band from that period (the thesis rule of
    :func:`engine.quantify.quantify`): the whole-record detection's period and
    bicoherence band would carry the test part into S. Only whether it runs
    is the detection's (the caller's: a whole-record quantification exists,
    the loop oscillates).

    Also the OP travel from OP's reversals to PV's on the same part and
    cycle (:func:`engine.quantify.reversal_travel`; NaN where it reads too
    few half cycles).
    """
    for part in (split.fit, split.train):
        osc = osc_fit if part == split.fit else _part_oscillation(loop, e, part, cfg)
        period = float(osc.period_samples) if osc is not None else float("nan")
        if not (np.isfinite(period) and period <= part.stop / 2):
            continue
        quant = _run({}, "quantification_fit", quantify, op[part], pv[part], loop.ts, period)
        if quant is not None:
            travel = _run({}, "pv_reversals", reversal_travel, op[part], pv[part], period)
            return quant, float(travel) if travel is not None else float("nan")
    return None, float("nan")


def _initial_size(loop: Loop, op: np.ndarray, pv: np.ndarray, e: np.ndarray, mv: np.ndarray | None,
                  t: _Tests, ev: list[Evidence], cfg: DiagnoseConfig, split: Split,
                  vf: ValveReading | None) -> tuple[float, str]:
    """S from the valve model fitted to OP and the measured valve position
    (``vf``, :func:`engine.identify.identify_valve`) where it fits, else from
    the ellipse/cluster (thesis 4.5) without the test part
    (:func:`_seed_quantification`), else the median OP travel of the stuck
    phases (thesis 3.4.2) of the valve position's or PV's episodes in the
    fit part.

    Whether episodes may measure S is the detection's (whole-record) finding:
    the valve position shows episodes, or PV's are judged a sticky valve, not
    chance holds (which measure no stick band). Their travel is measured on
    the fit part alone: the detector's noise bands read the whole series it
    is given, so episodes found on the whole record would move with the test
    part.
    """
    ss_counts = any(x.test in ("stickslip", "stickslip_ramp") and x.says == "stiction" for x in ev)
    episodes = bool(t.ss is not None and t.ss.count and ss_counts)
    osc_fit = _part_oscillation(loop, e, split.fit, cfg) if t.quant is not None or episodes else None
    quant_fit, travel = (_seed_quantification(loop, op, pv, e, osc_fit, cfg, split) if t.quant is not None
                         else (None, float("nan")))
    S = float(quant_fit.S) if quant_fit is not None else float("nan")
    source = "ellipse_cluster" if np.isfinite(S) else ""
    if np.isfinite(travel) and travel > 0 and not S >= cfg.ellipse_min_travel_share * travel:
        # the valve slips where OP has travelled S from its turn, and PV turns
        # after it: the fundamental's chord at mean PV (the ellipse) reads the
        # band short wherever PV lags (engine.quantify.reversal_travel); a
        # chord near the travel is a fast loop's, where the travel holds the
        # dead time's OP travel too
        S, source = travel, "pv_reversals"
    fit = split.fit
    if vf is not None and vf.usable:
        # the measured valve position shows the band itself: no process
        # lag narrows it, as it narrows the PV-OP ellipse (median -47 % on
        # development loops, bench/dev_quant.py)
        return float(vf.S), "mv_reversals"
    if not np.isfinite(S) and mv is not None and t.ss_mv is not None and t.ss_mv.count:
        ss_mv = _run({}, "stickslip_mv_fit", find_stickslip, op[fit], mv[fit])
        if ss_mv is not None and ss_mv.count:
            S, source = ss_mv.S, "stickslip_mv"
    if not np.isfinite(S) and episodes:
        oscillating = bool(osc_fit is not None and osc_fit.detected)
        cycle = (float("nan") if osc_fit is None else
                 float(osc_fit.period_samples) if np.isfinite(osc_fit.period_samples)
                 else float(osc_fit.swing_period_samples))
        ss = _stickslip(op[fit], pv[fit], oscillating, cycle, loop.loop_type == "level", cfg, {})
        if ss is not None and ss.count:
            S, source = ss.S, "stickslip"
    return S, source


def _refine_size(loop: Loop, op: np.ndarray, pv: np.ndarray, S: float, S_source: str, cfg: DiagnoseConfig,
                 split: Split, failures: dict[str, str]) -> tuple[float, str, HammersteinFit | None]:
    """The Hammerstein identification (Jelali 2008: S and J jointly; thesis
    4.5.2) on the split's fit part, S refined where it finds the slip
    (``refine_min_j_ratio``)."""
    hf = _run(failures, "identification", identify_hammerstein, op, pv, loop.ts, S0=S, split=split)
    if hf is None:
        return S, S_source, None
    # The fit replays OP through the valve sample by sample: a gap (filled by
    # interpolation) shifts every later stick and slip, so S is refined on
    # gap-free records only (measured: 5 % of OP missing moved the fitted S
    # by up to 30 %, the ellipse's by under 10 %). The fit and validation
    # parts are what the identification replays and chooses on; a gap in the
    # test part changes nothing fitted.
    gap_free = bool(np.isfinite(split.train_of(loop.op)).all() and np.isfinite(split.train_of(loop.pv)).all())
    S_id, J_id = float(hf.S), float(hf.J)
    # the J ~ 0 minimum was reached from the ellipse's narrow seed; from the
    # OP travel to PV's reversals the fit's S holds there too (refine_min_j_ratio)
    # From the stuck phases' travel the fit's S holds at J ~ 0 too: PV's flat
    # phase starts only once the process has settled after the valve stuck,
    # so the OP travel it spans reads the band short (development offsets
    # 12000/13000 without MV: median -28 %; the identification's S within
    # 15 % on 43 of 64 loops against 18)
    slipped = J_id >= cfg.refine_min_j_ratio * S_id or S_source in ("pv_reversals", "stickslip")
    if gap_free and np.isfinite(S_id) and S_id > 0 and slipped:
        # The fundamental-only ellipse reads a sharp PV-OP parallelogram
        # narrow (20-35 % short on slow self-regulating loops); the valve
        # model fitted on the fit part measures the band itself.
        return S_id, "identification", hf
    return S, S_source, hf


def _size(loop: Loop, op: np.ndarray, pv: np.ndarray, e: np.ndarray, mv: np.ndarray | None, t: _Tests,
          ev: list[Evidence], cfg: DiagnoseConfig, split: Split,
          failures: dict[str, str]) -> tuple[float, str, HammersteinFit | None, ValveReading | None]:
    """S, where it comes from, the identification that refined it (run
    before the model check, whose baseline starts from the band it measured)
    and, where MV is given, the valve reading (OP travel at MV's reversals,
    :func:`engine.identify.identify_valve`): its band is kept, as the
    measured valve beats one fitted through the process.

    Everything that seeds the identification and the model check is measured
    without the test part (CONTRACT section 4; :func:`_initial_size`); the
    whole-record ellipse stays the report's quantification. Whether the
    identification runs (the loop may be sticky, PV not frozen) is the
    detection's, which reads the whole record: it is the verdict's part, not
    the model check's.
    """
    # the valve reading measures, it decides nothing: it runs wherever MV is given
    vf = _run(failures, "mv_reversals", identify_valve, op, mv, split=split) if mv is not None else None
    S, S_source = _initial_size(loop, op, pv, e, mv, t, ev, cfg, split, vf)
    if t.maybe_sticky and np.isfinite(S) and S > 0 and not t.pv_frozen:
        S_r, source_r, hf = _refine_size(loop, op, pv, S, S_source, cfg, split, failures)
        if S_source != "mv_reversals":
            S, S_source = S_r, source_r
        return S, S_source, hf, vf
    return S, S_source, None, vf


def _witness(loop: Loop, op: np.ndarray, pv: np.ndarray, t: _Tests, hf: HammersteinFit | None,
             cfg: DiagnoseConfig, split: Split, failures: dict[str, str]) -> disc.ModelWitness | None:
    """The model-based witness (:func:`engine.discriminators.model_witness`) on
    every loop whose PV is not frozen, reusing the loop's identification where
    it ran (its OP travel decides whether it applies). Not on a level loop:
    the identification's linear part is a lag, which cannot hold an
    integrator (measured on bench_isdb --suite dev_level: the witness said
    stiction for 39 of 96 healthy level loops and no for 29 of 128 sticky ones)."""
    if t.pv_frozen:
        return None
    if loop.loop_type == "level":
        return disc.ModelWitness("model_witness", float("nan"), (cfg.model_witness_max_gain_against,
                                                                 cfg.model_witness_min_gain), "n/a",
                                 "not read on a level loop: the Hammerstein identification's linear part is a "
                                 "lag, which cannot hold the integrator (the model check fits one)")
    return _run(failures, "model_witness", disc.model_witness, op, pv, loop.ts, split, hf,
                min_gain=cfg.model_witness_min_gain, min_S_sigmas=cfg.model_witness_min_S_sigmas,
                min_S=cfg.model_witness_min_S, min_travel_sigmas=cfg.model_witness_min_travel_sigmas,
                linear_nrmse=cfg.model_witness_linear_nrmse,
                max_gain_against=cfg.model_witness_max_gain_against)


#: The oscillation test's own count of ACF crossings that judge a cycle (its
#: default, which the advice's cycle statistics use).
_TEST_MIN_CROSSINGS: int = inspect.signature(detect_oscillation).parameters["min_crossings"].default


def _same_cycle_test(loop: Loop, osc: OscillationResult, cfg: DiagnoseConfig) -> bool:
    """Whether diagnose's oscillation test of the error is the one the advice
    would run (:func:`engine.advise.cycle_stats`: the raw error, the test's
    defaults). Diagnose tests the interpolated error: the same series only on
    a gap-free record. A level loop's test lets fewer crossings
    (``level_min_crossings``) judge a cycle; that only adds candidates, so the
    two agree wherever the chosen estimate has none (0) or enough for the
    default: a candidate that fewer crossings admit either is the chosen one
    or lost the choice to it."""
    if not bool(np.isfinite(loop.error).all()):
        return False
    if loop.loop_type != "level":
        return True
    return cfg.level_min_crossings <= _TEST_MIN_CROSSINGS and (osc.n_crossings == 0
                                                               or osc.n_crossings >= _TEST_MIN_CROSSINGS)


def _advice(loop: Loop, op: np.ndarray, pv: np.ndarray, sticky: bool, S: float, hf: HammersteinFit | None,
            mc: ModelCheck | None, pv_frozen: bool, cfg: DiagnoseConfig, split: Split,
            failures: dict[str, str], controller: PI | None = None, vf: ValveReading | None = None,
            osc: OscillationResult | None = None) -> tuple[float, str, CompensationAdvice | None]:
    """J, where it comes from and, for a sticky valve, the compensation advice. A
    sticky valve's slip jump J comes from the valve reading (MV's step at its
    reversals, ``vf``) where MV is given and it read enough of them, else
    from the identification; the identification's process model is the one
    the advice simulates. ``osc``: the oscillation test of the control error,
    which the advice reads the measured cycle from where it is the same test
    (:func:`_same_cycle_test`) instead of testing again."""
    J = float(mc.J) if mc is not None and mc.S > 0 else float("nan")
    source = "model_check" if np.isfinite(J) else ""
    if hf is not None and np.isfinite(hf.J):
        J, source = float(hf.J), "identification"  # the identification's jump, fitted with the S reported
    measured = vf is not None and vf.usable
    if vf is not None and vf.usable:
        J, source = float(vf.J), "mv_reversals"
    if not sticky:
        return J, source, None
    if hf is None and np.isfinite(S) and S > 0 and not pv_frozen:
        # S came from the model check alone: identify around it now
        hf = _run(failures, "identification", identify_hammerstein, op, pv, loop.ts, S0=S, split=split)
    fit: ModelCheck | HammersteinFit | None = mc
    if hf is not None and np.isfinite(hf.J):
        fit = hf
        if not measured:
            J, source = float(hf.J), "identification"
    if not (cfg.compensation and np.isfinite(S) and S > 0):
        return J, source, None
    same = osc is not None and _same_cycle_test(loop, osc, cfg)
    return J, source, _run(failures, "compensation", advise, loop, fit, controller, S=S,
                           J=J if np.isfinite(J) else None, error_oscillation=osc if same else None)


def _valve_stuck(t: _Tests, op: np.ndarray, pv: np.ndarray, cfg: DiagnoseConfig,
                 warnings: list[str]) -> Evidence | None:
    """The measured valve position never moves while OP travels: the valve is
    stuck, unless PV follows OP (then the position transmitter is dead)."""
    if t.ss_mv is None or not t.ss_mv.pv_frozen:
        return None
    follows = (abs(float(np.corrcoef(op, pv)[0, 1])) > cfg.follows_correlation
               if np.std(pv) > 0 and np.std(op) > 0 else False)
    if follows:
        warnings.append("valve position never moves while OP travels, but PV follows OP: "
                        "the position transmitter looks dead")
        return None
    row = evi.valve_stuck_evidence(t.ss_mv, cfg)
    warnings.append(row.reason)
    return row


def _rebuilt(t: _Tests, loop: Loop, quality: QualityReport | None, mc: ModelCheck | None,
             witness: disc.ModelWitness | None, op: np.ndarray, pv: np.ndarray, base: DiagnoseConfig,
             cfg: DiagnoseConfig) -> tuple[Evidence, ...]:
    """The evidence table rebuilt from the tests' results under another config
    (for :func:`marginal`; only a level loop's stick-slip detector is re-run, where
    its settings moved)."""
    integrating = loop.loop_type == "level"
    cycle = t.period if np.isfinite(t.period) else t.swing
    # the detector reads only its window and bands: a setting that moves
    # neither (the no-period window where a cycle is known; a window that
    # rounds to the same length) gives the same episodes
    if integrating and (cfg.level_jump_bands, _slope_window(cycle, cfg)) != (base.level_jump_bands,
                                                                            _slope_window(cycle, base)):
        t = replace(t, ss=_stickslip(op, pv, t.oscillating, cycle, True, cfg, {}))
    ev = _evidence(t, loop.n, integrating, quality, cfg)
    slip = evi.model_slip_evidence(mc, ctrl_phase=t.ctrl_phase, cfg=cfg) if mc is not None else None
    wrow = evi.model_witness_evidence(witness, cfg) if witness is not None else None
    ev = evi.silence_linear(ev + [x for x in (slip, wrow, _valve_stuck(t, op, pv, cfg, [])) if x is not None])
    return tuple(evi.silence_witnessed(ev, nrmse_stiction=_witness_nrmse(witness), cfg=cfg))


def _witness_nrmse(witness: disc.ModelWitness | None) -> float:
    """The witness's stiction model's validation NRMSE (NaN without one)."""
    return float(witness.nrmse_stiction) if witness is not None else float("nan")


def _unusable(loop: Loop, quality: QualityReport | None, op: np.ndarray, pv: np.ndarray, n_finite: int,
              cfg: DiagnoseConfig, failures: dict[str, str], warnings: list[str]) -> LoopDiagnosis:
    """Unusable data: "inconclusive" with the reason, or PV frozen while OP
    travels, or "no_stiction" where PV and OP are both at rest."""
    flags = sorted(quality.flags) if quality is not None else []
    ss = _run(failures, "stickslip", find_stickslip, op, pv) if n_finite >= cfg.min_frozen_samples else None
    frozen = bool(ss is not None and ss.pv_frozen)
    verdict, cause = "inconclusive", STUCK_CAUSE if frozen else "unknown"
    reason = (f"{STUCK_FINDING} (PV never moves while OP travels: a stuck valve or a dead instrument; "
              "without the valve position the two look the same, so the verdict stays inconclusive)"
              if frozen else f"data unusable for analysis ({', '.join(flags) or 'too few samples'})")
    if frozen and not any("stuck valve" in w for w in warnings):
        warnings.append(reason)
    if ss is not None and not frozen and {"pv_flat", "op_flat"} <= set(flags):
        # Both at rest: nothing moves, so nothing oscillates and no valve
        # fault shows; a loop at steady state is not a sticky one.
        verdict, cause = "no_stiction", "none"
        reason = "PV and OP are both at rest: no oscillation, no stuck-then-slip episode"
    return LoopDiagnosis(loop=loop, verdict=verdict, cause=cause, reason=reason, score=0.0,
                         evidence=(), quality=quality, stickslip=ss, failures=failures,
                         warnings=tuple(warnings))


def _with_failures(reason: str, verdict: str, failures: dict[str, str]) -> str:
    """An inconclusive verdict names the core parts that could not run."""
    core = {k: v for k, v in failures.items() if k in CORE_PARTS}
    if verdict == "inconclusive" and core:
        reason += "; could not run " + "; ".join(f"{k} ({v})" for k, v in core.items())
    return reason


def _agreement(ev: list[Evidence], verdict: str) -> tuple[Evidence, ...]:
    return tuple(replace(x, agrees=(x.says != "n/a" and (x.says == "stiction") == (verdict == "stiction")
                                    and verdict != "inconclusive")) for x in ev)


# --------------------------------------------------------------------------- the composition


def diagnose(loop: Loop, config: DiagnoseConfig | None = None, *, controller: PI | None = None) -> LoopDiagnosis:
    """Diagnose one loop: verdict, cause, stiction size and everything behind them.

    Parameters
    ----------
    loop : Loop
        The loop record (:class:`engine.types.Loop`).
    config : DiagnoseConfig, optional
        Decision thresholds and which optional parts run.
    controller : engine.simulate.PI, optional
        The loop's PI tuning where the user supplied it
        (:func:`engine.advise.controller_from_tuning`): the compensation
        advice simulates it instead of the tuning identified from the data.

    Returns
    -------
    LoopDiagnosis
        Never raises for bad data: a part that fails is recorded in
        ``failures`` and the verdict degrades to "inconclusive" with the reason.

    Notes
    -----
    Order (thesis 4.5.1 and issue 3): data quality; oscillation of the control
    error (Thornhill 2003); bicoherence NGI/NLI (Choudhury 2004) with the
    filter band holding the fundamental; Yamashita rho1/rho3 (thesis 4.4.1) on
    OP-MV, or OP-PV without MV; ellipse/cluster quantification (thesis 4.5);
    Horch (1999), Singhal & Salsbury (2005), Rossi & Scali (2005) (on PV's
    half cycles against trapezoids for a level loop), He et al. (2007) on OP;
    stuck-then-slip episodes (on block means too where the samples show
    none); the evidence table (:mod:`engine.evidence`); the Hammerstein
    identification (Jelali 2008: S and J jointly, S refined where it finds the
    slip); the model check (causes of misfit, its baseline from that S; its
    slip jump votes); the stuck valve; :func:`decide`; J from the
    identification and the compensation advice for a sticky valve.

    Examples
    --------
    >>> import numpy as np
    >>> from engine.types import Loop
    >>> rng = np.random.default_rng(0)
    >>> pv = rng.normal(size=2000); op = 50 + 0.1 * rng.normal(size=2000)
    >>> diagnose(Loop(pv=pv, op=op, ts=1.0)).verdict
    'no_stiction'
    """
    cfg = config or DiagnoseConfig()
    if not isinstance(loop, Loop):
        raise InputError(f"loop must be an engine.types.Loop, got {type(loop).__name__}")
    failures: dict[str, str] = {}
    quality = _run(failures, "quality", assess_quality, loop)
    warnings = list(quality.warnings if quality is not None else loop.notes)
    pv, op, e, mv = _finite_view(loop)
    n_finite = int((np.isfinite(pv) & np.isfinite(op)).sum())
    if (quality is not None and not quality.usable) or n_finite < cfg.min_samples:
        return _unusable(loop, quality, op, pv, n_finite, cfg, failures, warnings)

    t = _run_tests(loop, pv, op, e, mv, cfg, failures)
    ev = _evidence(t, loop.n, loop.loop_type == "level", quality, cfg)
    if t.ss is not None and t.ss.pv_frozen:
        warnings.append(t.ss.reason)
    elif t.sp_steps is not None and t.sp_steps.unanswered:
        warnings.append(f"PV answers {t.sp_steps.answered} of {t.sp_steps.readable} setpoint steps while OP "
                        "travels through them: check the instrument (stuck valve or dead transmitter)")

    # the one split of the record (CONTRACT section 4): everything below that
    # fits or chooses a model gets it
    split = make_split(loop.n)
    S, S_source, hf, vf = _size(loop, op, pv, e, mv, t, ev, cfg, split, failures)
    mc = (_run(failures, "model_check", check_model, loop, S if np.isfinite(S) else 0.0, split=split)
          if cfg.model_check and t.maybe_sticky and not t.pv_frozen else None)
    # a model check seeded with no band echoes S = 0, which measured nothing
    if mc is not None and not np.isfinite(S) and np.isfinite(mc.S) and mc.S > 0:
        S, S_source = float(mc.S), "model_check"
    slip = evi.model_slip_evidence(mc, ctrl_phase=t.ctrl_phase, cfg=cfg) if mc is not None else None
    witness = _witness(loop, op, pv, t, hf, cfg, split, failures)
    if (witness is not None and witness.says == "stiction" and not (np.isfinite(S) and S > 0)
            and witness.fit is not None):
        # the witness's identification measured the band (issue 17: its S a size);
        # a model check started from no band (S 0) measured none
        S, S_source, hf = float(witness.S), "identification", witness.fit
    wrow = evi.model_witness_evidence(witness, cfg) if witness is not None else None
    ev += [x for x in (slip, wrow, _valve_stuck(t, op, pv, cfg, warnings)) if x is not None]
    ev = evi.silence_witnessed(evi.silence_linear(ev), nrmse_stiction=_witness_nrmse(witness), cfg=cfg)

    state = LoopState(t.oscillating, t.pv_frozen, t.swing, failures.get("oscillation", ""))
    dec = decide(tuple(ev), cfg, state)
    margin = marginal(tuple(ev), cfg, state,
                      rebuild=lambda c: _rebuilt(t, loop, quality, mc, witness, op, pv, cfg, c))
    if dec.verdict == "stiction" and not (np.isfinite(S) and S > 0) and not t.pv_frozen:
        # a sticky verdict with no band measured (no cycle for the ellipse, no
        # episodes, a model check seeded with none): the identification's
        # blind S grid (a share of OP's range, Jelali 2008) on the fit part
        hf_b = _run(failures, "identification", identify_hammerstein, op, pv, loop.ts, split=split)
        if hf_b is not None and np.isfinite(hf_b.S) and hf_b.S > 0:
            S, S_source, hf = float(hf_b.S), "identification", hf_b
    J, J_source, comp = _advice(loop, op, pv, dec.verdict == "stiction", S, hf, mc, t.pv_frozen, cfg, split, failures,
                                controller, vf, t.osc)
    cause = STUCK_CAUSE if t.pv_frozen else _cause(dec.verdict, t.oscillating, mc, t.ctrl_phase, cfg)
    return LoopDiagnosis(loop=loop, verdict=dec.verdict, cause=cause,
                         reason=_with_failures(dec.reason, dec.verdict, failures), score=dec.score,
                         probability=dec.probability,
                         evidence=_agreement(ev, dec.verdict), quality=quality, oscillation=t.osc,
                         bicoherence=t.bic, yamashita=t.yam, quantification=t.quant, discriminators=t.dres,
                         stickslip=t.ss, stickslip_mv=t.ss_mv, model_check=mc, compensation=comp,
                         S=S, J=J, S_source=S_source, J_source=J_source, failures=failures,
                         marginal=bool(margin), marginal_reasons=margin,
                         warnings=tuple(dict.fromkeys(warnings)))
