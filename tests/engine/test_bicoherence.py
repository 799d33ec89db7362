"""Tests of engine.bicoherence (Choudhury, Shah and Thornhill 2004).

Linear Gaussian records (white noise, AR(2), the thesis PI loop without
stiction, a sinusoidal load through that loop) must not be called nonlinear in
>= 95 % of 40 seeded records; sticky-valve limit cycles of the thesis loop must.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st
from scipy import signal

from engine.bicoherence import bicoherence, bicoherence_test, filter_band
from engine.errors import InputError, InsufficientData
from engine.oscillation import detect_oscillation
from engine.simulate import Sinusoid
from engine.valves import Choudhury, Kano, Linear
from tests.engine.strategies import thesis_loop


def thesis_error(valve, **kw):
    op, pv, mv, sp = thesis_loop(valve, **kw)
    return sp - pv


# ----------------------------------------------------------------------------- exact cases
def test_quadratic_phase_coupling_of_thesis_eq_4_3():
    """Thesis eq. 4.3: f1 = 0.12, f2 = 0.18, f3 = 0.30 phase coupled: one peak."""
    rng = np.random.default_rng(0)
    t = np.arange(1, 4097)
    y = (
        np.sin(2 * np.pi * 0.12 * t + np.pi / 3)
        + np.sin(2 * np.pi * 0.18 * t + np.pi / 12)
        + 0.1 * np.sin(2 * np.pi * 0.30 * t + 5 * np.pi / 12)
        + 0.1 * rng.standard_normal(t.size)
    )
    res = bicoherence_test(y)
    assert res.quadratic and res.nonlinear
    assert res.f1 == pytest.approx(0.12, abs=1.5 / res.nfft)
    assert res.f2 == pytest.approx(0.18, abs=1.5 / res.nfft)
    assert res.max_bic2 > 0.5


def test_uncoupled_phases_are_not_quadratic():
    """Same three sines with random phases per segment length: no coupling."""
    rng = np.random.default_rng(1)
    t = np.arange(4096)
    # phase of the 0.30 component wanders: f3 is present but not coupled
    wander = np.cumsum(rng.standard_normal(t.size)) * 0.3
    y = (
        np.sin(2 * np.pi * 0.12 * t)
        + np.sin(2 * np.pi * 0.18 * t)
        + np.sin(2 * np.pi * 0.30 * t + wander)
        + rng.standard_normal(t.size)
    )
    assert not bicoherence_test(y).quadratic


def _hann_overlap_correlation(nfft: int, step: int) -> float:
    """Correlation of one frequency's DFT in two Hann segments ``step`` apart on
    white noise: sum w(n) w(n + step) / sum w(n)^2 (Welch 1967)."""
    w = np.hanning(nfft)
    return float(np.sum(w[: nfft - step] * w[step:]) / np.sum(w * w))


@pytest.mark.parametrize("overlap", [0.0, 0.5])
def test_estimator_bias_is_about_one_over_K(overlap):
    """E[bic^2] on white noise is the estimator's bias the indices must remove.

    Literature, not the code under test: for K independent segments of a
    Gaussian record ``2 K bic^2 ~ chi^2(2)``, so E[bic^2] = 1/K (Hinich 1982;
    Elgar & Guza 1988). With overlapping segments neighbours share samples: the
    triple product X(f1) X(f2) X*(f1 + f2) of two segments correlates as rho^3,
    rho the Hann overlap correlation computed here from the window (Welch 1967),
    so E[bic^2] = (1 + 2 rho^3 (K - 1) / K) / K for 50 % overlap (only next
    neighbours overlap). Measured 6 % (no overlap) and 3 % (50 %) above these:
    the ratio estimator's finite-K bias and the bins next to DC and Nyquist.
    """
    rng = np.random.default_rng(2)
    nfft = 64
    means = []
    for _ in range(20):
        b, i, j, K = bicoherence(rng.standard_normal(8192), nfft=nfft, overlap=overlap)
        means.append(b.mean())
    rho = _hann_overlap_correlation(nfft, nfft // 2) if overlap else 0.0
    assert K == (8192 - nfft) // int(round(nfft * (1 - overlap))) + 1
    assert np.mean(means) == pytest.approx((1.0 + 2.0 * rho**3 * (K - 1) / K) / K, rel=0.1)


def test_filter_band_of_the_thesis():
    assert filter_band(0.1, 0.02) == (0.004, 0.15)
    assert filter_band(0.3, 0.48) == pytest.approx((0.25, 0.5))


def test_map_is_small_and_covers_the_principal_domain():
    res = bicoherence_test(np.random.default_rng(3).standard_normal(20000))
    assert res.bicoherence.ndim == 2
    assert res.bicoherence.shape[0] <= 64 and res.bicoherence.shape[1] <= 64
    assert res.freqs.shape == (res.bicoherence.shape[0],)
    vals = res.bicoherence[np.isfinite(res.bicoherence)]
    assert vals.size > 0 and np.all((vals >= 0) & (vals <= 1))
    # outside the principal domain (f2 > f1) the map is NaN
    i, j = np.triu_indices(res.bicoherence.shape[0], k=2)
    assert np.all(np.isnan(res.bicoherence[i, j]))


# ----------------------------------------------------------------------------- false alarms
def _false_alarms(make, n_records=40):
    return sum(bicoherence_test(make(s)).nonlinear for s in range(n_records))


@pytest.mark.parametrize("n", [1000, 4096])
def test_white_noise_is_linear(n):
    assert _false_alarms(lambda s: np.random.default_rng(s).standard_normal(n)) <= 2


def test_ar2_is_linear():
    def ar2(s):
        e = np.random.default_rng(s).standard_normal(4096)
        return signal.lfilter([1.0], [1.0, -2 * 0.95 * np.cos(0.4), 0.95**2], e)

    assert _false_alarms(ar2) <= 2


def test_pi_loop_without_stiction_is_linear():
    assert _false_alarms(lambda s: thesis_error(Linear(), n=2000, noise_var=0.2, seed=s)) <= 2


def test_sinusoidal_load_through_a_linear_loop_is_linear():
    """An external oscillation is not a nonlinearity (thesis 4.5.1 step 1)."""

    def load(s):
        return thesis_error(
            Linear(),
            n=3000,
            noise_var=0.1,
            seed=s,
            disturbances=(Sinusoid(2.0, 40.0, phase=float(s)),),
        )

    assert _false_alarms(load, 20) <= 1


# ----------------------------------------------------------------------------- detections
@pytest.mark.parametrize(
    "S,J", [(1, 1), (4, 2), (6, 4), (8, 8), (10, 2), (10, 5), (10, 8), (12, 4)]
)
def test_sticky_valve_limit_cycle_is_nonlinear(S, J):
    e = thesis_error(Choudhury(float(S), float(J)))
    osc = detect_oscillation(e)
    res = bicoherence_test(e, fundamental=osc.frequency)
    assert res.nonlinear
    lo, hi = res.band
    assert lo <= osc.frequency <= hi


@pytest.mark.parametrize("noise_var", [0.05, 0.1, 0.2, 0.4, 0.5])
def test_noisy_sticky_valve_is_nonlinear(noise_var):
    hits = 0
    for seed in range(5):
        e = thesis_error(Kano(6.0, 4.0), n=2000, noise_var=noise_var, seed=seed)
        osc = detect_oscillation(e)
        hits += bicoherence_test(e, fundamental=osc.frequency).nonlinear
    assert hits >= 5


def test_asymmetric_cycle_is_quadratically_nonlinear():
    """A cycle with a second harmonic (half-wave asymmetry) has a bispectral peak."""
    rng = np.random.default_rng(4)
    t = np.arange(4096)
    ph = 2 * np.pi * t / 32
    y = np.sin(ph) + 0.5 * np.sin(2 * ph + 0.3) + 0.3 * rng.standard_normal(t.size)
    res = bicoherence_test(y, fundamental=1 / 32)
    assert res.quadratic and res.ngi > 0 and res.nli > 0


def test_slow_oscillation_is_decimated():
    t = np.arange(20000)
    ph = 2 * np.pi * t / 400
    y = np.sign(np.sin(ph)) + 0.2 * np.random.default_rng(5).standard_normal(t.size)
    res = bicoherence_test(y, fundamental=1 / 400)
    assert res.decimation > 1 and res.nonlinear
    assert res.band[0] <= 1 / 400 <= res.band[1]


# ----------------------------------------------------------------------------- properties
@settings(max_examples=30, deadline=None)
@given(f1=st.floats(0.0, 0.5), f2=st.floats(0.0, 0.5), f0=st.floats(0.002, 0.3))
def test_band_always_holds_the_fundamental(f1, f2, f0):
    lo, hi = filter_band(f1, f2, f0)
    assert 0 <= lo < hi <= 0.5
    assert lo <= f0 <= hi


@settings(max_examples=10, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), k=st.floats(0.01, 100.0), c=st.floats(-1e3, 1e3))
def test_indices_invariant_to_gain_and_offset(seed, k, c):
    x = np.random.default_rng(seed).standard_normal(2048)
    a, b = bicoherence_test(x), bicoherence_test(k * x + c)
    assert a.ngi == pytest.approx(b.ngi, abs=1e-9)
    assert a.nli == pytest.approx(b.nli, abs=1e-9)
    assert a.nonlinear == b.nonlinear


# ----------------------------------------------------------------------------- invalid input
@pytest.mark.parametrize(
    "x,kw,err",
    [
        (np.zeros((30, 30)), {}, InputError),
        (np.arange(100.0), {}, InsufficientData),
        (np.full(3000, np.nan), {}, InsufficientData),
        (np.full(3000, 2.0), {}, InputError),
        (np.random.default_rng(0).standard_normal(3000), {"overlap": 1.0}, InputError),
        (np.random.default_rng(0).standard_normal(3000), {"alpha": 0.0}, InputError),
        (np.random.default_rng(0).standard_normal(3000), {"nfft": 8}, InputError),
        (np.random.default_rng(0).standard_normal(300), {"nfft": 128}, InputError),
    ],
)
def test_invalid_input_is_rejected(x, kw, err):
    with pytest.raises(err):
        bicoherence_test(x, **kw)


@pytest.mark.parametrize("n,period", [(1500, 128.0), (900, 60.0), (20000, 128.0), (6000, 400.0)])
def test_cubic_never_calls_a_slow_sine_in_noise_nonlinear(n, period):
    # issue 17: at one cycle per segment bin 3b - 1 lay inside the fundamental's
    # Hann main lobe and a pure sine was called nonlinear 100 times in 100
    t = np.arange(n)
    fired = 0
    for seed in range(20):
        rng = np.random.default_rng(seed)
        x = np.sin(2 * np.pi * t / period + rng.uniform(0, 6.3)) + 0.3 * rng.standard_normal(n)
        r = bicoherence_test(x, fundamental=1.0 / period)
        fired += r.cubic
        if not r.cubic_applicable:
            assert r.cubic_cycles < 4 or "Nyquist" in r.cubic_reason, r.cubic_reason
        else:
            assert r.cubic_cycles >= 4
    assert fired <= 1, fired


def test_cubic_needs_four_cycles_per_segment():
    t = np.arange(1500)
    r = bicoherence_test(np.sin(2 * np.pi * t / 128.0), fundamental=1 / 128.0)
    assert not r.cubic_applicable and not r.cubic and "cycles of the fundamental" in r.cubic_reason


def test_cubic_finds_a_half_wave_symmetric_cycle():
    # a symmetric clipped cycle (odd harmonics only: zero bispectrum) with many cycles a segment
    rng = np.random.default_rng(3)
    t = np.arange(8000)
    x = np.clip(3 * np.sin(2 * np.pi * t / 25.0), -1, 1) + 0.1 * rng.standard_normal(t.size)
    r = bicoherence_test(x, fundamental=1 / 25.0)
    assert r.cubic_applicable and r.cubic, (r.harmonic_coupling, r.harmonic_threshold)
