"""Tests of engine.oscillation (Thornhill et al. 2003 ACF zero crossings).

The thesis loop (section 4.3: G(z) = (1.45z - 1)/(z^4 - 0.8z^3), PI Kc = 0.15,
Ti = 1, Ts = 1) with a sticky valve gives the oscillating records; the period
the detector must find is measured independently from the valve's slip times.
"""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.errors import InputError, InsufficientData
from engine.oscillation import (
    autocorrelation,
    bandpass,
    detect_oscillation,
    regularity,
)
from engine.valves import Choudhury, Kano, Linear
from tests.engine.strategies import thesis_loop


def slip_period(mv):
    """Mean interval between upward valve slips: the limit cycle's true period."""
    up = np.flatnonzero(np.diff(mv) > 1e-9)
    starts = up[np.concatenate([[True], np.diff(up) > 1])]
    return float(np.mean(np.diff(starts)))


# ----------------------------------------------------------------------------- exact cases
def test_autocorrelation_of_a_sine_is_a_cosine():
    t = np.arange(4000)
    r = autocorrelation(np.sin(2 * np.pi * t / 40), max_lag=100)
    np.testing.assert_allclose(r, np.cos(2 * np.pi * np.arange(101) / 40), atol=0.03)


def test_autocorrelation_ignores_gaps():
    rng = np.random.default_rng(0)
    x = np.sin(2 * np.pi * np.arange(3000) / 50) + 0.1 * rng.standard_normal(3000)
    full = autocorrelation(x, max_lag=60)
    x_gap = x.copy()
    x_gap[rng.choice(3000, 300, replace=False)] = np.nan
    np.testing.assert_allclose(autocorrelation(x_gap, max_lag=60), full, atol=0.03)


def test_regularity_of_known_crossings():
    # intervals 10, 12, 10, 12: periods 20, 24, 20, 24
    reg = regularity([0.0, 10.0, 22.0, 32.0, 44.0])
    assert reg.period == pytest.approx(22.0)
    sd = np.std([20.0, 24.0, 20.0, 24.0], ddof=1)
    assert reg.r == pytest.approx(22.0 / (3 * sd))
    assert reg.n_crossings == 5


def test_regularity_with_too_few_crossings_is_not_regular():
    assert regularity([3.0, 8.0]).r == 0.0


def test_sine_in_noise_period_and_amplitude():
    rng = np.random.default_rng(1)
    t = np.arange(5000)
    x = 2.0 * np.sin(2 * np.pi * t / 37) + 0.5 * rng.standard_normal(t.size)
    res = detect_oscillation(x, ts=0.5)
    assert res.detected
    assert res.period_samples == pytest.approx(37, rel=0.02)
    assert res.period == pytest.approx(0.5 * res.period_samples)
    assert res.amplitude == pytest.approx(2.0, rel=0.1)
    assert res.r > 1


@pytest.mark.parametrize("S,J", [(6.0, 4.0), (10.0, 5.0), (1.0, 1.0), (12.0, 4.0)])
def test_thesis_loop_limit_cycle_period(S, J):
    op, pv, mv, sp = thesis_loop(Choudhury(S, J))
    res = detect_oscillation(sp - pv)
    assert res.detected
    assert res.period_samples == pytest.approx(slip_period(mv), rel=0.03)


def test_noisy_limit_cycle_is_found():
    # thesis Table 4.2, the noisiest case (noise variance 0.5); Kano's model (the
    # Choudhury flowchart re-sticks at every noise-driven reversal of OP)
    op, pv, mv, sp = thesis_loop(Kano(6.0, 4.0), noise_var=0.5, seed=2)
    res = detect_oscillation(sp - pv)
    assert res.detected
    assert res.period_samples == pytest.approx(slip_period(mv), rel=0.05)


