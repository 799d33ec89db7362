"""Stiction quantification from PV and OP (Choudhury et al. 2006/2008, thesis 4.5).

Public functions
----------------
quantify                -- apparent stiction S from PV-OP: ellipse, clustering, combined
most_regular_segment    -- window of the filtered OP with the most regular oscillation
fit_ellipse             -- direct least-squares ellipse fit (Fitzgibbon 1999; Halir-Flusser 1998)
apparent_stiction       -- thesis eq. 4.11: width of the ellipse along OP at mean PV
strip_clusters          -- fuzzy c-means of the strip along mean PV (thesis 4.5.2, eq. 4.12)
reversal_travel         -- OP travel from OP's reversal to PV's, per half cycle (thesis 3.4.2, 4.5)
"""

from __future__ import annotations

from dataclasses import dataclass

import numpy as np
from numpy.typing import ArrayLike
from scipy.ndimage import maximum_filter1d, minimum_filter1d

from engine.bicoherence import filter_band
from engine.errors import InputError, InsufficientData
from engine.oscillation import bandpass, prepare_series, regularity, zero_crossings

__all__ = [
    "EllipseFit",
    "QuantResult",
    "Segment",
    "apparent_stiction",
    "fit_ellipse",
    "most_regular_segment",
    "quantify",
    "reversal_travel",
    "strip_clusters",
]


# ----------------------------------------------------------------------------- ellipse
@dataclass(frozen=True)
class EllipseFit:
    """A fitted ellipse in the (op, pv) plane.

    Attributes
    ----------
    xc, yc : float
        Centre (op, pv).
    a, b : float
        Semi-major and semi-minor axes (a >= b), in the data's units.
    alpha : float
        Angle of the major axis from the op (x) axis, radians in (-pi/2, pi/2].
    conic : tuple of float
        (A, B, C, D, E, F) of A x^2 + B x y + C y^2 + D x + E y + F = 0.
    """

    xc: float
    yc: float
    a: float
    b: float
    alpha: float
    conic: tuple[float, float, float, float, float, float]

    def as_dict(self) -> dict:
        """``{xc, yc, a, b, alpha}`` for the report's phase plot."""
        return {"xc": self.xc, "yc": self.yc, "a": self.a, "b": self.b, "alpha": self.alpha}


def fit_ellipse(x: ArrayLike, y: ArrayLike) -> EllipseFit:
    """Direct least-squares ellipse fit (Fitzgibbon et al. 1999, Halir-Flusser form).

    Parameters
    ----------
    x, y : array_like
        Points (here filtered op and pv), >= 6 finite.

    Returns
    -------
    EllipseFit

    Raises
    ------
    InputError
        When the points do not define an ellipse (collinear, too few, no
        ellipse-specific solution).

    Notes
    -----
    Minimises the algebraic distance ``||D a||^2`` subject to ``4AC - B^2 = 1``
    with the numerically stable split of Halir and Flusser (1998): the scatter
    matrix is partitioned into quadratic and linear blocks, the linear part is
    eliminated, and the 3x3 generalised eigenproblem is solved; the eigenvector
    with ``4 a0 a2 - a1^2 > 0`` is the ellipse. The data are centred and scaled
    to unit standard deviation per axis first, and the conic mapped back.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.linspace(0, 2 * np.pi, 50, endpoint=False)
    >>> e = fit_ellipse(3 + 2 * np.cos(t), -1 + np.sin(t))
    >>> round(e.xc, 6), round(e.a, 6), round(e.b, 6)
    (3.0, 2.0, 1.0)
    """
    xa = np.asarray(x, dtype=float)
    ya = np.asarray(y, dtype=float)
    if xa.ndim != 1 or xa.shape != ya.shape:
        raise InputError(f"x and y must be 1-D of equal length, got {xa.shape} and {ya.shape}")
    ok = np.isfinite(xa) & np.isfinite(ya)
    xa, ya = xa[ok], ya[ok]
    if xa.size < 6:
        raise InputError(f"an ellipse fit needs >= 6 finite points, got {xa.size}")
    mx, my = xa.mean(), ya.mean()
    sx, sy = xa.std(), ya.std()
    if not (sx > 0 and sy > 0):
        raise InputError("the points are collinear (one coordinate is constant): no ellipse")
    u, v = (xa - mx) / sx, (ya - my) / sy
    D1 = np.column_stack([u * u, u * v, v * v])
    D2 = np.column_stack([u, v, np.ones_like(u)])
    S1, S2, S3 = D1.T @ D1, D1.T @ D2, D2.T @ D2
    try:
        T = -np.linalg.solve(S3, S2.T)
    except np.linalg.LinAlgError as exc:
        raise InputError("the points are degenerate (singular scatter): no ellipse") from exc
    M = S1 + S2 @ T
    M = np.array([M[2] / 2.0, -M[1], M[0] / 2.0])  # C1^-1 M
    w, V = np.linalg.eig(M)
    V = np.real(V)
    cond = 4.0 * V[0] * V[2] - V[1] ** 2
    good = np.flatnonzero(cond > 0)
    if good.size == 0:
        raise InputError("no ellipse-specific solution: the points are not elliptic")
    a1 = V[:, good[0]]
    a2 = T @ a1
    # conic in normalised coordinates -> coordinates centred on (mx, my), raw scale
    A, B, C = a1[0] / sx**2, a1[1] / (sx * sy), a1[2] / sy**2
    Dc, Ec, F = a2[0] / sx, a2[1] / sy, a2[2]
    return _geometry(A, B, C, Dc, Ec, F, mx, my)


