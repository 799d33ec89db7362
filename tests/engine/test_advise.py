"""Compensation advice (issue 5, issue 14): controller identification, advise, the loop model, what-if."""

from __future__ import annotations

import importlib
import json
from types import SimpleNamespace

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.advise import (
    AdviceConfig,
    CycleStats,
    LoopModel,
    advise,
    controller_from_tuning,
    cycle_stats,
    identify_controller,
    stability_check,
    whatif,
)
from engine.compensators import BacklashInverse, Knocker
from engine.errors import InputError, InsufficientData
from engine.simulate import (
    PI,
    Sinusoid,
    fopdt,
    setpoint_sequence,
    simulate_batch,
    simulate_loop,
    thesis_process,
)
from engine.types import Loop
from engine.valves import Kano, Linear

THESIS_PI = PI(0.15, 1.0, 1.0)


# ----------------------------------------------------------------------------- controller identification


@settings(max_examples=15, deadline=None)
@given(Kc=st.floats(0.05, 2.0), Ti=st.floats(2.0, 50.0), seed=st.integers(0, 1000))
def test_identify_controller_recovers_the_tuning(Kc, Ti, seed):
    p = fopdt(1.5, 20.0, 3.0)
    sim = simulate_loop(p, PI(Kc, Ti, 1.0), Kano(4.0, 2.0), 1500, noise_var=0.05, rng=seed,
                        sp=setpoint_sequence(1500, [(10, 2.0), (700, -1.0)]))
    pi = identify_controller(sim.to_loop())
    assert pi.Kc == pytest.approx(Kc, rel=1e-6)
    assert pi.Ti == pytest.approx(Ti, rel=1e-6)


def test_identify_controller_refuses_a_manual_output():
    sim = simulate_loop(fopdt(1.0, 5.0, 1.0), PI(0.2, 5.0, 1.0), Linear(), 300, sp=0.0)
    loop = sim.to_loop()
    with pytest.raises(InputError, match="op does not follow"):
        identify_controller(loop)
    short = SimpleNamespace(op=np.full(10, 50.0), error=np.zeros(10), ts=1.0, name="x")
    with pytest.raises(InsufficientData):
        identify_controller(short)


# ----------------------------------------------------------------------------- advice


def _fit(S, J, process):
    # the shape of engine.identify.HammersteinFit that advise relies on
    return SimpleNamespace(S=S, J=J, num=process.num, den=process.den, delay=process.delay, ts=process.ts)


@pytest.mark.parametrize("S,J", [(10.0, 7.0), (12.0, 5.0)])
def test_advise_on_the_thesis_loop(S, J):
    sim = simulate_loop(thesis_process(), THESIS_PI, Kano(S, J), 3000, noise_var=0.05, rng=3)
    adv = advise(sim.to_loop(), _fit(S, J, thesis_process()))
    # the controller is identified from the data
    assert adv.controller.Kc == pytest.approx(0.15, rel=1e-3)
    assert adv.controller.Ti == pytest.approx(1.0, rel=1e-3)
    assert adv.backlash_inverse.d_plus == S / 2 and adv.backlash_inverse.d_minus == -S / 2
    assert adv.knocker_default == Knocker(2.0, 1.0, 2.0)
    p = adv.predicted
    assert set(p) >= {"none", "backlash_inverse", "knocker", "adaptive_inverse"}
    assert p["backlash_inverse"].var_op < p["none"].var_op / 4
    # the tuned knocker is at least as good as the default on its objective
    assert p["knocker"].iae <= p["knocker_default"].iae
    assert adv.tuning.cost.min() == pytest.approx(p["knocker"].iae)
    assert adv.stability.stable
    rep = adv.report_dict()
    assert rep["backlash_inverse"] == {"d_plus": S / 2, "d_minus": -S / 2}
    assert set(rep["knocker"]) == {"a", "tau", "hk"}
    assert set(rep["predicted"]["none"]) == {"var_pv", "var_op", "var_mv", "iae"}


