"""Tests of engine.series: the one gap filler, detrending and the periodogram period."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.errors import InputError, InsufficientData
from engine.series import (
    detrend,
    dominant_period,
    fill_gaps,
    peak_frequency,
    periodogram,
    spectrum_peak,
    welch_spectra,
)

NAN = float("nan")


# ----------------------------------------------------------------------------- fill_gaps


def test_fill_gaps_exact_small_case():
    x = np.array([NAN, 2.0, NAN, NAN, 8.0, np.inf, 10.0, NAN])
    assert fill_gaps(x).tolist() == [2.0, 2.0, 4.0, 6.0, 8.0, 9.0, 10.0, 10.0]


def test_fill_gaps_returns_a_copy_and_keeps_finite_samples():
    x = np.array([1.0, 2.0, 3.0])
    y = fill_gaps(x)
    y[0] = 99.0
    assert x[0] == 1.0


def test_fill_gaps_invalid_input():
    with pytest.raises(InsufficientData, match="pv has no finite sample"):
        fill_gaps(np.full(5, NAN), "pv")
    with pytest.raises(InputError, match="must be 1-D"):
        fill_gaps(np.zeros((3, 3)))


@settings(max_examples=60, deadline=None)
@given(st.lists(st.one_of(st.floats(-1e6, 1e6), st.just(NAN)), min_size=2, max_size=60))
def test_fill_gaps_properties(vals):
    x = np.array(vals)
    ok = np.isfinite(x)
    if not ok.any():
        return
    y = fill_gaps(x)
    assert np.isfinite(y).all()
    assert np.array_equal(y[ok], x[ok])
    # interpolation never leaves the range of the finite samples
    assert y.min() >= x[ok].min() and y.max() <= x[ok].max()


# ----------------------------------------------------------------------------- detrend


def test_detrend_removes_a_line_exactly():
    t = np.arange(20.0)
    assert np.allclose(detrend(3.0 + 0.5 * t), 0.0, atol=1e-12)


def test_detrend_ignores_the_values_of_invalid_samples():
    rng = np.random.default_rng(1)
    x = 3.0 + 0.5 * np.arange(50.0) + rng.normal(0, 0.1, 50)
    valid = np.ones(50, bool)
    valid[[5, 17]] = False
    y = x.copy()
    y[[5, 17]] = 1e3  # a filled gap: not part of the fit
    a, b = detrend(x, valid), detrend(y, valid)
    assert np.allclose(a[valid], b[valid], atol=1e-12)
    assert abs(np.polyfit(np.arange(50.0)[valid], a[valid], 1)[0]) < 1e-3


def test_detrend_mean_only():
    assert detrend(np.array([1.0, 2.0, 6.0]), line=False).tolist() == [-2.0, -1.0, 3.0]


def test_detrend_invalid_input():
    with pytest.raises(InputError, match="fill its gaps"):
        detrend(np.array([1.0, NAN, 2.0]))
    with pytest.raises(InsufficientData):
        detrend(np.ones(4), np.zeros(4, bool))


# ----------------------------------------------------------------------------- the period


def test_spectrum_peak_is_an_open_band():
    f = np.array([0.0, 0.1, 0.2, 0.3])
    p = np.array([9.0, 1.0, 3.0, 2.0])
    assert spectrum_peak(f, p, (0.05, 0.35)) == 0.2
    assert spectrum_peak(f, p, (0.2, 0.35)) == 0.3  # 0.2 is on the edge: outside
    assert np.isnan(spectrum_peak(f, p, (0.31, 0.5)))


def test_periodogram_padding_and_invalid_pad():
    f, p = periodogram(np.ones(100), pad=8)
    assert f.size == 1024 // 2 + 1 and p.size == f.size
    with pytest.raises(InputError, match="pad"):
        periodogram(np.ones(10), pad=0)


@pytest.mark.parametrize("period", [12.0, 37.0, 150.0])
def test_dominant_period_finds_a_hidden_cycle(period):
    rng = np.random.default_rng(int(period))
    t = np.arange(3000)
    x = 2.0 * np.sin(2 * np.pi * t / period) + 0.1 * t / 3000 + rng.normal(0, 0.5, t.size)
    x[rng.choice(t.size, 100, replace=False)] = NAN
    # the periodogram's resolution at this period: one bin of n / period cycles
    assert dominant_period(x) == pytest.approx(period, rel=period / 3000 + 0.01)


def test_dominant_period_none():
    assert np.isnan(dominant_period(np.ones(500)))
    assert np.isnan(dominant_period(np.ones(10)))
    assert np.isnan(dominant_period(np.full(100, NAN)))


def test_peak_frequency_refines_inside_its_band():
    t = np.arange(1000)
    x = np.sin(2 * np.pi * t / 40.3) + 3 * np.sin(2 * np.pi * t / 9.0)
    f = peak_frequency(x, (0.7 / 40, 1.3 / 40), pad=8)
    assert 1 / f == pytest.approx(40.3, rel=0.01)  # the stronger 9-sample cycle is outside


@settings(max_examples=30, deadline=None)
@given(st.floats(6.0, 200.0), st.floats(0.1, 10.0), st.floats(-5.0, 5.0))
def test_dominant_period_is_scale_and_offset_free(period, amp, offset):
    t = np.arange(2000)
    x = np.sin(2 * np.pi * t / period)
    assert dominant_period(amp * x + offset) == pytest.approx(dominant_period(x), rel=1e-9)


@pytest.mark.parametrize(("n", "nperseg"), [(86400, 256), (20000, 1024), (5001, 337), (3000, 4000), (700, 699)])
def test_welch_spectra_are_scipys_numbers_bit_for_bit(n, nperseg):
    # the reference is scipy.signal.welch / csd themselves; a shared cycle is hidden in
    # both series so the cross spectrum has a peak the estimate must carry exactly
    import warnings

    from scipy import signal

    rng = np.random.default_rng(n)
    t = np.arange(n)
    x = np.cumsum(rng.normal(size=n)) * 0.1 + np.sin(2 * np.pi * t / 97.0) + 5.0
    y = rng.normal(size=n) + 0.7 * np.sin(2 * np.pi * t / 97.0 + 0.4)
    with warnings.catch_warnings():
        warnings.simplefilter("ignore")  # nperseg > n: scipy warns and uses n, as welch_spectra does
        f0, pxx = signal.welch(x, nperseg=nperseg)
        _, pyy = signal.welch(y, nperseg=nperseg)
        _, pxy = signal.csd(x, y, nperseg=nperseg)
    f, qxx, qyy, qxy = welch_spectra(x, y, nperseg=nperseg)
    for a, b in ((f0, f), (pxx, qxx), (pyy, qyy), (pxy, qxy)):
        assert a.dtype == b.dtype and np.array_equal(a, b)
    g, q = welch_spectra(x, nperseg=nperseg)
    assert np.array_equal(g, f0) and np.array_equal(q, pxx)
    assert abs(f[np.argmax(np.abs(qxy))] - 1 / 97.0) < 1.5 / min(nperseg, n)
