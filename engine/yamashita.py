"""Yamashita's qualitative-shape stiction indices (Yamashita 2006, thesis 4.4.1).

Public functions
----------------
yamashita  -- rho1, rho2, rho3 from the qualitative movement of OP against MV (or PV)
primitives -- quantise a series' differences into I (+1) / S (0) / D (-1)

The plain method (differences normalised, quantised at one standard deviation)
is fragile: an MV that is OP delayed by one sample scores rho3 ~ 0.27, above the
0.25 threshold, because the symbols of the two series are then compared at the
wrong instants; and the quantisation threshold tracks the signal, not the noise.
Here the pair is aligned first (the lag maximising the cross-correlation of the
differences), the threshold is a multiple of the noise scale estimated from the
second differences, and isolated one-sample primitive blips are merged into
their neighbours.
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy import fft as _fft

from engine.errors import InputError, InsufficientData
from engine.oscillation import bandpass
from engine.series import fill_gaps

__all__ = ["SYMBOLS", "YamashitaResult", "primitives", "yamashita"]

#: The nine qualitative symbols, first letter OP (x), second letter MV/PV (y)
#: (thesis Table 4.3); the index of symbol "pq" is 3 * (p + 1) + (q + 1) with
#: I = +1, S = 0, D = -1.
SYMBOLS = ("DD", "DS", "DI", "SD", "SS", "SI", "ID", "IS", "II")
_IDX = {s: k for k, s in enumerate(SYMBOLS)}

#: Fewest samples accepted; decisions also need ``min_moving`` moving samples
#: (the thesis found 2000 samples needed for its plain variant).
MIN_YAMASHITA_SAMPLES = 4


@dataclass(frozen=True)
class YamashitaResult:
    """Outcome of :func:`yamashita`.

    Attributes
    ----------
    rho1 : float
        Stuck index, thesis eq. 4.7: (tau_IS + tau_DS) / (tau_total - tau_SS).
    rho2 : float
        Matched stiction index, eq. 4.8 (IS/DS episodes followed by II, SI / DD, SD).
    rho3 : float
        eq. 4.9: rho1 minus IS/DS episodes followed by a non-stiction symbol.
    stiction : bool
        ``rho3 > threshold`` (and at least ``min_moving`` moving samples; for
        op-pv also ``trust >= 0.25``).
    threshold : float
        0.25 (two of eight moving symbols at random).
    pair : str
        ``"op-mv"`` or ``"op-pv"``.
    counts : dict
        Samples per symbol (all nine, SS included) after alignment and merging.
    lag : int
        Samples y was shifted back to align it with op.
    correlation : float
        Cross-correlation of the differences at ``lag`` (sign: y's direction was
        flipped when negative).
    trust : float
        0..1: how far the pair supports the reading. op-mv: ``|correlation| / 0.5``
        clipped (an MV unrelated to OP is not a valve position). op-pv:
        ``1 - lag / (period / 4)`` clipped (0.5 without a period: PV that responds
        a quarter period late blurs the stuck patterns), times
        ``clip((A/sigma - 3) / 7, 0, 1)`` with A PV's oscillation amplitude and sigma
        its noise (a PV buried in noise always looks steady). An op-pv reading
        with trust < 0.25 never says stiction.
    thresholds : (float, float)
        Quantisation thresholds of op and y differences.
    n_moving : int
        tau_total - tau_SS.
    """

    rho1: float
    rho2: float
    rho3: float
    stiction: bool
    threshold: float
    pair: str
    counts: dict
    lag: int
    correlation: float
    trust: float
    thresholds: tuple[float, float]
    n_moving: int


def _noise_threshold(dv: np.ndarray, k: float) -> float:
    """k x the noise standard deviation of the differences, from second differences.

    For white noise of variance s^2 on v, second differences have variance 6 s^2
    and first differences 2 s^2; the MAD of second differences ignores ramps and
    steps (they give zero second differences except at their corners).
    """
    d2 = np.diff(dv)
    d2 = d2[np.isfinite(d2)]
    fin = dv[np.isfinite(dv)]
    scale = float(np.max(np.abs(fin))) if fin.size else 0.0
    if d2.size == 0 or scale == 0.0:
        return max(scale * 1e-9, 1e-300)
    sigma = 1.4826 * float(np.median(np.abs(d2 - np.median(d2)))) / np.sqrt(6.0)
    return max(k * np.sqrt(2.0) * sigma, 1e-6 * scale, 1e-300)


def primitives(
    v: ArrayLike,
    threshold: float | None = None,
    *,
    k: float = 3.0,
    min_run: int = 2,
    lowpass: float | None = None,
) -> np.ndarray:
    """Qualitative primitives of a series: +1 increasing, 0 steady, -1 decreasing.

    Parameters
    ----------
    v : array_like
        1-D series (NaN allowed; their differences come out as NaN).
    threshold : float, optional
        Quantisation threshold on the differences; default ``k`` x the noise
        standard deviation of the differences (MAD of second differences).
    k : float
        Multiple of the noise scale.
    min_run : int
        Runs shorter than this, with the same primitive on both sides, take that
        primitive (noise blips); 1 disables merging.
    lowpass : float, optional
        Zero-phase low-pass cutoff (cycles/sample) applied before differencing;
        the default threshold is then k x the noise of the *filtered* differences,
        from the raw noise level and the filter's response.

    Returns
    -------
    ndarray of float
        Length ``len(v) - 1``: +1, 0, -1, or NaN where a difference is missing.

    Examples
    --------
    >>> primitives([0, 1, 2, 2, 2, 1, 0], threshold=0.5).tolist()
    [1.0, 1.0, 0.0, 0.0, -1.0, -1.0]
    """
    a = np.asarray(v, dtype=float)
    if a.ndim != 1 or a.size < 3:
        raise InputError(f"v must be 1-D with >= 3 samples, got shape {a.shape}")
    dv = np.diff(a)
    if lowpass is not None:
        dv, thr_lp = _lowpassed_differences(a, float(lowpass), k)
    thr = (
        (thr_lp if lowpass is not None else _noise_threshold(dv, k))
        if threshold is None
        else float(threshold)
    )
    if not (np.isfinite(thr) and thr >= 0):
        raise InputError(f"threshold must be a finite number >= 0, got {threshold!r}")
    return _quantise(dv, thr, int(min_run))


def _lowpassed_differences(a: np.ndarray, fc: float, k: float) -> tuple[np.ndarray, float]:
    """Differences of the low-passed series and k x their noise standard deviation.

    The raw noise s.d. sigma comes from the MAD of second differences; white noise
    through the low-pass H and the difference (1 - z^-1) has variance
    ``sigma^2 mean_f |H(f)|^2 |2 sin(pi f)|^2`` over the FFT grid.
    """
    if not (0.0 < fc <= 0.5):
        raise InputError(f"lowpass must be in (0, 0.5] cycles/sample, got {fc!r}")
    dv_raw = np.diff(a)
    thr_raw = _noise_threshold(dv_raw, 1.0) / np.sqrt(2.0)  # = sigma (or its floor)
    valid = np.isfinite(a)
    if valid.sum() < 3:
        return dv_raw, thr_raw
    filled = fill_gaps(a)
    m = filled.mean()
    lp = bandpass(filled - m, (0.0, fc)) + m
    lp[~valid] = np.nan
    n2 = 3 * a.size
    # sum_f w |H|^2 |2 sin(pi f)|^2 in one buffer (a month's record: 30 MB, not five of them);
    # the same numbers as the plain product (the weights 0, 1, 2 multiply exactly)
    t = np.fft.rfftfreq(n2)
    i_fc = int(np.searchsorted(t, fc, side="right"))  # H = 1 on t[:i_fc] (t increases)
    np.multiply(np.pi, t, out=t)
    np.sin(t, out=t)
    t *= 2.0
    np.square(t, out=t)
    t[i_fc:] = 0.0
    t[1:] *= 2.0  # w: both halves of the spectrum but DC
    if n2 % 2 == 0:
        t[-1] *= 0.5  # and Nyquist
    gain = float(np.sum(t) / n2)
    del t
    return np.diff(lp), max(k * thr_raw * np.sqrt(gain), 1e-300)


def _runs(s: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run-length encoding: starts, lengths, values (NaN runs kept as their own runs)."""
    n = s.size
    if n == 0:
        return np.zeros(0, int), np.zeros(0, int), np.zeros(0)
    key = np.where(np.isnan(s), 9.0, s)
    change = np.flatnonzero(key[1:] != key[:-1]) + 1
    starts = np.concatenate([[0], change])
    lengths = np.diff(np.concatenate([starts, [n]]))
    return starts, lengths, key[starts]


