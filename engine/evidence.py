"""The evidence table: one builder per test, each turning a test's result into a vote.

DiagnoseConfig          -- every threshold and weight :func:`engine.diagnose.diagnose` uses
Evidence                -- one row of the table (the test's figure, threshold, vote, weight, why)
bicoherence_evidence    -- Choudhury et al. 2004's NGI/NLI quadratic test
bicoherence_cubic_evidence -- the fundamental phase-locked to 3 f0 (>= 4 cycles per segment)
yamashita_evidence      -- Yamashita 2006's rho3 on OP-MV or OP-PV
horch_evidence          -- Horch 1999's OP-PV cross-correlation
shape_evidence          -- area_ratio, curve_fit_index, op_curve_fit, level_curve_fit,
                           level_kink_kurtosis (the discriminators' own votes)
stickslip_mv_evidence   -- stuck-then-slip episodes of the measured valve position
mv_holds                -- of those, the episodes in which the position really held while OP moved
stickslip_evidence      -- stuck-then-slip episodes on PV (or a level loop's dPV/dt)
stickslip_ramp_evidence -- one long clean OP ramp with PV frozen, then a jump
model_slip_evidence     -- the model check's slip-jump finding
valve_stuck_evidence    -- the measured position never moves while OP travels
linear_relation_evidence -- OP and the error one in-phase linear relation: a witness against
model_witness_evidence  -- a Hammerstein model with a stiction valve against a linear one, held out
silence_linear          -- the readings that need PV to hold while OP travels n/a there
silence_saturated       -- shape tests' stiction votes n/a where OP sits at a limit
silence_symmetric       -- the votes that claim a sinusoid n/a where the cycle's shape refutes one

Each builder reads one test's result and says "stiction", "no_stiction" or
"n/a" with its reason; :func:`engine.diagnose.decide` weighs the votes.
"""

from __future__ import annotations

from collections.abc import Iterable
from dataclasses import dataclass, replace

import numpy as np

from engine.bicoherence import BicoherenceResult
from engine.discriminators import Discrimination
from engine.model_check import ModelCheck
from engine.stickslip import Episode, StickSlipResult
from engine.yamashita import YamashitaResult

__all__ = [
    "DIRECT_TESTS",
    "HOLD_TESTS",
    "SHAPE_TESTS",
    "DiagnoseConfig",
    "Evidence",
    "bicoherence_cubic_evidence",
    "bicoherence_evidence",
    "horch_evidence",
    "linear_relation_evidence",
    "model_witness_evidence",
    "mv_holds",
    "silence_linear",
    "model_slip_evidence",
    "shape_evidence",
    "silence_saturated",
    "silence_symmetric",
    "sp_step_evidence",
    "stickslip_evidence",
    "stickslip_mv_evidence",
    "stickslip_ramp_evidence",
    "valve_stuck_evidence",
    "yamashita_evidence",
]

#: Tests that observe the valve's stick-slip directly (the measured valve
#: position, a long clean OP ramp with PV frozen, setpoint steps answered only
#: once OP has crept through the band): one suffices.
DIRECT_TESTS = ("stickslip_mv", "stickslip_ramp", "sp_step_response")
#: Tests that read stiction off the cycle's shape (nonlinearity, asymmetry,
#: triangle/relay fits, the OP-PV phase): any other relay in the loop, such as
#: OP clipped at its limits, makes the same shape.
#: Readings that need PV to hold while OP travels: where OP follows the error
#: as one in-phase linear relation (proportional-only or averaging control)
#: no such hold can occur, so these read the controller, not the valve. The
#: Hammerstein witness too: its gain is a valve holding through its band while
#: OP travels, and OP fed back in phase from PV alone makes the closed-loop
#: OP -> PV fit uninformative (Ljung 1999, System Identification, sec. 13.4).
HOLD_TESTS = ("stickslip", "stickslip_ramp", "model_slip_jump", "yamashita", "sp_step_response", "model_witness")
SHAPE_TESTS = ("bicoherence", "bicoherence_cubic", "area_ratio", "curve_fit_index", "op_curve_fit", "horch_xcorr",
               "level_curve_fit", "level_kink_kurtosis")


