"""Control-valve stiction models: controller output (op, %) in, valve position (mv, %) out.

Every model is a frozen dataclass behind one interface (:class:`ValveModel`):

Linear               -- no friction: mv = op clipped to [0, 100]
Stenman(d)           -- one-parameter stick band (Stenman et al. 2003, thesis eq. 3.3)
Choudhury(S, J)      -- two-parameter flowchart model (Choudhury et al. 2005, thesis 3.4.2)
Kano(S, J)           -- Kano et al. 2004 model with the stp / u_S / d states (thesis 3.4.3)
TwoLayerBinaryTree(fS, fD) -- He & Wang two-layer binary tree model (thesis 3.4.4)
Karnopp(...)         -- physical force balance with Karnopp friction (thesis eq. 3.1, 3.2,
                        Table 3.1)
model_from_name      -- build any of the stiction models from (S, J) in % of span

Parameters are floats or 1-D arrays of ``k`` candidates; ``response`` then runs all
candidates in one compiled loop (identification simulates thousands of candidates).

Compiled closed loops (engine.simulate) use the scalar kernels directly::

    P = model.packed_params()                  # (k, P) float64
    state = np.zeros((k, model.n_state))
    y0 = valve_init(model.kernel_id, P[i], state[i], op0)
    y = valve_step(model.kernel_id, P[i], state[i], op)   # one sample, mutates state

``state[0]`` is always the current valve position in % of span.
"""

from __future__ import annotations

from dataclasses import dataclass
from typing import ClassVar

import numba
import numpy as np
import numpy.typing as npt

from engine import _jit  # noqa: F401 - numba's cache loads made light before any kernel runs
from engine.errors import InputError

__all__ = [
    "ValveModel",
    "Linear",
    "Stenman",
    "Choudhury",
    "Kano",
    "TwoLayerBinaryTree",
    "Karnopp",
    "valve_init",
    "valve_step",
    "model_from_name",
    "MODEL_NAMES",
    "KERNEL_LINEAR",
    "KERNEL_STENMAN",
    "KERNEL_CHOUDHURY",
    "KERNEL_KANO",
    "KERNEL_TLBT",
    "KERNEL_KARNOPP",
]

KERNEL_LINEAR = 0
KERNEL_STENMAN = 1
KERNEL_CHOUDHURY = 2
KERNEL_KANO = 3
KERNEL_TLBT = 4
KERNEL_KARNOPP = 5

#: Names accepted by :func:`model_from_name`.
MODEL_NAMES = ("stenman", "choudhury", "kano", "tlbt", "karnopp")

_MAX_STATE = 8

# Numba's on-disk cache pickles the module name; a run that loads this file under
# another name (``python -m doctest engine/valves.py``) would write entries the
# package import cannot load, so only the package import caches.
_CACHE = __name__ == "engine.valves"


# ---------------------------------------------------------------------------
# scalar kernels (numba).  Each *_init sets the state of a valve at rest and
# returns its position; each *_step advances one sample and returns the position.
# ---------------------------------------------------------------------------


@numba.njit(cache=_CACHE)
def _clip(x):
    if x < 0.0:
        return 0.0
    if x > 100.0:
        return 100.0
    return x


@numba.njit(cache=_CACHE)
def _sign(x):
    if x > 0.0:
        return 1.0
    if x < 0.0:
        return -1.0
    return 0.0


# --- Linear: state [y] ------------------------------------------------------


@numba.njit(cache=_CACHE)
def _linear_step(p, s, u):
    y = _clip(u)
    s[0] = y
    return y


# --- Stenman (thesis eq. 3.3): state [y] --------------------------------------


@numba.njit(cache=_CACHE)
def _stenman_init(p, s, u0, mv0):
    s[0] = _clip(u0) if np.isnan(mv0) else _clip(mv0)
    return s[0]


@numba.njit(cache=_CACHE)
def _stenman_step(p, s, u):
    x = _clip(u)
    if abs(x - s[0]) > p[0]:
        s[0] = x
    return s[0]


# --- Choudhury et al. 2005 flowchart ------------------------------------------
# state: [y, x_prev, sign_old, I (stuck), x_ss, d_last]
# The slope sign of the input decides: a change of sign (+1 <-> -1, or to/from 0)
# holds the valve for that sample; a MOVING valve that meets one sticks and
# stores x_ss = x(k-1) and the direction d_last of its last movement. x_ss is
# kept "until the valve gets stuck again" (thesis 3.4.2): a stuck valve slips
# once x - x_ss exceeds S against d_last (a reversal) or J along d_last (a
# restart in the same direction). Keeping x_ss while stuck is what lets the
# model slip under noisy input, whose slope sign flips every few samples.


@numba.njit(cache=_CACHE)
def _choudhury_init(p, s, u0, mv0):
    x = _clip(u0)
    s[0] = x if np.isnan(mv0) else _clip(mv0)
    s[1] = x
    s[2] = 0.0
    s[3] = 1.0
    s[4] = x
    s[5] = 0.0
    return s[0]