def test_advise_sensitivity_runs_with_s_off_by_30_percent():
    S, J = 10.0, 7.0
    sim = simulate_loop(thesis_process(), THESIS_PI, Kano(S, J), 3000, noise_var=0.05, rng=3)
    adv = advise(sim.to_loop(), _fit(S, J, thesis_process()), THESIS_PI)
    direct = simulate_batch(adv.process, adv.controller, Kano(S, J), 3000,
                            compensators=[BacklashInverse.from_S(0.7 * S), BacklashInverse.from_S(1.3 * S)],
                            sp=setpoint_sequence(3000, [(10.0, 2.25 * S)]), noise_var=adv.noise_var,
                            skip=750, rng=0)
    assert adv.sensitivity["S_low"].var_op == pytest.approx(direct.var_op[0], rel=1e-9)
    assert adv.sensitivity["S_high"].var_op == pytest.approx(direct.var_op[1], rel=1e-9)
    # an overestimated S over-compensates: the inverse then helps less
    assert adv.sensitivity["S_high"].var_op > adv.predicted["backlash_inverse"].var_op


def test_advise_warns_when_the_inverse_is_sensitive():
    S, J = 10.0, 7.0
    sim = simulate_loop(thesis_process(), THESIS_PI, Kano(S, J), 3000, noise_var=0.05, rng=3)
    strict = advise(sim.to_loop(), _fit(S, J, thesis_process()), THESIS_PI,
                    config=AdviceConfig(sensitivity_ratio=0.99))
    lax = advise(sim.to_loop(), _fit(S, J, thesis_process()), THESIS_PI,
                 config=AdviceConfig(sensitivity_ratio=0.01, mismatch=0.01))
    assert any("sensitive to the S estimate" in w for w in strict.warnings)
    assert not any("sensitive to the S estimate" in w for w in lax.warnings)


def test_advise_accepts_a_fopdt_fit_and_unknown_j():
    p = fopdt(2.0, 15.0, 4.0)
    c = PI(0.25, 15.0, 1.0)
    sim = simulate_loop(p, c, Kano(8.0, 4.0), 3000, noise_var=0.02, rng=1)
    adv = advise(sim.to_loop(), SimpleNamespace(S=8.0, J=None, K=2.0, tau=15.0, theta=4.0))
    assert adv.J == 4.0 and any("J unknown" in w for w in adv.warnings)
    assert adv.predicted["backlash_inverse"].var_op < adv.predicted["none"].var_op


def test_stability_check_flags_an_aggressive_loop():
    p = thesis_process()
    assert stability_check(p, THESIS_PI).stable
    hot = PI(0.6, 1.0, 1.0)
    chk = stability_check(p, hot)
    assert not chk.stable and chk.spectral_radius >= 1.0
    # the gain margin of the thesis loop is where the linear loop loses stability
    gm = stability_check(p, THESIS_PI).gain_margin
    assert not stability_check(p, PI(0.15 * gm * 1.05, 1.0, 1.0), mismatch=0.01).stable
    assert stability_check(p, PI(0.15 * gm * 0.9, 1.0, 1.0), mismatch=0.01).stable


def test_invalid_advice_raises_named_errors():
    sim = simulate_loop(thesis_process(), THESIS_PI, Kano(6.0, 4.0), 500, noise_var=0.05, rng=0)
    with pytest.raises(InputError, match="S > 0"):
        advise(sim.to_loop(), _fit(0.0, 0.0, thesis_process()), THESIS_PI)
    with pytest.raises(InputError, match="needs a fit"):
        advise(sim.to_loop(), SimpleNamespace(S=6.0, J=4.0, process="G(z)"), THESIS_PI)


def test_advise_identifies_the_process_when_the_fit_has_none():
    # engine.diagnose passes the model check's summary (S, J, no process) or None
    p = fopdt(1.5, 20.0, 4.0)
    sim = simulate_loop(p, PI(0.3, 20.0, 1.0), Kano(6.0, 3.0), 4000, noise_var=0.05, rng=0)
    adv = advise(sim.to_loop(), None, S=6.0)
    # the identified process explains the loop: its gain is near the true one's
    assert adv.process.gain == pytest.approx(1.5, rel=0.6)
    assert adv.S == 6.0 and np.isfinite(adv.J)
    assert adv.predicted["backlash_inverse"].var_op < adv.predicted["none"].var_op


# ----------------------------------------------------------------------------- the loop model and what-if


def _stored(model: LoopModel) -> LoopModel:
    """The model as the report stores it: strict JSON (no NaN/inf) and back."""
    return LoopModel.from_dict(json.loads(json.dumps(model.to_dict(), allow_nan=False)))


