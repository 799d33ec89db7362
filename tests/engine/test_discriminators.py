"""Discriminators: each finds the shape hidden in generated signals (Horch 1999,
Singhal & Salsbury 2005, Rossi & Scali 2005)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.discriminators import (
    area_ratio,
    controller_phase,
    curve_fit_index,
    half_cycles,
    horch_xcorr,
    level_curve_fit_index,
    level_kink_kurtosis,
    linear_relation,
    op_curve_fit_index,
)
from engine.errors import InputError, InsufficientData


def relay_pv(n=3000, period=100, tau=6.0, noise=0.02, seed=0):
    """First-order response to a square-wave valve: the PV of a sticky self-regulating loop."""
    rng = np.random.default_rng(seed)
    u = np.sign(np.sin(2 * np.pi * np.arange(n) / period))
    a = np.exp(-1.0 / tau)
    y = np.zeros(n)
    for k in range(1, n):
        y[k] = a * y[k - 1] + (1 - a) * u[k - 1]
    return y + noise * rng.standard_normal(n)


def sine(n=3000, period=100, noise=0.02, seed=0, phase=0.0):
    rng = np.random.default_rng(seed)
    return np.sin(2 * np.pi * np.arange(n) / period + phase) + noise * rng.standard_normal(n)


@settings(max_examples=15, deadline=None)
@given(period=st.integers(40, 200), seed=st.integers(0, 1000))
def test_curve_fit_index_separates_relay_from_sine(period, seed):
    st_ = curve_fit_index(relay_pv(period=period, tau=period / 15, seed=seed), period_samples=period)
    sn = curve_fit_index(sine(period=period, seed=seed), period_samples=period)
    assert st_.says == "stiction"
    assert sn.says != "stiction"
    assert st_.value > sn.value + 0.3


@settings(max_examples=15, deadline=None)
@given(period=st.integers(40, 200), seed=st.integers(0, 1000))
def test_area_ratio_sine_is_one_relay_above(period, seed):
    e_sin = area_ratio(sine(period=period, seed=seed), period_samples=period)
    assert abs(e_sin.value - 1.0) < 0.12
    e_st = area_ratio(relay_pv(period=period, tau=period / 15, seed=seed), period_samples=period)
    assert e_st.says == "stiction" and e_st.value > 1.3


def test_area_ratio_not_for_integrating():
    assert area_ratio(sine(), integrating=True).says == "n/a"


def test_horch_odd_and_even():
    n, P = 4000, 100
    pv = relay_pv(n=n, period=P)
    op_odd = np.cumsum(-(pv - pv.mean())) * 0.01  # integral action: quarter-period shift
    assert horch_xcorr(op_odd, pv, period_samples=P).says == "stiction"
    op_even = -pv + 0.01 * np.random.default_rng(1).standard_normal(n)  # OP mirrors PV
    res = horch_xcorr(op_even, pv, period_samples=P)
    assert res.says == "no_stiction" and res.value < 0.2


def test_horch_gated_by_integral_dominant_controller():
    n, P = 3000, 100
    pv = sine(n=n, period=P)
    e = -pv
    op = np.cumsum(0.2 * e)  # pure integral controller
    ph = controller_phase(op, e, P)
    assert ph < -80
    assert horch_xcorr(op, pv, period_samples=P, controller_phase_deg=ph).says == "n/a"
    op_p = 2.0 * e + np.cumsum(0.001 * e)  # proportional-dominant
    assert abs(controller_phase(op_p, e, P)) < 20


def test_half_cycles_ignore_noise_at_crossings():
    x = sine(n=1000, period=100, noise=0.05)
    cr = half_cycles(x, 0.3)
    assert abs(cr.size - 20) <= 1
    assert np.all(np.diff(cr) > 30)


def test_invalid_input_named():
    with pytest.raises(InsufficientData, match="pv"):
        curve_fit_index(np.ones(10))
    with pytest.raises(InputError, match="1-D"):
        area_ratio(np.ones((10, 10)))
    with pytest.raises(InputError, match="same length"):
        horch_xcorr(np.arange(100.0), np.sin(np.arange(120.0)))


def test_constant_signals_give_na():
    assert horch_xcorr(np.ones(500), sine(n=500)).says == "n/a"
    assert curve_fit_index(np.zeros(500)).says == "n/a"


def _pi_op_behind_sticky_valve(n=3000, period=100, kc=0.3, ti=20.0, noise=0.02, seed=0):
    """OP of a PI controller whose error is square-like (PV of a sticky
    self-regulating loop): proportional steps plus integral ramps."""
    e = relay_pv(n=n, period=period, tau=period / 15, noise=noise, seed=seed)
    e = e - e.mean()
    return -(kc * e + np.cumsum(e) / ti)


@settings(max_examples=15, deadline=None)
@given(period=st.integers(40, 200), seed=st.integers(0, 1000))
def test_op_curve_fit_finds_the_triangular_op_of_a_sticky_loop(period, seed):
    tri = op_curve_fit_index(_pi_op_behind_sticky_valve(period=period, ti=period / 4, seed=seed),
                             period_samples=period)
    sn = op_curve_fit_index(sine(period=period, seed=seed, phase=0.7), period_samples=period)
    assert tri.test == "op_curve_fit"
    assert tri.says == "stiction", tri.reason
    assert sn.says == "no_stiction", sn.reason
    assert "OP half cycles" in tri.reason


def test_op_curve_fit_not_for_integrating():
    assert op_curve_fit_index(sine(), period_samples=100, integrating=True).says == "n/a"


def _level_behind_sticky_valve(n=3000, period=300, noise=0.05, seed=0):
    """PV of an integrating process fed by a valve that holds between slips.

    Per cycle the valve sits open (+1), slips to balance (0), sits closed (-1),
    slips back to balance (0), each hold of random length around a quarter
    period (the controller brings the level back, so the open and closed holds
    of one cycle are equal): the flow is a staircase, the level piecewise linear.
    """
    rng = np.random.default_rng(seed)
    parts = []
    while sum(p.size for p in parts) < n:
        ramp = int(max(5, rng.normal(period / 4.0, period / 20.0)))
        flat = rng.normal(period / 4.0, period / 20.0, size=2).clip(3, None).astype(int)
        parts += [np.ones(ramp), np.zeros(flat[0]), -np.ones(ramp), np.zeros(flat[1])]
    flow = np.concatenate(parts)[:n]
    pv = np.cumsum(flow) / (period / 8.0)
    return pv - pv.mean() + noise * rng.standard_normal(n)


@settings(max_examples=10, deadline=None)
@given(period=st.integers(120, 400), noise=st.sampled_from([0.01, 0.05, 0.15]), seed=st.integers(0, 1000))
def test_level_curve_fit_finds_the_ramps_of_an_integrating_loop(period, noise, seed):
    st_ = level_curve_fit_index(_level_behind_sticky_valve(period=period, noise=noise, seed=seed),
                                period_samples=period)
    assert st_.test == "level_curve_fit"
    assert st_.says == "stiction", st_.reason


@settings(max_examples=10, deadline=None)
@given(period=st.integers(60, 400), seed=st.integers(0, 1000))
def test_level_curve_fit_clears_a_sinusoidal_level(period, seed):
    sn = level_curve_fit_index(sine(period=period, seed=seed, noise=0.01, phase=0.3), period_samples=period)
    assert sn.says == "no_stiction", sn.reason


@pytest.mark.parametrize("noise", [0.1, 0.3])
def test_level_curve_fit_never_calls_a_noisy_sine_ramps(noise):
    # noise rounds both fits alike: it may leave the figure uncertain, never flip it
    for seed in range(3):
        assert level_curve_fit_index(sine(period=200, seed=seed, noise=noise), period_samples=200).says != "stiction"


def test_level_kink_kurtosis_exact_shapes():
    # a sinusoid's curvature is sinusoidal (arcsine distribution, kurtosis 1.5);
    # a triangle's is zero between pulses at its kinks
    t = np.arange(2400)
    sn = level_kink_kurtosis(np.sin(2 * np.pi * t / 240.0), period_samples=240.0)
    assert sn.test == "level_kink_kurtosis" and sn.value == pytest.approx(1.5, abs=0.05)
    assert sn.says == "no_stiction"
    tri = level_kink_kurtosis(2 * np.abs((t / 240.0) % 1.0 - 0.5), period_samples=240.0)
    assert tri.says == "stiction", tri.reason


@settings(max_examples=10, deadline=None)
@given(period=st.integers(120, 400), noise=st.sampled_from([0.01, 0.05, 0.15]), seed=st.integers(0, 1000))
def test_level_kink_kurtosis_never_clears_the_ramps_of_a_sticky_level(period, noise, seed):
    # ramps and flats (a Kano valve's middle stop) put kinks close together: the
    # curvature is dense, but never sinusoidal
    r = level_kink_kurtosis(_level_behind_sticky_valve(period=period, noise=noise, seed=seed),
                            period_samples=period)
    assert r.says != "no_stiction", r.reason


@settings(max_examples=20, deadline=None)
@given(period=st.integers(30, 400), seed=st.integers(0, 10_000))
def test_level_kink_kurtosis_noise_alone_is_never_kinks(period, seed):
    r = level_kink_kurtosis(np.random.default_rng(seed).normal(size=2000), period_samples=period)
    assert r.says != "stiction", r.reason


def test_level_kink_kurtosis_invalid_input():
    with pytest.raises(InsufficientData):
        level_kink_kurtosis(np.ones(10), period_samples=100.0)
    assert level_kink_kurtosis(sine(), period_samples=float("nan")).says == "n/a"


def _p_only_level(n=6000, kc=3.0, ti=None, S=0.0, seed=0):
    """A level under proportional-only (or PI) control of its outflow valve, a
    wandering inflow and noisy level transmitter; with S > 0 the valve sticks
    (it moves only once OP has left its last position by S, then jumps there)."""
    rng = np.random.default_rng(seed)
    inflow = 50 + np.cumsum(rng.normal(0, 0.05, n))
    inflow = inflow - np.convolve(inflow, np.ones(401) / 401, mode="same") + 50
    h, integ, x = 50.0, 0.0, 50.0
    pv, op = np.empty(n), np.empty(n)
    for k in range(n):
        pv[k] = h + 0.05 * rng.standard_normal()
        e = 50.0 - pv[k]
        if ti is not None:
            integ += kc * e / ti
        op[k] = np.clip(50.0 - kc * e - integ, 0, 100)
        if abs(op[k] - x) > S:
            x = op[k]
        h += 0.02 * (inflow[k] - x)
    return op, 50.0 - pv


def test_linear_relation_sees_proportional_only_control():
    # OP = bias - Kc e: a straight line in the PV-OP plane whatever the load
    op, e = _p_only_level()
    r = linear_relation(op, e, period_samples=400.0)
    assert r.says == "no_stiction" and r.value > 0.95, r.reason


def test_linear_relation_never_says_so_for_a_sticky_pi_loop():
    # under PI the integral keeps OP travelling while the stuck valve holds PV
    op, e = _p_only_level(kc=1.0, ti=200.0, S=4.0, seed=1)
    r = linear_relation(op, e, period_samples=400.0)
    assert r.says == "n/a" and r.value < 0.9, r.reason


def test_linear_relation_needs_cycles_and_motion():
    # under 2 cycles a PI's OP and error both follow the one swing: not read
    op, e = _p_only_level(n=1000, ti=60.0)
    assert "under 2 cycles" in linear_relation(op, e, period_samples=800.0).reason
    assert linear_relation(np.full(500, 50.0), e[:500]).says == "n/a"
    with pytest.raises(InputError):
        linear_relation(op, e[:-1])


def test_linear_relation_reads_proportional_only_control_on_a_short_record():
    """Under 2 cycles OP still a static copy of the error sample by sample:
    proportional-only control is read (issue 17: short P-only level windows
    whose stick-slip counters voted stiction)."""
    op, e = _p_only_level(n=1000)
    d = linear_relation(op, e, period_samples=800.0)
    assert d.says == "no_stiction" and "static copy" in d.reason


def test_linear_relation_reads_averaging_control_on_a_short_record():
    """Under 2 cycles a PI whose proportional action dominates at the swing
    (averaging level control, w Ti large) keeps OP in phase with the error:
    read as no stiction (issue 17: averaging level loops left without a vote)."""
    op, e = _p_only_level(n=1500, kc=1.0, ti=400.0)
    d = linear_relation(op, e, period_samples=1000.0)
    assert d.says == "no_stiction" and "in phase" in d.reason, d.reason


def test_linear_relation_short_record_sticky_cycle_is_not_read_as_averaging():
    """A sticky valve's cycle under PI on a self-regulating process is the
    integral action ramping OP while PV holds: OP in quadrature with the
    error, so 1.5 cycles of it give no witness against."""
    from engine.simulate import PI, fopdt, simulate_loop
    from engine.valves import Choudhury

    sim = simulate_loop(fopdt(1.0, 20.0, 2.0), PI(0.8, 30.0, 1.0), Choudhury(4.0, 1.0), 5000,
                        noise_var=0.02**2, rng=0)
    e = sim.sp - sim.pv
    d = linear_relation(sim.op[-900:], e[-900:], period_samples=600.0)
    assert d.says == "n/a" and "under 2 cycles" in d.reason, d.reason


# ----------------------------------------------------------------- setpoint steps (issue 17)

def _step_loop(valve, *, seed=0, n=9000, noise=0.02, slow_integral=20.0):
    """A flow loop (fast FOPDT) under slow integral action with setpoint steps of
    mixed size and sign every 500 samples: the sticky flow loops of issue 17's
    class 1 with ``valve`` a Choudhury valve, their healthy twins with None."""
    from engine.simulate import PI, fopdt, setpoint_sequence, simulate_loop

    rng = np.random.default_rng(seed)
    values = np.cumsum(rng.choice([-1.0, 1.0], 17) * rng.uniform(0.5, 3.0, 17))
    sp = setpoint_sequence(n, [(500.0 * (i + 1), float(v)) for i, v in enumerate(values)])
    proc = fopdt(1.0, 3.0, 1.0)
    sim = simulate_loop(proc, PI(0.6, 3.0 * slow_integral, 1.0), valve, n, sp=sp, noise_var=noise**2, rng=seed)
    return sim.op, sim.pv, sim.sp


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_setpoint_steps_answered_late_behind_a_sticky_valve(seed):
    """A Choudhury valve (S 2 %, J 0.2 %) under slow integral action: steps whose
    proportional kick stays inside the band are answered only after OP crept
    through it, and the OP travel read is S's size."""
    from engine.discriminators import setpoint_step_response
    from engine.valves import Choudhury

    op, pv, sp = _step_loop(Choudhury(2.0, 0.2), seed=seed)
    d = setpoint_step_response(op, pv, sp)
    assert d.says == "stiction", d.reason
    assert 0.5 * 2.0 <= d.value <= 2.0 * 2.0
    assert not d.unanswered


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_setpoint_steps_answered_alike_by_a_healthy_loop(seed):
    """The same loops with a linear valve: every step answered after the same
    time (superposition), so the reading never says stiction."""
    from engine.discriminators import setpoint_step_response

    op, pv, sp = _step_loop(None, seed=seed)
    d = setpoint_step_response(op, pv, sp)
    assert d.says == "n/a", d.reason
    assert d.answered >= 10 and not d.unanswered


def test_setpoint_steps_ignored_by_a_stuck_valve():
    """A valve stuck for good (a band larger than OP's whole travel): PV is
    noise only, answers no step while OP winds through them: unanswered."""
    from engine.discriminators import setpoint_step_response
    from engine.valves import Choudhury

    op, pv, sp = _step_loop(Choudhury(400.0, 0.0), seed=3)
    d = setpoint_step_response(op, pv, sp)
    assert d.unanswered, d.reason
    assert d.says == "n/a"


def test_setpoint_step_response_without_steps_is_na():
    from engine.discriminators import setpoint_step_response

    rng = np.random.default_rng(0)
    pv = rng.normal(size=2000)
    d = setpoint_step_response(50 + 0.1 * pv, pv, np.zeros(2000))
    assert d.says == "n/a" and not d.unanswered
    with pytest.raises(InputError):
        setpoint_step_response(np.zeros(10), np.zeros(11), np.zeros(10))
