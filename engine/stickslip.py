"""Stuck-then-slip episodes: a sticky valve found without a limit cycle.

On real plants a sticky valve often shows one or two slow cycles per window,
or OP ramping for a long time while PV stays frozen and then jumps (a
parallelogram in the PV-OP plane, thesis Fig. 3.1). This module finds such
episodes directly in the time series and measures each one's OP travel
during the stuck phase: a direct estimate of the deadband plus stickband S
(thesis section 3.4.2: the valve moves only once OP has travelled S).

find_stickslip  -- episodes (start, stop, op_travel, pv_jump), their count, the
                   median OP travel, and whether PV never moves while OP travels.
"""

from __future__ import annotations

from dataclasses import dataclass, replace
from functools import cached_property

import numba
import numpy as np
from numpy.typing import ArrayLike

from engine import _jit  # noqa: F401 - numba's cache loads made light before any kernel runs
from engine.errors import InputError, InsufficientData
from engine.series import fill_gaps

__all__ = ["StickSlipConfig", "Episode", "StickSlipResult", "find_stickslip"]


@dataclass(frozen=True)
class StickSlipConfig:
    """Thresholds of the stick-slip detector (all relative to measured noise).

    Attributes
    ----------
    hold_sigmas : float
        PV "holds" while it stays within this many PV noise standard
        deviations (after a 3-sample moving average) of the hold's running mean.
    min_hold : int
        Shortest hold in samples.
    jump_bands : float
        A slip moves PV by at least this many hold half-widths.
    max_transition : float
        The slip takes at most this fraction of the preceding hold's duration
        (a jump, not the gradual response of a healthy valve behind dead time).
    op_sigmas : float
        OP's fitted travel during the hold must exceed this many standard
        deviations of OP about its fitted line (a steady ramp, not wander).
    min_r2 : float
        The line must explain this share of OP's variance during the hold.
    range_fraction : float
        Floor of the hold half-width as a fraction of PV's 1-99 % range: PV
        within 2 % of its swing is holding even where the record has no noise.
    ramp_resid : float
        PV that is only noise (std within 1.5 x its noise) while OP ramps over
        the whole record by more than this many OP residual deviations is
        "frozen": PV never moves while OP travels.
    flat_abs : float
        A signal whose range is below this (absolute) is constant: values of
        absurd scale (1e-60) come from broken scaling, not from a process.
    crest_sigmas : float
        A hold whose PV rises and falls inside the band -- a parabola with
        its vertex in the middle 60 % of the hold and a sagitta of at least
        this many noise deviations (four standard errors, half the band) -- is the
        flat crest of a smooth swing, not a frozen PV: a stuck valve leaves
        PV settling monotonically towards its rest (first-order or
        overdamped process). 0 switches the check off.
    scales : tuple of int
        Block lengths at which the record is searched (block means of OP and
        PV) when the samples themselves show no episode; the scale with the
        most episodes is reported. A slip smaller than the sample noise band
        (a small J under noise) shows on the means of long holds.
    min_scale_samples : int
        A scale is searched only while it leaves at least this many blocks.
    max_reach_blocks : int
        On block means the slip must reach 80 % of its jump within this many
        blocks: a slip is a step at that scale, a smooth swing is not.
    """

    hold_sigmas: float = 3.0
    min_hold: int = 5
    jump_bands: float = 2.0
    max_transition: float = 0.5
    op_sigmas: float = 4.0
    min_r2: float = 0.8
    flat_abs: float = 1e-9
    range_fraction: float = 0.02
    ramp_resid: float = 10.0
    crest_sigmas: float = 2.0
    scales: tuple[int, ...] = (1, 4, 16)
    min_scale_samples: int = 100
    max_reach_blocks: int = 3


@dataclass(frozen=True)
class Episode:
    """One stuck-then-slip episode.

    Attributes
    ----------
    start, stop : int
        Sample indices of the stuck phase (PV holding); the slip follows ``stop``.
    op_travel : float
        OP's net travel during the stuck phase (% of span, signed).
    pv_jump : float
        PV's change across the slip (PV units, signed).
    """

    start: int
    stop: int
    op_travel: float
    pv_jump: float


