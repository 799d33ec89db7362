"""The one composition: from a loop's data to a verdict, a cause and a stiction size.

diagnose          -- quality, oscillation, bicoherence, Yamashita, quantification,
                     discriminators, stick-slip, verdict and cause, model check and
                     compensation advice, each part guarded so bad data degrades to
                     "inconclusive" with the reason instead of an exception.

The verdict combines the evidence (see :func:`decide`); every test's figure,
threshold, what it says and whether it agrees with the verdict is kept in
``LoopDiagnosis.evidence``.
"""

from __future__ import annotations

from dataclasses import dataclass, field
from typing import Any

import numpy as np

from engine import discriminators as disc
from engine.advise import advise
from engine.bicoherence import bicoherence_test
from engine.errors import EngineError, InputError
from engine.identify import identify_hammerstein
from engine.model_check import check_model
from engine.oscillation import detect_oscillation
from engine.quality import assess_quality
from engine.quantify import quantify
from engine.stickslip import StickSlipConfig, StickSlipResult, find_stickslip
from engine.types import Loop
from engine.yamashita import yamashita

__all__ = ["DiagnoseConfig", "Evidence", "LoopDiagnosis", "diagnose", "decide"]

VERDICTS = ("stiction", "no_stiction", "inconclusive")
#: Tests that observe the valve's stick-slip directly (the measured valve
#: position, or a long clean OP ramp with PV frozen): one suffices.
DIRECT_TESTS = ("stickslip_mv", "stickslip_ramp")
CAUSES = ("stiction", "external_disturbance", "tuning", "none", "unknown")
#: Samples over which dPV/dt of a level loop is averaged when neither a regular
#: oscillation nor a slow swing gives a period (with one: a tenth of it): the
#: valve's held flow shows as a held slope only once the slope's noise
#: (sqrt(2) sigma_pv / w) is well below the steps a slip makes (measured on the
#: level sweep, bench_isdb --suite sweep_level: sticky loops found 37 at 5
#: samples, 45 at 15, 49 at 20, 52 at 30 -- where a sinusoidal load's crest
#: first passes for a held slope: 1 false alarm).
NO_PERIOD_SLOPE_WINDOW = 20
#: Slip size (hold band widths) a level loop's held slope (the w-sample mean of
#: dPV/dt) must change by; the detector's default is 2. Measured at 1.5: sticky
#: level loops found 79 -> 91 of 120 on the level sweep and 61 -> 79 of 128 on
#: the development set (bench_isdb --suite dev_level), no false alarm among
#: their 144 and 96 healthy loops. Not on PV itself: there the crest of a slow
#: sinusoidal swing then passes for a hold and a slip (sinusoid sweep: 1 false
#: alarm, 6 more inconclusive).
LEVEL_JUMP_BANDS = 1.5
#: ACF zero crossings that judge a level loop's oscillation (the detector's
#: default 5 elsewhere): behind an integrator a sticky valve's cycle is slow (two
#: integrators in the loop), and 4 judge it from about 2.3 cycles (measured on
#: the level sweep: sticky loops found 62 -> 68, no false alarm).
LEVEL_MIN_CROSSINGS = 4
#: Tests that read stiction off the cycle's shape (nonlinearity, asymmetry,
#: triangle/relay fits, the OP-PV phase): any other relay in the loop, such as
#: OP clipped at its limits, makes the same shape.
SHAPE_TESTS = ("bicoherence", "area_ratio", "curve_fit_index", "op_curve_fit", "horch_xcorr",
               "level_curve_fit", "level_kink_kurtosis")


