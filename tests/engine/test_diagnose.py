"""diagnose(): the composition finds what the generated loops hide, never crashes."""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.diagnose import CAUSES, VERDICTS, DiagnoseConfig, diagnose
from engine.errors import InputError
from engine.simulate import PI, Sinusoid, fopdt, integrating, simulate_loop, thesis_process
from engine.types import Loop
from engine.valves import Choudhury, Kano, Linear

FAST = DiagnoseConfig(model_check=False, compensation=False)


def sim_loop(process, ctrl, valve, n, *, noise_var=0.0, dist=(), seed=0, skip=200, with_mv=True):
    s = simulate_loop(process, ctrl, valve, n + skip, noise_var=noise_var, disturbances=dist, rng=seed)
    return Loop(pv=s.pv[skip:], op=s.op[skip:], sp=s.sp[skip:], mv=s.mv[skip:] if with_mv else None, ts=1.0)


@pytest.mark.parametrize("S,J", [(4.0, 2.0), (10.0, 5.0), (8.0, 8.0)])
def test_stiction_from_1000_samples(S, J):
    d = diagnose(sim_loop(thesis_process(), PI(0.15, 1.0), Choudhury(S, J), 1000, seed=1), FAST)
    assert d.verdict == "stiction" and d.cause == "stiction"
    agree = [e for e in d.evidence if e.says == "stiction"]
    assert len(agree) >= 2  # never one test's opinion


@pytest.mark.parametrize("seed", [0, 1])
def test_stiction_without_mv(seed):
    d = diagnose(sim_loop(thesis_process(), PI(0.15, 1.0), Choudhury(6.0, 4.0), 2000, seed=seed,
                          with_mv=False, noise_var=0.01), FAST)
    assert d.verdict == "stiction"
    assert d.loop.mv is None


@pytest.mark.parametrize("noise_var", [0.0, 0.01])
def test_single_stick_slip_750_window(noise_var):
    s = simulate_loop(fopdt(1.0, 20.0, 5.0), PI(0.5, 60.0), Kano(4.0, 4.0), 750, noise_var=noise_var, rng=2)
    d = diagnose(Loop(pv=s.pv, op=s.op, sp=s.sp, ts=1.0), FAST)
    assert d.verdict == "stiction", d.reason
    assert d.stickslip is not None and d.stickslip.count >= 1


@pytest.mark.parametrize("case", ["sinus_thesis", "sinus_fopdt", "aggressive_fopdt"])
def test_no_false_alarm(case):
    if case == "sinus_thesis":
        loop = sim_loop(thesis_process(), PI(0.15, 1.0), Linear(), 2000, noise_var=0.01,
                        dist=(Sinusoid(2.0, 50.0),), with_mv=False)
    elif case == "sinus_fopdt":
        loop = sim_loop(fopdt(1.0, 20.0, 5.0), PI(1.0, 20.0), Linear(), 2000, noise_var=0.01,
                        dist=(Sinusoid(1.0, 150.0),), with_mv=False)
    else:
        loop = sim_loop(fopdt(1.0, 20.0, 5.0), PI(4.5, 12.0), Linear(), 2000, noise_var=0.01, with_mv=False)
    d = diagnose(loop, FAST)
    assert d.verdict != "stiction", (case, d.reason)
    # and the cause is named: a sinusoid is external, a cycling controller is tuning
    expected = "tuning" if case.startswith("aggressive") else "external_disturbance"
    assert d.cause in (expected, "unknown")
    if d.verdict == "no_stiction":
        assert d.cause == expected


def test_noise_only_is_no_stiction():
    d = diagnose(sim_loop(thesis_process(), PI(0.15, 1.0), Linear(), 2000, noise_var=0.2), FAST)
    assert d.verdict == "no_stiction" and d.cause == "none"


@pytest.mark.parametrize("scale", [0.0, 1e-60])
def test_pv_dead_while_op_travels_is_reported(scale):
    rng = np.random.default_rng(0)
    op = 30 + np.linspace(0, 20, 1500) + 0.05 * rng.standard_normal(1500)
    pv = 5.0 + scale * rng.standard_normal(1500) if scale else np.full(1500, 5.0)
    d = diagnose(Loop(pv=pv, op=op, ts=1.0, name="dead"), FAST)
    assert d.verdict == "inconclusive"
    assert any("stuck valve or dead instrument" in w for w in d.warnings) or "dead instrument" in d.reason