@pytest.mark.parametrize("controller", [None, PI(0.15, float("inf"), 1.0)])
def test_the_loop_model_survives_json(controller):
    S, J = 10.0, 7.0
    sim = simulate_loop(thesis_process(), THESIS_PI, Kano(S, J), 3000, noise_var=0.05, rng=3)
    adv = advise(sim.to_loop(), _fit(S, J, thesis_process()), controller)
    model = adv.loop_model
    assert model.controller_source == ("identified" if controller is None else "supplied")
    assert model.process_source == "fit" and model.process == thesis_process()
    assert (model.S, model.J) == (S, J) and model.noise_var == adv.noise_var
    assert _stored(model) == model
    # a proportional-only tuning has no JSON number for Ti = inf: it is stored as null
    if controller is not None:
        assert model.to_dict()["controller"]["Ti"] is None and _stored(model).controller.Ti == float("inf")


def test_whatif_resimulates_the_advised_model_without_identifying(monkeypatch):
    S, J = 10.0, 7.0
    sim = simulate_loop(thesis_process(), THESIS_PI, Kano(S, J), 3000, noise_var=0.05, rng=3)
    adv = advise(sim.to_loop(), None, S=S, J=J)  # the process identified from the data
    assert adv.loop_model.process_source == "identified"
    stored = _stored(adv.loop_model)

    def no_identification(*a, **k):  # noqa: ANN002, ANN003, ANN202
        raise AssertionError("the what-if identified the loop again")

    module = importlib.import_module("engine.advise")  # engine.advise is also the function's name
    monkeypatch.setattr(module, "identify_hammerstein", no_identification)
    monkeypatch.setattr(module, "identify_controller", no_identification)
    w = whatif(stored, BacklashInverse.from_S(S))
    # same model, length and seed: the run without compensation is the advice's row, to the bit
    assert w.predicted["none"] == adv.predicted["none"]
    assert w.predicted["with"] == adv.predicted["backlash_inverse"]
    assert w.t.size == stored.n and (w.S, w.J) == (S, J)
    assert w.without.u_valve is None and w.with_.u_valve is not None
    # another seed is another noise realisation of the same model
    other = whatif(stored, None, n=1000, seed=5)
    assert other.t.size == 1000 and other.predicted["none"] == other.predicted["with"]
    assert other.predicted["none"] != whatif(stored, None, n=1000).predicted["none"]


def test_a_malformed_stored_loop_model_is_named():
    S, J = 10.0, 7.0
    sim = simulate_loop(thesis_process(), THESIS_PI, Kano(S, J), 3000, noise_var=0.05, rng=3)
    d = advise(sim.to_loop(), _fit(S, J, thesis_process()), THESIS_PI).loop_model.to_dict()
    with pytest.raises(InputError, match="'noise_var'"):
        LoopModel.from_dict({k: v for k, v in d.items() if k != "noise_var"})
    with pytest.raises(InputError, match="process or controller"):
        LoopModel.from_dict({**d, "process": None})
    with pytest.raises(InputError, match="'Kc' must be a number"):
        LoopModel.from_dict({**d, "controller": {**d["controller"], "Kc": "fast"}})
    with pytest.raises(InputError, match="n must be between"):
        whatif(LoopModel.from_dict(d), None, n=5)


# ----------------------------------------------------------------------------- the measured loop (issue 18)


def test_schur_cohn_test_agrees_with_the_roots():
    # random real polynomials with roots on both sides of the unit circle, and the
    # characteristic polynomials of loops with long dead times (the large ones)
    from engine.advise import _char_poly, _schur_stable
    from engine.simulate import integrating

    rng = np.random.default_rng(3)
    polys = []
    for n in range(1, 80, 3):
        for _ in range(20):
            r, th = rng.uniform(0.3, 1.3, n), rng.uniform(0.0, np.pi, n)
            polys.append(np.real(np.poly(np.concatenate([r * np.exp(1j * th), r * np.exp(-1j * th)]))))
    for delay in (0.0, 5.0, 40.0, 72.0):
        for g in np.geomspace(0.1, 20.0, 15):
            polys.append(_char_poly(fopdt(1.0, 20.0, delay), PI(1.0, 20.0), g))
            polys.append(_char_poly(integrating(0.02, delay), PI(1.0, 50.0), g))
    checked = 0
    for c in polys:
        radius = float(np.max(np.abs(np.roots(c)))) if np.trim_zeros(c).size > 1 else 0.0
        if abs(radius - 1.0) > 1e-6:  # on the circle itself the two may round apart
            assert _schur_stable(c) == (radius < 1.0)
            checked += 1
    assert checked > 0.9 * len(polys)