@numba.njit(cache=_CACHE)
def _choudhury_step(p, s, u):
    S = p[0]
    J = p[1]
    # look-up table (linear) and saturation: the input is clipped to the span
    x = _clip(u)
    sgn = _sign(x - s[1])
    if sgn != s[2]:
        # direction change, stop or restart: the valve holds at this instant;
        # a moving valve sticks and remembers where (x_ss) and how it moved
        if s[3] == 0.0:
            s[3] = 1.0
            s[4] = s[1]
            s[5] = s[2]
    elif s[3] == 1.0:
        dev = x - s[4]
        thr = S if (s[5] != 0.0 and dev * s[5] < 0.0) else J
        if abs(dev) > thr:
            s[3] = 0.0
            s[0] = _clip(x - _sign(dev) * (S - J) / 2.0)
            # the valve now moves the way it slipped: an input slope against
            # that (noise) is a reversal that sticks it again at the next sample
            sgn = _sign(dev)
    else:
        # moving: thesis eq. 3.4
        s[0] = _clip(x - sgn * (S - J) / 2.0)
    s[1] = x
    s[2] = sgn
    return s[0]


@numba.njit(cache=_CACHE)
def _choudhury_next(S, J, u, y, xp, sg_old, stuck, xss, dlast):
    """:func:`_choudhury_step` on a state held in six values: returns the next six."""
    x = _clip(u)
    sgn = _sign(x - xp)
    if sgn != sg_old:
        if stuck == 0.0:
            stuck = 1.0
            xss = xp
            dlast = sg_old
    elif stuck == 1.0:
        dev = x - xss
        thr = S if (dlast != 0.0 and dev * dlast < 0.0) else J
        if abs(dev) > thr:
            stuck = 0.0
            y = _clip(x - _sign(dev) * (S - J) / 2.0)
            sgn = _sign(dev)
    else:
        y = _clip(x - sgn * (S - J) / 2.0)
    return y, x, sgn, stuck, xss, dlast


@numba.njit(cache=_CACHE)
def _choudhury_run(p, s, u, out, t0):
    """:func:`_choudhury_step` over ``u[t0:]`` into ``out[t0:]``, the state kept in locals.

    The same arithmetic in the same order as one step per sample; the state row
    ``s`` is read once and written back at the end. Holding the six state values in
    registers instead of the row makes a long record's open-loop path about three
    times faster (identification and the model check run thousands of them).
    """
    S = p[0]
    J = p[1]
    y = s[0]
    xp = s[1]
    sg_old = s[2]
    stuck = s[3]
    xss = s[4]
    dlast = s[5]
    for t in range(t0, u.shape[0]):
        y, xp, sg_old, stuck, xss, dlast = _choudhury_next(S, J, u[t], y, xp, sg_old, stuck, xss, dlast)
        out[t] = y
    s[0] = y
    s[1] = xp
    s[2] = sg_old
    s[3] = stuck
    s[4] = xss
    s[5] = dlast


# --- Kano et al. 2004 -------------------------------------------------------
# state: [y, u_prev, du_prev, stp, u_S, d]
# stp = 1 resting, 0 moving; u_S the input when the valve last came to rest;
# d = +-1 the direction of the frictional force (of the last movement).


@numba.njit(cache=_CACHE)
def _kano_init(p, s, u0, mv0):
    fD = (p[0] - p[1]) / 2.0
    x = _clip(u0)
    y = x if np.isnan(mv0) else _clip(mv0)
    s[0] = y
    s[1] = x
    s[2] = 0.0
    s[3] = 1.0
    # at rest as if it had stopped after moving up (d = +1): y = u_S - d fD, so an
    # input change beyond +-fS = +-(S + J)/2 around the rest position moves it.
    s[5] = 1.0
    s[4] = y + fD
    return y


@numba.njit(cache=_CACHE)
def _kano_step(p, s, u):
    S = p[0]
    J = p[1]
    x = _clip(u)
    du = x - s[1]
    if s[3] == 0.0 and du * s[2] <= 0.0:
        # the valve stops or changes direction: rest, remember u_S
        s[3] = 1.0
        s[4] = s[1]
    if s[3] == 1.0:
        d = s[5]
        if -d * (x - s[4]) > S:
            # reversal that overcomes the maximum static friction, (b)/(h) of Fig. 3.18
            s[5] = -d
            s[3] = 0.0
        elif d * (x - s[4]) > J:
            # same direction, overcomes friction again (d)->(e) of Fig. 3.18
            s[3] = 0.0
    if s[3] == 0.0:
        # thesis eq. 3.5: y = u - d fD
        s[0] = _clip(x - s[5] * (S - J) / 2.0)
    s[1] = x
    s[2] = du
    return s[0]


# --- Two-layer binary tree (He & Wang), thesis 3.4.4 -------------------------
# state: [y, u_prev, cum_u, stop, d]
# cum_u is the input travel not yet absorbed by the valve (u - uv while stuck,
# d fD right after a slip); d the direction of the last movement.


@numba.njit(cache=_CACHE)
def _tlbt_init(p, s, u0, mv0):
    x = _clip(u0)
    y = x if np.isnan(mv0) else _clip(mv0)
    s[0] = y
    s[1] = x
    # flags initialised so that the model works: at rest (Stop = 1), no stored
    # travel beyond the offset to the rest position, direction +1.
    s[2] = x - y
    s[3] = 1.0
    s[4] = 1.0
    return y