def test_bad_data_degrades_not_crashes():
    rng = np.random.default_rng(0)
    pv = rng.standard_normal(300)
    pv[::3] = np.nan
    d = diagnose(Loop(pv=pv, op=np.full(300, np.nan), ts=1.0), FAST)
    assert d.verdict in VERDICTS and d.cause in CAUSES
    assert d.verdict == "inconclusive"


def test_evidence_table_consistent():
    d = diagnose(sim_loop(thesis_process(), PI(0.15, 1.0), Choudhury(6.0, 4.0), 1500), FAST)
    for e in d.evidence:
        assert e.says in ("stiction", "no_stiction", "n/a")
        assert e.agrees == (e.says == "stiction")


def test_rejects_non_loop():
    with pytest.raises(InputError, match="Loop"):
        diagnose({"pv": [1, 2, 3]})


def stuck_valve_loop(n=2000, noise_sd=0.45, with_mv=True, seed=0):
    """A valve stuck for good: PV sits below SP with only its noise, the PI's
    integral winds OP up at Ki e per sample until it saturates, MV never moves."""
    rng = np.random.default_rng(seed)
    pv = noise_sd * rng.standard_normal(n)
    sp = np.ones(n)
    e = sp - pv
    op = np.clip(50.0 + np.cumsum(0.02 * e) + 0.15 * e, 0.0, 100.0)
    return Loop(pv=pv, op=op, sp=sp, mv=np.full(n, 50.0) if with_mv else None, ts=1.0)


def test_pv_only_noise_while_op_ramps_is_not_called_healthy():
    d = diagnose(stuck_valve_loop(with_mv=False), FAST)
    assert d.verdict == "inconclusive"
    assert "stuck valve" in d.reason and "dead instrument" in d.reason
    # with the position measured the stuck valve itself is seen
    assert diagnose(stuck_valve_loop(with_mv=True), FAST).verdict == "stiction"


@pytest.mark.parametrize("with_mv", [False, True])
def test_pv_frozen_is_its_own_cause(with_mv):
    """PV never moves while OP travels: the cause is the finding to act on, whatever the verdict."""
    d = diagnose(stuck_valve_loop(with_mv=with_mv, seed=3), FAST)
    assert d.cause == "stuck_valve_or_dead_instrument" and d.cause in CAUSES
    assert d.verdict == ("stiction" if with_mv else "inconclusive")
    if not with_mv:
        assert "check the instrument" in d.reason and "inconclusive" in d.reason


def test_whole_pipeline_fills_size_model_check_and_advice():
    d = diagnose(sim_loop(thesis_process(), PI(0.15, 1.0), Choudhury(6.0, 4.0), 1500, noise_var=0.05,
                          with_mv=False))
    assert d.verdict == "stiction"
    assert 4.0 < d.S < 8.0
    assert d.model_check is not None or "model_check" in d.failures
    assert d.compensation is not None or "compensation" in d.failures


@settings(max_examples=6, deadline=None)
@given(S=st.floats(2.0, 12.0), jf=st.floats(0.1, 1.0), noise_var=st.sampled_from([0.0, 0.01, 0.1]),
       seed=st.integers(0, 10_000))
def test_property_sticky_thesis_loop_is_found_without_mv(S, jf, noise_var, seed):
    loop = sim_loop(thesis_process(), PI(0.15, 1.0), Kano(S, jf * S), 1500, noise_var=noise_var, seed=seed,
                    with_mv=False)
    assert diagnose(loop, FAST).verdict == "stiction"


@settings(max_examples=6, deadline=None)
@given(period=st.floats(20.0, 300.0), amp=st.floats(0.5, 3.0), noise_var=st.sampled_from([0.01, 0.1]),
       fopdt_loop=st.booleans(), seed=st.integers(0, 10_000))
def test_property_external_sinusoid_is_no_false_alarm(period, amp, noise_var, fopdt_loop, seed):
    proc, ctrl = (fopdt(1.0, 20.0, 5.0), PI(1.0, 20.0)) if fopdt_loop else (thesis_process(), PI(0.15, 1.0))
    loop = sim_loop(proc, ctrl, Linear(), 1500, noise_var=noise_var, dist=(Sinusoid(amp, period),), seed=seed,
                    with_mv=False)
    assert diagnose(loop, FAST).verdict != "stiction"


