"""Stiction compensators: their compiled kernel pieces and their settings.

Thesis chapter 5. A compensator sits between the controller output ``op``
and the valve input ``u`` inside the compiled closed loop of
:mod:`engine.simulate`; each compensator class packs its settings into rows
that the kernel reads (:func:`comp_init`, :func:`comp_step`,
:func:`comp_observe` are the numba-callable kernel pieces). This is the low
layer the closed loop needs; the advice built on simulating it is
:mod:`engine.advise`.

Public names
------------
BacklashInverse     -- approximated stiction inverse, thesis eq. 5.1 (d+ = S/2, d- = -S/2)
Knocker             -- Hagglund's knocker pulses (a, tau, hk), thesis 5.2.2
AdaptiveInverse     -- NLMS / RLS delayed adaptive inverse of the valve, thesis 5.4.2
Compensator         -- any of the three (the type the closed loop takes)
compensator_from_name -- build a compensator from its report name and settings
COMPENSATORS        -- the report's compensator names ('none' first)
"""

from __future__ import annotations

from dataclasses import dataclass

import numba
import numpy as np
import numpy.typing as npt

from engine import _jit  # noqa: F401 - numba's cache loads made light before any kernel runs
from engine.errors import InputError

__all__ = [
    "COMPENSATORS",
    "N_COMP_PARAMS",
    "N_COMP_STATE",
    "BacklashInverse",
    "Knocker",
    "AdaptiveInverse",
    "Compensator",
    "compensator_from_name",
    "comp_init",
    "comp_step",
    "comp_observe",
]

#: Compensator names as in the report's ``compensation.predicted`` keys.
COMPENSATORS = ("none", "backlash_inverse", "knocker", "adaptive_inverse")

#: Width of one packed compensator row: [kind, settings...].
N_COMP_PARAMS = 10
#: Kernel state floats per compensator.
N_COMP_STATE = 128

_LMAX = 8  # longest adaptive filter
_DMAX = 16  # longest training delay
# adaptive-inverse state layout
_S_OPH = 1  # op history, _LMAX + _DMAX + 1 floats, newest first
_S_MVH = _S_OPH + _LMAX + _DMAX + 1  # mv history, _LMAX floats
_S_W = _S_MVH + _LMAX  # weights
_S_P = _S_W + _LMAX  # RLS matrix, _LMAX**2
_S_UH = _S_P + _LMAX * _LMAX  # valve-input history, _DMAX + 1 floats
assert _S_UH + _DMAX + 1 <= N_COMP_STATE


# --------------------------------------------------------------------------- kernel pieces


@numba.njit(cache=True)
def comp_init(cp, s, op):
    """Reset compensator state ``s`` for settings row ``cp`` at output ``op`` (kernel)."""
    for i in range(s.shape[0]):
        s[i] = 0.0
    kind = int(cp[0])
    if kind == 1:
        s[0] = op  # previous op
        s[1] = op  # previous u
    elif kind == 2:
        s[0] = op  # op at the previous pulse start
    elif kind == 3:
        s[0] = op  # operating point the filter works about
        L = int(cp[2])
        s[_S_W] = 1.0  # start as the identity: no compensation until it learns
        for i in range(_LMAX + _DMAX + 1):
            s[_S_OPH + i] = op
        for i in range(_LMAX):
            s[_S_MVH + i] = op
        for i in range(_DMAX + 1):
            s[_S_UH + i] = op
        p0 = cp[7]
        for i in range(L):
            s[_S_P + i * _LMAX + i] = p0


@numba.njit(cache=True)
def comp_step(cp, s, op, t):
    """Valve input u(t) from controller output op(t) (kernel; before the valve)."""
    kind = int(cp[0])
    if kind == 1:
        # thesis eq. 5.1 with the backlash slope m: jump to the other side of
        # the band when op turns, hold when op stands still
        dp = cp[1]
        dm = cp[2]
        m = cp[3]
        if op > s[0]:
            u = op / m + dp
        elif op < s[0]:
            u = op / m + dm
        else:
            u = s[1]
        s[0] = op
        s[1] = u
        return u
    if kind == 2:
        # Hagglund 2002: pulses of width tau every hk, signed by the change of
        # op since the previous pulse started
        a = cp[1]
        tau = int(cp[2])
        hk = int(cp[3])
        c = t % hk
        if c == 0:
            d = op - s[0]
            s[1] = 1.0 if d > 0 else (-1.0 if d < 0 else 0.0)
            s[0] = op
        if c < tau:
            return op + a * s[1]
        return op
    if kind == 3:
        L = int(cp[2])
        ref = s[0]
        for i in range(_LMAX + _DMAX, 0, -1):
            s[_S_OPH + i] = s[_S_OPH + i - 1]
        s[_S_OPH] = op
        u = ref
        for i in range(L):
            u += s[_S_W + i] * (s[_S_OPH + i] - ref)
        u = min(max(u, 0.0), 100.0)
        for i in range(_DMAX, 0, -1):
            s[_S_UH + i] = s[_S_UH + i - 1]
        s[_S_UH] = u
        return u
    return op


