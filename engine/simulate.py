"""Closed-loop simulation: process, PI(D) controller, compensator, sticky valve.

The loop of thesis section 4.3 (Fig. 4.4): a setpoint, a PI controller in
velocity form, an optional compensator (engine.compensators), a valve model
(engine.valves), an installed valve characteristic, a discrete process with
dead time, additive load disturbances and measurement noise.

The time loop is one numba kernel vectorised across ``k`` candidate rows:
every row may carry its own valve parameters, compensator settings and
controller tuning, while the process, setpoint, load and noise (common random
numbers) are shared. Compensation prediction and tuning call it once per
loop with all scenarios as rows.

Public names
------------
DiscreteProcess   -- G(z) = z^-delay B(z^-1)/A(z^-1), sampled every ts seconds
fopdt             -- zero-order-hold first-order-plus-dead-time process
integrating       -- zero-order-hold integrator with dead time (level-like)
thesis_process    -- the thesis loop's G(z) = (1.45z - 1)/(z^4 - 0.8z^3) (eq. 4.6)
PI                -- velocity-form PI(D) controller with output limits (anti-windup)
Sinusoid, Step, FilteredNoise -- additive load disturbances at the process output
setpoint_sequence -- piecewise-constant setpoint from (time, value) pairs
simulate_loop     -- one closed-loop run -> SimulatedLoop (series, .to_loop())
simulate_batch    -- k candidate rows in one kernel call -> BatchSimulation (summaries)
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass, field
from typing import Protocol

import numba
import numpy as np
import numpy.typing as npt

from engine import compensators as _compensators
from engine import valves as _valves
from engine._jit import cache_depends_on
from engine.compensators import (
    N_COMP_PARAMS,
    N_COMP_STATE,
    Compensator,
    comp_init,
    comp_observe,
    comp_step,
)
from engine.errors import InputError
from engine.series import lfilter
from engine.types import Loop
from engine.valves import ValveModel

__all__ = [
    "DiscreteProcess",
    "fopdt",
    "integrating",
    "thesis_process",
    "PI",
    "Sinusoid",
    "Step",
    "FilteredNoise",
    "setpoint_sequence",
    "SimulatedLoop",
    "BatchSimulation",
    "simulate_loop",
    "simulate_batch",
    "CHARACTERISTICS",
]

#: Installed valve characteristics between valve position and flow (% of span).
CHARACTERISTICS = ("linear", "equal_percentage", "quick_opening")

_valve_init = _valves.valve_init
_valve_step = _valves.valve_step


# --------------------------------------------------------------------------- process


@dataclass(frozen=True)
class DiscreteProcess:
    """A sampled linear process with whole-sample dead time.

    ``y(t) = sum_i num[i] u(t - delay - i) - sum_{j>=1} den[j] y(t - j)``, i.e.
    G(z) = z^-delay (num[0] + num[1] z^-1 + ...) / (1 + den[1] z^-1 + ...),
    in deviation variables (u is flow minus its initial value).

    Parameters
    ----------
    num, den : array_like
        Numerator and denominator coefficients in powers of z^-1; ``den`` is
        normalised so that ``den[0] = 1``.
    delay : int
        Extra dead time in samples (>= 0).
    ts : float
        Sampling time in seconds.

    Notes
    -----
    The process must be strictly proper (``num[0] = 0`` or ``delay >= 1``): a
    sampled plant cannot react in the same sample in which the valve moves, and
    the loop would otherwise be algebraic.
    """

    num: tuple[float, ...]
    den: tuple[float, ...]
    delay: int = 0
    ts: float = 1.0

    def __post_init__(self) -> None:
        num = np.atleast_1d(np.asarray(self.num, dtype=float))
        den = np.atleast_1d(np.asarray(self.den, dtype=float))
        if num.ndim != 1 or num.size == 0 or not np.isfinite(num).all():
            raise InputError(f"process num must be a non-empty 1-D finite array, got {self.num!r}")
        if den.ndim != 1 or den.size == 0 or not np.isfinite(den).all() or den[0] == 0:
            raise InputError(f"process den must be 1-D finite with den[0] != 0, got {self.den!r}")
        delay = int(self.delay)
        if delay != self.delay or delay < 0:
            raise InputError(f"process delay must be a whole number of samples >= 0, got {self.delay!r}")
        if not (np.isfinite(self.ts) and self.ts > 0):
            raise InputError(f"process ts must be a positive number of seconds, got {self.ts!r}")
        if delay == 0 and num[0] != 0:
            raise InputError(
                "process must be strictly proper: num[0] must be 0 when delay is 0 "
                f"(got num[0]={num[0]!r}); add one sample of delay"
            )
        num = num / den[0]
        den = den / den[0]
        object.__setattr__(self, "num", tuple(float(v) for v in num))
        object.__setattr__(self, "den", tuple(float(v) for v in den))
        object.__setattr__(self, "delay", delay)
        object.__setattr__(self, "ts", float(self.ts))

    @property
    def gain(self) -> float:
        """Steady-state gain G(1) (``inf`` for an integrating process)."""
        a = float(np.sum(self.den))
        b = float(np.sum(self.num))
        if abs(a) < 1e-12:
            return float("inf") if b >= 0 else float("-inf")
        return b / a

    @property
    def integrating(self) -> bool:
        """True when A(1) = 0 (a pole at z = 1)."""
        return abs(float(np.sum(self.den))) < 1e-12

    def response(self, u: npt.ArrayLike) -> np.ndarray:
        """Open-loop output for input deviations ``u`` (zero initial state).

        Parameters
        ----------
        u : array_like
            Input (flow) deviations, shape (n,) or (k, n) (filtered along the last axis).

        Returns
        -------
        np.ndarray
            Output deviations, same shape.
        """
        u = np.asarray(u, dtype=float)
        num, den = self._arrays()
        b = np.concatenate([np.zeros(self.delay), num])
        return lfilter(b, den, u)

    def _arrays(self) -> tuple[np.ndarray, np.ndarray]:
        return np.asarray(self.num, dtype=float), np.asarray(self.den, dtype=float)


def fopdt(K: float, tau: float, theta: float, ts: float = 1.0) -> DiscreteProcess:
    """First-order-plus-dead-time process K e^{-theta s}/(tau s + 1), sampled with a ZOH.

    Parameters
    ----------
    K : float
        Steady-state gain (PV units per % flow).
    tau : float
        Time constant in seconds (>= 0; 0 gives a pure gain with dead time).
    theta : float
        Dead time in seconds (>= 0); a fractional part is kept exactly by the
        modified z-transform.
    ts : float
        Sampling time in seconds.

    Returns
    -------
    DiscreteProcess

    Notes
    -----
    With a = exp(-ts/tau) and theta = (d + f) ts, 0 <= f < 1:
    y(t+1) = a y(t) + K (1 - a^{1-f}) u(t-d) + K (a^{1-f} - a) u(t-d-1).

    Examples
    --------
    >>> p = fopdt(2.0, 10.0, 3.0, ts=1.0)
    >>> round(p.gain, 6)
    2.0
    """
    for name, v in (("K", K), ("tau", tau), ("theta", theta), ("ts", ts)):
        if not np.isfinite(v):
            raise InputError(f"fopdt {name} must be finite, got {v!r}")
    if tau < 0 or theta < 0 or ts <= 0:
        raise InputError(f"fopdt needs tau >= 0, theta >= 0, ts > 0; got tau={tau}, theta={theta}, ts={ts}")
    d = int(np.floor(theta / ts + 1e-9))
    f = theta / ts - d
    if f < 1e-9:
        f = 0.0
    if tau == 0:
        # pure gain, one sample of hold plus dead time
        return DiscreteProcess((0.0, K * (1 - f), K * f), (1.0,), d, ts)
    a = float(np.exp(-ts / tau))
    af = a ** (1.0 - f)
    num = (0.0, K * (1.0 - af), K * (af - a))
    return DiscreteProcess(num, (1.0, -a), d, ts)


def integrating(K: float, theta: float = 0.0, ts: float = 1.0) -> DiscreteProcess:
    """Integrating process K e^{-theta s}/s (a level loop), sampled with a ZOH.

    Parameters
    ----------
    K : float
        Integration rate (PV units per second per % flow).
    theta : float
        Dead time in seconds (rounded to whole samples).
    ts : float
        Sampling time in seconds.

    Returns
    -------
    DiscreteProcess
        y(t+1) = y(t) + K ts u(t - d).
    """
    if not (np.isfinite(K) and np.isfinite(theta) and theta >= 0 and ts > 0):
        raise InputError(f"integrating needs finite K, theta >= 0, ts > 0; got K={K}, theta={theta}, ts={ts}")
    d = int(round(theta / ts))
    return DiscreteProcess((0.0, K * ts), (1.0, -1.0), d, ts)


def thesis_process() -> DiscreteProcess:
    """The process of the thesis loop, G(z) = (1.45z - 1)/(z^4 - 0.8z^3), Ts = 1 s.

    Thesis eq. 4.6 (after Choudhury et al.); in powers of z^-1 it is
    z^-3 (1.45 - z^-1)/(1 - 0.8 z^-1), steady-state gain 2.25.
    """
    return DiscreteProcess((0.0, 0.0, 0.0, 1.45, -1.0), (1.0, -0.8), 0, 1.0)


# --------------------------------------------------------------------------- controller


@dataclass(frozen=True)
class PI:
    """PI(D) controller in velocity form with output limits.

    delta op(t) = Kc [delta e(t) + ts/Ti e(t)] - Kc Td/ts [pv(t) - 2 pv(t-1) + pv(t-2)],
    op clipped to [op_lo, op_hi]. Clipping the incremental form is its
    anti-windup: the integral cannot run on while the output saturates.

    Parameters
    ----------
    Kc : float
        Proportional gain (% per PV unit); negative for a reverse-acting process.
    Ti : float
        Integral (reset) time in seconds; ``inf`` gives P(D) only.
    ts : float
        Sampling time in seconds.
    Td : float
        Derivative time in seconds (on the measurement, so setpoint steps do
        not kick the output). Default 0 (PI).
    op_lo, op_hi : float
        Output limits, % of span. Default 0 and 100.
    bias : float
        Initial output (and valve position), %. Default 50.

    Examples
    --------
    >>> PI(0.15, 1.0, 1.0)  # the thesis controller (section 4.3)
    PI(Kc=0.15, Ti=1.0, ts=1.0, Td=0.0, op_lo=0.0, op_hi=100.0, bias=50.0)
    """

    Kc: float
    Ti: float
    ts: float = 1.0
    Td: float = 0.0
    op_lo: float = 0.0
    op_hi: float = 100.0
    bias: float = 50.0

    def __post_init__(self) -> None:
        if not np.isfinite(self.Kc):
            raise InputError(f"PI Kc must be finite, got {self.Kc!r}")
        if not (self.Ti > 0):
            raise InputError(f"PI Ti must be > 0 seconds (inf for no integral), got {self.Ti!r}")
        if not (np.isfinite(self.ts) and self.ts > 0):
            raise InputError(f"PI ts must be a positive number of seconds, got {self.ts!r}")
        if not (np.isfinite(self.Td) and self.Td >= 0):
            raise InputError(f"PI Td must be >= 0, got {self.Td!r}")
        if not (self.op_lo < self.op_hi):
            raise InputError(f"PI needs op_lo < op_hi, got {self.op_lo!r}, {self.op_hi!r}")
        if not (self.op_lo <= self.bias <= self.op_hi):
            raise InputError(f"PI bias must lie in [op_lo, op_hi], got {self.bias!r}")
        for name in ("Kc", "Ti", "ts", "Td", "op_lo", "op_hi", "bias"):
            object.__setattr__(self, name, float(getattr(self, name)))

    def _row(self) -> np.ndarray:
        ki = 0.0 if np.isinf(self.Ti) else self.ts / self.Ti
        return np.array([self.Kc, ki, self.Td / self.ts, self.bias])


# --------------------------------------------------------------------------- disturbances


@dataclass(frozen=True)
class Sinusoid:
    """Load disturbance amplitude sin(2 pi t / period + phase), added to the PV."""

    amplitude: float
    period: float
    phase: float = 0.0

    def series(self, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The disturbance at times ``t`` (seconds)."""
        if not (self.period > 0):
            raise InputError(f"Sinusoid period must be > 0 seconds, got {self.period!r}")
        return self.amplitude * np.sin(2 * np.pi * t / self.period + self.phase)


