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
identify_valve       -- S and J from OP and the measured valve position MV (no process)
ValveReading         -- its result

The module also holds the compiled valve-path kernels the model check
builds on (:func:`valve_burn_in`); the output-error fits of the linear part
are engine.linear_fit's.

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
from engine.linear_fit import (
    LINEAR_FIT,
    FittedProcess,
    batch_gain_rss,
    decimation_factor,
    fit_linear,
    fit_process,
    lowpass_bank,
    search_grids,
    simulate_process,
    tau_grid,
)
from engine.series import dominant_period, fill_gaps
from engine.simulate import DiscreteProcess
from engine.split import Split
from engine.valves import KERNEL_CHOUDHURY, KERNEL_KANO, KERNEL_TLBT

__all__ = ["HammersteinFit", "IdentifyConfig", "ValveReading", "identify_hammerstein", "identify_valve"]

#: Fewest finite samples for which an identification is attempted.
MIN_IDENT_SAMPLES = 200

#: Opposite-sign numerator taps are kept in the identification when the
#: steady-state gain |sum b| is at least this share of the largest tap (the
#: thesis process (1.45z - 1)/(z^4 - 0.8z^3) has 0.31; a near-cancelling
#: differentiator, which fits noisy closed-loop records and predicts
#: nonsense, far less).
OPPOSITE_TAP_GAIN = 0.25

#: Half-width of the joint (S, J) search around the prior band, as a share of
#: it (the second route of :func:`identify_hammerstein`).
S_SPAN = 0.15

#: Steps of the pre-roll ramp that leaves a valve stuck just after moving up
#: (down): a travel of ``2 (S + J) + 1`` % of span ending at OP's first sample,
#: in 4 steps, each larger than the slip jump and together past the band, so
#: the valve slips and moves whatever its state (411f5a2, 21e9703; not tuned).
PREROLL_STEPS = 4

#: The burn-in's start states include those the record's first samples,
#: played backwards, leave behind: at most 400 of them (411f5a2, not tuned;
#: enough for several cycles of the loops measured), a quarter of the record
#: at most (``BURN_IN_MIRROR_DIVISOR``).
BURN_IN_MIRROR = 400
BURN_IN_MIRROR_DIVISOR = 4