def _brief_holds(seed, n=10000, n_ep=12, hold=10):
    """A wandering, non-oscillating loop in which PV happens to hold for a few
    samples while OP ramps, then steps, a dozen times: 1 % of the record."""
    from scipy.signal import lfilter

    rng = np.random.default_rng(seed)
    wander = lfilter([0.02], [1.0, -0.98], rng.standard_normal(n))
    pv = 10.0 + wander + 0.002 * rng.standard_normal(n)
    op = 50.0 - 2.0 * wander + 0.01 * rng.standard_normal(n)
    for k, s in enumerate(np.linspace(300, n - 300 - hold, n_ep).astype(int)):
        sgn = 1.0 if k % 2 else -1.0
        pv[s:s + hold] = pv[s] + 0.002 * rng.standard_normal(hold)
        op[s:s + hold] += sgn * 0.3 * np.linspace(0.0, 1.0, hold)
        op[s + hold:] += sgn * 0.3
        pv[s + hold:] += sgn * 0.08
    return Loop(pv=pv, op=op, ts=1.0)


@pytest.mark.parametrize("seed", [1, 2, 3])
def test_brief_chance_holds_without_oscillation_are_not_stiction(seed):
    d = diagnose(_brief_holds(seed), FAST)
    assert d.stickslip is not None and d.stickslip.count >= cfg_min_episodes()
    assert not d.oscillation.detected
    (ev,) = [e for e in d.evidence if e.test == "stickslip"]
    assert ev.says == "n/a", ev.reason
    assert d.verdict == "no_stiction", d.reason


def cfg_min_episodes():
    return DiagnoseConfig().min_episodes


@pytest.mark.parametrize("seed", [1, 2])
def test_unstable_loop_clipped_at_op_limits_is_no_false_alarm(seed):
    # A PI gain past the stability limit: OP swings between 0 and 100 %, a relay
    # in the loop that squares the cycle like a sticky valve would.
    loop = sim_loop(thesis_process(), PI(0.38, 1.0), Linear(), 1000, noise_var=0.01, seed=seed, skip=300,
                    with_mv=False)
    d = diagnose(loop, FAST)
    assert d.quality.saturation_share >= FAST.max_saturation
    assert d.verdict != "stiction", d.reason
    assert any("limit" in w for w in d.warnings)


def _level_loop(valve, *, dist=(), noise_var=0.01, seed=0, n=2000, ctrl=None):
    """A level loop: integrating process (0.02 %/s per % of valve, 3 s dead time) under PI, no MV."""
    loop = sim_loop(integrating(0.02, 3.0, 1.0), ctrl or PI(1.0, 50.0), valve, n, noise_var=noise_var, dist=dist,
                    seed=seed, skip=300, with_mv=False)
    return dataclasses.replace(loop, loop_type="level")


@pytest.mark.parametrize("noise_var", [0.01, 0.05])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_sticky_valve_on_a_level_loop_is_found_without_mv(noise_var, seed):
    d = diagnose(_level_loop(Kano(6.0, 2.0), noise_var=noise_var, seed=seed), FAST)
    assert d.verdict == "stiction", d.reason
    says = {e.test: e.says for e in d.evidence}
    # the integrator's ramps are seen (PV piecewise linear behind the sticky valve)
    assert says.get("level_curve_fit") == "stiction"


@pytest.mark.parametrize("period", [100.0, 200.0])
@pytest.mark.parametrize("seed", [0, 1, 2])
def test_linear_level_loop_with_sinusoidal_load_is_no_stiction(period, seed):
    d = diagnose(_level_loop(Linear(), dist=(Sinusoid(2.5, period),), seed=seed), FAST)
    assert d.verdict == "no_stiction", d.reason


@pytest.mark.parametrize("noise_var", [0.1, 0.3])
def test_noisy_linear_level_loop_with_sinusoidal_load_is_no_false_alarm(noise_var):
    for seed in range(2):
        for period, amp in ((100.0, 1.0), (200.0, 2.5), (400.0, 2.5)):
            d = diagnose(_level_loop(Linear(), dist=(Sinusoid(amp, period),), noise_var=noise_var, seed=seed), FAST)
            assert d.verdict != "stiction", d.reason