@dataclass(frozen=True)
class DiagnoseConfig:
    """Settings of :func:`engine.diagnose.diagnose` (documented defaults).

    Each threshold names its reason and the measurement that set it; the
    commit that introduced it is given where its message records the
    measurement (``git log -S'<value>' engine/diagnose.py``). "Set with the
    rule" marks a value chosen with the rule's first version, with no
    measurement of its own recorded.

    Attributes
    ----------
    stiction_score : float
        Weighted votes for stiction needed for the "stiction" verdict. Set with
        the rule (9eae956); the ISDB development set has CHEM12 exactly on it.
    min_stiction_tests : int
        Independent tests that must say stiction (never one test's opinion; 9eae956).
    no_stiction_score : float
        Weighted votes (negative) for "no_stiction" of an oscillating loop
        (9eae956; the ISDB development set has CHEM11 exactly on it).
    witness_weight : float
        Smallest weight of a test that counts towards ``min_stiction_tests``
        (half-weight tests add to the score but are not witnesses; 873e091).
    min_episodes : int
        Stuck-then-slip episodes on PV that make the stick-slip test say stiction
        (two: one hold can be chance; set with the rule, 9eae956).
    min_coverage : float
        In an oscillating loop, stick-slip episodes count only when they
        appear in at least this share of the half cycles (85fd83d: a sticky
        valve that drives the cycle sticks at nearly every reversal).
    min_stuck_share : float
        In a loop that does not oscillate, stick-slip episodes count only when
        their stuck phases cover at least this share of the record (75176bf,
        measured: >= 35 % for simulated single slips and stuck-then-slip loops,
        0.9 % for the chance holds of ISDB PAP7, an external disturbance).
    tracking_hold_sigmas : float
        In a loop that does not oscillate and records SP, two or more holds
        all with PV at SP within this many of PV's noise standard deviations
        (:meth:`engine.stickslip.StickSlipResult.hold_offset`) are the
        controller tracking a load, and the stick-slip rows say n/a (issue 17:
        healthy drifting loops; measured on the development offsets
        11000-13000: healthy c_drift holds 1.5-2.7, sticky loops' holds
        mostly > 10, a few sticky "control" loops 1-2.6 that other rows find).
    witness_explains_nrmse : float
        A model witness saying stiction whose stiction model predicts the
        validation PV to this NRMSE (R^2 >= 0.51) confirms a triangular PV
        cycle is no sinusoid (:func:`silence_witnessed`).
    max_saturation : float
        Where OP sits at a limit for at least this share of the record, the
        shape tests' stiction votes are silenced (8450d52: the clipping is a
        relay of its own; measured: unstable simulated loops 21-29 %, sticky
        ones <= 7 %).
    model_slip_vote : str
        "gated" (default): the model check's slip-jump finding votes for
        stiction unless the identified PI is proportional-dominant at the cycle
        (|phase| < ``proportional_phase``: a loop cycling at its crossover,
        whose sharp reversals a fitted jump can mimic -- seen on simulated
        aggressive loops, 42166d0); "always"; "off".
    model_slip_min_gain : float
        The slip-jump finding votes only where its held-out gain reaches this
        (measured: a linear FOPDT loop under a 200 s sinusoidal load gained
        0.11 from a fitted jump; the ISDB sticky loops' slip findings gain
        0.30-0.69; eb7843d).
    model_slip_weight : float
        Weight of the slip-jump finding: one test's vote (42166d0).
    proportional_phase : float
        Degrees: an identified PI whose phase at the cycle is within this of
        zero is proportional-dominant there (a PI's phase runs from 0,
        proportional, to -90, integral; 45 is where both actions are equal).
        Gates the slip-jump vote (``model_slip_vote``) and names the cause
        "tuning" rather than "external_disturbance" (9eae956, 42166d0).
    pi_phase_range : (float, float)
        Degrees: the fit of OP on the error is read as a PI only where its
        phase at the cycle lies in this range ([-90, 0] with 10 and 15 deg of
        slack for noise); outside it the fit failed (feedforward, cascade, a
        logged SP missing) and the cause is "unknown" (825e600).
    horch_gate : bool
        Silence Horch's test where the identified PI is integral-dominant at
        the cycle (|phase| > 60 deg): OP = -C(jw) PV for any cycle, so the
        cross-correlation is then odd whatever the cause. Measured: without the
        gate the test calls external sinusoids on the thesis loop odd and more
        simulated disturbance loops end inconclusive; on ISDB the gate costs
        nothing (bench_isdb; e91af79).
    horch_odd_weight, horch_even_weight : float
        Weights of Horch's "stiction" and "no_stiction" votes.
    bicoherence_weight : float
        Weight of a nonlinear bicoherence (a rejection of linearity; 9eae956).
    linear_bicoherence_weight : float
        Weight of a linear bicoherence: a failure to reject on a finite record
        (few averaged segments on 1000 samples) is half the evidence of a
        rejection (9eae956).
    yamashita_mv_weight : float
        Weight of Yamashita's test on OP-MV, times its trust: a measured valve
        position sees the stuck valve directly (9eae956).
    yamashita_pv_weight : float
        Weight on OP-PV, times its trust: the process lag both hides and fakes
        stuck patterns (noise on a lagging PV gives rho3 ~ 0.5 on healthy loops;
        873e091).
    direct_weight : float
        Weight of a direct observation of the fault (:data:`DIRECT_TESTS` and
        the stuck valve): two tests' worth, so one reaches ``stiction_score``
        (stickslip_mv 9eae956, stickslip_ramp bd8b79f, valve_stuck 30fb5b6,
        sp_step_response: issue 17).
    ramp_samples, ramp_travel : int, float
        An episode whose stuck phase lasts at least ``ramp_samples`` with OP
        travelling at least ``ramp_travel`` % is a direct reading of stiction
        (an ISA ramp test in the record) and counts as a direct test (bd8b79f).
    follows_correlation : float
        With the valve position frozen while OP travels, PV "follows OP" (so
        the position transmitter, not the valve, is dead) where
        |corr(OP, PV)| exceeds this (0a14565; set with the rule).
    level_min_crossings : int
        ACF zero crossings that judge a level loop's oscillation (the detector's
        default 5 elsewhere): behind an integrator a sticky valve's cycle is
        slow (two integrators in the loop), and 4 judge it from about 2.3
        cycles (6e0a0b7, measured on the level sweep: sticky loops found
        62 -> 68, no false alarm; named in 0cef09b).
    level_jump_bands : float
        Slip size (hold band widths) a level loop's held slope (the w-sample
        mean of dPV/dt) must change by; the detector's default is 2. Measured at
        1.5: sticky level loops found 79 -> 91 of 120 on the level sweep and
        61 -> 79 of 128 on the development set (bench_isdb --suite dev_level),
        no false alarm among their 144 and 96 healthy loops (e852e71). Not on PV itself:
        there the crest of a slow sinusoidal swing then passes for a hold and a
        slip (sinusoid sweep: 1 false alarm, 6 more inconclusive).
    slope_windows_per_cycle : float
        A level loop's dPV/dt is averaged over its cycle (the regular
        oscillation's period, else the slow swing's) divided by this, at least
        ``min_slope_window`` samples: a held flow shows as a held slope once
        the window smooths the noise, and a slip still shows within a tenth of
        the cycle (6e0a0b7: the slope window a tenth of the swing).
    min_slope_window : int
        Smallest such window, samples (a 3-sample mean: the least smoothing
        that still differs from dPV/dt itself; 6e0a0b7).
    no_period_slope_window : int
        Samples over which dPV/dt of a level loop is averaged when neither a
        regular oscillation nor a slow swing gives a period: the valve's held
        flow shows as a held slope only once the slope's noise
        (sqrt(2) sigma_pv / w) is well below the steps a slip makes (measured on
        the level sweep, bench_isdb --suite sweep_level: sticky loops found 37
        at 5 samples, 45 at 15, 49 at 20, 52 at 30 -- where a sinusoidal load's
        crest first passes for a held slope: 1 false alarm; 7240da7).
    min_samples : int
        Jointly finite PV and OP samples below which the loop is not analysed
        (the tests need cycles; set with the rule, 9eae956).
    min_frozen_samples : int
        Jointly finite samples on which an unusable record is still checked for
        PV frozen while OP travels (9eae956).
    min_mv_samples : int
        Finite MV samples for Yamashita's test to run on OP-MV rather than
        OP-PV (Yamashita's own minimum record; 9eae956).
    band_floor, band_around_fundamental : float, (float, float)
        Without a bicoherence band the quantification filters OP and PV in
        ``[max(band_floor, lo f0), min(0.5, hi f0)]``: 0.004 cycles/sample is
        Choudhury's lower Wiener-filter boundary (thesis 4.5.1 step 2), half to
        twice the fundamental holds the cycle and drops its harmonics (9eae956).
    linear_relation_threshold : float
        Line R^2 and in-phase coherence of OP on the control error (both
        smoothed over a tenth of the cycle) at which OP and PV move as one
        linear relation (:func:`engine.discriminators.linear_relation`).
        Measured on the development family (bench/dev_family.py, 8 loops a
        class): proportional-only level loops 1.00, averaging ones 0.77-0.94,
        sticky limit cycles 0.02-0.80 except two proportional-dominant fast
        cycles (Kc 2.9 and 4.5) at 0.94; healthy loops under loads 0.00-0.97.
        0.95 therefore takes the proportional-only loops and leaves the
        averaging ones, which a PI proportional-dominant at its cycle cannot
        be told from, to the other tests.
    linear_relation_swing_coherence : float
        On a record under two cycles of its swing, the in-phase coherence of
        OP on the control error at which the controller's proportional action
        moves OP (averaging control) rather than integral action ramping it
        while PV holds (``swing_coherence`` of
        :func:`engine.discriminators.linear_relation`): development family,
        offsets 11000-13000, sticky swings 0.03-0.28, averaging 0.42-1.0.
        Read only with a recorded setpoint (without it the "error" is PV
        about its mean, and unrecorded setpoint steps make OP follow PV in
        phase through the process gain whatever the valve) and not on a level
        loop (behind an integrator a stuck valve ramps PV instead of holding
        it, and OP follows that ramp in phase: a slow sticky level loop, Kc
        0.5 and Ti 100 s over 1000 samples, S 8 and J 4, reads 0.95-0.96).
    linear_relation_weight : float
        Weight of its "no_stiction" vote (one test's; it also silences
        :data:`HOLD_TESTS`, which is where its strength lies).
    mv_hold_share : float
        A valve-position episode is a hold only where the position moved less
        than this share of OP's travel over the stuck phase (a healthy valve's
        position follows OP; measured on the development family,
        bench/dev_family.py: healthy class-bh loops had "holds" of +-0.06-0.11 %
        while OP moved 0.09-0.19 %, sticky loops' positions held within
        +-0.01-0.4 % while OP moved 0.9-6.5 %; half is set with the rule).
    model_witness_min_gain : float
        The model-based witness (:func:`engine.discriminators.model_witness`,
        issue 17 deliverable 1) says stiction where the Hammerstein model with a
        stiction valve cuts the linear OP -> PV model's validation RMS error by
        this share. Set with the rule (a tenth: well above the few per cent an
        extra parameter pair buys on held-out data); weighed by the calibrated
        probability (bench/calibrate_probability.py), which fits its coefficient.
    model_witness_min_S_sigmas : float
        ... and its fitted S reaches this many of OP's noise standard deviations
        (a band within OP's own +-3 sigma chatter is what noise alone fits; set
        with the rule).
    model_witness_min_S : float
        ... and at least this band, % of span: the EnTech (1998) control-valve
        dynamic specification's resolution, 0.5 %; a valve within it is no
        fault to report (measured on the development family, bench/dev_family.py:
        it removes healthy setpoint-step loops fitted S 0.05-0.24 %; every sticky
        loop the witness found had S >= 1.2 %).
    model_witness_min_travel_sigmas : float
        OP's travel (1st-99th percentile of the fit part) in noise standard
        deviations below which the witness is n/a: a valve never driven through a
        band cannot be told from a linear one (set with the rule).
    model_witness_linear_nrmse, model_witness_max_gain_against : float
        The witness says no_stiction where the linear model predicts the
        validation PV to this NRMSE and the stiction valve gains at most the
        second figure: OP and PV one linear dynamic relation (issue 17
        deliverable 2; set with the rule).
    model_witness_weight : float
        Weight of its votes in the rule-based score (one test's).
    refine_min_j_ratio : float
        The Hammerstein identification (run for every oscillating loop, or one
        with stuck-then-slip episodes) replaces the ellipse/cluster S only
        where it also finds the slip, J >= this share of its
        S: a fit that settles on J ~ 0 has fallen into the dead-band-like
        local minimum (a wrong, near-pure-delay process), where neither its S
        nor its J is credible; records with gaps keep the ellipse S (see
        :func:`engine.diagnose.diagnose`). Measured on 60 simulated slow FOPDT and
        second-order loops: median |S error| 24 % (ellipse/cluster) -> 14 %,
        within 20 % on 38 instead of 5; on the 10 thesis Table 4.5/4.6 cases
        median 4 % -> 0.2 %, every case within 1 % (4a32671). Not applied
        where the identification started from the OP travel to PV's
        reversals ("pv_reversals"): from that seed its S was within 15 % on
        11 of 17 development loops where J < 0.2 S, the seed's on 6
        (bench/dev_quant.py --per-class 16 --friction-per-cell 3).
    ellipse_min_travel_share : float
        Without MV the ellipse/cluster S (thesis 4.5) seeds the
        identification where it is at least this share of the OP travel to
        PV's reversals (engine.quantify.reversal_travel), else that travel
        does. A chord at mean PV near the travel is a fast loop's (the
        thesis loop: 0.79-0.94, the ellipse within 8 % of S and the travel
        13-33 % high by the OP travel over the dead time); a lagging loop's
        chord reads S short (0.3-0.6 of the travel, which is within 15 % on
        first-order loops; tests/engine/test_quantify_travel.py).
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
    tracking_hold_sigmas: float = 3.0
    witness_explains_nrmse: float = 0.7
    max_saturation: float = 0.15
    model_slip_vote: str = "gated"
    model_slip_min_gain: float = 0.15
    model_slip_weight: float = 1.0
    proportional_phase: float = 45.0
    pi_phase_range: tuple[float, float] = (-100.0, 15.0)
    horch_gate: bool = True
    horch_odd_weight: float = 1.0
    horch_even_weight: float = 1.0
    bicoherence_weight: float = 1.0
    linear_bicoherence_weight: float = 0.5
    yamashita_mv_weight: float = 2.0
    yamashita_pv_weight: float = 0.5
    direct_weight: float = 2.0
    ramp_samples: int = 60
    ramp_travel: float = 0.5
    follows_correlation: float = 0.5
    level_min_crossings: int = 4
    level_jump_bands: float = 1.5
    slope_windows_per_cycle: float = 10.0
    min_slope_window: int = 3
    no_period_slope_window: int = 20
    min_samples: int = 50
    min_frozen_samples: int = 20
    min_mv_samples: int = 50
    band_floor: float = 0.004
    band_around_fundamental: tuple[float, float] = (0.5, 2.0)
    linear_relation_threshold: float = 0.95
    linear_relation_swing_coherence: float = 0.75
    linear_relation_weight: float = 1.0
    mv_hold_share: float = 0.5
    model_witness_min_gain: float = 0.1
    model_witness_min_S_sigmas: float = 6.0
    model_witness_min_S: float = 0.5
    model_witness_min_travel_sigmas: float = 10.0
    model_witness_linear_nrmse: float = 0.5
    model_witness_max_gain_against: float = 0.02
    model_witness_weight: float = 1.0
    refine_min_j_ratio: float = 0.2
    ellipse_min_travel_share: float = 0.75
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
        Weight of its vote in :func:`engine.diagnose.decide`.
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


def _vote(test: str, says: str, value: float, threshold: float, weight: float, reason: str) -> Evidence:
    return Evidence(test, float(value), float(threshold), says, float(weight), reason)


def bicoherence_evidence(bic: BicoherenceResult, *, integrating: bool, cfg: DiagnoseConfig) -> Evidence:
    """The bicoherence row: quadratic phase coupling of the control error says
    stiction, none says no.

    Notes
    -----
    Choudhury, Shah and Thornhill (2004) call a record nonlinear when NGI > 0
    and NLI > 0 (thesis 4.5.1 step 1: quadratic phase coupling). Both indices
    are referred to the estimator's chi-squared null (Hinich 1982) rather than
    the printed thresholds (see :func:`engine.bicoherence.bicoherence_test`).
    The 3 f0 coupling test has its own row (:func:`bicoherence_cubic_evidence`).
    """
    rule = ("quadratic phase coupling, NGI > 0 and NLI > 0 against the chi-squared null "
            "(Choudhury et al. 2004, nulls after Hinich 1982)" if bic.quadratic else
            "no quadratic phase coupling (Choudhury et al. 2004)")
    why = (f"NGI {bic.ngi:.3f}, NLI {bic.nli:.3f}: control error is "
           f"{'nonlinear' if bic.quadratic else 'linear'} ({rule})")
    says = "stiction" if bic.quadratic else "no_stiction"
    if integrating and not bic.quadratic:
        # Behind an integrator a sticky valve's cycle is a symmetric triangle,
        # whose bicoherence vanishes as a sine's does (measured on the level
        # sweep: NLI median -0.22 for sticky and healthy loops alike).
        says = "n/a"
        why += "; but a level loop's stiction cycle is symmetric, so linear is no evidence against it"
    weight = cfg.bicoherence_weight if bic.quadratic else cfg.linear_bicoherence_weight
    return _vote("bicoherence", says, bic.nli, bic.nli_threshold, weight, why)


def bicoherence_cubic_evidence(bic: BicoherenceResult, cfg: DiagnoseConfig) -> Evidence:
    """The 3 f0 row: the fundamental phase-locked to its third harmonic says
    stiction; no coupling, or too few cycles per segment, says n/a.

    Notes
    -----
    A half-wave-symmetric stiction cycle (odd harmonics only) has a zero
    bispectrum, so the quadratic test misses it; its fundamental is locked to
    3 f0 (tricoherence at (f0, f0, f0), Collis et al. 1998; LoopScope's test, not
    Choudhury et al. 2004's). Tested with >= 4 cycles per segment and outside
    the fundamental's Hann main lobe (:data:`engine.bicoherence.MIN_CUBIC_CYCLES`).
    A sine has no 3 f0 content, but neither has a triangle much (1/9): no
    coupling is no evidence against.
    """
    if not bic.cubic_applicable:
        return _vote("bicoherence_cubic", "n/a", float("nan"), bic.harmonic_threshold, cfg.bicoherence_weight,
                     f"3 f0 coupling not applicable: {bic.cubic_reason}")
    says = "stiction" if bic.cubic else "n/a"
    why = (f"tricoherence of f0 with 3 f0 {bic.harmonic_coupling:.3f} "
           f"{'>' if bic.cubic else '<='} {bic.harmonic_threshold:.3f} at {bic.cubic_cycles:.1f} cycles "
           f"per segment: f0 {'is' if bic.cubic else 'is not'} phase-locked to its third harmonic")
    return _vote("bicoherence_cubic", says, bic.harmonic_coupling, bic.harmonic_threshold,
                 cfg.bicoherence_weight, why)


def yamashita_evidence(yam: YamashitaResult, *, oscillating: bool, cfg: DiagnoseConfig) -> Evidence | None:
    """Yamashita's rho3 (thesis eq. 4.9) against the result's own threshold.

    On OP-PV the stuck pattern is also made by process lag: it counts only for
    an oscillating loop (thesis 4.4.1: detection in oscillating loops), and a
    low rho3 there is no evidence against stiction (process lag keeps PV moving
    while the valve is stuck, hiding the pattern). None where it does not count.
    """
    if yam.pair == "op-pv" and not oscillating:
        return None
    rho3 = float(yam.rho3)
    trust = float(yam.trust) if np.isfinite(yam.trust) else 1.0
    weight = (cfg.yamashita_mv_weight if yam.pair == "op-mv" else cfg.yamashita_pv_weight) * trust
    says = "n/a" if not np.isfinite(rho3) else ("stiction" if rho3 > yam.threshold else "no_stiction")
    if yam.trust == 0.0:  # too few moving samples: the result decided nothing
        return _vote("yamashita", "n/a", rho3, yam.threshold, 0.0,
                     f"rho3 not judged on {yam.pair}: {yam.n_moving} moving samples (too few to decide)")
    if yam.pair == "op-pv" and says == "no_stiction":
        says = "n/a"
    return _vote("yamashita", says, rho3, yam.threshold, weight,
                 f"rho3 = {rho3:.3f} on {yam.pair} (stuck-pattern share; > {yam.threshold:g} stiction)")


def horch_evidence(d: Discrimination, cfg: DiagnoseConfig) -> Evidence:
    """Horch (1999): odd OP-PV cross-correlation says stiction, even says no."""
    weight = {"stiction": cfg.horch_odd_weight, "no_stiction": cfg.horch_even_weight}.get(d.says, 1.0)
    return _vote("horch_xcorr", d.says, d.value, d.threshold[1], weight, d.reason)


def shape_evidence(test: str, d: Discrimination) -> Evidence:
    """A shape discriminator's own vote at unit weight: area_ratio (Singhal &
    Salsbury 2005), curve_fit_index (Rossi & Scali 2005), op_curve_fit (He et
    al. 2007), level_curve_fit and level_kink_kurtosis (integrating loops)."""
    return _vote(test, d.says, d.value, d.threshold[1], 1.0, d.reason)


def mv_holds(op: np.ndarray, mv: np.ndarray, ss_mv: StickSlipResult, cfg: DiagnoseConfig) -> int:
    """Valve-position episodes in which the valve really held: its position moved
    less than ``mv_hold_share`` of OP's travel over the stuck phase (ends averaged
    over a fifth of the phase). MV and OP are both % of span and a healthy valve's
    position follows OP, so a "hold" within MV's band while OP moves little more
    than that band is the band, not the valve."""
    start, stop, _ = ss_mv.columns
    k = np.maximum(1, (stop - start + 1) // 5)
    mv, op = np.asarray(mv, dtype=float), np.asarray(op, dtype=float)
    held = 0
    # one row of k samples per episode end, for each end length k at once (a day's
    # record: thousands of episodes, a few dozen lengths); each row's mean is
    # the same pairwise sum as the slice's own
    for kk in np.unique(k):
        i = k == kk
        ends = stop[i] - kk + 1
        d = {}
        for name, x in (("mv", mv), ("op", op)):
            rows = np.lib.stride_tricks.sliding_window_view(x, int(kk))
            d[name] = np.mean(rows[ends], axis=1) - np.mean(rows[start[i]], axis=1)
        held += int(np.count_nonzero((np.abs(d["op"]) > 0) & (np.abs(d["mv"]) <= cfg.mv_hold_share * np.abs(d["op"]))))
    return held


def stickslip_mv_evidence(ss_mv: StickSlipResult, cfg: DiagnoseConfig, held: int | None = None) -> Evidence:
    """Episodes of the measured valve position: a direct observation of the valve.

    ``held``: the episodes in which the position moved under ``mv_hold_share``
    of OP's travel (:func:`mv_holds`; all of them where not given)."""
    held = ss_mv.count if held is None else held
    why = "valve position: " + ss_mv.reason
    if ss_mv.count >= cfg.min_episodes and held >= cfg.min_episodes:
        says = "stiction"
    elif ss_mv.count >= cfg.min_episodes:
        says = "n/a"
        why += (f"; but in only {held} of them did the position move under {cfg.mv_hold_share:.0%} of OP's "
                "travel: it followed OP within its own band, no hold")
    elif ss_mv.count == 0 and not ss_mv.pv_frozen and ss_mv.op_travel_total > 0:
        says = "no_stiction"
    else:
        says = "n/a"
    return _vote("stickslip_mv", says, held, cfg.min_episodes, cfg.direct_weight, why)


