"""Series primitives: the one copy of gap filling, detrending and the cycle's period.

Every test of the engine reads contiguous series; the historian leaves gaps
(NaN). Filling, detrending and the periodogram estimate of a cycle's period
live here once, so that two tests never judge the same loop on differently
filled or differently timed data (STYLE habit 13).

Public
------
fill_gaps        -- linear interpolation over NaN runs, edges held
detrend          -- remove the least-squares line (or the mean) through the finite samples
periodogram      -- Hann-windowed periodogram |FFT(w x)|^2, optionally zero-padded
spectrum_peak    -- frequency of the largest ordinate of a spectrum inside an open band
peak_frequency   -- periodogram peak of a series inside a band (cycles per sample)
dominant_period  -- the cycle's period in samples from the periodogram (NaN if none)
welch_spectra    -- Welch's auto (and cross) spectral densities, scipy.signal.welch / csd's numbers
hann_window      -- the periodic Hann window, scipy.signal.get_window("hann_periodic", m)'s numbers
lsq_detrend      -- scipy.signal.detrend(x) (type linear) bit for bit
lfilter          -- scipy.signal.lfilter(b, a, x) bit for bit (direct form II transposed, numba)
find_peaks       -- scipy.signal.find_peaks(x, prominence=p)'s peaks and prominences (numba)
decimate         -- scipy.signal.decimate(x, q, ftype="fir", zero_phase=True) bit for bit (numba)

scipy.signal's package import costs about a quarter of a second (and imports
scipy.stats), a third of a short ``loopscope analyze`` (issue 19): the engine
does not import it, and these give the numbers of the few calls it made.

The oscillation detector's ACF zero-crossing period (engine.oscillation,
Thornhill et al. 2003) is the reference for whether a loop oscillates; the
periodogram estimate here is the cheap one that sets decimation, delay
ranges and band-pass centres.
"""

from __future__ import annotations

import numba
import numpy as np

from engine._jit import cache_depends_on  # noqa: F401 - imported first: its cache set-up precedes any kernel
from engine.errors import InputError, InsufficientData

__all__ = [
    "detrend",
    "decimate",
    "dominant_period",
    "fill_gaps",
    "find_peaks",
    "hann_window",
    "lfilter",
    "lsq_detrend",
    "peak_frequency",
    "periodogram",
    "spectrum_peak",
    "welch_spectra",
]

#: Fewest samples for which :func:`dominant_period` returns a period: below
#: that the periodogram has fewer than 8 bins.
MIN_PERIOD_SAMPLES = 16

#: Band searched by :func:`dominant_period`, cycles per sample: above two
#: cycles per record (a slower "cycle" is a drift) and below 0.45 (nearly the
#: Nyquist frequency, where only noise lives).
PERIOD_BAND_CYCLES = 2.0
PERIOD_BAND_HI = 0.45


def _as_1d(x: np.ndarray, name: str) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise InputError(f"{name} must be 1-D, got shape {a.shape}")
    return a


def fill_gaps(x: np.ndarray, name: str = "x") -> np.ndarray:
    """Linear interpolation over the non-finite samples (NaN, inf), edges held.

    Parameters
    ----------
    x : array_like
        1-D series; a non-finite sample is a gap.
    name : str
        Argument name for error messages.

    Returns
    -------
    ndarray
        A new float array: the finite samples unchanged, each gap replaced by
        the straight line between its neighbours (``numpy.interp``), a gap at
        an end by the nearest finite value.

    Raises
    ------
    InputError
        When x is not 1-D.
    InsufficientData
        When x has no finite sample.

    Examples
    --------
    >>> fill_gaps([1.0, float("nan"), 3.0, float("nan")]).tolist()
    [1.0, 2.0, 3.0, 3.0]
    """
    a = _as_1d(x, name)
    ok = np.isfinite(a)
    if ok.all():
        return a.copy()
    if not ok.any():
        raise InsufficientData(f"{name} has no finite sample to fill its gaps from ({a.size} samples)")
    idx = np.arange(a.size, dtype=float)
    return np.interp(idx, idx[ok], a[ok])