@dataclass(frozen=True)
class StickSlipResult:
    """Stick-slip episodes of one loop.

    Attributes
    ----------
    episodes : tuple of Episode
        Episodes consistent with the loop's process-gain sign, in time order.
    count : int
        ``len(episodes)``.
    S : float
        Median |op_travel| over the episodes (% of span): a direct stiction
        estimate; NaN without episodes.
    gain_sign : int
        +1 or -1, the sign of PV's jump relative to OP's travel that the
        majority of candidate episodes share (0 when none).
    pv_frozen : bool
        PV never moves (beyond its noise or resolution) while OP travels: a
        stuck valve or a dead instrument.
    op_travel_total : float
        OP's range over the record (% of span).
    pv_noise : float
        Robust PV noise standard deviation used for the hold band.
    reason : str
        One sentence for the report.
    n_candidates : int
        Holds followed by a jump, before the direction check.
    consistency : float
        Share of candidates whose jump follows OP's push with the majority
        gain sign: ~1 for stick-slip, ~0.5 for holds and moves that chance
        (a disturbance) puts side by side.
    scale : int
        Block length (samples) of the means the episodes were found on (1: the
        samples themselves).
    """

    episodes: tuple[Episode, ...]
    count: int
    S: float
    gain_sign: int
    pv_frozen: bool
    op_travel_total: float
    pv_noise: float
    reason: str
    n_candidates: int = 0
    consistency: float = float("nan")
    scale: int = 1

    @cached_property
    def columns(self) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """The episodes' starts, stops (int) and OP travels as arrays: read once
        per result, as the evidence table is rebuilt ~40 times per loop
        (:func:`engine.diagnose.marginal`) and a day's record holds thousands
        of episodes."""
        n = len(self.episodes)
        start = np.fromiter((ep.start for ep in self.episodes), dtype=np.int64, count=n)
        stop = np.fromiter((ep.stop for ep in self.episodes), dtype=np.int64, count=n)
        travel = np.fromiter((ep.op_travel for ep in self.episodes), dtype=float, count=n)
        return start, stop, travel

    def hold_offset(self, error: np.ndarray) -> float:
        """The largest |median control error| over the episodes' stuck phases,
        in PV noise standard deviations (NaN without episodes or noise).

        A valve stuck through its band holds PV away from SP: the control error
        is what winds OP up through the band, and after a slip PV overshoots
        and sticks off SP. Holds with PV at SP within its noise while OP ramps
        are the controller following a drifting load with a moving valve (the
        loop in control keeps PV at SP), not a stuck one (issue 17, c_drift).

        Parameters
        ----------
        error : ndarray
            SP - PV, same samples as the episodes' indices (``scale`` 1 only:
            block-mean episodes index the blocks).
        """
        if not self.episodes or not (self.pv_noise > 0) or self.scale != 1:
            return float("nan")
        start, stop, _ = self.columns
        med = [abs(float(np.median(error[a:b + 1]))) for a, b in zip(start, stop, strict=True)]
        return float(max(med)) / self.pv_noise


@numba.njit(cache=True)
def _hold_runs(x, band, min_len):  # pragma: no cover - compiled
    """Maximal runs where x stays within +-band of the run's running mean."""
    n = x.shape[0]
    starts = np.empty(n, dtype=np.int64)
    stops = np.empty(n, dtype=np.int64)
    m = 0
    i = 0
    while i < n:
        s = x[i]
        c = 1
        j = i + 1
        # One stray sample outside the band (a noise spike) does not end the
        # hold; two in a row do.
        while j < n:
            if abs(x[j] - s / c) <= band:
                s += x[j]
                c += 1
                j += 1
            elif j + 1 < n and abs(x[j + 1] - s / c) <= band:
                j += 1
            else:
                break
        if c >= min_len:
            starts[m] = i
            stops[m] = j - 1
            m += 1
            i = j
        else:
            i += 1
    return starts[:m], stops[:m]


