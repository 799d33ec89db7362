"""Hammerstein identification of a sticky valve and its process from OP and PV.

The loop is read as a Hammerstein system (thesis chapter 2, Fig. 2.1): the
two-parameter Choudhury stiction model (thesis section 3.4.2) turns the measured
controller output OP into a valve position, and a low-order linear process turns
the valve position into PV. Following Jelali (2008) and Choudhury et al. (2008),
the stiction parameters (S, J) are found by a global search in which the linear
part is refitted by least squares for every candidate (separable least squares),
followed by a local refinement. Unlike the ellipse fit of the phase plot (thesis
4.5.2, "Limitation of Ellipse fitting method"), this sees the slip jump J.

Public
------
identify_hammerstein -- S, J, FOPDT / small ARX process and dead time from OP and PV
HammersteinFit       -- its result

The module also holds the compiled kernels the model check builds on (valve
paths, output-error filtering, decimation).

The valve is engine.valves' Choudhury model, stepped sample by sample
(:func:`_valve_paths` calls ``engine.valves.valve_step``): the project has one
way to simulate a Choudhury valve. The linear part is a FOPDT whose
numerator may carry a second tap for a fractional dead time; the taps are
constrained to one sign (a differentiator with a vanishing steady-state gain
otherwise fits closed-loop records and predicts nonsense), except in the
identification's joint (S, J) route and its final two-tap fit, where a lead
(first tap largest, carrying the gain's sign, steady-state gain at least
``OPPOSITE_TAP_GAIN`` of it: the thesis process (1.45z - 1)/(z^4 - 0.8z^3))
is admitted. The model check's fits keep one sign.

References
----------
Jelali, M. (2008). Estimation of valve stiction in control loops using separable
least-squares and global search algorithms. J. Process Control 18, 632-642.
Choudhury, M.A.A.S., Jain, M., Shah, S.L. (2008). Stiction - definition,
modelling, detection and quantification. J. Process Control 18, 232-243.
Choudhury, M.A.A.S., Thornhill, N.F., Shah, S.L. (2005). Modelling valve
stiction. Control Engineering Practice 13, 641-658.
"""

from __future__ import annotations

from dataclasses import dataclass, replace

import numba
import numpy as np

from engine import valves as _valves
from engine._jit import cache_depends_on as _cache_depends_on
from engine.errors import InputError, InsufficientData
from engine.valves import KERNEL_CHOUDHURY

__all__ = ["HammersteinFit", "identify_hammerstein"]

#: Fewest finite samples for which an identification is attempted.
MIN_IDENT_SAMPLES = 200

#: Opposite-sign numerator taps are kept in the identification when the
#: steady-state gain |sum b| is at least this share of the largest tap (the
#: thesis process (1.45z - 1)/(z^4 - 0.8z^3) has 0.31; a near-cancelling
#: differentiator, which fits noisy closed-loop records and predicts
#: nonsense, far less).
OPPOSITE_TAP_GAIN = 0.25

#: ``opp`` that never keeps opposite-sign taps (the model check's baseline
#: stays a FOPDT with one-sign taps).
NO_OPPOSITE_TAPS = 1e300

#: Half-width of the joint (S, J) search around the prior band, as a share of
#: it (the second route of :func:`identify_hammerstein`).
S_SPAN = 0.15


# --------------------------------------------------------------------------- kernels


@numba.njit(cache=True)
def _valve_paths(op, S, J, dS, n_ref, init=0):
    """Choudhury valve position for k candidates driven by one OP record (% of span).

    Candidate i has band ``S[i] + dS[i] * (t / n_ref - 0.5)`` at sample t
    (``dS = 0``: the constant-band model; the model check's stiction-drift
    extension lets it move) and slip jump ``J[i]``. Returns (k, n), clipped to
    [0, 100]. ``init`` is the unknown state at the first sample: 0 at rest
    where OP is (``engine.valves`` initial state), +1 (-1) stuck right after
    moving up (down).

    Notes
    -----
    Every sample is one ``engine.valves.valve_step`` of the Choudhury kernel
    (thesis 3.4.2 as engine.valves implements it: the stick point is kept until
    the valve moves and sticks again), so identification, the model check and
    the simulator share one valve. The band is passed per sample through the
    parameter row (the drift extension). The states ``init = +-1`` are reached
    through the valve's public step only: a short pre-roll ramp that ends at
    ``op[0]`` drives it up (down) through its band before the record starts.

    Unlike the kernel this replaced (which re-tested every stuck sample
    against ``|op - x_ss|`` and the current slope), engine.valves holds the
    valve on every sample where the slope sign changes, and picks the
    threshold (S against the last movement, J along it) from the side of
    ``x_ss`` OP is on. A consequence that matters here: with J > 0 the
    valve's path can depend on its initial state for the whole record, so
    the burn-in (:func:`valve_burn_in`) is capped and the reference path
    starts where engine.valves starts a valve.
    """
    k = S.shape[0]
    n = op.shape[0]
    out = np.empty((k, n))
    p = np.empty(2)
    state = np.zeros(8)
    for i in range(k):
        s0 = S[i] - 0.5 * dS[i]
        p[0] = s0 if s0 > 0.0 else 0.0
        p[1] = J[i]
        state[:] = 0.0
        if init == 0:
            y = _valves.valve_init(KERNEL_CHOUDHURY, p, state, op[0])
        else:
            # ramp towards op[0] in 4 steps, each larger than the slip jump
            # and together larger than the band: the valve slips and moves
            L = 2.0 * (p[0] + J[i]) + 1.0
            x0 = op[0] - init * L
            _valves.valve_init(KERNEL_CHOUDHURY, p, state, x0)
            for r in range(1, 4):
                _valves.valve_step(KERNEL_CHOUDHURY, p, state, x0 + init * L * r / 4.0)
            y = _valves.valve_step(KERNEL_CHOUDHURY, p, state, op[0])
        out[i, 0] = y
        for t in range(1, n):
            if dS[i] != 0.0:
                s = S[i] + dS[i] * (t / n_ref - 0.5)
                p[0] = s if s > 0.0 else 0.0
            out[i, t] = _valves.valve_step(KERNEL_CHOUDHURY, p, state, op[t])
    return out