def _geometry(A, B, C, D, E, F, mx, my) -> EllipseFit:
    Q = np.array([[2 * A, B], [B, 2 * C]])
    try:
        uc, vc = np.linalg.solve(Q, [-D, -E])
    except np.linalg.LinAlgError as exc:
        raise InputError("degenerate conic: no centre") from exc
    F0 = F + 0.5 * (D * uc + E * vc)
    lam, vec = np.linalg.eigh(np.array([[A, B / 2], [B / 2, C]]))
    if not (lam[0] * lam[1] > 0 and -F0 / lam[0] > 0):
        raise InputError("the fitted conic is not a real ellipse")
    axes = np.sqrt(-F0 / lam)
    k = int(np.argmax(axes))  # major axis: the smaller |eigenvalue|
    a, b = float(axes[k]), float(axes[1 - k])
    alpha = float(np.arctan2(vec[1, k], vec[0, k]))
    if alpha <= -np.pi / 2:
        alpha += np.pi
    elif alpha > np.pi / 2:
        alpha -= np.pi
    return EllipseFit(
        xc=float(uc + mx),
        yc=float(vc + my),
        a=a,
        b=b,
        alpha=alpha,
        conic=_shift_conic((A, B, C, D, E, F), mx, my),
    )


def _shift_conic(c, dx: float, dy: float) -> tuple[float, float, float, float, float, float]:
    """Conic of the curve translated by (dx, dy)."""
    A, B, C, D, E, F = c
    Dr = D - 2 * A * dx - B * dy
    Er = E - 2 * C * dy - B * dx
    Fr = F + A * dx**2 + B * dx * dy + C * dy**2 - D * dx - E * dy
    return (float(A), float(B), float(C), float(Dr), float(Er), float(Fr))


def apparent_stiction(a: float, b: float, alpha: float) -> float:
    """Apparent stiction from an ellipse, thesis eq. 4.11 (Choudhury et al. 2008).

    ``S = 2 m n / sqrt(m^2 sin^2(alpha) + n^2 cos^2(alpha))`` with m, n the semi-
    axes and alpha the major axis' angle from the OP axis: the chord of the
    ellipse through its centre parallel to OP, i.e. the OP travel between the
    two crossings of mean PV (the deadband + stickband the loop traverses).

    Examples
    --------
    >>> apparent_stiction(3.0, 1.0, 0.0)
    6.0
    """
    m, n, al = float(a), float(b), float(alpha)
    if not (m > 0 and n > 0 and np.isfinite(al)):
        raise InputError(
            f"axes must be > 0 and alpha finite, got a={a!r}, b={b!r}, alpha={alpha!r}"
        )
    return float(2 * m * n / np.sqrt(m**2 * np.sin(al) ** 2 + n**2 * np.cos(al) ** 2))


# ----------------------------------------------------------------------------- segment
@dataclass(frozen=True)
class Segment:
    """The most regular window of the filtered OP (thesis 4.5.1 step 3).

    Attributes
    ----------
    start, stop : int
        Sample indices, ``stop`` exclusive.
    r : float
        Regularity Tp / (3 sigma_Tp) in the window.
    period : float
        Mean period Tps in samples.
    """

    start: int
    stop: int
    r: float
    period: float