@numba.njit(cache=_CACHE)
def _tlbt_step(p, s, u):
    fS = p[0]
    fD = p[1]
    x = _clip(u)
    du = x - s[1]
    s[2] += du
    if s[3] == 0.0:
        # right branch (slipping): keeps slipping while the input keeps moving in
        # the direction of motion; cum_u is reset to d fD (undershoot, fD > 0),
        # 0 (no offset) or d fD < 0 (overshoot) -- one expression for the three.
        if s[4] * du > 0.0:
            s[0] = _clip(x - s[4] * fD)
            s[2] = s[4] * fD
        else:
            s[3] = 1.0
    if s[3] == 1.0:
        # left branch (stuck, the He et al. 2007 model)
        if abs(s[2]) > fS:
            d = 1.0 if s[2] > 0.0 else -1.0
            s[4] = d
            s[0] = _clip(x - d * fD)
            s[2] = d * fD
            s[3] = 0.0
    s[1] = x
    return s[0]


# --- Karnopp force balance, thesis eq. 3.1 and 3.2 ---------------------------
# params: [M, Fs, Fc, Fv, k, A, p_span, ts, substeps, v_stick]
# state:  [y, x (m), v (m/s), stuck, u_prev (%)]


@numba.njit(cache=_CACHE)
def _karnopp_init(p, s, u0, mv0):
    x_span = p[5] * p[6] / p[4]
    y = _clip(u0) if np.isnan(mv0) else _clip(mv0)
    s[0] = y
    s[1] = y / 100.0 * x_span
    s[2] = 0.0
    s[3] = 1.0
    s[4] = _clip(u0)
    return y


@numba.njit(cache=_CACHE)
def _karnopp_step(p, s, u):
    M = p[0]
    Fs = p[1]
    Fc = p[2]
    Fv = p[3]
    kk = p[4]
    A = p[5]
    p_span = p[6]
    nsub = int(p[8])
    dt = p[7] / nsub
    v_stick = p[9]
    x_span = A * p_span / kk
    u1 = _clip(u)
    u_prev = s[4]
    f_per_pct = A * p_span / 100.0
    # semi-implicit Euler: spring and viscous terms implicit (unconditionally
    # stable for any sub-step), friction explicit with the mode of eq. 3.2.
    den = 1.0 + dt * Fv / M + dt * dt * kk / M
    x = s[1]
    v = s[2]
    stuck = s[3]
    if stuck == 1.0:
        # stuck through the whole sample? the applied force is linear in time over
        # the sample, so checking both ends is enough (and saves the sub-steps)
        net0 = f_per_pct * u_prev - kk * x
        net1 = f_per_pct * u1 - kk * x
        if abs(net0) <= Fs and abs(net1) <= Fs:
            s[4] = u1
            return s[0]
    for i in range(nsub):
        # the actuator pressure moves linearly from the previous to this input
        # over the sample (first-order hold: the I/P converter and the actuator
        # volume smooth the controller's staircase)
        Fa = f_per_pct * (u_prev + (u1 - u_prev) * (i + 1) / nsub)
        net = Fa - kk * x
        if stuck == 1.0:
            if abs(net) <= Fs:
                continue  # eq. 3.2 line 2: friction balances the applied force
            sg = 1.0 if net > 0.0 else -1.0
            # eq. 3.2 line 3: breakaway against the maximum static friction
            v = dt / M * (net - Fs * sg) / den
            if v * sg <= 0.0:
                v = 0.0
                continue
            stuck = 0.0
            x += dt * v
        else:
            sg = 1.0 if v > 0.0 else -1.0
            v1 = (v + dt / M * (net - Fc * sg)) / den
            if v1 * sg <= 0.0:
                # the velocity changes sign within the sub-step: the stem sticks
                v = 0.0
                stuck = 1.0
            else:
                v = v1
                x += dt * v
                # Karnopp's zero-velocity band: slow enough and within Fs -> stuck
                if v * sg < v_stick and abs(Fa - kk * x) <= Fs:
                    v = 0.0
                    stuck = 1.0
        if x <= 0.0:
            x = 0.0
            if v < 0.0:
                v = 0.0
                stuck = 1.0
        elif x >= x_span:
            x = x_span
            if v > 0.0:
                v = 0.0
                stuck = 1.0
    s[1] = x
    s[2] = v
    s[3] = stuck
    s[4] = u1
    s[0] = _clip(100.0 * x / x_span)
    return s[0]


# --- dispatch -----------------------------------------------------------------


@numba.njit(cache=_CACHE)
def _valve_init_mv(kid, p, s, u0, mv0):
    if kid == KERNEL_LINEAR:
        s[0] = _clip(u0)
        return s[0]
    if kid == KERNEL_STENMAN:
        return _stenman_init(p, s, u0, mv0)
    if kid == KERNEL_CHOUDHURY:
        return _choudhury_init(p, s, u0, mv0)
    if kid == KERNEL_KANO:
        return _kano_init(p, s, u0, mv0)
    if kid == KERNEL_TLBT:
        return _tlbt_init(p, s, u0, mv0)
    if kid == KERNEL_KARNOPP:
        return _karnopp_init(p, s, u0, mv0)
    return np.nan