def test_cycle_stats_reads_a_handed_oscillation_test():
    from engine.oscillation import detect_oscillation

    t = np.arange(4000.0)
    e = 3.0 * np.sin(2 * np.pi * t / 80)
    op = 50.0 + 5.0 * np.sin(2 * np.pi * t / 80 + 1.0)
    assert cycle_stats(e, op, 2.0, error_oscillation=detect_oscillation(e, 2.0)) == cycle_stats(e, op, 2.0)
    # the handed test is what is read (the caller's, not run again): another cycle's period
    other = detect_oscillation(np.sin(2 * np.pi * t / 50), 2.0)
    assert cycle_stats(e, op, 2.0, error_oscillation=other).period == pytest.approx(100.0, rel=0.02)


def test_a_level_loops_oscillation_test_is_the_advices_where_diagnose_says_so():
    # diagnose hands a level loop's test (fewer crossings judge a cycle) to the advice
    # only where the chosen estimate has 0 or the default's crossings: there the
    # default test must give the same result, field for field
    import dataclasses
    import importlib

    from engine.evidence import DiagnoseConfig
    from engine.oscillation import detect_oscillation

    dg = importlib.import_module("engine.diagnose")
    cfg = DiagnoseConfig()
    rng = np.random.default_rng(5)
    t = np.arange(3000.0)
    handed = kept = 0
    for period in (150.0, 400.0, 700.0, 900.0, 1100.0, 1400.0, 2000.0):
        for noise in (0.05, 0.5, 2.0):
            for shape in (np.sin, lambda x: np.sign(np.sin(x))):
                e = shape(2 * np.pi * t / period + rng.uniform(0, 6)) + noise * rng.standard_normal(t.size)
                e = e + 0.3 * np.cumsum(rng.standard_normal(t.size)) / 30
                level = detect_oscillation(e, 1.0, min_crossings=cfg.level_min_crossings)
                loop = Loop(pv=-e, op=50 + e, ts=1.0, loop_type="level")
                if dg._same_cycle_test(loop, level, cfg):
                    handed += 1
                    default = dataclasses.astuple(detect_oscillation(e, 1.0))
                    assert all(a == b or (isinstance(a, float) and np.isnan(a) and np.isnan(b))
                               for a, b in zip(dataclasses.astuple(level), default, strict=True))
                else:
                    kept += 1
    assert handed > 10 and kept > 0  # both sides of the rule are exercised


def test_cycle_stats_of_a_known_cycle():
    ts = 2.0
    t = np.arange(4000.0)
    e = 3.0 * np.sin(2 * np.pi * t / 80)
    op = 50.0 + 5.0 * np.sin(2 * np.pi * t / 80 + 1.0)
    c = cycle_stats(e, op, ts)
    assert c.var_pv == pytest.approx(4.5, rel=1e-3) and c.var_op == pytest.approx(12.5, rel=1e-3)
    assert c.period == pytest.approx(160.0, rel=0.02)  # 80 samples of 2 s
    assert c.pv_amplitude == pytest.approx(3.0, rel=0.05) and c.op_amplitude == pytest.approx(5.0, rel=0.05)
    # gaps are skipped; white noise has no cycle: no period, no amplitude
    gappy = e.copy()
    gappy[1000:1100] = np.nan
    assert cycle_stats(gappy, op, ts).period == pytest.approx(160.0, rel=0.02)
    noise = cycle_stats(np.random.default_rng(0).standard_normal(4000), op, ts)
    assert np.isnan(noise.period) and np.isnan(noise.pv_amplitude)
    back = CycleStats.from_dict(json.loads(json.dumps(noise.as_dict())))
    assert np.isnan(back.period) and back.var_pv == noise.var_pv
    with pytest.raises(InputError, match="'period'"):
        CycleStats.from_dict({k: v for k, v in c.as_dict().items() if k != "period"})


P_SLOW, PI_SLOW = fopdt(1.5, 20.0, 4.0), PI(0.3, 20.0, 1.0)


def _slow_fit():
    return SimpleNamespace(S=6.0, J=3.0, process=P_SLOW)