def detrend(a: np.ndarray, valid: np.ndarray | None = None, *, line: bool = True) -> np.ndarray:
    """Remove the least-squares line (``line=False``: the mean) fitted to the valid samples.

    Parameters
    ----------
    a : ndarray
        1-D finite series (fill gaps first).
    valid : ndarray of bool, optional
        Samples the line is fitted on (the originally finite ones; default all).
    line : bool
        Remove a line through the valid samples, else only their mean.

    Returns
    -------
    ndarray
        ``a - (mean_v + slope (t - mean_v t))`` over every sample, mean_v over
        the valid samples and ``slope = sum_v t (a - mean_v) / sum_v t^2`` with
        t centred on the whole record (the least-squares slope when every
        sample is valid).

    Examples
    --------
    >>> detrend(np.arange(5.0)).round(12).tolist()
    [0.0, 0.0, 0.0, 0.0, 0.0]
    """
    a = _as_1d(a, "a")
    if not np.isfinite(a).all():
        raise InputError("detrend needs a finite series; fill its gaps first")
    if valid is None:
        valid = np.ones(a.size, dtype=bool)
    elif valid.shape != a.shape:
        raise InputError(f"valid must have the shape of a {a.shape}, got {valid.shape}")
    if not valid.any():
        raise InsufficientData("detrend needs at least one valid sample")
    out = a.copy()
    if line:
        t = np.arange(a.size, dtype=float)
        t -= t.mean()
        tv = t[valid]
        slope = float(np.dot(tv, a[valid] - a[valid].mean()) / max(np.dot(tv, tv), 1e-300))
        out -= a[valid].mean() + slope * (t - tv.mean())
    else:
        out -= a[valid].mean()
    return out


def periodogram(a: np.ndarray, *, pad: int = 1) -> tuple[np.ndarray, np.ndarray]:
    """Hann-windowed periodogram ``|FFT(w a)|^2`` of a finite series.

    Parameters
    ----------
    a : ndarray
        1-D finite series (its mean removed by the caller where it matters).
    pad : int
        Zero-padding: the FFT length is the next power of two of ``pad * n``
        (1: no padding, length n).

    Returns
    -------
    f, p : ndarray
        Frequencies (cycles per sample) and unnormalised power.
    """
    a = _as_1d(a, "a")
    if pad < 1:
        raise InputError(f"pad must be >= 1, got {pad!r}")
    n = a.size
    nfft = n if pad == 1 else 1 << int(np.ceil(np.log2(pad * n)))
    p = np.abs(np.fft.rfft(a * np.hanning(n), nfft)) ** 2
    return np.fft.rfftfreq(nfft), p


def spectrum_peak(f: np.ndarray, p: np.ndarray, band: tuple[float, float]) -> float:
    """Frequency of the largest ``p`` with ``band[0] < f < band[1]`` (NaN if the band is empty).

    Examples
    --------
    >>> spectrum_peak(np.array([0.1, 0.2, 0.3]), np.array([5.0, 1.0, 2.0]), (0.15, 0.5))
    0.3
    """
    ok = (f > band[0]) & (f < band[1])
    if not ok.any():
        return float("nan")
    return float(f[np.flatnonzero(ok)[np.argmax(p[ok])]])


def peak_frequency(x: np.ndarray, band: tuple[float, float], *, pad: int = 1) -> float:
    """Periodogram peak of a series inside ``band`` (cycles per sample; NaN if none).

    The gaps are filled (:func:`fill_gaps`) and the mean removed; then
    :func:`periodogram` and :func:`spectrum_peak`.
    """
    a = fill_gaps(x)
    return spectrum_peak(*periodogram(a - a.mean(), pad=pad), band)


def dominant_period(x: np.ndarray) -> float:
    """The cycle's period in samples: 1 / the periodogram peak (NaN if none).

    The peak is searched between ``PERIOD_BAND_CYCLES`` cycles per record and
    ``PERIOD_BAND_HI`` cycles per sample; a series shorter than
    ``MIN_PERIOD_SAMPLES``, constant, or without a finite sample has none.

    Examples
    --------
    >>> round(dominant_period(np.sin(2 * np.pi * np.arange(1000) / 50)), 1)
    50.0
    """
    a = _as_1d(x, "x")
    if a.size < MIN_PERIOD_SAMPLES or not np.isfinite(a).any():
        return float("nan")
    a = fill_gaps(a)
    a = a - a.mean()
    if not np.any(a):
        return float("nan")
    f = spectrum_peak(*periodogram(a), (PERIOD_BAND_CYCLES / a.size, PERIOD_BAND_HI))
    return 1.0 / f if np.isfinite(f) else float("nan")