@dataclass(frozen=True)
class IdentifyConfig:
    """Grid settings of :func:`identify_hammerstein`.

    Attributes
    ----------
    prior_band : (float, float)
        With a prior band S0 the global S grid spans ``prior_band * S0``
        ((0.7, 1.4): narrowed from (0.5, 1.6) in e4a5f0c; the ellipse and
        cluster priors of thesis 4.5 are within about 30 % of the true band on
        the thesis and J-sweep loops, so the same n_S points resolve it finer).
    blind_band : (float, float)
        Without a prior the S grid spans ``blind_band`` times the OP range,
        log-spaced ((0.02, 0.5): from a band at the resolution of a valve
        positioner to one half of the travel, the largest a loop still cycles
        through).
    kernels : tuple of int
        Valve kernels (engine.valves ids: Choudhury, Kano, the He et al.
        2007 two-layer binary tree) each searched in full; the fit with the
        lowest NRMSE wins ((KERNEL_CHOUDHURY,): adding KERNEL_KANO doubles the
        time and on bench/dev_friction.py moved S within 15 % from 0.24 to
        0.25 and J within 40 % from 0.17 to 0.19 of 72 loops; Kano alone
        0.31 and 0.16 but lost 6 of 53 J-sweep loops).
    swing_share : float
        With a prior, the S grid reaches up to this share of OP's swing
        (``swing_percentiles``) where that exceeds ``prior_band[1] * S0``
        (1.0: a limit cycle's OP travels at least the band between
        reversals; log-spaced, ``n_S + swing_points`` points).
    zoom_pole_power : float
        The zoom stages try the poles ``a``, ``a**p`` and ``a**(1/p)`` around
        the best linear part (0.85: a time constant 15 % either side, the
        spacing of the 10-point pole grid on records of a few hundred samples
        per tau).

    The grids and neighbourhoods below were not tuned: each is kept from the
    commit that introduced it (named), with which the bench_isdb and
    bench_model_check figures of the README were measured.

    coarse_poles, coarse_delays : int
        The global grid's linear parts: 5 log-spaced time constants by 7
        log-spaced delays (the gain and bias are least squares for each; the
        winner's linear part is refitted finely) (7070222).
    near_delay_min, near_delay_divisor : int
        The winner's refit tries the delays within ``max(2, d // 2)`` of its
        coarse delay d: the coarse delay grid's spacing at d (7070222).
    row_stride : int
        The (S, J) grids' normal equations use every 2nd row (2): neighbouring
        rows are nearly redundant, and the candidates are many (324e4ad).
    zoom_rounds, zoom_shrink, zoom_half : int, float, int
        Two zooms of the (S, J) grid, each with steps a third of the last
        (3.0), 3 steps either side of the best (7070222).
    zoom_window : float
        The zooms score the last 1.5 x search_samples samples (1.5): a longer
        window than the global grid's, as they compare close candidates (7070222).
    zoom_delays : int
        Delays within 1 of the best refitted after each zoom (7070222).
    single_point_step : float
        The zoom's step where the grid has a single point: a tenth of the
        reference band (0.1) (7070222).
    max_pole : float
        The zoom's poles are clipped below 1 at 0.9999 (a lag of 10^4
        samples, still not an integrator) (7070222).
    start_delays, seed_stride, half_jump : int, int, float
        The joint route's starts: the first route's linear part refitted over
        delays within 2 of its own; the J = 0 and half-band-jump (J = 0.5 S)
        starts fitted on every 2nd row, as they only seed the grid (130daa8,
        c751f74, 9c4ee38).
    joint_S_points, joint_J_points : int
        The joint route's coarse grid: 9 bands across +-S_SPAN of the prior by
        16 jumps from 0 to J_max_ratio S (b6e7cfe, 130daa8).
    joint_fine_S : (float, int)
        Its fine band grid: ``S_SPAN / 8`` times the band in 5 points around
        the best (8.0, 5: a quarter of the coarse spacing) (b6e7cfe).
    joint_fine_J : (float, float, int)
        Its fine jump grid: ``J + step * S * linspace(-w, w, n)`` with (0.1,
        0.8, 9), as the model check's slip jump (130daa8).
    joint_refit_delays : int
        The joint route's refit tries delays within 3 of the seed's (0b846e8).
    joint_rounds, settled_log_pole : int, float
        At most 2 rounds; a round whose refit kept the delay and moved the
        pole by less than 0.1 in log ends the search (8d096f8).
    op_range_percentiles : (float, float)
        OP's range, which scales the blind S grid, is between its 1st and 99th
        percentile (a spike does not widen the grid) (7070222).
    swing_percentiles, swing_points : (float, float), int
        OP's swing for ``swing_share`` is between its 2nd and 98th percentile;
        the widened grid has ``n_S + 4`` points (the same spacing over a
        longer span) (0f05f75, issue 16, not tuned).

    The OP -> MV reading (:func:`identify_valve`, issue 16 deliverable 4;
    not tuned: chosen once, before any measurement):

    valve_still : float
        MV is still between two samples where it moves by at most this share
        of its range (1e-6: a simulated or noise-free position holds exactly;
        a noisy one reads nothing).
    valve_min_reversals : int
        S and J are reported from at least 2 reversals (a median of one is
        a single stick that may be a start-up transient).
    """

    prior_band: tuple[float, float] = (0.7, 1.4)
    blind_band: tuple[float, float] = (0.02, 0.5)
    zoom_pole_power: float = 0.85
    swing_share: float = 1.0
    kernels: tuple[int, ...] = (KERNEL_CHOUDHURY,)
    coarse_poles: int = 5
    coarse_delays: int = 7
    near_delay_min: int = 2
    near_delay_divisor: int = 2
    row_stride: int = 2
    zoom_rounds: int = 2
    zoom_shrink: float = 3.0
    zoom_half: int = 3
    zoom_window: float = 1.5
    zoom_delays: int = 1
    single_point_step: float = 0.1
    max_pole: float = 0.9999
    start_delays: int = 2
    seed_stride: int = 2
    half_jump: float = 0.5
    joint_S_points: int = 9
    joint_J_points: int = 16
    joint_fine_S: tuple[float, int] = (8.0, 5)
    joint_fine_J: tuple[float, float, int] = (0.1, 0.8, 9)
    joint_refit_delays: int = 3
    joint_rounds: int = 2
    settled_log_pole: float = 0.1
    op_range_percentiles: tuple[float, float] = (1.0, 99.0)
    swing_percentiles: tuple[float, float] = (2.0, 98.0)
    swing_points: int = 4
    valve_still: float = 1e-6
    valve_min_reversals: int = 2

    def __post_init__(self) -> None:
        for name, (lo, hi) in (("prior_band", self.prior_band), ("blind_band", self.blind_band)):
            if not 0.0 < lo < hi:
                raise InputError(f"{name} must be (lo, hi) with 0 < lo < hi, got {(lo, hi)!r}")
        if not self.kernels or not set(self.kernels) <= {KERNEL_CHOUDHURY, KERNEL_KANO, KERNEL_TLBT}:
            raise InputError(f"kernels must name the Choudhury, Kano or He (TLBT) valve, got {self.kernels!r}")
        if not 0.0 < self.zoom_pole_power < 1.0:
            raise InputError(f"zoom_pole_power must be in (0, 1), got {self.zoom_pole_power!r}")


# --------------------------------------------------------------------------- kernels


@numba.njit(cache=True)
def _set_band(kid, p, S, J):
    """Parameter row of valve kernel ``kid`` for band S and slip jump J.

    Choudhury and Kano take (S, J); the He et al. (2007) static/dynamic
    friction model (engine.valves' two-layer binary tree) takes
    fs = (S + J) / 2 and fd = (S - J) / 2 (thesis 3.4.4).
    """
    if kid == _valves.KERNEL_TLBT:
        p[0] = 0.5 * (S + J)
        p[1] = 0.5 * (S - J)
    else:
        p[0] = S
        p[1] = J


@numba.njit(cache=True)
def _valve_paths(op, S, J, dS, n_ref, init=0, kid=KERNEL_CHOUDHURY):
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
        s0 = s0 if s0 > 0.0 else 0.0
        _set_band(kid, p, s0, J[i])
        state[:] = 0.0
        if init == 0:
            y = _valves.valve_init(kid, p, state, op[0])
        else:
            # ramp towards op[0] (PREROLL_STEPS): the valve slips and moves
            L = 2.0 * (s0 + J[i]) + 1.0
            x0 = op[0] - init * L
            _valves.valve_init(kid, p, state, x0)
            for r in range(1, PREROLL_STEPS):
                _valves.valve_step(kid, p, state, x0 + init * L * r / PREROLL_STEPS)
            y = _valves.valve_step(kid, p, state, op[0])
        out[i, 0] = y
        if dS[i] == 0.0 and kid == KERNEL_CHOUDHURY:
            # a constant band: the whole path in one register-held run (same numbers)
            _valves._choudhury_run(p, state, op, out[i], 1)
            continue
        for t in range(1, n):
            if dS[i] != 0.0:
                s = S[i] + dS[i] * (t / n_ref - 0.5)
                _set_band(kid, p, s if s > 0.0 else 0.0, J[i])
            out[i, t] = _valves.valve_step(kid, p, state, op[t])
    return out