@dataclass(frozen=True)
class Step:
    """Load step of ``size`` PV units from time ``at`` (seconds) on."""

    size: float
    at: float = 0.0

    def series(self, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The disturbance at times ``t`` (seconds)."""
        return np.where(t >= self.at, self.size, 0.0)


@dataclass(frozen=True)
class FilteredNoise:
    """White noise through a first-order filter 1/(tau s + 1), variance ``var`` at the output."""

    var: float
    tau: float = 10.0

    def series(self, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """A realisation at times ``t`` (seconds), drawn from ``rng``."""
        if not (self.var >= 0 and self.tau > 0):
            raise InputError(f"FilteredNoise needs var >= 0 and tau > 0, got {self.var!r}, {self.tau!r}")
        ts = float(t[1] - t[0]) if t.size > 1 else 1.0
        a = np.exp(-ts / self.tau)
        w = rng.standard_normal(t.size) * np.sqrt(self.var * (1 - a * a))
        return lfilter(np.array([1.0]), np.array([1.0, -a]), w)


def setpoint_sequence(n: int, steps: Sequence[tuple[float, float]], ts: float = 1.0,
                      initial: float = 0.0) -> np.ndarray:
    """Piecewise-constant setpoint: ``initial``, then each (time s, value) from its time on.

    Examples
    --------
    >>> setpoint_sequence(5, [(2.0, 1.0)])
    array([0., 0., 1., 1., 1.])
    """
    t = ts * np.arange(n)
    sp = np.full(n, float(initial))
    for at, value in sorted(steps):
        sp[t >= at] = value
    return sp


# --------------------------------------------------------------------------- kernel

_STATS = ("mean_pv", "var_pv", "mean_op", "var_op", "mean_mv", "var_mv", "iae", "var_u", "max_abs_e",
          "frac_sat")
_NSTAT = len(_STATS)


@numba.njit(cache=True)
def _flow(mv, char_id, char_r):
    if char_id == 1:
        return 100.0 * char_r ** (mv / 100.0 - 1.0)
    if char_id == 2:
        return 100.0 * np.sqrt(max(mv, 0.0) / 100.0)
    return mv


@numba.njit(cache=True)
def _closed_loop(num, den, delay, ctrl, op_lo, op_hi, vkid, vpar, nvs, cpar, sp, load, z, noise_sd,
                 pv0, char_id, char_r, ts, skip, store, out_pv, out_op, out_mv, out_u, stats):
    k = stats.shape[0]
    n = sp.shape[0]
    nb = num.shape[0]
    na = den.shape[0]
    f = np.zeros(n)
    y = np.zeros(n)
    vstate = np.zeros(max(nvs, 1))
    cstate = np.zeros(N_COMP_STATE)
    m = n - skip
    for r in range(k):
        c = ctrl[r if ctrl.shape[0] > 1 else 0]
        kc = c[0]
        ki = c[1]
        kd = c[2]
        vp = vpar[r if vpar.shape[0] > 1 else 0]
        cp = cpar[r if cpar.shape[0] > 1 else 0]
        sd = noise_sd[r if noise_sd.shape[0] > 1 else 0]
        op = min(max(c[3], op_lo), op_hi)
        for i in range(vstate.shape[0]):
            vstate[i] = 0.0
        _valve_init(vkid, vp, vstate, op)
        f0 = _flow(min(max(op, 0.0), 100.0), char_id, char_r)
        comp_init(cp, cstate, op)
        ref = op
        e1 = 0.0
        pv1 = pv0
        pv2 = pv0
        s_pv = 0.0
        q_pv = 0.0
        s_op = 0.0
        q_op = 0.0
        s_mv = 0.0
        q_mv = 0.0
        s_u = 0.0
        q_u = 0.0
        iae = 0.0
        emax = 0.0
        nsat = 0
        for t in range(n):
            acc = 0.0
            for i in range(nb):
                j = t - delay - i
                if j >= 0:
                    acc += num[i] * f[j]
            for i in range(1, na):
                j = t - i
                if j >= 0:
                    acc -= den[i] * y[j]
            y[t] = acc
            pv = pv0 + acc + load[t] + sd * z[t]
            e = sp[t] - pv
            if t == 0:
                e1 = e  # bumpless start: no proportional kick from the first error
                pv1 = pv
                pv2 = pv
            op = op + kc * ((e - e1) + ki * e) - kc * kd * (pv - 2.0 * pv1 + pv2)
            op = min(max(op, op_lo), op_hi)
            e1 = e
            pv2 = pv1
            pv1 = pv
            u = comp_step(cp, cstate, op, t)
            u = min(max(u, 0.0), 100.0)
            mv = _valve_step(vkid, vp, vstate, u)
            comp_observe(cp, cstate, op, mv, t)
            f[t] = _flow(mv, char_id, char_r) - f0
            if store:
                out_pv[r, t] = pv
                out_op[r, t] = op
                out_mv[r, t] = mv
                out_u[r, t] = u
            if t >= skip:
                # shifted sums keep the variance of values near 50 % accurate
                dp = pv - pv0
                s_pv += dp
                q_pv += dp * dp
                do = op - ref
                s_op += do
                q_op += do * do
                dm = mv - ref
                s_mv += dm
                q_mv += dm * dm
                du = u - ref
                s_u += du
                q_u += du * du
                ae = abs(e)
                iae += ae * ts
                if ae > emax:
                    emax = ae
                if op <= op_lo or op >= op_hi:
                    nsat += 1
        mp = s_pv / m
        mo = s_op / m
        mm = s_mv / m
        mu = s_u / m
        stats[r, 0] = pv0 + mp
        stats[r, 1] = max(q_pv / m - mp * mp, 0.0)
        stats[r, 2] = ref + mo
        stats[r, 3] = max(q_op / m - mo * mo, 0.0)
        stats[r, 4] = ref + mm
        stats[r, 5] = max(q_mv / m - mm * mm, 0.0)
        stats[r, 6] = iae
        stats[r, 7] = max(q_u / m - mu * mu, 0.0)
        stats[r, 8] = emax
        stats[r, 9] = nsat / m


# the closed loop inlines the valve and compensator kernels: key its cache on their files too
cache_depends_on(_closed_loop, _valves, _compensators)


# --------------------------------------------------------------------------- results


@dataclass(frozen=True)
class SimulatedLoop:
    """One simulated closed-loop record.

    Attributes
    ----------
    t, sp, pv, op, mv : np.ndarray
        Time (s), setpoint, measured PV (with noise and load), controller
        output (%), valve position (%).
    u_valve : np.ndarray or None
        The valve input after the compensator (None without a compensator).
    ts : float
        Sampling time, seconds.
    noise_var : float
        Variance of the measurement noise actually added.
    """

    t: np.ndarray
    sp: np.ndarray
    pv: np.ndarray
    op: np.ndarray
    mv: np.ndarray
    u_valve: np.ndarray | None
    ts: float
    noise_var: float = 0.0
    notes: tuple[str, ...] = field(default=())

    @property
    def n(self) -> int:
        """Number of samples."""
        return int(self.t.shape[0])

    def to_loop(self, name: str = "simulated", with_mv: bool = True, loop_type: str = "other") -> Loop:
        """The record as an :class:`engine.types.Loop` (mv kept when ``with_mv``)."""
        return Loop(pv=self.pv, op=self.op, sp=self.sp, mv=self.mv if with_mv else None, ts=self.ts,
                    name=name, loop_type=loop_type, t0=float(self.t[0]) if self.n else 0.0,
                    notes=self.notes)


@dataclass(frozen=True)
class BatchSimulation:
    """Summaries of k closed-loop runs (one per candidate row), over samples ``skip:``.

    Attributes
    ----------
    mean_pv, var_pv, mean_op, var_op, mean_mv, var_mv, var_u : np.ndarray
        Per-row means and variances of PV, OP, valve position and valve input.
    iae : np.ndarray
        Integrated absolute error sum |sp - pv| ts over the window.
    max_abs_e : np.ndarray
        Largest |sp - pv| in the window (divergence check).
    frac_sat : np.ndarray
        Fraction of the window with op at a limit (lost control / windup).
    noise_var : np.ndarray
        Variance of the measurement noise added to each row.
    skip : int
        Samples discarded as the start-up transient.
    pv, op, mv, u_valve : np.ndarray or None
        (k, n) series when ``keep_series=True``.
    """

    mean_pv: np.ndarray
    var_pv: np.ndarray
    mean_op: np.ndarray
    var_op: np.ndarray
    mean_mv: np.ndarray
    var_mv: np.ndarray
    iae: np.ndarray
    var_u: np.ndarray
    max_abs_e: np.ndarray
    frac_sat: np.ndarray
    noise_var: np.ndarray
    skip: int
    pv: np.ndarray | None = None
    op: np.ndarray | None = None
    mv: np.ndarray | None = None
    u_valve: np.ndarray | None = None

    @property
    def k(self) -> int:
        """Number of rows."""
        return int(self.var_pv.shape[0])

    def series(self) -> tuple[np.ndarray, np.ndarray, np.ndarray, np.ndarray]:
        """The (k, n) series (pv, op, mv, u_valve) of a run with ``keep_series=True``."""
        if self.pv is None or self.op is None or self.mv is None or self.u_valve is None:
            raise InputError("this batch kept no series: simulate it with keep_series=True")
        return self.pv, self.op, self.mv, self.u_valve


# --------------------------------------------------------------------------- front ends


class Disturbance(Protocol):
    """A load disturbance at the process output (:class:`Sinusoid`, :class:`Step`, :class:`FilteredNoise`)."""

    def series(self, t: np.ndarray, rng: np.random.Generator) -> np.ndarray:
        """The disturbance at times ``t`` (seconds)."""
        ...


#: What ``simulate_batch`` takes as compensators: one, a sequence (None = no compensation), or None.
Compensators = Compensator | Sequence[Compensator | None] | None


def _comp_rows(compensators: Compensators, ts: float) -> np.ndarray:
    if compensators is None:
        return np.zeros((1, N_COMP_PARAMS))
    items = [compensators] if hasattr(compensators, "packed_params") else compensators
    rows = []
    for c in items:
        if c is None:
            rows.append(np.zeros((1, N_COMP_PARAMS)))
        elif hasattr(c, "packed_params"):
            rows.append(np.atleast_2d(np.asarray(c.packed_params(ts), dtype=float)))
        else:
            raise InputError(f"compensator must be None or a compensator from engine.compensators, got {c!r}")
    return np.ascontiguousarray(np.concatenate(rows, axis=0))


def _valve_rows(valve: ValveModel | None) -> tuple[int, np.ndarray, int]:
    if valve is None:
        valve = _valves.Linear()
    if not hasattr(valve, "packed_params") or not hasattr(valve, "kernel_id"):
        raise InputError(f"valve must be a model from engine.valves, got {valve!r}")
    p = np.atleast_2d(np.asarray(valve.packed_params(), dtype=float))
    return int(valve.kernel_id), np.ascontiguousarray(p), int(getattr(valve, "n_state", 8))


def _ctrl_rows(controller: PI | Sequence[PI]) -> tuple[np.ndarray, float, float]:
    ctrls = [controller] if isinstance(controller, PI) else list(controller)
    if not ctrls or not all(isinstance(c, PI) for c in ctrls):
        raise InputError(f"controller must be a PI or a sequence of PI, got {controller!r}")
    lo, hi = ctrls[0].op_lo, ctrls[0].op_hi
    return np.ascontiguousarray(np.stack([c._row() for c in ctrls])), lo, hi


def _setpoint(sp: npt.ArrayLike | None, n: int, ts: float, pv0: float) -> np.ndarray:
    if sp is None:
        # a unit step early in the record sets the loop going; a stiction limit
        # cycle then sustains itself
        return setpoint_sequence(n, [(10 * ts, pv0 + 1.0)], ts, initial=pv0)
    a = np.asarray(sp, dtype=float)
    if a.ndim == 0:
        return np.full(n, float(a))
    if a.shape != (n,) or not np.isfinite(a).all():
        raise InputError(f"sp must be a finite scalar or an array of n={n} samples, got shape {a.shape}")
    return np.ascontiguousarray(a)


def _characteristic(characteristic: str, rangeability: float) -> tuple[int, float]:
    if characteristic not in CHARACTERISTICS:
        raise InputError(f"characteristic must be one of {', '.join(CHARACTERISTICS)}, got {characteristic!r}")
    if characteristic == "equal_percentage" and not rangeability > 1:
        raise InputError(f"rangeability must be > 1, got {rangeability!r}")
    return CHARACTERISTICS.index(characteristic), float(rangeability)


def simulate_batch(process: DiscreteProcess, controller: PI | Sequence[PI], valve: ValveModel | None, n: int, *,
                   compensators: Compensators = None, sp: npt.ArrayLike | None = None,
                   noise_var: float | None = None, snr: float | None = None,
                   disturbances: Sequence[Disturbance] = (),
                   characteristic: str = "linear", rangeability: float = 50.0, pv0: float = 0.0,
                   skip: int | None = None, keep_series: bool = False,
                   rng: np.random.Generator | int | None = None) -> BatchSimulation:
    """Simulate k closed loops that differ in valve, compensator or controller rows.

    Parameters
    ----------
    process : DiscreteProcess
        The plant, shared by all rows.
    controller : PI or sequence of PI
        One controller for all rows, or one per row.
    valve : engine.valves.ValveModel
        A valve model; array-valued parameters give one row per candidate.
        ``None`` means a linear (ideal) valve.
    n : int
        Samples per run.
    compensators : compensator, sequence of compensators, or None
        From engine.compensators; each contributes its rows (array-valued
        settings give several). ``None`` entries are "no compensation".
    sp : float, array (n,) or None
        Setpoint; default: ``pv0``, stepping by +1 at t = 10 ts.
    noise_var, snr : float, optional
        Measurement noise on the PV, by variance or by signal-to-noise ratio
        var(noise-free PV)/noise_var (thesis Table 4.2); not both.
    disturbances : sequence
        :class:`Sinusoid`, :class:`Step`, :class:`FilteredNoise`, added to PV.
    characteristic : str
        Installed characteristic between valve position and flow, one of
        :data:`CHARACTERISTICS`; ``rangeability`` for equal percentage.
    pv0 : float
        PV at the initial steady state.
    skip : int, optional
        Start-up samples left out of the summaries (default n // 5).
    keep_series : bool
        Also return the (k, n) series (memory k n 32 bytes).
    rng : Generator, int or None
        Seed for the noise; every row sees the same noise (common random numbers).

    Returns
    -------
    BatchSimulation

    Notes
    -----
    Rows broadcast: valve, compensator and controller rows must each number 1
    or k. The kernel is one compiled time loop per row (numba).
    """
    if not isinstance(process, DiscreteProcess):
        raise InputError(f"process must be a DiscreteProcess, got {type(process).__name__}")
    n = int(n)
    if n < 2:
        raise InputError(f"n must be >= 2 samples, got {n}")
    if noise_var is not None and snr is not None:
        raise InputError("give noise_var or snr, not both")
    ts = process.ts
    rng = np.random.default_rng(rng)
    ctrl, op_lo, op_hi = _ctrl_rows(controller)
    vkid, vpar, nvs = _valve_rows(valve)
    cpar = _comp_rows(compensators, ts)
    counts = {"valve": vpar.shape[0], "compensator": cpar.shape[0], "controller": ctrl.shape[0]}
    k = max(counts.values())
    bad = {name: c for name, c in counts.items() if c not in (1, k)}
    if bad:
        raise InputError(f"row counts must be 1 or {k}; got {counts}")
    spa = _setpoint(sp, n, ts, pv0)
    t = ts * np.arange(n)
    load = np.zeros(n)
    for d in disturbances:
        if not hasattr(d, "series"):
            raise InputError(f"disturbance must be Sinusoid, Step or FilteredNoise, got {d!r}")
        load = load + d.series(t, rng)
    z = rng.standard_normal(n)
    char_id, char_r = _characteristic(characteristic, rangeability)
    skip = n // 5 if skip is None else int(skip)
    if not 0 <= skip < n:
        raise InputError(f"skip must be in [0, n), got {skip}")
    num, den = process._arrays()
    # leading zero taps are dead time: fold them into the delay (fewer taps per sample)
    lead = int(np.argmax(num != 0)) if np.any(num != 0) else num.size - 1
    num, delay = np.ascontiguousarray(num[lead:]), process.delay + lead

    def run(noise_sd: np.ndarray, store: bool, skip: int) -> tuple[np.ndarray, tuple[np.ndarray, ...]]:
        shape = (k, n) if store else (1, 1)
        outs = (np.zeros(shape), np.zeros(shape), np.zeros(shape), np.zeros(shape))
        stats = np.zeros((k, _NSTAT))
        _closed_loop(num, den, delay, ctrl, op_lo, op_hi, vkid, vpar, nvs, cpar, spa, load, z,
                     noise_sd, float(pv0), char_id, char_r, ts, skip, store, *outs, stats)
        return stats, outs

    if snr is not None:
        if not snr > 0:
            raise InputError(f"snr must be > 0, got {snr!r}")
        # signal power: the noise-free PV after its start-up transient
        clean, _ = run(np.zeros(1), False, n // 5)
        noise_sd = np.sqrt(clean[:, 1] / snr)
    else:
        nv = 0.0 if noise_var is None else float(noise_var)
        if not (np.isfinite(nv) and nv >= 0):
            raise InputError(f"noise_var must be >= 0, got {noise_var!r}")
        noise_sd = np.array([np.sqrt(nv)])
    stats, outs = run(noise_sd, keep_series, skip)
    cols = {name: stats[:, i].copy() for i, name in enumerate(_STATS)}
    series = dict(zip(("pv", "op", "mv", "u_valve"), outs, strict=True)) if keep_series else {}
    return BatchSimulation(**cols, noise_var=np.broadcast_to(noise_sd**2, (k,)).copy(), skip=skip, **series)


def simulate_loop(process: DiscreteProcess, controller: PI, valve: ValveModel | None, n: int, *,
                  sp: npt.ArrayLike | None = None, noise_var: float | None = None, snr: float | None = None,
                  disturbances: Sequence[Disturbance] = (), characteristic: str = "linear",
                  rangeability: float = 50.0, compensator: Compensator | None = None, pv0: float = 0.0,
                  rng: np.random.Generator | int | None = None) -> SimulatedLoop:
    """Simulate one closed loop and return its series.

    Parameters are those of :func:`simulate_batch` for a single row (the
    valve's parameters must be scalars; ``compensator`` one compensator or None).

    Returns
    -------
    SimulatedLoop

    Examples
    --------
    >>> from engine.valves import Choudhury
    >>> sim = simulate_loop(thesis_process(), PI(0.15, 1.0, 1.0), Choudhury(6.0, 4.0), 600, rng=0)
    >>> sim.op.shape
    (600,)
    """
    if not isinstance(controller, PI):
        raise InputError(f"controller must be a PI, got {controller!r}")
    res = simulate_batch(process, controller, valve, n, compensators=compensator, sp=sp, noise_var=noise_var,
                         snr=snr, disturbances=disturbances, characteristic=characteristic,
                         rangeability=rangeability, pv0=pv0, skip=0, keep_series=True, rng=rng)
    if res.k != 1:
        raise InputError(f"simulate_loop simulates one loop; the valve/compensator gave {res.k} rows "
                         "(use simulate_batch)")
    ts = process.ts
    sp_arr = _setpoint(sp, n, ts, pv0)
    pv, op, mv, u = res.series()
    return SimulatedLoop(t=ts * np.arange(n), sp=sp_arr, pv=pv[0], op=op[0], mv=mv[0],
                         u_valve=u[0] if compensator is not None else None, ts=ts,
                         noise_var=float(res.noise_var[0]))

