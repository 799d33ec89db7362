"""Compensation advice: controller identification, the loop model, advise, what-if.

Thesis chapter 5. The top layer of the compensation work: it simulates the
closed loop of :mod:`engine.simulate` with the compensators of
:mod:`engine.compensators` on a loop model built from the identified process
(:mod:`engine.identify`), the loop's PI tuning, its S and J and its noise.
That model is a :class:`LoopModel`, kept in :class:`CompensationAdvice` and
serialisable (``to_dict`` / ``from_dict``), so a later what-if simulates the
very model the advice simulated, without identifying anything again.

Public names
------------
identify_controller -- least-squares PI tuning from op and the control error
controller_from_tuning -- the PI of a tuning the user supplies (Kc, Ti, action)
cycle_stats         -- var PV/OP, cycle amplitude and period on the simulated rows' basis
reproduction        -- why a loop model does not reproduce the measured loop (None: it does)
stability_check     -- thesis 5.6 mismatch analysis of the inverse-compensated loop
advise              -- suggested settings and predicted effect (thesis Table 5.1 style)
whatif              -- a stored loop model simulated without and with one compensator
LoopModel           -- the simulated loop model (process, PI, S, J, noise, setpoint step)
Prediction, CycleStats, KnockerTuning, StabilityCheck, CompensationAdvice, AdviceConfig, WhatIf -- results/config
"""

from __future__ import annotations

from collections.abc import Mapping
from dataclasses import dataclass
from dataclasses import replace as _replace
from typing import Any, Protocol

import numpy as np

from engine import valves
from engine.compensators import COMPENSATORS, AdaptiveInverse, BacklashInverse, Compensator, Knocker
from engine.errors import InputError, InsufficientData
from engine.identify import identify_hammerstein
from engine.oscillation import OscillationResult, detect_oscillation
from engine.simulate import (
    PI,
    BatchSimulation,
    DiscreteProcess,
    SimulatedLoop,
    fopdt,
    setpoint_sequence,
    simulate_batch,
)
from engine.types import Loop

__all__ = [
    "identify_controller",
    "controller_from_tuning",
    "cycle_stats",
    "reproduction",
    "stability_check",
    "advise",
    "whatif",
    "LoopModel",
    "StictionFit",
    "Prediction",
    "CycleStats",
    "KnockerTuning",
    "StabilityCheck",
    "AdviceConfig",
    "CompensationAdvice",
    "WhatIf",
]


class StictionFit(Protocol):
    """What :func:`advise` reads of a fit: the stiction S and J (% of span).

    Its process, when it has one, is read as ``process`` (a DiscreteProcess or
    ``(num, den, delay, ts)``), or ``num``, ``den``, ``delay`` (and ``ts``), or
    ``K``, ``tau``, ``theta``: :class:`engine.identify.HammersteinFit` and
    :class:`engine.model_check.ModelCheck` have ``process``.
    """

    @property
    def S(self) -> float:
        """Stiction band, % of span."""
        ...

    @property
    def J(self) -> float:
        """Slip jump, % of span."""
        ...


# --------------------------------------------------------------------------- controller identification


def identify_controller(loop: Loop, *, op_lo: float = 0.0, op_hi: float = 100.0) -> PI:
    """Least-squares PI tuning from the loop's op and control error.

    Plant data rarely states the tuning, yet the predicted effect of a
    compensator depends on it. The velocity form
    delta op(t) = Kc delta e(t) + Kc ts/Ti e(t) is linear in (Kc, Kc ts/Ti), so
    an ordinary least-squares fit over the samples where op is inside its
    limits gives both.

    Parameters
    ----------
    loop : engine.types.Loop
        The loop (op in %, error sp - pv, or pv about its mean without sp).
    op_lo, op_hi : float
        Output limits; samples at a limit are left out (anti-windup holds op).

    Returns
    -------
    engine.simulate.PI
        Kc, Ti (``inf`` when no integral action is found), ts and bias = mean op.

    Raises
    ------
    InsufficientData
        Fewer than 20 usable samples.
    InputError
        op does not respond to the error at all (a constant or manual output).
    """
    op = np.asarray(loop.op, dtype=float)
    e = np.asarray(loop.error, dtype=float)
    ts = float(loop.ts)
    dop = np.diff(op)
    de = np.diff(e)
    e1 = e[1:]
    inside = (op[1:] > op_lo) & (op[1:] < op_hi) & (op[:-1] > op_lo) & (op[:-1] < op_hi)
    ok = np.isfinite(dop) & np.isfinite(de) & np.isfinite(e1) & inside
    name = getattr(loop, "name", "loop")
    if ok.sum() < 20:
        raise InsufficientData(f"loop {name!r}: identify_controller needs >= 20 samples with finite op, pv "
                               f"and op inside its limits, got {int(ok.sum())}")
    X = np.column_stack([de[ok], e1[ok]])
    y = dop[ok]
    scale = X.std(axis=0)
    if not (scale > 0).all() or not np.ptp(y) > 0:
        raise InputError(f"loop {name!r}: op does not follow the control error (constant op or error); "
                         "give the controller tuning explicitly")
    coef, *_ = np.linalg.lstsq(X / scale, y, rcond=None)
    kc, ki = coef / scale
    if not np.isfinite(kc) or kc == 0:
        raise InputError(f"loop {name!r}: could not identify a PI gain (got Kc={kc!r}); "
                         "give the controller tuning explicitly")
    Ti = ts * kc / ki if ki * kc > 0 else float("inf")
    bias = float(np.clip(np.nanmean(op), op_lo, op_hi))
    return PI(float(kc), float(Ti), ts, op_lo=op_lo, op_hi=op_hi, bias=bias)


def controller_from_tuning(loop: Loop, Kc: float, Ti: float | None, *, action: str = "reverse",
                           op_lo: float = 0.0, op_hi: float = 100.0) -> PI:
    """The PI of a tuning the user supplies, at the loop's sampling time and operating point.

    Plant faceplates state a positive gain and the controller's action; the
    engine's :class:`engine.simulate.PI` acts on the error e = sp - pv with a
    signed gain. A reverse-acting controller (OP falls when PV rises, the
    usual one for a process of positive gain) has Kc > 0 here, a direct-acting
    one Kc < 0.

    Parameters
    ----------
    loop : engine.types.Loop
        For ts and the operating point (mean op).
    Kc : float
        Proportional gain > 0, % of OP per PV unit (the dimensionless
        faceplate gain when PV is in % of its span).
    Ti : float or None
        Integral (reset) time, seconds; None or inf for a P-only controller.
    action : str
        'reverse' (Kc > 0) or 'direct' (Kc < 0).
    op_lo, op_hi : float
        Output limits, %.

    Returns
    -------
    engine.simulate.PI

    Raises
    ------
    InputError
        Kc not > 0, Ti not > 0, or an unknown action (the message names it).

    Examples
    --------
    >>> import numpy as np
    >>> from engine.types import Loop
    >>> lp = Loop(pv=np.zeros(600), op=np.full(600, 40.0), ts=2.0)
    >>> controller_from_tuning(lp, 0.5, 30.0, action="direct").Kc
    -0.5
    """
    op = np.asarray(loop.op, dtype=float)
    bias = float(np.clip(np.nanmean(op), op_lo, op_hi)) if np.isfinite(op).any() else 0.5 * (op_lo + op_hi)
    return _tuned_pi(Kc, Ti, action, float(loop.ts), bias, op_lo, op_hi, getattr(loop, "name", "loop"))