@numba.njit(cache=True)
def _merge_choudhury(op, p, st, ref, lim):
    """:func:`_merge_sample` for a constant-band Choudhury valve, the same answer faster.

    The reference's state is recorded once per sample (stepped with its six values in
    locals, as ``engine.valves._choudhury_run``), then each alternative valve is stepped
    alone against the record: its first sample of agreement t_j is the one the joint loop
    finds, and the answer is the largest t_j (``lim`` if one never agrees).
    """
    if lim <= 0:
        return lim
    S = p[0]
    J = p[1]
    R = np.empty((lim, 6))
    for u in range(6):
        R[0, u] = ref[u]
    y, xp, sg_old, stuck, xss, dlast = ref[0], ref[1], ref[2], ref[3], ref[4], ref[5]
    for t in range(1, lim):
        y, xp, sg_old, stuck, xss, dlast = _valves._choudhury_next(S, J, op[t], y, xp, sg_old, stuck, xss,
                                                                   dlast)
        R[t, 0] = y
        R[t, 1] = xp
        R[t, 2] = sg_old
        R[t, 3] = stuck
        R[t, 4] = xss
        R[t, 5] = dlast
    worst = 0
    for j in range(st.shape[0]):
        if st[j, 6] != ref[6] or st[j, 7] != ref[7]:
            return lim  # not a Choudhury state row: never equal
        y, xp, sg_old, stuck, xss, dlast = st[j, 0], st[j, 1], st[j, 2], st[j, 3], st[j, 4], st[j, 5]
        found = -1
        for t in range(lim):
            if t > 0:
                y, xp, sg_old, stuck, xss, dlast = _valves._choudhury_next(S, J, op[t], y, xp, sg_old, stuck,
                                                                           xss, dlast)
            if (y == R[t, 0] and xp == R[t, 1] and sg_old == R[t, 2] and stuck == R[t, 3]
                    and xss == R[t, 4] and dlast == R[t, 5]):
                found = t
                break
        if found < 0:
            return lim
        if found > worst:
            worst = found
    return worst


@numba.njit(cache=True)
def _merge_sample(op, S, J, dS, n_ref, starts, lengths, lim, kid=KERNEL_CHOUDHURY):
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
    _set_band(kid, p, s0 if s0 > 0.0 else 0.0, J)
    ref = np.zeros(8)
    _valves.valve_init(kid, p, ref, op[0])
    st = np.zeros((a, 8))
    live = np.ones(a, dtype=np.bool_)
    for j in range(a):
        _valves.valve_init(kid, p, st[j], starts[j, 0])
        for r in range(1, lengths[j]):
            _valves.valve_step(kid, p, st[j], starts[j, r])
    if kid == KERNEL_CHOUDHURY and dS == 0.0:
        return _merge_choudhury(op, p, st, ref, lim)
    n_live = a
    for t in range(lim):
        if t > 0:
            if dS != 0.0:
                s = S + dS * (t / n_ref - 0.5)
                _set_band(kid, p, s if s > 0.0 else 0.0, J)
            _valves.valve_step(kid, p, ref, op[t])
        for j in range(a):
            if not live[j]:
                continue
            if t > 0:
                _valves.valve_step(kid, p, st[j], op[t])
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
_cache_depends_on(_merge_choudhury, _valves)
_cache_depends_on(_set_band, _valves)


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


# --------------------------------------------------------------------------- result


