"""Bicoherence nonlinearity test (Choudhury, Shah and Thornhill 2004).

Public functions
----------------
bicoherence     -- squared bicoherence over the principal domain (segment-averaged, FFT)
bicoherence_test -- NGI, NLI and the nonlinearity decision, the peak and the filter band
filter_band     -- Wiener filter band from the peak, holding the fundamental
harmonic_coupling -- tricoherence of the fundamental with its third harmonic

The plain estimator is biased (E[bic^2] ~ 1/K for K segments under Gaussianity)
and its maximum over ~10^3 bins always exceeds "mean + 2 sigma", so the indices
computed as printed call white noise nonlinear. Here both indices are referred to
the estimator's null distribution: ``2 K bic^2 ~ chi^2(2)`` per bin (Hinich 1982;
Choudhury et al. 2004), with K and the number of independent bins corrected for the
window and the overlap by a Monte-Carlo calibration (see :data:`K_EFF_FACTOR`).
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike

from engine.errors import InputError
from engine.oscillation import prepare_series
from engine.series import decimate, spectrum_peak

__all__ = [
    "BicoherenceResult",
    "bicoherence",
    "bicoherence_test",
    "filter_band",
    "harmonic_coupling",
]

#: Effective number of independent segments per segment actually averaged, for a
#: Hann window with 50 % overlap: E[bic^2] = 1 / (K_EFF_FACTOR * K) on white noise
#: (Monte Carlo, 150 records each of 2048, 4096 and 20000 samples, nfft 64 and 128: 0.95-0.98).
K_EFF_FACTOR = 0.96
#: Effective number of independent bins per bin of the principal domain (Hann
#: leakage correlates neighbouring bins): var(mean bic^2) on white noise matched to
#: 1 / (K_eff^2 L_eff) (same Monte Carlo: 0.31-0.44; the low end is taken).
L_EFF_FACTOR = 0.30
#: Cycles of the fundamental a segment must hold for the cubic (3 f0) test: the
#: Hann window's main lobe is 4 bins wide, so at b cycles per segment the
#: fundamental's own leakage reaches bin b + 2; with b >= 4 the harmonic's bins
#: 3b - 1 .. 3b + 1 lie far outside it (issue 17: at b = 1, bin 3b - 1 = 2 sat
#: inside the lobe and a pure sine was called nonlinear 100 times in 100).
MIN_CUBIC_CYCLES = 4.0
#: Segments the cubic test averages at least when it lengthens its segments to hold those cycles.
MIN_CUBIC_SEGMENTS = 8
#: Hann main lobe half-width (bins): harmonic bins this close to the fundamental are never tried.
HANN_HALF_LOBE = 2


@dataclass(frozen=True)
class BicoherenceResult:
    """Outcome of :func:`bicoherence_test`.

    Attributes
    ----------
    ngi : float
        Non-Gaussianity index: mean squared bicoherence minus its critical value
        under Gaussianity; > 0 means non-Gaussian.
    nli : float
        Nonlinearity index: largest squared bicoherence minus the critical value of
        the largest of L_eff null bins (never below mean + 2 sigma of the map's
        floor); > 0 means a significant, localised phase coupling.
    nonlinear : bool
        ``quadratic or cubic``: the record is nonlinear.
    quadratic : bool
        ``ngi > 0 and nli > 0`` (Choudhury et al. 2004, thesis 4.5.1 step 1).
    cubic : bool
        ``harmonic_coupling > harmonic_threshold``: the fundamental is phase-locked
        to its third harmonic. A symmetric stiction limit cycle (odd harmonics only)
        has zero bispectrum, so the quadratic test alone misses it. False where
        the test does not apply (``cubic_applicable``).
    harmonic_coupling, harmonic_threshold : float
        Tricoherence at (f0, f0, f0) and its critical value ``ln(3/alpha_cubic)/K_eff``.
    fundamental : float
        f0 used (cycles/sample): the one given, else the largest spectral peak.
    ngi_threshold, nli_threshold : float
        The decision thresholds for ``ngi`` and ``nli`` (both 0).
    mean_bic2, max_bic2 : float
        Mean and maximum squared bicoherence over the principal domain.
    crit_mean, crit_max : float
        Critical values they are compared with.
    f1, f2 : float
        Bifrequency of the peak, cycles per sample of the input, ``f1 <= f2``.
    band : (float, float)
        Band-pass filter band ``[max(0.004, f1 - 0.05), min(0.5, f2 + 0.05)]``
        (in the decimated frequency scale, then converted back), widened to hold
        the fundamental when one was given.
    n_significant : int
        Bins whose bic^2 exceeds the per-bin critical value.
    fraction_significant : float
        Share of such bins (alpha expected under Gaussianity).
    tnli : float
        Total nonlinearity index: sum of the significant bins' bic^2 (Choudhury 2008).
    K : int
        Segments averaged. nfft : int, segment length. decimation : int, factor q.
    freqs : ndarray
        Frequency axis of the map, cycles per sample of the input.
    bicoherence : ndarray
        Squared-bicoherence map (<= 64 x 64, NaN outside the principal domain),
        ``bicoherence[i, j]`` at ``(f1, f2) = (freqs[i], freqs[j])``.
    cubic_applicable : bool
        The cubic test ran: at least :data:`MIN_CUBIC_CYCLES` cycles of the
        fundamental per segment and 3 f0 below Nyquist.
    cubic_cycles : float
        Cycles of the fundamental per segment of the cubic test (``f0 nfft`` after
        decimation; its segments are lengthened where the record allows).
    cubic_reason : str
        Why the cubic test did not apply ("" where it did).
    """

    ngi: float
    nli: float
    nonlinear: bool
    quadratic: bool
    cubic: bool
    harmonic_coupling: float
    harmonic_threshold: float
    fundamental: float
    ngi_threshold: float
    nli_threshold: float
    mean_bic2: float
    max_bic2: float
    crit_mean: float
    crit_max: float
    f1: float
    f2: float
    band: tuple[float, float]
    n_significant: int
    fraction_significant: float
    tnli: float
    K: int
    nfft: int
    decimation: int
    freqs: np.ndarray
    bicoherence: np.ndarray
    cubic_applicable: bool = False
    cubic_cycles: float = float("nan")
    cubic_reason: str = ""


def _principal_indices(nfft: int) -> tuple[np.ndarray, np.ndarray]:
    """Bin pairs (i, j), 1 <= j <= i, i + j < nfft / 2: the principal domain."""
    h = nfft // 2
    i, j = np.meshgrid(np.arange(1, h), np.arange(1, h), indexing="ij")
    keep = (j <= i) & (i + j < h)
    return i[keep], j[keep]


def bicoherence(
    x: ArrayLike, nfft: int = 128, overlap: float = 0.5
) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    """Squared bicoherence over the principal domain (thesis eq. 2.6 / 4.4).

    Parameters
    ----------
    x : array_like
        1-D finite series (zero-mean, detrended).
    nfft : int
        Segment length (power of two is fastest).
    overlap : float
        Fractional overlap of successive Hann-windowed segments.

    Returns
    -------
    bic2 : ndarray
        Squared bicoherence at the principal-domain bins.
    i, j : ndarray of int
        Their frequency bin indices (frequency = index / nfft), ``j <= i``.
    K : int
        Number of segments averaged.

    Notes
    -----
    ``bic2(f1, f2) = |sum_k X_k(f1) X_k(f2) X_k*(f1+f2)|^2 /
    (sum_k |X_k(f1) X_k(f2)|^2 sum_k |X_k(f1+f2)|^2)``, the K-segment estimate of
    eq. 4.4, vectorised over segments and bins (Choudhury et al. 2004). Each
    segment has its mean removed before the window.
    """
    a = np.asarray(x, dtype=float)
    step = max(1, int(round(nfft * (1.0 - overlap))))
    if a.ndim != 1 or a.size < nfft:
        raise InputError(f"x must be 1-D with >= nfft={nfft} samples, got shape {a.shape}")
    return _bic_from_spectra(_segment_spectra(a, nfft, step), nfft)


def _bic_from_spectra(X: np.ndarray, nfft: int) -> tuple[np.ndarray, np.ndarray, np.ndarray, int]:
    i, j = _principal_indices(nfft)
    x12 = X[:, i] * X[:, j]
    x3 = X[:, i + j]
    num = np.abs(np.einsum("kl,kl->l", x12, np.conj(x3))) ** 2
    den = (np.abs(x12) ** 2).sum(axis=0) * (np.abs(x3) ** 2).sum(axis=0)
    tiny = np.finfo(float).tiny
    bic2 = np.where(den > tiny, num / np.maximum(den, tiny), 0.0)
    return np.clip(bic2, 0.0, 1.0), i, j, int(X.shape[0])


def _segment_spectra(a: np.ndarray, nfft: int, step: int) -> np.ndarray:
    segs = np.lib.stride_tricks.sliding_window_view(a, nfft)[::step]
    segs = segs - segs.mean(axis=1, keepdims=True)
    return np.fft.rfft(segs * np.hanning(nfft), axis=1)


def harmonic_coupling(X: np.ndarray, f0: float, nfft: int) -> tuple[float, int, int]:
    """Cubic phase coupling of the fundamental with its third harmonic.

    ``t3 = |sum_k X_k(f0)^3 X_k*(3 f0)|^2 / (sum_k |X_k(f0)|^6 sum_k |X_k(3 f0)|^2)``,
    the tricoherence at (f0, f0, f0) (Collis et al. 1998). Under Gaussianity
    X(f0) and X(3 f0) are independent, so ``t3`` is exponential with mean 1/K,
    like a bicoherence bin. Bins 3 b - 1 .. 3 b + 1 are tried (the fundamental
    rarely falls on a bin centre), never one within the Hann main lobe of the
    fundamental (``|b3 - b| <= HANN_HALF_LOBE``: there X(b3) is the fundamental's
    own leakage, phase-locked to it for any signal, a sine included); returns
    the largest value and its bins.
    """
    b = int(round(f0 * nfft))
    best = (0.0, b, 3 * b)
    if b < 1:
        return best
    x1 = X[:, b] ** 3
    d1 = float((np.abs(x1) ** 2).sum())
    for b3 in (3 * b - 1, 3 * b, 3 * b + 1):
        if b3 >= X.shape[1] - 1 or b3 - b <= HANN_HALF_LOBE:
            continue
        x3 = X[:, b3]
        den = d1 * float((np.abs(x3) ** 2).sum())
        if den <= 0:
            continue
        t3 = float(np.abs(np.vdot(x3, x1)) ** 2 / den)
        if t3 > best[0]:
            best = (t3, b, b3)
    return best


def filter_band(
    f1: float, f2: float, fundamental: float | None = None, *, margin: float = 0.05
) -> tuple[float, float]:
    """Band-pass bounds from the bicoherence peak (Choudhury et al. 2006, thesis 4.5.1).

    Parameters
    ----------
    f1, f2 : float
        Peak bifrequency, cycles per sample.
    fundamental : float, optional
        Oscillation frequency (cycles/sample) from :func:`detect_oscillation`; the
        band is widened to hold [0.6, 1.6] x this frequency, because the largest
        peak may sit on a harmonic and a band without the fundamental collapses
        the PV-OP ellipse.
    margin : float
        The 0.05 added on each side.

    Returns
    -------
    (lo, hi) : tuple of float
        ``[max(0.004, min(f1,f2) - 0.05), min(0.5, max(f1,f2) + 0.05)]``.

    Examples
    --------
    >>> filter_band(0.02, 0.04)
    (0.004, 0.09)
    """
    a, b = sorted((float(f1), float(f2)))
    lo = max(0.004, a - margin)
    hi = min(0.5, b + margin)
    if fundamental is not None and np.isfinite(fundamental) and fundamental > 0:
        lo = min(lo, 0.6 * float(fundamental))
        hi = min(0.5, max(hi, 1.6 * float(fundamental)))
    return (round(lo, 12), round(hi, 12))


def _choose_nfft(n: int, period: float | None) -> tuple[int, int]:
    """Segment length and decimation: >= ~16 segments and >= 4 cycles per segment."""
    q = 1
    nfft = 128 if n >= 128 * 16 else 64
    if period is not None and np.isfinite(period) and period > nfft / 4:
        q = int(np.ceil(period / (nfft / 4)))
        if n // q < 64 * 8:
            q = max(1, n // (64 * 8))
        if n // q < 128 * 16:
            nfft = 64
    return nfft, q


def bicoherence_test(
    x: ArrayLike,
    *,
    fundamental: float | None = None,
    nfft: int | None = None,
    overlap: float = 0.5,
    alpha: float = 0.05,
    alpha_max: float = 0.01,
    alpha_cubic: float = 0.001,
    map_size: int = 64,
) -> BicoherenceResult:
    """Nonlinearity test of the control error from its squared bicoherence.

    Parameters
    ----------
    x : array_like
        Control error sp - pv; NaN gaps are interpolated; detrended here.
    fundamental : float, optional
        Oscillation frequency in cycles per sample (``1 / period_samples``). Sets
        the decimation for slow oscillations (>= 4 cycles per segment, as
        Choudhury et al. 2006 prescribe for periods over ~250 samples) and makes
        the filter band hold it.
    nfft : int, optional
        Segment length (default: 128, or 64 for short records).
    overlap : float
        Segment overlap (Hann window).
    alpha : float
        Significance of the NGI test of the mean and of the per-bin test.
    alpha_max : float
        Significance of the NLI test of the maximum.
    alpha_cubic : float
        Significance of the harmonic (cubic) coupling test.
    map_size : int
        Largest side of the returned map.

    Returns
    -------
    BicoherenceResult

    Notes
    -----
    Under Gaussianity ``2 K_eff bic^2 ~ chi^2(2)``: each bin is exponential with
    mean ``1/K_eff``. Hence (thesis eq. 2.4, 2.5 with the null made explicit):

    - ``NGI = mean(bic^2) - chi^2_{1-alpha}(2 L_eff) / (2 K_eff L_eff)``, the
      critical value of the mean of L_eff independent null bins;
    - ``NLI = max(bic^2) - mu0 ln(L_eff / alpha_max)``, the critical value of the
      largest of L_eff exponential bins of mean ``mu0 = max(1/K_eff,
      median(bic^2)/ln 2)`` (the map's own floor, robust to the peaks, so a
      linear non-Gaussian signal, whose bicoherence is flat, is not called
      nonlinear); never below ``mean + 2 sigma`` of the floor (Choudhury's
      robust form).

    A record is quadratically nonlinear when ``NGI > 0`` and ``NLI > 0``
    (Choudhury et al. 2004). Because a half-wave-symmetric limit cycle (the usual
    stiction cycle of a linear loop at constant setpoint) has only odd harmonics,
    its bispectrum is zero and NGI, NLI stay at their null values; the record is
    therefore also called nonlinear when the fundamental f0 is significantly
    phase-coupled to 3 f0 (tricoherence, exponential null of mean 1/K_eff, three
    bins tried: critical value ``ln(3 / alpha_cubic) / K_eff``), tested only
    with at least :data:`MIN_CUBIC_CYCLES` cycles per segment, outside the
    fundamental's main lobe ("not applicable" otherwise, ``cubic_reason``). A sinusoidal
    disturbance through a linear loop has no 3 f0 content and stays linear.
    When no significant quadratic peak exists, (f1, f2) = (f0, f0) for the band.

    References
    ----------
    Choudhury, M.A.A.S., Shah, S.L., Thornhill, N.F. (2004). Diagnosis of poor
    control-loop performance using higher-order statistics. Automatica 40, 1719-1728.

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(1)
    >>> bicoherence_test(rng.standard_normal(4096)).nonlinear
    False
    """
    a, _ = prepare_series(x, "x", min_samples=256)
    if not (0.0 <= overlap < 1.0):
        raise InputError(f"overlap must be in [0, 1), got {overlap!r}")
    for nm, v in (("alpha", alpha), ("alpha_max", alpha_max), ("alpha_cubic", alpha_cubic)):
        if not (0.0 < v < 1.0):
            raise InputError(f"{nm} must be in (0, 1), got {v!r}")
    if fundamental is not None and not (np.isfinite(fundamental) and 0 < fundamental <= 0.5):
        fundamental = None
    period = None if fundamental is None else 1.0 / float(fundamental)
    auto_nfft, q = _choose_nfft(a.size, period)
    if nfft is None:
        nfft = auto_nfft
    nfft = int(nfft)
    if nfft < 16:
        raise InputError(f"nfft must be >= 16, got {nfft}")
    if q > 1:
        a = decimate(a, q)
    if a.size < 4 * nfft:
        raise InputError(f"x must have >= {4 * nfft * q} samples for nfft={nfft}, got {a.size * q}")
    if float(np.std(a)) == 0.0:
        raise InputError("x is constant: its bicoherence is undefined")
    step = max(1, int(round(nfft * (1.0 - overlap))))
    X = _segment_spectra(a / np.std(a), nfft, step)
    bic2, i, j, K = _bic_from_spectra(X, nfft)
    L = bic2.size
    k_eff = K_EFF_FACTOR * K if overlap > 0 else float(K)
    l_eff = max(1.0, L_EFF_FACTOR * L)
    # chi-squared quantiles as scipy.stats.chi2.ppf computes them (2 P^-1(df/2, q)),
    # without importing scipy.stats (a quarter of a second at a command's start, issue 19)
    from scipy.special import gammaincinv
    mean = float(bic2.mean())
    crit_mean = float(2 * gammaincinv(2.0 * l_eff / 2, 1.0 - alpha) / (2.0 * k_eff * l_eff))
    ngi = mean - crit_mean
    med = float(np.median(bic2))
    mu0 = max(1.0 / k_eff, med / np.log(2.0))
    # robust floor spread: MAD of the lower 90 % of bins
    floor = np.sort(bic2)[: max(1, int(0.9 * L))]
    sd_floor = float(1.4826 * np.median(np.abs(floor - np.median(floor))))
    crit_max = max(mu0 * np.log(l_eff / alpha_max), float(floor.mean()) + 2.0 * sd_floor)
    kmax = int(np.argmax(bic2))
    bmax = float(bic2[kmax])
    nli = bmax - crit_max
    crit_bin = float(2 * gammaincinv(2.0 / 2, 1.0 - alpha) / (2.0 * k_eff))
    quadratic = bool(ngi > 0 and nli > 0)
    # cubic coupling of the fundamental (a half-wave-symmetric limit cycle has a
    # zero bispectrum: odd harmonics only, so f1 + f2 never lands on a harmonic)
    top = max(3, (nfft // 2 - 2) // 3)
    if period is not None:
        f0d = q / period
    else:
        # the strongest averaged segment bin from bin 2 to top - 1
        pw = (np.abs(X) ** 2).mean(axis=0)
        f0d = spectrum_peak(np.arange(pw.size) / nfft, pw, (1.5 / nfft, (top - 0.5) / nfft))
    # the cubic test's own segments: long enough for MIN_CUBIC_CYCLES cycles
    # where the record still gives MIN_CUBIC_SEGMENTS of them
    Xc, nfft_c, k_c = X, nfft, k_eff
    if np.isfinite(f0d) and f0d * nfft < MIN_CUBIC_CYCLES:
        want = int(2 ** np.ceil(np.log2(MIN_CUBIC_CYCLES / f0d)))
        if a.size >= (MIN_CUBIC_SEGMENTS + 1) * want // 2:
            Xc, nfft_c = _segment_spectra(a / np.std(a), want, want // 2), want
            k_c = K_EFF_FACTOR * Xc.shape[0]
    cycles = float(f0d * nfft_c) if np.isfinite(f0d) else float("nan")
    if not np.isfinite(f0d):
        cubic_reason = "no fundamental to test"
    elif cycles < MIN_CUBIC_CYCLES:
        cubic_reason = (f"{cycles:.1f} cycles of the fundamental per {nfft_c}-sample segment "
                        f"(the 3 f0 test needs >= {MIN_CUBIC_CYCLES:g} in each of "
                        f"{MIN_CUBIC_SEGMENTS} segments: a longer record)")
    elif 3 * f0d >= 0.5 or 3 * round(f0d * nfft_c) + 1 >= Xc.shape[1] - 1:
        cubic_reason = "3 f0 lies above the Nyquist frequency"
    else:
        cubic_reason = ""
    t3 = harmonic_coupling(Xc, f0d, nfft_c)[0] if not cubic_reason else float("nan")
    crit_t3 = float(np.log(3.0 / alpha_cubic) / k_c)
    cubic = bool(not cubic_reason and t3 > crit_t3)
    sig = bic2 > crit_bin
    fa, fb = sorted((j[kmax] / nfft, i[kmax] / nfft))
    if nli <= 0 and np.isfinite(f0d):
        # no significant quadratic peak: its bins are noise; use the fundamental
        fa = fb = float(f0d)
    band_d = filter_band(fa, fb, None if period is None else q / period)
    band = (band_d[0] / q, band_d[1] / q)
    # plotting map on a <= map_size grid of the principal domain
    h = nfft // 2
    full = np.full((h, h), np.nan)
    full[i, j] = bic2
    step = int(np.ceil(h / map_size))
    if step > 1:
        m = (h // step) * step
        blk = full[:m, :m].reshape(m // step, step, m // step, step)
        with np.errstate(all="ignore"):
            allnan = np.isnan(blk).all(axis=(1, 3))
            mp = np.where(
                allnan, np.nan, np.nanmax(np.where(np.isnan(blk), -1.0, blk), axis=(1, 3))
            )
        freqs = (np.arange(m // step) * step) / nfft / q
    else:
        mp = full
        freqs = np.arange(h) / nfft / q
    return BicoherenceResult(
        ngi=float(ngi),
        nli=float(nli),
        nonlinear=bool(quadratic or cubic),
        quadratic=quadratic,
        cubic=cubic,
        harmonic_coupling=float(t3),
        harmonic_threshold=crit_t3,
        fundamental=float(f0d / q) if np.isfinite(f0d) else float("nan"),
        ngi_threshold=0.0,
        nli_threshold=0.0,
        mean_bic2=mean,
        max_bic2=bmax,
        crit_mean=crit_mean,
        crit_max=float(crit_max),
        f1=float(fa / q),
        f2=float(fb / q),
        band=(float(band[0]), float(band[1])),
        n_significant=int(sig.sum()),
        fraction_significant=float(sig.mean()),
        tnli=float(bic2[sig].sum()),
        K=K,
        nfft=nfft,
        decimation=q,
        freqs=freqs,
        bicoherence=mp,
        cubic_applicable=not cubic_reason,
        cubic_cycles=cycles,
        cubic_reason=cubic_reason,
    )