def _stuck_samples(episodes: Iterable[Episode]) -> int:
    return sum(ep.stop - ep.start + 1 for ep in episodes)


def _tracking(hold_offset: float, cfg: DiagnoseConfig) -> bool:
    """Every hold sits at SP within ``cfg.tracking_hold_sigmas`` of PV's noise:
    the controller following a load, not a valve holding PV off SP."""
    return bool(np.isfinite(hold_offset) and hold_offset < cfg.tracking_hold_sigmas)


_TRACKING_NOTE = ("; but in every hold PV sits at SP within its noise (largest |median SP - PV| {:.2g} noise sd): "
                  "the controller following a drifting load with a moving valve, not a valve stuck off SP")


def stickslip_evidence(ss: StickSlipResult, *, oscillating: bool, period: float, n: int,
                       sine_pv: bool, cfg: DiagnoseConfig, hold_offset: float = float("nan")) -> Evidence:
    """Stuck-then-slip episodes on PV: ``min_episodes`` or more say stiction
    unless the coverage gates call them chance holds.

    Parameters
    ----------
    ss : StickSlipResult
        Episodes on PV (on dPV/dt for a level loop), PV not frozen.
    oscillating, period : bool, float
        The oscillation test's finding and period (samples).
    n : int
        Samples of the record.
    sine_pv : bool
        A level loop whose PV half cycles are sinusoidal (level_curve_fit says
        no_stiction): the "holds" of dPV/dt are the crests of a sinusoidal slope.
    cfg : DiagnoseConfig
    hold_offset : float
        :meth:`engine.stickslip.StickSlipResult.hold_offset` (NaN: not read):
        below ``cfg.tracking_hold_sigmas`` every hold has PV at SP.
    """
    says = "stiction" if ss.count >= cfg.min_episodes else "n/a"
    why = ss.reason
    if says == "stiction" and oscillating and np.isfinite(period) and period > 0:
        # A sticky valve that drives the cycle sticks at (nearly) every
        # reversal; a handful of episodes among hundreds of half cycles is
        # chance, not the cause of this oscillation.
        coverage = ss.count / (2.0 * n / period)
        if coverage < cfg.min_coverage:
            says = "n/a"
            why += (f"; but only {coverage:.1%} of the {2.0 * n / period:.0f} half cycles "
                    "show one: not what drives this oscillation")
    elif says == "stiction" and not oscillating:
        # Without a limit cycle a sticky valve shows itself by holding PV
        # while OP winds up through S, for a visible share of the record;
        # brief holds covering a sliver of it are chance coincidences of
        # noise and small loads with OP's wander, not a valve that sticks.
        stuck = _stuck_samples(ss.episodes) / float(max(n, 1))
        if stuck < cfg.min_stuck_share:
            says = "n/a"
            why += (f"; but PV holds in them for only {stuck:.1%} of the record (a sticky valve "
                    f"without a limit cycle is stuck for >= {cfg.min_stuck_share:.0%}): chance holds")
    if says == "stiction" and sine_pv:
        # Holds of dPV/dt claim a piecewise-linear PV; where PV's half cycles
        # are sinusoidal the "holds" are the rounded crests of a sinusoidal
        # slope, not a valve holding its flow (measured: linear level loops
        # under sinusoidal loads).
        says = "n/a"
        why += "; but PV's half cycles are sinusoidal, not ramps: the holds are crests of the slope"
    if says == "stiction" and _tracking(hold_offset, cfg):
        says = "n/a"
        why += _TRACKING_NOTE.format(hold_offset)
    return _vote("stickslip", says, ss.count, cfg.min_episodes, 1.0, why)