@numba.njit(cache=True)
def _excursions(ys, ends, spans, lvl0):  # pragma: no cover - compiled
    """Largest departure of ys from lvl0 within spans[i] samples after ends[i],
    and the samples taken to reach 80 % of it."""
    n = ys.shape[0]
    m = ends.shape[0]
    jump = np.zeros(m)
    reach = np.zeros(m, dtype=np.int64)
    for i in range(m):
        a = ends[i] + 1
        b = min(n, a + spans[i])
        best = 0.0
        for j in range(a, b):
            d = ys[j] - lvl0[i]
            if abs(d) > abs(best):
                best = d
        jump[i] = best
        r = spans[i]
        for j in range(a, b):
            if abs(ys[j] - lvl0[i]) >= 0.8 * abs(best):
                r = j - ends[i]
                break
        reach[i] = r
    return jump, reach


def _crests(ys: np.ndarray, s0: np.ndarray, e0: np.ndarray, cand: np.ndarray, sigma: float,
            band: float, sigmas: float) -> np.ndarray:
    """Which candidate holds are crests of a smooth swing (see ``StickSlipConfig.crest_sigmas``).

    A least-squares parabola ``c0 + c1 x + c2 x^2`` on each hold mapped to
    x in [-1, 1], all holds at once from cumulative sums (the grid is
    symmetric, so the odd moments vanish and c1, c2 have closed forms); its
    vertex -c1 / (2 c2) and sagitta |c2| decide. The standard error of c2 for
    L samples of white noise is ~3.35 sigma / sqrt(L), times sqrt(3) for the
    3-sample mean that smooths ys. The sagitta must also reach half the hold
    band: where the band is set by resolution or the record's range rather
    than by noise (noise-free, quantised), a curvature far inside it is no swing.
    """
    out = np.zeros(s0.size, dtype=bool)
    idx = np.nonzero(cand & (e0 - s0 + 1 >= 7))[0]
    if idx.size == 0:
        return out
    a, b = s0[idx], e0[idx] + 1
    L = (b - a).astype(float)
    t = np.arange(ys.size, dtype=float)
    c_y = np.concatenate(([0.0], np.cumsum(ys)))
    c_ty = np.concatenate(([0.0], np.cumsum(t * ys)))
    c_tty = np.concatenate(([0.0], np.cumsum(t * t * ys)))
    sy, sty, stty = c_y[b] - c_y[a], c_ty[b] - c_ty[a], c_tty[b] - c_tty[a]
    h = (L - 1.0) / 2.0
    m = a + h
    sxy = (sty - m * sy) / h
    sxxy = (stty - 2.0 * m * sty + m * m * sy) / (h * h)
    s2 = L * (L * L - 1.0) / 12.0 / (h * h)  # sum of x^2 over the grid
    s4 = L * (L * L - 1.0) * (3.0 * L * L - 7.0) / 240.0 / h ** 4  # sum of x^4
    c2 = (L * sxxy - s2 * sy) / (L * s4 - s2 * s2)
    c1 = sxy / s2
    with np.errstate(divide="ignore", invalid="ignore"):
        vertex = np.where(c2 != 0.0, -c1 / (2.0 * c2), np.inf)
    se = 3.35 * np.sqrt(3.0) * sigma / np.sqrt(L)
    out[idx] = (np.abs(vertex) <= 0.6) & (np.abs(c2) >= np.maximum(np.maximum(sigmas * sigma, 4.0 * se),
                                                                  0.5 * band))
    return out


def _finite(name: str, x: ArrayLike) -> np.ndarray:
    a = np.asarray(x, dtype=float)
    if a.ndim != 1:
        raise InputError(f"{name} must be 1-D, got shape {a.shape}")
    ok = np.isfinite(a)
    if ok.sum() < 20:
        raise InsufficientData(f"{name} must have >= 20 finite samples, got {int(ok.sum())}")
    return fill_gaps(a, name)