def _tuned_pi(Kc: float, Ti: float | None, action: str, ts: float, bias: float, op_lo: float, op_hi: float,
              name: str) -> PI:
    """The signed PI of a faceplate tuning (see :func:`controller_from_tuning`)."""
    if action not in ("reverse", "direct"):
        raise InputError(f"loop {name!r}: controller action must be 'reverse' or 'direct', got {action!r}")
    try:
        kc = float(Kc)
        ti = float("inf") if Ti is None else float(Ti)
    except (TypeError, ValueError):
        raise InputError(f"loop {name!r}: Kc and Ti must be numbers, got {Kc!r}, {Ti!r}") from None
    if not (np.isfinite(kc) and kc > 0):
        raise InputError(f"loop {name!r}: controller gain Kc must be a number > 0 (give the sign as the "
                         f"action), got {Kc!r}")
    if not ti > 0:
        raise InputError(f"loop {name!r}: integral time Ti must be > 0 seconds (omit it for P only), got {Ti!r}")
    sign = 1.0 if action == "reverse" else -1.0
    return PI(sign * kc, ti, ts, op_lo=op_lo, op_hi=op_hi, bias=bias)


# --------------------------------------------------------------------------- results and config


@dataclass(frozen=True)
class Prediction:
    """Simulated performance of one scenario (thesis Table 5.1 style).

    Attributes
    ----------
    var_pv, var_op, var_mv : float
        Variances of PV, controller output and valve position after start-up.
    iae : float
        Integrated absolute error, PV units x seconds, over the same window.
    frac_sat : float
        Fraction of the window with op at a limit (lost control).
    """

    var_pv: float
    var_op: float
    var_mv: float
    iae: float
    frac_sat: float = 0.0

    def as_dict(self) -> dict[str, float]:
        """The report's keys {var_pv, var_op, var_mv, iae}."""
        return {"var_pv": self.var_pv, "var_op": self.var_op, "var_mv": self.var_mv, "iae": self.iae}


@dataclass(frozen=True)
class CycleStats:
    """The loop's cycle on the basis of the simulated rows (measured or simulated alike).

    Basis: the simulated scenarios hold the setpoint constant after start-up
    and take variances about the window's mean, without detrending
    (:func:`engine.simulate.simulate_batch`). So var PV here is the variance
    of the control error e = sp - pv about its mean (PV's own variance at a
    constant setpoint; a setpoint change the model does not have is left
    out), var OP OP's about its mean, neither detrended, gaps (NaN) skipped.
    The period and amplitudes are those of :func:`engine.oscillation.detect_oscillation`
    (Thornhill et al. 2003: the ACF period of the linearly detrended series;
    the amplitude sqrt(2) x RMS of the band around the cycle's fundamental).

    Attributes
    ----------
    var_pv, var_op : float
        Variances of the control error (PV at a constant setpoint) and of OP.
    pv_amplitude, op_amplitude : float
        Amplitude of the cycle's fundamental in PV (the error) and OP; NaN without a regular cycle.
    period : float
        Period of the cycle of the control error, seconds; NaN without a regular cycle.
    """

    var_pv: float
    var_op: float
    pv_amplitude: float
    op_amplitude: float
    period: float

    def as_dict(self) -> dict[str, float | None]:
        """The report's ``compensation.measured`` keys (NaN as None)."""
        return {k: _json_float(getattr(self, k)) for k in
                ("var_pv", "var_op", "pv_amplitude", "op_amplitude", "period")}

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> CycleStats:
        """The stats :meth:`as_dict` wrote (None as NaN).

        Raises
        ------
        InputError
            A key is missing or not a number.
        """
        if not isinstance(d, Mapping):
            raise InputError(f"stored cycle statistics must be a mapping, got {type(d).__name__}")
        return cls(**{k: _stored_float(d, k) for k in
                      ("var_pv", "var_op", "pv_amplitude", "op_amplitude", "period")})


def cycle_stats(error: np.ndarray, op: np.ndarray, ts: float, *,
                error_oscillation: OscillationResult | None = None) -> CycleStats:
    """Var PV/OP, cycle amplitudes and period of one record (see :class:`CycleStats` for the basis).

    Parameters
    ----------
    error : np.ndarray
        Control error sp - pv (or pv about its mean without sp); NaN for gaps.
    op : np.ndarray
        Controller output, %.
    ts : float
        Sampling time, seconds.
    error_oscillation : OscillationResult, optional
        ``detect_oscillation(error, ts)`` where the caller already ran it
        (:func:`engine.diagnose.diagnose` tests the control error first): not
        run again (a day's record costs ~30 ms per test).

    Returns
    -------
    CycleStats

    Examples
    --------
    >>> import numpy as np
    >>> t = np.arange(3000.0)
    >>> c = cycle_stats(np.sin(2 * np.pi * t / 60), 50 + 4 * np.sin(2 * np.pi * t / 60), 1.0)
    >>> round(c.var_pv, 2), round(c.period), round(c.op_amplitude, 1)
    (0.5, 60, 4.0)
    """
    e = np.asarray(error, dtype=float)
    u = np.asarray(op, dtype=float)
    nan = float("nan")
    var_e = float(np.nanvar(e)) if np.isfinite(e).any() else nan
    var_u = float(np.nanvar(u)) if np.isfinite(u).any() else nan
    try:
        oe = detect_oscillation(e, ts) if error_oscillation is None else error_oscillation
        ou = detect_oscillation(u, ts)
    except InputError:  # too short or too gappy for the cycle: its period is unknown
        return CycleStats(var_e, var_u, nan, nan, nan)
    period = oe.period if oe.detected else nan
    return CycleStats(var_e, var_u, oe.amplitude if oe.detected else nan,
                      ou.amplitude if ou.detected else nan, float(period))


@dataclass(frozen=True)
class KnockerTuning:
    """The knocker search of :func:`advise`: the best setting and the searched grid.

    Attributes
    ----------
    knocker : Knocker
        The best setting (scalar a, tau, hk).
    a, tau, hk : np.ndarray
        The candidate settings (one per row, tau and hk in seconds).
    cost : np.ndarray
        The objective of each candidate (:func:`knocker_cost`; inf where it froze the valve).
    objective : str
        'iae', 'var_pv' or 'var_op'.
    baseline : float
        The objective without compensation.
    """

    knocker: Knocker
    a: np.ndarray
    tau: np.ndarray
    hk: np.ndarray
    cost: np.ndarray
    objective: str
    baseline: float


