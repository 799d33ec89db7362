"""Oscillation detection from autocorrelation zero crossings (Thornhill et al. 2003).

Public functions
----------------
detect_oscillation -- is the control error oscillating, with which period and regularity
autocorrelation    -- NaN-aware, FFT-based normalised autocorrelation function
bandpass           -- zero-phase FFT-domain ("Wiener") band-pass filter (Choudhury et al. 2006)
regularity         -- period and regularity r = Tp / (3 sigma_Tp) from zero-crossing times

The helpers ``prepare_series`` and ``zero_crossings`` are shared with the other
methods modules (bicoherence, yamashita, quantify).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import fft as _fft

from engine import series
from engine.errors import InputError, InsufficientData

__all__ = [
    "OscillationResult",
    "Regularity",
    "autocorrelation",
    "bandpass",
    "detect_oscillation",
    "regularity",
]

#: Fewest finite samples the oscillation detector accepts.
MIN_OSC_SAMPLES = 32


# ----------------------------------------------------------------------------- helpers
def prepare_series(
    x: ArrayLike, name: str, *, min_samples: int = MIN_OSC_SAMPLES, detrend: bool = True
) -> tuple[np.ndarray, np.ndarray]:
    """Validate a 1-D series, fill its gaps and remove its mean (and linear trend).

    Parameters
    ----------
    x : array_like
        The series; NaN marks a gap.
    name : str
        Argument name used in error messages.
    min_samples : int
        Fewest finite samples accepted.
    detrend : bool
        Remove a least-squares line (else only the mean).

    Returns
    -------
    filled : ndarray
        The series with gaps linearly interpolated (edges held), trend removed.
    valid : ndarray of bool
        Where the original samples were finite.

    Raises
    ------
    InputError
        When ``x`` is not 1-D numeric.
    InsufficientData
        When fewer than ``min_samples`` finite samples remain.
    """
    try:
        a = np.asarray(x, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError(f"{name} must be a 1-D numeric array, got {type(x).__name__}") from exc
    if a.ndim != 1:
        raise InputError(f"{name} must be 1-D, got shape {a.shape}")
    valid = np.isfinite(a)
    nv = int(valid.sum())
    if nv < min_samples:
        raise InsufficientData(
            f"{name} must have >= {min_samples} finite samples, got {nv} of {a.size}"
        )
    a = series.detrend(series.fill_gaps(a, name), valid, line=detrend)
    return a, valid


def zero_crossings(a: np.ndarray) -> np.ndarray:
    """Interpolated positions (fractional sample index) where ``a`` changes sign."""
    s = np.signbit(a)
    i = np.flatnonzero(s[1:] != s[:-1])
    a0 = a[i]
    a1 = a[i + 1]
    denom = a0 - a1
    frac = np.where(denom != 0.0, a0 / np.where(denom != 0.0, denom, 1.0), 0.0)
    return i + frac


def autocorrelation(x: ArrayLike, max_lag: int | None = None) -> np.ndarray:
    """Normalised autocorrelation function, NaN-aware, computed by FFT.

    Parameters
    ----------
    x : array_like
        1-D series; NaN samples are gaps and drop out of the lagged products.
    max_lag : int, optional
        Largest lag returned (default ``n // 2``).

    Returns
    -------
    ndarray
        ``acf[k]`` for k = 0..max_lag, with ``acf[0] == 1``.

    Notes
    -----
    With w the indicator of finite samples and y = w (x - mean), the estimate is
    ``acf[k] = (sum_t y_t y_{t+k} / sum_t w_t w_{t+k}) / (sum y^2 / sum w)``: the
    mean-lagged-product estimator of the ACF that ignores gaps, evaluated with
    two FFTs (Wiener-Khinchin) instead of an O(n^2) loop.

    Examples
    --------
    >>> import numpy as np
    >>> r = autocorrelation(np.sin(2 * np.pi * np.arange(400) / 40))
    >>> round(float(r[20]), 2)
    -1.0
    """
    a = np.asarray(x, dtype=float)
    if a.ndim != 1 or a.size < 2:
        raise InputError(f"x must be 1-D with >= 2 samples, got shape {a.shape}")
    n = a.size
    if max_lag is None:
        max_lag = n // 2
    max_lag = int(max_lag)
    if not 0 <= max_lag < n:
        raise InputError(f"max_lag must be in [0, {n - 1}], got {max_lag}")
    w = np.isfinite(a)
    count = float(np.count_nonzero(w))
    if count < 2:
        raise InsufficientData(f"x must have >= 2 finite samples, got {int(count)}")
    mean = np.nansum(a) / count
    y = a - mean
    y[~w] = 0.0
    nfft = _fft.next_fast_len(n + max_lag + 1, real=True)
    fy = np.fft.rfft(y, nfft)
    del y
    # not an in-place product: numpy's aliased complex multiply rounds differently
    num = np.fft.irfft(fy * np.conj(fy), nfft)[: max_lag + 1].copy()  # the copy frees the nfft buffer
    del fy
    if w.all():
        cnt = n - np.arange(max_lag + 1, dtype=float)
    else:
        fw = np.fft.rfft(w.astype(float), nfft)
        cnt = np.rint(np.fft.irfft(fw * np.conj(fw), nfft)[: max_lag + 1])
    cnt = np.maximum(cnt, 1.0)
    c = num / cnt
    if c[0] <= 0:
        return np.zeros(max_lag + 1)
    return c / c[0]


def bandpass(x: ArrayLike, band: tuple[float, float], *, taper: float = 0.1) -> np.ndarray:
    """Zero-phase FFT-domain band-pass ("Wiener" filter of Choudhury et al. 2006).

    Parameters
    ----------
    x : array_like
        1-D finite series (fill gaps first).
    band : (float, float)
        Pass band ``(lo, hi)`` in cycles per sample, ``0 <= lo < hi <= 0.5``.
    taper : float
        Relative width of the raised-cosine edges (fraction of each edge frequency);
        0 gives the ideal brick-wall filter of Choudhury et al.

    Returns
    -------
    ndarray
        The filtered series, same length.

    Notes
    -----
    The series is mirrored at both ends before the FFT so that the circular
    convolution of the ideal filter does not wrap the last samples onto the first.
    """
    a = np.asarray(x, dtype=float)
    lo, hi = float(band[0]), float(band[1])
    if not (0.0 <= lo < hi <= 0.5):
        raise InputError(f"band must satisfy 0 <= lo < hi <= 0.5 cycles/sample, got {band!r}")
    if a.ndim != 1 or not np.isfinite(a).all():
        raise InputError("bandpass needs a 1-D finite series; fill gaps first")
    return _apply_band(_mirror_spectrum(a), lo, hi, taper)


def _mirror_spectrum(a: np.ndarray) -> tuple[np.ndarray, int, int]:
    """rFFT of the series mirrored at both ends (shared by several band-passes)."""
    n = a.size
    m = _fft.next_fast_len(3 * n, real=True)
    # built in place at its FFT length (a month's record: one 3n buffer, not three)
    ext = np.empty(m)
    ext[:n] = a[::-1]
    ext[n : 2 * n] = a
    ext[2 * n : 3 * n] = a[::-1]
    # pad by repeating the mirrored ends (np.pad's "wrap"): no step at the joins
    ext[3 * n :] = ext[: m - 3 * n]
    return _fft.rfft(ext), m, n


def _apply_band(ms: tuple, lo: float, hi: float, taper: float = 0.1) -> np.ndarray:
    spec, size, n = ms
    # the filter is zero outside [lo - wl/2, hi + wh/2]: only that band of the spectrum
    # is weighted (a month's record: no full-length weight and product arrays)
    if taper > 0:
        wl = max(lo * taper, 1.0 / size)
        wh = max(hi * taper, 1.0 / size)
        f_lo, f_hi = (lo - wl / 2 if lo > 0.0 else 0.0), (hi + wh / 2 if hi < 0.5 else 1.0)
    else:
        f_lo, f_hi = lo, hi
    i0 = min(spec.size, max(0, int(np.floor(f_lo * size)) - 1))
    i1 = min(spec.size, max(i0, int(np.ceil(f_hi * size)) + 2))
    f = np.arange(i0, i1) * (1.0 / size)  # np.fft.rfftfreq(size)[i0:i1], the same numbers
    if taper > 0:
        h = np.ones_like(f)
        if lo > 0.0:
            # raised-cosine edge, half amplitude at the nominal band edge
            h *= 0.5 - 0.5 * np.cos(np.pi * np.clip((f - (lo - wl / 2)) / wl, 0.0, 1.0))
        if hi < 0.5:
            h *= 0.5 - 0.5 * np.cos(np.pi * np.clip(((hi + wh / 2) - f) / wh, 0.0, 1.0))
    else:
        h = ((f >= lo) & (f <= hi)).astype(float)
    band = spec * 0.0  # not zeros: the signs of the zeros as the full product gave them
    band[i0:i1] = spec[i0:i1] * h
    # a copy of the middle third, so the 3n-long inverse is freed at once
    return _fft.irfft(band, size)[n : 2 * n].copy()


@dataclass(frozen=True)
class Regularity:
    """Period and regularity from a run of zero crossings (Thornhill et al. 2003).

    Attributes
    ----------
    period : float
        Mean period Tp in samples (twice the mean crossing interval); NaN if too few.
    sigma : float
        Standard deviation of the period estimates.
    r : float
        Regularity ``Tp / (3 sigma_Tp)``; > 1 means a regular oscillation.
    n_crossings : int
        Crossings used.
    """

    period: float
    sigma: float
    r: float
    n_crossings: int


def regularity(crossings: ArrayLike, max_crossings: int | None = 11) -> Regularity:
    """Period and regularity from zero-crossing times (Thornhill et al. 2003).

    Parameters
    ----------
    crossings : array_like
        Increasing crossing times in samples (e.g. of an ACF, or of a band-passed
        signal).
    max_crossings : int or None
        Use only the first ``max_crossings`` crossings (Thornhill uses the first
        ~10 intervals of the ACF, where its estimate is best).

    Returns
    -------
    Regularity

    Notes
    -----
    Each crossing interval Delta_i gives a period estimate T_i = 2 Delta_i;
    ``Tp = mean(T_i)``, ``sigma_Tp = std(T_i)`` and ``r = Tp / (3 sigma_Tp)``
    (Thornhill et al. 2003, thesis eq. 4.10). sigma is floored at 1e-3 samples so
    r stays finite for a pure sine.

    Examples
    --------
    >>> regularity([5.0, 15.0, 25.0, 35.0, 45.0]).period
    20.0
    """
    z = np.asarray(crossings, dtype=float)
    if z.ndim != 1:
        raise InputError(f"crossings must be 1-D, got shape {z.shape}")
    if max_crossings is not None:
        z = z[: int(max_crossings)]
    if z.size < 3:
        return Regularity(float("nan"), float("nan"), 0.0, int(z.size))
    t = 2.0 * np.diff(z)
    tp = float(t.mean())
    sd = max(float(t.std(ddof=1)), 1e-3)
    return Regularity(tp, sd, tp / (3.0 * sd), int(z.size))


# ----------------------------------------------------------------------------- detection
@dataclass(frozen=True)
class OscillationResult:
    """Outcome of :func:`detect_oscillation`.

    Attributes
    ----------
    detected : bool
        A regular oscillation is present (``r > r_threshold`` with enough crossings).
    period : float
        Period in seconds (NaN when none found).
    period_samples : float
        Period in samples.
    frequency : float
        ``1 / period_samples`` in cycles per sample (NaN when none).
    r : float
        Regularity of the accepted estimate.
    n_crossings : int
        ACF zero crossings used by the accepted estimate.
    amplitude : float
        Amplitude of the fundamental in the units of ``x`` (sqrt(2) x RMS of ``x``
        band-passed to [0.5, 1.5] x the oscillation frequency); NaN when none.
    method : str
        ``"acf"`` (ACF of the detrended series) or ``"band"`` (ACF of the series
        band-passed around its dominant spectral peak), whichever has the larger ACF one period on.
    r_acf, r_band : float
        Regularity of each estimate.
    acf_peak : float
        ACF value at the first full-period lag of the accepted estimate (how much of
        the variance the oscillation explains).
    swing_period_samples : float
        Period (samples) of a swing too slow for the record to confirm: no
        regular oscillation, but the ACF crosses zero at least twice with a
        first trough below ``-min_swing_trough`` and ``2 (tau_2 - tau_1)`` longer
        than ``max_swing_cycles``-th of the record. NaN otherwise.
    """

    detected: bool
    period: float
    period_samples: float
    frequency: float
    r: float
    n_crossings: int
    amplitude: float
    method: str
    r_acf: float
    r_band: float
    acf_peak: float
    swing_period_samples: float = float("nan")


def _slow_swing(acf: np.ndarray, z: np.ndarray, n: int, min_trough: float, max_cycles: float) -> float:
    """Period of a deep ACF swing slower than ``n / max_cycles`` samples, else NaN (``z``: the ACF's zero crossings)."""
    if z.size < 2:
        return float("nan")
    period = 2.0 * float(z[1] - z[0])
    trough = float(acf[int(np.ceil(z[0])):int(np.floor(z[1])) + 1].min(initial=0.0))
    return period if trough < -min_trough and period * max_cycles > n else float("nan")


def _acf_estimate(a: np.ndarray, max_crossings: int) -> tuple[Regularity, float, np.ndarray, np.ndarray]:
    # crossings to 3/4 of the record: a slow cycle (4 per record) still shows 5 or more
    acf = autocorrelation(a, max_lag=int(0.75 * (a.size - 1)))
    z = zero_crossings(acf)
    reg = regularity(z, max_crossings)
    peak = float("nan")
    if np.isfinite(reg.period):
        k = int(round(reg.period))
        if 0 < k < acf.size:
            lo, hi = max(1, int(0.8 * k)), min(acf.size, int(1.2 * k) + 1)
            peak = float(acf[lo:hi].max())
    return reg, peak, acf, z


def _dominant_frequency(a: np.ndarray, alpha: float = 1e-3) -> tuple[float, bool]:
    """Frequency (cycles/sample) of the most significant periodogram peak.

    The Hann periodogram is smoothed over ``m(k) = 2 clip(k / 16, 0, n / 800) + 1``
    bins around bin k (constant relative resolution, so slow cycles are not
    smeared) and divided by a background: the 1/k-weighted mean of log p over
    [k/2, 2k] plus Euler's gamma, i.e. a log-frequency-symmetric estimate that is
    unbiased for power-law (drift, coloured-noise) spectra. Under a smooth
    background the smoothed ordinate is Gamma(m_eff)/m_eff (m_eff = m / 1.94 for
    Hann-correlated bins) and the background has about 0.6 w / 1.94 degrees of
    freedom for w bins, so the prominence is F-distributed; the peak is
    significant at level alpha after a Bonferroni correction over the
    independent smoothed bins (white noise and random walks: 0-2 % false peaks).
    Band-passed noise otherwise shows regular ACF crossings.
    Returns (frequency, significant).
    """
    n = a.size
    p = series.periodogram(a)[1]
    nb = p.size
    k = np.arange(nb)
    kmin = 3  # >= 3 cycles per record
    kmax = nb - 2
    if kmax <= kmin:
        return float("nan"), False
    h = np.clip(k // 16, 0, max(0, n // 800))  # half-width: m = 2h + 1
    m = 2 * h + 1
    c = np.concatenate([[0.0], np.cumsum(p)])
    lo = np.clip(k - h, 0, nb)
    hi = np.clip(k + h + 1, 0, nb)
    ps = (c[hi] - c[lo]) / (hi - lo)
    # background: at log-spaced centres, the mean of log p over [k/2, 2k]
    # weighted by 1/k (uniform in log frequency, so a power-law drift spectrum is
    # estimated without bias), plus Euler's gamma (E log of an exponential)
    centres = np.unique(np.geomspace(kmin, kmax, 40).astype(int))
    lp = np.log(np.maximum(p, 1e-300))
    bgc = np.empty(centres.size)
    wc = np.empty(centres.size)
    for i, kc in enumerate(centres):  # 40 short slices
        a0 = max(1, int(np.floor(kc / 2.0)))
        a1 = min(nb, int(np.ceil(kc * 2.0)) + 1)
        wts = 1.0 / np.arange(a0, a1)
        bgc[i] = np.dot(wts, lp[a0:a1]) / wts.sum() + np.euler_gamma
        wc[i] = a1 - a0
    sel = np.arange(kmin, kmax)
    bg = np.exp(np.interp(np.log(sel), np.log(centres), bgc))
    prom = ps[sel] / bg
    n_indep = max(1.0, float(np.sum(1.0 / m[sel])))
    # critical values at the centres, interpolated (the F quantile is smooth in k
    # and costly per bin): smoothed ordinate Gamma(m_eff) over a background of
    # ~0.6 w_eff degrees of freedom (log-mean efficiency), Hann correlation 1.94
    m_c = np.maximum(1.0, m[centres] / 1.94)
    w_c = np.maximum(2.0, 0.6 * wc / 1.94)
    from scipy.special import fdtri
    # the F upper quantile as scipy.stats.f.isf computes it (its _ppf of 1 - q), without
    # importing scipy.stats (a quarter of a second at a command's start, issue 19)
    crit_c = fdtri(2.0 * m_c, 2.0 * w_c, 1.0 - alpha / n_indep)
    crit = np.interp(np.log(sel), np.log(centres), crit_c)
    score = prom / crit
    j = int(np.argmax(score))
    return float(sel[j] / n), bool(score[j] > 1.0)


def detect_oscillation(
    x: ArrayLike,
    ts: float = 1.0,
    *,
    r_threshold: float = 1.0,
    max_crossings: int = 11,
    min_crossings: int = 5,
    band_limited: bool = True,
    min_acf_peak: float = 0.1,
    min_swing_trough: float = 0.3,
    max_swing_cycles: float = 2.5,
) -> OscillationResult:
    """Detect a regular oscillation in a control error (Thornhill et al. 2003).

    Parameters
    ----------
    x : array_like
        Control error sp - pv (or any series); NaN marks gaps. Detrended here.
    ts : float
        Sampling time in seconds.
    r_threshold : float
        Regularity above which the series oscillates (Thornhill: 1).
    max_crossings : int
        ACF zero crossings used (first ``max_crossings``).
    min_crossings : int
        Fewest crossings for a decision (5 crossings = 2 full periods of the
        ACF, a cycle judged from about 3 cycles of data; 4: from about 2.3,
        at the price of more drifts passing: detrended random walks of 2000
        samples 2 % -> 8 %, AR(1) 0.99 8 % -> 14 %).
    band_limited : bool
        Also try the ACF of the series band-passed to [0.5, 2] x its dominant
        spectral frequency, which removes noise and slow drifts that scramble the
        crossings of a noisy limit cycle.
    min_acf_peak : float
        The ACF at one period lag must exceed this (rejects band-passed noise,
        whose crossings can look regular while its ACF envelope dies out).
    min_swing_trough, max_swing_cycles : float
        Where no regular oscillation is found, a swing whose ACF dips below
        ``-min_swing_trough`` between its first two zero crossings, with fewer
        than ``max_swing_cycles`` cycles in the record, is reported as
        ``swing_period_samples``: a cycle the record is too short to confirm
        (a loosely tuned level loop behind a sticky valve cycles over
        hundreds of samples), not evidence of a steady loop. A detrended
        random walk shows such a swing as well (149 of 200 of 2000 samples):
        the swing says the record cannot tell, never that it oscillates.

    Returns
    -------
    OscillationResult

    Notes
    -----
    ACF zero crossings tau_1 < tau_2 < ...; periods T_i = 2 (tau_{i+1} - tau_i);
    ``Tp = mean T_i``, ``r = Tp / (3 sigma_Tp)`` (Thornhill et al. 2003; thesis
    eq. 4.10). Oscillating when r > 1. The ACF is that of the gap-aware,
    linearly detrended series, computed by FFT.

    References
    ----------
    Thornhill, N.F., Huang, B., Zhang, H. (2003). Detection of multiple oscillations
    in control loops. J. Process Control 13, 91-100.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> t = np.arange(2000)
    >>> e = np.sin(2 * np.pi * t / 50) + 0.3 * rng.standard_normal(t.size)
    >>> res = detect_oscillation(e, ts=2.0)
    >>> res.detected, round(res.period / 2.0)
    (True, 50)
    """
    if not (np.isfinite(ts) and ts > 0):
        raise InputError(f"ts must be a positive number of seconds, got {ts!r}")
    a, valid = prepare_series(x, "x")
    if float(np.std(a[valid])) == 0.0:
        nan = float("nan")
        return OscillationResult(False, nan, nan, nan, 0.0, 0, nan, "acf", 0.0, 0.0, nan)
    full = bool(valid.all())
    a_gap = a if full else np.where(valid, a, np.nan)  # no copy of a gapless record
    reg_a, peak_a, acf_a, z_a = _acf_estimate(a_gap, max_crossings)
    ok_a = reg_a.n_crossings >= min_crossings and np.isfinite(reg_a.period)
    reg_b, peak_b, ok_b = Regularity(float("nan"), float("nan"), 0.0, 0), float("nan"), False
    ms = None
    if band_limited and a.size >= 64:
        f0, significant = _dominant_frequency(a)
        if significant and np.isfinite(f0) and f0 > 0:
            hi = min(0.5, 2.0 * f0)
            lo = 0.5 * f0
            if hi > lo:
                ms = _mirror_spectrum(a)
                ab = _apply_band(ms, lo, hi)
                ab = ab if full else np.where(valid, ab, np.nan)
                reg_b, peak_b, _, _ = _acf_estimate(ab, max_crossings)
                ok_b = reg_b.n_crossings >= min_crossings and np.isfinite(reg_b.period)
    cand = []
    if ok_a:
        cand.append(("acf", reg_a, peak_a))
    if ok_b:
        cand.append(("band", reg_b, peak_b))
    r_acf, r_band = float(reg_a.r), float(reg_b.r)
    good = [c for c in cand if c[1].r > r_threshold and np.nan_to_num(c[2]) > min_acf_peak]
    swing = float("nan") if good else _slow_swing(acf_a, z_a, a.size, min_swing_trough, max_swing_cycles)
    if not cand:
        nan = float("nan")
        return OscillationResult(
            False, nan, nan, nan, max(r_acf, r_band), 0, nan, "acf", r_acf, r_band, nan, swing
        )
    # the estimate whose ACF keeps more correlation one period on is the oscillation
    # (a drift can give regular-looking slow crossings with a weak ACF peak)
    method, reg, peak = max(good or cand, key=lambda c: (np.nan_to_num(c[2]), c[1].r))
    detected = bool(good)
    tp = float(reg.period)
    f = 1.0 / tp
    amp = float("nan")
    if 0.5 * f < 0.5:
        fund = _apply_band(
            ms if ms is not None else _mirror_spectrum(a), 0.5 * f, min(0.5, 1.5 * f)
        )
        amp = float(np.sqrt(2.0) * np.sqrt(np.mean(fund[valid] ** 2)))
    return OscillationResult(
        detected=detected,
        period=tp * float(ts),
        period_samples=tp,
        frequency=f,
        r=float(reg.r),
        n_crossings=int(reg.n_crossings),
        amplitude=amp,
        method=method,
        r_acf=r_acf,
        r_band=r_band,
        acf_peak=float(peak),
        swing_period_samples=swing,
    )
