"""Output-error least squares of a low-order linear part, its simulation and its process.

The linear part of a Hammerstein model (thesis chapter 2, Fig. 2.1) driven by
a known input (a simulated valve position): ``y[t] ~ sum_i sum_j b_ij
F_a(V_i)[t-d-j] + Z[:, t] . g + c`` with F_a the unit-gain first-order lag of
pole a (FOPDT) or a running sum (an integrating process). For a given pole
and dead time the simulated output is linear in the taps, loads and bias, so
they are exact output-error (simulation) least-squares estimates; the pole
and the delay are searched (Jelali 2008's separable least squares). The
Hammerstein (S, J) search of engine.identify and the model check
(engine.model_check) both build on this module.

Public
------
LinearFit        -- one fit of the linear part (pole, delay, taps, RSS)
fit_linear       -- the output-error fit on a sample span, pole and delay searched
simulate_linear  -- a fit's simulated output over the whole record
lowpass_bank     -- unit-gain first-order lags of a bank of poles (compiled)
batch_gain_rss   -- RSS of the gain-and-bias fit of many candidate inputs (compiled)
tau_grid         -- the poles of log-spaced time constants
search_grids     -- the default largest dead time and longest time constant of a record
LinearFitConfig  -- the search's settings, each with its reason
decimation_factor -- how many samples to merge, as far as the cycle's period allows
FittedProcess    -- a fit as a sampled process at the loop's own sampling time
fit_process      -- LinearFit on a decimated grid -> FittedProcess
simulate_process -- ``z^-delay num / den`` applied to an input, started at steady state

References
----------
Jelali, M. (2008). Estimation of valve stiction in control loops using separable
least-squares and global search algorithms. J. Process Control 18, 632-642.
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np

from engine import _jit  # noqa: F401 - numba's cache loads made light before any kernel runs
from engine.errors import InputError
from engine.simulate import DiscreteProcess

__all__ = [
    "FittedProcess",
    "LINEAR_FIT",
    "LinearFit",
    "LinearFitConfig",
    "batch_gain_rss",
    "decimation_factor",
    "fit_and_simulate",
    "fit_linear",
    "fit_process",
    "lowpass_bank",
    "search_grids",
    "simulate_linear",
    "simulate_process",
    "tau_grid",
]

#: ``opp`` that never keeps opposite-sign numerator taps (the model check's
#: baseline stays a FOPDT with one-sign taps).
NO_OPPOSITE_TAPS = 1e300

#: Shortest time constant of :func:`tau_grid`, samples: a lag of 0.3 sample
#: has a pole of 0.04, already indistinguishable from a pure gain.
TAU_MIN_SAMPLES = 0.3


@dataclass(frozen=True)
class LinearFitConfig:
    """Search settings of :func:`fit_linear` and the grids of :func:`search_grids`.

    None of these was tuned: each is kept from the first implementation
    (identify 7070222, model_check 613679e / 70dd0a9), where the figures of
    bench_isdb and bench_model_check were measured with them.

    Attributes
    ----------
    coarse_above, coarse_delays : int
        With more than ``coarse_above`` (12) delays, ``coarse_delays`` (10)
        log-spaced ones are tried first, then every delay near the best: the
        cost is smooth in the delay at that scale, and long delay grids of
        slow loops cost a fit each.
    near_delay_min, near_delay_divisor : int
        "Near" is within ``max(near_delay_min, d // near_delay_divisor)``
        (2, 4) of the coarse best d: the coarse grid's spacing at d.
    near_poles : int
        Poles either side of the coarse best one refitted with the near
        delays, and the bracket of Brent's search (1: the grid neighbours).
    brent_xatol : float
        Brent's tolerance on log(tau) (0.02: 2 % of the time constant, far
        below what a noisy record resolves).
    delay_period_divisor, delay_min, delay_max, delay_without_period : float, int, int, int
        Default largest dead time searched: a third of the dominant period
        (3.0), clipped to 3..40 samples; 20 where no period is found. A dead
        time longer than a third of the cycle would leave no room for the
        valve's own lag in a limit cycle.
    tau_record_divisor, tau_periods : float
        Longest time constant of the pole grid: a fifth of the record (5.0:
        five time constants must fit in it to tell a lag from a drift) and at
        most five periods (5.0) of the cycle.
    n_poles : int
        Poles of the grid (10, log-spaced from TAU_MIN_SAMPLES): Brent refines
        between neighbours.
    delay_record_divisor : int
        No dead time longer than a tenth of the fitted samples (10): the fit
        must see many valve moves and their responses.
    """

    coarse_above: int = 12
    coarse_delays: int = 10
    near_delay_min: int = 2
    near_delay_divisor: int = 4
    near_poles: int = 1
    brent_xatol: float = 0.02
    delay_period_divisor: float = 3.0
    delay_min: int = 3
    delay_max: int = 40
    delay_without_period: int = 20
    tau_record_divisor: float = 5.0
    tau_periods: float = 5.0
    n_poles: int = 10
    delay_record_divisor: int = 10


#: The settings every caller uses.
LINEAR_FIT = LinearFitConfig()


@numba.njit(cache=True)
def _lowpass_four(a0, a1, a2, a3, x0, x1, x2, x3, o0, o1, o2, o3):
    """Four first-order recursions side by side (pole a_i on input x_i into o_i): four
    independent recursions per sample keep the FPU busy where one waits on its own
    previous output; each filter's arithmetic is that of :func:`_lowpass_one`."""
    b0, b1, b2, b3 = 1.0 - a0, 1.0 - a1, 1.0 - a2, 1.0 - a3
    y0, y1, y2, y3 = x0[0], x1[0], x2[0], x3[0]
    for t in range(x0.shape[0]):
        y0 = a0 * y0 + b0 * x0[t]
        y1 = a1 * y1 + b1 * x1[t]
        y2 = a2 * y2 + b2 * x2[t]
        y3 = a3 * y3 + b3 * x3[t]
        o0[t] = y0
        o1[t] = y1
        o2[t] = y2
        o3[t] = y3