@dataclass(frozen=True)
class StabilityCheck:
    """Thesis 5.6 mismatch analysis of the inverse-compensated loop.

    Attributes
    ----------
    stable : bool
        The linearised loop stays stable for every gain mismatch in
        ``[1 - mismatch, 1 + mismatch]`` and the simulated compensated loop stays bounded.
    gain_margin : float
        Largest loop-gain factor keeping the linearised loop stable (inf if none found).
    spectral_radius : float
        Largest closed-loop pole magnitude at nominal gain.
    mismatch : float
        The relative mismatch checked (0.3: S off by 30 %).
    bounded : bool
        The simulated compensated loop neither diverged nor saturated the controller.
    """

    stable: bool
    gain_margin: float
    spectral_radius: float
    mismatch: float
    bounded: bool


@dataclass(frozen=True)
class AdviceConfig:
    """Settings of :func:`advise` (defaults follow the thesis, chapter 5).

    Attributes
    ----------
    n : int or None
        Samples per simulated scenario (default: 40 dominant time constants,
        between 3000 and 20000).
    valve_model : str
        Valve model of the loop model ('kano' copes with noisy op, thesis 3.4.3).
    knocker_a : tuple of float
        Candidate amplitudes, % (Hagglund's 1-5 %) ; fractions ``knocker_a_of_S``
        of S are added.
    knocker_a_of_S : tuple of float
        Candidate amplitudes as fractions of S.
    knocker_tau : tuple of int
        Candidate pulse widths, samples.
    knocker_hk : tuple of int
        Candidate pulse intervals, samples.
    objective : str
        What the knocker search minimises: 'iae', 'var_pv' or 'var_op'.
    mismatch : float
        Relative error of S for the sensitivity and stability checks (thesis 5.6).
    sensitivity_ratio : float
        Warn when the OP-variance reduction with S off by ``mismatch`` is below
        this fraction of the nominal reduction.
    adaptive : AdaptiveInverse
        The adaptive inverse whose effect is predicted.
    noise_var : float or None
        Measurement noise of the model (default: estimated from the PV).
    seed : int
        Noise seed of the prediction (common to every scenario).
    var_factor : float
        Predictions are given only where the simulated "none" row's var PV is
        within this factor of the measured one (issue 18: a model off by more
        than 2x in variance does not describe the loop it advises on).
    amplitude_factor : float
        ... and the cycle amplitude of PV within this factor: sqrt(2), the
        variance factor carried to the amplitude (for one cycle shape the
        amplitude scales with the standard deviation), so that the two tests
        ask the same of the fundamental as of the whole signal.
    period_factor : float
        ... and the period within this factor. 1.5: Thornhill et al. (2003)
        call a cycle regular when the spread of its period is below a third
        of it (r > 1), so periods inside 1.5x of each other are within the
        measured cycle's own spread plus the simulated one's. On the
        development data every model whose variance matched had its period
        within 1.1x (ISDB CHEM1 0.97, CHEM23 1.10, PAP2 0.97 in
        bench/bench_advice.py; the simulated sticky loops of
        tests/engine/test_advise.py 0.92-1.06), and every model off by more
        than 1.5x in period was off in variance too (CHEM10 4.0 with var
        ratio 0.057, PAP4 0.14 with 342, the sinusoidal-load loops 2.4-5.9
        with 0.09-0.42).
    max_saturation : float
        ... and the simulated loop without compensation keeps OP inside its
        limits for all but this share of the window (a windup is not the
        measured loop's cycle).
    min_valve_motion : float
        A knocker setting whose simulated valve position varies by less than
        this fraction of the uncompensated run's var MV has frozen the valve:
        its quiet PV is a valve that stopped (no control), not a better loop,
        so it is never the chosen setting (issue 18: ISDB CHEM23's "best"
        knocker had var MV 8e-12).
    """

    n: int | None = None
    valve_model: str = "kano"
    knocker_a: tuple[float, ...] = (1.0, 2.0, 3.0, 5.0)
    knocker_a_of_S: tuple[float, ...] = (0.25, 0.4, 0.5, 0.6)
    knocker_tau: tuple[int, ...] = (1, 2)
    knocker_hk: tuple[int, ...] = (2, 3, 4, 5)
    objective: str = "iae"
    mismatch: float = 0.3
    sensitivity_ratio: float = 0.5
    adaptive: AdaptiveInverse = AdaptiveInverse()
    noise_var: float | None = None
    seed: int = 0
    var_factor: float = 2.0
    amplitude_factor: float = float(np.sqrt(2.0))
    period_factor: float = 1.5
    max_saturation: float = 0.05
    min_valve_motion: float = 1e-3


def knocker_cost(cost: np.ndarray, frac_sat: np.ndarray, var_mv: np.ndarray, var_mv_none: float,
                 cfg: AdviceConfig) -> np.ndarray:
    """The knocker search's cost per setting: the objective, raised by the share of the
    window OP spends at a limit (windup is lost control), and infinite where the
    simulated valve has stopped moving (``var_mv < min_valve_motion * var_mv_none``)."""
    frozen = ~(np.asarray(var_mv, float) >= cfg.min_valve_motion * var_mv_none)
    return np.where(frozen, np.inf, np.asarray(cost, float) * (1.0 + 10.0 * np.asarray(frac_sat, float)))


def _json_float(x: float) -> float | None:
    """A float for JSON: NaN and inf have no JSON spelling and are stored as null."""
    v = float(x)
    return v if np.isfinite(v) else None


def _stored_float(d: Mapping[str, Any], key: str, *, none: float = float("nan")) -> float:
    if key not in d:
        raise InputError(f"stored loop model lacks {key!r}; re-analyse the loop to store a complete one")
    v = d[key]
    if v is None:
        return none
    try:
        return float(v)
    except (TypeError, ValueError):
        raise InputError(f"stored loop model: {key!r} must be a number, got {v!r}") from None


