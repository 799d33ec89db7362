"""engine.evidence: each builder on hand-built test results.

The results are written here field by field (what a test would have found);
the expected votes follow the rules the builders document, never the code.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from engine.bicoherence import BicoherenceResult
from engine.discriminators import Discrimination
from engine.evidence import (
    DiagnoseConfig,
    Evidence,
    bicoherence_cubic_evidence,
    bicoherence_evidence,
    horch_evidence,
    model_slip_evidence,
    silence_saturated,
    silence_symmetric,
    silence_witnessed,
    sp_step_evidence,
    stickslip_evidence,
    stickslip_mv_evidence,
    stickslip_ramp_evidence,
    yamashita_evidence,
)
from engine.model_check import Finding, ModelCheck, ModelStep
from engine.stickslip import Episode, StickSlipResult
from engine.yamashita import YamashitaResult

CFG = DiagnoseConfig()
E = np.empty(0)


def bic(*, quadratic: bool, cubic: bool, ngi: float = 0.01, nli: float = 0.02) -> BicoherenceResult:
    return BicoherenceResult(ngi=ngi, nli=nli, nonlinear=quadratic or cubic, quadratic=quadratic, cubic=cubic,
                             harmonic_coupling=0.4 if cubic else 0.01, harmonic_threshold=0.2, fundamental=0.02,
                             ngi_threshold=0.0, nli_threshold=0.0, mean_bic2=0.1, max_bic2=0.5, crit_mean=0.09,
                             crit_max=0.48, f1=0.02, f2=0.02, band=(0.01, 0.04), n_significant=3,
                             fraction_significant=0.01, tnli=0.5, K=15, nfft=128, decimation=1,
                             freqs=E, bicoherence=np.empty((0, 0)), cubic_applicable=True, cubic_cycles=6.0)


def yam(rho3: float, *, pair: str = "op-mv", trust: float = 1.0, threshold: float = 0.25) -> YamashitaResult:
    return YamashitaResult(rho1=rho3 + 0.05, rho2=rho3, rho3=rho3, stiction=rho3 > threshold, threshold=threshold,
                           pair=pair, counts={}, lag=0, correlation=1.0, trust=trust, thresholds=(0.1, 0.1),
                           n_moving=500)


def ss(episodes: tuple[Episode, ...] = (), *, frozen: bool = False, travel: float = 10.0,
       scale: int = 1) -> StickSlipResult:
    return StickSlipResult(episodes=episodes, count=len(episodes), S=3.0 if episodes else float("nan"),
                           gain_sign=1, pv_frozen=frozen, op_travel_total=travel, pv_noise=0.01,
                           reason=f"{len(episodes)} episodes", scale=scale)


def ep(start: int, length: int, travel: float = 2.0) -> Episode:
    return Episode(start=start, stop=start + length - 1, op_travel=travel, pv_jump=0.5)


# ----------------------------------------------------------------------------- bicoherence
def test_quadratic_coupling_is_choudhurys_rule_and_says_stiction():
    r = bicoherence_evidence(bic(quadratic=True, cubic=False), integrating=False, cfg=CFG)
    assert (r.says, r.weight) == ("stiction", 1.0)
    assert "Choudhury et al. 2004" in r.reason and "3 f0" not in r.reason


def test_cubic_coupling_has_its_own_row():
    # issue 17: the 3 f0 test is no longer folded into the bicoherence row
    assert bicoherence_evidence(bic(quadratic=False, cubic=True), integrating=False, cfg=CFG).says == "no_stiction"
    r = bicoherence_cubic_evidence(bic(quadratic=False, cubic=True), CFG)
    assert (r.test, r.says) == ("bicoherence_cubic", "stiction") and "3 f0" in r.reason
    assert bicoherence_cubic_evidence(bic(quadratic=True, cubic=False), CFG).says == "n/a"
    na = dataclasses.replace(bic(quadratic=False, cubic=False), cubic_applicable=False, cubic_reason="1.0 cycles")
    r = bicoherence_cubic_evidence(na, CFG)
    assert r.says == "n/a" and "not applicable" in r.reason


def test_linear_is_half_weight_against_and_no_evidence_on_a_level_loop():
    r = bicoherence_evidence(bic(quadratic=False, cubic=False), integrating=False, cfg=CFG)
    assert (r.says, r.weight) == ("no_stiction", 0.5)
    r = bicoherence_evidence(bic(quadratic=False, cubic=False), integrating=True, cfg=CFG)
    assert r.says == "n/a"
    # a nonlinear level loop still votes
    assert bicoherence_evidence(bic(quadratic=True, cubic=False), integrating=True, cfg=CFG).says == "stiction"


# ----------------------------------------------------------------------------- Yamashita
def test_yamashita_uses_the_results_own_threshold():
    assert yamashita_evidence(yam(0.3), oscillating=True, cfg=CFG).says == "stiction"
    r = yamashita_evidence(yam(0.3, threshold=0.4), oscillating=True, cfg=CFG)
    assert r.says == "no_stiction" and r.threshold == 0.4


def test_yamashita_weights_scale_with_the_pair_and_its_trust():
    assert yamashita_evidence(yam(0.5), oscillating=True, cfg=CFG).weight == pytest.approx(2.0)
    assert yamashita_evidence(yam(0.5, trust=0.5), oscillating=True, cfg=CFG).weight == pytest.approx(1.0)
    assert yamashita_evidence(yam(0.5, pair="op-pv", trust=0.8), oscillating=True,
                              cfg=CFG).weight == pytest.approx(0.4)


def test_yamashita_on_op_pv_never_clears_and_needs_an_oscillation():
    r = yamashita_evidence(yam(0.1, pair="op-pv"), oscillating=True, cfg=CFG)
    assert r.says == "n/a"
    assert yamashita_evidence(yam(0.5, pair="op-pv"), oscillating=False, cfg=CFG) is None
    # on op-mv the valve is seen directly, oscillating or not
    assert yamashita_evidence(yam(0.1), oscillating=False, cfg=CFG).says == "no_stiction"


# ----------------------------------------------------------------------------- Horch
def test_horch_weights_come_from_the_config():
    d = Discrimination("horch_xcorr", 0.1, (1 / 3, 2 / 3), "no_stiction", "even")
    cfg = dataclasses.replace(CFG, horch_even_weight=0.3)
    assert horch_evidence(d, cfg).weight == pytest.approx(0.3)
    assert horch_evidence(dataclasses.replace(d, says="n/a"), cfg).weight == 1.0


# ----------------------------------------------------------------------------- stick-slip
def test_valve_position_episodes_are_direct():
    r = stickslip_mv_evidence(ss((ep(10, 20), ep(100, 20))), CFG)
    assert (r.says, r.weight) == ("stiction", 2.0) and r.reason.startswith("valve position: ")
    assert stickslip_mv_evidence(ss(), CFG).says == "no_stiction"       # OP travelled, MV followed
    assert stickslip_mv_evidence(ss(travel=0.0), CFG).says == "n/a"     # OP never moved: nothing shown
    assert stickslip_mv_evidence(ss((ep(10, 20),)), CFG).says == "n/a"  # one episode: chance


def test_episodes_must_cover_the_half_cycles_of_an_oscillation():
    # 2 episodes among 2 * 10000 / 50 = 400 half cycles: 0.5 % < 5 %
    two = ss((ep(10, 20), ep(500, 20)))
    r = stickslip_evidence(two, oscillating=True, period=50.0, n=10000, sine_pv=False, cfg=CFG)
    assert r.says == "n/a" and "half cycles" in r.reason
    # ... but among 2 * 1000 / 250 = 8 half cycles they drive it
    assert stickslip_evidence(two, oscillating=True, period=250.0, n=1000, sine_pv=False,
                              cfg=CFG).says == "stiction"


def test_episodes_without_oscillation_must_hold_a_share_of_the_record():
    brief = ss((ep(10, 10), ep(500, 10)))  # 20 of 10000 samples stuck
    r = stickslip_evidence(brief, oscillating=False, period=float("nan"), n=10000, sine_pv=False, cfg=CFG)
    assert r.says == "n/a" and "chance holds" in r.reason
    long = ss((ep(10, 400), ep(1000, 400)))  # 8 %
    assert stickslip_evidence(long, oscillating=False, period=float("nan"), n=10000, sine_pv=False,
                              cfg=CFG).says == "stiction"


def test_level_loop_with_sinusoidal_pv_has_no_holds():
    long = ss((ep(10, 400), ep(1000, 400)))
    r = stickslip_evidence(long, oscillating=False, period=float("nan"), n=10000, sine_pv=True, cfg=CFG)
    assert r.says == "n/a" and "sinusoidal" in r.reason
    assert stickslip_ramp_evidence(long, sine_pv=True, cfg=CFG) is None


def test_holds_with_pv_at_setpoint_are_a_loop_tracking_a_load():
    # issue 17 (c_drift): OP ramps while PV sits at SP within its noise = the
    # controller following a drifting load; a stuck valve holds PV off SP.
    rng = np.random.default_rng(7)
    long = ss((ep(10, 400), ep(1000, 400), ep(3000, 400)))  # pv_noise 0.01
    at_sp = 0.01 * rng.standard_normal(10000)
    off_sp = at_sp.copy()
    off_sp[1000:1400] += 0.3  # the second hold stuck 30 noise sd off SP
    tracking, stuck = long.hold_offset(at_sp), long.hold_offset(off_sp)
    assert tracking < 1.0 < 20.0 < stuck
    kw = dict(oscillating=False, period=float("nan"), n=10000, sine_pv=False, cfg=CFG)
    r = stickslip_evidence(long, hold_offset=tracking, **kw)
    assert r.says == "n/a" and "at SP" in r.reason
    assert stickslip_evidence(long, hold_offset=stuck, **kw).says == "stiction"
    ramp = stickslip_ramp_evidence(long, sine_pv=False, cfg=CFG, hold_offset=tracking)
    assert ramp is not None and ramp.says == "n/a"
    ramp = stickslip_ramp_evidence(long, sine_pv=False, cfg=CFG, hold_offset=stuck)
    assert ramp is not None and ramp.says == "stiction"
    # not read on block means (the episodes index the blocks) nor without episodes
    assert np.isnan(ss(long.episodes, scale=4).hold_offset(at_sp)) and np.isnan(ss().hold_offset(at_sp))


def test_a_triangle_pv_with_a_predictive_stiction_model_refutes_the_sine_readings():
    # issue 17: behind an integrator a sticky valve makes a symmetric triangle
    # (area ratio 1, zero bispectrum); a stiction valve predicting held-out PV
    # shows the cycle is not the linear sinusoid those readings claim
    def row(test: str, says: str) -> Evidence:
        return Evidence(test, 0.0, 0.0, says, 1.0, test)

    rows = [row("curve_fit_index", "stiction"), row("model_witness", "stiction"),
            row("area_ratio", "no_stiction"), row("bicoherence", "no_stiction"), row("linear_relation", "no_stiction")]
    out = {x.test: x.says for x in silence_witnessed(rows, nrmse_stiction=0.3, cfg=CFG)}
    assert out["area_ratio"] == out["bicoherence"] == "n/a" and out["linear_relation"] == "no_stiction"
    # a stiction model no better than PV's mean (an external load drives PV) shows nothing
    assert silence_witnessed(rows, nrmse_stiction=1.0, cfg=CFG) == rows
    # nor where the measured valve position follows OP without a hold
    seen = rows + [row("stickslip_mv", "no_stiction")]
    assert silence_witnessed(seen, nrmse_stiction=0.3, cfg=CFG) == seen
    # nor without the triangle
    plain = [row("curve_fit_index", "n/a")] + rows[1:]
    assert silence_witnessed(plain, nrmse_stiction=0.3, cfg=CFG) == plain


def test_a_long_clean_ramp_is_read_as_an_isa_ramp_test():
    r = stickslip_ramp_evidence(ss((ep(10, 20), ep(100, 80, travel=-3.0))), sine_pv=False, cfg=CFG)
    assert r is not None and (r.test, r.says, r.weight, r.value) == ("stickslip_ramp", "stiction", 2.0, 3.0)
    assert stickslip_ramp_evidence(ss((ep(10, 59), ep(100, 59))), sine_pv=False, cfg=CFG) is None  # short
    assert stickslip_ramp_evidence(ss((ep(10, 80, travel=0.2),)), sine_pv=False, cfg=CFG) is None  # no travel
    # on block means a slow swing's crest passes for a frozen PV: not read there
    assert stickslip_ramp_evidence(ss((ep(10, 80),), scale=4), sine_pv=False, cfg=CFG) is None


def test_the_ramp_read_is_the_first_of_the_longest_ramps():
    # two ramps of the same longest length: the earlier one is read; a longer hold
    # with too little travel is no ramp
    r = stickslip_ramp_evidence(ss((ep(10, 200, travel=0.1), ep(300, 90, travel=4.0), ep(500, 90, travel=-6.0),
                                    ep(700, 70, travel=9.0))), sine_pv=False, cfg=CFG)
    assert r is not None and r.value == 4.0 and "over 90 samples" in r.reason


# ----------------------------------------------------------------------------- model check
def model_check(*findings: Finding) -> ModelCheck:
    step = ModelStep("baseline", 0.5, E)
    return ModelCheck(baseline=step, findings=findings, final=step, steps=(step,), t=E, t_split=0.0, pv=E, op=E,
                      baseline_sim=E, final_sim=E, residual=E, valve=E, period_s=E, power=E, peaks_s=(),
                      limit_cycle_s=float("nan"), decimation=1, S=4.0, J=2.0, K=1.0, tau=10.0, theta=2.0,
                      process=())


def slip(gain: float) -> Finding:
    return Finding("slip_jump", "a slip jump J = 2", "slip_jump", 0.5, 0.5 * (1 - gain), gain, gain)


def test_slip_jump_finding_votes_where_it_gains_enough():
    r = model_slip_evidence(model_check(slip(0.3)), ctrl_phase=-70.0, cfg=CFG)
    assert r is not None and r.says == "stiction" and r.value == pytest.approx(0.3)
    assert model_slip_evidence(model_check(slip(0.1)), ctrl_phase=-70.0, cfg=CFG) is None
    other = Finding("external_disturbance", "a load", "disturbance", 0.5, 0.2, 0.6, 0.6)
    assert model_slip_evidence(model_check(other), ctrl_phase=-70.0, cfg=CFG) is None


def test_slip_jump_vote_is_gated_at_a_proportional_dominant_cycle():
    mc = model_check(slip(0.5))
    assert model_slip_evidence(mc, ctrl_phase=-30.0, cfg=CFG) is None
    assert model_slip_evidence(mc, ctrl_phase=-30.0, cfg=dataclasses.replace(CFG, model_slip_vote="always"))
    assert model_slip_evidence(mc, ctrl_phase=-70.0, cfg=dataclasses.replace(CFG, model_slip_vote="off")) is None
    # the one gate angle: moved in the config, the gate moves with it
    assert model_slip_evidence(mc, ctrl_phase=-30.0, cfg=dataclasses.replace(CFG, proportional_phase=20.0))


# ----------------------------------------------------------------------------- saturation
def test_op_at_its_limits_silences_only_the_shape_tests():
    ev = [Evidence("bicoherence", 0.1, 0.0, "stiction", 1.0, "nonlinear"),
          Evidence("area_ratio", 1.5, 1.3, "stiction", 1.0, "asymmetric"),
          Evidence("horch_xcorr", 0.1, 0.6, "no_stiction", 1.0, "even"),
          Evidence("stickslip", 4.0, 2.0, "stiction", 1.0, "episodes")]
    assert silence_saturated(ev, 0.10, CFG) == ev
    out = {r.test: r for r in silence_saturated(ev, 0.20, CFG)}
    assert out["bicoherence"].says == "n/a" and out["area_ratio"].says == "n/a"
    assert "limit for 20%" in out["area_ratio"].reason
    assert out["horch_xcorr"].says == "no_stiction"  # votes against stiction stand
    assert out["stickslip"].says == "stiction"       # not a shape test


def test_a_half_wave_symmetric_nonlinear_cycle_silences_the_sinusoid_readings():
    # f0 locked to 3 f0 with a zero bispectrum: the cycle has odd harmonics only
    ev = [Evidence("bicoherence", -0.2, 0.0, "no_stiction", 0.5, "linear"),
          Evidence("bicoherence_cubic", 0.9, 0.3, "stiction", 1.0, "locked"),
          Evidence("area_ratio", 0.97, 1.3, "no_stiction", 1.0, "R 1"),
          Evidence("op_curve_fit", -0.3, 0.21, "no_stiction", 1.0, "OP sine"),
          Evidence("horch_xcorr", 0.3, 0.6, "no_stiction", 1.0, "even"),
          Evidence("linear_relation", 0.5, 0.95, "no_stiction", 1.0, "a line")]
    out = {r.test: r for r in silence_symmetric(ev)}
    assert out["bicoherence"].says == "n/a" and "third harmonic" in out["bicoherence"].reason
    # without PV's half cycles shown to be triangles/relays only the bispectrum's reading goes
    assert all(out[t].says == "no_stiction" for t in ("area_ratio", "op_curve_fit", "horch_xcorr"))
    tri = ev + [Evidence("curve_fit_index", 0.6, 0.21, "stiction", 1.0, "PV triangles")]
    out = {r.test: r for r in silence_symmetric(tri)}
    assert all(out[t].says == "n/a" for t in ("bicoherence", "area_ratio", "op_curve_fit", "horch_xcorr"))
    assert out["linear_relation"].says == "no_stiction"  # reads the PV-OP plane, not a sinusoid
    assert out["bicoherence_cubic"].says == "stiction" and out["curve_fit_index"].says == "stiction"
    # no 3 f0 coupling: nothing changes
    plain = [x for x in tri if x.test != "bicoherence_cubic"]
    assert silence_symmetric(plain) == plain
    # ... unless OP's own half cycles (free of the process lag) are triangles too
    both = [replace_says(x, "stiction") if x.test == "op_curve_fit" else x for x in plain]
    # ... where OP is not the error's in-phase linear copy (then its shape repeats PV's)
    assert silence_symmetric(both, ctrl_phase=-70.0, cfg=CFG) == both
    both = [x for x in both if x.test != "linear_relation"]
    # ... and where the controller's integral shapes OP (a proportional-dominant PI copies PV)
    assert silence_symmetric(both, ctrl_phase=-20.0, cfg=CFG) == both
    assert silence_symmetric(both) == both  # phase unknown
    out = {r.test: r for r in silence_symmetric(both, ctrl_phase=-70.0, cfg=CFG)}
    assert all(out[t].says == "n/a" for t in ("bicoherence", "area_ratio", "horch_xcorr")), out
    assert "so are OP's" in out["area_ratio"].reason
    only_op = [x for x in both if x.test != "curve_fit_index"]
    assert silence_symmetric(only_op, ctrl_phase=-70.0, cfg=CFG) == only_op  # one shape reading is not enough


def replace_says(x: Evidence, says: str) -> Evidence:
    return dataclasses.replace(x, says=says)


def test_setpoint_steps_answered_late_are_a_direct_reading():
    """Steps answered late while OP crept: one direct test's weight, S as its value;
    a reading without late steps passes its n/a through (never no_stiction)."""
    cfg = DiagnoseConfig()
    late = Discrimination("sp_step_response", 1.8, (3.0, 3.0), "stiction", "4 of 9 steps answered late", 9)
    row = sp_step_evidence(late, cfg)
    assert (row.test, row.says, row.value, row.weight) == ("sp_step_response", "stiction", 1.8, cfg.direct_weight)
    alike = Discrimination("sp_step_response", float("nan"), (3.0, 3.0), "n/a", "0 of 9 steps answered late", 9)
    assert sp_step_evidence(alike, cfg).says == "n/a"