@dataclass(frozen=True)
class DiagnoseConfig:
    """Settings of :func:`diagnose` (documented defaults).

    Attributes
    ----------
    stiction_score : float
        Weighted votes for stiction needed for the "stiction" verdict.
    min_stiction_tests : int
        Independent tests that must say stiction (never one test's opinion).
    no_stiction_score : float
        Weighted votes (negative) for "no_stiction" of an oscillating loop.
    witness_weight : float
        Smallest weight of a test that counts towards ``min_stiction_tests``
        (half-weight tests add to the score but are not witnesses).
    min_episodes : int
        Stuck-then-slip episodes on PV that make the stick-slip test say stiction.
    model_slip_vote : str
        "gated" (default): the model check's slip-jump finding votes for
        stiction unless the identified PI is proportional-dominant at the cycle
        (|phase| < 45 deg: a loop cycling at its crossover, whose sharp
        reversals a fitted jump can mimic -- seen on simulated aggressive
        loops); "always"; "off".
    model_slip_min_gain : float
        The slip-jump finding votes only where its held-out gain reaches this
        (measured: a linear FOPDT loop under a 200 s sinusoidal load gained
        0.11 from a fitted jump; the ISDB sticky loops' slip findings gain
        0.30-0.69).
    horch_gate : bool
        Silence Horch's test where the identified PI is integral-dominant at
        the cycle (|phase| > 60 deg): OP = -C(jw) PV for any cycle, so the
        cross-correlation is then odd whatever the cause. Measured: without the
        gate the test calls external sinusoids on the thesis loop odd and more
        simulated disturbance loops end inconclusive; on ISDB the gate costs
        nothing (bench_isdb).
    horch_odd_weight, horch_even_weight : float
        Weights of Horch's "stiction" and "no_stiction" votes.
    min_coverage : float
        In an oscillating loop, stick-slip episodes count only when they
        appear in at least this share of the half cycles.
    max_saturation : float
        Where OP sits at a limit for at least this share of the record, the
        shape tests' stiction votes are silenced (the clipping is a relay of
        its own; measured: unstable simulated loops 21-29 %, sticky ones
        <= 7 %).
    min_stuck_share : float
        In a loop that does not oscillate, stick-slip episodes count only when
        their stuck phases cover at least this share of the record (measured:
        >= 35 % for simulated single slips and stuck-then-slip loops, 0.9 % for
        the chance holds of ISDB PAP7, an external disturbance).
    ramp_samples, ramp_travel : int, float
        An episode whose stuck phase lasts at least ``ramp_samples`` with OP
        travelling at least ``ramp_travel`` % is a direct reading of stiction
        (an ISA ramp test in the record) and counts as a direct test.
    refine_min_j_ratio : float
        The Hammerstein identification (run for every oscillating loop, or one
        with stuck-then-slip episodes) replaces the ellipse/cluster S only
        where it also finds the slip, J >= this share of its
        S: a fit that settles on J ~ 0 has fallen into the dead-band-like
        local minimum (a wrong, near-pure-delay process), where neither its S
        nor its J is credible; records with gaps keep the ellipse S (see
        :func:`diagnose`). Measured on 60 simulated slow FOPDT and
        second-order loops: median |S error| 24 % (ellipse/cluster) -> 14 %,
        within 20 % on 38 instead of 5; on the 10 thesis Table 4.5/4.6 cases
        median 4 % -> 0.2 %, every case within 1 %.
    model_check : bool
        Run the model check (Hammerstein fit, J, causes of misfit).
    compensation : bool
        Run the compensation advice.
    """

    stiction_score: float = 1.5
    min_stiction_tests: int = 2
    no_stiction_score: float = -1.0
    witness_weight: float = 0.75
    min_episodes: int = 2
    min_coverage: float = 0.05
    min_stuck_share: float = 0.05
    max_saturation: float = 0.15
    model_slip_vote: str = "gated"
    model_slip_min_gain: float = 0.15
    horch_gate: bool = True
    horch_odd_weight: float = 1.0
    horch_even_weight: float = 1.0
    ramp_samples: int = 60
    ramp_travel: float = 0.5
    refine_min_j_ratio: float = 0.2
    model_check: bool = True
    compensation: bool = True