@dataclass(frozen=True)
class LoopModel:
    """The loop model that :func:`advise` simulates and :func:`whatif` simulates again.

    The closed loop of thesis section 4.3 with the loop's identified pieces:
    the process, the PI tuning, the valve model of ``valve_model`` with S and
    J, the measurement noise and the setpoint step that starts the scenario.

    Attributes
    ----------
    S, J : float
        Stiction of the valve model, % of span (J = S/2 when it was unknown).
    process : engine.simulate.DiscreteProcess
        The identified (or given) process at the loop's sampling time.
    controller : engine.simulate.PI
        The PI tuning, its ``ts`` the process's, its ``bias`` the operating
        point (kept S away from the output limits, as the plant's is).
    controller_source : str
        'identified' (from the loop's data, :func:`identify_controller`) or 'supplied'.
    process_source : str
        'fit' (the fit handed to :func:`advise`) or 'identified' (identified
        from the loop's data because the fit had no process).
    noise_var : float
        Measurement-noise variance of the PV.
    step : float
        Setpoint step at t = 10 ts, PV units: what makes the valve travel S.
    n : int
        Samples of the advice's scenarios (a what-if's default length).
    valve_model : str
        Valve model name (:func:`engine.valves.model_from_name`).
    seed : int
        Noise seed of the advice's scenarios (a what-if's default seed).
    warnings : tuple of str
        What the model had to assume.
    """

    S: float
    J: float
    process: DiscreteProcess
    controller: PI
    controller_source: str
    process_source: str
    noise_var: float
    step: float
    n: int
    valve_model: str
    seed: int
    warnings: tuple[str, ...] = ()

    @property
    def ts(self) -> float:
        """Sampling time of the model, seconds."""
        return self.process.ts

    def setpoint(self, n: int) -> np.ndarray:
        """The scenario's setpoint: 0, then ``step`` from t = 10 ts on (n samples)."""
        return setpoint_sequence(n, [(10 * self.ts, self.step)], self.ts)

    def valve(self) -> valves.ValveModel:
        """The valve model of ``valve_model`` with the model's S and J."""
        return valves.model_from_name(self.valve_model, self.S, self.J)

    def with_controller(self, controller: PI) -> LoopModel:
        """The same model with a supplied PI tuning (its ts the model's; its bias, when it is
        the operating point of the same loop, kept; op limits the supplied ones)."""
        if not isinstance(controller, PI):
            raise InputError(f"controller must be an engine.simulate.PI, got {controller!r}")
        c = controller
        pi = PI(c.Kc, c.Ti, self.ts, c.Td, c.op_lo, c.op_hi,
                float(np.clip(self.controller.bias, c.op_lo, c.op_hi)))
        return _replace(self, controller=pi, controller_source="supplied")

    def with_tuning(self, Kc: float, Ti: float | None, action: str = "reverse") -> LoopModel:
        """The same model with a faceplate tuning (:func:`controller_from_tuning`'s conventions),
        at the model's operating point and output limits."""
        c = self.controller
        return self.with_controller(_tuned_pi(Kc, Ti, action, self.ts, c.bias, c.op_lo, c.op_hi, "loop model"))

    def to_dict(self) -> dict[str, Any]:
        """The model as JSON-safe plain values (NaN/inf as None; Ti None = no integral action)."""
        p, c = self.process, self.controller
        return {
            "S": _json_float(self.S), "J": _json_float(self.J),
            "process": {"num": [float(v) for v in p.num], "den": [float(v) for v in p.den],
                        "delay": int(p.delay), "ts": float(p.ts)},
            "controller": {"Kc": float(c.Kc), "Ti": _json_float(c.Ti), "ts": float(c.ts), "Td": float(c.Td),
                           "op_lo": float(c.op_lo), "op_hi": float(c.op_hi), "bias": float(c.bias)},
            "controller_source": self.controller_source, "process_source": self.process_source,
            "noise_var": _json_float(self.noise_var), "step": _json_float(self.step), "n": int(self.n),
            "valve_model": self.valve_model, "seed": int(self.seed), "warnings": list(self.warnings),
        }

    @classmethod
    def from_dict(cls, d: Mapping[str, Any]) -> LoopModel:
        """The model :meth:`to_dict` wrote (the stored report's ``compensation.loop_model``).

        Raises
        ------
        InputError
            A key is missing or not of its type (the message names it).
        """
        if not isinstance(d, Mapping):
            raise InputError(f"stored loop model must be a mapping, got {type(d).__name__}")
        proc, ctrl = d.get("process"), d.get("controller")
        if not isinstance(proc, Mapping) or not isinstance(ctrl, Mapping):
            raise InputError("stored loop model lacks its process or controller; re-analyse the loop")
        try:
            process = DiscreteProcess(tuple(float(v) for v in proc["num"]), tuple(float(v) for v in proc["den"]),
                                      int(proc["delay"]), float(proc["ts"]))
            n, seed = int(d["n"]), int(d["seed"])
            valve_model = str(d["valve_model"])
            sources = str(d["controller_source"]), str(d["process_source"])
            warnings = tuple(str(w) for w in d.get("warnings") or ())
        except (KeyError, TypeError, ValueError) as exc:
            raise InputError(f"stored loop model is incomplete or malformed ({exc!r}); re-analyse the loop") from None
        controller = PI(_stored_float(ctrl, "Kc"), _stored_float(ctrl, "Ti", none=float("inf")),
                        _stored_float(ctrl, "ts"), _stored_float(ctrl, "Td"), _stored_float(ctrl, "op_lo"),
                        _stored_float(ctrl, "op_hi"), _stored_float(ctrl, "bias"))
        return cls(S=_stored_float(d, "S"), J=_stored_float(d, "J"), process=process, controller=controller,
                   controller_source=sources[0], process_source=sources[1],
                   noise_var=_stored_float(d, "noise_var"), step=_stored_float(d, "step"), n=n,
                   valve_model=valve_model, seed=seed, warnings=warnings)


@dataclass(frozen=True)
class CompensationAdvice:
    """Suggested compensator settings and their predicted effect on one loop.

    Attributes
    ----------
    S, J : float
        Stiction of the loop model, % of span.
    backlash_inverse : BacklashInverse
        The approximated inverse, d_plus = S/2, d_minus = -S/2 (thesis eq. 5.1).
    knocker : Knocker
        The tuned knocker (simulated search, :class:`KnockerTuning`).
    knocker_default : Knocker
        Hagglund's defaults a = 2 %, tau = h, hk = 2h.
    adaptive_inverse : AdaptiveInverse
        The adaptive inverse setting predicted.
    predicted : dict
        {'none', 'backlash_inverse', 'knocker', 'adaptive_inverse'} -> Prediction,
        plus 'knocker_default'.
    sensitivity : dict
        {'S_low', 'S_high'} -> Prediction of the inverse built from S scaled by
        (1 - mismatch) and (1 + mismatch).
    stability : StabilityCheck
    tuning : KnockerTuning or None
        The knocker search (None when the prediction is withheld: the knocker
        is then Hagglund's default, which needs no simulation).
    loop_model : LoopModel
        The loop model simulated (what a later :func:`whatif` simulates again).
    measured : CycleStats
        The measured loop on the simulated rows' basis.
    simulated : CycleStats
        The loop model's run without compensation, on the same basis.
    withheld : str or None
        Why no prediction is given (``predicted`` and ``sensitivity`` are then
        empty), from :func:`reproduction`; None when the model reproduces the loop.
    warnings : tuple of str
    """

    S: float
    J: float
    backlash_inverse: BacklashInverse
    knocker: Knocker
    knocker_default: Knocker
    adaptive_inverse: AdaptiveInverse
    predicted: dict[str, Prediction]
    sensitivity: dict[str, Prediction]
    stability: StabilityCheck
    tuning: KnockerTuning | None
    loop_model: LoopModel
    measured: CycleStats
    simulated: CycleStats
    withheld: str | None = None
    warnings: tuple[str, ...] = ()

    @property
    def controller(self) -> PI:
        """The controller of the loop model (given or identified)."""
        return self.loop_model.controller

    @property
    def process(self) -> DiscreteProcess:
        """The process of the loop model."""
        return self.loop_model.process

    @property
    def noise_var(self) -> float:
        """Measurement noise of the loop model."""
        return self.loop_model.noise_var

    def report_dict(self) -> dict[str, object]:
        """The report's ``compensation`` section (CONTRACT section 3), plain floats."""
        kn = self.knocker
        return {
            "backlash_inverse": {"d_plus": float(self.backlash_inverse.d_plus),
                                 "d_minus": float(self.backlash_inverse.d_minus)},
            "knocker": {"a": float(kn.a), "tau": None if kn.tau is None else float(kn.tau),
                        "hk": None if kn.hk is None else float(kn.hk)},
            "predicted": {k: self.predicted[k].as_dict() for k in COMPENSATORS if k in self.predicted},
            "measured": self.measured.as_dict(),
            "simulated": self.simulated.as_dict(),
            "withheld": self.withheld,
            "controller_source": self.loop_model.controller_source,
            "loop_model": self.loop_model.to_dict(),
        }