def hann_window(m: int) -> np.ndarray:
    """The periodic (DFT-even) Hann window of ``m`` samples (Harris 1978, eq. 27a).

    ``scipy.signal.get_window("hann_periodic", m)`` bit for bit: scipy's general
    cosine window ``0.5 + 0.5 cos(t)`` on ``m + 1`` points of ``[-pi, pi]``, the
    last dropped (the constant term's ``0.5 * cos(0 * t)`` is exactly 0.5).
    """
    if m <= 1:
        return np.ones(m)
    fac = np.linspace(-np.pi, np.pi, m + 1, dtype=np.float64)
    w = np.zeros(m + 1, dtype=np.float64)
    for k, c in enumerate((0.5, 0.5)):  # scipy's summation order, term by term
        w += np.float64(c) * np.cos(k * fac)
    return w[:-1]


def welch_spectra(x: np.ndarray, y: np.ndarray | None = None, *, nperseg: int = 256,
                  window: str = "hann", noverlap: int | None = None) -> tuple[np.ndarray, ...]:
    """Welch's spectral densities (Welch 1967): ``(f, Pxx)``, or ``(f, Pxx, Pyy, Pxy)`` with ``y``.

    The numbers of ``scipy.signal.welch(x, nperseg=nperseg)`` and
    ``scipy.signal.csd(x, y, nperseg=nperseg)`` bit for bit (periodic Hann window,
    half-overlapping segments, each segment's mean removed, density scaling, fs = 1,
    one-sided, mean over segments), with ``nperseg`` clipped to the record's length.
    ``window="boxcar", noverlap=0`` with ``nperseg = x.size`` gives
    ``scipy.signal.periodogram(x)`` (one rectangular segment, its mean removed).
    scipy (1.17) transforms the segments one by one in Python, about 0.3 ms each:
    on a day at 1 s with 256-sample segments that is 675 segments per series. Here
    all segments go through one FFT call, and with ``y`` the two series' transforms
    are shared by the three spectra (scipy computes four).
    """
    from scipy import fft as _fft

    a = np.asarray(x, dtype=float)
    n = a.size
    m = min(int(nperseg), n)
    noverlap = m // 2 if noverlap is None else int(noverlap)
    if window == "hann":
        w = hann_window(m)
    elif window == "boxcar":
        w = np.ones(m)
    else:
        raise InputError(f"window must be 'hann' or 'boxcar', got {window!r}")
    # scipy's ShortTimeFFT psd scaling: Python's sum of the squares, fs = 1
    win = w * (1 / np.sqrt(sum(w.real ** 2 + w.imag ** 2) / 1.0))
    hop = m - noverlap
    k = (n - noverlap) // hop  # segments, as csd's p1 (none sticks out past the end)
    freqs = _fft.rfftfreq(m, 1.0)

    def stft(b: np.ndarray) -> np.ndarray:
        seg = np.lib.stride_tricks.sliding_window_view(b, m)[: (k - 1) * hop + 1: hop]
        seg = seg - np.mean(seg, axis=-1, keepdims=True)
        spec: np.ndarray = _fft.rfft(seg * win, n=m, axis=-1)
        return spec

    def average(P: np.ndarray) -> np.ndarray:
        # one-sided: every bin but DC (and Nyquist for even m) doubled; then the mean over
        # segments along a contiguous axis, the (frequency, segment) layout scipy reduces
        P[..., 1: -1 if m % 2 == 0 else None] *= 2
        P = np.ascontiguousarray(P.T)
        out: np.ndarray = P.mean(axis=-1) if P.shape[-1] > 1 else P[..., 0]
        return out

    Sx = stft(a)
    pxx = average(Sx.real ** 2 + Sx.imag ** 2)
    if y is None:
        return freqs, pxx
    Sy = stft(np.asarray(y, dtype=float))
    return freqs, pxx, average(Sy.real ** 2 + Sy.imag ** 2), average(Sy * Sx.conj())