def _step_noise(x: np.ndarray) -> float:
    """Robust std of the random part of x's steps (from second differences, so
    that ramps, the signal of interest, do not count as noise)."""
    d = np.diff(x, n=2)
    return float(1.4826 * np.median(np.abs(d - np.median(d))) / np.sqrt(2.0))


def _quantum(x: np.ndarray) -> float:
    d = np.abs(np.diff(x))
    d = d[d > 1e-12 * max(1.0, float(np.max(np.abs(x))))]
    # A resolution shows only where PV steps often; a few steps are the signal.
    return float(np.quantile(d, 0.05)) if d.size >= 20 else 0.0


def find_stickslip(op: np.ndarray, pv: np.ndarray, config: StickSlipConfig | None = None) -> StickSlipResult:
    """Find stuck-then-slip episodes in OP and PV.

    Parameters
    ----------
    op : ndarray
        Controller output (% of span).
    pv : ndarray
        Process variable (or the valve position, to look at the valve itself).
    config : StickSlipConfig, optional
        Thresholds (defaults documented there).

    Returns
    -------
    StickSlipResult

    Notes
    -----
    1. PV is lightly smoothed (3 samples) and cut into *holds*: maximal runs
       that stay within ``hold_sigmas`` noise deviations of their running mean
       (the noise from the MAD of first differences, floored at the PV
       resolution so coarse quantisation does not make every step a jump).
    2. An episode is a hold during which OP ramps steadily (a fitted line's
       travel above ``op_sigmas`` residual deviations, R^2 >= ``min_r2``) followed, within ``max_transition`` of the hold's duration,
       by a PV jump of at least ``jump_bands`` band widths: the valve stuck
       while the controller wound up, then slipped (Choudhury model, thesis
       3.4.2). A healthy valve behind a dead time moves PV gradually, over a
       transition as long as OP's ramp, and is not counted.
    3. The jump must have the sign of OP's travel times the process-gain sign
       shared by most candidates (a slip moves PV the way OP pushed it).
    4. PV frozen: PV's range is within its noise band (or below ``flat_abs``:
       absurd scales such as 1e-60 are constant) while OP travels more than
       its own step noise allows.

    Examples
    --------
    >>> import numpy as np
    >>> op = np.concatenate([np.linspace(50, 53, 300), np.full(200, 53.0)])
    >>> pv = np.where(np.arange(500) < 300, 10.0, 13.0)
    >>> find_stickslip(op, pv).count
    1
    """
    cfg = config or StickSlipConfig()
    u = _finite("op", op)
    y = _finite("pv", pv)
    if u.size != y.size:
        raise InputError(f"op and pv must have the same length, got {u.size} and {y.size}")
    best = _find_at_scale(u, y, cfg)
    if best.pv_frozen or best.count:
        return best
    for m in cfg.scales:
        nb = u.size // m
        if m <= 1 or nb < cfg.min_scale_samples:
            continue
        # block means: the noise shrinks by sqrt(m) and stays white, so a slip
        # smaller than the sample noise band but long holds show at this scale
        ub = u[: nb * m].reshape(nb, m).mean(axis=1)
        yb = y[: nb * m].reshape(nb, m).mean(axis=1)
        r = _find_at_scale(ub, yb, cfg, max_reach=cfg.max_reach_blocks)
        if r.count > best.count and not r.pv_frozen:
            # back to sample indices; OP's total travel is the samples' own
            eps = tuple(replace(ep, start=ep.start * m, stop=ep.stop * m + m - 1) for ep in r.episodes)
            best = replace(r, episodes=eps, op_travel_total=best.op_travel_total,
                           reason=r.reason + f" (on {m}-sample means)", scale=m)
    return best