# --------------------------------------------------------------------------- analysis


def _char_poly(process: DiscreteProcess, controller: PI, g: float) -> np.ndarray:
    """Closed-loop characteristic polynomial in z (descending) for loop gain factor g."""
    num = np.asarray(process.num, dtype=float)
    den = np.asarray(process.den, dtype=float)
    b = np.concatenate([np.zeros(process.delay), num])
    kc, ki, kd, _ = controller._row()
    # velocity PI(D) acting on pv: Kc[(1 + ki) - q + kd (1 - 2q + q^2)] / (1 - q), q = z^-1
    cn = kc * np.array([1.0 + ki + kd, -1.0 - 2.0 * kd, kd])
    left = np.convolve(den, [1.0, -1.0])
    right = g * np.convolve(b, cn)
    size = max(left.size, right.size)
    c = np.zeros(size)
    c[: left.size] += left
    c[: right.size] += right
    return np.trim_zeros(c, "b")


def _radius(process: DiscreteProcess, controller: PI, g: float) -> float:
    c = _char_poly(process, controller, g)
    if c.size <= 1:
        return 0.0
    return float(np.max(np.abs(np.roots(c))))


def _schur_stable(c: np.ndarray) -> bool:
    """Every root of the polynomial ``c`` (descending powers of z) strictly inside
    the unit circle: the Schur-Cohn-Jury test (Jury 1964), without the roots.

    Each step takes the reflection coefficient ``k = c[-1] / c[0]`` and reduces the
    degree by one, ``c_i - k c_{n-i}`` (a Levinson step); the roots all lie
    inside iff every ``|k| < 1``. O(n^2) flops on vectors, against the O(n^3)
    companion eigenproblem of :func:`numpy.roots` that a long dead time makes
    large (a 72-sample delay: degree 76).
    """
    a = np.trim_zeros(np.asarray(c, dtype=float), "f")
    # roots at z = 0 (trailing zeros) are inside; numpy.roots drops them too
    a = np.trim_zeros(a, "b")
    while a.size > 1:
        k = a[-1] / a[0]
        if not abs(k) < 1.0:
            return False
        a = (a - k * a[::-1])[:-1]
    return True


def stability_check(process: DiscreteProcess, controller: PI, *, mismatch: float = 0.3,
                    bounded: bool = True) -> StabilityCheck:
    """Thesis 5.6: is the loop with an approximate inverse stable under mismatch?

    With the inverse, the valve and its inverse act as a gain 1 + epsilon
    (eq. 5.10-5.16); the characteristic equation (eq. 5.18) is checked for
    every epsilon in [-mismatch, +mismatch] on the linear loop C(z) G(z).

    Parameters
    ----------
    process : engine.simulate.DiscreteProcess
    controller : engine.simulate.PI
    mismatch : float
        Relative mismatch of the inverse (0.3 for S off by 30 %).
    bounded : bool
        The simulated compensated loop's verdict (from :func:`advise`).

    Returns
    -------
    StabilityCheck
    """
    # The roots of the nominal gain only (its spectral radius is reported); every
    # other gain asks only whether its roots lie inside the unit circle, which the
    # Schur-Cohn test answers without the companion eigenproblem (a long dead time
    # makes it large). Each gain once: the nominal one is asked up to four times.
    nominal = _radius(process, controller, 1.0)
    inside: dict[float, bool] = {}

    def stable(g: float) -> bool:
        g = float(g)
        if g == 1.0:
            return nominal < 1.0
        if g not in inside:
            inside[g] = _schur_stable(_char_poly(process, controller, g))
        return inside[g]

    gs = np.linspace(1.0 - mismatch, 1.0 + mismatch, 7)
    stable_lin = all(stable(g) for g in gs)
    gm = float("inf")
    for g in np.geomspace(1.0, 100.0, 60):
        if not stable(g):
            gm = float(g)
            break
    if not stable(1.0):
        gm = 0.0
        for g in np.geomspace(1.0, 0.01, 60):
            if stable(g):
                gm = float(g)
                break
    return StabilityCheck(stable=bool(stable_lin and bounded), gain_margin=gm,
                          spectral_radius=nominal, mismatch=float(mismatch),
                          bounded=bool(bounded))


def _attrs(fit: StictionFit | None, names: tuple[str, ...]) -> tuple[Any, ...] | None:
    """The fit's attributes ``names``, or None when it lacks one."""
    if fit is None or not all(hasattr(fit, a) for a in names):
        return None
    return tuple(getattr(fit, a) for a in names)


def _has_process(fit: StictionFit | None) -> bool:
    return fit is not None and (getattr(fit, "process", None) is not None
                                or _attrs(fit, ("num", "den", "delay")) is not None
                                or _attrs(fit, ("K", "tau", "theta")) is not None)


def _process_from_fit(fit: StictionFit, ts: float) -> DiscreteProcess:
    proc = getattr(fit, "process", None)
    if isinstance(proc, DiscreteProcess):
        return proc
    if isinstance(proc, tuple) and len(proc) == 4:
        return DiscreteProcess(*proc)
    nd = _attrs(fit, ("num", "den", "delay"))
    if nd is not None:
        return DiscreteProcess(nd[0], nd[1], nd[2], float(getattr(fit, "ts", ts)))
    ktt = _attrs(fit, ("K", "tau", "theta"))
    if ktt is not None:
        return fopdt(float(ktt[0]), float(ktt[1]), float(ktt[2]), ts)
    raise InputError("advise needs a fit with a process (num, den, delay) or (K, tau, theta), got "
                     f"{type(fit).__name__}")