def lsq_detrend(x: np.ndarray) -> np.ndarray:
    """``x`` less its least-squares line: ``scipy.signal.detrend(x)`` bit for bit.

    The same design matrix (``[k / n, 1]``, k = 1..n) and the same LAPACK
    least-squares solve (gelsd, here numpy's: scipy.linalg's import is left to
    whoever needs it; the test holds the two to the same bits). Unlike
    :func:`detrend`, NaNs are not skipped: they raise, as in scipy.
    """
    data = np.array(x, dtype=float).reshape(-1, 1)
    n = data.shape[0]
    if not np.isfinite(data).all():  # scipy.linalg.lstsq's check_finite
        raise ValueError("array must not contain infs or NaNs")
    A = np.ones((n, 2), float)
    A[:, 0] = np.arange(1, n + 1, dtype=float) / n
    coef = np.linalg.lstsq(A, data, rcond=None)[0]
    out: np.ndarray = (data - A @ coef).reshape(-1)
    return out


@numba.njit(cache=True)
def _lfilter_rows(b: np.ndarray, a: np.ndarray, x: np.ndarray) -> np.ndarray:  # pragma: no cover - numba
    """Direct form II transposed over each row of ``x``, in scipy's C order (_linear_filter)."""
    nb = b.size
    y = np.empty_like(x)
    z = np.zeros(max(nb - 1, 1))
    for r in range(x.shape[0]):
        z[:] = 0.0
        for i in range(x.shape[1]):
            xn = x[r, i]
            if nb > 1:
                yn = z[0] + b[0] * xn
                for j in range(nb - 2):
                    z[j] = z[j + 1] + xn * b[j + 1] - yn * a[j + 1]
                z[nb - 2] = xn * b[nb - 1] - yn * a[nb - 1]
            else:
                yn = xn * b[0]
            y[r, i] = yn
    return y


def lfilter(b: np.ndarray, a: np.ndarray, x: np.ndarray) -> np.ndarray:
    """The IIR filter ``a(q) y = b(q) x`` along the last axis from rest: ``scipy.signal.lfilter(b, a, x)``.

    Bit for bit with scipy's C code (direct form II transposed, Oppenheim &
    Schafer 1989, sec. 6.5): ``b`` and ``a`` zero-padded to one length and divided
    by ``a[0]`` when it is not 1, then per sample
    ``y = z0 + b0 x``, ``z_j = z_(j+1) + x b_(j+1) - y a_(j+1)``. For ``a`` of one
    coefficient scipy convolves instead: the same here (``b / a0``, then ``np.convolve``).
    """
    bb = np.atleast_1d(np.asarray(b, dtype=float))
    aa = np.atleast_1d(np.asarray(a, dtype=float))
    xx = np.asarray(x, dtype=float)
    if aa.size == 1:
        flat = xx.reshape(-1, xx.shape[-1]) if xx.ndim else xx.reshape(1, 1)
        bb = bb / aa[0]
        out = np.array([np.convolve(bb, row)[: row.size] for row in flat])
        return out.reshape(xx.shape)
    nt = max(aa.size, bb.size)
    bp = np.zeros(nt)
    ap = np.zeros(nt)
    bp[: bb.size] = bb
    ap[: aa.size] = aa
    if ap[0] != 1.0:
        a0 = ap[0]
        bp = bp / a0
        ap = ap / a0
    rows = np.ascontiguousarray(xx.reshape(-1, xx.shape[-1]))
    return _lfilter_rows(bp, ap, rows).reshape(xx.shape)