@numba.njit(cache=True)
def _merge_sample(op, S, J, dS, n_ref, starts, lengths, lim):
    """First sample from which valves started in other states run as the reference.

    The reference valve starts at rest where OP is (``engine.valves``); valve
    j is first driven through ``starts[j, :lengths[j]]`` (a pre-roll ending at
    ``op[0]``). All are then stepped together; once a valve's whole state
    equals the reference's it stays equal (the step is deterministic), so
    the answer is exact: the largest such first sample, at most ``lim``.
    """
    a = starts.shape[0]
    p = np.empty(2)
    s0 = S - 0.5 * dS
    p[0] = s0 if s0 > 0.0 else 0.0
    p[1] = J
    ref = np.zeros(8)
    _valves.valve_init(KERNEL_CHOUDHURY, p, ref, op[0])
    st = np.zeros((a, 8))
    live = np.ones(a, dtype=np.bool_)
    for j in range(a):
        _valves.valve_init(KERNEL_CHOUDHURY, p, st[j], starts[j, 0])
        for r in range(1, lengths[j]):
            _valves.valve_step(KERNEL_CHOUDHURY, p, st[j], starts[j, r])
    n_live = a
    for t in range(lim):
        if t > 0:
            if dS != 0.0:
                s = S + dS * (t / n_ref - 0.5)
                p[0] = s if s > 0.0 else 0.0
            _valves.valve_step(KERNEL_CHOUDHURY, p, ref, op[t])
        for j in range(a):
            if not live[j]:
                continue
            if t > 0:
                _valves.valve_step(KERNEL_CHOUDHURY, p, st[j], op[t])
            same = True
            for u in range(8):
                if st[j, u] != ref[u]:
                    same = False
                    break
            if same:
                live[j] = False
                n_live -= 1
        if n_live == 0:
            return t
    return lim


# numba keys a cache entry on this file only; _valve_paths inlines the valve
# step of engine/valves.py, so that file's stamp is added (as engine.simulate
# does for its closed loop)
_cache_depends_on(_valve_paths, _valves)
_cache_depends_on(_merge_sample, _valves)


def op_to_span(op: np.ndarray) -> tuple[np.ndarray, float, float]:
    """Map an OP record into the valve's 0..100 % domain: ``op_span = (op - c) * g + 50``.

    Historian OP is not always in % of span (ISDB loops carry signed or
    engineering units); the valve kernel clips at 0 and 100, so an OP outside
    that domain is centred (and, beyond 90 units of range, scaled). Returns
    ``(op_span, c, g)``; a band S found on op_span is ``S / g`` in OP units.
    """
    lo, hi = float(np.min(op)), float(np.max(op))
    if lo >= 0.0 and hi <= 100.0:
        return op, 50.0, 1.0
    g = 1.0 if hi - lo <= 90.0 else 90.0 / (hi - lo)
    c = 0.5 * (lo + hi)
    return (op - c) * g + 50.0, c, g


@numba.njit(cache=True)
def _lowpass_bank(X, a):
    """Unit-gain first-order filters ``y[t] = a y[t-1] + (1 - a) x[t]``.

    X is (k, n); a is (p,); returns (p, k, n), each filter started at steady
    state on its first input so no start-up transient enters the fit.
    """
    p = a.shape[0]
    k, n = X.shape
    out = np.empty((p, k, n))
    for ia in range(p):
        aa = a[ia]
        for i in range(k):
            y = X[i, 0]
            for t in range(n):
                y = aa * y + (1.0 - aa) * X[i, t]
                out[ia, i, t] = y
    return out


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
    yy = 0.0
    for t in range(lo, hi, stride):
        c = 0
        for i in range(m):
            for j in range(nb):
                tt = t - d - j
                if tt < 0:
                    tt = 0
                r[c] = F[i, tt]
                c += 1
        for i in range(p):
            r[c] = Z[i, t]
            c += 1
        r[c] = 1.0
        yt = y[t]
        if yt != yt:  # NaN: a gap in PV carries no information
            continue
        for u in range(q):
            b[u] += r[u] * yt
            for v in range(u, q):
                G[u, v] += r[u] * r[v]
        yy += yt * yt
    for u in range(q):
        for v in range(u):
            G[u, v] = G[v, u]
    return G, b, yy