def stickslip_ramp_evidence(ss: StickSlipResult, *, sine_pv: bool, cfg: DiagnoseConfig,
                            hold_offset: float = float("nan")) -> Evidence | None:
    """A long, clean ramp of OP with PV frozen, then a jump the way OP pushed:
    the ISA ramp test (thesis 3.5.2) read off the record. None without one.

    Read on the samples themselves only: on block means a slow swing's crest
    can pass for a frozen PV. n/a where every hold has PV at SP
    (``hold_offset`` under ``cfg.tracking_hold_sigmas``, :func:`stickslip_evidence`).
    """
    if sine_pv or ss.scale != 1:
        return None
    start, stop, travel = ss.columns
    length = stop - start + 1
    ramp = (length >= cfg.ramp_samples) & (np.abs(travel) >= cfg.ramp_travel)
    if not ramp.any():
        return None
    # the first of the longest ramps (argmax returns the first maximum)
    longest = ss.episodes[int(np.argmax(np.where(ramp, length, -1)))]
    why = (f"OP ramped {longest.op_travel:+.3g} % over {longest.stop - longest.start + 1} "
           f"samples while PV held, then PV jumped {longest.pv_jump:+.3g}")
    if _tracking(hold_offset, cfg):
        return _vote("stickslip_ramp", "n/a", abs(longest.op_travel), cfg.ramp_travel, cfg.direct_weight,
                     why + _TRACKING_NOTE.format(hold_offset))
    return _vote("stickslip_ramp", "stiction", abs(longest.op_travel), cfg.ramp_travel, cfg.direct_weight, why)