@pytest.mark.parametrize("valve", ["choudhury", "kano"])
@pytest.mark.parametrize("S,J,seed", [(6.0, 4.0, 0), (12.0, 4.0, 1), (10.0, 2.0, 2)])
def test_slip_jump_J_is_identified_without_mv(valve, S, J, seed):
    # thesis 4.5.2: the ellipse sees S only; the Hammerstein identification must give J
    v = Choudhury(S, J) if valve == "choudhury" else Kano(S, J)
    d = diagnose(sim_loop(thesis_process(), PI(0.15, 1.0), v, 2500, noise_var=0.05, seed=seed,
                          with_mv=False))
    assert d.verdict == "stiction"
    assert d.J == pytest.approx(J, rel=0.4)


@pytest.mark.parametrize("valve", [
    # measured since the seed S is quantified on the fit part with the fit part's
    # period (issue 15): |S err| 0.33, 0.14, 0.06, 0.23 (2 of 4 within 20 %, median
    # 0.185); at S = 4 the identification seeded at 2.69 finds J = 0.1 and keeps
    # the ellipse's S. Not tuned away.
    pytest.param("choudhury", marks=pytest.mark.xfail(strict=True, reason="seed on the fit part: 2 of 4 within 20 %")),
    "kano"])
def test_identification_refines_the_ellipse_S_on_slow_loops(valve):
    # A slow FOPDT loop limit-cycles in a sharp PV-OP parallelogram that the
    # fundamental-only ellipse (thesis 4.5) reads narrow; the Hammerstein fit of
    # the valve (Jelali 2008) must bring the reported S back towards the truth.
    V = Choudhury if valve == "choudhury" else Kano
    errs, ellipse_errs = [], []
    for S, J in ((4.0, 2.0), (6.0, 4.0), (10.0, 5.0), (5.0, 3.0)):
        d = diagnose(sim_loop(fopdt(1.5, 20.0, 4.0), PI(0.3, 20.0), V(S, J), 4000, noise_var=1e-3, seed=3,
                              with_mv=False), FAST)
        assert d.verdict == "stiction", d.reason
        errs.append(abs(d.S - S) / S)
        ellipse_errs.append(abs(d.quantification.S - S) / S)
    assert min(ellipse_errs) > 0.15, ellipse_errs  # the bias the refinement must remove is there
    assert sum(e <= 0.2 for e in errs) >= 3, errs
    assert np.median(errs) <= 0.15, errs
    assert np.median(errs) < 0.6 * np.median(ellipse_errs), (errs, ellipse_errs)


@pytest.mark.parametrize("S,J", [(4.0, 2.0), (6.0, 2.0), (8.0, 4.0)])
@pytest.mark.parametrize("seed", [2, 3])
def test_slow_sticky_level_loop_without_a_regular_cycle_is_found(S, J, seed):
    # A loosely tuned level loop (Kc 0.5, Ti 100 s) cycles too slowly for 1000
    # samples to show a regular oscillation; the valve's held flow is a held
    # slope of PV while OP winds up, then a jump of the slope.
    d = diagnose(_level_loop(Kano(S, J), seed=seed, n=1000, ctrl=PI(0.5, 100.0)), FAST)
    assert d.verdict == "stiction", (d.reason, [(e.test, e.says) for e in d.evidence])


def test_a_linear_bicoherence_is_no_evidence_against_a_sticky_level_loop():
    # behind an integrator the stiction cycle is a symmetric triangle: its
    # bicoherence vanishes like a sine's, so "linear" must not vote against it
    rows = []
    for seed in (3, 4):
        d = diagnose(_level_loop(Kano(6.0, 2.0), seed=seed), FAST)
        rows += [e for e in d.evidence if e.test == "bicoherence"]
    assert rows
    assert all(e.says != "no_stiction" for e in rows), [(e.says, e.value) for e in rows]
    # on a self-regulating loop a linear bicoherence still counts against stiction
    d = diagnose(sim_loop(fopdt(1.0, 20.0, 5.0), PI(1.0, 20.0), Linear(), 2000, noise_var=0.01,
                          dist=(Sinusoid(2.5, 120.0),), seed=0, with_mv=False), FAST)
    assert [e.says for e in d.evidence if e.test == "bicoherence"] == ["no_stiction"]