def _merge_short_runs(p: np.ndarray, min_run: int, big: np.ndarray | None = None) -> np.ndarray:
    """Runs shorter than ``min_run`` between equal neighbours take the neighbours' primitive,
    unless one of their samples is flagged in ``big`` (a move far above the noise: a slip)."""
    starts, lengths, vals = _runs(p)
    if vals.size < 3:
        return p
    mid = np.arange(1, vals.size - 1)
    short = (lengths[mid] < min_run) & (vals[mid - 1] == vals[mid + 1]) & (vals[mid - 1] != 9.0)
    if big is not None:
        nbig = np.add.reduceat(big.astype(int), starts)
        short &= nbig[mid] == 0
    out = p.copy()
    for r in mid[short]:  # runs, not samples: a handful per cycle
        out[starts[r] : starts[r] + lengths[r]] = vals[r - 1]
    return out


def _robust_scale(dv: np.ndarray) -> float:
    """RMS of the differences without the largest 5 % (slip jumps)."""
    a = np.abs(dv[np.isfinite(dv)])
    if a.size == 0:
        return 0.0
    q = np.quantile(a, 0.95)
    return float(np.sqrt(np.mean(a[a <= q] ** 2)))


def _quantise(dv: np.ndarray, thr: float, min_run: int, slip: float | None = None) -> np.ndarray:
    """Primitives of the differences ``dv`` at threshold ``thr``; short runs merged
    (``min_run``), except those holding a move above ``slip`` x ``thr`` (None: all merged)."""
    p = np.where(dv > thr, 1.0, np.where(dv < -thr, -1.0, 0.0))
    p[~np.isfinite(dv)] = np.nan
    if min_run <= 1:
        return p
    big = None if slip is None else np.nan_to_num(np.abs(dv)) > slip * thr
    return _merge_short_runs(p, min_run, big)