def sp_step_evidence(d: Discrimination, cfg: DiagnoseConfig) -> Evidence:
    """Setpoint steps answered late while OP crept: the ISA step test read off
    the record, a direct reading of S (:func:`engine.discriminators.setpoint_step_response`)."""
    return _vote("sp_step_response", d.says, d.value, d.threshold[1], cfg.direct_weight, d.reason)


def model_slip_evidence(mc: ModelCheck, *, ctrl_phase: float, cfg: DiagnoseConfig) -> Evidence | None:
    """The model check keeps a slip jump J > 0: a valve model with a jump
    predicts the held-out PV better by more than its extra parameter costs
    (Jelali 2008 style Hammerstein check). One-sided: a load that also improves
    the fit does not clear the valve (both can coexist). None where it does not vote.
    """
    # the vote reads the validation gain (the test part's gain is reported only)
    slip = [f for f in mc.findings if f.cause == "slip_jump" and f.gain_validation >= cfg.model_slip_min_gain]
    fast_cycle = bool(np.isfinite(ctrl_phase) and abs(ctrl_phase) < cfg.proportional_phase)
    if not slip or cfg.model_slip_vote == "off" or (cfg.model_slip_vote == "gated" and fast_cycle):
        return None
    f = slip[0]
    return _vote("model_slip_jump", "stiction", f.gain_validation, 0.0, cfg.model_slip_weight,
                 f"model check: {f.evidence} (validation gain {f.gain_validation:.2f}, "
                 f"test gain {f.gain:.2f})".strip())