@pytest.mark.parametrize("kc,ti,noise_var", [(1.2, 40.0, 0.03), (0.7, 80.0, 0.1)])
def test_small_slope_steps_of_a_sticky_level_loop_are_slips(kc, ti, noise_var):
    # a level process apart from the benches' (0.025 %/s per %, 4 s dead time):
    # the valve's slips change PV's slope by only a few of its noise bands, yet
    # a held slope while OP winds up, then a step of the slope, is the valve
    def level(valve, seed, dist=()):
        loop = sim_loop(integrating(0.025, 4.0, 1.0), PI(kc, ti), valve, 1500, noise_var=noise_var, dist=dist,
                        seed=seed, skip=300, with_mv=False)
        return dataclasses.replace(loop, loop_type="level")
    found = [diagnose(level(v, seed), FAST).verdict for v in (Kano(5.0, 1.0), Choudhury(4.0, 1.0), Kano(6.0, 0.5))
             for seed in (11, 12, 13)]
    assert found.count("stiction") >= 8, found
    for seed in (11, 12):
        for period, amp in ((150.0, 1.5), (350.0, 2.0), (500.0, 2.0)):
            d = diagnose(level(Linear(), seed, (Sinusoid(amp, period),)), FAST)
            assert d.verdict != "stiction", d.reason


def test_noisy_slow_sticky_level_loop_is_never_cleared():
    # Kc 0.5, Ti 100 s behind a sticky valve: a 600-900-sample cycle, 1.1-1.7
    # cycles in 1000 samples under noise. No regular oscillation can be shown,
    # but the swing is there: the loop is found or left open with a request for
    # a longer record, never cleared.
    found = 0
    for S, J in ((3.0, 1.5), (6.0, 2.0), (5.0, 1.0)):
        for seed in (4, 5, 6, 7):
            d = diagnose(_level_loop(Kano(S, J), seed=seed, n=1000, noise_var=0.1, ctrl=PI(0.5, 100.0)), FAST)
            assert d.verdict != "no_stiction", d.reason
            if d.verdict == "inconclusive":
                assert "at least 3 cycles" in d.reason, d.reason
            found += d.verdict == "stiction"
    assert found >= 4


@pytest.mark.parametrize("period", [500.0, 700.0])
def test_slow_load_on_a_short_record_asks_for_a_longer_one(period):
    # a linear level loop under a load slower than the record can confirm
    d = diagnose(_level_loop(Linear(), dist=(Sinusoid(1.5, period),), seed=4, n=1000, noise_var=0.1,
                             ctrl=PI(0.5, 100.0)), FAST)
    assert d.verdict == "inconclusive", d.reason
    assert d.oscillation.swing_period_samples == pytest.approx(period, rel=0.15)
    assert "at least 3 cycles" in d.reason


@pytest.mark.parametrize("period", [150.0, 300.0])
@pytest.mark.parametrize("seed", [5, 6])
def test_linear_level_loop_under_a_sinusoidal_load_is_cleared(period, seed):
    # PV's half cycles are sinusoidal (a linear valve passes the load's shape),
    # not the ramps a held valve makes: the loop is cleared, not left undecided.
    d = diagnose(_level_loop(Linear(), dist=(Sinusoid(1.5, period),), noise_var=0.05, seed=seed), FAST)
    assert d.verdict == "no_stiction", (d.reason, [(e.test, e.says, e.value) for e in d.evidence])


@pytest.mark.parametrize("seed", [0, 1, 2, 3])
def test_noisy_fopdt_loop_under_a_slow_load_is_no_false_alarm(seed):
    # A fitted slip jump buys a linear loop a little (held-out gain ~0.1) when
    # the noise is high and the record short; that must not tip the verdict.
    loop = sim_loop(fopdt(1.0, 20.0, 5.0), PI(1.0, 20.0), Linear(), 1000, noise_var=0.1,
                    dist=(Sinusoid(1.0, 200.0),), seed=seed, skip=300, with_mv=False)
    d = diagnose(loop)
    assert d.verdict != "stiction", (d.reason, [(e.test, e.says, e.value) for e in d.evidence])


@pytest.mark.parametrize("period", [150.0, 300.0])
@pytest.mark.parametrize("seed", [3, 4, 5])
def test_level_loop_under_a_sinusoidal_load_is_cleared_on_other_tuning(period, seed):
    # parameters apart from bench_isdb's sweep_level: the PV's sinusoidal half
    # cycles (and, for the slow load, its curvature) now say no stiction
    d = diagnose(_level_loop(Linear(), dist=(Sinusoid(1.5, period),), noise_var=0.05, seed=seed,
                             ctrl=PI(0.7, 80.0)), FAST)
    assert d.verdict == "no_stiction", d.reason