@numba.njit(cache=True)
def _lowpass_one(a, x, o):
    """``o[t] = a o[t-1] + (1 - a) x[t]``, started at steady state on x[0]."""
    b = 1.0 - a
    y = x[0]
    for t in range(x.shape[0]):
        y = a * y + b * x[t]
        o[t] = y


@numba.njit(cache=True)
def lowpass_bank(X, a):
    """Unit-gain first-order filters ``y[t] = a y[t-1] + (1 - a) x[t]``.

    X is (k, n); a is (p,); returns (p, k, n), each filter started at steady
    state on its first input so no start-up transient enters the fit.
    """
    p = a.shape[0]
    k, n = X.shape
    out = np.empty((p, k, n))
    if k < 4 and p >= 4:
        # fewer candidates than four (a single valve path on a pole grid): four poles
        # side by side instead
        for i in range(k):
            x = X[i]
            ia = 0
            while ia + 4 <= p:
                _lowpass_four(a[ia], a[ia + 1], a[ia + 2], a[ia + 3], x, x, x, x,
                              out[ia, i], out[ia + 1, i], out[ia + 2, i], out[ia + 3, i])
                ia += 4
            while ia < p:
                _lowpass_one(a[ia], x, out[ia, i])
                ia += 1
        return out
    for ia in range(p):
        aa = a[ia]
        # four candidates side by side on one pole
        i = 0
        while i + 4 <= k:
            _lowpass_four(aa, aa, aa, aa, X[i], X[i + 1], X[i + 2], X[i + 3],
                          out[ia, i], out[ia, i + 1], out[ia, i + 2], out[ia, i + 3])
            i += 4
        while i < k:
            _lowpass_one(aa, X[i], out[ia, i])
            i += 1
    return out


@numba.njit(cache=True)
def _regressors(F, Z, t, d, nb, r):
    """Row t of the regression of :func:`_gram` into r: nb taps of each column
    of F at lags ``d .. d + nb - 1`` (clamped at the first sample), then Z's column t."""
    c = 0
    for i in range(F.shape[0]):
        for j in range(nb):
            tt = t - d - j
            if tt < 0:
                tt = 0
            r[c] = F[i, tt]
            c += 1
    for i in range(Z.shape[0]):
        r[c] = Z[i, t]
        c += 1