def valve_stuck_evidence(ss_mv: StickSlipResult, cfg: DiagnoseConfig) -> Evidence:
    """The measured valve position never moves while OP travels and PV does
    not follow OP: the valve itself is stuck (a bench test could not say it
    more directly)."""
    reason = ("the valve is stuck: its measured position never moves while OP travels "
              f"{ss_mv.op_travel_total:.3g} % and PV does not follow")
    return _vote("valve_stuck", "stiction", ss_mv.op_travel_total, 0.0, cfg.direct_weight, reason)


def _silence(evidence: list[Evidence], tests: Iterable[str], vote: str, note: str,
             *, keep_mv: bool = False) -> list[Evidence]:
    """The ``vote`` rows of ``tests`` set to n/a with ``note`` appended to their
    reason (the one way every silencing rule below rewrites the evidence);
    ``keep_mv`` leaves the readings of the measured valve position (op-mv) alone."""
    tests = frozenset(tests)
    return [replace(x, says="n/a", reason=x.reason + note)
            if x.test in tests and x.says == vote and not (keep_mv and "op-mv" in x.reason) else x
            for x in evidence]


def silence_saturated(evidence: list[Evidence], saturation_share: float, cfg: DiagnoseConfig) -> list[Evidence]:
    """The shape tests' stiction votes set to n/a where OP sits at a limit for
    ``max_saturation`` of the record or more: OP clipped at its limits is itself
    a relay in the loop, squaring the cycle and coupling its harmonics as a
    sticky valve does (measured: unstable simulated loops clip 21-29 % of the
    time, sticky ones at most 7 %)."""
    if not (np.isfinite(saturation_share) and saturation_share >= cfg.max_saturation):
        return evidence
    note = (f"; but OP sits at a limit for {saturation_share:.0%} of the record: the clipping "
            "makes this shape, so it does not single out the valve")
    return _silence(evidence, SHAPE_TESTS, "stiction", note)