@numba.njit(cache=True)
def comp_observe(cp, s, op, mv, t):
    """Learn from the valve position mv(t) after the valve moved (kernel)."""
    if int(cp[0]) != 3:
        return
    L = int(cp[2])
    mu = cp[3]
    delay = int(cp[4])
    eps = cp[5]
    lam = cp[6]
    ref = s[0]
    for i in range(_LMAX - 1, 0, -1):
        s[_S_MVH + i] = s[_S_MVH + i - 1]
    s[_S_MVH] = mv
    if t < L + delay or mv == s[_S_MVH + 1]:
        # a stuck valve says nothing about the op that drove it: learning
        # while it sticks would fit a constant to a moving target and blow
        # the weights up, so adapt only on samples where the valve moved
        return
    # delayed inverse (Widrow & Walach; thesis Fig. 5.20): the filter maps the
    # valve position back to the controller output ``delay`` samples earlier
    x = np.empty(L)
    xx = 0.0
    yhat = 0.0
    for i in range(L):
        x[i] = s[_S_MVH + i] - ref
        xx += x[i] * x[i]
        yhat += s[_S_W + i] * x[i]
    # reference: the valve input (Widrow's plant inverse) or, as thesis 5.5
    # words it, the controller output, ``delay`` samples back
    target = s[_S_UH + delay] if cp[8] == 0.0 else s[_S_OPH + delay]
    e = (target - ref) - yhat
    if int(cp[1]) == 0:
        g = mu * e / (eps + xx)
        for i in range(L):
            s[_S_W + i] += g * x[i]
    else:
        px = np.zeros(L)
        for i in range(L):
            for j in range(L):
                px[i] += s[_S_P + i * _LMAX + j] * x[j]
        den = lam
        for i in range(L):
            den += x[i] * px[i]
        for i in range(L):
            s[_S_W + i] += px[i] / den * e
        for i in range(L):
            for j in range(L):
                s[_S_P + i * _LMAX + j] = (s[_S_P + i * _LMAX + j] - px[i] * px[j] / den) / lam


# --------------------------------------------------------------------------- compensators


def _as_rows(*values: npt.ArrayLike) -> list[np.ndarray]:
    arrs = [np.atleast_1d(np.asarray(v, dtype=float)) for v in values]
    try:
        return list(np.broadcast_arrays(*arrs))
    except ValueError as exc:
        raise InputError(f"compensator settings must broadcast to one length, got shapes "
                         f"{[a.shape for a in arrs]}") from exc


@dataclass(frozen=True)
class BacklashInverse:
    """Approximated stiction inverse: the backlash inverse of thesis eq. 5.1.

    u(t) = op(t)/m + d_plus when op rises, op(t)/m + d_minus when it falls,
    u(t-1) when it stands still (Tao & Kokotovic 1996, thesis 5.3.1).

    Parameters
    ----------
    d_plus, d_minus : float or array_like
        Crossings of the inverse's branches, % of span; the thesis sets
        d_plus = S/2, d_minus = -S/2 from the quantified S (:meth:`from_S`).
        Arrays give one candidate row each.
    m : float
        Slope of the backlash branches (1 for a valve in % of span).

    Examples
    --------
    >>> BacklashInverse.from_S(6.0)
    BacklashInverse(d_plus=3.0, d_minus=-3.0, m=1.0)
    """

    d_plus: float | np.ndarray
    d_minus: float | np.ndarray
    m: float = 1.0

    kernel_id = 1

    def __post_init__(self) -> None:
        dp, dm = _as_rows(self.d_plus, self.d_minus)
        if not (np.isfinite(dp).all() and np.isfinite(dm).all()) or (dp < 0).any() or (dm > 0).any():
            raise InputError(f"backlash inverse needs d_plus >= 0 and d_minus <= 0, got "
                             f"{self.d_plus!r}, {self.d_minus!r}")
        if not (np.isfinite(self.m) and self.m > 0):
            raise InputError(f"backlash inverse slope m must be > 0, got {self.m!r}")

    @classmethod
    def from_S(cls, S: float | np.ndarray) -> BacklashInverse:
        """The thesis setting d_plus = S/2, d_minus = -S/2 (S = deadband + stickband, %)."""
        S = np.asarray(S, dtype=float)
        if S.ndim == 0:
            return cls(float(S) / 2, -float(S) / 2)
        return cls(S / 2, -S / 2)

    def packed_params(self, ts: float = 1.0) -> np.ndarray:
        """Kernel rows (k, N_COMP_PARAMS)."""
        dp, dm = _as_rows(self.d_plus, self.d_minus)
        rows = np.zeros((dp.size, N_COMP_PARAMS))
        rows[:, 0] = 1
        rows[:, 1] = dp
        rows[:, 2] = dm
        rows[:, 3] = self.m
        return rows