def test_a_sticky_loop_with_a_known_pi_is_predicted_and_its_none_row_reproduces_it():
    sim = simulate_loop(P_SLOW, PI_SLOW, Kano(6.0, 3.0), 4000, noise_var=0.01, rng=0)
    adv = advise(sim.to_loop(), _slow_fit())
    assert adv.withheld is None and adv.loop_model.controller_source == "identified"
    # the measured loop on the simulated rows' basis: the control error about its mean
    assert adv.measured.var_pv == pytest.approx(float(np.var(sim.sp - sim.pv)), rel=1e-9)
    assert adv.measured.var_op == pytest.approx(float(np.var(sim.op)), rel=1e-9)
    none = adv.predicted["none"]
    assert 0.5 <= none.var_pv / adv.measured.var_pv <= 2.0
    assert adv.simulated.var_pv == none.var_pv  # one number: the model's own run is the 'none' row
    assert adv.measured.period == pytest.approx(adv.simulated.period, rel=0.5)
    rep = adv.report_dict()
    assert rep["withheld"] is None and set(rep["predicted"]) >= {"none", "backlash_inverse", "knocker"}
    assert set(rep["measured"]) == {"var_pv", "var_op", "pv_amplitude", "op_amplitude", "period"}
    assert rep["controller_source"] == "identified"


def test_a_load_the_model_lacks_withholds_the_prediction():
    # a sinusoidal load of 100 s on the plant: the loop model (process, PI, valve) has none
    sim = simulate_loop(P_SLOW, PI_SLOW, Kano(6.0, 3.0), 4000, noise_var=0.01, rng=0,
                        disturbances=[Sinusoid(5.0, 100.0)])
    adv = advise(sim.to_loop(), _slow_fit(), PI_SLOW)
    assert adv.withheld is not None and adv.predicted == {} and adv.sensitivity == {}
    assert "var PV" in adv.withheld and "period" in adv.withheld and "external load" in adv.withheld
    # the settings that follow from S alone are kept; the knocker is Hagglund's default
    assert (adv.backlash_inverse.d_plus, adv.backlash_inverse.d_minus) == (3.0, -3.0)
    assert adv.knocker == adv.knocker_default and adv.tuning is None
    rep = adv.report_dict()
    assert rep["predicted"] == {} and rep["withheld"] == adv.withheld
    assert rep["measured"]["period"] == pytest.approx(100.0, rel=0.05)


def test_a_process_gain_of_the_wrong_sign_withholds_the_prediction():
    sim = simulate_loop(P_SLOW, PI_SLOW, Kano(6.0, 3.0), 4000, noise_var=0.01, rng=0)
    wrong = SimpleNamespace(S=6.0, J=3.0, process=fopdt(-1.5, 20.0, 4.0))
    adv = advise(sim.to_loop(), wrong)
    assert adv.predicted == {} and "opposite signs" in adv.withheld
    assert "supply the controller tuning" in adv.withheld


def test_a_supplied_tuning_turns_a_withheld_loop_into_a_predicted_one():
    # the tuning is hidden by a noisy recorded PV the controller never saw (another transmitter):
    # the least-squares identification of the PI then fails (gain of the wrong sign)
    sim = simulate_loop(P_SLOW, PI_SLOW, Kano(6.0, 3.0), 4000, noise_var=0.01, rng=0)
    pv = sim.pv + np.random.default_rng(1).standard_normal(sim.pv.size)
    loop = Loop(pv=pv, op=sim.op, sp=sim.sp, ts=1.0, name="hidden")
    assert identify_controller(loop).Kc != pytest.approx(0.3, rel=0.5)
    identified = advise(loop, _slow_fit())
    assert identified.predicted == {} and "supply the controller tuning" in identified.withheld
    supplied = controller_from_tuning(loop, 0.3, 20.0, action="reverse")
    adv = advise(loop, _slow_fit(), supplied)
    assert adv.withheld is None and adv.loop_model.controller_source == "supplied"
    assert adv.controller.Kc == 0.3 and adv.controller.Ti == 20.0
    assert 0.5 <= adv.predicted["none"].var_pv / adv.measured.var_pv <= 2.0
    # the what-if of the withheld model says the same once given the tuning
    model = identified.loop_model
    assert whatif(model, None, measured=identified.measured).withheld is not None
    w = whatif(model.with_controller(supplied), None, measured=identified.measured)
    assert w.withheld is None and w.simulated is not None
    assert model.with_controller(supplied).controller_source == "supplied"
    # the faceplate tuning on the stored model: the same PI at the model's operating point
    assert model.with_tuning(0.3, 20.0).controller == model.with_controller(supplied).controller
    with pytest.raises(InputError, match="Kc must be a number > 0"):
        model.with_tuning(0.0, 20.0)