@numba.njit(cache=_CACHE)
def valve_init(kernel_id, params_row, state_row, u0):
    """Put one valve at rest at the position its input ``u0`` (%) asks for.

    Parameters
    ----------
    kernel_id : int
        ``model.kernel_id``.
    params_row : ndarray, shape (P,)
        One row of ``model.packed_params()``.
    state_row : ndarray, shape (>= model.n_state,)
        Mutated in place; ``state_row[0]`` becomes the valve position.
    u0 : float
        Controller output at the first sample, % of span.

    Returns
    -------
    float
        The initial valve position, % of span.
    """
    return _valve_init_mv(kernel_id, params_row, state_row, u0, np.nan)


@numba.njit(cache=_CACHE)
def valve_step(kernel_id, params_row, state_row, u):
    """Advance one valve by one sample.

    Parameters
    ----------
    kernel_id : int
        ``model.kernel_id``.
    params_row : ndarray, shape (P,)
        One row of ``model.packed_params()``.
    state_row : ndarray
        The valve's state, mutated in place (``state_row[0]`` is the position).
    u : float
        Controller output at this sample, % of span.

    Returns
    -------
    float
        Valve position at this sample, % of span, in [0, 100].

    Examples
    --------
    >>> v = Kano(S=4.0, J=2.0)
    >>> p, state = v.packed_params()[0], np.zeros(v.n_state)
    >>> valve_init(v.kernel_id, p, state, 50.0)
    50.0
    >>> [valve_step(v.kernel_id, p, state, u) for u in (52.0, 53.5, 54.0)]
    [50.0, 52.5, 53.0]
    """
    if kernel_id == KERNEL_LINEAR:
        return _linear_step(params_row, state_row, u)
    if kernel_id == KERNEL_STENMAN:
        return _stenman_step(params_row, state_row, u)
    if kernel_id == KERNEL_CHOUDHURY:
        return _choudhury_step(params_row, state_row, u)
    if kernel_id == KERNEL_KANO:
        return _kano_step(params_row, state_row, u)
    if kernel_id == KERNEL_TLBT:
        return _tlbt_step(params_row, state_row, u)
    if kernel_id == KERNEL_KARNOPP:
        return _karnopp_step(params_row, state_row, u)
    return np.nan


@numba.njit(cache=_CACHE)
def _response_kernel(kid, params, op, mv0):
    k = params.shape[0] if params.shape[0] > op.shape[0] else op.shape[0]
    n = op.shape[1]
    out = np.empty((k, n))
    state = np.zeros(_MAX_STATE)
    for i in range(k):
        p = params[i if params.shape[0] > 1 else 0]
        u = op[i if op.shape[0] > 1 else 0]
        state[:] = 0.0
        out[i, 0] = _valve_init_mv(kid, p, state, u[0], mv0[i])
        # the model branch sits outside the time loop so each loop is one
        # straight-line kernel the compiler can optimise
        if kid == KERNEL_CHOUDHURY:
            _choudhury_run(p, state, u, out[i], 1)
        elif kid == KERNEL_KANO:
            for j in range(1, n):
                out[i, j] = _kano_step(p, state, u[j])
        elif kid == KERNEL_TLBT:
            for j in range(1, n):
                out[i, j] = _tlbt_step(p, state, u[j])
        elif kid == KERNEL_STENMAN:
            for j in range(1, n):
                out[i, j] = _stenman_step(p, state, u[j])
        elif kid == KERNEL_KARNOPP:
            for j in range(1, n):
                out[i, j] = _karnopp_step(p, state, u[j])
        else:
            for j in range(1, n):
                out[i, j] = valve_step(kid, p, state, u[j])
    return out


# ---------------------------------------------------------------------------
# Python-level models
# ---------------------------------------------------------------------------


def _param(name: str, value: npt.ArrayLike, *, nonneg: bool = True) -> float | np.ndarray:
    a = np.asarray(value, dtype=float)
    if a.ndim > 1:
        raise InputError(f"{name} must be a number or a 1-D array of candidates, got shape {a.shape}")
    if not np.all(np.isfinite(a)):
        raise InputError(f"{name} must be finite, got {value!r}")
    if nonneg and np.any(a < 0):
        raise InputError(f"{name} must be >= 0 (% of span), got {value!r}")
    if a.ndim == 0:
        return float(a)
    if a.shape[0] == 0:
        raise InputError(f"{name} must hold at least one candidate, got an empty array")
    a = a.copy()
    a.flags.writeable = False
    return a