#: Tests whose "no_stiction" claims a sinusoidal (or at least not a half-wave
#: symmetric, piecewise-linear) cycle: the quadratic bicoherence (a zero
#: bispectrum), the area ratio (R = 1), He et al.'s OP fit (a rounded OP) and
#: Horch's even cross-correlation.
SINE_CLAIMS = ("bicoherence", "area_ratio", "op_curve_fit", "horch_xcorr")


def silence_symmetric(evidence: list[Evidence], *, ctrl_phase: float = float("nan"),
                      cfg: DiagnoseConfig | None = None) -> list[Evidence]:
    """The "no_stiction" votes that claim a sinusoid set to n/a where the data
    show the cycle is not one.

    Notes
    -----
    The quadratic bicoherence reads even harmonics only: a cycle with odd
    harmonics alone (half-wave symmetric: a triangle, a square) has a zero
    bispectrum, so its "linear" is no evidence against stiction where the
    3 f0 row finds the fundamental phase-locked to its third harmonic
    (:func:`bicoherence_cubic_evidence`; Collis et al. 1998). Behind an
    integrating or lag-dominant process a sticky valve makes exactly such a
    symmetric cycle: PV a triangle, so the error's area ratio is 1 (Singhal &
    Salsbury 2005's R tells a relay response from a sinusoid only on a
    self-regulating process), the bispectrum zero, the OP-PV cross-correlation
    even (Horch 1999: the test is for self-regulating processes). So where
    PV's half cycles fit a triangle or relay better than a sine
    (``curve_fit_index`` says stiction) and a second, independent reading
    confirms the cycle is no sinusoid -- the 3 f0 coupling, or OP's own half
    cycles, free of the process lag, fitting a triangle better than a sine
    (``op_curve_fit``, He et al. 2007; only where the identified PI is
    integral-dominant at the cycle, ``ctrl_phase`` at least
    ``cfg.proportional_phase`` from zero, and OP does not follow the error as
    one in-phase linear relation: else OP is PV's scaled copy, its shape no
    second reading -- measured: aggressively tuned healthy loops of the
    development family, bench/dev_family.py) -- those tests' "no" reads a
    sinusoid the data refute. Measured on the test family's development
    offsets 11000, 12000 and 13000 (issue 17, bench/missed_sticky.py; with the
    model witness's n/a where its stiction fit missed): sticky loops called
    stiction 482 -> 497 of 786 (integrating 45 -> 50 of 120, lag-dominant
    98 -> 104 of 201, He valves 128 -> 136 of 228), no healthy loop's verdict
    changed (294).
    """
    says = {x.test: x.says for x in evidence}
    cubic = says.get("bicoherence_cubic") == "stiction"
    triangle = says.get("curve_fit_index") == "stiction"
    # OP is a second reading only where the controller's integral shapes it: a
    # PI proportional-dominant at the cycle (|phase| < proportional_phase; the
    # phase unknown counts as such) or OP one in-phase linear relation with
    # the error makes OP a scaled copy of PV, whose shape it then repeats
    limit = (cfg or DiagnoseConfig()).proportional_phase
    integral_shaped = bool(np.isfinite(ctrl_phase) and abs(ctrl_phase) >= limit)
    op_triangle = (says.get("op_curve_fit") == "stiction" and integral_shaped
                   and says.get("linear_relation") != "no_stiction")
    if not (cubic or (triangle and op_triangle)):
        return evidence
    shown = triangle and (cubic or op_triangle)
    tests = SINE_CLAIMS if shown else ("bicoherence",)
    why = []
    if cubic:
        why.append("f0 is phase-locked to its third harmonic (a half-wave-symmetric nonlinear cycle, zero bispectrum)")
    if shown:
        why.append("PV's half cycles are triangles or relays" + (", and so are OP's" if op_triangle else "")
                   + ", as a sticky valve behind an integrating or lag-dominant process makes them")
    note = "; but " + " and ".join(why) + ": this reading claims a sinusoid the data refute"
    return _silence(evidence, tests, "no_stiction", note)


