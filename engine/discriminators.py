"""Independent stiction discriminators from the literature (thesis chapter 2, section 4.2).

Each test looks at a different property of an oscillating loop, so that the
verdict of :func:`engine.diagnose.diagnose` is never one test's opinion:

controller_phase   -- phase of the PI controller identified from OP and the error at
                      the oscillation frequency (when Horch's test can tell).
horch_xcorr        -- Horch (1999): OP-PV cross-correlation odd (stiction) or even
                      (disturbance, tuning) about lag 0; self-regulating loops.
area_ratio         -- Singhal & Salsbury (2005): ratio of the areas of each half cycle
                      of the control error before and after its peak.
curve_fit_index    -- Rossi & Scali (2005): sinusoid versus triangle / first-order
                      relay fit of the PV half cycles.
op_curve_fit_index -- He et al. (2007): the same fits on OP's half cycles (triangular
                      OP behind a sticky valve on a self-regulating process).
level_curve_fit_index -- trapezoid (piecewise-linear) against sine fit of PV's half
                      cycles of an integrating (level) loop.
level_kink_kurtosis -- kurtosis of PV's curvature of an integrating loop: kinks
                      between ramps (sticky valve) or a sinusoid.
linear_relation    -- OP and the error one in-phase linear relation (a witness against).
setpoint_step_response -- the setpoint steps as bench tests: steps answered late
                      while OP creeps (a witness for, and a direct S).
model_witness      -- a linear OP -> PV model against a Hammerstein model with a
                      stiction valve on the split's validation part (no oscillation needed).

Every function returns a :class:`Discrimination` with the figure, the
thresholds, and what the figure says ("stiction", "no_stiction" or "n/a").
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
from numpy.typing import ArrayLike

from engine import _jit  # noqa: F401 - numba's cache loads made light before any kernel runs
from engine.errors import InputError, InsufficientData
from engine.identify import OPPOSITE_TAP_GAIN, HammersteinFit, identify_hammerstein
from engine.linear_fit import (
    LINEAR_FIT,
    fit_linear,
    fit_process,
    search_grids,
    simulate_process,
    tau_grid,
)
from engine.series import detrend, dominant_period, fill_gaps, welch_spectra
from engine.simulate import DiscreteProcess
from engine.split import Split

__all__ = [
    "Discrimination",
    "horch_xcorr",
    "area_ratio",
    "curve_fit_index",
    "op_curve_fit_index",
    "level_curve_fit_index",
    "level_kink_kurtosis",
    "linear_relation",
    "setpoint_step_response",
    "StepReading",
    "model_witness",
    "ModelWitness",
    "half_cycles",
    "controller_phase",
]

SAYS = ("stiction", "no_stiction", "n/a")


@dataclass(frozen=True)
class Discrimination:
    """One discriminator's result.

    Attributes
    ----------
    test : str
        Name of the test (``"horch_xcorr"``, ``"area_ratio"``, ...).
    value : float
        The test's figure (NaN when it could not be computed).
    threshold : tuple of float
        ``(no_stiction_below, stiction_above)``: the figure says "no_stiction"
        at or below the first, "stiction" at or above the second and "n/a"
        (uncertain) in between.
    says : str
        "stiction", "no_stiction" or "n/a".
    reason : str
        One sentence a control engineer reads: what was measured and why it says so.
    n_cycles : int
        Number of half cycles (or lags) the figure rests on.
    """

    test: str
    value: float
    threshold: tuple[float, float]
    says: str
    reason: str
    n_cycles: int = 0


def _na(test: str, threshold: tuple[float, float], reason: str) -> Discrimination:
    return Discrimination(test, float("nan"), threshold, "n/a", reason, 0)


def _classify(value: float, threshold: tuple[float, float]) -> str:
    if not np.isfinite(value):
        return "n/a"
    if value >= threshold[1]:
        return "stiction"
    if value <= threshold[0]:
        return "no_stiction"
    return "n/a"


def _clean(name: str, x: ArrayLike, n_min: int = 50) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise InputError(f"{name} must be 1-D, got shape {a.shape}")
    ok = np.isfinite(a)
    if ok.sum() < n_min:
        raise InsufficientData(f"{name} must have >= {n_min} finite samples, got {int(ok.sum())}")
    # Gaps: linear interpolation keeps the cycle shapes; NaN runs are rare
    # after ingest's checks and a few samples do not move these figures.
    a = fill_gaps(a, name)
    return a - a.mean()


def _smooth(x: np.ndarray, w: int) -> np.ndarray:
    """Centred moving average of odd width ``w`` (edges use shorter windows)."""
    if w <= 1:
        return x
    w = int(w) | 1
    c = np.cumsum(np.concatenate(([0.0], x)))
    n = x.size
    h = w // 2
    lo = np.clip(np.arange(n) - h, 0, n)
    hi = np.clip(np.arange(n) + h + 1, 0, n)
    return (c[hi] - c[lo]) / (hi - lo)


@numba.njit(cache=True)
def _crossings_hyst(x, h):  # pragma: no cover - compiled
    """Zero crossings with hysteresis ``h``: a crossing counts once x passes +-h."""
    n = x.shape[0]
    out = np.empty(n, dtype=np.int64)
    m = 0
    state = 0
    last_sign_change = 0
    for i in range(n):
        if i > 0 and (x[i] >= 0.0) != (x[i - 1] >= 0.0):
            last_sign_change = i
        if x[i] > h:
            if state == -1:
                out[m] = last_sign_change
                m += 1
            state = 1
        elif x[i] < -h:
            if state == 1:
                out[m] = last_sign_change
                m += 1
            state = -1
    return out[:m]


@numba.njit(cache=True)
def _area_ratios(ae, cr):  # pragma: no cover - compiled
    """A1 / A2 of |e| per half cycle between crossings cr (NaN when too short)."""
    m = cr.shape[0] - 1
    out = np.full(max(m, 0), np.nan)
    for i in range(m):
        a, b = cr[i], cr[i + 1]
        if b - a < 4:
            continue
        k = a
        for j in range(a, b):
            if ae[j] > ae[k]:
                k = j
        a1 = 0.0
        for j in range(a, k + 1):
            a1 += ae[j]
        a2 = 0.0
        for j in range(k, b):
            a2 += ae[j]
        if a2 > 0:
            out[i] = a1 / a2
    return out


@numba.njit(cache=True)
def _flatness(ae, cr):  # pragma: no cover - compiled
    """mean |e| / max |e| per half cycle (1 for a square wave, 2/pi for a sine)."""
    m = cr.shape[0] - 1
    out = np.full(max(m, 0), np.nan)
    for i in range(m):
        a, b = cr[i], cr[i + 1]
        if b - a < 4:
            continue
        mx = 0.0
        sm = 0.0
        for j in range(a, b):
            sm += ae[j]
            if ae[j] > mx:
                mx = ae[j]
        if mx > 0:
            out[i] = sm / (b - a) / mx
    return out


def half_cycles(x: np.ndarray, hysteresis: float) -> np.ndarray:
    """Indices of the zero crossings of ``x`` that bound its half cycles.

    A crossing is counted only once ``x`` has travelled beyond ``+-hysteresis``
    on the new side, so noise riding on a crossing does not split a half cycle.

    Parameters
    ----------
    x : ndarray
        Mean-free signal.
    hysteresis : float
        Noise band (same units as ``x``).

    Returns
    -------
    ndarray of int
        Sample indices of the crossings, increasing.
    """
    return _crossings_hyst(np.ascontiguousarray(x, dtype=float), float(hysteresis))


def _smoothing_width(period_samples: float | None) -> int:
    if period_samples is None or not np.isfinite(period_samples):
        return 3
    return int(max(1, round(period_samples / 25.0)))


def _hysteresis(xs: np.ndarray, x: np.ndarray, w: int) -> float:
    # A quarter of the smoothed signal's std (far below a cycle's amplitude),
    # but never inside the noise left after smoothing over w samples.
    noise = float(np.std(x - xs)) / np.sqrt(max(w, 1))
    return max(0.25 * float(np.std(xs)), 2.0 * noise)


def controller_phase(op: np.ndarray, error: np.ndarray, period_samples: float) -> float:
    """Phase (degrees) of the loop's PI controller at the oscillation frequency.

    Parameters
    ----------
    op, error : ndarray
        Controller output and control error (sp - pv).
    period_samples : float
        Oscillation period in samples.

    Returns
    -------
    float
        ``angle(C(e^{j w}))`` in degrees, in [-90, 0] for a PI controller
        (-90: integral action dominates); NaN when the fit is meaningless.

    Notes
    -----
    The velocity form of a PI controller, ``dop[k] = Kc de[k] + Ki e[k]``, is
    fitted by least squares (``Kc``, ``Ki`` per sample). At ``w = 2 pi / P``
    ``C = Kc + Ki / (1 - e^{-j w})``. Horch's cross-correlation test measures
    the OP-PV phase, which is the controller's phase plus 180 degrees for any
    oscillation the controller sees: it separates stiction from other causes
    only when the controller is not integral-dominant at the cycle's frequency.
    """
    u = np.asarray(op, dtype=float)
    e = np.asarray(error, dtype=float)
    ok = np.isfinite(u) & np.isfinite(e)
    if ok.sum() < 50 or not np.isfinite(period_samples) or period_samples <= 2:
        return float("nan")
    du = np.diff(u)
    de = np.diff(e)
    ek = e[1:]
    m = np.isfinite(du) & np.isfinite(de) & np.isfinite(ek)
    a = np.column_stack((de[m], ek[m]))
    if a.shape[0] < 20 or np.linalg.matrix_rank(a) < 2:
        return float("nan")
    (kc, ki), *_ = np.linalg.lstsq(a, du[m], rcond=None)
    w = 2.0 * np.pi / period_samples
    c = kc + ki / (1.0 - np.exp(-1j * w))
    if not np.isfinite(c) or abs(c) == 0:
        return float("nan")
    # A reverse-acting controller flips both signs; the phase of interest is
    # that of the magnitude-preserving PI, so fold it into [-180, 0].
    ph = float(np.degrees(np.angle(c if kc >= 0 else -c)))
    return ph


# --------------------------------------------------------------------------- Horch 1999


def horch_xcorr(
    op: np.ndarray,
    pv: np.ndarray,
    *,
    period_samples: float | None = None,
    integrating: bool = False,
    controller_phase_deg: float | None = None,
    max_integral_phase: float = 60.0,
    threshold: tuple[float, float] = (1.0 / 3.0, 2.0 / 3.0),
) -> Discrimination:
    """Horch's cross-correlation test (Horch 1999; thesis eq. 4.1).

    Parameters
    ----------
    op, pv : ndarray
        Controller output and process variable of an oscillating loop.
    period_samples : float, optional
        Oscillation period in samples; bounds the lags searched (default n / 4).
    integrating : bool
        The test holds for self-regulating processes only; for an integrating
        process it returns "n/a".
    controller_phase_deg : float, optional
        Phase of the controller at the oscillation frequency
        (:func:`controller_phase`). When integral action dominates
        (``|phase| > max_integral_phase``) any oscillation shows a
        quarter-period shift and the test returns "n/a".
    max_integral_phase : float
        See ``controller_phase_deg`` (degrees).
    threshold : (float, float)
        Bounds on ``dphi / pi``: even below the first, odd above the second
        (Horch's pi/3 and 2 pi/3).

    Returns
    -------
    Discrimination
        ``value`` is the phase figure ``dphi / pi = |tau_r - tau_l| / (tau_r + tau_l)``
        where ``tau_l``, ``tau_r`` are the distances from lag 0 to the first
        sign change of the cross-correlation on either side.

    Notes
    -----
    With a sticky valve in a self-regulating loop PV is square-like and OP (the
    integral of the error) triangular: they are a quarter period apart, so the
    cross-correlation is odd about lag 0 (one sign change at lag ~0, the other
    half a period away; figure near 1). An external disturbance or an
    aggressive controller makes OP mirror PV: an even cross-correlation with
    its extremum at lag 0 and symmetric sign changes (figure near 0).

    References
    ----------
    Horch, A. (1999). A simple method for detection of stiction in control
    valves. Control Engineering Practice 7, 1221-1231.

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(2000)
    >>> pv = np.sign(np.sin(2 * np.pi * t / 100))
    >>> op = np.cumsum(-pv) * 0.01
    >>> horch_xcorr(op, pv, period_samples=100).says
    'stiction'
    """
    test = "horch_xcorr"
    if integrating:
        return _na(test, threshold, "not defined for integrating processes (Horch 1999)")
    u = _clean("op", op)
    y = _clean("pv", pv)
    if controller_phase_deg is not None and np.isfinite(controller_phase_deg) and (
        abs(controller_phase_deg) > max_integral_phase
    ):
        return _na(test, threshold, f"controller is integral-dominant at the cycle "
                   f"(phase {controller_phase_deg:.0f} deg): any oscillation gives an odd "
                   "cross-correlation")
    if u.size != y.size:
        raise InputError(f"op and pv must have the same length, got {u.size} and {y.size}")
    n = u.size
    if np.std(u) == 0 or np.std(y) == 0:
        return _na(test, threshold, "op or pv is constant: no cross-correlation")
    maxlag = int(min(n // 2, max(10, 1.5 * period_samples))) if period_samples else n // 4
    # FFT cross-correlation r_uy(tau) = sum u(k) y(k + tau), normalised at lag 0
    # by the product of norms (eq. 4.1 up to the normalisation, sign-preserving).
    nfft = 1 << int(np.ceil(np.log2(2 * n)))
    cu = np.fft.rfft(u, nfft)
    cy = np.fft.rfft(y, nfft)
    r = np.fft.irfft(np.conj(cu) * cy, nfft)
    r = np.concatenate((r[-maxlag:], r[: maxlag + 1])) / (np.linalg.norm(u) * np.linalg.norm(y))
    i0 = maxlag
    s0 = np.sign(r[i0]) if r[i0] != 0 else 1.0

    def first_change(side: np.ndarray) -> float:
        # side: r at lags 0, 1, 2 ... (or 0, -1, -2 ...); interpolated distance
        ch = np.nonzero(np.sign(side) != s0)[0]
        if ch.size == 0:
            return float("nan")
        k = int(ch[0])
        a, b = side[k - 1], side[k]
        return (k - 1) + (a / (a - b) if a != b else 0.5)

    tau_r = first_change(r[i0:])
    tau_l = first_change(r[i0::-1])
    if not (np.isfinite(tau_r) and np.isfinite(tau_l)) or tau_r + tau_l <= 0:
        return _na(test, threshold, "cross-correlation has no sign change within one period")
    value = abs(tau_r - tau_l) / (tau_r + tau_l)
    says = _classify(value, threshold)
    shape = {"stiction": "odd (quarter-period shift)", "no_stiction": "even (extremum at lag 0)",
             "n/a": "neither odd nor even"}[says]
    reason = (f"OP-PV cross-correlation is {shape}: sign changes at lags -{tau_l:.1f} and "
              f"+{tau_r:.1f} samples, phase figure {value:.2f}")
    return Discrimination(test, float(value), threshold, says, reason, 2)


# --------------------------------------------------------------------------- Singhal 2005


def area_ratio(
    error: np.ndarray,
    *,
    period_samples: float | None = None,
    integrating: bool = False,
    threshold: tuple[float, float] = (1.15, 1.3),
    min_half_cycles: int = 3,
    max_flatness: float = 0.66,
) -> Discrimination:
    """Singhal & Salsbury's area ratio R = A1 / A2 (2005; thesis chapter 2).

    Parameters
    ----------
    error : ndarray
        Control error (sp - pv, or pv about its mean).
    period_samples : float, optional
        Oscillation period in samples; sets the light smoothing (1/25 period).
    integrating : bool
        The test assumes a self-regulating process with a monotone step
        response; an integrating process returns "n/a".
    threshold : (float, float)
        R at or below the first says "no_stiction" (R ~ 1, sinusoid: aggressive
        control), at or above the second "stiction". Noise and the harmonics of
        linear loops scatter R of a sinusoidal error by about +-0.1 (simulated
        FOPDT and thesis loops with external sinusoids or aggressive tuning:
        0.65 - 1.12), hence 1.15 and 1.3.
    min_half_cycles : int
        Fewer complete half cycles give "n/a".
    max_flatness : float
        Half cycles whose mean |e| over peak |e| exceeds this (a sinusoid gives
        2/pi = 0.64) are flat-topped; there R ~ 1 is not evidence against
        stiction (the plateau's peak position is set by noise) and says "n/a".

    Returns
    -------
    Discrimination
        ``value`` is the median R over the complete half cycles.

    Notes
    -----
    For each half cycle of the error between two zero crossings, A1 is the
    area of |e| from the crossing to the peak and A2 from the peak to the next
    crossing. A sinusoid gives R = 1. Behind a sticky valve the error follows
    the exponential rise and decay of the process after each slip: it jumps
    away from zero, plateaus, and crosses back fast after the next slip, so the
    area before the peak outweighs the area after it (R > 1).

    References
    ----------
    Singhal, A. & Salsbury, T. I. (2005). A simple method for detecting valve
    stiction in oscillating control loops. J. Process Control 15, 371-382.
    """
    test = "area_ratio"
    if integrating:
        return _na(test, threshold, "not defined for integrating processes (Singhal 2005)")
    e = _clean("error", error)
    w = _smoothing_width(period_samples)
    es = _smooth(e, w)
    cr = half_cycles(es, _hysteresis(es, e, w))
    if cr.size < min_half_cycles + 1:
        return _na(test, threshold, f"only {max(cr.size - 1, 0)} complete half cycles of the error")
    ae = np.abs(es)
    ratios = _area_ratios(ae, cr)
    flat = _flatness(ae, cr)
    ok = np.isfinite(ratios)
    ratios, flat = ratios[ok], flat[ok]
    if len(ratios) < min_half_cycles:
        return _na(test, threshold, f"only {len(ratios)} usable half cycles of the error")
    value = float(np.median(ratios))
    flatness = float(np.median(flat))
    says = _classify(value, threshold)
    reason = (f"error half cycles have median area ratio R = A1/A2 = {value:.2f} over "
              f"{len(ratios)} half cycles (1 for a sinusoid, > 1 for stick-slip)")
    if says == "no_stiction" and flatness > max_flatness:
        # Flat-topped (square-like) half cycles: noise decides where the peak
        # of the plateau falls, so R ~ 1 says nothing about the shape.
        says = "n/a"
        reason += (f"; but the half cycles are flat-topped (mean/peak {flatness:.2f} > "
                   f"{max_flatness:.2f}, a sinusoid gives 2/pi = 0.64): R cannot rule stiction out")
    return Discrimination(test, value, threshold, says, reason, len(ratios))


# --------------------------------------------------------------------------- Rossi & Scali 2005


def _shape_bank(m: int, n_tau: int = 10, n_peak: int = 9) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Unit shapes on m points of one half cycle: sine, triangles, relays (rows)."""
    s = (np.arange(m) + 0.5) / m  # position in the half cycle, 0..1
    # Sine with a free phase (sin and cos terms): the zero crossings that cut
    # the half cycles are noisy, and the triangles' free peak gets the same slack.
    sine = np.vstack((np.sin(np.pi * s), np.cos(np.pi * s)))
    p = np.linspace(0.1, 0.9, n_peak)[:, None]
    tri = np.where(s[None, :] <= p, s[None, :] / p, (1.0 - s[None, :]) / (1.0 - p))
    # First-order response to a relay (square wave), between two zero crossings
    # of the output: rises as 1 - exp(-s/tau) until the relay flips at
    # s = 1 - sz, then decays to zero at s = 1 (sz = tau ln(1 + tanh(1/(2 tau)))
    # after the flip, in half-period units).
    tau = np.geomspace(0.03, 0.4, n_tau)[:, None]
    m_amp = np.tanh(1.0 / (2.0 * tau))
    sz = tau * np.log1p(m_amp)
    half = 1.0 - sz  # relay flip position in this half cycle, rescaled below
    # Rescale so the crossing-to-crossing half cycle maps to s in [0, 1]:
    # total duration in half-period units is 1 (crossing to crossing).
    t = s[None, :]
    up = 1.0 - np.exp(-t / tau)
    down = -1.0 + (1.0 + m_amp) * np.exp(-(t - half) / tau)
    relay = np.where(t <= half, up, down)
    relay /= np.max(np.abs(relay), axis=1, keepdims=True)
    return sine, tri, relay


def curve_fit_index(
    pv: np.ndarray,
    *,
    period_samples: float | None = None,
    threshold: tuple[float, float] = (-0.21, 0.21),
    min_half_cycles: int = 2,
) -> Discrimination:
    """Rossi & Scali's curve-fit (relay) stiction index (2005).

    Parameters
    ----------
    pv : ndarray
        Process variable of an oscillating loop.
    period_samples : float, optional
        Oscillation period in samples; sets the light smoothing (1/25 period).
    threshold : (float, float)
        The paper's uncertainty band: SI <= -0.21 says no stiction, SI >= 0.21
        stiction.
    min_half_cycles : int
        Fewer complete half cycles give "n/a".

    Returns
    -------
    Discrimination
        ``value`` is ``SI = (E_sin - E_st) / (E_sin + E_st)`` where ``E_sin`` is
        the mean squared error of the best sinusoid and ``E_st`` the smaller of
        the best triangle and first-order-relay fits, summed over half cycles.

    Notes
    -----
    Behind a sticky valve PV is the response of the process to a relay-like
    valve position: square-like (first-order relay response) for a
    self-regulating process, triangular for an integrating one. An external
    sinusoid or an aggressive controller gives a near-sinusoidal PV.

    References
    ----------
    Rossi, M. & Scali, C. (2005). A comparison of techniques for automatic
    detection of stiction: simulation and application to industrial data.
    J. Process Control 15, 505-514.
    """
    return _curve_fit(pv, period_samples, threshold, min_half_cycles, "curve_fit_index", "pv", "PV")


def op_curve_fit_index(
    op: np.ndarray,
    *,
    period_samples: float | None = None,
    integrating: bool = False,
    threshold: tuple[float, float] = (-0.21, 0.21),
    min_half_cycles: int = 2,
) -> Discrimination:
    """He et al.'s curve-fit stiction index on the controller output (2007).

    Parameters
    ----------
    op : ndarray
        Controller output of an oscillating loop.
    period_samples : float, optional
        Oscillation period in samples; sets the light smoothing (1/25 period).
    integrating : bool
        For an integrating process the triangle is in PV, not in OP (He et al.
        fit PV there, as :func:`curve_fit_index` does): "n/a".
    threshold : (float, float)
        SI <= the first says no stiction, >= the second stiction (the same
        uncertainty band as :func:`curve_fit_index`).
    min_half_cycles : int
        Fewer complete half cycles give "n/a".

    Returns
    -------
    Discrimination
        ``value`` is ``SI = (E_sin - E_st) / (E_sin + E_st)`` of OP's half
        cycles (the same shape bank as :func:`curve_fit_index`).

    Notes
    -----
    Behind a sticky valve on a self-regulating process PV is square-like, so
    the control error is nearly constant between slips and the PI controller's
    integral ramps OP: a triangular OP. An external sinusoid (or any linear
    cycle) passes through the linear controller as a sinusoid. OP is the
    controller's own record, free of the process lag and measurement noise
    that round PV, which is why He et al. fit it rather than PV.

    References
    ----------
    He, Q. P., Wang, J., Pottmann, M. & Qin, S. J. (2007). A curve fitting
    method for detecting valve stiction in oscillating control loops. Ind. Eng.
    Chem. Res. 46, 4549-4560.
    """
    test = "op_curve_fit"
    if integrating:
        return _na(test, threshold, "integrating process: the triangle is in PV, not OP (He et al. 2007)")
    return _curve_fit(op, period_samples, threshold, min_half_cycles, test, "op", "OP")


def _curve_fit(x: np.ndarray, period_samples: float | None, threshold: tuple[float, float],
               min_half_cycles: int, test: str, name: str, what: str,
               shapes: np.ndarray | None = None) -> Discrimination:
    """Sine against triangle/relay fits of x's half cycles (Rossi & Scali 2005; He et al. 2007).

    ``shapes`` (rows: unit shapes on 32 points) replaces the triangle/relay bank.
    """
    y = _clean(name, x)
    w = _smoothing_width(period_samples)
    ys = _smooth(y, w)
    cr = half_cycles(ys, _hysteresis(ys, y, w))
    if cr.size < min_half_cycles + 1:
        return _na(test, threshold, f"only {max(cr.size - 1, 0)} complete half cycles of {what}")
    a0, b0 = cr[:-1], cr[1:]
    keep = (b0 - a0) >= 6
    a0, b0 = a0[keep], b0[keep]
    k = int(a0.size)
    if k < min_half_cycles:
        return _na(test, threshold, f"only {k} usable half cycles of {what}")
    # Every half cycle resampled to M points (vectorised linear interpolation):
    # the shapes, not the sample counts, are compared, and one bank serves all.
    M = 32
    pos = a0[:, None] + (b0 - a0 - 1)[:, None] * np.linspace(0.0, 1.0, M)[None, :]
    i0 = np.floor(pos).astype(np.int64)
    i1 = np.minimum(i0 + 1, ys.size - 1)
    fr = pos - i0
    Y = ys[i0] * (1.0 - fr) + ys[i1] * fr
    sine, tri, relay = _shape_bank(M)
    q, _ = np.linalg.qr(sine.T)  # orthonormal sin/cos basis
    yy = np.einsum("ij,ij->i", Y, Y)
    proj = Y @ q
    e_sin_k = (yy - np.einsum("ij,ij->i", proj, proj)) / M
    kind = "triangle/relay" if shapes is None else "trapezoid"
    if shapes is None:
        shapes = np.vstack((tri, relay))
    g = Y @ shapes.T
    nn = np.einsum("ij,ij->i", shapes, shapes)
    e_st_k = np.min(yy[:, None] - g * g / nn[None, :], axis=1) / M
    e_sin = float(np.sum(np.maximum(e_sin_k, 0.0)))
    e_st = float(np.sum(np.maximum(e_st_k, 0.0)))
    if e_sin + e_st <= 0:
        return _na(test, threshold, f"{what} half cycles fit every shape exactly")
    value = (e_sin - e_st) / (e_sin + e_st)
    says = _classify(value, threshold)
    reason = (f"{what} half cycles: sinusoid fit error {e_sin / k:.3g}, {kind} fit error "
              f"{e_st / k:.3g} over {k} half cycles: SI = {value:.2f}")
    return Discrimination(test, float(value), threshold, says, reason, k)


# --------------------------------------------------------------------------- integrating loops


def _trapezoid_bank(m: int, n_knot: int = 12) -> np.ndarray:
    """Unit trapezoids on m points of a half cycle: a ramp up to s = p1, flat to p2, down to 0.

    The triangles (p1 = p2) are included; rows are shapes.
    """
    s = (np.arange(m) + 0.5) / m
    knots = np.linspace(0.04, 0.96, n_knot)
    p1, p2 = np.meshgrid(knots, knots, indexing="ij")
    keep = p2 >= p1
    p1, p2 = p1[keep][:, None], p2[keep][:, None]
    up = s[None, :] / p1
    down = (1.0 - s[None, :]) / (1.0 - p2)
    return np.minimum(np.minimum(up, down), 1.0)


def level_curve_fit_index(
    pv: np.ndarray,
    *,
    period_samples: float,
    threshold: tuple[float, float] = (0.03, 0.21),
    min_half_cycles: int = 2,
) -> Discrimination:
    """Piecewise-linear (trapezoid) against sine fit of PV's half cycles of an integrating loop.

    Parameters
    ----------
    pv : ndarray
        Process variable (level) of an oscillating integrating loop.
    period_samples : float
        Oscillation period in samples.
    threshold : (float, float)
        SI <= the first says no stiction, >= the second stiction. Asymmetric
        because the trapezoid family holds near-sinusoidal shapes: a sine beats
        the best trapezoid only narrowly (measured on the level sweep's
        oscillating loops: linear loops under sinusoidal loads median SI -0.13,
        72 of 117 at <= -0.05; sticky loops never below +0.088; on a separate
        set of 190 oscillating simulated level loops -- other gains, dead
        times, tunings, Kano and Choudhury valves -- sticky SI >= +0.07, linear
        loops under sinusoidal loads up to +0.19, so the no-stiction side ends
        at +0.03).
    min_half_cycles : int
        Fewer complete half cycles give "n/a".

    Returns
    -------
    Discrimination
        ``value`` is ``SI = (E_sin - E_pl) / (E_sin + E_pl)``
        (test ``"level_curve_fit"``), ``E_pl`` the error of the best trapezoid.

    Notes
    -----
    Behind an integrating process the valve sets PV's rate of change: a sticky
    valve holds its position between slips, so PV is piecewise linear, ramps
    with a kink at each slip (a trapezoid per half cycle when the valve slips
    to a middle position and again past it, a triangle when it slips once),
    while a linear loop under a sinusoidal load gives a sinusoidal PV. The
    Rossi & Scali (2005) idea with the shape the integrator makes. The light
    smoothing (1/25 period) is kept: heavier smoothing (1/12, 1/8) rounds
    noise into kinks and was measured to call noisy sinusoids trapezoids. The fit
    errors keep their noise floor: subtracting an estimate of it was measured
    to tip noisy sinusoidal level loops towards the trapezoid (the larger bank
    fits more of the noise), so noise only pulls SI towards the uncertain band.

    References
    ----------
    Rossi, M. & Scali, C. (2005). J. Process Control 15, 505-514.
    """
    test = "level_curve_fit"
    _clean("pv", pv)
    if period_samples is None or not np.isfinite(period_samples) or period_samples < 12:
        return _na(test, threshold, "no usable oscillation period for PV's half cycles")
    return _curve_fit(pv, period_samples, threshold, min_half_cycles, test, "pv", "PV",
                      shapes=_TRAPEZOIDS)


_TRAPEZOIDS = _trapezoid_bank(32)


def level_kink_kurtosis(
    pv: np.ndarray,
    *,
    period_samples: float,
    no_stiction_below: float = 1.9,
    z: float = 2.0,
    min_periods: float = 2.0,
) -> Discrimination:
    """Kurtosis of PV's curvature at a twelfth of the cycle, for an integrating loop.

    Parameters
    ----------
    pv : ndarray
        Process variable (level) of an oscillating integrating loop.
    period_samples : float
        Oscillation period in samples (sets the scale w = period / 12).
    no_stiction_below : float
        Kurtosis at or below this says no stiction (a sinusoid's curvature has
        kurtosis 1.5, Gaussian noise 3). Not higher: ramps with a flat between
        them (a valve slipping to a middle stop) put the kinks a quarter period
        apart, and that dense pulse train reads about 2.2 (measured).
    z : float
        Standard errors by which the kurtosis must exceed the Gaussian 3 to say
        stiction (the result's ``threshold[1]`` is that kurtosis, 3 + z se).
    min_periods : float
        Fewer periods in the record give "n/a".

    Returns
    -------
    Discrimination
        ``value`` is the kurtosis ``m4 / m2^2`` of ``c(t) = ys(t+w) - 2 ys(t) +
        ys(t-w)``, ys the w-sample moving average of PV (test
        ``"level_kink_kurtosis"``).

    Notes
    -----
    Physics: behind an integrating process a stuck valve holds the flow
    imbalance, so PV ramps at a constant slope and its curvature is zero; a
    slip changes the slope in a step, a kink. So ``c`` (PV's curvature at
    scale w) of a sticky level loop is zero between short pulses at the slips:
    a peaked, heavy-tailed distribution (kurtosis above the Gaussian 3). A
    sinusoidal load makes PV and its curvature sinusoidal, whose values pile up
    at the crests (the arcsine distribution, kurtosis 1.5). Noise alone is
    Gaussian (3), so noise pulls both towards the undecided middle and never
    makes the stiction side: that needs the kurtosis above 3 by ``z`` of its
    standard errors ``sqrt(24 / N)``, N the independent values of ``c``
    (about one per 2 w samples). The idea of Horch and Isaksson's test for
    integrating processes (the distribution of PV's filtered second
    derivative: a single peak for a sticky valve, two for a sinusoid), with
    the fourth moment in place of their fit of the distribution. The curvature does not use the half cycles, so it is a
    property apart from :func:`level_curve_fit_index`'s shape fit.

    References
    ----------
    Horch, A., Isaksson, A.J. (2001). Detection of valve stiction in
    integrating processes. Proc. European Control Conference, Porto.
    Horch, A. (2000). Condition monitoring of control loops. PhD thesis, KTH
    Stockholm (thesis reference [19]).

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(2000)
    >>> tri = 2 * np.abs((t / 200.0) % 1.0 - 0.5)  # triangular level
    >>> level_kink_kurtosis(tri, period_samples=200.0).says
    'stiction'
    >>> level_kink_kurtosis(np.sin(2 * np.pi * t / 200.0), period_samples=200.0).says
    'no_stiction'
    """
    test = "level_kink_kurtosis"
    threshold = (float(no_stiction_below), float("nan"))
    y = _clean("pv", pv)
    if period_samples is None or not np.isfinite(period_samples) or period_samples < 24:
        return _na(test, threshold, "no usable oscillation period for PV's curvature")
    if y.size < min_periods * period_samples:
        return _na(test, threshold, f"fewer than {min_periods:g} periods of PV")
    w = int(max(2, round(period_samples / 12.0)))
    c0 = np.concatenate(([0.0], np.cumsum(y)))
    ys = (c0[w:] - c0[:-w]) / w
    c = ys[2 * w:] - 2.0 * ys[w:-w] + ys[: -2 * w]
    c = c - c.mean()
    m2 = float(np.mean(c * c))
    if c.size < 8 * w or m2 <= 0:
        return _na(test, threshold, "PV's curvature is constant")
    kurt = float(np.mean(c**4) / (m2 * m2))
    n_ind = c.size / (2.0 * w)
    se = float(np.sqrt(24.0 / n_ind))
    threshold = (float(no_stiction_below), 3.0 + z * se)
    says = _classify(kurt, threshold)
    reason = (f"PV's curvature at {w} samples has kurtosis {kurt:.2f} (noise alone 3 +- {se:.2f}, "
              f"stiction from {threshold[1]:.2f}): " + {"stiction": "kinks between straight ramps (a valve holding the flow, then slipping)",
                                 "no_stiction": "sinusoidal curvature (a smooth swing, not ramps and kinks)",
                                 "n/a": "between a sinusoid (1.5) and kinks"}[says])
    return Discrimination(test, kurt, threshold, says, reason, int(round(y.size / period_samples * 2)))


def linear_relation(
    op: ArrayLike,
    error: ArrayLike,
    period_samples: float | None = None,
    *,
    threshold: float = 0.95,
    power_share: float = 0.9,
    min_cycles: float = 2.0,
    static_r2: float = 0.99,
    swing_coherence: float = 0.75,
) -> Discrimination:
    """OP and PV moving together as one linear relation: a witness against stiction.

    Parameters
    ----------
    op, error : array_like
        Controller output and control error ``sp - pv`` (gaps interpolated; at
        a constant setpoint the error is PV turned upside down, and with
        setpoint steps the controller's relation is to the error, not to PV).
    period_samples : float, optional
        The loop's cycle (regular oscillation or slow swing); sets the Welch
        segment length (at least four cycles per segment, at least 256
        samples, at least 8 segments where the record allows).
    threshold : float
        Both figures must reach it for "no_stiction".
    min_cycles : float
        Cycles the record must hold (else "n/a": over one long swing any two
        signals that follow it draw a line), unless OP is a static copy of the
        error, line R^2 >= ``static_r2`` (proportional-only control: a PI's
        integral action lags a quarter period, R^2 1 / (1 + r^2) with r its
        share at the swing, so 0.99 leaves r <= 0.1), or OP in phase with the
        error at the swing's frequencies, in-phase coherence >= ``swing_coherence``
        (averaging level control: a PI whose proportional action dominates at
        the swing, ``Re^2 / |C|^2 = 1 / (1 + 1 / (w Ti)^2)``, so 0.75 means
        ``w Ti >= 1.7``; a stuck valve's swing is the integral action ramping
        OP while PV holds, OP in quadrature with the error: 0.03-0.28 measured
        on the development family's sticky swings under 2 cycles, offsets
        11000-13000, against 0.86-1.0 on a third of its averaging ones). The
        figure reads the controller (its proportional share at the swing), not
        the valve: on an integrating process a sticky valve behind such a PI
        ramps PV rather than holding it, and is read the same, so
        :func:`engine.diagnose.diagnose` reads it only on loops not declared
        level, with a recorded setpoint.
    power_share : float
        The loop's frequencies: the bins holding this share of the error's
        power (largest first).

    Returns
    -------
    Discrimination
        ``value`` is the smaller of the straight line's R^2 in the PV-OP plane
        and the in-phase magnitude-squared coherence at the loop's
        frequencies; "no_stiction" at ``threshold`` or above, else "n/a"
        (never "stiction": an ellipse is what any PI loop draws).

    Notes
    -----
    A sticky valve makes PV hold while OP travels through the band: the PV-OP
    plane shows horizontal bands joined by steep flanks, and at the loop's
    frequencies OP and PV are no longer one linear, zero-phase relation. Where
    OP follows PV in phase all the time (proportional-only or averaging level
    control, ``OP = bias - Kc (SP - PV)``: a straight line in the PV-OP plane)
    no hold can be read from these two signals, so stick-slip counters and
    shape tests are reading the controller, not the valve. The coherence is
    the power-weighted mean over the loop's frequencies of
    ``Re(P_xy)^2 / (P_xx P_yy)`` (the in-phase part of the magnitude-squared
    coherence, Welch's estimate, ``scipy.signal.csd``): a PI controller's
    integral action gives a 90 deg phase at slow cycles, an ellipse, which
    the plain magnitude-squared coherence would not tell from a line (in
    closed loop with a constant setpoint OP is a linear filter of PV, so its
    magnitude-squared coherence is near 1 at every frequency).

    Examples
    --------
    >>> import numpy as np
    >>> rng = np.random.default_rng(0)
    >>> pv = np.cumsum(rng.normal(size=4000)) * 0.05
    >>> linear_relation(50 - 2.0 * pv, -pv).says
    'no_stiction'
    """
    x = _clean("op", op)
    y = _clean("error", error)
    if x.size != y.size:
        raise InputError(f"op and error must have the same length, got {x.size} and {y.size}")
    thr = (float(threshold), float("inf"))
    # The loop's frequencies, not the measurement noise: a large gain passes
    # PV's white noise into OP sample by sample, a line that says nothing of
    # the valve, so both are smoothed over a tenth of the cycle first.
    w = (int(max(4, round(period_samples / 10.0)))
         if period_samples is not None and np.isfinite(period_samples) else 10)
    x, y = _smooth(detrend(x), w)[w:-w], _smooth(detrend(y), w)[w:-w]
    sx, sy = float(np.std(x)), float(np.std(y))
    if not (sx > 0 and sy > 0):
        return _na("linear_relation", thr, "OP or the control error does not move: no relation to read")
    n = x.size
    xc, yc = x - x.mean(), y - y.mean()
    sxy, sxx, syy = float(xc @ yc), float(xc @ xc), float(yc @ yc)
    r2 = sxy * sxy / (sxx * syy) if sxx > 0 and syy > 0 else 0.0
    cyc = 4.0 * period_samples if period_samples is not None and np.isfinite(period_samples) else 256.0
    nperseg = int(min(max(256.0, cyc), max(64, n // 8)))
    nperseg = min(nperseg, n)
    _, pxx, pyy, pxy = welch_spectra(x, y, nperseg=nperseg)  # scipy's csd / welch numbers, vectorised
    order = np.argsort(pyy)[::-1]
    keep = order[: int(np.searchsorted(np.cumsum(pyy[order]) / pyy.sum(), power_share)) + 1]
    den = pxx[keep] * pyy[keep]
    ok = den > 0
    coh = np.where(ok, np.real(pxy[keep]) ** 2 / np.where(ok, den, 1.0), 0.0)
    msc = float(np.sum(coh * pyy[keep]) / np.sum(pyy[keep]))
    if period_samples is not None and np.isfinite(period_samples) and n < min_cycles * period_samples:
        # One long swing makes any two signals that follow it a line, up to
        # the integral action's quarter-period lag: only OP a static copy of
        # the error (R^2 >= static_r2: integral action under a tenth of the
        # proportional at the swing) is read, proportional-only control; or
        # OP in phase with the error at the swing's frequencies (averaging
        # control: the lag is the integral action's, and a stuck valve's
        # swing is all integral action, OP in quadrature with the error).
        if r2 >= static_r2:
            return Discrimination("linear_relation", r2, thr, "no_stiction",
                                  f"OP a static copy of the control error over the record (line R^2 {r2:.3f}): "
                                  "proportional-only control, so no hold of PV while OP travels can be read "
                                  "here", 1)
        if msc >= swing_coherence:
            return Discrimination("linear_relation", msc, (float(swing_coherence), float("inf")), "no_stiction",
                                  f"OP in phase with the control error at the swing's frequencies (in-phase "
                                  f"coherence {msc:.2f}, line R^2 {r2:.2f}): proportional action moves OP as PV "
                                  "moves (averaging control), not integral action ramping OP while PV holds as "
                                  "behind a stuck valve", 1)
        return _na("linear_relation", thr, f"the record holds under {min_cycles:g} cycles of "
                   f"{period_samples:.0f} samples: too few to show OP following PV all the time "
                   f"(in-phase coherence {msc:.2f})")
    value = min(r2, msc)
    says = "no_stiction" if value >= threshold else "n/a"
    why = (f"PV-OP a straight line (R^2 {r2:.2f}) and in phase at the loop's frequencies "
           f"(coherence {msc:.2f}): OP follows PV as one linear relation, so no hold of PV while OP "
           "travels can be read here (proportional-only or averaging control)"
           if says == "no_stiction" else
           f"PV-OP not one in-phase linear relation (line R^2 {r2:.2f}, in-phase coherence {msc:.2f})")
    return Discrimination("linear_relation", value, thr, says, why, int(n // nperseg))


@dataclass(frozen=True)
class StepReading(Discrimination):
    """:class:`Discrimination` of the setpoint steps, with the count behind it.

    Attributes
    ----------
    readable : int
        Setpoint steps large against PV's spread before them.
    answered : int
        Of those, the steps PV covered ``fraction`` of before the next one.
    ignored : int
        Readable steps PV never answered while OP travelled through them.
    """

    readable: int = 0
    answered: int = 0
    ignored: int = 0

    @property
    def unanswered(self) -> bool:
        """PV answers none of three or more readable setpoint steps, at most one
        in four, while OP travels through them: a valve stuck for good or a dead
        transmitter (issue 17 class 4), not a loop whose valve can be judged."""
        return self.readable >= 3 and self.answered * 4 <= self.readable and self.ignored * 2 >= self.readable


def setpoint_step_response(
    op: ArrayLike,
    pv: ArrayLike,
    sp: ArrayLike,
    *,
    fraction: float = 0.25,
    min_step_sigmas: float = 4.0,
    late_factor: float = 3.0,
    min_late: int = 2,
    creep_sigmas: float = 4.0,
) -> StepReading:
    """The setpoint steps read as bench tests: how long PV waits, and how far OP travels meanwhile.

    Parameters
    ----------
    op, pv, sp : array_like
        Controller output, process value and setpoint (gaps interpolated).
    fraction : float
        PV has answered a step once it has covered this share of it.
    min_step_sigmas : float
        Steps smaller than this many standard deviations of PV before them
        are not read (the answer would be lost in the noise).
    late_factor : float
        A step is answered late when its wait exceeds this many times the
        shortest wait of the record (plus two smoothing windows).
    min_late : int
        Late steps, each with OP creeping while PV held, for "stiction".
    creep_sigmas : float
        OP's travel during the late part of the wait must exceed this many OP
        noise deviations (OP creeping under integral action, not wander).

    Returns
    -------
    StepReading
        ``value`` is the median OP travel between a late step and PV's first
        move (a direct reading of S, % of OP: the valve moves only once OP
        has travelled through the band, thesis 3.4.2); "stiction" with
        ``min_late`` late steps, else "n/a" (never "no_stiction": where every
        kick clears the band a sticky loop answers alike too). ``n_cycles`` is
        the number of steps read.

    Notes
    -----
    Superposition: in a linear loop the time from a setpoint step to PV
    covering a fixed share of it is the same for every step, whatever its
    size or sign (the closed loop's step response scaled by the step).
    A sticky valve breaks it: where the proportional kick clears the band
    PV answers after the dead time, elsewhere PV stays flat while OP creeps
    under integral action until it has travelled S, so some steps are
    answered many times later than others (the sticky flow loops with
    setpoint steps and no limit cycle of issue 17: horizontal bands joined
    by steep flanks in the PV-OP plane). The shortest wait stands for the
    loop's own dead time and rise.
    """
    test = "sp_step_response"
    thr = (float(late_factor), float(late_factor))
    u = np.asarray(op, dtype=float)
    y = np.asarray(pv, dtype=float)
    r = np.asarray(sp, dtype=float)
    if not (u.size == y.size == r.size):
        raise InputError(f"op, pv and sp must have the same length, got {u.size}, {y.size}, {r.size}")
    if u.size < 50 or not (np.isfinite(r).all() and np.isfinite(y).all() and np.isfinite(u).all()):
        return StepReading(test, float("nan"), thr, "n/a", "no complete setpoint record to read steps from")
    sig_u = float(np.median(np.abs(np.diff(u))) / 0.6745 / np.sqrt(2.0))
    dr = np.abs(np.diff(r))
    # a step of the setpoint itself (a recorded SP is flat between steps, or
    # carries its own small noise); whether PV can show the answer is judged below
    k_all = np.flatnonzero(dr > max(10.0 * float(np.median(dr)), 1e-9 * max(1.0, float(np.ptp(y))))) + 1
    if k_all.size == 0:
        return StepReading(test, float("nan"), thr, "n/a", "no setpoint step in the record")
    w = 7  # PV smoothed over 7 samples: its noise /2.6, a flank still within 3 samples
    ys = _smooth(y, w)
    ends = np.append(k_all[1:], y.size)
    starts = np.insert(k_all[:-1], 0, 0)
    m = np.minimum(200, k_all - starts)
    ok = (m >= 5) & (ends - k_all >= 10)
    # PV's spread before each step (coloured noise and slow wander included: a
    # difference-based figure misses what a crossing time is jittered by)
    sig = float(np.median([np.std(y[k - mm:k]) for k, mm in zip(k_all[ok], m[ok], strict=True)])) if ok.any() else 0.0
    waits, travels, creeps = [], [], []
    readable = ignored = 0
    for k, k2, mm in zip(k_all[ok], ends[ok], m[ok], strict=True):
        d = float(r[k] - r[k - 1])
        if abs(d) < min_step_sigmas * sig:
            continue
        readable += 1
        ref = float(np.mean(y[k - mm:k]))
        moved = np.flatnonzero(np.sign(d) * (ys[k:k2] - ref) > max(fraction * abs(d), 2.0 * sig))
        if moved.size == 0:
            # not answered before the next step: nothing to time; OP winding
            # on meanwhile is a valve or transmitter that does not answer
            ignored += int(float(np.ptp(u[k - 1:k2])) > creep_sigmas * max(sig_u, 1e-12))
            continue
        t = int(moved[0])
        waits.append(t)
        travels.append(abs(float(u[k + t] - u[k - 1])))
        creeps.append(abs(float(u[k + t] - u[min(k + 1, k + t)])))
    counts = {"n_cycles": len(waits), "readable": readable, "answered": len(waits), "ignored": ignored}
    if len(waits) < 2:
        why = f"{len(waits)} of {readable} readable setpoint steps answered"
        if ignored:
            why += f", {ignored} ignored while OP travelled"
        return StepReading(test, float("nan"), thr, "n/a", why + ": too few to compare", **counts)
    wv = np.asarray(waits, float)
    # the loop's own answer time: the quicker quarter of the steps (a sticky
    # valve answers late on many of them, noise jitters the rest)
    w_min = float(np.percentile(wv, 25))
    late = (wv > late_factor * w_min + 2 * w) & (np.asarray(creeps) > creep_sigmas * max(sig_u, 1e-12))
    n_late = int(late.sum())
    if n_late >= min_late:
        S = float(np.median(np.asarray(travels)[late]))
        return StepReading(test, S, thr, "stiction",
                           f"{n_late} of {wv.size} setpoint steps answered late (PV held for up to "
                           f"{wv.max():.0f} samples against {w_min:.0f} for the quicker quarter) while OP crept "
                           f"{S:.3g} % before PV moved: the valve moves only once OP has travelled "
                           "through the band", **counts)
    # one-sided: steps answered alike clear nothing (a kick that clears the
    # band answers after the dead time behind a sticky valve too)
    return StepReading(test, float("nan"), thr, "n/a",
                       f"{n_late} of {wv.size} setpoint steps answered late (at least {min_late} read "
                       "stiction)", **counts)


@dataclass(frozen=True)
class ModelWitness(Discrimination):
    """:class:`Discrimination` of the model-based witness, with the two models behind it.

    Attributes
    ----------
    S, J : float
        The Hammerstein model's stiction band and slip jump (OP units), NaN where none ran.
    nrmse_linear, nrmse_stiction : float
        RMS prediction error of PV on the split's validation part over PV's
        standard deviation there: the linear model OP -> PV and the Hammerstein
        model with the stiction valve.
    noise_sd : float
        OP's sample-to-sample noise (robust standard deviation), OP units.
    fit : HammersteinFit or None
        The Hammerstein model compared (the caller's, or identified here).
    """

    S: float = float("nan")
    J: float = float("nan")
    nrmse_linear: float = float("nan")
    nrmse_stiction: float = float("nan")
    noise_sd: float = float("nan")
    fit: HammersteinFit | None = None


def _noise_sd(x: np.ndarray) -> float:
    """Robust sample-to-sample noise: 1.4826 MAD of the first difference over sqrt(2)."""
    d = np.diff(x)
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(2.0))


def _linear_validation_nrmse(op: np.ndarray, pv: np.ndarray, ts: float, split: Split, q: int,
                             max_samples: int) -> float:
    """The linear dynamic model OP -> PV (FOPDT with an optional second tap,
    output error, :func:`engine.linear_fit.fit_linear`) fitted on the fit part
    on the identification's grid (every q-th sample, its last ``max_samples``),
    simulated over the record: its NRMSE on the validation part."""
    fit = split.fit
    opq = np.ascontiguousarray(op[fit][::q][-max_samples:])
    pvq = np.ascontiguousarray(pv[fit][::q][-max_samples:])
    n = opq.size
    period = dominant_period(pvq)
    max_delay, tau_max = search_grids(n, period)
    max_delay = int(max(1, min(max_delay, n // LINEAR_FIT.delay_record_divisor)))
    lin = fit_linear(opq[None, :], pvq, 0, n, delays=np.arange(1, max_delay + 1),
                     poles=tau_grid(tau_max, LINEAR_FIT.n_poles), nb=2, opp=OPPOSITE_TAP_GAIN)
    proc = fit_process(lin, q, ts)
    sim = simulate_process(DiscreteProcess(*proc.process), op) + float(lin.coef[-1])
    resid = pv - sim
    resid = resid - float(np.mean(resid[fit]))  # the bias from the fit part, as the identification's
    val = split.validation
    return float(np.sqrt(np.mean(resid[val] ** 2)) / max(float(np.std(pv[val])), 1e-300))


def model_witness(
    op: ArrayLike,
    pv: ArrayLike,
    ts: float,
    split: Split,
    fit: HammersteinFit | None = None,
    *,
    min_gain: float = 0.1,
    min_S_sigmas: float = 6.0,
    min_S: float = 0.5,
    min_travel_sigmas: float = 10.0,
    linear_nrmse: float = 0.5,
    max_gain_against: float = 0.02,
    linear_fits: float = 0.2,
    max_samples: int = 4000,
) -> ModelWitness:
    """A linear dynamic model OP -> PV against a Hammerstein model with a stiction
    valve (S, J free), compared on the split's validation part (issue 17
    deliverable 1): a witness that needs no oscillation.

    Parameters
    ----------
    op, pv : array_like
        Controller output (% of span) and process variable (gaps interpolated).
    ts : float
        Sampling time, seconds.
    split : Split
        The loop's split (:mod:`engine.split`): both models are fitted on its
        fit part and compared on its validation part; the test part is not read.
    fit : HammersteinFit, optional
        The loop's identification (:func:`engine.identify.identify_hammerstein`
        with this split), where the caller ran it; else it is run here without
        a prior band (the blind (S, J) grid).
    min_gain : float
        The stiction model must cut the validation RMS error by this share
        (``1 - nrmse_stiction / nrmse_linear``) to witness for stiction.
    min_S_sigmas : float
        ... and its S must reach this many of OP's noise standard deviations:
        a band inside OP's own noise (about +-3 sigma) is what noise alone fits
        (the valve model then only filters OP's chatter).
    min_S : float
        ... and at least this band, % of span: a valve within the EnTech (1998)
        control-valve dynamic specification (resolution 0.5 %) is no fault to report.
    min_travel_sigmas : float
        OP must travel (1st to 99th percentile on the fit part) this many
        noise standard deviations, else "n/a": a valve that is never driven
        through a band cannot be told from a linear one.
    linear_nrmse, max_gain_against : float
        Where the linear model already predicts the validation PV to this NRMSE
        and the stiction model gains at most ``max_gain_against``, OP and PV are
        one linear dynamic relation: a witness against.
    linear_fits : float
        A stiction model that settled on a band above the noise yet predicts
        the validation PV worse than the linear model (gain below
        ``-max_gain_against``) missed its fit (a lag where the process
        integrates, a local minimum): the witness is then "n/a", unless the
        linear model predicts the validation PV to this NRMSE (R^2 >= 0.96),
        which leaves no room for a band (measured: ISDB PAP4, healthy, linear
        0.126 against 0.373 with S 8.8 %; sticky integrating and lag-dominant
        development-family loops 0.15-0.46).
    max_samples : int
        The linear model's grid, as the identification's (its last this-many
        decimated samples of the fit part).

    Returns
    -------
    ModelWitness
        ``value`` is the gain ``1 - nrmse_stiction / nrmse_linear``.

    Notes
    -----
    The Hammerstein check of Jelali (2008) and Choudhury et al. (2008): a
    sticky valve makes the OP -> PV relation a piecewise one (the valve holds
    through its band, then slips), which no linear model reproduces; a
    healthy valve's loop is predicted as well by the linear model alone. The
    comparison is on data neither model was fitted on (CONTRACT section 4).
    """
    thr = (max_gain_against, min_gain)
    op = fill_gaps(np.asarray(op, dtype=float))
    pv = fill_gaps(np.asarray(pv, dtype=float))
    if split.n != op.size or op.size != pv.size:
        raise InputError(f"op ({op.size}), pv ({pv.size}) and the split ({split.n}) must have one length")
    op_fit = op[split.fit]
    noise = _noise_sd(op_fit)
    travel = float(np.percentile(op_fit, 99) - np.percentile(op_fit, 1))
    if not (travel > 0 and travel >= min_travel_sigmas * noise):
        return ModelWitness("model_witness", float("nan"), thr, "n/a",
                            f"OP travels {travel:.3g} % on the fit part, under {min_travel_sigmas:g} of its noise "
                            f"standard deviations ({noise:.3g}): not driven enough to tell a sticky valve",
                            noise_sd=noise)
    if fit is None:
        fit = identify_hammerstein(op, pv, ts, split=split)
    val = split.validation
    sd_val = max(float(np.std(pv[val])), 1e-300)
    nrmse_h = float(np.sqrt(np.mean((pv[val] - fit.pv_sim[val]) ** 2)) / sd_val)
    nrmse_l = _linear_validation_nrmse(op, pv, ts, split, int(fit.decimation), max_samples)
    gain = 1.0 - nrmse_h / nrmse_l if np.isfinite(nrmse_l) and nrmse_l > 0 else float("nan")
    S, J = float(fit.S), float(fit.J)
    figures = (f"validation NRMSE linear {nrmse_l:.3f}, with a stiction valve {nrmse_h:.3f} "
               f"(S {S:.3g} %, J {J:.3g} %): gain {gain:.2f}")
    if not np.isfinite(gain):
        says, why = "n/a", f"{figures}: the models could not be compared"
    elif gain >= min_gain and S >= max(min_S_sigmas * noise, min_S):
        says, why = "stiction", (f"{figures}; a valve that holds through S {S:.3g} % (> {min_S_sigmas:g} OP noise "
                                 f"sd, {min_S_sigmas * noise:.3g}) predicts held-out PV clearly better")
    elif gain >= min_gain:
        says, why = "n/a", (f"{figures}; but S is within OP's noise ({min_S_sigmas:g} sd {min_S_sigmas * noise:.3g}) "
                            f"or under {min_S:g} %: what noise alone fits, or within a good valve's specification")
    elif gain < -max_gain_against and S >= max(min_S_sigmas * noise, min_S) and nrmse_l > linear_fits:
        # The stiction model holds the linear one (S = 0 is a linear valve):
        # settling on a real band yet predicting held-out PV worse than the
        # linear model means its fit missed (a lag where the process
        # integrates, a local minimum of the (S, J) search), so the comparison
        # says nothing either way. (A fit that found no band and predicts
        # worse only through its linear part still says "no band"; a linear
        # model that predicts held-out PV within ``linear_fits`` of its spread,
        # R^2 >= 0.96, leaves no room for a band whatever the stiction fit did.)
        says, why = "n/a", (f"{figures}: the stiction model, which holds the linear one (S = 0), settled on a "
                            "band and predicts worse, so its fit missed: no comparison")
    elif nrmse_l <= linear_nrmse and gain <= max_gain_against:
        says, why = "no_stiction", (f"{figures}; OP and PV are one linear dynamic relation: "
                                    "the stiction valve adds nothing on held-out data")
    else:
        says, why = "n/a", f"{figures}: neither model clearly better"
    return ModelWitness("model_witness", gain, thr, says, why, S=S, J=J, nrmse_linear=nrmse_l,
                        nrmse_stiction=nrmse_h, noise_sd=noise, fit=fit)