def test_controller_from_tuning_signs_and_refusals():
    loop = Loop(pv=np.zeros(600), op=np.full(600, 30.0), ts=2.0, name="tic1")
    rev = controller_from_tuning(loop, 0.5, 40.0)
    assert (rev.Kc, rev.Ti, rev.ts, rev.bias) == (0.5, 40.0, 2.0, 30.0)
    assert controller_from_tuning(loop, 0.5, None, action="direct").Kc == -0.5
    assert controller_from_tuning(loop, 0.5, None).Ti == float("inf")
    with pytest.raises(InputError, match="'tic1'.*Kc must be a number > 0"):
        controller_from_tuning(loop, -0.5, 40.0)
    with pytest.raises(InputError, match="Ti must be > 0"):
        controller_from_tuning(loop, 0.5, 0.0)
    with pytest.raises(InputError, match="action must be 'reverse' or 'direct'"):
        controller_from_tuning(loop, 0.5, 40.0, action="inverse")


def test_the_gate_follows_its_tolerances():
    # the same loop and model: a var factor of 1.01 cannot be met by a noisy simulation, 100 can
    sim = simulate_loop(P_SLOW, PI_SLOW, Kano(6.0, 3.0), 4000, noise_var=0.01, rng=0,
                        disturbances=[Sinusoid(1.0, 100.0)])
    tight = advise(sim.to_loop(), _slow_fit(), PI_SLOW, config=AdviceConfig(var_factor=1.01))
    assert tight.withheld is not None and "allowed 0.99 to 1" in tight.withheld


def _freezing(monkeypatch, rows):
    """simulate_batch of engine.advise, with the knocker grid rows chosen by ``rows(cost)``
    (indices into the grid) made to look "best" while their valve never moves: var MV 1e-12
    of the uncompensated run's, IAE and var PV near zero (ISDB CHEM23's knocker, issue 18)."""
    import dataclasses

    module = importlib.import_module("engine.advise")
    real = module.simulate_batch
    frozen: list[np.ndarray] = []

    def batch(*a, **k):  # noqa: ANN002, ANN003, ANN202
        res = real(*a, **k)
        if res.k <= 7:  # the model-alone run and the what-if: untouched
            return res
        idx = 6 + np.asarray(rows(res.iae[6:]), dtype=int)
        frozen.append(idx - 6)
        var_mv, iae, var_pv = res.var_mv.copy(), res.iae.copy(), res.var_pv.copy()
        var_mv[idx] = 1e-12 * res.var_mv[0]
        iae[idx], var_pv[idx] = 1e-9, 1e-12
        return dataclasses.replace(res, var_mv=var_mv, iae=iae, var_pv=var_pv)

    monkeypatch.setattr(module, "simulate_batch", batch)
    return frozen


def test_a_knocker_setting_that_freezes_the_valve_is_never_the_chosen_one(monkeypatch):
    sim = simulate_loop(P_SLOW, PI_SLOW, Kano(6.0, 3.0), 4000, noise_var=0.01, rng=0)
    frozen = _freezing(monkeypatch, lambda cost: [int(np.argmax(cost))])  # the worst made "best"
    adv = advise(sim.to_loop(), _slow_fit())
    assert adv.withheld is None and frozen
    (k,) = frozen[0]
    tn = adv.tuning
    assert (tn.a[k], tn.tau[k], tn.hk[k]) != (adv.knocker.a, adv.knocker.tau, adv.knocker.hk)
    assert not np.isfinite(tn.cost[k])
    assert adv.predicted["knocker"].var_mv > 1e-3 * adv.predicted["none"].var_mv


def test_when_every_knocker_freezes_the_valve_none_is_recommended(monkeypatch):
    sim = simulate_loop(P_SLOW, PI_SLOW, Kano(6.0, 3.0), 4000, noise_var=0.01, rng=0)
    _freezing(monkeypatch, lambda cost: np.arange(cost.size))
    adv = advise(sim.to_loop(), _slow_fit())
    assert adv.knocker == adv.knocker_default
    assert adv.predicted["knocker"] == adv.predicted["knocker_default"]
    assert any("freezes the simulated valve" in w for w in adv.warnings)