def _align(dop: np.ndarray, dy: np.ndarray, lags: range) -> tuple[int, float]:
    """Lag (y later than op) with the largest |correlation| of the differences.

    All lags at once by FFT cross-correlation of the centred differences (missing
    differences count as zero), normalised by the overall energies.
    """
    a = np.where(np.isfinite(dop), dop, np.nan)
    b = np.where(np.isfinite(dy), dy, np.nan)
    a = np.nan_to_num(a - np.nanmean(a)) if np.isfinite(a).any() else np.zeros_like(a)
    b = np.nan_to_num(b - np.nanmean(b)) if np.isfinite(b).any() else np.zeros_like(b)
    den = float(np.sqrt(np.dot(a, a) * np.dot(b, b)))
    if den == 0.0:
        return lags[0], 0.0
    n = a.size
    m = _fft.next_fast_len(n + lags[-1] + 1, real=True)
    cc = _fft.irfft(np.conj(_fft.rfft(a, m)) * _fft.rfft(b, m), m)
    lag_arr = np.asarray(lags)
    c = cc[lag_arr] / den
    j = int(np.argmax(np.abs(c)))
    return int(lag_arr[j]), float(c[j])


def yamashita(
    op: ArrayLike,
    y: ArrayLike,
    *,
    pair: str = "op-mv",
    period_samples: float | None = None,
    max_lag: int | None = None,
    align: bool = True,
    k: float = 3.0,
    min_run: int = 2,
    slip: float = 3.0,
    lowpass: float | None | str = "auto",
    rel: float | None = None,
    common_threshold: bool = True,
    min_moving: int = 30,
    min_y_moving: float = 0.1,
    threshold: float = 0.25,
) -> YamashitaResult:
    """Yamashita's stiction indices from the qualitative shape of op against y.

    Parameters
    ----------
    op : array_like
        Controller output (x axis).
    y : array_like
        Valve position MV (``pair="op-mv"``) or, for flow loops without MV, PV
        (``pair="op-pv"``). NaN marks gaps (their symbols are dropped).
    pair : {"op-mv", "op-pv"}
        Which pair this is (sets the lag search and the trust figure).
    period_samples : float, optional
        Oscillation period, bounding the lag search (a quarter period) for op-pv.
    max_lag : int, optional
        Largest lag tried; default 3 samples for op-mv, else a quarter period
        (or 25 samples when no period is known).
    align : bool
        Shift y back by the lag maximising the cross-correlation of the
        differences (for op-pv only lags >= 1 are tried: at lag 0 the feedback
        controller itself correlates op with pv).
    k : float
        Quantisation threshold in noise standard deviations of the differences.
    min_run : int
        One-sample primitive blips are merged into their neighbours (1: off).
    slip : float
        op-mv only: a one-sample move of MV above ``slip`` x its threshold is a
        slip, not a noise blip, and is not merged away (a valve position sampled
        slower than the slip jumps in one sample; merged, every stuck phase was
        followed by the other direction's and rho3 came out ~0).
    lowpass : float, None or "auto"
        Low-pass cutoff (cycles/sample) applied to both series before
        quantisation. ``"auto"``: 5 / period_samples for op-pv when the period is
        known and PV's noise threshold exceeds half its typical one-sample motion
        (a noisy PV is never "steady" at one-sample resolution), else none. For
        op-mv, where that test finds OP noisy and MV not, OP alone is low-passed
        (a controller passes PV's noise times its gain to OP, whose ramps then
        never clear the threshold at one-sample resolution; the held position
        keeps its own resolution and its one-sample slips). Where both are noisy
        (a healthy valve's MV follows OP) neither is filtered: a filtered OP
        against a raw MV reads the noise as stuck patterns.
    rel : float, optional
        The threshold is at least ``rel`` x the RMS of the differences (largest
        5 % excluded). Default 0.05 for op-mv, 0.2 for op-pv (a lagging PV keeps
        creeping after the valve sticks).
    common_threshold : bool
        For op-mv (both in % of span) quantise both with the larger threshold.
    min_moving : int
        Fewer moving (non-SS) samples than this give no decision
        (``stiction=False``, ``trust=0``): ratios of a handful of samples are noise.
    min_y_moving : float
        op-pv only: PV must move (clear its threshold) in at least this share of
        samples, else no decision.
    threshold : float
        Decision threshold on rho3 (thesis: 0.25).

    Returns
    -------
    YamashitaResult

    Notes
    -----
    Thesis eq. 4.7-4.9 with tau counted in samples: symbols are the pairs of
    primitives (op, y); SS is removed; consecutive equal symbols form episodes.
    ``rho1 = (tau_IS + tau_DS) / (tau_total - tau_SS)``;
    ``rho2`` counts only IS episodes followed by II or SI and DS episodes
    followed by DD or SD; ``rho3 = rho1 - (IS followed by DD, DI, SD, ID, DS and
    DS followed by DI, SI, ID, II, IS) / (tau_total - tau_SS)``.

    References
    ----------
    Yamashita, Y. (2006). An automatic method for detection of valve stiction in
    process control loops. Control Engineering Practice 14, 503-510.

    Examples
    --------
    >>> import numpy as np
    >>> op = 50 + 5 * np.sin(2 * np.pi * np.arange(400) / 50)
    >>> mv = op.copy()
    >>> round(yamashita(op, mv).rho3, 2)
    0.0
    """
    if pair not in ("op-mv", "op-pv"):
        raise InputError(f"pair must be 'op-mv' or 'op-pv', got {pair!r}")
    try:
        x = np.asarray(op, dtype=float)
        v = np.asarray(y, dtype=float)
    except (TypeError, ValueError) as exc:
        raise InputError("op and y must be 1-D numeric arrays") from exc
    if x.ndim != 1 or v.ndim != 1:
        raise InputError(f"op and y must be 1-D, got shapes {x.shape} and {v.shape}")
    if x.size != v.size:
        raise InputError(f"op and y must have the same length, got {x.size} and {v.size}")
    nfin = int((np.isfinite(x) & np.isfinite(v)).sum())
    if nfin < MIN_YAMASHITA_SAMPLES:
        raise InsufficientData(
            f"op and y need >= {MIN_YAMASHITA_SAMPLES} jointly finite samples, got {nfin}"
        )
    if not (np.isfinite(threshold) and 0 < threshold < 1):
        raise InputError(f"threshold must be in (0, 1), got {threshold!r}")
    if rel is None:
        rel = 0.05 if pair == "op-mv" else 0.2
    if not (np.isfinite(rel) and 0 <= rel < 1):
        raise InputError(f"rel must be in [0, 1), got {rel!r}")
    dop, dy = np.diff(x), np.diff(v)
    if max_lag is None:
        if pair == "op-mv":
            max_lag = 3
        elif period_samples is not None and np.isfinite(period_samples) and period_samples > 0:
            max_lag = max(2, int(round(period_samples / 4)))
        else:
            max_lag = 25
    max_lag = int(min(max_lag, dop.size // 4))
    lag, corr = 0, 1.0
    if align and max_lag >= 0:
        lo = 1 if (pair == "op-pv" and max_lag >= 1) else 0
        lag, corr = _align(dop, dy, range(lo, max_lag + 1))
    elif not align:
        lag, corr = _align(dop, dy, range(0, 1))
    if lag:
        x = x[: x.size - lag]
        v = v[lag:]
    if corr < 0:
        v = -v  # reverse-acting valve or process: compare directions, not signs
    auto_lowpass = isinstance(lowpass, str)
    if isinstance(lowpass, str):
        if lowpass != "auto":
            raise InputError(f"lowpass must be a float, None or 'auto', got {lowpass!r}")
        lowpass = None
        if pair == "op-pv" and period_samples is not None and np.isfinite(period_samples) \
                and period_samples > 10:
            dv_raw = np.diff(v)
            # smooth only when the noise hides PV's own motion at one-sample steps
            if _noise_threshold(dv_raw, k) > 0.5 * _robust_scale(dv_raw):
                lowpass = min(0.5, 5.0 / float(period_samples))
    op_lowpass = None
    if pair == "op-mv" and auto_lowpass and period_samples is not None \
            and np.isfinite(period_samples) and period_samples > 10:
        dx_raw, dv_raw = np.diff(x), np.diff(v)
        # OP's noise hides its motion while MV's does not: filter OP alone (both
        # noisy, as a healthy valve's MV = OP: neither, so they stay comparable)
        rs_v = _robust_scale(dv_raw)  # 0: MV held exactly in >= 95 % of the samples
        if _noise_threshold(dx_raw, k) > 0.5 * _robust_scale(dx_raw) \
                and not (rs_v > 0 and _noise_threshold(dv_raw, k) > 0.5 * rs_v):
            op_lowpass = min(0.5, 5.0 / float(period_samples))
    if op_lowpass is not None:
        dx, tx = _lowpassed_differences(x, op_lowpass, k)
        dvv = np.diff(v)
        tv = _noise_threshold(dvv, k)
    elif lowpass is not None:
        dx, tx = _lowpassed_differences(x, float(lowpass), k)
        dvv, tv = _lowpassed_differences(v, float(lowpass), k)
    else:
        dx, dvv = np.diff(x), np.diff(v)
        tx, tv = _noise_threshold(dx, k), _noise_threshold(dvv, k)
    # never below a share of the typical movement: a lagging PV that is still
    # settling after the valve stopped is "steady" in Yamashita's sense
    tx = max(tx, rel * _robust_scale(dx))
    tv = max(tv, rel * _robust_scale(dvv))
    if pair == "op-mv" and common_threshold:
        # same units (% of span): a move of OP that MV's noise can hide is no move
        tx = tv = max(tx, tv)
    px = _quantise(dx, tx, min_run)
    py = _quantise(dvv, tv, min_run, slip if pair == "op-mv" else None)
    thr = (tx, tv)
    ok = np.isfinite(px) & np.isfinite(py)
    sym = np.full(px.size, -1, dtype=int)
    sym[ok] = (3 * (px[ok] + 1) + (py[ok] + 1)).astype(int)
    counts = {s: int((sym == i).sum()) for i, s in enumerate(SYMBOLS)}
    moving = sym[(sym >= 0) & (sym != _IDX["SS"])]
    n_mov = int(moving.size)
    if pair == "op-mv":
        trust = float(np.clip(abs(corr) / 0.5, 0.0, 1.0))
    else:
        if period_samples is not None and np.isfinite(period_samples) and period_samples > 0:
            trust = float(np.clip(1.0 - 4.0 * lag / period_samples, 0.0, 1.0))
        else:
            trust = 0.5
        # PV's oscillation must stand well clear of its noise for "steady" to mean
        # stuck: amplitude sqrt(2 (var - sigma^2)) over sigma, 3 -> 0 and 10 -> 1
        sig = _noise_threshold(np.diff(v), 1.0) / np.sqrt(2.0)
        var = float(np.nanvar(v))
        amp = np.sqrt(2.0 * max(var - sig**2, 0.0))
        snr_y = amp / sig if sig > 0 else np.inf
        trust *= float(np.clip((snr_y - 3.0) / 7.0, 0.0, 1.0))
    if n_mov == 0:  # nothing moved above the thresholds: no decision (trust 0)
        return YamashitaResult(
            0.0,
            0.0,
            0.0,
            False,
            float(threshold),
            pair,
            counts,
            int(lag),
            float(corr),
            0.0,
            thr,
            0,
        )
    _, lengths, vals = _runs(moving.astype(float))
    vals = vals.astype(int)
    nxt = np.concatenate([vals[1:], [-1]])
    is_, ds_ = _IDX["IS"], _IDX["DS"]
    stuck = (vals == is_) | (vals == ds_)
    tau_stuck = float(lengths[stuck].sum())
    matched = ((vals == is_) & np.isin(nxt, [_IDX["II"], _IDX["SI"]])) | (
        (vals == ds_) & np.isin(nxt, [_IDX["DD"], _IDX["SD"]])
    )
    unmatched = (
        (vals == is_) & np.isin(nxt, [_IDX[s] for s in ("DD", "DI", "SD", "ID", "DS")])
    ) | ((vals == ds_) & np.isin(nxt, [_IDX[s] for s in ("DI", "SI", "ID", "II", "IS")]))
    rho1 = tau_stuck / n_mov
    rho2 = float(lengths[matched].sum()) / n_mov
    rho3 = rho1 - float(lengths[unmatched].sum()) / n_mov
    decided = n_mov >= min_moving
    if pair == "op-pv":
        # a PV whose motion never clears the noise threshold looks "steady" all
        # the time: that is noise, not a stuck valve
        y_moving = float(np.mean(py[ok] != 0)) if ok.any() else 0.0
        decided = decided and y_moving >= min_y_moving
    if not decided:
        trust = 0.0
    return YamashitaResult(
        rho1=float(rho1),
        rho2=float(rho2),
        rho3=float(rho3),
        stiction=bool(decided and rho3 > threshold and (pair == "op-mv" or trust >= 0.25)),
        threshold=float(threshold),
        pair=pair,
        counts=counts,
        lag=int(lag),
        correlation=float(corr),
        trust=float(trust),
        thresholds=(float(thr[0]), float(thr[1])),
        n_moving=n_mov,
    )