def _noise_estimate(pv: np.ndarray) -> float:
    """Measurement-noise variance from the robust spread of second differences."""
    d2 = np.diff(pv[np.isfinite(pv)], 2)
    if d2.size < 10:
        return 0.0
    mad = np.median(np.abs(d2 - np.median(d2)))
    return float((1.4826 * mad) ** 2 / 6.0)


def _dominant_samples(process: DiscreteProcess) -> float:
    den = np.asarray(process.den, dtype=float)
    r = np.abs(np.roots(den)) if den.size > 1 else np.zeros(1)
    r = r[r < 1.0 - 1e-9]
    tau = float(-1.0 / np.log(r.max())) if r.size and r.max() > 0 else 1.0
    return tau + float(process.delay) + len(process.num)


def _prediction(res: BatchSimulation, i: int) -> Prediction:
    return Prediction(var_pv=float(res.var_pv[i]), var_op=float(res.var_op[i]),
                      var_mv=float(res.var_mv[i]), iae=float(res.iae[i]),
                      frac_sat=float(res.frac_sat[i]))


def _ratio_text(what: str, sim: float, meas: float, factor: float, unit: str = "") -> str | None:
    """The failure sentence of one ratio test (None where sim is within ``factor`` of meas)."""
    ratio = sim / meas if meas > 0 else float("inf")
    if np.isfinite(ratio) and 1.0 / factor <= ratio <= factor:
        return None
    return (f"simulated {what} {sim:.3g}{unit} against the measured {meas:.3g}{unit} "
            f"(ratio {ratio:.3g}, allowed {1 / factor:.2g} to {factor:.2g})")


def reproduction(model: LoopModel, measured: CycleStats, simulated: CycleStats, *, saturation: float = 0.0,
                 config: AdviceConfig | None = None) -> str | None:
    """Why the loop model does not reproduce the measured loop; None where it does.

    A prediction of what a compensator would do is only as good as the model
    it is simulated on: the model without compensation must show the loop's
    own cycle. The tests (tolerances of :class:`AdviceConfig`): a stable
    closed loop with the model's tuning (controller and process gains of one
    sign, every pole of the linear loop C(z) G(z) inside the unit circle),
    OP not wound up at a limit, var PV within ``var_factor``, and, where
    either record cycles, both cycling with the period within
    ``period_factor`` and the PV amplitude within ``amplitude_factor``.

    Parameters
    ----------
    model : LoopModel
    measured, simulated : CycleStats
        The measured loop and the model's run without compensation (:func:`cycle_stats`).
    saturation : float
        Share of the simulated window with OP at a limit.
    config : AdviceConfig, optional

    Returns
    -------
    str or None
        One sentence: each failed test with its figures, then what to supply.
    """
    cfg = config or AdviceConfig()
    why: list[str] = []
    gain, kc = float(model.process.gain), float(model.controller.Kc)
    if np.isfinite(gain) and gain * kc < 0:
        why.append(f"its controller gain (Kc {kc:.3g}) and process gain ({gain:.3g}) have opposite signs, "
                   "so its closed loop is unstable")
    elif (radius := _radius(model.process, model.controller, 1.0)) >= 1.0:
        why.append(f"its closed loop with this tuning is unstable (largest pole |z| = {radius:.3g})")
    if saturation > cfg.max_saturation:
        why.append(f"its OP sits at a limit {saturation:.0%} of the time")
    if (t := _ratio_text("var PV", simulated.var_pv, measured.var_pv, cfg.var_factor)) is not None:
        why.append(t)
    mp, sp = measured.period, simulated.period
    if np.isfinite(mp) and not np.isfinite(sp):
        why.append(f"the measured loop cycles with a period of {mp:.3g} s, the model shows no regular cycle")
    elif np.isfinite(sp) and not np.isfinite(mp):
        why.append(f"the model cycles with a period of {sp:.3g} s, the measured loop shows no regular cycle")
    elif np.isfinite(mp):
        for t in (_ratio_text("period", sp, mp, cfg.period_factor, " s"),
                  _ratio_text("PV cycle amplitude", simulated.pv_amplitude, measured.pv_amplitude,
                              cfg.amplitude_factor)):
            if t is not None:
                why.append(t)
    if not why:
        return None
    c = model.controller
    if model.controller_source == "identified":
        ti = "no integral action" if not np.isfinite(c.Ti) else f"Ti {c.Ti:.3g} s"
        what = (f"supply the controller tuning (Kc, Ti and action) where the one identified from the data "
                f"(Kc {c.Kc:.3g}, {ti}) is not the plant's")
    else:
        what = ("the supplied tuning is in the model, so the identified process or the stiction S, J do not "
                "explain the cycle (an external load, or a process the model lacks)")
    return "no prediction: the identified loop model does not reproduce the measured loop: " + \
        "; ".join(why) + "; " + what


def _run_stats(res: BatchSimulation, row: int, sp: np.ndarray, ts: float) -> CycleStats:
    """:func:`cycle_stats` of one kept row after start-up, its variances the batch's own."""
    pv, op, _, _ = res.series()
    k = res.skip
    c = cycle_stats(sp[k:] - pv[row, k:], op[row, k:], ts)
    return _replace(c, var_pv=float(res.var_pv[row]), var_op=float(res.var_op[row]))