def silence_witnessed(evidence: list[Evidence], *, nrmse_stiction: float, cfg: DiagnoseConfig) -> list[Evidence]:
    """The "no_stiction" votes that claim a sinusoid (:data:`SINE_CLAIMS`) set to
    n/a where PV's half cycles fit a triangle or relay better than a sine
    (``curve_fit_index`` says stiction) and the model witness, an independent
    reading, finds a stiction valve that predicts held-out PV (its validation
    NRMSE at most ``cfg.witness_explains_nrmse``).

    Notes
    -----
    Behind an integrating or lag-dominant process a sticky valve makes a
    half-wave-symmetric triangle: the error's area ratio 1, a zero bispectrum,
    an even OP-PV cross-correlation (:func:`silence_symmetric`), all read as
    "a sinusoid, so linear". A Hammerstein model whose valve holds through S
    and that predicts most of the held-out PV (Jelali 2008; Choudhury et al.
    2008) shows the cycle comes through a nonlinear valve, which those
    readings' linear sinusoid cannot be. Where the stiction model predicts
    held-out PV no better than its mean (an external load drives PV, e.g. a
    narrow-band load on a healthy loop) it shows nothing and nothing is silenced;
    nor where the measured valve position is seen following OP without a hold
    (``stickslip_mv`` says no): the valve the model posits is measured moving.
    Measured on the test family's development offsets 11000, 12000 and 13000
    (with the tracking gate of :func:`stickslip_evidence`; bench/missed_sticky.py):
    sticky loops called stiction 578 -> 589 of 786 (integrating 58 -> 66 of
    120), false alarms 12 -> 9 of 294, inconclusive 114 -> 109 of 1080.
    """
    says = {x.test: x.says for x in evidence}
    if not (says.get("curve_fit_index") == "stiction" and says.get("model_witness") == "stiction"
            and np.isfinite(nrmse_stiction) and nrmse_stiction <= cfg.witness_explains_nrmse
            and says.get("stickslip_mv") != "no_stiction"):
        return evidence
    note = (f"; but PV's half cycles are triangles or relays and a stiction valve predicts held-out PV "
            f"(validation NRMSE {nrmse_stiction:.2f}): this reading claims a sinusoid the data refute")
    return _silence(evidence, SINE_CLAIMS, "no_stiction", note)


def linear_relation_evidence(d: Discrimination, cfg: DiagnoseConfig) -> Evidence:
    """OP and the control error one in-phase linear relation (a straight line in
    the PV-OP plane, coherent at the loop's frequencies): a witness against
    stiction, never for it (:func:`engine.discriminators.linear_relation`)."""
    # the test's own threshold: the line's (cfg.linear_relation_threshold), or
    # on a record under two swings the in-phase coherence's
    thr = float(d.threshold[0]) if np.isfinite(d.threshold[0]) else cfg.linear_relation_threshold
    says = "no_stiction" if d.says == "no_stiction" and np.isfinite(d.value) and d.value >= thr else "n/a"
    return _vote("linear_relation", says, d.value, thr, cfg.linear_relation_weight, d.reason)


def silence_linear(evidence: list[Evidence]) -> list[Evidence]:
    """The stiction votes of :data:`HOLD_TESTS` set to n/a where the
    ``linear_relation`` row says OP follows the error in phase: PV cannot hold
    while OP travels when OP is a scaled copy of the error, so an episode
    counted there is noise or load, not a valve (issue 17: false alarms on
    proportional-only and averaging level loops). The measured valve
    position's own tests keep their votes."""
    if not any(x.test == "linear_relation" and x.says == "no_stiction" for x in evidence):
        return evidence
    note = ("; but OP follows the control error as one in-phase linear relation: no hold of PV "
            "while OP travels can be read, so this does not single out the valve")
    return _silence(evidence, HOLD_TESTS, "stiction", note, keep_mv=True)


def model_witness_evidence(d: Discrimination, cfg: DiagnoseConfig) -> Evidence:
    """A linear OP -> PV model against a Hammerstein model with a stiction valve
    (S, J free), on the split's validation part: a clear gain with S above OP's
    noise says stiction (its S a size); the linear model predicting held-out PV
    well with nothing to gain says no (:func:`engine.discriminators.model_witness`)."""
    return _vote("model_witness", d.says, d.value, d.threshold[1], cfg.model_witness_weight, d.reason)