def _find_at_scale(u: np.ndarray, y: np.ndarray, cfg: StickSlipConfig,
                   max_reach: int | None = None) -> StickSlipResult:
    """:func:`find_stickslip` on one time scale (u, y finite, same length).

    ``max_reach``: the slip must reach 80 % of its jump within this many
    samples of the scale (on block means: a slip is a step, a slow swing
    leaving its crest takes many blocks).
    """
    n = y.size
    op_range = float(np.ptp(u))
    op_step = _step_noise(u)
    op_floor = max(1e-6 * max(1.0, float(np.max(np.abs(u)))), cfg.flat_abs)
    # OP "travels" when its range clearly exceeds what its own step noise
    # wanders in the record (and is not numerically zero).
    op_travels = op_range > max(op_floor, cfg.op_sigmas * op_step * np.sqrt(n) * 0.25)

    y_range = float(np.ptp(y))
    if y_range <= cfg.flat_abs:
        # PV exactly constant: any OP move beyond its own step noise went unanswered.
        moved = op_range > max(op_floor, 5.0 * op_step)
        reason = (f"PV is constant (range {y_range:.3g}) while OP travels {op_range:.3g} %: "
                  "stuck valve or dead instrument" if moved else
                  f"PV and OP are both constant (PV range {y_range:.3g})")
        return StickSlipResult((), 0, float("nan"), 0, bool(moved), op_range, 0.0, reason)

    ys = np.convolve(y, np.ones(3) / 3.0, mode="same")
    ys[0], ys[-1] = y[0], y[-1]
    y_step = _step_noise(y)  # two medians over the record: once
    sigma = y_step / np.sqrt(2.0) / np.sqrt(3.0)  # sample noise, after 3-sample mean
    q = _quantum(y)
    lo, hi = np.quantile(ys, [0.01, 0.99])
    band = max(cfg.hold_sigmas * sigma, q, cfg.range_fraction * float(hi - lo),
               1e-9 * max(1.0, float(np.max(np.abs(y)))))

    # PV only noise while OP ramps cleanly over the whole record: the valve
    # does not move PV (or the instrument is dead).
    # (Samples with OP pinned at a limit are left out: there OP cannot travel.)
    sigma_raw = y_step / np.sqrt(3.0)
    lo_u, hi_u = float(u.min()), float(u.max())
    pinned = np.zeros(n, dtype=bool)
    for lim in (lo_u, hi_u):
        # at (or riding within 2 % of OP's range of) a limit it sits on >= 5 % of the time
        at = np.abs(u - lim) <= max(0.02 * op_range, 1e-9 * max(1.0, abs(lim)))
        if (np.abs(u - lim) <= 1e-9 * max(1.0, abs(lim))).mean() >= 0.05:
            pinned |= at
    # the longest stretch with OP off its limits
    edges = np.diff(np.concatenate(([0], (~pinned).astype(np.int8), [0])))
    r0, r1 = np.nonzero(edges == 1)[0], np.nonzero(edges == -1)[0]
    free = np.arange(0)
    if r0.size:
        k = int(np.argmax(r1 - r0))
        free = np.arange(r0[k], r1[k])
    noise_only = False
    ramp_travel = 0.0
    if free.size >= 20 and float(np.std(y)) <= 1.5 * sigma_raw:
        tt = free.astype(float)
        slope, icpt = np.polyfit(tt, u[free], 1)
        resid = float(np.std(u[free] - (slope * tt + icpt)))
        ramp_travel = abs(slope) * float(tt[-1] - tt[0])
        noise_only = ramp_travel >= cfg.ramp_resid * resid and ramp_travel > op_floor
    if noise_only and op_travels:
        reason = (f"PV shows only its noise (std {np.std(y):.3g}) while OP ramps {ramp_travel:.3g} % "
                  "steadily: PV never moves while OP travels -- stuck valve or dead instrument")
        return StickSlipResult((), 0, float("nan"), 0, True, op_range, sigma, reason)
    if y_range <= 2.0 * band and op_travels:
        reason = (f"PV never leaves its noise band (range {y_range:.3g}) while OP travels "
                  f"{op_range:.3g} %: stuck valve or dead instrument")
        return StickSlipResult((), 0, float("nan"), 0, True, op_range, sigma, reason)

    starts, stops = _hold_runs(ys, band, cfg.min_hold)
    if starts.size < 1:
        return StickSlipResult((), 0, float("nan"), 0, False, op_range, sigma,
                               "no stuck-then-slip episode: PV never holds then jumps")
    # Every hold is a candidate stuck phase; the slip must follow it.
    s0, e0 = starts, stops
    hold_len = e0 - s0 + 1
    # OP during the hold: a least-squares line through it (cumulative sums,
    # vectorised over holds). Stuck valve => PV constant => the error is
    # constant => integral action ramps OP linearly; its residual is the
    # proportional part of the noise, white, not a wander.
    L = hold_len.astype(float)
    tt = np.arange(n, dtype=float)
    c1 = np.concatenate(([0.0], np.cumsum(u)))
    ct = np.concatenate(([0.0], np.cumsum(tt)))
    ctt = np.concatenate(([0.0], np.cumsum(tt * tt)))
    ctu = np.concatenate(([0.0], np.cumsum(tt * u)))
    cuu = np.concatenate(([0.0], np.cumsum(u * u)))
    a, b = s0, e0 + 1
    su, st_, stt, stu, suu = (c1[b] - c1[a], ct[b] - ct[a], ctt[b] - ctt[a], ctu[b] - ctu[a],
                              cuu[b] - cuu[a])
    sxx = stt - st_ * st_ / L
    sxy = stu - st_ * su / L
    syy = np.maximum(suu - su * su / L, 0.0)
    slope = sxy / np.maximum(sxx, 1e-300)
    travel = slope * (L - 1.0)
    r2 = np.where(syy > 0, sxy * sxy / np.maximum(sxx * syy, 1e-300), 0.0)
    resid = np.sqrt(np.maximum(syy - slope * sxy, 0.0) / np.maximum(L - 2.0, 1.0))
    steady = (np.abs(travel) > np.maximum(cfg.op_sigmas * resid, op_floor)) & (
        r2 >= cfg.min_r2) & (e0 < n - 2)
    # PV across the slip: its largest departure from the hold's closing level
    # within max_transition of the hold's duration, reached (80 %) in that time.
    cy = np.concatenate(([0.0], np.cumsum(ys)))
    k_end = np.minimum(hold_len, 5)
    lvl0 = (cy[e0 + 1] - cy[e0 + 1 - k_end]) / k_end
    spans = np.maximum((cfg.max_transition * hold_len).astype(np.int64), 2)
    jump = np.zeros(s0.size)
    idx = np.nonzero(steady)[0]
    if idx.size:
        jump[idx], reach_i = _excursions(ys, e0[idx].astype(np.int64), spans[idx], lvl0[idx])
        if max_reach is not None:
            jump[idx[reach_i > max_reach]] = 0.0
    jumps = np.abs(jump) >= cfg.jump_bands * 2.0 * band
    cand = steady & jumps
    if cfg.crest_sigmas > 0:
        cand &= ~_crests(ys, s0, e0, cand, sigma, band, cfg.crest_sigmas)
    if not cand.any():
        return StickSlipResult((), 0, float("nan"), 0, False, op_range, sigma,
                               "no stuck-then-slip episode: PV never holds while OP ramps, then jumps")
    direction = np.sign(jump[cand]) * np.sign(travel[cand])
    gain_sign = 1 if direction.sum() >= 0 else -1
    keep = np.nonzero(cand)[0][direction == gain_sign]
    n_cand = int(cand.sum())
    consistency = keep.size / n_cand
    # python scalars in one conversion per column (a day's record holds thousands of episodes)
    eps = tuple(Episode(*row) for row in zip(s0[keep].astype(np.int64).tolist(), e0[keep].astype(np.int64).tolist(),
                                             travel[keep].astype(float).tolist(), jump[keep].astype(float).tolist(), strict=True))
    S = float(np.median(np.abs(travel[keep]))) if keep.size else float("nan")
    reason = (f"{len(eps)} stuck-then-slip episode(s): PV held within +-{band:.3g} while OP "
              f"travelled a median {S:.3g} %, then jumped")
    return StickSlipResult(eps, len(eps), S, gain_sign, False, op_range, sigma, reason, n_cand,
                           float(consistency))