class ValveModel:
    """Base of all valve models: op (%) in, valve position (%) out, in [0, 100].

    Subclasses are frozen dataclasses whose parameters are floats or 1-D arrays of
    ``k`` candidates. They set the class attributes ``kernel_id`` (which compiled
    kernel runs them), ``n_state`` (length of one valve's state vector) and
    ``param_names`` (the order of the columns of :meth:`packed_params`).
    """

    kernel_id: ClassVar[int]
    n_state: ClassVar[int]
    param_names: ClassVar[tuple[str, ...]] = ()

    def __post_init__(self) -> None:
        # the common case: every parameter a non-negative band in % of span
        for name in self.param_names:
            object.__setattr__(self, name, _param(name, getattr(self, name)))
        self._check_sizes()

    def _columns(self) -> list[float | np.ndarray]:
        return [getattr(self, name) for name in self.param_names]

    @property
    def n_candidates(self) -> int | None:
        """Number of candidates when any parameter is an array, else ``None``."""
        sizes = {np.shape(c)[0] for c in self._columns() if np.ndim(c) == 1}
        if not sizes:
            return None
        return sizes.pop()

    def packed_params(self) -> np.ndarray:
        """Parameters as a float64 array of shape (k, P) (k = 1 for scalar parameters).

        Column order is :attr:`param_names`; this is the ``params_row`` layout the
        compiled kernels :func:`valve_step` / :func:`valve_init` read.
        """
        cols = self._columns()
        if not cols:
            return np.zeros((1, 1))
        k = self.n_candidates or 1
        return np.ascontiguousarray(
            np.column_stack([np.broadcast_to(np.asarray(c, dtype=float), (k,)) for c in cols])
        )

    def _check_sizes(self) -> None:
        sizes = {np.shape(c)[0] for c in self._columns() if np.ndim(c) == 1}
        if len(sizes) > 1:
            names = ", ".join(
                f"{n}: {np.shape(c)[0]}" for n, c in zip(self.param_names, self._columns(), strict=True)
                if np.ndim(c) == 1
            )
            raise InputError(f"{type(self).__name__} candidate arrays must have one length, got {names}")

    def response(self, op: npt.ArrayLike, mv0: npt.ArrayLike | None = None) -> np.ndarray:
        """Valve position from controller output.

        Parameters
        ----------
        op : array_like, shape (n,) or (k, n)
            Controller output, % of span, finite. A 2-D ``op`` gives one input
            series per candidate (or per row when the parameters are scalars).
        mv0 : float or array_like of shape (k,), optional
            Initial valve position (% of span); the valve starts at rest there.
            Default: at rest where ``op[..., 0]`` puts it.

        Returns
        -------
        ndarray
            Valve position in [0, 100], shape (k, n) when any parameter is an
            array or ``op`` is 2-D, else (n,).
        """
        u = np.asarray(op, dtype=float)
        if u.ndim not in (1, 2) or u.shape[-1] < 1:
            raise InputError(f"op must be 1-D (n,) or 2-D (k, n) with n >= 1, got shape {u.shape}")
        if not np.all(np.isfinite(u)):
            raise InputError("op must be finite (fill or cut gaps before simulating a valve)")
        params = self.packed_params()
        u2 = np.ascontiguousarray(u[None, :] if u.ndim == 1 else u)
        kp, ku = params.shape[0], u2.shape[0]
        if kp > 1 and ku > 1 and kp != ku:
            raise InputError(f"op has {ku} rows but the model has {kp} candidates")
        k = max(kp, ku)
        if mv0 is None:
            m = np.full(k, np.nan)
        else:
            m = np.asarray(mv0, dtype=float)
            if m.ndim > 1 or (m.ndim == 1 and m.shape[0] != k) or not np.all(np.isfinite(m)):
                raise InputError(f"mv0 must be a finite number or an array of {k} values, got {mv0!r}")
            m = np.ascontiguousarray(np.broadcast_to(m, (k,)))
        out = _response_kernel(self.kernel_id, params, u2, m)
        if u.ndim == 1 and self.n_candidates is None:
            return out[0]
        return out


@dataclass(frozen=True, eq=False)
class Linear(ValveModel):
    """A valve without friction: the position equals the controller output.

    Examples
    --------
    >>> Linear().response([10.0, 50.0, 120.0]).tolist()
    [10.0, 50.0, 100.0]
    """

    kernel_id: ClassVar[int] = KERNEL_LINEAR
    n_state: ClassVar[int] = 1
    param_names: ClassVar[tuple[str, ...]] = ()


@dataclass(frozen=True, eq=False)
class Stenman(ValveModel):
    """One-parameter stiction model of Stenman et al. (2003), thesis eq. 3.3.

    Parameters
    ----------
    d : float or array_like
        Stick band, % of span: the valve keeps its position x(t-1) while
        ``|u(t) - x(t-1)| <= d`` and jumps to ``u(t)`` otherwise.

    Notes
    -----
    ``x(t) = x(t-1)`` if ``|u(t) - x(t-1)| <= d`` else ``u(t)`` (thesis eq. 3.3).
    The model has no slip-jump parameter: it always lands on the input (no offset).

    References
    ----------
    Stenman, Gustafsson, Forsman (2003), A segmentation-based method for detection of
    stiction in control valves, Int. J. Adapt. Control Signal Process. 17, 625-634.

    Examples
    --------
    >>> Stenman(d=2.0).response([50.0, 51.0, 52.5, 52.0]).tolist()
    [50.0, 50.0, 52.5, 52.5]
    """

    d: float | np.ndarray = 0.0

    kernel_id: ClassVar[int] = KERNEL_STENMAN
    n_state: ClassVar[int] = 1
    param_names: ClassVar[tuple[str, ...]] = ("d",)


@dataclass(frozen=True, eq=False)
class _BandAndJump(ValveModel):
    """A valve model of band S and slip jump J, % of span (Choudhury, Kano)."""

    S: float | np.ndarray = 0.0
    J: float | np.ndarray = 0.0

    n_state: ClassVar[int] = 6
    param_names: ClassVar[tuple[str, ...]] = ("S", "J")