def test_band_limited_variant_finds_a_cycle_buried_in_noise_and_drift():
    rng = np.random.default_rng(3)
    t = np.arange(6000)
    walk = np.cumsum(rng.standard_normal(t.size)) * 0.05
    x = np.sin(2 * np.pi * t / 60) + 1.5 * rng.standard_normal(t.size) + walk
    res = detect_oscillation(x)
    assert res.detected
    assert res.period_samples == pytest.approx(60, rel=0.05)


def test_white_noise_false_alarm_rate():
    alarms = sum(
        detect_oscillation(np.random.default_rng(s).standard_normal(2000)).detected
        for s in range(40)
    )
    assert alarms <= 2  # >= 95 % of 40 records not oscillating


def test_linear_loop_with_noise_does_not_oscillate():
    alarms = 0
    for s in range(10):
        op, pv, mv, sp = thesis_loop(Linear(), n=2000, noise_var=0.1, seed=s)
        alarms += detect_oscillation(sp - pv).detected
    assert alarms <= 1


@pytest.mark.parametrize("period", [450.0, 650.0, 800.0])
def test_a_cycle_too_slow_for_the_record_is_a_swing_not_an_oscillation(period):
    # 1.25-2.2 cycles in 1000 samples: too few ACF crossings to judge the
    # regularity, but the swing and its period are reported
    rng = np.random.default_rng(int(period))
    t = np.arange(1000)
    res = detect_oscillation(np.sin(2 * np.pi * t / period + 0.7) + 0.2 * rng.standard_normal(t.size))
    assert not res.detected
    assert res.swing_period_samples == pytest.approx(period, rel=0.15)


def test_no_swing_on_white_noise_or_on_a_regular_cycle():
    t = np.arange(2000)
    assert all(np.isnan(detect_oscillation(np.random.default_rng(s).standard_normal(2000)).swing_period_samples)
               for s in range(20))
    res = detect_oscillation(np.sin(2 * np.pi * t / 100) + 0.3 * np.random.default_rng(1).standard_normal(t.size))
    assert res.detected and np.isnan(res.swing_period_samples)


def test_four_crossings_judge_a_cycle_from_fewer_cycles():
    # 2.6 cycles: 4 ACF crossings within 3/4 of the record, not 5
    rng = np.random.default_rng(2)
    t = np.arange(1000)
    x = np.sin(2 * np.pi * t / 380) + 0.2 * rng.standard_normal(t.size)
    assert not detect_oscillation(x).detected
    res = detect_oscillation(x, min_crossings=4)
    assert res.detected and res.period_samples == pytest.approx(380, rel=0.1)


def test_constant_signal_is_not_oscillating():
    res = detect_oscillation(np.full(500, 3.0))
    assert not res.detected and np.isnan(res.period)


def test_bandpass_keeps_in_band_and_removes_out_of_band():
    t = np.arange(4096)
    a = np.sin(2 * np.pi * 0.05 * t)
    b = np.sin(2 * np.pi * 0.3 * t)
    y = bandpass(a + b, (0.02, 0.1))
    np.testing.assert_allclose(y[200:-200], a[200:-200], atol=0.02)



def _bandpass_full_spectrum(a, lo, hi, taper):
    """The band-pass as first written: the mirrored series padded with np.pad, the
    raised-cosine weight over the whole rfft grid (the definition the engine's
    band-only weighting must reproduce)."""
    from scipy import fft

    n = a.size
    ext = np.concatenate([a[::-1], a, a[::-1]])
    m = fft.next_fast_len(ext.size, real=True)
    if m > ext.size:
        ext = np.pad(ext, (0, m - ext.size), mode="wrap")
    spec, f, size = fft.rfft(ext), np.fft.rfftfreq(ext.size), ext.size
    if taper > 0:
        h = np.ones_like(f)
        if lo > 0.0:
            wl = max(lo * taper, 1.0 / size)
            h *= 0.5 - 0.5 * np.cos(np.pi * np.clip((f - (lo - wl / 2)) / wl, 0.0, 1.0))
        if hi < 0.5:
            wh = max(hi * taper, 1.0 / size)
            h *= 0.5 - 0.5 * np.cos(np.pi * np.clip(((hi + wh / 2) - f) / wh, 0.0, 1.0))
    else:
        h = ((f >= lo) & (f <= hi)).astype(float)
    return fft.irfft(spec * h, size)[n : 2 * n]