@numba.njit(cache=True)
def _peaks_prominences(x: np.ndarray) -> tuple[np.ndarray, np.ndarray]:  # pragma: no cover - numba
    """scipy's _local_maxima_1d (plateau midpoints) and _peak_prominences (no window)."""
    n = x.size
    peaks = np.empty(n // 2 + 1, np.int64)
    m = 0
    i = 1
    i_max = n - 1
    while i < i_max:
        if x[i - 1] < x[i]:
            i_ahead = i + 1
            while i_ahead < i_max and x[i_ahead] == x[i]:
                i_ahead += 1
            if x[i_ahead] < x[i]:
                peaks[m] = (i + i_ahead - 1) // 2
                m += 1
                i = i_ahead
        i += 1
    peaks = peaks[:m]
    prom = np.empty(m)
    for p in range(m):
        pk = peaks[p]
        left_min = x[pk]
        j = pk
        while j >= 0 and x[j] <= x[pk]:
            if x[j] < left_min:
                left_min = x[j]
            j -= 1
        right_min = x[pk]
        j = pk
        while j <= n - 1 and x[j] <= x[pk]:
            if x[j] < right_min:
                right_min = x[j]
            j += 1
        prom[p] = x[pk] - max(left_min, right_min)
    return peaks, prom


def find_peaks(x: np.ndarray, prominence: float) -> tuple[np.ndarray, np.ndarray]:
    """Local maxima of ``x`` at least ``prominence`` above their higher base, with their prominences.

    The peaks of ``scipy.signal.find_peaks(x, prominence=prominence)`` and its
    ``"prominences"``: a peak is a sample (a plateau's middle, rounded down) above
    both neighbours; its prominence is its height over the higher of the lowest
    points between it and the nearest higher sample on either side (or the end).
    """
    a = np.ascontiguousarray(np.asarray(x, dtype=np.float64))
    peaks, prom = _peaks_prominences(a)
    keep = prominence <= prom
    return peaks[keep], prom[keep]


def _fir_lowpass(q: int) -> np.ndarray:
    """scipy.signal.firwin(20 q + 1, 1 / q, window="hamming"): decimate's FIR design.

    A windowed sinc (Oppenheim & Schafer 1989, sec. 7.4) of cutoff 1/q of Nyquist,
    symmetric Hamming window, unit gain at DC, in scipy's operation order.
    """
    numtaps = 20 * q + 1
    cut = 1.0 / q / 1.0  # firwin: the cutoff over Nyquist (1 at fs = 2)
    m = np.arange(0, numtaps, dtype=np.float64) - 0.5 * (numtaps - 1)
    h = 0 + cut * np.sinc(cut * m)
    h -= np.float64(0.0) * np.sinc(0.0 * m)
    fac = np.linspace(-np.pi, np.pi, numtaps, dtype=np.float64)
    win = np.zeros(numtaps, dtype=np.float64)
    for k, c in enumerate((0.54, 1.0 - 0.54)):  # scipy's general_hamming(0.54) coefficients
        win += np.float64(c) * np.cos(k * fac)
    h *= win
    h /= np.sum(h * np.cos(np.pi * m * 0.0))
    return h


@numba.njit(cache=True)
def _fir_downsample(x: np.ndarray, h: np.ndarray, q: int, j0: int,
                    n_out: int) -> np.ndarray:  # pragma: no cover - numba
    """y[j] = sum_k x[k] h[jq - k] for j = j0 .. j0 + n_out - 1, k ascending (scipy's upfirdn order)."""
    n = x.size
    L = h.size
    y = np.empty(n_out)
    for jj in range(n_out):
        c = (j0 + jj) * q
        k0 = max(0, c - L + 1)
        k1 = min(c, n - 1)
        acc = 0.0
        for k in range(k0, k1 + 1):
            acc = acc + x[k] * h[c - k]
        y[jj] = acc
    return y


def decimate(x: np.ndarray, q: int) -> np.ndarray:
    """Every q-th sample of ``x`` after a zero-phase FIR low-pass (cutoff 1/q of Nyquist).

    ``scipy.signal.decimate(x, q, ftype="fir", zero_phase=True)`` bit for bit: its
    Hamming-windowed sinc of 20 q + 1 taps (:func:`_fir_lowpass`), applied as
    ``resample_poly(x, 1, q)`` does (the filter's delay removed by padding it with
    zeros in front, zero signal outside the record, products summed in scipy's order).
    """
    a = np.ascontiguousarray(np.asarray(x, dtype=np.float64))
    q = int(q)
    if q == 1:
        return a.copy()
    h = _fir_lowpass(q)
    half_len = (h.size - 1) // 2
    n_in = a.size
    n_out = n_in // q + bool(n_in % q)
    n_pre_pad = q - half_len % q
    n_pre_remove = (half_len + n_pre_pad) // q
    hp = np.concatenate((np.zeros(n_pre_pad), h))
    return _fir_downsample(a, hp, q, n_pre_remove, n_out)
