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

The oscillation detector's ACF zero-crossing period (engine.oscillation,
Thornhill et al. 2003) is the reference for whether a loop oscillates; the
periodogram estimate here is the cheap one that sets decimation, delay
ranges and band-pass centres.
"""

from __future__ import annotations

import numpy as np

from engine.errors import InputError, InsufficientData

__all__ = [
    "detrend",
    "dominant_period",
    "fill_gaps",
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


def welch_spectra(x: np.ndarray, y: np.ndarray | None = None, *, nperseg: int = 256
                  ) -> tuple[np.ndarray, ...]:
    """Welch's spectral densities (Welch 1967): ``(f, Pxx)``, or ``(f, Pxx, Pyy, Pxy)`` with ``y``.

    The numbers of ``scipy.signal.welch(x, nperseg=nperseg)`` and
    ``scipy.signal.csd(x, y, nperseg=nperseg)`` bit for bit (periodic Hann window,
    half-overlapping segments, each segment's mean removed, density scaling, fs = 1,
    one-sided, mean over segments), with ``nperseg`` clipped to the record's length.
    scipy (1.17) transforms the segments one by one in Python, about 0.3 ms each:
    on a day at 1 s with 256-sample segments that is 675 segments per series. Here
    all segments go through one FFT call, and with ``y`` the two series' transforms
    are shared by the three spectra (scipy computes four).
    """
    from scipy import fft as _fft
    from scipy.signal import ShortTimeFFT, get_window

    a = np.asarray(x, dtype=float)
    n = a.size
    m = min(int(nperseg), n)
    noverlap = m // 2
    # the same window object as scipy.signal.csd builds, so the scaled window is identical
    sft = ShortTimeFFT(get_window("hann_periodic", m), m - noverlap, 1.0, fft_mode="onesided", mfft=m,
                       scale_to="psd", phase_shift=None)
    hop = sft.hop
    k = (n - noverlap) // hop  # segments, as csd's p1 (none sticks out past the end)

    def stft(b: np.ndarray) -> np.ndarray:
        seg = np.lib.stride_tricks.sliding_window_view(b, m)[: (k - 1) * hop + 1: hop]
        seg = seg - np.mean(seg, axis=-1, keepdims=True)
        spec: np.ndarray = _fft.rfft(seg * sft.win, n=m, axis=-1)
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
        return sft.f, pxx
    Sy = stft(np.asarray(y, dtype=float))
    return sft.f, pxx, average(Sy.real ** 2 + Sy.imag ** 2), average(Sy * Sx.conj())