@numba.njit(cache=True)
def _gram(F, Z, y, d, nb, lo, hi, stride=1):
    """Normal equations of ``y[t] ~ sum_j F[:, t-d-j] + Z[:, t] + 1`` on [lo, hi).

    F (m, n) filtered valve columns (each enters with nb taps), Z (p, n)
    regressors that bypass the process (loads), a constant last.
    """
    m = F.shape[0]
    p = Z.shape[0]
    q = m * nb + p + 1
    G = np.zeros((q, q))
    b = np.zeros(q)
    if m == 1 and p == 0 and nb <= 2:
        yy = _gram_one(F[0], y, d, nb, lo, hi, stride, G, b)
        return G, b, yy
    r = np.empty(q)
    r[q - 1] = 1.0
    yy = 0.0
    one = m == 1
    u0 = F[0]
    for t in range(lo, hi, stride):
        if one:
            # the row of _regressors for one valve column, written in place (faster)
            for j in range(nb):
                tt = t - d - j
                r[j] = u0[tt if tt >= 0 else 0]
            for i in range(p):
                r[nb + i] = Z[i, t]
        else:
            _regressors(F, Z, t, d, nb, r)
        yt = y[t]
        if yt != yt:  # NaN: a gap in PV carries no information
            continue
        for u in range(q):
            ru = r[u]
            b[u] += ru * yt
            for v in range(u, q):
                G[u, v] += ru * r[v]
        yy += yt * yt
    for u in range(q):
        for v in range(u):
            G[u, v] = G[v, u]
    return G, b, yy


@numba.njit(cache=True)
def _design_apply(F, Z, coef, d, nb):
    """Evaluate ``sum coef * regressors`` over the whole record (see _gram)."""
    q = F.shape[0] * nb + Z.shape[0]
    n = F.shape[1]
    out = np.empty(n)
    if F.shape[0] == 1:
        # one valve column (every caller but a multi-input fit): the same sums in the same
        # order, read straight from F and Z (no row buffer), about twice as fast
        u = F[0]
        p = Z.shape[0]
        for t in range(n):
            acc = 0.0
            for j in range(nb):
                tt = t - d - j
                acc += coef[j] * u[tt if tt >= 0 else 0]
            for i in range(p):
                acc += coef[nb + i] * Z[i, t]
            out[t] = acc + coef[q]
        return out
    r = np.empty(q)
    for t in range(n):
        _regressors(F, Z, t, d, nb, r)
        acc = 0.0
        for c in range(q):
            acc += coef[c] * r[c]
        out[t] = acc + coef[q]
    return out


@numba.njit(cache=True)
def _small_solve(A, x):
    """Solve A z = x for a small symmetric positive system (Cholesky), in place."""
    q = A.shape[0]
    for j in range(q):
        s = A[j, j]
        for k in range(j):
            s -= A[j, k] * A[j, k]
        s = np.sqrt(s) if s > 0.0 else 1e-150
        A[j, j] = s
        for i in range(j + 1, q):
            t = A[i, j]
            for k in range(j):
                t -= A[i, k] * A[j, k]
            A[i, j] = t / s
    for i in range(q):
        t = x[i]
        for k in range(i):
            t -= A[i, k] * x[k]
        x[i] = t / A[i, i]
    for i in range(q - 1, -1, -1):
        t = x[i]
        for k in range(i + 1, q):
            t -= A[k, i] * x[k]
        x[i] = t / A[i, i]
    return x


@numba.njit(cache=True)
def _gram_one(u, y, d, nb, lo, hi, stride, G, b):
    """:func:`_gram` for one valve column of one or two taps and no loads, in place.

    The sums are kept in scalars, which the compiler holds in registers (the
    general loop is three times slower); returns sum y^2.
    """
    s00 = 0.0
    s01 = 0.0
    s11 = 0.0
    s0 = 0.0
    s1 = 0.0
    m = 0.0
    sy0 = 0.0
    sy1 = 0.0
    sy = 0.0
    syy = 0.0
    for t in range(lo, hi, stride):
        yt = y[t]
        if yt != yt:  # NaN: a gap in PV carries no information
            continue
        t0 = t - d
        u0 = u[t0 if t0 >= 0 else 0]
        s00 += u0 * u0
        s0 += u0
        sy0 += u0 * yt
        if nb == 2:
            t1 = t0 - 1
            u1 = u[t1 if t1 >= 0 else 0]
            s01 += u0 * u1
            s11 += u1 * u1
            s1 += u1
            sy1 += u1 * yt
        m += 1.0
        sy += yt
        syy += yt * yt
    c = nb  # the constant's column, after the taps
    G[0, 0] = s00
    G[0, c] = G[c, 0] = s0
    G[c, c] = m
    b[0] = sy0
    b[c] = sy
    if nb == 2:
        G[0, 1] = G[1, 0] = s01
        G[1, 1] = s11
        G[1, 2] = G[2, 1] = s1
        b[1] = sy1
    return syy