@pytest.mark.parametrize("n", [64, 1001, 20_000])
@pytest.mark.parametrize("band", [(0.0, 0.1), (0.01, 0.02), (0.2, 0.5), (0.0, 0.5), (1e-4, 3e-4)])
@pytest.mark.parametrize("taper", [0.0, 0.1])
def test_bandpass_weights_only_its_band_with_the_full_spectrum_numbers(n, band, taper):
    # the weight is computed on the pass band only (memory of a month's record, issue 19):
    # every bit as the weight over the whole spectrum, an empty band included
    rng = np.random.default_rng(n)
    a = np.cumsum(rng.standard_normal(n)) + np.sin(np.arange(n) / 7.0)
    got = bandpass(a, band, taper=taper)
    assert got.tobytes() == _bandpass_full_spectrum(a, *band, taper).tobytes()


# ----------------------------------------------------------------------------- properties
@settings(max_examples=25, deadline=None)
@given(
    period=st.floats(10.0, 150.0),
    phase=st.floats(0.0, 2 * np.pi),
    scale=st.floats(0.01, 100.0),
    offset=st.floats(-1e3, 1e3),
)
def test_period_of_any_sine_is_found_whatever_scale_and_offset(period, phase, scale, offset):
    t = np.arange(3000)
    x = offset + scale * np.sin(2 * np.pi * t / period + phase)
    res = detect_oscillation(x, ts=2.0)
    assert res.detected
    assert res.period_samples == pytest.approx(period, rel=0.02)
    assert res.period == pytest.approx(2.0 * res.period_samples)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), k=st.floats(0.1, 10.0))
def test_detection_invariant_to_gain_and_sign(seed, k):
    rng = np.random.default_rng(seed)
    x = np.sin(2 * np.pi * np.arange(1500) / 25) + rng.standard_normal(1500)
    a, b = detect_oscillation(x), detect_oscillation(-k * x)
    assert a.detected == b.detected
    if a.detected:
        assert a.period_samples == pytest.approx(b.period_samples, rel=1e-6)


@settings(max_examples=20, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), max_lag=st.integers(0, 200))
def test_autocorrelation_bounded_and_one_at_zero(seed, max_lag):
    x = np.random.default_rng(seed).standard_normal(400)
    r = autocorrelation(x, max_lag=max_lag)
    assert r.shape == (max_lag + 1,)
    assert r[0] == pytest.approx(1.0)
    assert np.all(np.abs(r) <= 1.0 + 1e-9)


# ----------------------------------------------------------------------------- invalid input
@pytest.mark.parametrize(
    "x,ts,err",
    [
        (np.zeros((10, 10)), 1.0, InputError),
        (np.arange(10.0), 1.0, InsufficientData),
        (np.full(500, np.nan), 1.0, InsufficientData),
        (np.arange(500.0), 0.0, InputError),
        (np.arange(500.0), -1.0, InputError),
        (np.arange(500.0), float("nan"), InputError),
        ("abc", 1.0, InputError),
    ],
)
def test_invalid_input_is_rejected(x, ts, err):
    with pytest.raises(err):
        detect_oscillation(x, ts)


def test_invalid_band_and_lag():
    with pytest.raises(InputError):
        bandpass(np.zeros(100), (0.3, 0.1))
    with pytest.raises(InputError):
        bandpass(np.array([0.0, np.nan, 1.0]), (0.1, 0.2))
    with pytest.raises(InputError):
        autocorrelation(np.zeros(10), max_lag=10)
    with pytest.raises(InputError):
        regularity(np.zeros((2, 2)))