@dataclass(frozen=True)
class Evidence:
    """One row of the evidence table.

    Attributes
    ----------
    test : str
        Test name.
    value : float
        Its figure (NaN when not computed).
    threshold : float
        The figure's decision threshold (stiction side).
    says : str
        "stiction", "no_stiction" or "n/a".
    weight : float
        Weight of its vote in :func:`decide`.
    reason : str
        What the figure means here.
    agrees : bool
        Whether ``says`` matches the final verdict (n/a never agrees).
    """

    test: str
    value: float
    threshold: float
    says: str
    weight: float
    reason: str
    agrees: bool = False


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
    evidence : tuple of Evidence
        The evidence table.
    quality, oscillation, bicoherence, yamashita, quantification : object or None
        Results of the parts (None where a part failed or was skipped).
    discriminators : dict
        ``{name: Discrimination}``.
    stickslip : StickSlipResult or None
        Episodes on PV (and ``stickslip_mv`` on the valve position when MV exists).
    stickslip_mv : StickSlipResult or None
    model_check, compensation : object or None
    S, J : float
        Stiction size (% of span) and slip jump (NaN where unknown).
    S_source : str
        Where S comes from: "identification" (the Hammerstein fit refined the
        ellipse/cluster estimate), "ellipse_cluster" (thesis 4.5), "stickslip_mv",
        "stickslip" (episodes' OP travel), "model_check", or "" (no S).
    failures : dict
        ``{part: reason}`` for every part that could not run.
    warnings : tuple of str
        Data-quality warnings and notes for the report.
    """

    loop: Loop
    verdict: str
    cause: str
    reason: str
    score: float
    evidence: tuple[Evidence, ...]
    quality: Any = None
    oscillation: Any = None
    bicoherence: Any = None
    yamashita: Any = None
    quantification: Any = None
    discriminators: dict = field(default_factory=dict)
    stickslip: StickSlipResult | None = None
    stickslip_mv: StickSlipResult | None = None
    model_check: Any = None
    compensation: Any = None
    S: float = float("nan")
    J: float = float("nan")
    S_source: str = ""
    failures: dict = field(default_factory=dict)
    warnings: tuple[str, ...] = ()


def _f(x: Any) -> float:
    try:
        v = float(x)
    except (TypeError, ValueError):
        return float("nan")
    return v


def _run(failures: dict, part: str, fn: Any, *args: Any, **kw: Any) -> Any:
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

    def fill(a: np.ndarray | None) -> np.ndarray | None:
        if a is None:
            return None
        a = np.asarray(a, dtype=float)
        ok = np.isfinite(a)
        if ok.all() or not ok.any():
            return a
        i = np.arange(a.size)
        return np.interp(i, i[ok], a[ok])

    def finite(a: np.ndarray | None) -> np.ndarray | None:
        # inf is a broken sample, not a value: a gap like NaN
        return None if a is None else np.where(np.isfinite(a), a, np.nan)

    pv_raw, sp_raw = finite(loop.pv), finite(loop.sp)
    if sp_raw is None or not np.isfinite(sp_raw).any():
        e_raw = (np.nanmean(pv_raw) - pv_raw) if np.isfinite(pv_raw).any() else pv_raw
    else:
        e_raw = sp_raw - pv_raw
    pv, op, mv = fill(pv_raw), fill(finite(loop.op)), fill(finite(loop.mv))
    e = fill(e_raw)
    return pv, op, e, mv


def _vote(test: str, says: str, value: float, threshold: float, weight: float, reason: str) -> Evidence:
    return Evidence(test, _f(value), _f(threshold), says, float(weight), reason)


def decide(evidence: tuple[Evidence, ...], *, oscillating: bool, cfg: DiagnoseConfig,
           pv_frozen: bool = False, swing_period: float = float("nan")) -> tuple[str, float, str]:
    """The decision rule: combine the evidence into a verdict.

    Parameters
    ----------
    evidence : tuple of Evidence
        The tests' votes.
    oscillating : bool
        A regular oscillation was detected in the control error.
    cfg : DiagnoseConfig
        Thresholds.
    pv_frozen : bool
        PV never moves while OP travels.
    swing_period : float
        Period (samples) of a swing too slow for the record to confirm as an
        oscillation (:attr:`OscillationResult.swing_period_samples`); NaN if none.

    Returns
    -------
    (verdict, score, reason)

    Notes
    -----
    ``score = sum(weight * vote)`` with vote +1 (stiction), -1 (no stiction),
    0 (n/a). Votes and weights (set in :func:`diagnose`):

    ===================  ======  ==================================================
    test                 weight  says
    ===================  ======  ==================================================
    bicoherence          1 / .5  nonlinear: stiction (1); linear: no (0.5 -- failing
                                 to reject on a finite record is weak evidence;
                                 n/a for a level loop, whose stiction cycle is a
                                 symmetric triangle)
    yamashita op-mv      2*trust rho3 > 0.25 stiction, else no
    yamashita op-pv      .5*trust rho3 > 0.25 stiction; low rho3 says n/a (PV lag
                                 hides the stuck pattern)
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
    stickslip_mv         2       the valve position's own episodes (direct)
    stickslip_ramp       2       one long clean OP ramp with PV frozen, then a
                                 jump: an ISA ramp test in the record (direct)
    model_slip_jump      1       the model check keeps a slip jump J > 0 (held-out
                                 gain beats its cost); never "no"; silent for a
                                 proportional-dominant cycle (model_slip_vote)
    valve_stuck          2       the measured position never moves while OP
                                 travels and PV does not follow (rule below)
    ===================  ======  ==================================================

    Rules, each with its physical reason:

    1. PV frozen while OP travels: "inconclusive" -- a stuck valve and a dead
       transmitter look the same from OP and PV alone.
    2. "stiction" needs ``score >= stiction_score`` *and* at least
       ``min_stiction_tests`` independent tests saying stiction: one test can be
       fooled by its own blind spot (noise for Yamashita, harmonics for the
       bicoherence, the controller's phase for Horch), two different
       properties of the data rarely are at once. Exception: a direct test
       (:data:`DIRECT_TESTS`: the valve position's own stick-slip, or a long
       clean OP ramp with PV frozen then a jump) observes the fault itself.
    3. No oscillation and no stick-slip episode: "no_stiction" -- a sticky
       valve under integral control either limit-cycles or shows stuck-then-slip
       episodes; with neither, there is nothing a valve fault would explain.
       Unless the loop swings with a period the record is too short to
       confirm (under 2.5 cycles, a deep ACF trough): that may be the limit
       cycle itself, so "inconclusive", asking for a longer record (measured:
       the loosely tuned sticky level loops cycle over 600-1200 samples).
    4. An oscillating loop with ``score <= no_stiction_score``: "no_stiction".
    5. Otherwise "inconclusive".

    Applied in :func:`diagnose` around this rule: unusable data (quality's
    blocking flags) gives "inconclusive" with the reason, except PV and OP
    both at rest ("no_stiction", cause "none": nothing moves, so nothing
    sticks visibly); a measured valve position that never moves while OP
    travels and PV does not follow gives "stiction" (the valve is stuck).
    Before the rule, where OP sits at a limit for ``max_saturation`` of the
    record or more, the stiction votes of :data:`SHAPE_TESTS` are set to n/a
    (the clipping is a relay that shapes the cycle like a sticky valve).
    """
    score = float(sum(ev.weight * (1 if ev.says == "stiction" else -1 if ev.says == "no_stiction" else 0)
                      for ev in evidence))
    # Only tests of full weight count as independent witnesses for rule 2.
    pro = [ev.test for ev in evidence if ev.says == "stiction" and ev.weight >= cfg.witness_weight]
    con = [ev.test for ev in evidence if ev.says == "no_stiction" and ev.weight > 0]
    if pv_frozen:
        return "inconclusive", score, ("PV never moves while OP travels: a stuck valve or a dead "
                                       "instrument (check the transmitter, then stroke the valve)")
    direct = [t for t in pro if t in DIRECT_TESTS]
    if score >= cfg.stiction_score and (len(pro) >= cfg.min_stiction_tests or direct):
        return "stiction", score, f"{len(pro)} tests point to stiction ({', '.join(pro)}); score {score:+.1f}"
    episodes = any(ev.test.startswith("stickslip") and ev.says == "stiction" for ev in evidence)
    if not oscillating and not episodes and np.isfinite(swing_period):
        return "inconclusive", score, (f"PV swings with a period of about {swing_period:.0f} samples, too slow "
                                       "for this record to show a regular oscillation: analyse a record of at "
                                       f"least 3 cycles ({3 * swing_period:.0f} samples or more)")
    if not oscillating and not episodes:
        chance = [ev for ev in evidence if ev.test == "stickslip" and np.isfinite(ev.value) and ev.value > 0]
        if chance:
            # Say what became of the episodes the report lists beside the verdict.
            return "no_stiction", score, (f"no regular oscillation, and the {int(chance[0].value)} "
                                          "stuck-then-slip episode(s) found are too brief to be a sticky "
                                          "valve (chance holds)")
        return "no_stiction", score, "no regular oscillation and no stuck-then-slip episode"
    if oscillating and score <= cfg.no_stiction_score:
        return "no_stiction", score, (f"oscillating, but {len(con)} tests point away from stiction "
                                      f"({', '.join(con)}); score {score:+.1f}")
    return "inconclusive", score, (f"evidence split or too weak (for: {', '.join(pro) or 'none'}; "
                                   f"against: {', '.join(con) or 'none'}; score {score:+.1f})")


def _cause(verdict: str, oscillating: bool, mc: Any, ctrl_phase: float) -> str:
    """The oscillation's root cause.

    stiction when the verdict is; none without oscillation; unknown when the
    verdict is inconclusive; otherwise the model check's top finding when it
    names an external disturbance; otherwise an oscillation at which the
    identified PI is not integral-dominant (|phase| < 45 deg) is a tuning
    problem (a loop cycling near its own crossover, where proportional action
    sets the phase), else an external disturbance (a cycle slower than the
    controller's integral time, which the controller merely follows).
    """
    if verdict == "stiction":
        return "stiction"
    if not oscillating:
        return "none" if verdict == "no_stiction" else "unknown"
    findings = getattr(mc, "findings", None) or ()
    if findings:
        top = getattr(findings[0], "cause", None)
        if top == "external_disturbance":
            return "external_disturbance"
    if verdict == "inconclusive":
        return "unknown"
    # A PI controller's phase lies in [-90, 0] degrees; outside it the fit of
    # OP on the error failed (feedforward, cascade, logged SP missing).
    if np.isfinite(ctrl_phase) and -100.0 <= ctrl_phase <= 15.0:
        return "tuning" if abs(ctrl_phase) < 45.0 else "external_disturbance"
    return "unknown"


def diagnose(loop: Loop, config: DiagnoseConfig | None = None, *, controller: Any = None) -> LoopDiagnosis:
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
    none); the Hammerstein identification (Jelali 2008: S and J jointly, S
    refined where it finds the slip); the model check (causes of misfit, its
    baseline from that S; its slip jump votes); :func:`decide`; J from the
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
    warnings: list[str] = []
    integrating = loop.loop_type == "level"

    quality = _run(failures, "quality", assess_quality, loop)
    if quality is not None:
        warnings.extend(getattr(quality, "warnings", ()))
    else:
        warnings.extend(loop.notes)
    usable = bool(getattr(quality, "usable", True)) if quality is not None else True

    pv, op, e, mv = _finite_view(loop)
    finite = np.isfinite(pv) & np.isfinite(op)
    if not usable or finite.sum() < 50:
        flags = sorted(getattr(quality, "flags", ()) or ())
        ss = _run(failures, "stickslip", find_stickslip, op, pv) if finite.sum() >= 20 else None
        frozen = bool(ss is not None and ss.pv_frozen)
        verdict, cause = "inconclusive", "unknown"
        reason = ("PV never moves while OP travels: a stuck valve or a dead instrument"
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

    ts = loop.ts
    osc = _run(failures, "oscillation", detect_oscillation, e, ts,
               **({"min_crossings": LEVEL_MIN_CROSSINGS} if integrating else {}))
    oscillating = bool(getattr(osc, "detected", False))
    period = _f(getattr(osc, "period_samples", np.nan)) if osc is not None else float("nan")
    fundamental = 1.0 / period if np.isfinite(period) and period > 0 else None
    swing = _f(getattr(osc, "swing_period_samples", np.nan)) if osc is not None else float("nan")

    bic = _run(failures, "bicoherence", bicoherence_test, e,
               fundamental=fundamental)

    y_sig, pair = (mv, "op-mv") if mv is not None and np.isfinite(mv).sum() >= 50 else (pv, "op-pv")
    yam = _run(failures, "yamashita", yamashita, op, y_sig, pair=pair,
               period_samples=period if np.isfinite(period) else None)

    quant = None
    if oscillating:
        band = getattr(bic, "band", None) if bic is not None else None
        if band is None and fundamental is not None:
            band = (max(0.004, 0.5 * fundamental), min(0.5, 2.0 * fundamental))
        quant = _run(failures, "quantification", quantify, op, pv, ts,
                     period, band)

    # Discriminators: defined for oscillating loops only (each needs cycles).
    dres: dict[str, disc.Discrimination] = {}
    ctrl_phase = float("nan")
    if oscillating and np.isfinite(period):
        ctrl_phase = disc.controller_phase(op, e, period)
        # Horch's figure is the controller's phase at the cycle seen through the
        # data (OP = -C(jw) PV for any cycle the controller sees): where the
        # identified controller is integral-dominant, any cycle is odd (gate).
        dres["horch_xcorr"] = _run(failures, "horch_xcorr", disc.horch_xcorr, op, pv, period_samples=period,
                                   integrating=integrating,
                                   controller_phase_deg=ctrl_phase if cfg.horch_gate else None)
        dres["area_ratio"] = _run(failures, "area_ratio", disc.area_ratio, e, period_samples=period,
                                  integrating=integrating)
        if integrating:
            # Behind an integrating process the valve's steps become ramps in PV:
            # a sticky valve makes PV piecewise linear (a trapezoid or triangle
            # per half cycle), never a first-order relay response, so the sine is
            # compared with the trapezoids there.
            dres["level_curve_fit"] = _run(failures, "level_curve_fit", disc.level_curve_fit_index, pv,
                                           period_samples=period)
            # Its curvature: zero along the ramps, pulses at the slips (a peaked
            # distribution), against a sinusoid's (the arcsine's 1.5).
            dres["level_kink_kurtosis"] = _run(failures, "level_kink_kurtosis", disc.level_kink_kurtosis, pv,
                                               period_samples=period)
        else:
            dres["curve_fit_index"] = _run(failures, "curve_fit_index", disc.curve_fit_index, pv,
                                           period_samples=period)
        # He et al. 2007: OP's shape (triangular behind a sticky valve on a
        # self-regulating process, sinusoidal for a linear cycle).
        dres["op_curve_fit"] = _run(failures, "op_curve_fit", disc.op_curve_fit_index, op,
                                    period_samples=period, integrating=integrating)
        dres = {k: v for k, v in dres.items() if v is not None}

    if integrating:
        # An integrating process: the valve sets PV's rate of change, so the
        # stuck-then-slip pattern shows in dPV/dt (held while OP ramps, then a jump).
        cycle = period if np.isfinite(period) else swing
        w = int(max(3, round(cycle / 10.0))) if np.isfinite(cycle) else NO_PERIOD_SLOPE_WINDOW
        dpv = np.convolve(np.diff(pv), np.ones(w) / w, mode="same")
        ss = _run(failures, "stickslip", find_stickslip, op[1:], dpv, StickSlipConfig(jump_bands=LEVEL_JUMP_BANDS))
    else:
        # Coarser scales (block means, for small slips under noise) only where no
        # regular cycle is found: in an oscillating loop the crests of a smooth
        # swing pass for holds on block means (measured: 4-9 false alarms among
        # the 160 sinusoid-sweep loops).
        ss_cfg = StickSlipConfig(scales=(1,)) if oscillating else None
        ss = _run(failures, "stickslip", find_stickslip, op, pv, ss_cfg)
    ss_mv = _run(failures, "stickslip_mv", find_stickslip, op, mv) if mv is not None else None

    # ------------------------------------------------------------------ evidence
    ev: list[Evidence] = []
    if bic is not None and oscillating:
        says = "stiction" if bic.nonlinear else "no_stiction"
        why = (f"NGI {bic.ngi:.3f}, NLI {bic.nli:.3f}: control error is "
               f"{'nonlinear' if bic.nonlinear else 'linear'} (Choudhury 2004)")
        if integrating and not bic.nonlinear:
            # Behind an integrator a sticky valve's cycle is a symmetric triangle,
            # whose bicoherence vanishes as a sine's does (measured on the level
            # sweep: NLI median -0.22 for sticky and healthy loops alike).
            says = "n/a"
            why += "; but a level loop's stiction cycle is symmetric, so linear is no evidence against it"
        # A linear verdict is a failure to reject on a finite record (few
        # averaged segments on 1000 samples): half the weight of a rejection.
        ev.append(_vote("bicoherence", says, bic.nli, 0.0, 1.0 if bic.nonlinear else 0.5, why))
    if yam is not None:
        rho3 = _f(getattr(yam, "rho3", np.nan))
        ypair = getattr(yam, "pair", pair) or pair
        trust = _f(getattr(yam, "trust", 1.0))
        # A measured valve position sees the stuck valve directly (weight 2);
        # on OP-PV the process lag both hides and fakes stuck patterns (noise
        # on a lagging PV gives rho3 ~ 0.5 on healthy loops): weight 0.5. Both
        # scaled by how far the pair supports the reading.
        w = (2.0 if ypair == "op-mv" else 0.5) * (trust if np.isfinite(trust) else 1.0)
        # On OP-PV the stuck pattern is also made by process lag; it counts only
        # for an oscillating loop (thesis 4.4.1: detection in oscillating loops).
        if ypair == "op-mv" or oscillating:
            says = "n/a" if not np.isfinite(rho3) else ("stiction" if rho3 > 0.25 else "no_stiction")
            if ypair == "op-pv" and says == "no_stiction":
                # Process lag keeps PV moving while the valve is stuck, hiding
                # the stuck pattern (issue 3 pitfalls): a low rho3 on OP-PV is
                # no evidence against stiction, a high one still is for it.
                says = "n/a"
            ev.append(_vote("yamashita", says, rho3, 0.25, w,
                            f"rho3 = {rho3:.3f} on {ypair} (stuck-pattern share; > 0.25 stiction)"))
    for k, d in dres.items():
        says, why = d.says, d.reason
        w = 1.0
        if k == "horch_xcorr" and says == "no_stiction":
            w = cfg.horch_even_weight
        if k == "horch_xcorr" and says == "stiction":
            w = cfg.horch_odd_weight
        ev.append(_vote(k, says, d.value, d.threshold[1], w, why))
    if ss_mv is not None:
        says = "stiction" if ss_mv.count >= cfg.min_episodes else (
            "no_stiction" if ss_mv.count == 0 and not ss_mv.pv_frozen and ss_mv.op_travel_total > 0 else "n/a")
        ev.append(_vote("stickslip_mv", says, ss_mv.count, cfg.min_episodes, 2.0,
                        "valve position: " + ss_mv.reason))
    if ss is not None and not ss.pv_frozen:
        says = "stiction" if ss.count >= cfg.min_episodes else "n/a"
        why = ss.reason
        if says == "stiction" and oscillating and np.isfinite(period) and period > 0:
            # A sticky valve that drives the cycle sticks at (nearly) every
            # reversal; a handful of episodes among hundreds of half cycles is
            # chance, not the cause of this oscillation.
            coverage = ss.count / (2.0 * loop.n / period)
            if coverage < cfg.min_coverage:
                says = "n/a"
                why += (f"; but only {coverage:.1%} of the {2.0 * loop.n / period:.0f} half cycles "
                        "show one: not what drives this oscillation")
        elif says == "stiction" and not oscillating:
            # Without a limit cycle a sticky valve shows itself by holding PV
            # while OP winds up through S, for a visible share of the record;
            # brief holds covering a sliver of it are chance coincidences of
            # noise and small loads with OP's wander, not a valve that sticks.
            stuck = sum(ep.stop - ep.start + 1 for ep in ss.episodes) / float(max(len(pv), 1))
            if stuck < cfg.min_stuck_share:
                says = "n/a"
                why += (f"; but PV holds in them for only {stuck:.1%} of the record (a sticky valve "
                        f"without a limit cycle is stuck for >= {cfg.min_stuck_share:.0%}): chance holds")
        sine_pv = integrating and getattr(dres.get("level_curve_fit"), "says", "n/a") == "no_stiction"
        if says == "stiction" and sine_pv:
            # Holds of dPV/dt claim a piecewise-linear PV; where PV's half cycles
            # are sinusoidal (the sine beats every trapezoid) the "holds" are the
            # rounded crests of a sinusoidal slope, not a valve holding its flow
            # (measured: linear level loops under sinusoidal loads).
            says = "n/a"
            why += "; but PV's half cycles are sinusoidal, not ramps: the holds are crests of the slope"
        ev.append(_vote("stickslip", says, ss.count, cfg.min_episodes, 1.0, why))
        # The ramp reading is direct evidence only on the samples themselves: on
        # block means a slow swing's crest can pass for a frozen PV.
        ramps = [ep for ep in ss.episodes if ep.stop - ep.start + 1 >= cfg.ramp_samples
                 and abs(ep.op_travel) >= cfg.ramp_travel] if not sine_pv and ss.scale == 1 else []
        if ramps:
            # A long, clean ramp of OP with PV frozen, then a jump the way OP
            # pushed: the ISA ramp test (thesis 3.5.2) read off the record.
            longest = max(ramps, key=lambda ep: ep.stop - ep.start)
            ev.append(_vote("stickslip_ramp", "stiction", abs(longest.op_travel), cfg.ramp_travel, 2.0,
                            f"OP ramped {longest.op_travel:+.3g} % over {longest.stop - longest.start + 1} "
                            f"samples while PV held, then PV jumped {longest.pv_jump:+.3g}"))

    sat = _f(getattr(quality, "saturation_share", 0.0)) if quality is not None else 0.0
    if np.isfinite(sat) and sat >= cfg.max_saturation:
        # OP clipped at its limits is itself a relay in the loop: it squares the
        # cycle and couples its harmonics as a sticky valve does, so the shape
        # tests cannot pin the nonlinearity on the valve (measured: unstable
        # simulated loops clip 21-29 % of the time, sticky ones at most 7 %).
        ev = [_vote(x.test, "n/a", x.value, x.threshold, x.weight,
                    x.reason + f"; but OP sits at a limit for {sat:.0%} of the record: the clipping "
                    "makes this shape, so it does not single out the valve")
              if x.test in SHAPE_TESTS and x.says == "stiction" else x for x in ev]
    pv_frozen = bool(ss is not None and ss.pv_frozen)
    if pv_frozen:
        warnings.append(ss.reason)

    # ------------------------------------------------------------------ size and model check
    S = _f(getattr(quant, "S", np.nan)) if quant is not None else float("nan")
    S_source = "ellipse_cluster" if np.isfinite(S) else ""
    if not np.isfinite(S) and ss_mv is not None and ss_mv.count:
        S, S_source = ss_mv.S, "stickslip_mv"
    ss_counts = any(x.test in ("stickslip", "stickslip_ramp") and x.says == "stiction" for x in ev)
    if not np.isfinite(S) and ss is not None and ss.count and ss_counts:
        # Episodes judged chance holds (coverage gates above) measure no stick band.
        S, S_source = ss.S, "stickslip"
    J = float("nan")
    mc = None
    maybe_sticky = oscillating or (ss is not None and ss.count > 0) or (ss_mv is not None and ss_mv.count > 0)
    # The Hammerstein identification searches S and J jointly (Jelali 2008) and
    # finds J where the ellipse cannot (thesis 4.5.2). It runs before the model
    # check so that the check's baseline starts from the band the fit measured.
    hf = None
    if maybe_sticky and np.isfinite(S) and S > 0 and not pv_frozen:
        hf = _run(failures, "identification", identify_hammerstein, op, pv, loop.ts, S0=S)
        S_id, J_id = (_f(hf.S), _f(hf.J)) if hf is not None else (float("nan"), float("nan"))
        # The fit replays OP through the valve sample by sample: a gap (filled by
        # interpolation) shifts every later stick and slip, so S is refined on
        # gap-free records only (measured: 5 % of OP missing moved the fitted S
        # by up to 30 %, the ellipse's by under 10 %).
        gap_free = bool(np.isfinite(loop.op).all() and np.isfinite(loop.pv).all())
        if gap_free and np.isfinite(S_id) and S_id > 0 and J_id >= cfg.refine_min_j_ratio * S_id:
            # The fundamental-only ellipse reads a sharp PV-OP parallelogram
            # narrow (20-35 % short on slow self-regulating loops); the valve
            # model fitted to the whole record measures the band itself.
            S, S_source = S_id, "identification"
    if cfg.model_check and maybe_sticky and not pv_frozen:
        S0 = S if np.isfinite(S) else 0.0
        mc = _run(failures, "model_check", check_model, loop, S0)
        if mc is not None:
            J = _f(getattr(mc, "J", np.nan))
            S_fit = _f(getattr(mc, "S", np.nan))
            if not np.isfinite(S) and np.isfinite(S_fit):
                S, S_source = S_fit, "model_check"
            slip = [f for f in (getattr(mc, "findings", None) or ()) if getattr(f, "cause", "") == "slip_jump"
                    and _f(getattr(f, "gain", np.nan)) >= cfg.model_slip_min_gain]
            fast_cycle = np.isfinite(ctrl_phase) and abs(ctrl_phase) < 45.0
            if slip and cfg.model_slip_vote == "gated" and fast_cycle:
                slip = []
            if slip and cfg.model_slip_vote != "off":
                # A valve model with a slip jump predicts the held-out PV better,
                # by more than its extra parameter costs (Jelali 2008 style
                # Hammerstein check): the valve jumps. One-sided: a load that also
                # improves the fit does not clear the valve (both can coexist).
                f = slip[0]
                ev.append(_vote("model_slip_jump", "stiction", _f(getattr(f, "gain", np.nan)), 0.0, 1.0,
                                f"model check: {getattr(f, 'evidence', '')} "
                                f"(held-out gain {_f(getattr(f, 'gain', np.nan)):.2f})".strip()))

    verdict, score, reason = decide(tuple(ev), oscillating=oscillating, cfg=cfg, pv_frozen=pv_frozen,
                                    swing_period=swing)
    if "oscillation" in failures and verdict == "no_stiction":
        # Without the oscillation test "no oscillation" is unknown, not shown.
        verdict = "inconclusive"
        reason = f"the oscillation test could not run ({failures['oscillation']})"
    if ss_mv is not None and ss_mv.pv_frozen:
        # The measured valve position never moves while OP travels. If PV does
        # not follow OP either, the valve itself is stuck (a bench test could
        # not say it more directly); if PV follows, the position transmitter is dead.
        follows = abs(float(np.corrcoef(op, pv)[0, 1])) > 0.5 if np.std(pv) > 0 and np.std(op) > 0 else False
        if follows:
            warnings.append("valve position never moves while OP travels, but PV follows OP: "
                            "the position transmitter looks dead")
        else:
            verdict = "stiction"
            reason = ("the valve is stuck: its measured position never moves while OP travels "
                      f"{ss_mv.op_travel_total:.3g} % and PV does not follow")
            warnings.append(reason)
            ev.append(_vote("valve_stuck", "stiction", ss_mv.op_travel_total, 0.0, 2.0, reason))
            score += 2.0

    # ------------------------------------------------------------------ J and advice
    # A sticky valve's slip jump J comes from the identification; its process
    # model is also the one the compensation advice simulates.
    fit = mc
    if verdict == "stiction" and hf is None and np.isfinite(S) and S > 0 and not pv_frozen:
        # S came from the model check alone: identify around it now
        hf = _run(failures, "identification", identify_hammerstein, op, pv, loop.ts, S0=S)
    if verdict == "stiction" and hf is not None and np.isfinite(_f(getattr(hf, "J", np.nan))):
        J = _f(hf.J)
        fit = hf
    comp = None
    if cfg.compensation and verdict == "stiction" and np.isfinite(S) and S > 0:
        comp = _run(failures, "compensation", advise, loop,
                    getattr(fit, "fit", fit), controller, S=S, J=J if np.isfinite(J) else None)

    cause = _cause(verdict, oscillating, mc, ctrl_phase)
    if verdict == "inconclusive" and failures:
        core = {k: v for k, v in failures.items() if k in ("oscillation", "bicoherence", "yamashita")}
        if core:
            reason += "; could not run " + "; ".join(f"{k} ({v})" for k, v in core.items())
    evidence = tuple(
        Evidence(x.test, x.value, x.threshold, x.says, x.weight, x.reason,
                 agrees=(x.says != "n/a" and (x.says == "stiction") == (verdict == "stiction")
                         and verdict != "inconclusive"))
        for x in ev)
    return LoopDiagnosis(loop=loop, verdict=verdict, cause=cause, reason=reason, score=score,
                         evidence=evidence, quality=quality, oscillation=osc, bicoherence=bic,
                         yamashita=yam, quantification=quant, discriminators=dres, stickslip=ss,
                         stickslip_mv=ss_mv, model_check=mc, compensation=comp, S=S, J=J,
                         S_source=S_source,
                         failures=failures, warnings=tuple(dict.fromkeys(warnings)))