@dataclass(frozen=True, eq=False)
class Choudhury(_BandAndJump):
    """Two-parameter data-driven stiction model, flowchart of Choudhury et al. (2005).

    Parameters
    ----------
    S : float or array_like
        Dead band plus stick band, % of span (input axis).
    J : float or array_like
        Slip jump, % of span (output axis).

    Notes
    -----
    Thesis 3.4.2 (Fig. 3.16 rebuilt from the prose and the paper). Per sample the
    input x is clipped to [0, 100] and the sign of its slope is taken. When the
    sign changes (+1 <-> -1: a reversal; to or from 0: the input stopped or
    restarted) the valve holds for that sample; a moving valve sticks (I = 1)
    and remembers ``x_ss = x(k-1)`` and the direction of its last movement. The
    stick point is kept until the valve moves and sticks again (thesis 3.4.2),
    so noisy input cannot reset it. A stuck valve slips when the cumulative
    change ``x - x_ss`` exceeds ``S`` against its last direction (a reversal) or
    ``J`` along it (a restart in the same direction). A moving valve follows
    thesis eq. 3.4, ``y = x - sign(slope) (S - J) / 2``.

    Patterns: J = 0 dead band, J < S undershoot, J = S no offset, J > S overshoot.

    Because every change of slope sign holds the valve for that sample, an
    input that steps and then holds for a sample (ramp-and-pause or
    response-time bench signals) never moves the valve even with S = J = 0:
    the failure the thesis reports (Fig. 3.30, 3.45).

    References
    ----------
    Choudhury, Thornhill, Shah (2005), Modelling valve stiction, Control Eng.
    Practice 13, 641-658.

    Examples
    --------
    >>> op = 50 + 10 * np.sin(2 * np.pi * np.arange(200) / 100)
    >>> mv = Choudhury(S=4.0, J=2.0).response(op)
    >>> bool(mv.min() >= 0 and mv.max() <= 100)
    True
    """

    kernel_id: ClassVar[int] = KERNEL_CHOUDHURY


@dataclass(frozen=True, eq=False)
class Kano(_BandAndJump):
    """Stiction model of Kano et al. (2004) with the stp / u_S / d states (thesis 3.4.3).

    Parameters
    ----------
    S : float or array_like
        Dead band plus stick band, % of span: ``S = fS + fD``.
    J : float or array_like
        Slip jump, % of span: ``J = fS - fD``.

    Notes
    -----
    States: ``stp`` (1 resting, 0 moving), ``u_S`` (controller output when the
    valve last came to rest), ``d = +-1`` (direction of the frictional force).
    A moving valve comes to rest when ``du(t) du(t-1) <= 0`` (it stops or reverses).
    A resting valve moves when ``-d (u - u_S) > S`` (reversal; ``d`` flips) or
    ``d (u - u_S) > J`` (same direction). A moving valve sits at
    ``y = u - d fD = u - d (S - J) / 2`` (thesis eq. 3.5).

    The initial valve is at rest with ``d = +1`` and ``u_S = y0 + fD`` (as if it had
    stopped after moving up), so it starts to move once the input leaves
    ``y0 +- fS``.

    References
    ----------
    Kano, Maruta, Kugemoto, Shimizu (2004), Practical model and detection algorithm
    for valve stiction, IFAC DYCOPS, Cambridge.

    Examples
    --------
    >>> Kano(S=2.0, J=2.0).response([50.0, 50.5, 51.5, 52.5, 53.0]).tolist()
    [50.0, 50.0, 50.0, 52.5, 53.0]
    """

    kernel_id: ClassVar[int] = KERNEL_KANO


@dataclass(frozen=True, eq=False)
class TwoLayerBinaryTree(ValveModel):
    """Two-layer binary tree stiction model (He & Wang; thesis 3.4.4).

    Parameters
    ----------
    fS : float or array_like
        Static friction band, % of span (>= 0).
    fD : float or array_like
        Dynamic friction band, % of span, ``-fS <= fD <= fS``: > 0 undershoot or
        dead band, 0 no offset, < 0 overshoot.

    Notes
    -----
    ``S = fS + fD`` and ``J = fS - fD`` (thesis eq. 3.6, 3.7). Per sample
    ``cum_u += du``. Left branch (``Stop = 1``, the He et al. 2007 model): when
    ``|cum_u| > fS`` the valve slips to ``uv = u - d fD`` with ``d = sgn(cum_u)``,
    ``cum_u = d fD`` and ``Stop = 0``; otherwise it holds. Right branch (slipping):
    it keeps slipping, ``uv = u - d fD`` and ``cum_u = d fD``, while the input keeps
    moving in the direction ``d`` of motion -- for fD > 0 that is the thesis's
    ``|cum_u| > fD``, for fD = 0 the sign of d over two consecutive samples, for
    fD < 0 the shaded region ``|cum_u| < -fD`` of Fig. 3.21 (extended to large
    steps: the published rule lets a large reversing step reverse the valve without
    sticking, the weakness Li et al. (2014) revised).
    Otherwise ``Stop = 1`` and the left branch is evaluated at once.

    Initialisation (the thesis notes the published algorithm omits it and fails
    without it): ``Stop = 1``, ``d = +1``, ``cum_u = u0 - mv0``.
    For deterministic inputs this model and :class:`Kano` give the same series.

    References
    ----------
    He, Wang, Pottmann, Qin (2007), A curve fitting method for detecting valve
    stiction in oscillating control loops, Ind. Eng. Chem. Res. 46, 4549-4560.
    He & Wang (2010), Valve stiction modeling: first-principles vs data-driven
    approaches, ACC, Baltimore.
    Li, Chen, Teo, Tan, Lee (2014), Data-driven modeling of control valve stiction
    using revised binary-tree structure, Ind. Eng. Chem. Res. 54, 330-337.

    Examples
    --------
    >>> TwoLayerBinaryTree(fS=2.0, fD=0.0).response([50.0, 51.0, 52.5, 53.0]).tolist()
    [50.0, 50.0, 52.5, 53.0]
    """

    fS: float | np.ndarray = 0.0
    fD: float | np.ndarray = 0.0

    kernel_id: ClassVar[int] = KERNEL_TLBT
    n_state: ClassVar[int] = 5
    param_names: ClassVar[tuple[str, ...]] = ("fS", "fD")

    def __post_init__(self) -> None:
        fS = _param("fS", self.fS)
        fD = _param("fD", self.fD, nonneg=False)
        if np.any(np.abs(fD) > np.asarray(fS) + 1e-12):
            raise InputError(
                f"TwoLayerBinaryTree needs -fS <= fD <= fS (S = fS + fD >= 0, J = fS - fD >= 0), "
                f"got fS={self.fS!r}, fD={self.fD!r}"
            )
        object.__setattr__(self, "fS", fS)
        object.__setattr__(self, "fD", fD)
        self._check_sizes()

    @property
    def S(self) -> float | np.ndarray:
        """Dead band plus stick band, ``fS + fD`` (thesis eq. 3.6, 3.7)."""
        return self.fS + self.fD

    @property
    def J(self) -> float | np.ndarray:
        """Slip jump, ``fS - fD``."""
        return self.fS - self.fD