@dataclass(frozen=True)
class HammersteinFit(FittedProcess):
    """Result of :func:`identify_hammerstein`: the fitted process and its valve.

    The linear part's fields (``K`` in PV units per % valve travel, ``tau``,
    ``theta``, ``num``, ``den``, ``delay``, ``ts`` and ``process``) are those of
    :class:`engine.linear_fit.FittedProcess`, in the loop's OP units.

    Attributes
    ----------
    S, J : float
        Stiction band (dead band + stick band) and slip jump, OP units (% of span).
    bias : float
        PV offset of the simulation (PV = process(valve(OP)) + bias).
    nrmse : float
        RMS(pv - pv_sim) / std(pv) over the record (in-sample), or on the
        test part where a split was given.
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
    bias: float
    nrmse: float
    decimation: int
    S_grid: np.ndarray
    J_grid: np.ndarray
    cost: np.ndarray
    pv_sim: np.ndarray


# --------------------------------------------------------------------------- public


def identify_hammerstein(op: np.ndarray, pv: np.ndarray, ts: float, S0: float | None = None,
                         *, n_S: int = 11, n_J: int = 9, J_max_ratio: float = 1.5,
                         max_samples: int = 4000, search_samples: int = 2000,
                         min_period_samples: float = 24.0, max_delay: int | None = None,
                         refine: bool = True, config: IdentifyConfig | None = None,
                         split: Split | None = None) -> HammersteinFit:
    """Identify the Choudhury valve (S, J) and a FOPDT / ARX process from OP and PV.

    Parameters
    ----------
    op, pv : array_like
        Controller output (% of span) and process variable, same length; NaN = gap.
    ts : float
        Sampling time, seconds.
    S0 : float, optional
        Prior stiction band (e.g. the ellipse estimate, thesis 4.5.1). The S grid
        spans ``config.prior_band * S0``; without it ``config.blind_band`` of the OP range.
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
    config : IdentifyConfig, optional
        Grid settings (defaults documented there).
    split : Split, optional
        The loop's split (``engine.split``, over ``op.size`` samples). Given,
        everything is estimated on its fit part only (OP's span mapping, the
        period and decimation, the (S, J) search and every linear fit, the
        bias), the numerator order is chosen on the validation part, and
        ``nrmse`` is the test part's; the test part is read for nothing else.
        Without it the whole record is the fit part (and the order is BIC's on it).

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
    cfg = config or IdentifyConfig()
    best = None
    # With a split, fit.nrmse is the test part's score, which must choose nothing:
    # then only the first kernel is searched.
    kernels = cfg.kernels if split is None else cfg.kernels[:1]
    for kid in kernels:
        fit = _identify(op, pv, ts, S0, n_S, n_J, J_max_ratio, max_samples, search_samples,
                        min_period_samples, max_delay, refine, cfg, kid, split)
        if best is None or fit.nrmse < best.nrmse:
            best = fit
    assert best is not None  # IdentifyConfig requires one kernel at least
    return best


def _identify(op, pv, ts, S0, n_S, n_J, J_max_ratio, max_samples, search_samples, min_period_samples,
              max_delay, refine, cfg, kid, split) -> HammersteinFit:
    """:func:`identify_hammerstein` with one valve kernel ``kid``."""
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
    if split is not None and split.n != op.size:
        raise InputError(f"the split is over {split.n} samples, op and pv have {op.size}")
    if split is not None and split.fit_of(ok).sum() < MIN_IDENT_SAMPLES:
        raise InsufficientData(
            f"identification fits on the first {split.fit_stop} samples, which hold {int(split.fit_of(ok).sum())} "
            f"with finite op and pv (>= {MIN_IDENT_SAMPLES} needed)")
    # the valve must be driven every sample; with a split every estimate
    # below reads the fit part only (the first n_est samples)
    n_est = split.fit_stop if split is not None else op.size
    op_filled = fill_gaps(op)
    _, c_op, g = op_to_span(op_filled[:n_est])
    op_all = op_filled if (c_op, g) == (50.0, 1.0) else (op_filled - c_op) * g + 50.0
    op_f = op_all[:n_est]
    if S0 is not None:
        S0 = S0 * g
    pv_m = np.where(np.isfinite(pv), pv, np.nan)[:n_est]
    r_lo, r_hi = cfg.op_range_percentiles
    op_range = float(np.percentile(op_f, r_hi) - np.percentile(op_f, r_lo))
    if op_range <= 0:
        raise InputError("op is constant: a stuck or manual loop carries no information on the valve")

    period = dominant_period(pv_m)
    q = decimation_factor(n_est, period, max_samples=max_samples,
                          min_period_samples=min_period_samples)
    # where the period forbids more decimation, the search uses the last
    # max_samples (decimated) samples: hundreds of cycles, which identify the
    # valve as well as the whole record at a fraction of the cost
    opq = np.ascontiguousarray(op_f[::q][-max_samples:])
    pvq = np.ascontiguousarray(pv_m[::q][-max_samples:])
    n = opq.size
    per_q = period / q if np.isfinite(period) else float("nan")
    default_delay, tau_max = search_grids(n, per_q)
    if max_delay is None:
        max_delay = default_delay
    delays = np.arange(1, max_delay + 1)
    poles = tau_grid(tau_max, LINEAR_FIT.n_poles)
    max_delay = int(min(max_delay, n // LINEAR_FIT.delay_record_divisor))

    if S0 is None or S0 <= 0:
        S_grid = op_range * np.geomspace(float(cfg.blind_band[0]), float(cfg.blind_band[1]), n_S)
        S_ref = float(np.median(S_grid))
    else:
        S_grid = S0 * np.linspace(float(cfg.prior_band[0]), float(cfg.prior_band[1]), n_S)
        S_ref = float(S0)
        # The prior reads short where PV lags the valve: on lag-dominant and
        # integrating loops PV keeps moving while the valve sticks, which
        # narrows the PV-OP ellipse to a third of the band (measured on
        # bench/dev_friction.py). A limit cycle's OP travels at least the band
        # between reversals, so the grid reaches up to OP's swing.
        w_lo, w_hi = cfg.swing_percentiles
        op_swing = cfg.swing_share * float(np.percentile(op_f, w_hi) - np.percentile(op_f, w_lo))
        if op_swing > cfg.prior_band[1] * S0:
            S_grid = np.geomspace(cfg.prior_band[0] * S0, op_swing, n_S + cfg.swing_points)

    # 1. global grid over (S, J) x a coarse grid of linear parts (pole, delay):
    #    the gain and bias are refitted by least squares for every candidate in
    #    one compiled pass (separable least squares, Jelali 2008); the cost of
    #    each (S, J) is its best over the linear parts.
    lo = max(0, n - search_samples)
    J_grid = np.linspace(0.0, J_max_ratio * S_ref, n_J)
    SS, JJ = np.meshgrid(S_grid, J_grid, indexing="ij")
    wide = S0 is not None and S0 > 0 and S_grid[-1] > cfg.prior_band[1] * S0 * (1 + 1e-9)
    if wide:
        # J from 0 to J_max_ratio * S for each S of the widened grid
        JJ = SS * np.linspace(0.0, J_max_ratio, n_J)[None, :]
    p_coarse = tau_grid(tau_max, cfg.coarse_poles)
    d_coarse = np.unique(np.round(np.geomspace(1, max_delay, cfg.coarse_delays)).astype(int))
    combos = [(i, int(d)) for i in range(p_coarse.size) for d in d_coarse]
    rss, a_c, d_c = _grid_stage(opq, pvq, SS.ravel(), JJ.ravel(), p_coarse, combos, lo, kid=kid,
                                stride=cfg.row_stride)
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
    near = delays[np.abs(delays - int(d_c[ib])) <= max(cfg.near_delay_min, int(d_c[ib]) // cfg.near_delay_divisor)]
    v_b = _valve_paths(opq, np.array([S_b]), np.array([J_b]), np.zeros(1), float(n), 0, kid)
    lin_b = fit_linear(v_b, pvq, 0, n, delays=near, poles=poles)
    a_b, d_b = lin_b.a, lin_b.d
    if refine:
        dS = float(S_grid[1] - S_grid[0]) if S_grid.size > 1 else cfg.single_point_step * S_ref
        dJ = float(J_grid[1] - J_grid[0]) if J_grid.size > 1 else cfg.single_point_step * S_ref
        if wide:
            # the grid step around the winner (the widened grid is log-spaced)
            dS = S_b * (float(S_grid[1] / S_grid[0]) - 1.0)
            dJ = S_b * J_max_ratio / max(n_J - 1, 1)
        lo_z = max(0, n - int(cfg.zoom_window * search_samples))
        steps = np.arange(-cfg.zoom_half, cfg.zoom_half + 1)
        for _ in range(cfg.zoom_rounds):
            dS, dJ = dS / cfg.zoom_shrink, dJ / cfg.zoom_shrink
            s_z = S_b + dS * steps
            j_z = J_b + dJ * steps
            s_z, j_z = s_z[s_z > 0], j_z[j_z >= 0]
            Sz, Jz = np.meshgrid(s_z, j_z, indexing="ij")
            p_z, c_z = _local_combos(a_b, d_b, cfg.zoom_pole_power, cfg.max_pole)
            rz, _, _ = _grid_stage(opq, pvq, Sz.ravel(), Jz.ravel(), p_z, c_z, lo_z, kid=kid,
                                   stride=cfg.row_stride)
            k = int(np.argmin(rz))
            S_b, J_b = float(Sz.ravel()[k]), float(Jz.ravel()[k])
            v_b = _valve_paths(opq, np.array([S_b]), np.array([J_b]), np.zeros(1), float(n), 0, kid)
            lin_z = fit_linear(v_b, pvq, 0, n, delays=delays[np.abs(delays - d_b) <= cfg.zoom_delays],
                               poles=poles)
            a_b, d_b = lin_z.a, lin_z.d

    # 3. a second route, the model check's: keep the prior band, search J with
    #    the linear part of the J = 0 model, refit; the better of the two
    #    (least squares per sample, same record) wins. The global grid can
    #    wander along the S-J ridge where the prior is good.
    if S0 is not None and S0 > 0:
        if wide and S_b > cfg.prior_band[1] * S0:
            # the global grid left the prior band: the joint search centres
            # on its winner rather than on the prior
            S_ref = S_b
        lo_a = _burn_in(opq, S_b, J_b, kid)
        v_a = _valve_paths(opq, np.array([S_b]), np.array([J_b]), np.zeros(1), float(n - 1), 0, kid)
        lin_a = fit_linear(v_a, pvq, lo_a, n, delays=delays[np.abs(delays - d_b) <= cfg.start_delays],
                           poles=poles)
        lo_0 = _burn_in(opq, S_ref, 0.0, kid)
        v_0 = _valve_paths(opq, np.array([S_ref]), np.zeros(1), np.zeros(1), float(n - 1), 0, kid)
        # every other row: this fit only seeds the (S, J) grid
        lin_0 = fit_linear(v_0, pvq, lo_0, n, delays=delays, poles=poles, nb=2,
                           opp=OPPOSITE_TAP_GAIN, stride=cfg.seed_stride)
        # a third start: the linear part of a half-band jump (J = S/2), fitted
        # over every delay -- where both other starts settle on a long dead time
        # that a wrong jump buys (measured on noisy slow loops: J read ~0)
        J_h = cfg.half_jump * S_ref
        lo_h = _burn_in(opq, S_ref, J_h, kid)
        v_h = _valve_paths(opq, np.array([S_ref]), np.array([J_h]), np.zeros(1), float(n - 1), 0, kid)
        lin_h = fit_linear(v_h, pvq, lo_h, n, delays=delays, poles=poles, stride=cfg.seed_stride)
        # a fourth: the linear part of OP itself (no valve), where every valve
        # start above freezes or lags the valve into a wrong pole (measured: the
        # thesis loop with J = S, whose limit cycle OP barely passes the band)
        lin_l = fit_linear(opq[None, :], pvq, 0, n, delays=delays, poles=poles, nb=2,
                           opp=OPPOSITE_TAP_GAIN, stride=cfg.seed_stride)
        # J and the linear part trade off (a larger jump with a smaller gain):
        # two rounds, each a J grid with the linear part fixed, then refitted
        # The prior band is an estimate (an ellipse or cluster fit, thesis
        # 4.5): the fit is very sensitive to S (a band 5 % off moves the
        # valve at other samples), so S is searched jointly with J, on a
        # band of +-S_SPAN around the prior, coarse then fine.
        lin_c, J_c, S_c, lin_r = None, 0.0, S_ref, lin_0
        # the coarse joint grid and its valve paths are the same in both rounds
        S2, J2 = np.meshgrid(S_ref * (1.0 + S_SPAN * np.linspace(-1.0, 1.0, cfg.joint_S_points)),
                             S_ref * np.linspace(0.0, J_max_ratio, cfg.joint_J_points), indexing="ij")
        Sc, Jc = S2.ravel(), J2.ravel()
        Vc = _valve_paths(opq, Sc, Jc, np.zeros(Sc.size), float(n - 1), 0, kid)
        s_div, s_n = cfg.joint_fine_S
        j_step, j_w, j_n = cfg.joint_fine_J
        for k in range(cfg.joint_rounds):
            if k and lin_r.d == lin_0.d and abs(np.log(lin_r.a / lin_0.a)) < cfg.settled_log_pole:
                break  # the linear part did not move: the J grid would not either
            r = _candidate_rss(opq, pvq, Sc, Jc, lin_r.a, lin_r.d, lo_0, V=Vc, kid=kid,
                               stride=cfg.row_stride)
            if k == 0:
                # the J = 0 linear part is biased by the missing jump; the
                # first route's (fitted with its J) is the other start
                for lin_s in (lin_a, lin_h, lin_l):
                    r_s = _candidate_rss(opq, pvq, Sc, Jc, lin_s.a, lin_s.d, lo_0, V=Vc, kid=kid,
                                         stride=cfg.row_stride)
                    if r_s.min() < r.min():
                        r, lin_r = r_s, replace(lin_r, a=lin_s.a, d=lin_s.d)
            i_r = int(np.argmin(r))
            S_r, J_r = float(Sc[i_r]), float(Jc[i_r])
            Sg, Jg = np.meshgrid(S_r + S_ref * S_SPAN / s_div * np.linspace(-1.0, 1.0, s_n),
                                 np.maximum(J_r + j_step * S_ref * np.linspace(-j_w, j_w, j_n), 0.0),
                                 indexing="ij")
            r = _candidate_rss(opq, pvq, Sg.ravel(), Jg.ravel(), lin_r.a, lin_r.d, lo_0, kid=kid,
                               stride=cfg.row_stride)
            i_r = int(np.argmin(r))
            S_r, J_r = float(Sg.ravel()[i_r]), float(Jg.ravel()[i_r])
            lo_c = _burn_in(opq, S_r, J_r, kid)
            v_c = _valve_paths(opq, np.array([S_r]), np.array([J_r]), np.zeros(1), float(n - 1), 0, kid)
            lin_r = fit_linear(v_c, pvq, lo_c, n, delays=delays[np.abs(delays - lin_r.d) <= cfg.joint_refit_delays],
                               poles=poles, nb=2, opp=OPPOSITE_TAP_GAIN)
            if lin_c is None or lin_r.rss / max(lin_r.n_used, 1) < lin_c.rss / max(lin_c.n_used, 1):
                lin_c, J_c, S_c = lin_r, J_r, S_r
        assert lin_c is not None  # the first round always sets it
        if lin_c.rss / max(lin_c.n_used, 1) < lin_a.rss / max(lin_a.n_used, 1):
            S_b, J_b, d_b = S_c, J_c, lin_c.d
        else:
            d_b = lin_a.d

    # 4. the linear part of the winner, pole by Brent's method
    v_b = _valve_paths(opq, np.array([S_b]), np.array([J_b]), np.zeros(1), float(n), 0, kid)
    lin = fit_linear(v_b, pvq, 0, n, delays=np.array([d_b]), poles=poles)

    # 5. small ARX order: a second numerator tap where BIC says so (on the
    #    validation part where a split is given, else on the fit itself)
    lin2 = fit_linear(v_b, pvq, 0, n, delays=np.array([lin.d]), poles=poles, nb=2,
                      opp=OPPOSITE_TAP_GAIN)
    # the valve path of the whole record (the sample-0 start, as the search
    # had it; the valve at sample t depends on OP up to t only)
    v_full = _valve_paths(op_all, np.array([S_b]), np.array([J_b]), np.zeros(1), float(n_est), 0, kid)
    if split is None:
        m = max(lin.n_used, 1)
        rss1, rss2 = lin.rss, lin2.rss
    else:
        r1, r2 = (_sim_residual(x, q, ts, v_full[0], pv, n_est)[0] for x in (lin, lin2))
        val = split.validation
        ok = np.isfinite(r1[val]) & np.isfinite(r2[val])
        m = max(int(ok.sum()), 1)
        rss1, rss2 = float(np.sum(r1[val][ok] ** 2)), float(np.sum(r2[val][ok] ** 2))
    if m * np.log(max(rss2, 1e-300) / max(rss1, 1e-300)) + np.log(m) < 0:
        lin = lin2

    proc = fit_process(lin, q, ts)
    K, tau_s, theta, num, den, delay = proc.K, proc.tau, proc.theta, proc.num, proc.den, proc.delay
    resid, pv_sim, bias_corr = _sim_residual(lin, q, ts, v_full[0], pv, n_est)
    scored = split.test if split is not None else slice(None)
    r_s = resid[scored]
    good = np.isfinite(r_s)
    nrmse = float(np.sqrt(np.mean(r_s[good] ** 2)) / max(np.nanstd(pv[scored]), 1e-300))
    return HammersteinFit(
        S=S_b / g, J=J_b / g, K=K * g, tau=tau_s, theta=theta, num=tuple(x * g for x in num), den=den, delay=delay, ts=float(ts),
        bias=float(lin.coef[-1]) + bias_corr, nrmse=nrmse, decimation=q, S_grid=S_grid / g,
        J_grid=J_grid / g, cost=cost, pv_sim=pv_sim,
    )


def _sim_residual(lin, q: int, ts: float, v: np.ndarray, pv: np.ndarray,
                  n_est: int) -> tuple[np.ndarray, np.ndarray, float]:
    """Residual ``pv - pv_sim`` of a linear part on the whole record, the
    simulation, and the bias correction (the residual's mean over the first
    ``n_est`` samples: the bias refers to the unit-gain filter's steady
    state, which equals the valve offset)."""
    proc = fit_process(lin, q, ts)
    # the full-rate simulation from the ts-sample process
    pv_sim = simulate_process(DiscreteProcess(*proc.process), v) + float(lin.coef[-1])
    resid = pv - pv_sim
    head = resid[:n_est]
    bias_corr = float(np.mean(head[np.isfinite(head)]))
    return resid - bias_corr, pv_sim + bias_corr, bias_corr


def valve_burn_in(op: np.ndarray, S: float, J: float, dS: float = 0.0,
                  cap: int | None = None, kid: int = KERNEL_CHOUDHURY) -> tuple[np.ndarray, int]:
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
    ref = _valve_paths(op, np.array([S]), np.array([J]), np.array([dS]), float(n - 1), 0, kid)[0]
    lim = n // 2 if cap is None else cap
    # the reference path starts where engine.valves starts a valve (at rest
    # where OP is): a valve stuck just after moving may never slip again on
    # an OP cycle that barely spans the band (a frozen path that fits nothing)
    m = int(min(BURN_IN_MIRROR, n // BURN_IN_MIRROR_DIVISOR))
    s0 = max(S - 0.5 * dS, 0.0)
    L = 2.0 * (s0 + J) + 1.0
    rows = [op[0] - d * L + d * L * np.arange(PREROLL_STEPS + 1) / PREROLL_STEPS for d in (1.0, -1.0)]
    if m > 2:
        mirror = op[m:0:-1]
        rows += [np.r_[np.clip(mirror + shift, 0.0, 100.0), op[0]] for shift in (0.0, S, -S)]
    lengths = np.array([r.size for r in rows], dtype=np.int64)
    starts = np.zeros((len(rows), int(lengths.max())))
    for j, r in enumerate(rows):
        starts[j, : r.size] = r
    lo = _merge_sample(np.ascontiguousarray(op, dtype=float), float(S), float(J), float(dS),
                       float(n - 1), starts, lengths, int(min(lim, n)), kid)
    return ref, int(lo)


def _burn_in(opq: np.ndarray, S: float, J: float, kid: int = KERNEL_CHOUDHURY) -> int:
    """Sample from which the valve's unknown initial state no longer matters (half the record at most)."""
    return valve_burn_in(opq, S, J, kid=kid)[1]


def _candidate_rss(opq, pvq, S, J, a, d, lo, nb=2, opp=OPPOSITE_TAP_GAIN, V=None, kid=KERNEL_CHOUDHURY, *,
                   stride):
    """Least-squares RSS of every (S, J) candidate with the linear part (a, d) fixed.

    ``V``: the candidates' valve paths when already at hand; ``stride``: every
    stride-th row in the normal equations (``IdentifyConfig.row_stride``).
    """
    n = opq.size
    if V is None:
        V = _valve_paths(opq, S, J, np.zeros(S.size), float(n - 1), 0, kid)
    Fb = lowpass_bank(V, np.array([a]))[0]
    return batch_gain_rss(Fb, pvq, int(d), nb, int(lo) + int(d) + nb, n, int(stride), float(opp))


def _grid_stage(opq, pvq, S, J, poles, combos, lo, nb=1, kid=KERNEL_CHOUDHURY, *, stride):
    """Least-squares RSS of every (S, J) candidate, best over linear parts ``combos``.

    combos is a sequence of (pole index, delay); the valve paths and the
    filter bank are computed once for all candidates. Returns the best RSS per
    candidate and the pole and delay each one chose.
    """
    n = opq.size
    V = _valve_paths(opq, S, J, np.zeros(S.size), float(n), 0, kid)
    Fb = lowpass_bank(V, poles)
    best = np.full(S.size, np.inf)
    a_b = np.zeros(S.size)
    d_b = np.ones(S.size, dtype=int)
    dmax = max(int(d) for _, d in combos)
    start = lo + dmax + nb
    for ia, d in combos:
        r = batch_gain_rss(Fb[ia], pvq, int(d), nb, start, n, int(stride))
        better = r < best
        best[better] = r[better]
        a_b[better] = poles[ia]
        d_b[better] = d
    return best, a_b, d_b


def _local_combos(a0, d0, a_pow, max_pole):
    """Poles a0, a0**a_pow, a0**(1/a_pow) at d0 (below max_pole), and a0 at d0 - 1, d0 + 1."""
    poles = np.clip(np.array([a0, a0 ** a_pow, a0 ** (1.0 / a_pow)]), 0.0, max_pole)
    combos = [(0, d0), (1, d0), (2, d0), (0, d0 + 1)]
    if d0 > 1:
        combos.append((0, d0 - 1))
    return poles, combos


# --------------------------------------------------------------------------- OP -> MV


@dataclass(frozen=True)
class ValveReading:
    """Result of :func:`identify_valve`: the band and jump read off OP and the measured valve position.

    Attributes
    ----------
    S, J : float
        Band (dead band + stick band) and slip jump, OP units (% of span);
        NaN where too few reversals were read.
    reversals : int
        Stuck phases ended by a slip against the valve's last direction (each
        one reading of S and J).
    usable : bool
        At least ``IdentifyConfig.valve_min_reversals`` of them: the band may be reported.
    """

    S: float
    J: float
    reversals: int
    usable: bool


def identify_valve(op: np.ndarray, mv: np.ndarray, split: Split | None = None,
                   config: IdentifyConfig | None = None) -> ValveReading:
    """S and J of a sticky valve from OP and its measured position MV (no process model).

    Parameters
    ----------
    op, mv : array_like
        Controller output and valve position (% of span), same length; NaN =
        gap (a stuck phase with a gap in MV is not read).
    split : Split, optional
        Given, its fit part is read, or fit + validation where the fit part
        holds fewer than ``valve_min_reversals`` reversals; never the test
        part (CONTRACT section 4).
    config : IdentifyConfig, optional
        ``valve_still`` and ``valve_min_reversals``.

    Returns
    -------
    ValveReading

    Notes
    -----
    The definitions of thesis 3.4 read directly: a stuck valve (MV constant)
    that slips against its last direction of motion has seen OP travel the
    band S from where it stuck (OP at its last moving sample), and jumps by
    J plus OP's overshoot past the band. For each such reversal the travel
    lies between OP's distance from the stick point one sample before the
    slip and at the slip; S is the median of the midpoints, and J the median
    of the slip's MV step less the travel beyond S. This holds for the
    Choudhury et al. (2005), Kano et al. (2004) and He et al. (2007) valves
    alike (for He's, S = fs + fd and J = fs - fd), whatever process follows,
    and from any point of a record (the stick point is read, not assumed).
    Stuck phases ended in the same direction (OP halting or reversing
    briefly) measure J on Kano's and He's valves and S on Choudhury's, so
    they are not read. An MV whose every sample moves (a noisy position
    transmitter) shows no stuck phase: then nothing is read.

    Examples
    --------
    >>> import numpy as np
    >>> from engine.valves import Kano
    >>> t = np.arange(3000)
    >>> op = 50 + 8 * np.sin(2 * np.pi * t / 200)
    >>> fit = identify_valve(op, Kano(S=4.0, J=1.5).response(op))
    >>> round(fit.S, 1), round(fit.J, 1), fit.usable
    (4.0, 1.5, True)
    """
    cfg = config or IdentifyConfig()
    op = np.asarray(op, dtype=float)
    mv = np.asarray(mv, dtype=float)
    if op.ndim != 1 or mv.shape != op.shape:
        raise InputError(f"op and mv must be 1-D of equal length, got shapes {op.shape} and {mv.shape}")
    if split is not None and split.n != op.size:
        raise InputError(f"the split is over {split.n} samples, op and mv have {op.size}")
    if split is None:
        return _read_valve(op, mv, cfg)
    fit = _read_valve(op[split.fit], mv[split.fit], cfg)
    if fit.usable:
        return fit
    # a slow loop's fit part may hold a single reversal: then fit + validation
    # (never the test part), as the seed quantification does
    return _read_valve(op[split.train], mv[split.train], cfg)


def _read_valve(op: np.ndarray, mv: np.ndarray, cfg: IdentifyConfig) -> ValveReading:
    """:func:`identify_valve` on one span of the record."""
    u = fill_gaps(op)
    m = mv
    if u.size < 3 or not np.isfinite(u).all() or np.isfinite(m).sum() < 3:
        raise InsufficientData(f"a valve reading needs OP and MV: {int(np.isfinite(m).sum())} finite MV samples "
                               f"of {u.size}")
    span = float(np.nanmax(m) - np.nanmin(m))
    dm = np.diff(m)
    # a sample moved where MV changed since the last one (NaN: unknown, so
    # neither a move nor a stuck sample: the phases around it are dropped)
    moved = np.abs(dm) > cfg.valve_still * max(span, 1e-300)
    t_mv = np.nonzero(moved)[0] + 1
    known = np.isfinite(dm)
    if t_mv.size < 2:
        return ValveReading(float("nan"), float("nan"), 0, False)
    ta, tb = t_mv[:-1], t_mv[1:]
    # stuck between two moves, no gap inside
    gap_free = np.cumsum(~known)
    stuck = (tb - ta >= 2) & (gap_free[tb - 1] == gap_free[ta - 1])
    d_a, d_b = np.sign(dm[ta - 1]), np.sign(dm[tb - 1])
    rev = stuck & (d_a * d_b < 0)
    ta, tb = ta[rev], tb[rev]
    k = int(ta.size)
    if k < cfg.valve_min_reversals:
        return ValveReading(float("nan"), float("nan"), k, False)
    hi = np.abs(u[tb] - u[ta])
    lo = np.abs(u[tb - 1] - u[ta])
    S = float(np.median(0.5 * (lo + hi)))
    J = float(np.median(np.maximum(np.abs(dm[tb - 1]) - (hi - S), 0.0)))
    return ValveReading(S=S, J=J, reversals=k, usable=True)