@numba.njit(cache=True)
def _design_apply(F, Z, coef, d, nb):
    """Evaluate ``sum coef * regressors`` over the whole record (see _gram)."""
    m = F.shape[0]
    p = Z.shape[0]
    n = F.shape[1]
    out = np.empty(n)
    for t in range(n):
        acc = 0.0
        c = 0
        for i in range(m):
            for j in range(nb):
                tt = t - d - j
                if tt < 0:
                    tt = 0
                acc += coef[c] * F[i, tt]
                c += 1
        for i in range(p):
            acc += coef[c] * Z[i, t]
            c += 1
        acc += coef[c]
        out[t] = acc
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
def _batch_gain_fit(U, y, d, nb, lo, hi, stride=1, opp=NO_OPPOSITE_TAPS):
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


# --------------------------------------------------------------------------- helpers


def _fill_gaps(x: np.ndarray) -> np.ndarray:
    """Linear interpolation over NaN runs (the valve must be driven every sample)."""
    ok = np.isfinite(x)
    if ok.all():
        return x.astype(float, copy=True)
    idx = np.arange(x.size)
    return np.interp(idx, idx[ok], x[ok])


def dominant_period(x: np.ndarray) -> float:
    """Dominant period of x in samples from its periodogram (NaN if none).

    A cheap local estimate for decimation and the delay range only; the
    oscillation detector of engine.oscillation is the reference.
    """
    x = _fill_gaps(np.asarray(x, float))
    x = x - x.mean()
    n = x.size
    if n < 16 or not np.any(x):
        return float("nan")
    p = np.abs(np.fft.rfft(x * np.hanning(n))) ** 2
    f = np.fft.rfftfreq(n)
    ok = (f > 2.0 / n) & (f < 0.45)
    if not ok.any():
        return float("nan")
    i = np.flatnonzero(ok)[np.argmax(p[ok])]
    return float(1.0 / f[i])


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


def _tau_grid(ts_eff: float, tau_max_samples: float, n_grid: int) -> np.ndarray:
    """Poles a = exp(-1/tau) for tau log-spaced in [0.3, tau_max] samples."""
    tau = np.geomspace(0.3, max(tau_max_samples, 1.0), n_grid)
    return np.exp(-1.0 / tau)