#: Table 3.1 (thesis), nominal physical valve (Choudhury et al. 2005 [11]).
_TABLE_3_1 = {"M": 1.36, "Fs": 1750.0, "Fc": 1250.0, "Fv": 612.0, "k": 52500.0,
              "A": 0.0645, "p_span": 68950.0}


@dataclass(frozen=True, eq=False)
class Karnopp(ValveModel):
    """Physical pneumatic valve: force balance with Karnopp friction (thesis eq. 3.1, 3.2).

    Parameters
    ----------
    M : float
        Mass of the moving parts, kg.
    Fs, Fc : float or array_like
        Maximum static and Coulomb friction, N (``0 <= Fc <= Fs``).
    Fv : float or array_like
        Viscous friction coefficient, N s/m.
    k : float
        Spring constant, N/m.
    A : float
        Diaphragm area, m^2.
    p_span : float
        Actuator pressure at 100 % input, Pa. The input ``u`` (%) gives the
        pressure ``p = u / 100 * p_span``; the stroke is ``x_span = A p_span / k``
        so that, without friction, 0..100 % of input spans 0..100 % of stroke.
    ts : float
        Sampling time of the input, s. Within a sample the actuator pressure moves
        linearly from the previous to the current input (first-order hold).
    substeps : int
        Integration sub-steps per sample.
    v_stick : float
        Karnopp's zero-velocity band, m/s: a slower stem within ``Fs`` sticks.

    Notes
    -----
    ``M x'' = A p - k x + F_f`` (eq. 3.1 with F_p = F_i = 0) and F_f from eq. 3.2:
    ``-Fc sgn(v) - Fv v`` when moving, ``-(F_a + F_r)`` when stuck and
    ``|F_a + F_r| <= Fs``, ``-Fs sgn(F_a + F_r)`` at breakaway. Integrated per
    sub-step with the spring and viscous terms implicit (stable for any step) and
    a stick when the velocity changes sign or falls into the zero band.

    Defaults are Table 3.1 (M = 1.36 kg, Fs = 1750 N, Fc = 1250 N, Fv = 612 N s/m,
    k = 52500 N/m, A = 0.0645 m^2, air pressure 68950 Pa as the 100 % pressure).
    In % of span the force balance gives ``S = 100 (Fs + Fc) / (A p_span)`` and
    ``J = 100 (Fs - Fc) / (A p_span)`` (properties :attr:`S`, :attr:`J`;
    :meth:`from_SJ` inverts them): about S = 67.5 %, J = 11.2 % for Table 3.1.
    J > S (overshoot) needs Fc < 0 and is not physical here.

    References
    ----------
    Karnopp (1985), Computer simulation of stick-slip friction in mechanical
    dynamic systems, J. Dyn. Syst. Meas. Control 107, 100-103.
    Choudhury, Thornhill, Shah (2005), Modelling valve stiction, Control Eng.
    Practice 13, 641-658.

    Examples
    --------
    >>> v = Karnopp.from_SJ(4.0, 2.0)
    >>> round(float(v.S), 6), round(float(v.J), 6)
    (4.0, 2.0)
    """

    M: float | np.ndarray = _TABLE_3_1["M"]
    Fs: float | np.ndarray = _TABLE_3_1["Fs"]
    Fc: float | np.ndarray = _TABLE_3_1["Fc"]
    Fv: float | np.ndarray = _TABLE_3_1["Fv"]
    k: float | np.ndarray = _TABLE_3_1["k"]
    A: float | np.ndarray = _TABLE_3_1["A"]
    p_span: float | np.ndarray = _TABLE_3_1["p_span"]
    ts: float = 1.0
    substeps: int = 20
    v_stick: float = 1e-5

    kernel_id: ClassVar[int] = KERNEL_KARNOPP
    n_state: ClassVar[int] = 5
    param_names: ClassVar[tuple[str, ...]] = (
        "M", "Fs", "Fc", "Fv", "k", "A", "p_span", "ts", "substeps", "v_stick")

    def __post_init__(self) -> None:
        for name in ("M", "k", "A", "p_span", "ts", "v_stick"):
            value = _param(name, getattr(self, name))
            if np.any(np.asarray(value) <= 0):
                raise InputError(f"Karnopp {name} must be > 0, got {getattr(self, name)!r}")
            object.__setattr__(self, name, value)
        for name in ("Fs", "Fc", "Fv"):
            object.__setattr__(self, name, _param(name, getattr(self, name)))
        if np.any(np.asarray(self.Fc) > np.asarray(self.Fs) * (1 + 1e-12)):
            raise InputError(f"Karnopp needs Fc <= Fs (J >= 0), got Fs={self.Fs!r}, Fc={self.Fc!r}")
        if not (isinstance(self.substeps, int | np.integer) and self.substeps >= 1):
            raise InputError(f"Karnopp substeps must be an integer >= 1, got {self.substeps!r}")
        self._check_sizes()

    @property
    def force_span(self) -> float | np.ndarray:
        """Actuator force at 100 % input, ``A p_span`` (N): 1 % of span is 1 % of it."""
        return self.A * self.p_span

    @property
    def S(self) -> float | np.ndarray:
        """Dead band plus stick band in % of span, ``100 (Fs + Fc) / (A p_span)``."""
        return 100.0 * (self.Fs + self.Fc) / self.force_span

    @property
    def J(self) -> float | np.ndarray:
        """Slip jump in % of span, ``100 (Fs - Fc) / (A p_span)``."""
        return 100.0 * (self.Fs - self.Fc) / self.force_span

    @classmethod
    def from_SJ(cls, S: npt.ArrayLike, J: npt.ArrayLike, *, M: float | np.ndarray = _TABLE_3_1["M"],
                Fv: float | np.ndarray = _TABLE_3_1["Fv"], k: float | np.ndarray = _TABLE_3_1["k"],
                A: float = _TABLE_3_1["A"], p_span: float = _TABLE_3_1["p_span"], ts: float = 1.0,
                substeps: int = 20, v_stick: float = 1e-5) -> Karnopp:
        """Physical valve whose friction gives dead band + stick band S and slip jump J (%).

        ``Fs = (S + J) / 200 * A p_span`` and ``Fc = (S - J) / 200 * A p_span``; the
        other parameters default to Table 3.1 and may be given as keywords.
        """
        S_ = np.asarray(_param("S", S))
        J_ = np.asarray(_param("J", J))
        if np.any(J_ > S_ + 1e-12):
            raise InputError(f"karnopp needs J <= S (Fc >= 0), got S={S!r}, J={J!r}")
        span = float(A) * float(p_span)
        Fs = (S_ + J_) / 200.0 * span
        Fc = np.maximum((S_ - J_) / 200.0 * span, 0.0)
        return cls(M=M, Fs=Fs if Fs.ndim else float(Fs), Fc=Fc if Fc.ndim else float(Fc), Fv=Fv, k=k,
                   A=A, p_span=p_span, ts=ts, substeps=substeps, v_stick=v_stick)