def _loop_model(loop: Loop, fit: StictionFit | None, controller: PI | None, S: float | None,
                J: float | None, cfg: AdviceConfig, period: float = float("nan")) -> LoopModel:
    """The identified loop model that :func:`advise` simulates."""
    if cfg.objective not in ("iae", "var_pv", "var_op"):
        raise InputError(f"AdviceConfig.objective must be 'iae', 'var_pv' or 'var_op', got {cfg.objective!r}")
    if not 0 < cfg.mismatch < 1:
        raise InputError(f"AdviceConfig.mismatch must be in (0, 1), got {cfg.mismatch!r}")
    ts = float(loop.ts)
    name = getattr(loop, "name", "loop")
    warnings: list[str] = []
    S = float(getattr(fit, "S", np.nan)) if S is None else float(S)
    if not (np.isfinite(S) and S > 0):
        raise InputError(f"loop {name!r}: advise needs a stiction band S > 0 (% of span), got {S!r}")
    Jv = getattr(fit, "J", None) if J is None else J
    if fit is not None and _has_process(fit):
        process = _process_from_fit(fit, ts)
        process_source = "fit"
    else:
        # no process in the fit (e.g. a ModelCheck summary): identify the
        # Hammerstein model of the loop from its data, S as the prior
        hf = identify_hammerstein(np.asarray(loop.op, dtype=float), np.asarray(loop.pv, dtype=float), ts, S0=S)
        process = _process_from_fit(hf, ts)
        process_source = "identified"
        if Jv is None or not np.isfinite(float(Jv)):
            Jv = hf.J
    J = float(Jv) if Jv is not None else float("nan")
    if not (np.isfinite(J) and J >= 0):
        J = S / 2.0
        warnings.append(f"slip jump J unknown: the loop model assumes J = S/2 = {J:.3g} %")
    pts = float(process.ts)
    controller_source = "supplied"
    if controller is None:
        controller = identify_controller(loop)
        controller_source = "identified"
    if not isinstance(controller, PI):
        raise InputError(f"controller must be an engine.simulate.PI, got {controller!r}")
    # keep room for the cycle inside the span, as the plant's operating point does
    bias = float(np.clip(controller.bias, controller.op_lo + S, controller.op_hi - S)) \
        if controller.op_hi - controller.op_lo > 2 * S else controller.bias
    controller = PI(controller.Kc, controller.Ti, pts, controller.Td, controller.op_lo, controller.op_hi, bias)
    gain = float(process.gain)
    if np.isfinite(gain) and gain * controller.Kc < 0:
        warnings.append("controller gain and process gain have opposite signs: the loop model is unstable; "
                        "check the identified process or pass the controller tuning")
    pv = np.asarray(loop.pv, dtype=float)
    noise_var = _noise_estimate(pv) if cfg.noise_var is None else float(cfg.noise_var)
    n = cfg.n or int(np.clip(40 * _dominant_samples(process), 3000, 20000))
    if cfg.n is None and np.isfinite(period):
        # room for 10 measured cycles after the start-up quarter, so the model's period can be read
        n = int(np.clip(max(n, 10 * period / pts / 0.75), 3000, 20000))
    # start the loop with a setpoint step that needs the valve to travel S
    step_gain = abs(gain) if np.isfinite(gain) and gain != 0 else abs(float(np.sum(process.num))) * 10
    step = max(step_gain * S, 1e-6)
    model = LoopModel(S=S, J=J, process=process, controller=controller, controller_source=controller_source,
                      process_source=process_source, noise_var=noise_var, step=step, n=int(n),
                      valve_model=cfg.valve_model, seed=cfg.seed, warnings=tuple(warnings))
    model.valve()  # an unknown valve model name fails here, before any simulation
    return model


def advise(loop: Loop, fit: StictionFit | None, controller: PI | None = None, *, S: float | None = None,
           J: float | None = None, config: AdviceConfig | None = None,
           error_oscillation: OscillationResult | None = None) -> CompensationAdvice:
    """Suggested compensator settings and their simulated effect on the loop model.

    The loop model is the identified process (``fit``), the valve model of
    ``config.valve_model`` with the loop's S and J, the loop's PI controller
    (given or :func:`identify_controller`) and its measurement noise. All
    scenarios run as rows of one compiled kernel call: no compensation, the
    backlash inverse (d+ = S/2, d- = -S/2, thesis eq. 5.1), Hagglund's default
    knocker (a = 2 %, tau = h, hk = 2h), a knocker grid for the tuned setting,
    the adaptive inverse (thesis 5.4.2), and the inverse built from S off by
    +-30 % (thesis 5.6).

    Parameters
    ----------
    loop : engine.types.Loop
        The measured loop (for ts, the controller and the noise level).
    fit : StictionFit or None
        Anything with ``S`` (and ``J``) and a process: ``process`` as a
        DiscreteProcess or (num, den, delay, ts), or ``num``, ``den``,
        ``delay`` (and ``ts``), or ``K``, ``tau``, ``theta``
        (e.g. :class:`engine.identify.HammersteinFit`). Without a process
        (None, or a summary with S and J only) the Hammerstein model is
        identified from the loop's op and pv (engine.identify, S as prior).
    controller : engine.simulate.PI, optional
        The loop's tuning; identified from the data when omitted.
    S, J : float, optional
        Override the fit's stiction (% of span); J unknown (None/NaN) is taken as S/2.
    config : AdviceConfig, optional
    error_oscillation : OscillationResult, optional
        ``detect_oscillation(loop.error, loop.ts)`` where the caller already
        ran it (:func:`engine.diagnose.diagnose`): the measured cycle is read
        from it (:func:`cycle_stats`), not tested again.

    Returns
    -------
    CompensationAdvice
        With the simulated :class:`LoopModel` (``loop_model``) for :func:`whatif`,
        the measured loop and the model's own run (:class:`CycleStats`). Where
        the model does not reproduce the measured loop (:func:`reproduction`)
        nothing is predicted: ``withheld`` says why and what to supply,
        ``predicted`` is empty and the knocker is Hagglund's default.

    Examples
    --------
    >>> from types import SimpleNamespace
    >>> from engine.simulate import PI, simulate_loop, thesis_process
    >>> from engine.valves import Kano
    >>> sim = simulate_loop(thesis_process(), PI(0.15, 1.0, 1.0), Kano(10.0, 7.0), 3000, noise_var=0.05, rng=0)
    >>> fit = SimpleNamespace(S=10.0, J=7.0, process=thesis_process())
    >>> adv = advise(sim.to_loop(), fit, PI(0.15, 1.0, 1.0))
    >>> adv.backlash_inverse.d_plus
    5.0
    """
    cfg = config or AdviceConfig()
    measured = cycle_stats(loop.error, loop.op, float(loop.ts), error_oscillation=error_oscillation)
    model = _loop_model(loop, fit, controller, S, J, cfg, measured.period)
    S, J, pts, n = model.S, model.J, model.ts, model.n
    process, ctrl = model.process, model.controller
    warnings = list(model.warnings)
    skip = n // 4
    inverse = BacklashInverse.from_S(S)
    knock_default = Knocker(2.0, pts, 2 * pts)

    # First the model alone: does it show the measured loop's cycle? (same noise as every row below)
    sp = model.setpoint(n)
    alone = simulate_batch(process, ctrl, model.valve(), n, compensators=[None], sp=sp,
                           noise_var=model.noise_var, skip=skip, keep_series=True, rng=model.seed)
    simulated = _run_stats(alone, 0, sp, pts)
    withheld = reproduction(model, measured, simulated, saturation=float(alone.frac_sat[0]), config=cfg)
    if withheld is not None:
        # no simulated effect; the settings from S (inverse, Hagglund's knocker) need no model
        stab = stability_check(process, ctrl, mismatch=cfg.mismatch, bounded=bool(alone.frac_sat[0] < 0.05))
        return CompensationAdvice(
            S=S, J=J, backlash_inverse=inverse, knocker=knock_default, knocker_default=knock_default,
            adaptive_inverse=cfg.adaptive, predicted={}, sensitivity={}, stability=stab, tuning=None,
            loop_model=model, measured=measured, simulated=simulated, withheld=withheld,
            warnings=tuple(warnings))

    # rows: the scenarios, then the knocker grid
    a_grid = np.unique(np.round(np.concatenate([np.asarray(cfg.knocker_a, float),
                                                S * np.asarray(cfg.knocker_a_of_S, float)]), 3))
    grid = [(a, t, h) for a in a_grid for t in cfg.knocker_tau for h in cfg.knocker_hk if h > t]
    ga = np.array([g[0] for g in grid])
    gt = np.array([g[1] for g in grid], dtype=float) * pts
    gh = np.array([g[2] for g in grid], dtype=float) * pts
    m = cfg.mismatch
    comps: list[Compensator | None] = [None, inverse, knock_default, cfg.adaptive,
                                       BacklashInverse.from_S(S * (1 - m)), BacklashInverse.from_S(S * (1 + m)),
                                       Knocker(ga, gt, gh)]
    res = simulate_batch(process, ctrl, model.valve(), n, compensators=comps, sp=sp,
                         noise_var=model.noise_var, skip=skip, rng=model.seed)
    none, inv, kd, ad, low, high = (_prediction(res, i) for i in range(6))
    cost_all = {"iae": res.iae, "var_pv": res.var_pv, "var_op": res.var_op}[cfg.objective]
    cost = knocker_cost(cost_all[6:], res.frac_sat[6:], res.var_mv[6:], float(res.var_mv[0]), cfg)
    if np.isfinite(cost).any():
        best = int(np.argmin(cost))
        tuned = Knocker(float(ga[best]), float(gt[best]), float(gh[best]))
        kt = _prediction(res, 6 + best)
    else:
        warnings.append("every knocker setting tried freezes the simulated valve (its position stops "
                        "moving): none is predicted to help; the default pulse is shown")
        tuned, kt = knock_default, kd
    tuning = KnockerTuning(tuned, ga, gt, gh, cost, cfg.objective, float(cost_all[0]))

    # divergence or windup of the compensated model
    bounded = bool(res.frac_sat[1] < 0.05 and res.max_abs_e[1] <= 3 * max(res.max_abs_e[0], model.step) + 1e-9)
    stab = stability_check(process, ctrl, mismatch=m, bounded=bounded)
    if not stab.stable:
        warnings.append("the backlash inverse may destabilise this loop (thesis 5.6 mismatch check failed: "
                        f"gain margin {stab.gain_margin:.2g}, simulated loop bounded: {bounded})")

    def reduction(p: Prediction) -> float:
        return none.var_op / p.var_op if p.var_op > 0 else float("inf")

    r_nom, r_low, r_high = reduction(inv), reduction(low), reduction(high)
    if min(r_low, r_high) < cfg.sensitivity_ratio * r_nom or max(low.iae, high.iae) > none.iae:
        warnings.append(
            f"the backlash inverse is sensitive to the S estimate: OP variance falls {r_nom:.3g}x with "
            f"S = {S:.3g} % but {r_low:.3g}x with S {int(m * 100)} % low and {r_high:.3g}x with S "
            f"{int(m * 100)} % high")
    if inv.iae > none.iae:
        warnings.append("the backlash inverse is predicted to worsen the IAE of this loop")
    return CompensationAdvice(
        S=S, J=J, backlash_inverse=inverse, knocker=tuned, knocker_default=knock_default,
        adaptive_inverse=cfg.adaptive,
        predicted={"none": none, "backlash_inverse": inv, "knocker": kt, "adaptive_inverse": ad,
                   "knocker_default": kd},
        sensitivity={"S_low": low, "S_high": high}, stability=stab, tuning=tuning, loop_model=model,
        measured=measured, simulated=simulated, withheld=None, warnings=tuple(warnings))


