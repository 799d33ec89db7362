"""Tests of engine.linear_fit: output-error fits of the linear part, their simulation and process."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.errors import InputError
from engine.linear_fit import (
    LinearFit,
    batch_gain_rss,
    decimation_factor,
    fit_and_simulate,
    fit_linear,
    fit_process,
    lowpass_bank,
    simulate_linear,
    simulate_process,
    tau_grid,
)
from engine.simulate import DiscreteProcess, fopdt


def _fopdt_response(u: np.ndarray, K: float, a: float, d: int, c: float) -> np.ndarray:
    """y[t] = K F_a(u)[t - d] + c with F_a the unit-gain lag started at steady state (written out)."""
    f = np.empty_like(u)
    y = u[0]
    for t in range(u.size):
        y = a * y + (1 - a) * u[t]
        f[t] = y
    return K * f[np.maximum(np.arange(u.size) - d, 0)] + c


def test_lowpass_bank_exact_small_case():
    out = lowpass_bank(np.array([[0.0, 1.0, 1.0]]), np.array([0.5]))
    assert out.tolist() == [[[0.0, 0.5, 0.75]]]


def test_tau_grid_and_decimation_factor():
    a = tau_grid(50.0, 10)
    assert a.size == 10 and np.all(np.diff(a) > 0)
    assert a[0] == pytest.approx(np.exp(-1 / 0.3)) and a[-1] == pytest.approx(np.exp(-1 / 50.0))
    assert decimation_factor(3000, 100.0, max_samples=4000, min_period_samples=20) == 1
    assert decimation_factor(40000, 1000.0, max_samples=4000, min_period_samples=20) == 10
    # the period keeps at least 20 samples: at most 5 merged
    assert decimation_factor(40000, 100.0, max_samples=4000, min_period_samples=20) == 5
    assert decimation_factor(40000, float("nan"), max_samples=4000, min_period_samples=20) == 1


def test_fit_linear_finds_a_hidden_fopdt():
    rng = np.random.default_rng(3)
    u = np.repeat(rng.uniform(30, 70, 60), 25)
    y = _fopdt_response(u, 1.7, 0.9, 6, 4.0) + rng.normal(0, 0.01, u.size)
    fit = fit_linear(u, y, 0, u.size, delays=np.arange(1, 15), poles=tau_grid(60.0, 10))
    assert fit.d == 6
    assert fit.a == pytest.approx(0.9, abs=0.005)
    assert fit.coef[0] == pytest.approx(1.7, rel=0.01) and fit.coef[-1] == pytest.approx(4.0, abs=0.5)
    sim = simulate_linear(fit, u)
    assert np.sqrt(np.mean((sim - y) ** 2)) < 0.02


def test_fixed_fit_matches_the_batch_kernel():
    rng = np.random.default_rng(4)
    u = np.repeat(rng.uniform(30, 70, 40), 20)
    y = _fopdt_response(u, -0.8, 0.8, 3, 1.0) + rng.normal(0, 0.05, u.size)
    fit = fit_linear(u, y, 50, u.size, delays=np.array([3]), poles=np.array([0.8]), refine=False)
    F = lowpass_bank(u[None, :], np.array([0.8]))[0]
    rss = batch_gain_rss(F, y, 3, 1, 50, u.size)
    assert rss[0] == pytest.approx(fit.rss, rel=1e-9)


def test_fit_process_exact_small_case_and_tap_spacing():
    fit = LinearFit(a=0.25, d=2, nb=2, coef=np.array([1.0, 3.0, 0.5]), rss=0.0, n_used=10,
                    integrating=False)
    p = fit_process(fit, 2, 0.5)
    a1 = 0.5  # 0.25 ** (1 / 2)
    assert p.delay == 4 and p.theta == pytest.approx(1.5)
    assert p.num == pytest.approx((1.0 * (1 - a1), 0.0, 3.0 * (1 - a1)))
    assert p.den == pytest.approx((1.0, -a1))
    assert p.K == pytest.approx(4.0) and p.tau == pytest.approx(-2 * 0.5 / np.log(0.25))
    one = fit_process(fit, 1, 0.5)
    assert one.num == pytest.approx((0.75, 2.25)) and one.delay == 2
    integ = fit_process(LinearFit(1.0, 3, 1, np.array([0.6, 0.0]), 0.0, 10, True), 3, 2.0)
    assert integ.den == (1.0, -1.0) and integ.num == pytest.approx((0.2,))
    assert integ.K == pytest.approx(0.1) and integ.tau == 0.0


def test_fit_process_invalid_input():
    fit = LinearFit(0.5, 1, 1, np.array([1.0, 0.0]), 0.0, 10, False)
    with pytest.raises(InputError, match="q must be"):
        fit_process(fit, 0, 1.0)
    with pytest.raises(InputError, match="ts must be"):
        fit_process(fit, 1, -1.0)


@settings(max_examples=15, deadline=None)
@given(st.integers(2, 4), st.integers(1, 4), st.floats(0.6, 0.95), st.floats(0.0, 1.0))
def test_fit_process_simulates_the_decimated_fit_at_the_full_rate(q, d, a, share):
    """The converted process, run at every sample, matches the decimated fit on its grid."""
    rng = np.random.default_rng(q * 10 + d)
    u = np.repeat(rng.uniform(30, 70, 40), 12 * q)
    b = np.array([1 - share, share]) * 2.0
    fit = LinearFit(a, d, 2, np.r_[b, 0.0], 0.0, u.size, False)
    coarse = simulate_linear(fit, u[::q])
    p = fit_process(fit, q, 1.0)
    fine = simulate_process(DiscreteProcess(*p.process), u)
    # the fine simulation lags within each held step of the decimated one; compare at the step ends
    ends = np.arange(12 * q - 1 + (d + 1) * q, u.size, 12 * q)
    assert np.allclose(fine[ends], coarse[ends // q], atol=0.05 * np.ptp(u))


def test_simulate_process_starts_at_steady_state():
    p = fopdt(2.0, 5.0, 1.0, 1.0)
    y = simulate_process(p, np.full(50, 10.0))
    assert np.allclose(y, 20.0)
    with pytest.raises(InputError, match="1-D"):
        simulate_process(p, np.zeros((2, 2)))


@pytest.mark.parametrize(("integrating", "refine", "n_poles", "with_load"),
                         [(False, False, 1, False), (False, True, 6, True), (False, False, 6, False),
                          (True, False, 1, True)])
def test_fit_and_simulate_is_fit_then_simulate_bit_for_bit(integrating, refine, n_poles, with_load):
    """The one-pass fit and simulation reuses the fit's filtered V: the same numbers as the two calls."""
    rng = np.random.default_rng(7)
    n = 3000
    u = np.clip(50 + np.cumsum(rng.normal(0, 0.5, n)), 0, 100)
    V = np.vstack([u, np.roll(u, 3)])[: 1 if n_poles == 1 else 2]
    y = _fopdt_response(u, 1.5, 0.93, 4, 2.0) + rng.normal(0, 0.05, n)
    if integrating:
        y = np.cumsum(u - u.mean()) * 1e-3 + rng.normal(0, 0.05, n)
    Z = np.vstack([np.sin(0.01 * np.arange(n)), np.cos(0.01 * np.arange(n))]) if with_load else None
    poles = np.array([0.93]) if n_poles == 1 else np.array([0.8, 0.86, 0.9, 0.93, 0.96, 0.98])
    kw = dict(Z=Z, delays=np.arange(1, 9), poles=poles, integrating=integrating, refine=refine, stride=2)
    lin = fit_linear(V, y, 40, 2100, **kw)
    got, sim = fit_and_simulate(V, y, 40, 2100, **kw)
    assert (got.a, got.d, got.nb, got.rss, got.n_used, got.integrating, got.start) == \
        (lin.a, lin.d, lin.nb, lin.rss, lin.n_used, lin.integrating, lin.start)
    assert got.coef.tobytes() == lin.coef.tobytes()
    assert sim.tobytes() == simulate_linear(lin, V, Z).tobytes()