def _window_stats(z: np.ndarray, n: int, L: int, hop: int) -> tuple[np.ndarray, ...]:
    """Per window [s, s+L): mean, std and count of the periods lying inside it."""
    per = z[2:] - z[:-2]  # crossing i to i+2: one full period
    lo, hi = z[:-2], z[2:]
    starts = np.arange(0, max(1, n - L + 1), hop)
    i0 = np.searchsorted(lo, starts, side="left")
    i1 = np.searchsorted(hi, starts + L, side="left")
    cs = np.concatenate([[0.0], np.cumsum(per)])
    cs2 = np.concatenate([[0.0], np.cumsum(per**2)])
    cnt = np.maximum(i1 - i0, 0)
    s1 = np.where(cnt > 0, cs[np.maximum(i1, i0)] - cs[i0], 0.0)
    s2 = np.where(cnt > 0, cs2[np.maximum(i1, i0)] - cs2[i0], 0.0)
    with np.errstate(invalid="ignore", divide="ignore"):
        mean = s1 / cnt
        var = (s2 - cnt * mean**2) / np.maximum(cnt - 1, 1)
    sd = np.sqrt(np.maximum(var, 0.0))
    return starts, mean, sd, cnt


def most_regular_segment(opf: ArrayLike, *, L0: int = 1000, min_periods: int = 3) -> Segment:
    """Most regular window of a band-passed OP (Choudhury et al. 2008, thesis 4.5.1 step 3).

    Parameters
    ----------
    opf : array_like
        Band-passed (zero-mean) controller output.
    L0 : int
        First window length (thesis: 1000).
    min_periods : int
        Fewest whole periods a window must hold to be scored.

    Returns
    -------
    Segment

    Notes
    -----
    Windows of length L slide by L/8; each window's periods are the intervals
    between alternate zero crossings of ``opf`` inside it, ``r = Tp / (3
    sigma_Tp)`` (eq. 4.10). The best window gives Tps; while ``L > 4 Tps``, L is
    set to ``4 Tps`` and the search repeated (steps b-f). Vectorised with cumulative
    sums over the crossing intervals.

    Examples
    --------
    >>> import numpy as np
    >>> seg = most_regular_segment(np.sin(2 * np.pi * np.arange(3000) / 40))
    >>> seg.stop - seg.start, round(seg.period)
    (160, 40)
    """
    a = np.asarray(opf, dtype=float)
    if a.ndim != 1 or not np.isfinite(a).all():
        raise InputError("opf must be a 1-D finite series")
    n = a.size
    z = zero_crossings(a - a.mean())
    if z.size < 2 * min_periods + 1:
        raise InsufficientData(
            f"opf must hold >= {min_periods} oscillation periods "
            f"({2 * min_periods + 1} zero crossings), got {z.size} crossings"
        )
    L = int(min(L0, n))
    best = None
    for _ in range(20):  # L shrinks geometrically: a few passes
        starts, mean, sd, cnt = _window_stats(z, n, L, max(1, L // 8))
        # a window needs >= min_periods periods; a crossing pair counts twice (up/down)
        ok = cnt >= max(2 * min_periods - 1, 2)
        if not ok.any():
            if best is None:  # the whole record is too short for L0: score it all
                reg = regularity(z, None)
                best = Segment(0, n, float(reg.r), float(reg.period))
            break
        r = np.where(ok, mean / (3.0 * np.maximum(sd, 1e-3)), -np.inf)
        k = int(np.argmax(r))
        best = Segment(int(starts[k]), int(min(n, starts[k] + L)), float(r[k]), float(mean[k]))
        Lnew = int(np.ceil(4.0 * best.period))
        if L > Lnew and Lnew >= 8:
            L = Lnew
        else:
            break
    assert best is not None
    return best


# ----------------------------------------------------------------------------- clustering
def strip_clusters(
    op: ArrayLike, pv: ArrayLike, *, width: float = 0.2, m: float = 2.0, max_iter: int = 100
) -> tuple[np.ndarray, int]:
    """Two fuzzy c-means clusters of the strip along mean PV (thesis 4.5.2).

    Parameters
    ----------
    op, pv : array_like
        Filtered, densely sampled phase-plot points.
    width : float
        Half-width of the strip about mean PV, as a share of PV's amplitude
        (half its range).
    m : float
        Fuzzifier (> 1; 2 is Bezdek's usual choice).
    max_iter : int
        Iteration cap.

    Returns
    -------
    centres : ndarray, shape (2, 2)
        ``[[op1, pv1], [op2, pv2]]`` with op1 <= op2.
    n_strip : int
        Points in the strip.

    Notes
    -----
    Centres start at ``[min(op), mean(pv)]`` and ``[max(op), mean(pv)]`` of the
    strip (thesis); memberships ``u_ik = 1 / sum_j (d_ik / d_jk)^(2/(m-1))``,
    centres the u^m-weighted means, in coordinates scaled by each axis' spread.
    The apparent stiction is ``|op1 - op2|`` (eq. 4.12).
    """
    x = np.asarray(op, dtype=float)
    y = np.asarray(pv, dtype=float)
    if x.ndim != 1 or x.shape != y.shape:
        raise InputError(f"op and pv must be 1-D of equal length, got {x.shape} and {y.shape}")
    if not (m > 1):
        raise InputError(f"fuzzifier m must be > 1, got {m!r}")
    amp = 0.5 * (np.nanmax(y) - np.nanmin(y))
    if not (amp > 0):
        raise InputError("pv is constant: no strip to cluster")
    ym = float(np.nanmean(y))
    sel = np.abs(y - ym) <= width * amp
    if sel.sum() < 4:
        raise InsufficientData(f"strip along mean pv holds {int(sel.sum())} points, need >= 4")
    P = np.column_stack([x[sel], y[sel]])
    scale = np.array([max(np.ptp(x), 1e-300), max(np.ptp(y), 1e-300)])
    Ps = P / scale
    c = np.array([[P[:, 0].min(), ym], [P[:, 0].max(), ym]]) / scale
    # per-axis contiguous columns and preallocated buffers: the same arithmetic as
    # norm(Ps[:, None] - c[None], axis=2) and inv / inv.sum(axis=1), bit for bit, without
    # the (n, 2, 2) temporaries and their strided reductions (a day's strip: about 3x faster)
    xs, ys = np.ascontiguousarray(Ps[:, 0]), np.ascontiguousarray(Ps[:, 1])
    expo = -2.0 / (m - 1.0)
    inv = np.empty((2, xs.size))
    tmp = np.empty(xs.size)
    um = np.empty((xs.size, 2))
    tmp2 = np.empty(xs.size)
    wsum = np.empty(2)
    for _ in range(max_iter):
        for k in range(2):
            dk = inv[k]
            np.subtract(xs, c[k, 0], out=dk)
            np.multiply(dk, dk, out=dk)
            np.subtract(ys, c[k, 1], out=tmp)
            np.multiply(tmp, tmp, out=tmp)
            np.add(dk, tmp, out=dk)
            np.sqrt(dk, out=dk)
            np.add(dk, 1e-12, out=dk)
            np.power(dk, expo, out=dk)
        np.add(inv[0], inv[1], out=tmp)
        for k in range(2):
            np.divide(inv[k], tmp, out=inv[k])
            np.power(inv[k], m, out=inv[k])
            um[:, k] = inv[k]
            # um.sum(axis=0) adds row after row: the same sequential sum as a running total
            # of a contiguous column, at a third of the cost of the strided reduction
            wsum[k] = np.add.accumulate(inv[k], out=tmp2)[-1]
        cn = (um.T @ Ps) / wsum[:, None]
        if np.max(np.abs(cn - c)) < 1e-10:
            c = cn
            break
        c = cn
    c = c * scale
    c = c[np.argsort(c[:, 0])]
    return c, int(sel.sum())


# ----------------------------------------------------------------------------- quantify
@dataclass(frozen=True)
class QuantResult:
    """Outcome of :func:`quantify`.

    Attributes
    ----------
    S_ellipse : float
        Apparent stiction from the ellipse (eq. 4.11), % of OP span; NaN if no fit.
    S_cluster : float
        Apparent stiction from the strip clusters (eq. 4.12); NaN if none.
    S : float
        Combined estimate (see :func:`quantify` Notes).
    rule : str
        How S was formed: "average", "ellipse", "cluster" or "none".
    ellipse : EllipseFit or None
        Fitted ellipse (op, pv plane, filtered data).
    start, stop : int
        Segment used (sample indices of the input, stop exclusive).
    segment_r, segment_period : float
        Its regularity and period (samples).
    band : (float, float)
        Band-pass band used, cycles/sample.
    op_f, pv_f : ndarray
        Filtered op and pv of the segment (for plotting), plus their means
        (the raw levels are restored so the plot sits at the loop's operating point).
    cluster_centres : ndarray
        ``[[op1, pv1], [op2, pv2]]`` (NaN when clustering failed).
    """

    S_ellipse: float
    S_cluster: float
    S: float
    rule: str
    ellipse: EllipseFit | None
    start: int
    stop: int
    segment_r: float
    segment_period: float
    band: tuple[float, float]
    op_f: np.ndarray
    pv_f: np.ndarray
    cluster_centres: np.ndarray


def quantify(
    op: ArrayLike,
    pv: ArrayLike,
    ts: float = 1.0,
    period_samples: float | None = None,
    band: tuple[float, float] | None = None,
    *,
    L0: int = 1000,
    strip_width: float = 0.2,
    upsample: int = 16,
    max_points: int = 16000,
    max_harmonic: float | None = 2.5,
) -> QuantResult:
    """Apparent stiction from PV and OP: filtered ellipse and strip clusters.

    Parameters
    ----------
    op, pv : array_like
        Controller output (% of span) and process variable; NaN gaps interpolated.
    ts : float
        Sampling time in seconds (kept for the interface; the method works in samples).
    period_samples : float, optional
        Oscillation period from :func:`engine.oscillation.detect_oscillation`; it
        makes the default band hold the fundamental.
    band : (float, float), optional
        Band-pass band in cycles/sample (from :func:`engine.bicoherence.bicoherence_test`).
        Default: the thesis rule applied at the fundamental,
        ``[max(0.004, f0 - 0.05), min(0.5, f0 + 0.05)]``. A given band that does
        not hold the fundamental is widened to [0.6, 1.6] x f0.
    L0 : int
        First segment length (thesis: 1000).
    strip_width : float
        Strip half-width about mean PV, share of PV's filtered amplitude.
    upsample : int
        The segment is interpolated (cubic spline of the band-limited signals) to
        this many points per sample before fitting and clustering...
    max_points : int
        ... but to no more points than this: a long segment of a slow cycle
        already holds hundreds of samples a cycle, and interpolating it further
        only costs time (bench/bench_pipeline.py, a 20,000-sample level loop:
        quantification 97 -> 13 ms, peak memory 36 -> 20 MiB; S_ellipse and
        S_cluster unchanged to within 0.03 % on the thesis, ISDB and level-sweep
        loops).
    max_harmonic : float or None
        When the period is known the band's upper edge is capped at this multiple
        of f0 (never below 1.6 f0): the ellipse models the fundamental, and the
        third harmonic of a square-ish cycle, which the thesis band often admits,
        bends the PV-OP curve and biases S (by +8 to +12 % on thesis cases).
        None keeps the band as given.

    Returns
    -------
    QuantResult

    Notes
    -----
    Thesis 4.5.1 steps 2-5 and 4.5.2: band-pass PV and OP (FFT-domain Wiener
    filter), pick the most regular segment of the filtered OP (r = Tp/(3 sigma),
    L shrinking to 4 Tps), fit an ellipse to (opf, pvf) (Fitzgibbon/Halir-Flusser)
    and take ``S_ellipse = 2mn / sqrt(m^2 sin^2 a + n^2 cos^2 a)`` (eq. 4.11); cluster
    the strip along mean PV and take ``S_cluster = |op1 - op2|`` (eq. 4.12).

    Combined rule: ``S = (S_ellipse + S_cluster) / 2`` when both exist (the thesis's
    "Average" column, Tables 4.5, 4.6); otherwise whichever exists.

    What "true S" means: for the Choudhury model S is the OP travel, after a
    reversal, before the valve moves (deadband + stickband). In a limit cycle the
    valve reverses where OP does and PV crosses its mean about where OP has
    travelled through the stuck band, so the OP-axis width of the PV-OP cycle at
    mean PV approximates S: exactly for a fast process, short of S when PV lags
    (the thesis's own estimates err by up to 8 %).

    References
    ----------
    Choudhury, M.A.A.S., Thornhill, N.F., Shah, S.L. (2006). A data-driven model
    for valve stiction. / Choudhury, Shah, Thornhill (2008). Diagnosis of Process
    Nonlinearities and Valve Stiction. Springer. Fitzgibbon, Pilu, Fisher (1999).
    Direct least squares fitting of ellipses. IEEE PAMI 21, 476-480. Halir, Flusser
    (1998). Numerically stable direct least squares fitting of ellipses.
    """
    if not (np.isfinite(ts) and ts > 0):
        raise InputError(f"ts must be a positive number of seconds, got {ts!r}")
    x = np.asarray(op, dtype=float) if not isinstance(op, np.ndarray) else op
    y = np.asarray(pv, dtype=float) if not isinstance(pv, np.ndarray) else pv
    if np.ndim(x) != 1 or np.ndim(y) != 1 or np.size(x) != np.size(y):
        raise InputError(
            f"op and pv must be 1-D of the same length, got shapes {np.shape(x)} and {np.shape(y)}"
        )
    xf, vx = prepare_series(x, "op", min_samples=64, detrend=True)
    yf, vy = prepare_series(y, "pv", min_samples=64, detrend=True)
    xmean = float(np.nanmean(np.where(vx, np.asarray(x, float), np.nan)))
    ymean = float(np.nanmean(np.where(vy, np.asarray(y, float), np.nan)))
    f0 = None
    if period_samples is not None:
        if not (np.isfinite(period_samples) and 2.0 <= period_samples <= xf.size / 2):
            raise InputError(
                f"period_samples must be in [2, n/2 = {xf.size / 2:g}], got {period_samples!r}"
            )
        f0 = 1.0 / float(period_samples)
    if band is None:
        if f0 is None:
            raise InputError("quantify needs period_samples or band (the filter band)")
        band = filter_band(f0, f0, f0)
    else:
        lo, hi = float(band[0]), float(band[1])
        if not (0.0 <= lo < hi <= 0.5):
            raise InputError(f"band must satisfy 0 <= lo < hi <= 0.5 cycles/sample, got {band!r}")
        if f0 is not None and not (lo <= f0 <= hi):
            band = (min(lo, 0.6 * f0), min(0.5, max(hi, 1.6 * f0)))
        else:
            band = (lo, hi)
    if f0 is not None and max_harmonic is not None:
        cap = min(0.5, max(float(max_harmonic), 1.6) * f0)
        if band[1] > cap:
            band = (min(band[0], 0.6 * f0), cap)
    opf = bandpass(xf, band)
    pvf = bandpass(yf, band)
    seg = most_regular_segment(opf, L0=L0)
    s0, s1 = seg.start, seg.stop
    t = np.arange(s0, s1, dtype=float)
    k = max(1, min(int(upsample), int(max_points) // max(s1 - s0, 1)))
    tt = np.linspace(s0, s1 - 1, max(8, (s1 - s0 - 1) * k + 1))
    from scipy.interpolate import CubicSpline
    ox = CubicSpline(t, opf[s0:s1])(tt)
    py = CubicSpline(t, pvf[s0:s1])(tt)
    nan = float("nan")
    ell: EllipseFit | None = None
    S_e = nan
    try:
        ell = fit_ellipse(ox, py)
        S_e = apparent_stiction(ell.a, ell.b, ell.alpha)
    except InputError:
        ell = None
    centres = np.full((2, 2), nan)
    S_c = nan
    try:
        centres, _ = strip_clusters(ox, py, width=strip_width)
        S_c = float(abs(centres[1, 0] - centres[0, 0]))
    except InputError:
        pass
    if np.isfinite(S_e) and np.isfinite(S_c):
        S, rule = 0.5 * (S_e + S_c), "average"
    elif np.isfinite(S_e):
        S, rule = S_e, "ellipse"
    elif np.isfinite(S_c):
        S, rule = S_c, "cluster"
    else:
        S, rule = nan, "none"
    if ell is not None:
        ell = EllipseFit(
            xc=ell.xc + xmean,
            yc=ell.yc + ymean,
            a=ell.a,
            b=ell.b,
            alpha=ell.alpha,
            conic=_shift_conic(ell.conic, xmean, ymean),
        )
    return QuantResult(
        S_ellipse=float(S_e),
        S_cluster=float(S_c),
        S=float(S),
        rule=rule,
        ellipse=ell,
        start=int(s0),
        stop=int(s1),
        segment_r=float(seg.r),
        segment_period=float(seg.period),
        band=(float(band[0]), float(band[1])),
        op_f=opf[s0:s1] + xmean,
        pv_f=pvf[s0:s1] + ymean,
        cluster_centres=centres + np.array([xmean, ymean]),
    )


# ----------------------------------------------------------------------------- reversal travel
def reversal_travel(op: ArrayLike, pv: ArrayLike, period_samples: float, *, max_harmonic: float = 6.0,
                    min_half_cycles: int = 4) -> float:
    """Apparent stiction as the OP travel from OP's reversal to PV's, the
    median over the cycle's half cycles (thesis 3.4.2: the valve sticks at
    OP's reversal and slips after OP has travelled S; PV turns once it has).

    For each half cycle of PV (between two crossings of its mean, with
    hysteresis), PV's reversal is its extreme in the low-passed PV (band
    ``[0.3, max_harmonic] x f0``, which keeps the cycle's corners); the OP
    travel is the low-passed OP's distance there from its last turn (its
    extreme, in the period before, opposite to the way it moves).

    Why not the ellipse's width at mean PV (eq. 4.11): the chord at mean PV is
    S only when PV crosses its mean as the valve slips. With a lag PV keeps
    moving after the slip and crosses its mean later, when OP has turned back:
    the fundamental's chord reads S short (median -47 % on the development
    loops without MV, bench/dev_quant.py), while PV's reversal, which follows
    the slip by the process's response only, reads it within 15 % on first-
    order loops and high by the OP travel during that response on lagging and
    integrating ones.

    Returns NaN where fewer than ``min_half_cycles`` half cycles are seen.

    """
    x = np.asarray(op, dtype=float)
    y = np.asarray(pv, dtype=float)
    if np.ndim(x) != 1 or x.shape != y.shape:
        raise InputError(f"op and pv must be 1-D of the same length, got shapes {np.shape(x)} and {np.shape(y)}")
    T = float(period_samples)
    if not (np.isfinite(T) and T >= 4.0):
        raise InputError(f"period_samples must be a finite number >= 4, got {period_samples!r}")
    if x.size < max(64, 2 * T):
        return float("nan")
    xf, _ = prepare_series(x, "op", min_samples=64, detrend=True)
    yf, _ = prepare_series(y, "pv", min_samples=64, detrend=True)
    # A slow cycle needs no more than ~32 samples a period for its corners
    # (6 f0 then sits at <= 0.19 cycles/sample, where a block mean keeps 94 %
    # of it): block means cut the FFTs' length by q.
    q = max(1, int(T // 32))
    if q > 1:
        m = xf.size // q * q
        xf = xf[:m].reshape(-1, q).mean(axis=1)
        yf = yf[:m].reshape(-1, q).mean(axis=1)
        T /= q
    f0 = 1.0 / T
    band = (0.3 * f0, min(0.5, max_harmonic * f0))
    xl = bandpass(xf, band)
    yl = bandpass(yf, band)
    # PV's half cycles: its sign changes between samples beyond half its std
    # (the hysteresis keeps noise at a crossing from splitting a half cycle)
    far = np.flatnonzero(np.abs(yl) > 0.5 * np.std(yl))
    sg = yl[far] > 0
    z = far[1:][sg[1:] != sg[:-1]]
    if z.size < min_half_cycles + 1:
        return float("nan")
    # PV's reversal in each half cycle: the first sample where |PV| reaches
    # the half cycle's maximum (segment maxima by reduceat, no per-sample loop)
    ay = np.abs(yl)
    seg_max = np.maximum.reduceat(ay, z)[:-1]
    seg_id = np.repeat(np.arange(z.size - 1), np.diff(z))
    idx = np.arange(z[0], z[-1])
    hit = idx[ay[z[0]:z[-1]] >= seg_max[seg_id]]
    tp = hit[np.r_[True, np.diff(seg_id[hit - z[0]]) > 0]]
    # OP's travel from its last turn: OP rising at PV's turn turned at its
    # lowest point of the period before (falling: its highest). A full
    # period's window holds that turn however far PV lags (a half period
    # misses it on a fast cycle whose dead time is a large share of it).
    h = max(2, int(round(T)))
    # the window [i - h + 1, i] ends at the sample; near the start it is cut
    # short (mode "nearest" repeats the first sample)
    end = h // 2 - h + 1
    hi = maximum_filter1d(xl, h, origin=end, mode="nearest")
    lo = minimum_filter1d(xl, h, origin=end, mode="nearest")
    k = max(1, int(round(T / 16)))
    tp = tp[tp >= k]
    if tp.size < min_half_cycles:
        return float("nan")
    rising = xl[tp] > xl[tp - k]
    travel = np.where(rising, xl[tp] - lo[tp], hi[tp] - xl[tp])
    return float(np.median(travel))