@dataclass(frozen=True)
class WhatIf:
    """The loop model simulated without and with one compensator.

    Attributes
    ----------
    t, sp : np.ndarray
        Time (s) and the setpoint of the scenario.
    without, with_ : engine.simulate.SimulatedLoop
        The two runs (same noise); ``with_.u_valve`` is the compensated valve input.
    compensator : Compensator or None
        The compensator simulated (None: the two runs are the same).
    predicted : dict
        {'none', 'with'} -> Prediction over the samples after start-up.
    S, J : float
        Stiction of the loop model.
    simulated : CycleStats or None
        The run without compensation on the measured loop's basis.
    withheld : str or None
        With the measured loop given: why this model does not reproduce it
        (:func:`reproduction`), else None.
    warnings : tuple of str
    """

    t: np.ndarray
    sp: np.ndarray
    without: SimulatedLoop
    with_: SimulatedLoop
    compensator: Compensator | None
    predicted: dict[str, Prediction]
    S: float
    J: float
    simulated: CycleStats | None = None
    withheld: str | None = None
    warnings: tuple[str, ...] = ()


def whatif(model: LoopModel, compensator: Compensator | None, *, n: int | None = None,
           seed: int | None = None, measured: CycleStats | None = None,
           config: AdviceConfig | None = None) -> WhatIf:
    """Simulate a loop model without and with ``compensator`` (one kernel call).

    The model is the one :func:`advise` simulated (``CompensationAdvice.loop_model``,
    or :meth:`LoopModel.from_dict` of the stored report's copy): nothing is
    identified again, so with the model's own ``n`` and ``seed`` the run
    without compensation is the advice's ``predicted['none']`` row.

    Parameters
    ----------
    model : LoopModel
    compensator : BacklashInverse, Knocker, AdaptiveInverse or None
    n : int, optional
        Samples to simulate (100..200000; default ``model.n``).
    seed : int, optional
        Noise seed (default ``model.seed``; both runs see the same noise).
    measured : CycleStats, optional
        The measured loop (the report's ``compensation.measured``): the reply
        then says whether this model reproduces it (``withheld``), e.g. with a
        supplied tuning (:meth:`LoopModel.with_controller`).
    config : AdviceConfig, optional
        The tolerances of that test.

    Returns
    -------
    WhatIf
    """
    if n is not None and not 100 <= int(n) <= 200_000:
        raise InputError(f"n must be between 100 and 200000 samples, got {n!r}")
    nn = model.n if n is None else int(n)
    ts = model.ts
    sp = model.setpoint(nn)
    res = simulate_batch(model.process, model.controller, model.valve(), nn, compensators=[None, compensator],
                         sp=sp, noise_var=model.noise_var, skip=nn // 4, keep_series=True,
                         rng=model.seed if seed is None else int(seed))
    t = ts * np.arange(nn)
    pv, op, mv, u = res.series()
    runs = [SimulatedLoop(t=t, sp=sp, pv=pv[i], op=op[i], mv=mv[i],
                          u_valve=u[i] if i == 1 and compensator is not None else None,
                          ts=ts, noise_var=float(res.noise_var[i])) for i in range(2)]
    simulated = _run_stats(res, 0, sp, ts)
    withheld = None if measured is None else reproduction(model, measured, simulated,
                                                          saturation=float(res.frac_sat[0]), config=config)
    return WhatIf(t=t, sp=sp, without=runs[0], with_=runs[1], compensator=compensator,
                  predicted={"none": _prediction(res, 0), "with": _prediction(res, 1)},
                  S=model.S, J=model.J, simulated=simulated, withheld=withheld, warnings=model.warnings)