def model_from_name(name: str, S: npt.ArrayLike, J: npt.ArrayLike) -> ValveModel:
    """Build a stiction model from dead band + stick band ``S`` and slip jump ``J`` (%).

    Parameters
    ----------
    name : {'stenman', 'choudhury', 'kano', 'tlbt', 'karnopp'}
        Model family.
    S, J : float or array_like
        % of span, >= 0; arrays give k candidates.

    Returns
    -------
    ValveModel
        ``stenman``: ``Stenman(d=S)`` (one parameter; J is ignored, the model lands
        on the input after a jump); ``choudhury`` / ``kano``: ``(S, J)``;
        ``tlbt``: ``fS = (S + J) / 2``, ``fD = (S - J) / 2`` (thesis eq. 3.6, 3.7);
        ``karnopp``: :meth:`Karnopp.from_SJ` (Table 3.1 valve, needs J <= S).

    Examples
    --------
    >>> model_from_name("tlbt", 6.0, 4.0).fD
    1.0
    """
    key = str(name).strip().lower()
    if key not in MODEL_NAMES:
        raise InputError(f"valve model name must be one of {', '.join(MODEL_NAMES)}, got {name!r}")
    S_ = _param("S", S)
    J_ = _param("J", J)
    if key == "stenman":
        return Stenman(d=S_)
    if key == "choudhury":
        return Choudhury(S=S_, J=J_)
    if key == "kano":
        return Kano(S=S_, J=J_)
    if key == "tlbt":
        return TwoLayerBinaryTree(fS=(np.asarray(S_) + J_) / 2.0 if np.ndim(S_) or np.ndim(J_)
                                  else (S_ + J_) / 2.0,
                                  fD=(np.asarray(S_) - J_) / 2.0 if np.ndim(S_) or np.ndim(J_)
                                  else (S_ - J_) / 2.0)
    return Karnopp.from_SJ(S_, J_)
