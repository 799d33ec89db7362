"""The engine's own versions of the scipy.signal / scipy.stats calls it made (issue 19).

The engine imports neither package (their import is a third of a short command's
start-up); these tests, which may import them, hold each replacement to scipy's
numbers bit for bit on random inputs.
"""

from __future__ import annotations

import numpy as np
import pytest
from scipy import signal, special, stats

from engine.series import decimate, find_peaks, hann_window, lfilter, lsq_detrend, welch_spectra


@pytest.mark.parametrize("m", [1, 2, 3, 7, 16, 64, 255, 256, 1000])
def test_hann_window_is_scipys_periodic_hann(m: int) -> None:
    np.testing.assert_array_equal(hann_window(m), signal.get_window("hann_periodic", m))


@pytest.mark.parametrize("n, nperseg", [(1000, 256), (777, 128), (300, 300), (5000, 255), (40, 64)])
def test_welch_spectra_are_scipys(n: int, nperseg: int) -> None:
    rng = np.random.default_rng(n)
    x = np.cumsum(rng.standard_normal(n))
    y = rng.standard_normal(n) + 0.3 * x
    f, pxx, pyy, pxy = welch_spectra(x, y, nperseg=nperseg)
    m = min(n, nperseg)
    with np.testing.suppress_warnings() as sup:
        sup.filter(UserWarning)
        f0, p0 = signal.welch(x, nperseg=m)
        _, q0 = signal.welch(y, nperseg=m)
        _, c0 = signal.csd(x, y, nperseg=m)
    np.testing.assert_array_equal(f, f0)
    np.testing.assert_array_equal(pxx, p0)
    np.testing.assert_array_equal(pyy, q0)
    np.testing.assert_array_equal(pxy, c0)


@pytest.mark.parametrize("n", [2, 3, 10, 257, 1000, 4096])
def test_boxcar_single_segment_is_scipys_periodogram(n: int) -> None:
    x = np.random.default_rng(n).standard_normal(n) + np.linspace(0, 3, n)
    f, p = welch_spectra(x, nperseg=n, window="boxcar", noverlap=0)
    f0, p0 = signal.periodogram(x, fs=1.0)
    np.testing.assert_array_equal(f, f0)
    np.testing.assert_array_equal(p, p0)


@pytest.mark.parametrize("n", [2, 3, 11, 500, 3333])
def test_lsq_detrend_is_scipys_linear_detrend(n: int) -> None:
    rng = np.random.default_rng(n)
    x = 5.0 + 0.01 * np.arange(n) + rng.standard_normal(n)
    np.testing.assert_array_equal(lsq_detrend(x), signal.detrend(x))


@pytest.mark.parametrize("seed", range(12))
def test_lfilter_is_scipys(seed: int) -> None:
    rng = np.random.default_rng(seed)
    nb, na = int(rng.integers(1, 6)), int(rng.integers(1, 6))
    b = rng.standard_normal(nb)
    # a stable denominator from random poles inside the unit circle, a0 not 1 at times
    poles = 0.95 * rng.uniform(-1, 1, na - 1)
    a = np.poly(poles) * (1.0 if seed % 2 else rng.uniform(0.5, 2.0))
    x = rng.standard_normal((3, 400)) if seed % 3 == 0 else rng.standard_normal(400)
    np.testing.assert_array_equal(lfilter(b, a, x), signal.lfilter(b, a, x, axis=-1))


def test_lfilter_first_order_lag_is_scipys() -> None:
    w = np.random.default_rng(5).standard_normal(2000)
    a = np.exp(-1.0 / 7.0)
    np.testing.assert_array_equal(lfilter(np.array([1.0]), np.array([1.0, -a]), w),
                                  signal.lfilter([1.0], [1.0, -a], w))


@pytest.mark.parametrize("seed", range(20))
def test_find_peaks_is_scipys(seed: int) -> None:
    rng = np.random.default_rng(seed)
    n = int(rng.integers(3, 300))
    # rounded values make plateaus (scipy takes their middle, rounded down)
    x = np.round(rng.standard_normal(n).cumsum() * (1 if seed % 2 else 0.3)) if seed % 4 < 2 \
        else np.abs(np.fft.rfft(rng.standard_normal(2 * n))) ** 2
    prom = float(rng.uniform(0, 0.5)) * float(np.ptp(x))
    pk, pr = find_peaks(x, prominence=prom)
    pk0, prop = signal.find_peaks(x, prominence=prom)
    np.testing.assert_array_equal(pk, pk0)
    np.testing.assert_array_equal(pr, prop["prominences"])


def test_f_and_chi2_quantiles_are_scipy_stats() -> None:
    # the special functions scipy.stats' own _ppf calls, on a grid of the arguments used
    q = np.array([1e-6, 1e-4, 0.003, 0.01, 0.05, 0.2])
    dfn = np.array([2.0, 3.1, 10.0, 55.5, 400.0])
    dfd = np.array([4.0, 7.7, 30.0, 120.0, 2000.0])
    for qi in q:
        for d1 in dfn:
            np.testing.assert_array_equal(special.fdtri(d1, dfd, 1.0 - qi), stats.f.isf(qi, d1, dfd))
            assert 2 * special.gammaincinv(d1 / 2, 1.0 - qi) == stats.chi2.ppf(1.0 - qi, d1)


@pytest.mark.parametrize("q, n", [(2, 1000), (3, 1001), (5, 4000), (7, 333), (13, 5000), (40, 20000)])
def test_decimate_is_scipys_zero_phase_fir(q: int, n: int) -> None:
    x = np.random.default_rng(q).standard_normal(n).cumsum()
    np.testing.assert_array_equal(decimate(x, q), signal.decimate(x, q, ftype="fir", zero_phase=True))