@dataclass(frozen=True)
class Knocker:
    """Hagglund's knocker: short pulses added to op in the direction op is moving.

    Parameters
    ----------
    a : float or array_like
        Pulse amplitude, % of span (Hagglund 2002 default 2 %, range 1-5 %).
    tau : float or array_like or None
        Pulse width, seconds (default one sampling time h).
    hk : float or array_like or None
        Time between pulse starts, seconds (default 2h; 2 to 5 h recommended).

    Notes
    -----
    Thesis 5.2.2: u(t) = op(t) + a sign(op(t_p) - op(t_p - hk)) for
    t_p <= t < t_p + tau, where t_p are the pulse starts. Times are rounded to
    whole samples in the kernel (tau >= 1 sample, hk > tau).
    """

    a: float | np.ndarray = 2.0
    tau: float | np.ndarray | None = None
    hk: float | np.ndarray | None = None

    kernel_id = 2

    def __post_init__(self) -> None:
        a = np.asarray(self.a, dtype=float)
        if not np.isfinite(a).all() or (a < 0).any():
            raise InputError(f"knocker amplitude a must be >= 0 %, got {self.a!r}")
        for name in ("tau", "hk"):
            v = getattr(self, name)
            if v is not None and (not np.isfinite(np.asarray(v, dtype=float)).all()
                                  or (np.asarray(v, dtype=float) <= 0).any()):
                raise InputError(f"knocker {name} must be > 0 seconds, got {v!r}")

    def samples(self, ts: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
        """(a, tau, hk) rows with tau and hk in whole samples."""
        tau = ts if self.tau is None else self.tau
        hk = 2 * ts if self.hk is None else self.hk
        a, tau, hk = _as_rows(self.a, tau, hk)
        tau_s = np.maximum(1, np.round(tau / ts))
        hk_s = np.round(hk / ts)
        if (hk_s <= tau_s).any():
            raise InputError(f"knocker hk must exceed tau by at least one sample (ts={ts} s), got "
                             f"tau={self.tau!r}, hk={self.hk!r}")
        return a, tau_s, hk_s

    def packed_params(self, ts: float = 1.0) -> np.ndarray:
        """Kernel rows (k, N_COMP_PARAMS)."""
        a, tau_s, hk_s = self.samples(ts)
        rows = np.zeros((a.size, N_COMP_PARAMS))
        rows[:, 0] = 2
        rows[:, 1] = a
        rows[:, 2] = tau_s
        rows[:, 3] = hk_s
        return rows


@dataclass(frozen=True)
class AdaptiveInverse:
    """Delayed adaptive inverse of the valve (thesis 5.4.2, Widrow & Walach 1996).

    A length-L FIR filter learns to map the valve position mv back to the
    valve input ``delay`` samples earlier (the plant inverse of Widrow's
    delayed scheme; ``target='op'`` trains on the controller output instead, as
    thesis 5.5 words it); a copy of it filters op in front of the valve,
    u(t) = sum_l w_l op(t - l) (about the operating point). The filter adapts
    only on samples where the valve moved: while it sticks, mv says nothing
    about its input.

    Parameters
    ----------
    algorithm : {'nlms', 'rls'}
        Normalised LMS (thesis: length 4, mu = 0.1, leakage 1) or recursive
        least squares with forgetting factor ``lam``.
    length : int
        Filter length L (1..8). Default 4.
    mu : float
        NLMS step size (0 < mu < 2). Default 0.1.
    delay : int
        Training delay in samples (0..16). Default 1.
    eps : float
        NLMS regulariser of the input power. Default 1e-3.
    lam : float
        RLS forgetting factor (0 < lam <= 1). Default 0.995.
    p0 : float
        RLS initial inverse-correlation diagonal. Default 1.0.
    target : {'u', 'op'}
        Training reference: the valve input (default) or the controller output.
    """

    algorithm: str = "nlms"
    length: int = 4
    mu: float = 0.1
    delay: int = 1
    eps: float = 1e-3
    lam: float = 0.995
    p0: float = 1.0
    target: str = "u"

    kernel_id = 3

    def __post_init__(self) -> None:
        if self.algorithm not in ("nlms", "rls"):
            raise InputError(f"adaptive inverse algorithm must be 'nlms' or 'rls', got {self.algorithm!r}")
        if int(self.length) != self.length or not 1 <= self.length <= _LMAX:
            raise InputError(f"adaptive inverse length must be 1..{_LMAX}, got {self.length!r}")
        if int(self.delay) != self.delay or not 0 <= self.delay <= _DMAX:
            raise InputError(f"adaptive inverse delay must be 0..{_DMAX} samples, got {self.delay!r}")
        if not 0 < self.mu < 2:
            raise InputError(f"adaptive inverse mu must be in (0, 2), got {self.mu!r}")
        if self.target not in ("u", "op"):
            raise InputError(f"adaptive inverse target must be 'u' or 'op', got {self.target!r}")
        if not (0 < self.lam <= 1 and self.eps > 0 and self.p0 > 0):
            raise InputError(f"adaptive inverse needs 0 < lam <= 1, eps > 0, p0 > 0; got "
                             f"{self.lam!r}, {self.eps!r}, {self.p0!r}")

    def packed_params(self, ts: float = 1.0) -> np.ndarray:
        """Kernel row (1, N_COMP_PARAMS)."""
        row = np.zeros((1, N_COMP_PARAMS))
        row[0, :9] = [3, 0 if self.algorithm == "nlms" else 1, self.length, self.mu, self.delay,
                      self.eps, self.lam, self.p0, 0 if self.target == "u" else 1]
        return row


#: Any compensator the closed loop of :mod:`engine.simulate` takes.
Compensator = BacklashInverse | Knocker | AdaptiveInverse


def compensator_from_name(name: str, ts: float = 1.0, S: float | None = None,
                          **settings: float | str) -> Compensator | None:
    """Build a compensator from its report name and settings.

    Parameters
    ----------
    name : str
        One of :data:`COMPENSATORS` ('none' gives ``None``).
    ts : float
        Sampling time, seconds (knocker defaults tau = ts, hk = 2 ts).
    S : float, optional
        Stiction band, %: the backlash inverse defaults to d_plus = S/2,
        d_minus = -S/2 when no d_plus/d_minus are given.
    **settings
        d_plus, d_minus, m (backlash_inverse); a, tau, hk (knocker);
        algorithm, length, mu, delay, eps, lam, p0, target (adaptive_inverse).

    Returns
    -------
    BacklashInverse, Knocker, AdaptiveInverse or None
    """
    allowed = {
        "none": set(),
        "backlash_inverse": {"d_plus", "d_minus", "m"},
        "knocker": {"a", "tau", "hk"},
        "adaptive_inverse": {"algorithm", "length", "mu", "delay", "eps", "lam", "p0", "target"},
    }
    if name not in allowed:
        raise InputError(f"compensator must be one of {', '.join(COMPENSATORS)}, got {name!r}")
    extra = set(settings) - allowed[name]
    if extra:
        raise InputError(f"compensator {name!r} takes settings {sorted(allowed[name]) or 'none'}, "
                         f"got {sorted(extra)}")
    if name == "none":
        return None
    if name == "backlash_inverse":
        if "d_plus" not in settings and "d_minus" not in settings:
            if S is None or not np.isfinite(S) or S < 0:
                raise InputError("backlash_inverse needs d_plus/d_minus or the stiction band S >= 0")
            inv = BacklashInverse.from_S(float(S))
            return BacklashInverse(inv.d_plus, inv.d_minus, float(settings.get("m", 1.0)))
        dp = float(settings.get("d_plus", -float(settings.get("d_minus", 0.0))))
        dm = float(settings.get("d_minus", -dp))
        return BacklashInverse(dp, dm, float(settings.get("m", 1.0)))
    if name == "knocker":
        return Knocker(a=float(settings.get("a", 2.0)),
                       tau=float(settings.get("tau", ts)), hk=float(settings.get("hk", 2 * ts)))
    base = AdaptiveInverse()
    return AdaptiveInverse(
        algorithm=str(settings.get("algorithm", base.algorithm)),
        length=int(float(settings["length"])) if "length" in settings else base.length,
        mu=float(settings.get("mu", base.mu)),
        delay=int(float(settings["delay"])) if "delay" in settings else base.delay,
        eps=float(settings.get("eps", base.eps)), lam=float(settings.get("lam", base.lam)),
        p0=float(settings.get("p0", base.p0)), target=str(settings.get("target", base.target)))