@dataclass(frozen=True)
class LinearFit:
    """Output-error fit of the linear part (internal; see :func:`fit_linear`)."""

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
               stride: int = 1, opp: float = NO_OPPOSITE_TAPS) -> LinearFit:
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
    V = np.atleast_2d(V)
    n = V.shape[1]
    if Z is None:
        Z = np.zeros((0, n))
    if integrating:
        ramp = np.arange(n, dtype=float) / n
        Zi = np.vstack([Z, ramp[None, :]])
        F = _running_sum(V, lo)[None]
        fit = _best_over(F, np.array([1.0]), Zi, y, lo, hi, delays, nb, True, stride, opp)
        return LinearFit(fit.a, fit.d, fit.nb, fit.coef, fit.rss, fit.n_used, True, lo)
    F = _lowpass_bank(np.ascontiguousarray(V), poles)
    if delays.size > 12:
        # coarse delays first, then every delay near the best
        coarse = np.unique(np.round(np.geomspace(delays[0], delays[-1], 10)).astype(int))
        b0 = _best_over(F, poles, Z, y, lo, hi, coarse, nb, False, stride, opp)
        near = delays[np.abs(delays - b0.d) <= max(2, b0.d // 4)]
        ia = int(np.argmin(np.abs(poles - b0.a)))
        sel = np.arange(max(ia - 1, 0), min(ia + 2, poles.size))
        best = _best_over(F[sel], poles[sel], Z, y, lo, hi, near, nb, False, stride, opp)
        if b0.rss < best.rss:
            best = b0
    else:
        best = _best_over(F, poles, Z, y, lo, hi, delays, nb, False, stride, opp)
    if not refine or poles.size < 2:
        return best
    # Brent on log-tau between the grid neighbours of the best pole
    ia = int(np.argmin(np.abs(poles - best.a)))
    ltau = -1.0 / np.log(np.clip(poles, 1e-12, 1 - 1e-12))
    lo_t = np.log(ltau[max(ia - 1, 0)])
    hi_t = np.log(ltau[min(ia + 1, poles.size - 1)])
    if hi_t - lo_t < 1e-6:
        return best

    def cost(lt: float) -> float:
        a = np.exp(-1.0 / np.exp(lt))
        Fa = _lowpass_bank(np.ascontiguousarray(V), np.array([a]))
        return _solve(Fa[0], Z, y, best.d, nb, lo, hi, stride, opp)[1]

    from scipy import optimize
    res = optimize.minimize_scalar(cost, bounds=(lo_t, hi_t), method="bounded",
                                   options={"xatol": 0.02})
    if res.fun < best.rss:
        a = float(np.exp(-1.0 / np.exp(res.x)))
        Fa = _lowpass_bank(np.ascontiguousarray(V), np.array([a]))
        coef, rss, m = _solve(Fa[0], Z, y, best.d, nb, lo, hi, stride, opp)
        return LinearFit(a, best.d, nb, coef, rss, m, False)
    return best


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
        F = _lowpass_bank(np.ascontiguousarray(V), np.array([fit.a]))[0]
    return _design_apply(np.ascontiguousarray(F), np.ascontiguousarray(Z), fit.coef,
                         fit.d, fit.nb)


def equation_error_delay(u: np.ndarray, y: np.ndarray, lo: int, hi: int,
                         delays: np.ndarray) -> int:
    """Dead time guess from ARX(1, 1) equation-error fits, one per delay.

    ``y[t] ~ a y[t-1] + b u[t-d] + c``: cheap and good at locating the delay,
    which then seeds the output-error search.
    """
    yl = np.concatenate([[y[0]], y[:-1]])
    Z = yl[None, :]
    best_d, best_rss = int(delays[0]), np.inf
    F = np.ascontiguousarray(u[None, :])
    for d in delays:
        _, rss, _ = _solve(F, np.ascontiguousarray(Z), y, int(d), 1, lo, hi)
        if rss < best_rss:
            best_d, best_rss = int(d), rss
    return best_d


# --------------------------------------------------------------------------- result


@dataclass(frozen=True)
class HammersteinFit:
    """Result of :func:`identify_hammerstein`.

    Attributes
    ----------
    S, J : float
        Stiction band (dead band + stick band) and slip jump, OP units (% of span).
    K : float
        Process static gain, PV units per % valve travel.
    tau, theta : float
        FOPDT time constant and dead time, seconds.
    num, den : tuple of float
        Discrete linear part ``z^-delay (num[0] + num[1] z^-1 ...) / (den[0] + den[1] z^-1)``
        in the original sampling time (``DiscreteProcess(num, den, delay, ts)``).
    delay : int
        Dead time in samples of ts (>= 1: the sampled loop acts one sample later).
    ts : float
        Sampling time the process refers to, seconds.
    bias : float
        PV offset of the simulation (PV = process(valve(OP)) + bias).
    nrmse : float
        RMS(pv - pv_sim) / std(pv) over the record (in-sample).
    decimation : int
        Samples merged for the search (1: none).
    S_grid, J_grid : ndarray
        Axes of the global search (OP units).
    cost : ndarray
        (len(S_grid), len(J_grid)) normalised RMS error of each candidate (on the
        scored window), for plotting.
    pv_sim : ndarray
        Simulated PV on the original time grid.
    """

    S: float
    J: float
    K: float
    tau: float
    theta: float
    num: tuple[float, ...]
    den: tuple[float, ...]
    delay: int
    ts: float
    bias: float
    nrmse: float
    decimation: int
    S_grid: np.ndarray
    J_grid: np.ndarray
    cost: np.ndarray
    pv_sim: np.ndarray

    @property
    def process(self) -> tuple[tuple[float, ...], tuple[float, ...], int, float]:
        """``(num, den, delay, ts)`` for ``engine.simulate.DiscreteProcess``."""
        return self.num, self.den, self.delay, self.ts


def _discrete_process(fit: LinearFit, q: int, ts: float):
    """Map the (possibly decimated) unit-gain lag fit onto ts-sample coefficients."""
    b = np.asarray(fit.coef[: fit.nb], float)
    K = float(b.sum())
    a_q = fit.a
    tau_s = float(-q * ts / np.log(a_q)) if 0.0 < a_q < 1.0 else 0.0
    a1 = float(np.exp(-ts / tau_s)) if tau_s > 0 else 0.0
    delay = max(1, int(round(fit.d * q)))
    theta = (fit.d - 1) * q * ts if fit.d >= 1 else 0.0
    if fit.nb == 1:
        num = (K * (1.0 - a1),)
    else:
        # extra taps were at q-sample spacing; keep their share of the gain
        num = tuple(float(bi * (1.0 - a1)) for bi in b)
    return K, tau_s, float(theta), num, (1.0, -a1), delay


# --------------------------------------------------------------------------- public


def identify_hammerstein(op: np.ndarray, pv: np.ndarray, ts: float, S0: float | None = None,
                         *, n_S: int = 11, n_J: int = 9, J_max_ratio: float = 1.5,
                         max_samples: int = 4000, search_samples: int = 2000,
                         min_period_samples: float = 24.0, max_delay: int | None = None,
                         refine: bool = True) -> HammersteinFit:
    """Identify the Choudhury valve (S, J) and a FOPDT / ARX process from OP and PV.

    Parameters
    ----------
    op, pv : array_like
        Controller output (% of span) and process variable, same length; NaN = gap.
    ts : float
        Sampling time, seconds.
    S0 : float, optional
        Prior stiction band (e.g. the ellipse estimate, thesis 4.5.1). The S grid
        spans ``[0.5, 1.6] * S0``; without it ``[0.02, 0.5]`` of the OP range.
    n_S, n_J : int
        Global grid sizes; J runs from 0 to ``J_max_ratio * S`` for each S.
    max_samples : int
        The record is decimated (every q-th sample) to at most this many samples,
        but only as far as the dominant period keeps ``min_period_samples`` samples;
        beyond that the search uses the last ``max_samples`` decimated samples.
    search_samples : int
        The global grid is scored on the last this-many (decimated) samples only;
        the refinement uses the whole record.
    max_delay : int, optional
        Largest dead time searched, in (decimated) samples (default: a third
        of the dominant period, 3..40).
    refine : bool
        Zoom the (S, J) grid twice around the best candidate (a finer grid each
        time, the linear part refitted) after the global grid.

    Returns
    -------
    HammersteinFit

    Notes
    -----
    Separable least squares (Jelali 2008): for every valve candidate (S, J) the
    simulated valve position v = choudhury(OP; S, J) (thesis eq. 3.4) feeds the
    output-error model ``pv[t] = K F_a(v)[t - d] + c``, F_a the unit-gain lag with
    pole a = exp(-ts/tau). Given (a, d) the prediction is linear in (K, c), so
    every candidate gets its own least-squares K and c in one compiled pass
    across candidates; the pole and dead time are chosen per candidate from a
    coarse bank, then searched again around the best candidate while the
    (S, J) grid is zoomed twice (the cost surface is rough: a band a few per
    cent off moves the valve at other samples, which defeats simplex search).
    With a prior band a second route searches S (within +-``S_SPAN`` of the
    prior) and J jointly with the linear part fixed, from the best of four
    linear parts (those of the J = 0 valve, of the first route's valve, of a
    half-band jump, and of OP itself), refits it, and wins where its least
    squares per sample is lower. A second numerator tap (ARX order nb = 2) is kept when
    it lowers BIC. The cost surface of the grid is returned
    for plotting (Choudhury et al. 2008, Fig. 8).

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> t = np.arange(3000)
    >>> op = 50 + 6 * np.sin(2 * np.pi * t / 150) + 2 * np.sin(2 * np.pi * t / 41)
    >>> from engine.identify import _valve_paths
    >>> v = _valve_paths(op, np.array([3.0]), np.array([1.5]), np.zeros(1), 2999.0)[0]
    >>> pv = np.convolve(v - 50, [0, 0, 0.3, 0.2], mode="full")[:3000]
    >>> fit = identify_hammerstein(op, pv + 0.01 * rng.standard_normal(3000), 1.0, S0=3.3)
    >>> round(fit.S, 1), round(fit.J, 1), round(fit.K, 1)
    (3.0, 1.5, 0.5)
    """
    op = np.asarray(op, dtype=float)
    pv = np.asarray(pv, dtype=float)
    if op.ndim != 1 or pv.ndim != 1 or op.shape != pv.shape:
        raise InputError(f"op and pv must be 1-D of equal length, got shapes {op.shape} and {pv.shape}")
    if not (np.isfinite(ts) and ts > 0):
        raise InputError(f"ts must be a positive number of seconds, got {ts!r}")
    ok = np.isfinite(op) & np.isfinite(pv)
    if ok.sum() < MIN_IDENT_SAMPLES:
        raise InsufficientData(
            f"identification needs >= {MIN_IDENT_SAMPLES} samples with finite op and pv, got {int(ok.sum())}")
    if S0 is not None and not (np.isfinite(S0) and S0 >= 0):
        raise InputError(f"S0 must be a finite band >= 0 in OP units, got {S0!r}")
    op_f, _, g = op_to_span(_fill_gaps(op))
    if S0 is not None:
        S0 = S0 * g
    pv_m = np.where(np.isfinite(pv), pv, np.nan)
    op_range = float(np.percentile(op_f, 99) - np.percentile(op_f, 1))
    if op_range <= 0:
        raise InputError("op is constant: a stuck or manual loop carries no information on the valve")

    period = dominant_period(pv_m)
    q = decimation_factor(op.size, period, max_samples=max_samples,
                          min_period_samples=min_period_samples)
    # where the period forbids more decimation, the search uses the last
    # max_samples (decimated) samples: hundreds of cycles, which identify the
    # valve as well as the whole record at a fraction of the cost
    opq = np.ascontiguousarray(op_f[::q][-max_samples:])
    pvq = np.ascontiguousarray(pv_m[::q][-max_samples:])
    n = opq.size
    per_q = period / q if np.isfinite(period) else float("nan")
    if max_delay is None:
        max_delay = int(np.clip(per_q / 3 if np.isfinite(per_q) else 20, 3, 40))
    delays = np.arange(1, max_delay + 1)
    tau_max = min(n / 5.0, 5 * per_q if np.isfinite(per_q) else n / 5.0)
    poles = _tau_grid(ts * q, tau_max, 10)
    max_delay = int(min(max_delay, n // 10))

    if S0 is None or S0 <= 0:
        S_grid = op_range * np.geomspace(0.02, 0.5, n_S)
        S_ref = float(np.median(S_grid))
    else:
        S_grid = S0 * np.linspace(0.7, 1.4, n_S)
        S_ref = float(S0)

    # 1. global grid over (S, J) x a coarse grid of linear parts (pole, delay):
    #    the gain and bias are refitted by least squares for every candidate in
    #    one compiled pass (separable least squares, Jelali 2008); the cost of
    #    each (S, J) is its best over the linear parts.
    lo = max(0, n - search_samples)
    J_grid = np.linspace(0.0, J_max_ratio * S_ref, n_J)
    SS, JJ = np.meshgrid(S_grid, J_grid, indexing="ij")
    p_coarse = _tau_grid(ts * q, tau_max, 5)
    d_coarse = np.unique(np.round(np.geomspace(1, max_delay, 7)).astype(int))
    combos = [(i, int(d)) for i in range(p_coarse.size) for d in d_coarse]
    rss, a_c, d_c = _grid_stage(opq, pvq, SS.ravel(), JJ.ravel(), p_coarse, combos, lo)
    var = np.nanvar(pvq[lo:])
    m_lo = max(int(np.isfinite(pvq[lo:]).sum()), 1)
    cost = np.sqrt(rss / m_lo / max(var, 1e-300)).reshape(SS.shape)
    ib = int(np.argmin(rss))
    S_b, J_b = float(SS.ravel()[ib]), float(JJ.ravel()[ib])

    # 2. the winner's linear part on the whole record (all delays near it,
    #    pole by Brent), then two zooms of the (S, J) grid around it, each
    #    followed by the linear refit: the cost surface is rough (a slightly
    #    wrong band moves the valve at other samples), which defeats simplex
    #    search, so the refinement is a finer grid.
    near = delays[np.abs(delays - int(d_c[ib])) <= max(2, int(d_c[ib]) // 2)]
    v_b = _valve_paths(opq, np.array([S_b]), np.array([J_b]), np.zeros(1), float(n))
    lin_b = fit_linear(v_b, pvq, 0, n, delays=near, poles=poles)
    a_b, d_b = lin_b.a, lin_b.d
    if refine:
        dS = float(S_grid[1] - S_grid[0]) if S_grid.size > 1 else 0.1 * S_ref
        dJ = float(J_grid[1] - J_grid[0]) if J_grid.size > 1 else 0.1 * S_ref
        lo_z = max(0, n - int(1.5 * search_samples))
        for _ in range(2):
            dS, dJ = dS / 3.0, dJ / 3.0
            s_z = S_b + dS * np.arange(-3, 4)
            j_z = J_b + dJ * np.arange(-3, 4)
            s_z, j_z = s_z[s_z > 0], j_z[j_z >= 0]
            Sz, Jz = np.meshgrid(s_z, j_z, indexing="ij")
            p_z, c_z = _local_combos(a_b, d_b, 0.85)
            rz, _, _ = _grid_stage(opq, pvq, Sz.ravel(), Jz.ravel(), p_z, c_z, lo_z)
            k = int(np.argmin(rz))
            S_b, J_b = float(Sz.ravel()[k]), float(Jz.ravel()[k])
            v_b = _valve_paths(opq, np.array([S_b]), np.array([J_b]), np.zeros(1), float(n))
            lin_z = fit_linear(v_b, pvq, 0, n, delays=delays[np.abs(delays - d_b) <= 1],
                               poles=poles)
            a_b, d_b = lin_z.a, lin_z.d

    # 3. a second route, the model check's: keep the prior band, search J with
    #    the linear part of the J = 0 model, refit; the better of the two
    #    (least squares per sample, same record) wins. The global grid can
    #    wander along the S-J ridge where the prior is good.
    if S0 is not None and S0 > 0:
        lo_a = _burn_in(opq, S_b, J_b)
        v_a = _valve_paths(opq, np.array([S_b]), np.array([J_b]), np.zeros(1), float(n - 1), 0)
        lin_a = fit_linear(v_a, pvq, lo_a, n, delays=delays[np.abs(delays - d_b) <= 2], poles=poles)
        lo_0 = _burn_in(opq, S_ref, 0.0)
        v_0 = _valve_paths(opq, np.array([S_ref]), np.zeros(1), np.zeros(1), float(n - 1), 0)
        # every other row: this fit only seeds the (S, J) grid
        lin_0 = fit_linear(v_0, pvq, lo_0, n, delays=delays, poles=poles, nb=2,
                           opp=OPPOSITE_TAP_GAIN, stride=2)
        # a third start: the linear part of a half-band jump (J = S/2), fitted
        # over every delay -- where both other starts settle on a long dead time
        # that a wrong jump buys (measured on noisy slow loops: J read ~0)
        lo_h = _burn_in(opq, S_ref, 0.5 * S_ref)
        v_h = _valve_paths(opq, np.array([S_ref]), np.array([0.5 * S_ref]), np.zeros(1), float(n - 1), 0)
        lin_h = fit_linear(v_h, pvq, lo_h, n, delays=delays, poles=poles, stride=2)
        # a fourth: the linear part of OP itself (no valve), where every valve
        # start above freezes or lags the valve into a wrong pole (measured: the
        # thesis loop with J = S, whose limit cycle OP barely passes the band)
        lin_l = fit_linear(opq[None, :], pvq, 0, n, delays=delays, poles=poles, nb=2,
                           opp=OPPOSITE_TAP_GAIN, stride=2)
        # J and the linear part trade off (a larger jump with a smaller gain):
        # two rounds, each a J grid with the linear part fixed, then refitted
        # The prior band is an estimate (an ellipse or cluster fit, thesis
        # 4.5): the fit is very sensitive to S (a band 5 % off moves the
        # valve at other samples), so S is searched jointly with J, on a
        # band of +-S_SPAN around the prior, coarse then fine.
        lin_c, J_c, S_c, lin_r = None, 0.0, S_ref, lin_0
        # the coarse joint grid and its valve paths are the same in both rounds
        Sc, Jc = np.meshgrid(S_ref * (1.0 + S_SPAN * np.linspace(-1.0, 1.0, 9)),
                             S_ref * np.linspace(0.0, J_max_ratio, 16), indexing="ij")
        Sc, Jc = Sc.ravel(), Jc.ravel()
        Vc = _valve_paths(opq, Sc, Jc, np.zeros(Sc.size), float(n - 1), 0)
        for k in range(2):
            if k and lin_r.d == lin_0.d and abs(np.log(lin_r.a / lin_0.a)) < 0.1:
                break  # the linear part did not move: the J grid would not either
            r = _candidate_rss(opq, pvq, Sc, Jc, lin_r.a, lin_r.d, lo_0, V=Vc)
            if k == 0:
                # the J = 0 linear part is biased by the missing jump; the
                # first route's (fitted with its J) is the other start
                for lin_s in (lin_a, lin_h, lin_l):
                    r_s = _candidate_rss(opq, pvq, Sc, Jc, lin_s.a, lin_s.d, lo_0, V=Vc)
                    if r_s.min() < r.min():
                        r, lin_r = r_s, replace(lin_r, a=lin_s.a, d=lin_s.d)
            i_r = int(np.argmin(r))
            S_r, J_r = float(Sc[i_r]), float(Jc[i_r])
            Sg, Jg = np.meshgrid(S_r + S_ref * S_SPAN / 8.0 * np.linspace(-1.0, 1.0, 5),
                                 np.maximum(J_r + 0.1 * S_ref * np.linspace(-0.8, 0.8, 9), 0.0),
                                 indexing="ij")
            r = _candidate_rss(opq, pvq, Sg.ravel(), Jg.ravel(), lin_r.a, lin_r.d, lo_0)
            i_r = int(np.argmin(r))
            S_r, J_r = float(Sg.ravel()[i_r]), float(Jg.ravel()[i_r])
            lo_c = _burn_in(opq, S_r, J_r)
            v_c = _valve_paths(opq, np.array([S_r]), np.array([J_r]), np.zeros(1), float(n - 1), 0)
            lin_r = fit_linear(v_c, pvq, lo_c, n, delays=delays[np.abs(delays - lin_r.d) <= 3],
                               poles=poles, nb=2, opp=OPPOSITE_TAP_GAIN)
            if lin_c is None or lin_r.rss / max(lin_r.n_used, 1) < lin_c.rss / max(lin_c.n_used, 1):
                lin_c, J_c, S_c = lin_r, J_r, S_r
        if lin_c.rss / max(lin_c.n_used, 1) < lin_a.rss / max(lin_a.n_used, 1):
            S_b, J_b, d_b = S_c, J_c, lin_c.d
        else:
            d_b = lin_a.d

    # 4. the linear part of the winner, pole by Brent's method
    v_b = _valve_paths(opq, np.array([S_b]), np.array([J_b]), np.zeros(1), float(n))
    lin = fit_linear(v_b, pvq, 0, n, delays=np.array([d_b]), poles=poles)

    # 5. small ARX order: a second numerator tap where BIC says so
    lin2 = fit_linear(v_b, pvq, 0, n, delays=np.array([lin.d]), poles=poles, nb=2,
                      opp=OPPOSITE_TAP_GAIN)
    m = max(lin.n_used, 1)
    if m * np.log(max(lin2.rss, 1e-300) / max(lin.rss, 1e-300)) + np.log(m) < 0:
        lin = lin2

    v_full = _valve_paths(op_f, np.array([S_b]), np.array([J_b]), np.zeros(1), float(op_f.size))
    K, tau_s, theta, num, den, delay = _discrete_process(lin, q, ts)
    # the full-rate simulation from the ts-sample process
    pv_sim = _simulate_process(v_full[0], num, den, delay) + float(lin.coef[-1])
    # the bias refers to the unit-gain filter's steady state, which equals the valve offset
    resid = pv - pv_sim
    good = np.isfinite(resid)
    bias_corr = float(np.mean(resid[good]))
    pv_sim = pv_sim + bias_corr
    nrmse = float(np.sqrt(np.mean((resid[good] - bias_corr) ** 2)) / max(np.nanstd(pv), 1e-300))
    return HammersteinFit(
        S=S_b / g, J=J_b / g, K=K * g, tau=tau_s, theta=theta, num=tuple(x * g for x in num), den=den, delay=delay, ts=float(ts),
        bias=float(lin.coef[-1]) + bias_corr, nrmse=nrmse, decimation=q, S_grid=S_grid / g,
        J_grid=J_grid / g, cost=cost, pv_sim=pv_sim,
    )


def valve_burn_in(op: np.ndarray, S: float, J: float, dS: float = 0.0,
                  cap: int | None = None) -> tuple[np.ndarray, int]:
    """One valve path and the sample from which its unknown initial state no longer matters.

    The valve's state when the record starts is unknown, and the Choudhury
    model's stuck state (stick point, last direction, position) is not
    bounded by a few extremes: a slip against the input's slope leaves the
    valve on the far side of its stick point. So the valve is run from a set
    of states: stuck just after moving up, just after moving down, at rest
    with no direction (engine.valves' initial state), and the states that
    the record's own first samples played backwards (shifted by 0 and +-S)
    leave behind; from the sample where every one of them is in the
    reference's exact state (:func:`_merge_sample`), the record has
    overwritten the start. Capped at ``cap`` (default half the record).
    Returns the path from engine.valves' initial state and that sample.
    """
    n = op.size
    ref = _valve_paths(op, np.array([S]), np.array([J]), np.array([dS]), float(n - 1), 0)[0]
    lim = n // 2 if cap is None else cap
    # the reference path starts where engine.valves starts a valve (at rest
    # where OP is): a valve stuck just after moving may never slip again on
    # an OP cycle that barely spans the band (a frozen path that fits nothing)
    m = int(min(400, n // 4))
    s0 = max(S - 0.5 * dS, 0.0)
    L = 2.0 * (s0 + J) + 1.0
    rows = [op[0] - d * L + d * L * np.arange(5) / 4.0 for d in (1.0, -1.0)]
    if m > 2:
        mirror = op[m:0:-1]
        rows += [np.r_[np.clip(mirror + shift, 0.0, 100.0), op[0]] for shift in (0.0, S, -S)]
    lengths = np.array([r.size for r in rows], dtype=np.int64)
    starts = np.zeros((len(rows), int(lengths.max())))
    for j, r in enumerate(rows):
        starts[j, : r.size] = r
    lo = _merge_sample(np.ascontiguousarray(op, dtype=float), float(S), float(J), float(dS),
                       float(n - 1), starts, lengths, int(min(lim, n)))
    return ref, int(lo)


def _burn_in(opq: np.ndarray, S: float, J: float) -> int:
    """Sample from which the valve's unknown initial state no longer matters (half the record at most)."""
    return valve_burn_in(opq, S, J)[1]


def _candidate_rss(opq, pvq, S, J, a, d, lo, nb=2, opp=OPPOSITE_TAP_GAIN, V=None):
    """Least-squares RSS of every (S, J) candidate with the linear part (a, d) fixed.

    ``V``: the candidates' valve paths when already at hand.
    """
    n = opq.size
    if V is None:
        V = _valve_paths(opq, S, J, np.zeros(S.size), float(n - 1), 0)
    Fb = _lowpass_bank(V, np.array([a]))[0]
    # every other row: neighbouring rows are nearly redundant (as in _grid_stage)
    return _batch_gain_fit(Fb, pvq, int(d), nb, int(lo) + int(d) + nb, n, 2, float(opp))


def _grid_stage(opq, pvq, S, J, poles, combos, lo, nb=1):
    """Least-squares RSS of every (S, J) candidate, best over linear parts ``combos``.

    combos is a sequence of (pole index, delay); the valve paths and the
    filter bank are computed once for all candidates. Returns the best RSS per
    candidate and the pole and delay each one chose.
    """
    n = opq.size
    V = _valve_paths(opq, S, J, np.zeros(S.size), float(n))
    Fb = _lowpass_bank(V, poles)
    best = np.full(S.size, np.inf)
    a_b = np.zeros(S.size)
    d_b = np.ones(S.size, dtype=int)
    dmax = max(int(d) for _, d in combos)
    start = lo + dmax + nb
    for ia, d in combos:
        r = _batch_gain_fit(Fb[ia], pvq, int(d), nb, start, n, 2)
        better = r < best
        best[better] = r[better]
        a_b[better] = poles[ia]
        d_b[better] = d
    return best, a_b, d_b


def _local_combos(a0, d0, a_pow):
    """Poles a0, a0**a_pow, a0**(1/a_pow) at d0, and a0 at d0 - 1, d0 + 1."""
    poles = np.clip(np.array([a0, a0 ** a_pow, a0 ** (1.0 / a_pow)]), 0.0, 0.9999)
    combos = [(0, d0), (1, d0), (2, d0), (0, d0 + 1)]
    if d0 > 1:
        combos.append((0, d0 - 1))
    return poles, combos


def _simulate_process(v: np.ndarray, num, den, delay: int) -> np.ndarray:
    """``z^-delay num(z^-1)/den(z^-1)`` applied to v, started at steady state on v[0]."""
    b = np.r_[np.zeros(delay), np.asarray(num, float)]
    a = np.asarray(den, float)
    gain = b.sum() / a.sum() if a.sum() != 0 else 0.0
    y0 = gain * v[0]
    from scipy.signal import lfilter, lfiltic
    zi = lfiltic(b, a, y=np.full(a.size, y0), x=np.full(b.size, v[0]))
    return lfilter(b, a, v, zi=zi)[0]