@numba.njit(cache=True)
def batch_gain_rss(U, y, d, nb, lo, hi, stride=1, opp=NO_OPPOSITE_TAPS):
    """For each row of U (k, n): least squares ``y[t] ~ sum_j b_j U[t-d-j] + c`` on [lo, hi).

    Returns the RSS of each candidate (k,): the separable step of the global
    search, one compiled pass across candidates.
    """
    k = U.shape[0]
    q = nb + 1
    rss = np.empty(k)
    G = np.empty((q, q))
    b = np.empty(q)
    Z = np.empty((0, U.shape[1]))
    for i in range(k):
        if nb <= 2:
            syy = _gram_one(U[i], y, d, nb, lo, hi, stride, G, b)
        else:
            G, b, syy = _gram(U[i:i + 1], Z, y, d, nb, lo, hi, stride)
        # same-sign numerator taps, as in every fit of the linear part
        _, acc = _same_sign_solve(G, b, syy, 1, nb, opp)
        rss[i] = acc
    return rss



def decimation_factor(n: int, period_samples: float, *, max_samples: int,
                      min_period_samples: float) -> int:
    """How many samples to merge so the record has <= max_samples samples.

    Never so many that the dominant oscillation keeps fewer than
    ``min_period_samples`` samples per period: decimation is only taken
    where the period allows it.
    """
    if n <= max_samples:
        return 1
    want = int(np.ceil(n / max_samples))
    if np.isfinite(period_samples):
        allow = int(period_samples // min_period_samples)
    else:
        allow = 1
    return max(1, min(want, allow))


def tau_grid(tau_max_samples: float, n_grid: int) -> np.ndarray:
    """Poles a = exp(-1/tau) for tau log-spaced in [TAU_MIN_SAMPLES, tau_max] samples."""
    tau = np.geomspace(TAU_MIN_SAMPLES, max(tau_max_samples, 1.0), n_grid)
    return np.exp(-1.0 / tau)


def search_grids(n: int, period_samples: float,
                 config: LinearFitConfig = LINEAR_FIT) -> tuple[int, float]:
    """The default largest dead time and the longest time constant searched, samples.

    For a record of n samples with dominant period ``period_samples`` (NaN:
    none): see :class:`LinearFitConfig`; the pole grid is
    ``tau_grid(tau_max, config.n_poles)``.
    """
    c = config
    per = period_samples
    max_delay = int(np.clip(per / c.delay_period_divisor if np.isfinite(per) else c.delay_without_period,
                            c.delay_min, c.delay_max))
    tau_max = min(n / c.tau_record_divisor,
                  c.tau_periods * per if np.isfinite(per) else n / c.tau_record_divisor)
    return max_delay, tau_max


@dataclass(frozen=True)
class LinearFit:
    """Output-error fit of the linear part (see :func:`fit_linear`).

    Attributes
    ----------
    a : float
        Pole of the unit-gain lag (1 for an integrating fit).
    d : int
        Dead time, samples of the fitted grid.
    nb : int
        Numerator taps per input column.
    coef : ndarray
        Taps (nb per input column), load coefficients, then the bias.
    rss, n_used : float, int
        Residual sum of squares and the samples it is over.
    integrating : bool
        A running sum in place of the lag.
    start : int
        Sample the running sum of an integrating fit starts at.
    """

    a: float
    d: int
    nb: int
    coef: np.ndarray
    rss: float
    n_used: int
    integrating: bool
    start: int = 0


def fit_linear(V: np.ndarray, y: np.ndarray, lo: int, hi: int, *,
               Z: np.ndarray | None = None, delays: np.ndarray, poles: np.ndarray,
               nb: int = 1, integrating: bool = False, refine: bool = True,
               stride: int = 1, opp: float = NO_OPPOSITE_TAPS,
               config: LinearFitConfig = LINEAR_FIT) -> LinearFit:
    """Output-error least-squares fit of the linear part on samples [lo, hi).

    ``pv[t] ~ sum_i sum_j b_ij F_a(V_i)[t-d-j] + Z[:, t] . g + c`` with F_a the
    unit-gain first-order lag (FOPDT; ``integrating``: a running sum, plus a
    ramp column for the input offset). ``stride`` > 1 uses every stride-th row
    of the fit span in the normal equations (the model is still simulated at
    every sample): on long records the rows are highly redundant. a and d are searched on the grids (then
    a by Brent's method), the b, g, c by linear least squares: for a given pole
    and delay the simulated PV is linear in them, so the fit is an exact
    output-error (simulation) fit, not an equation-error one.
    """
    return _fit_linear(V, y, lo, hi, Z=Z, delays=delays, poles=poles, nb=nb, integrating=integrating,
                       refine=refine, stride=stride, opp=opp, config=config)[0]


def fit_and_simulate(V: np.ndarray, y: np.ndarray, lo: int, hi: int, *,
                     Z: np.ndarray | None = None, delays: np.ndarray, poles: np.ndarray,
                     nb: int = 1, integrating: bool = False, refine: bool = True,
                     stride: int = 1, opp: float = NO_OPPOSITE_TAPS,
                     config: LinearFitConfig = LINEAR_FIT) -> tuple[LinearFit, np.ndarray]:
    """:func:`fit_linear` then :func:`simulate_linear` on the same V and Z, in one pass.

    The fit has already filtered V with the pole it chose (the lag F_a, or the
    running sum of an integrating fit): the simulation reuses that filtered V
    instead of running the recursion again (the same numbers: the filter is the
    same kernel on the same input). A model check's candidate fit is one
    filter less (about a third of a day-long candidate's cost).
    """
    fit, F, Zf = _fit_linear(V, y, lo, hi, Z=Z, delays=delays, poles=poles, nb=nb, integrating=integrating,
                             refine=refine, stride=stride, opp=opp, config=config)
    return fit, _design_apply(np.ascontiguousarray(F), np.ascontiguousarray(Zf), fit.coef, fit.d, fit.nb)


def _filtered(F: np.ndarray, poles: np.ndarray, best: LinearFit | None) -> np.ndarray:
    """The rows of the filter bank ``F`` (p, k, n) for the grid pole ``best.a`` (k, n)."""
    if best is None:  # no delay to try: the fit itself is None, as before
        return F[0]
    return F[int(np.flatnonzero(poles == best.a)[0])]


def _fit_linear(V: np.ndarray, y: np.ndarray, lo: int, hi: int, *,
                Z: np.ndarray | None, delays: np.ndarray, poles: np.ndarray,
                nb: int, integrating: bool, refine: bool, stride: int, opp: float,
                config: LinearFitConfig) -> tuple[LinearFit, np.ndarray, np.ndarray]:
    """:func:`fit_linear` with V filtered at the chosen pole (k, n) and the Z it was fitted with."""
    V = np.atleast_2d(V)
    n = V.shape[1]
    if Z is None:
        Z = np.zeros((0, n))
    if integrating:
        ramp = np.arange(n, dtype=float) / n
        Zi = np.vstack([Z, ramp[None, :]])
        F = _running_sum(V, lo)[None]
        fit = _best_over(F, np.array([1.0]), Zi, y, lo, hi, delays, nb, True, stride, opp)
        return LinearFit(fit.a, fit.d, fit.nb, fit.coef, fit.rss, fit.n_used, True, lo), F[0], Zi
    c = config
    F = lowpass_bank(np.ascontiguousarray(V), poles)
    if delays.size > c.coarse_above:
        # coarse delays first, then every delay near the best
        coarse = np.unique(np.round(np.geomspace(delays[0], delays[-1], c.coarse_delays)).astype(int))
        b0 = _best_over(F, poles, Z, y, lo, hi, coarse, nb, False, stride, opp)
        near = delays[np.abs(delays - b0.d) <= max(c.near_delay_min, b0.d // c.near_delay_divisor)]
        ia = int(np.argmin(np.abs(poles - b0.a)))
        sel = np.arange(max(ia - c.near_poles, 0), min(ia + c.near_poles + 1, poles.size))
        best = _best_over(F[sel], poles[sel], Z, y, lo, hi, near, nb, False, stride, opp)
        if b0.rss < best.rss:
            best = b0
    else:
        best = _best_over(F, poles, Z, y, lo, hi, delays, nb, False, stride, opp)
    if not refine or poles.size < 2:
        return best, _filtered(F, poles, best), Z
    # Brent on log-tau between the grid neighbours of the best pole
    ia = int(np.argmin(np.abs(poles - best.a)))
    ltau = -1.0 / np.log(np.clip(poles, 1e-12, 1 - 1e-12))
    lo_t = np.log(ltau[max(ia - c.near_poles, 0)])
    hi_t = np.log(ltau[min(ia + c.near_poles, poles.size - 1)])
    if hi_t - lo_t < 1e-6:
        return best, _filtered(F, poles, best), Z

    def cost(lt: float) -> float:
        a = np.exp(-1.0 / np.exp(lt))
        Fa = lowpass_bank(np.ascontiguousarray(V), np.array([a]))
        return _solve(Fa[0], Z, y, best.d, nb, lo, hi, stride, opp)[1]

    from scipy import optimize
    res = optimize.minimize_scalar(cost, bounds=(lo_t, hi_t), method="bounded",
                                   options={"xatol": c.brent_xatol})
    if res.fun < best.rss:
        a = float(np.exp(-1.0 / np.exp(res.x)))
        Fa = lowpass_bank(np.ascontiguousarray(V), np.array([a]))
        coef, rss, m = _solve(Fa[0], Z, y, best.d, nb, lo, hi, stride, opp)
        return LinearFit(a, best.d, nb, coef, rss, m, False), Fa[0], Z
    return best, _filtered(F, poles, best), Z


@numba.njit(cache=True)
def _subset_solve(G, b, yy, keep):
    """Least squares on the columns with ``keep[u]`` true (the others fixed at 0).

    The normal equations are equilibrated (columns differ by orders of
    magnitude: a running sum against a constant) and solved by Cholesky with
    a tiny ridge that only guards exact collinearity. Returns the full-length
    coefficient vector and the RSS.
    """
    q = G.shape[0]
    idx = np.empty(q, dtype=np.int64)
    m = 0
    for u in range(q):
        if keep[u]:
            idx[m] = u
            m += 1
    D = np.empty(m)
    for u in range(m):
        g = G[idx[u], idx[u]]
        D[u] = np.sqrt(g) if g > 1e-300 else 1e-150
    A = np.empty((m, m))
    x = np.empty(m)
    for u in range(m):
        x[u] = b[idx[u]] / D[u]
        for v in range(m):
            A[u, v] = G[idx[u], idx[v]] / (D[u] * D[v])
        A[u, u] += 1e-10
    z = _small_solve(A, x)
    coef = np.zeros(q)
    rss = yy
    for u in range(m):
        coef[idx[u]] = z[u] / D[u]
        rss -= coef[idx[u]] * b[idx[u]]
    if rss < 0.0:
        rss = 0.0
    return coef, rss


@numba.njit(cache=True)
def _same_sign_solve(G, b, yy, m, nb, opp=NO_OPPOSITE_TAPS):
    """Least squares with the numerator taps of each valve column of one sign.

    The taps ``b_0 .. b_{nb-1}`` of a valve column exist to spread a
    fractional dead time over neighbouring samples (the zero-order hold of a
    delay between two samples), so they must share a sign: two taps of
    opposite sign make a differentiator whose steady-state gain nearly
    cancels, which fits a closed-loop record in-sample and predicts nonsense.
    ``opp`` admits opposite-sign taps that form a lead instead: the first tap
    the largest and of the gain's sign, ``|sum b| >= opp * max |b|``
    (default: never).
    The constrained optimum over the union of the two sign quadrants is the
    unconstrained one where it is feasible, else one with a tap at zero
    (convex quadratic on each quadrant), so for ``nb = 2`` it is the better of
    the two one-tap fits (delay d or d + 1); ``nb > 2`` drops the
    opposite-sign taps of the smaller total magnitude and refits.
    """
    q = G.shape[0]
    keep = np.ones(q, dtype=np.bool_)
    coef, rss = _subset_solve(G, b, yy, keep)
    if nb < 2:
        return coef, rss
    for i in range(m):
        c0 = i * nb
        pos = 0.0
        neg = 0.0
        for j in range(nb):
            if coef[c0 + j] > 0.0:
                pos += coef[c0 + j]
            else:
                neg -= coef[c0 + j]
        if pos == 0.0 or neg == 0.0:
            continue
        big = 0.0
        for j in range(nb):
            big = max(big, abs(coef[c0 + j]))
        if abs(pos - neg) >= opp * big and abs(coef[c0]) == big and (coef[c0] > 0.0) == (pos > neg):
            # a lead (the thesis process (1.45z - 1)/(z^4 - 0.8z^3) has taps
            # 1.45 and -1): the first tap is the largest and carries the
            # gain's sign (a minimum-phase zero), and the steady-state gain
            # stays well away from 0. An inverse response (first tap against
            # the gain) is what a near-cancelling fit of noise looks like.
            continue
        if nb == 2:
            best_c = coef
            best_r = np.inf
            for drop in range(2):
                k2 = keep.copy()
                k2[c0 + drop] = False
                c2, r2 = _subset_solve(G, b, yy, k2)
                if r2 < best_r:
                    best_c, best_r = c2, r2
            coef, rss = best_c, best_r
            for j in range(nb):
                keep[c0 + j] = coef[c0 + j] != 0.0
        else:
            for j in range(nb):
                if (coef[c0 + j] > 0.0) == (pos < neg):
                    keep[c0 + j] = False
            coef, rss = _subset_solve(G, b, yy, keep)
    return coef, rss


@numba.njit(cache=True)
def _gram_solve(F, Z, y, d, nb, lo, hi, stride=1, opp=NO_OPPOSITE_TAPS):
    """Least squares of :func:`_gram`'s regression: coefficients, RSS, samples used.

    The numerator taps of each valve column are kept of one sign
    (:func:`_same_sign_solve`).
    """
    G, b, yy = _gram(F, Z, y, d, nb, lo, hi, stride)
    coef, rss = _same_sign_solve(G, b, yy, F.shape[0], nb, opp)
    return coef, rss, G[G.shape[0] - 1, G.shape[0] - 1]


def _solve(F, Z, y, d, nb, lo, hi, stride=1, opp=NO_OPPOSITE_TAPS):
    coef, rss, m = _gram_solve(F, Z, y, int(d), int(nb), int(lo), int(hi), int(stride), float(opp))
    # RSS and count refer to the rows used; scale to the whole span
    return coef, float(rss) * stride, int(m) * stride


def _best_over(F, poles, Z, y, lo, hi, delays, nb, integrating, stride=1, opp=NO_OPPOSITE_TAPS):
    best = None
    for ia in range(F.shape[0]):
        for d in delays:
            coef, rss, m = _solve(F[ia], Z, y, int(d), nb, lo, hi, stride, opp)
            if best is None or rss < best.rss:
                best = LinearFit(float(poles[ia]), int(d), nb, coef, rss, m, integrating)
    return best


def _running_sum(V: np.ndarray, start: int) -> np.ndarray:
    """Integral of the valve position from sample ``start`` on (0 before it).

    Starting the integral where the fit starts keeps whatever the model got
    wrong before (the valve's unknown initial state) out of every later sample:
    the constant of integration is the fit's bias.
    """
    F = np.zeros_like(V, dtype=float)
    F[:, start:] = np.cumsum(V[:, start:] - V[:, start:start + 1], axis=1)
    return F


def simulate_linear(fit: LinearFit, V: np.ndarray, Z: np.ndarray | None = None) -> np.ndarray:
    """The fitted linear part's simulated PV over the whole record."""
    V = np.atleast_2d(V)
    n = V.shape[1]
    if Z is None:
        Z = np.zeros((0, n))
    if fit.integrating:
        Z = np.vstack([Z, (np.arange(n, dtype=float) / n)[None, :]])
        F = _running_sum(V, fit.start)
    else:
        F = lowpass_bank(np.ascontiguousarray(V), np.array([fit.a]))[0]
    return _design_apply(np.ascontiguousarray(F), np.ascontiguousarray(Z), fit.coef,
                         fit.d, fit.nb)




@dataclass(frozen=True)
class FittedProcess:
    """A linear fit as a sampled process at the loop's own sampling time.

    Attributes
    ----------
    K : float
        Static gain, output units per input unit (per second for an integrator).
    tau, theta : float
        Time constant (0 for an integrator) and dead time, seconds; theta is
        ``(delay - 1) ts``, the convention of ``engine.simulate.fopdt``.
    num, den : tuple of float
        ``z^-delay (num[0] + num[1] z^-1 + ...) / (den[0] + den[1] z^-1)``.
    delay : int
        Dead time in samples of ts (>= 1).
    ts : float
        The sampling time the coefficients refer to, seconds.
    """

    K: float
    tau: float
    theta: float
    num: tuple[float, ...]
    den: tuple[float, ...]
    delay: int
    ts: float

    @property
    def process(self) -> tuple[tuple[float, ...], tuple[float, ...], int, float]:
        """``(num, den, delay, ts)`` for ``engine.simulate.DiscreteProcess``."""
        return self.num, self.den, self.delay, self.ts


def fit_process(fit: LinearFit, q: int, ts: float) -> FittedProcess:
    """Map a fit on a grid decimated by ``q`` onto a process at sampling time ``ts``.

    Parameters
    ----------
    fit : LinearFit
        The fit, on every q-th sample of the record.
    q : int
        Decimation factor of the fitted grid (1: none).
    ts : float
        The record's own sampling time, seconds.

    Returns
    -------
    FittedProcess

    Notes
    -----
    One sample of the fitted grid is q samples of the record: the dead time d
    becomes ``d q`` samples, tap j (at fitted lag ``d + j``) sits at lag
    ``d q + j q``, and the lag's pole a becomes ``a^(1/q)`` (the same time
    constant ``tau = -q ts / ln a``); the unit-gain lag's taps are scaled by
    ``1 - a^(1/q)``. An integrator's running sum over the fitted grid adds q
    samples' worth per step, so its taps are divided by q. Trailing taps the
    one-sign fit set to exactly 0 are dropped. For q = 1 the coefficients
    are the fit's own.

    Examples
    --------
    >>> fit = LinearFit(a=0.5, d=2, nb=2, coef=np.array([1.0, 1.0, 0.0]), rss=0.0,
    ...                 n_used=10, integrating=False)
    >>> p = fit_process(fit, 2, 1.0)
    >>> p.delay, len(p.num), round(p.K, 6)
    (4, 3, 2.0)
    """
    if q < 1 or int(q) != q:
        raise InputError(f"q must be a whole decimation factor >= 1, got {q!r}")
    if not (np.isfinite(ts) and ts > 0):
        raise InputError(f"ts must be a positive number of seconds, got {ts!r}")
    q = int(q)
    b = np.asarray(fit.coef[: fit.nb], float)
    K = float(b.sum())
    delay = max(1, int(round(fit.d * q)))
    theta = float((delay - 1) * ts)
    if fit.integrating:
        taps = b / q
        tau, den, K_out = 0.0, (1.0, -1.0), K / q / ts
    else:
        tau = float(-q * ts / np.log(fit.a)) if 0.0 < fit.a < 1.0 else 0.0
        a1 = float(np.exp(-ts / tau)) if tau > 0 else 0.0
        taps = b * (1.0 - a1)
        den, K_out = (1.0, -a1), K
    # the taps a one-sign fit dropped are exact zeros: a trailing one is no tap
    nb = int(np.flatnonzero(taps)[-1]) + 1 if np.any(taps) else 1
    num = np.zeros((nb - 1) * q + 1)
    num[::q] = taps[:nb]
    return FittedProcess(K=K_out, tau=tau, theta=theta, num=tuple(float(x) for x in num),
                         den=den, delay=delay, ts=float(ts))


def simulate_process(process: DiscreteProcess, v: np.ndarray) -> np.ndarray:
    """The process's output for input v, started at steady state on ``v[0]``.

    ``gain * v[0] + process.response(v - v[0])`` (a record starts in the
    middle of operation, not from rest); an integrating process starts at 0.
    """
    v = np.asarray(v, dtype=float)
    if v.ndim != 1 or v.size == 0:
        raise InputError(f"v must be 1-D and non-empty, got shape {v.shape}")
    if process.integrating:
        return process.response(v - v[0])
    return process.gain * v[0] + process.response(v - v[0])
