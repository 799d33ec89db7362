"""The test family: closed loops with a hidden truth, generated apart from engine.simulate.

Every loop is a discrete closed loop (written here, not in the engine): a PI
controller (velocity form, output clipped to 0..100 %) or a proportional-only
one, a valve of :mod:`evaluation.friction` with an installed characteristic, a
process (first order plus dead time, second order plus dead time, lag-dominant,
or an integrator with a lag and dead time), loads at the process input,
disturbances at its output, white or AR(1) measurement noise, and optionally a
frozen transmitter, quantization and historian compression of the stored PV.

Ranges come only from ``ranges.json`` beside this file (frozen before any
measurement; its sha256 is checked by tests/evaluation). A loop is fixed by its
class and seed: ``generate(cls, seed)``; ``family(classes, per_class, offset)``
draws seeds ``seeds[0] + offset + i`` of each class.

PI tunings are SIMC (Skogestad 2003) with lambda = ratio * theta:
Kc = tau / (K (lambda + theta)), Ti = min(tau, 4 (lambda + theta)) for a lag
(second order by the half rule), Kc = 1 / (Ki (lambda + theta)),
Ti = 4 (lambda + theta) for an integrator; ratio < 1 is aggressive, > 1 sluggish.
"""

from __future__ import annotations

import hashlib
import json
import math
import pathlib
from dataclasses import dataclass, field
from typing import Any

import numpy as np
from numba import njit
from scipy.signal import lfilter

from engine.types import Loop
from evaluation.friction import (
    KARNOPP,
    MODEL_CODES,
    N_STATE,
    karnopp_params,
    measure_band,
    valve_init,
    valve_step,
)

__all__ = ["RANGES_PATH", "Case", "ranges", "ranges_sha256", "generate", "family", "class_names",
           "closed_loop", "swinging_door", "deadband", "replay"]

RANGES_PATH = pathlib.Path(__file__).with_name("ranges.json")


def ranges() -> dict:
    """The frozen ranges (the generator's only source of parameters)."""
    return json.loads(RANGES_PATH.read_text())


def ranges_sha256() -> str:
    return hashlib.sha256(RANGES_PATH.read_bytes()).hexdigest()


@dataclass(frozen=True)
class Case:
    """One loop of the family and its hidden truth.

    ``truth`` holds: label ("sticky" | "healthy" | "stuck_valve_or_dead_instrument"),
    S and J (% of span; NaN where there is none or it drifts), valve, process,
    effect (the scenario or hidden cause), size (its effect size) and the rest
    of the drawn parameters. ``mv_true`` is the true valve position (the loop
    carries it as ``mv`` only where the case is "with MV").
    """

    name: str
    cls: str
    seed: int
    loop: Loop
    truth: dict = field(default_factory=dict)
    mv_true: np.ndarray | None = None


# --------------------------------------------------------------------------- drawing

def _draw(spec: Any, rng: np.random.Generator) -> Any:
    """A value from a range spec: number/str (fixed), [lo, hi] (uniform),
    {"log": [lo, hi]} (log-uniform), {"choice": [...]} (uniform choice)."""
    if isinstance(spec, dict):
        if "log" in spec:
            lo, hi = spec["log"]
            return float(math.exp(rng.uniform(math.log(lo), math.log(hi))))
        if "choice" in spec:
            c = spec["choice"]
            return c[int(rng.integers(len(c)))]
        raise ValueError(f"ranges.json: unknown range spec {spec!r}")
    if isinstance(spec, list) and len(spec) == 2 and all(isinstance(v, (int, float)) for v in spec):
        return float(rng.uniform(spec[0], spec[1]))
    return spec


class _Drawer:
    """Draws a class's parameters: the class's own spec, else the common one."""

    def __init__(self, R: dict, cls: str, rng: np.random.Generator):
        self.common, self.own, self.rng, self.R = R["common"], R["classes"][cls], rng, R

    def __call__(self, key: str) -> Any:
        spec = self.own[key] if key in self.own else self.common[key]
        return _draw(spec, self.rng)

    def has(self, key: str) -> bool:
        return key in self.own or key in self.common


# --------------------------------------------------------------------------- signals

def _steps(n: int, rng, amp: float, every: float) -> np.ndarray:
    """Piecewise-constant levels uniform in [-amp, amp], held ~every samples (exponential)."""
    out = np.empty(n)
    k = 0
    level = 0.0
    while k < n:
        d = max(int(rng.exponential(every)), 10)
        out[k:k + d] = level
        k += d
        level = float(rng.uniform(-amp, amp))
    return out


def _onoff(n: int, rng, amp: float, dur: float) -> np.ndarray:
    out = np.empty(n)
    k, on = 0, bool(rng.integers(2))
    while k < n:
        d = max(int(rng.exponential(dur)), 5)
        out[k:k + d] = amp if on else 0.0
        k += d
        on = not on
    return out


def _narrowband(n: int, rng, amp: float, period: float, rel_bw: float) -> np.ndarray:
    """AR(2) resonator around ``period`` samples with relative bandwidth rel_bw,
    scaled to std amp / sqrt(2) (as a sinusoid of amplitude amp)."""
    w = 2 * math.pi / period
    r = math.exp(-rel_bw * w / 2)
    e = rng.standard_normal(n + 2000)
    x = lfilter([1.0], [1.0, -2 * r * math.cos(w), r * r], e)[2000:]
    return amp / math.sqrt(2) * x / (np.std(x) + 1e-300)


def _drift(n: int, rng, amp: float, kind: str) -> np.ndarray:
    if kind == "ramp":
        return np.linspace(0.0, amp * (1 if rng.integers(2) else -1), n)
    w = np.cumsum(rng.standard_normal(n))
    w = lfilter([1.0], [1.0, -0.999], w - w.mean())
    w -= w[0]
    return amp * w / (np.max(np.abs(w)) + 1e-300)


def _noise(n: int, rng, sd: float, color: str, pole: float) -> np.ndarray:
    e = rng.standard_normal(n)
    if color == "ar1":
        e = lfilter([1.0], [1.0, -pole], e)
    return sd * e / (np.std(e) + 1e-300)


# --------------------------------------------------------------------------- closed loop

@njit(cache=True)
def _char(x, c):
    """Installed characteristic, % -> %: linear (c = 0), equal-percentage (c > 0,
    rangeability exp(3.9 c), 50 at c = 1) or quick-opening (c < 0, its mirror)."""
    if abs(c) < 1e-9:
        return x
    R = math.exp(3.9 * abs(c))
    if c > 0:
        return 100.0 * (R ** (x / 100.0) - 1.0) / (R - 1.0)
    return 100.0 - 100.0 * (R ** ((100.0 - x) / 100.0) - 1.0) / (R - 1.0)


@njit(cache=True)
def _closed_loop(n, ts, p_only, kc, ti, bias, integrating, K, a1, a2, delay, code, vpar,
                 S0, S1, j_over_s, curv, u0, x0, sp, load_in, load_out, noise, freeze):
    op = np.empty(n)
    mv = np.empty(n)
    pv = np.empty(n)
    st = np.zeros(N_STATE)
    valve_init(code, vpar, st, x0)
    buf = np.zeros(delay + 1)
    f0 = _char(u0, curv)
    # local slope at u0, so that the loop gain at the start is the process gain
    g0 = (_char(min(u0 + 0.5, 100.0), curv) - _char(max(u0 - 0.5, 0.0), curv)) / (
        min(u0 + 0.5, 100.0) - max(u0 - 0.5, 0.0))
    x1 = 0.0
    x2 = 0.0
    y = 0.0
    u_prev = u0
    e_prev = 0.0
    frozen = 0.0
    for k in range(n):
        pv_true = y + load_out[k]
        meas = pv_true + noise[k]
        if freeze:
            if k == 0:
                frozen = meas
            meas = frozen
        pv[k] = meas
        e = sp[k] - meas
        if p_only:
            u = bias + kc * e
        else:
            u = u_prev + kc * (e - e_prev) + kc * ts / ti * e
        u = min(max(u, 0.0), 100.0)
        u_prev = u
        e_prev = e
        op[k] = u
        S = S0 + (S1 - S0) * k / max(n - 1, 1)
        x = valve_step(code, vpar, S, j_over_s * S, st, u)
        mv[k] = x
        w = (_char(x, curv) - f0) / g0 + load_in[k]
        buf[k % (delay + 1)] = w
        wd = buf[(k + 1) % (delay + 1)] if delay > 0 else w
        x1 = a1 * x1 + (1.0 - a1) * wd
        x2 = a2 * x2 + (1.0 - a2) * x1
        if integrating:
            y += K * ts * x2
        else:
            y = K * x2
    return op, mv, pv


def closed_loop(p: dict, n: int, sp: np.ndarray, load_in: np.ndarray, load_out: np.ndarray,
                noise: np.ndarray) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Run one loop of parameters ``p`` (see :func:`_loop_params`); returns (op, mv, pv - pv0)."""
    return _closed_loop(n, p["ts"], p["p_only"], p["kc"], p["ti"], p["bias"], p["integrating"],
                        p["K"], p["a1"], p["a2"], p["delay"], p["code"], p["vpar"], p["S"],
                        p["S_end"], p["J_over_S"], p["curv"], p["u0"], p["x0"], sp, load_in, load_out,
                        noise, p["freeze"])


# --------------------------------------------------------------------------- archive effects

@njit(cache=True)
def swinging_door(x, E):
    """Indices kept by swinging-door compression (Bristol 1990) with deviation E."""
    n = x.shape[0]
    keep = np.zeros(n, dtype=np.bool_)
    keep[0] = True
    a = 0
    up, lo = np.inf, -np.inf
    for k in range(1, n):
        dt = k - a
        up = min(up, (x[k] + E - x[a]) / dt)
        lo = max(lo, (x[k] - E - x[a]) / dt)
        if lo > up:
            a = k - 1
            keep[a] = True
            up = x[k] + E - x[a]
            lo = x[k] - E - x[a]
    keep[n - 1] = True
    return np.nonzero(keep)[0]


@njit(cache=True)
def deadband(x, E):
    """Indices kept by dead-band (exception) compression: a value is stored when
    it leaves the last stored one by more than E."""
    n = x.shape[0]
    keep = np.zeros(n, dtype=np.bool_)
    keep[0] = True
    last = x[0]
    for k in range(1, n):
        if abs(x[k] - last) > E:
            keep[k] = True
            last = x[k]
    keep[n - 1] = True
    return np.nonzero(keep)[0]


def replay(x: np.ndarray, idx: np.ndarray, how: str) -> np.ndarray:
    """The historian's replay of stored samples: "held" (last stored value) or
    "interpolated" (linear between stored values)."""
    k = np.arange(x.size)
    if how == "held":
        return x[idx][np.searchsorted(idx, k, side="right") - 1]
    return np.interp(k, idx, x[idx])


# --------------------------------------------------------------------------- loop parameters

def _process(d: _Drawer, family_name: str, ts: float) -> dict:
    """Process parameters (seconds) of one family, and the SIMC model (K, tau, theta)."""
    rng = d.rng
    P = d.R["processes"][family_name]
    K = _draw(P["K"], rng)
    if family_name == "integrating":
        tr = _draw(P["tr_samples"], rng) * ts
        theta = _draw(P["theta_samples"], rng) * ts
        lag = _draw(P["lag_samples"], rng) * ts
        Ki = K / tr
        return dict(family=family_name, integrating=True, K=Ki, tau1=lag, tau2=0.0, theta=theta,
                    simc=("int", Ki, 0.0, theta + lag))
    tau1 = _draw(P["tau_samples"], rng) * ts
    theta = _draw(P["theta_over_tau"], rng) * tau1
    tau2 = _draw(P["tau2_over_tau1"], rng) * tau1 if "tau2_over_tau1" in P else 0.0
    # SIMC half rule for the second lag
    return dict(family=family_name, integrating=False, K=K, tau1=tau1, tau2=tau2, theta=theta,
                simc=("lag", K, tau1 + tau2 / 2, theta + tau2 / 2))


def _simc(proc: dict, ratio: float, ts: float) -> tuple[float, float]:
    kind, K, tau, theta = proc["simc"]
    theta = theta + ts / 2          # the zero-order hold adds half a sample
    lam = ratio * theta
    if kind == "int":
        return 1.0 / (K * (lam + theta)), 4.0 * (lam + theta)
    return tau / (K * (lam + theta)), min(tau, 4.0 * (lam + theta))


def _loop_params(d: _Drawer, proc: dict, ts: float, valve: str, S: float, J_over_S: float,
                 *, kc: float, ti: float, p_only: bool = False, bias: float = 50.0,
                 S_end: float | None = None, curv: float = 0.0, u0: float = 50.0,
                 freeze: bool = False) -> dict:
    a1 = math.exp(-ts / proc["tau1"]) if proc["tau1"] > 0 else 0.0
    a2 = math.exp(-ts / proc["tau2"]) if proc["tau2"] > 0 else 0.0
    code = MODEL_CODES[valve]
    vpar = np.zeros(11)
    truth_S, truth_J = (S, J_over_S * S) if valve not in ("linear", "stuck") else (float("nan"),) * 2
    if code == KARNOPP:
        kp = d.R["karnopp"]
        Fc = _draw(kp["Fc"], d.rng)
        vpar = karnopp_params(M=_draw(kp["M"], d.rng), k=_draw(kp["k"], d.rng), A=_draw(kp["A"], d.rng),
                              Fs=Fc * _draw(kp["Fs_over_Fc"], d.rng), Fc=Fc, Fv=_draw(kp["Fv"], d.rng),
                              vs_ratio=_draw(kp["vs_ratio"], d.rng), tau_a=_draw(kp["tau_a"], d.rng),
                              S_nominal=S, ts=ts)
        truth_S, truth_J = measure_band(KARNOPP, vpar)
    # A sticky valve starts S away from the controller's output (a loop not at
    # rest: its integral must push the valve loose); a linear one at it, a stuck
    # one at the balance (else an integrating PV would ramp away).
    x0 = u0
    if valve not in ("linear", "stuck"):
        x0 = min(max(u0 + S * (1 if d.rng.uniform() < 0.5 else -1), 0.0), 100.0)
    return dict(x0=x0, ts=ts, p_only=p_only, kc=kc, ti=ti, bias=bias, integrating=proc["integrating"],
                K=proc["K"], a1=a1, a2=a2, delay=max(int(round(proc["theta"] / ts)) - 1, 0), code=code,
                vpar=vpar, S=S, S_end=S if S_end is None else S_end, J_over_S=J_over_S, curv=curv,
                u0=u0, freeze=freeze, truth_S=truth_S, truth_J=truth_J)


def _record_length(d: _Drawer) -> int:
    """A record length: from ``n_long`` for a share ``long_share`` of loops, else ``n``."""
    if d.rng.uniform() < d("long_share"):
        return int(d("n_long"))
    return int(d("n"))


def _warmup(proc: dict, ts: float, rng) -> int:
    settle = (proc["tau1"] + proc["tau2"] + proc["theta"]) / ts
    if proc["integrating"]:
        settle = 50 + 3 * settle
    return int(min(max(300.0, 8 * settle), 4000)) + int(rng.integers(0, 500))


def _make_loop(name: str, sp, pv, op, mv, ts, with_mv, loop_type) -> Loop:
    return Loop(pv=pv, op=op, sp=sp, mv=mv if with_mv else None, ts=ts, name=name, loop_type=loop_type)


# --------------------------------------------------------------------------- classes

def _simulate(rng, p: dict, n: int, warm: int, *, sp_dev=None, load_in=None, load_out=None,
              noise_sd: float, color: str, pole: float):
    m = n + warm
    z = np.zeros(m)
    sp_full = z.copy() if sp_dev is None else np.r_[np.full(warm, sp_dev[0]), sp_dev]
    li = z if load_in is None else np.r_[np.full(warm, load_in[0]), load_in]
    lo = z if load_out is None else np.r_[np.full(warm, load_out[0]), load_out]
    noise = _noise(m, rng, noise_sd, color, pole)
    op, mv, pv = closed_loop(p, m, sp_full, li, lo, noise)
    return sp_full[warm:], pv[warm:], op[warm:], mv[warm:]


def _common_draws(d: _Drawer, family_name: str):
    ts = d("ts")
    proc = _process(d, family_name, ts)
    return ts, proc


def _noise_draws(d: _Drawer, valve: str):
    sd = d("noise_sd")
    if valve == "choudhury":
        # Choudhury's valve sticks on every reversal of OP: under strong noise it
        # never moves again; its loops get a fraction of the noise.
        sd *= d.R["common"]["choudhury_noise_factor"]
    color = d("noise_color")
    return sd, color, d("ar1_pole")


def generate(cls: str, seed: int) -> Case:
    """Loop ``seed`` of class ``cls`` (the seed must lie in the class's frozen seed range)."""
    R = ranges()
    spec = R["classes"][cls]
    lo, hi = spec["seeds"]
    if not lo <= seed <= hi:
        raise ValueError(f"seed {seed} outside class {cls}'s frozen seed range [{lo}, {hi}]")
    rng = np.random.default_rng(seed)
    d = _Drawer(R, cls, rng)
    return _GENERATORS[spec["kind"]](d, cls, seed)


def _label_draw(d: _Drawer) -> bool:
    """True: sticky."""
    return bool(d.rng.uniform() < d("sticky_share"))


def _sticky_valve(d: _Drawer):
    valve = d("valve")
    S = d("S")
    jos = d("J_over_S")
    return valve, S, jos


def _reversals(mv: np.ndarray) -> int:
    """Direction reversals of the valve's moves (two per limit cycle)."""
    dm = np.diff(mv)
    sg = np.sign(dm[np.abs(dm) > 1e-9])
    return int(np.count_nonzero(np.diff(sg) != 0))


def _gen_standard(d: _Drawer, cls: str, seed: int) -> Case:
    """Classes a, b, c, e, g: one process, one valve, loads and setpoints per spec.

    Where the class sets ``min_cycles`` the record is doubled (up to the cap of
    its length range) until the true valve reverses at least twice that often.
    """
    own = d.own
    rng = d.rng
    sticky = _label_draw(d)
    family_name = d("process")
    ts, proc = _common_draws(d, family_name)
    n = _record_length(d)
    if sticky:
        valve, S, jos = _sticky_valve(d)
    else:
        valve, S, jos = "linear", 0.0, 0.0
    effect = own.get("effect_name", cls)
    ratio = d("lambda_ratio")
    kc, ti = _simc(proc, ratio, ts)
    if d.has("ti_factor"):
        ti *= d("ti_factor")
    if not sticky and d.has("healthy_effect"):
        effect = d("healthy_effect")
        if effect == "aggressive_tuning":
            ratio = d("aggressive_ratio")
            kc, ti = _simc(proc, ratio, ts)
    u0 = d("u0")
    p = _loop_params(d, proc, ts, valve, S, jos, kc=kc, ti=ti, u0=u0)
    warm = _warmup(proc, ts, rng)
    with_steps = bool(rng.uniform() < d("sp_step_share"))
    sp_amp, sp_every = d("sp_amp"), d("sp_every")
    load = d("load") if d.has("load") else "none"
    if not sticky and effect in ("sinusoid_load", "narrowband_load"):
        load = effect
    lp = {}
    if load == "drift":
        lp = dict(amp=d("drift_amp"), kind=d("drift_kind"))
    elif load == "onoff":
        lp = dict(amp=d("onoff_amp"), dur=d("onoff_dur"))
    elif load == "steps":
        lp = dict(amp=d("load_amp"), every=d("load_every"))
    elif load in ("sinusoid_load", "narrowband_load"):
        lp = dict(amp=d("osc_amp"), period=d("osc_period"),
                  rel_bw=d("rel_bw") if load == "narrowband_load" else 0.0)
    noise_sd, color, pole = _noise_draws(d, valve)
    pv0 = d("pv0")
    loop_type = _loop_type(d, proc)
    with_mv = bool(rng.uniform() < d("mv_share"))
    n_cap = max(n, int(own.get("n", d.common["n"])["log"][1]))

    def build(n: int):
        # the signals of a record of n samples: their own generator, so that a
        # longer record of the same loop is drawn the same way
        srng = np.random.default_rng([seed, n])
        sp_dev = _steps(n, srng, sp_amp, sp_every) if with_steps else None
        load_in, size = None, float("nan")
        if load == "drift":
            load_in = _drift(n, srng, lp["amp"], lp["kind"])
            size = float(np.ptp(load_in))
        elif load == "onoff":
            load_in = _onoff(n, srng, lp["amp"], lp["dur"])
            size = float(np.ptp(load_in))
        elif load == "steps":
            load_in = _steps(n, srng, lp["amp"], lp["every"])
        elif load == "sinusoid_load":
            load_in = lp["amp"] * np.sin(2 * np.pi * np.arange(n) / lp["period"] + srng.uniform(0, 2 * np.pi))
            size = lp["amp"]
        elif load == "narrowband_load":
            load_in = _narrowband(n, srng, lp["amp"], lp["period"], lp["rel_bw"])
            size = lp["amp"]
        out = _simulate(srng, p, n, warm, sp_dev=sp_dev, load_in=load_in, noise_sd=noise_sd,
                        color=color, pole=pole)
        return out, size

    (sp, pv, op, mv), size = build(n)
    min_cycles = own.get("min_cycles", 0)
    while sticky and min_cycles and _reversals(mv) < 2 * min_cycles and n < n_cap:
        n = min(2 * n, n_cap)
        (sp, pv, op, mv), size = build(n)
    name = f"{cls}/{seed}"
    loop = _make_loop(name, sp + pv0, pv + pv0, op, mv, ts, with_mv, loop_type)
    truth = dict(label="sticky" if sticky else "healthy", S=p["truth_S"], J=p["truth_J"], valve=valve,
                 process=family_name, effect=effect, size=size, n=n, ts=ts, kc=kc, ti=ti,
                 lambda_ratio=ratio, noise_sd=noise_sd, noise_color=color, with_mv=with_mv,
                 loop_type=loop_type, sp_steps=with_steps, load=load,
                 valve_reversals=_reversals(mv))
    return Case(name, cls, seed, loop, truth, mv_true=mv)


def _loop_type(d: _Drawer, proc: dict) -> str:
    if d.has("loop_type"):
        return d("loop_type")
    if proc["integrating"]:
        return "level" if d.rng.uniform() < d("level_tag_share") else "other"
    return "other"


def _gen_level_p(d: _Drawer, cls: str, seed: int) -> Case:
    """Class d: proportional-only and averaging level control, linear valve (healthy)."""
    rng = d.rng
    ts, proc = _common_draws(d, "integrating")
    n = _record_length(d)
    mode = d("mode")
    kind, Ki, _, theta = proc["simc"]
    if mode == "proportional":
        # P-only: the level moves by 100 / Kc % over the full OP range
        band = d("p_band")
        kc, ti, p_only = 100.0 / band, 1.0, True
    else:
        kc, ti = _simc(proc, d("averaging_ratio"), ts)
        p_only = False
    u0 = d("u0")
    p = _loop_params(d, proc, ts, "linear", 0.0, 0.0, kc=kc, ti=ti, p_only=p_only, bias=u0, u0=u0)
    warm = _warmup(proc, ts, rng)
    load = d("load")
    if load == "steps":
        load_in = _steps(n, rng, d("load_amp"), d("load_every"))
    elif load == "drift":
        load_in = _drift(n, rng, d("load_amp"), "walk")
    else:
        load_in = _narrowband(n, rng, d("load_amp"), d("osc_period"), 1.0)
    noise_sd, color, pole = _noise_draws(d, "linear")
    sp_dev = _steps(n, rng, d("sp_amp"), d("sp_every")) if rng.uniform() < d("sp_step_share") else None
    sp, pv, op, mv = _simulate(rng, p, n, warm, sp_dev=sp_dev, load_in=load_in, noise_sd=noise_sd,
                               color=color, pole=pole)
    pv0 = d("pv0")
    loop_type = _loop_type(d, proc)
    with_mv = bool(rng.uniform() < d("mv_share"))
    name = f"{cls}/{seed}"
    loop = _make_loop(name, sp + pv0, pv + pv0, op, mv, ts, with_mv, loop_type)
    truth = dict(label="healthy", S=float("nan"), J=float("nan"), valve="linear", process="integrating",
                 effect=mode, size=float("nan"), n=n, ts=ts, kc=kc, ti=ti, noise_sd=noise_sd,
                 with_mv=with_mv, loop_type=loop_type, load=load)
    return Case(name, cls, seed, loop, truth, mv_true=mv)


def _gen_stuck(d: _Drawer, cls: str, seed: int) -> Case:
    """Class f: a valve stuck for good or a dead (frozen) transmitter; setpoint
    steps make OP travel while PV does not move."""
    rng = d.rng
    family_name = d("process")
    ts, proc = _common_draws(d, family_name)
    n = _record_length(d)
    mode = d("mode")
    kc, ti = _simc(proc, d("lambda_ratio"), ts)
    u0 = d("u0")
    valve = "stuck" if mode == "stuck_valve" else "linear"
    p = _loop_params(d, proc, ts, valve, 0.0, 0.0, kc=kc, ti=ti, u0=u0, freeze=mode == "dead_transmitter")
    warm = _warmup(proc, ts, rng)
    sp_dev = _steps(n, rng, d("sp_amp"), d("sp_every"))
    noise_sd, color, pole = _noise_draws(d, valve)
    if mode == "dead_transmitter" and rng.uniform() < d("dead_noise_share"):
        # a frozen reading with a little electrical noise on it
        extra = _noise(n, rng, noise_sd * d("dead_noise_factor"), "white", 0.0)
    else:
        extra = np.zeros(n)
    sp, pv, op, mv = _simulate(rng, p, n, warm, sp_dev=sp_dev, noise_sd=noise_sd, color=color, pole=pole)
    pv = pv + extra
    pv0 = d("pv0")
    name = f"{cls}/{seed}"
    loop = _make_loop(name, sp + pv0, pv + pv0, op, mv, ts, False, _loop_type(d, proc))
    truth = dict(label="stuck_valve_or_dead_instrument", S=float("nan"), J=float("nan"), valve=valve,
                 process=family_name, effect=mode, size=float("nan"), n=n, ts=ts, with_mv=False,
                 noise_sd=noise_sd)
    return Case(name, cls, seed, loop, truth, mv_true=mv)


def _loop_period_amp(err: np.ndarray) -> tuple[float, float]:
    """The loop's own period (mean crossings of the smoothed control error) and
    amplitude (sqrt(2) times its standard deviation)."""
    x = err - err.mean()
    xs = np.convolve(x, np.ones(5) / 5, mode="same")
    c = np.count_nonzero(np.diff(np.signbit(xs)))
    period = 2.0 * x.size / max(c, 1)
    return period, math.sqrt(2) * float(np.std(x))


def _gen_model_check(d: _Drawer, cls: str, seed: int) -> Case:
    """Class h: one hidden effect (issue 16 deliverable 1) on a sticky valve, or none (control)."""
    rng = d.rng
    own = d.own
    cause = d("cause")
    C = own["causes"][cause]

    def g(key: str):
        return _draw(C[key], rng) if key in C else d(key)

    family_name = "integrating" if cause == "integrating_process" else g("process")
    ts = g("ts")
    proc = _process(d, family_name, ts)
    n = int(g("n"))
    valve = g("valve")
    S = g("S")
    jos = g("J_over_S") if cause == "slip_jump" else 0.0
    S_end = None
    size = float("nan")
    if cause == "stiction_drift":
        size = g("drift")
        S_end = S * (1 + size) if rng.uniform() < 0.5 else S / (1 + size)
    curv = 0.0
    if cause == "valve_nonlinearity":
        size = g("curvature")
        curv = size * (1 if rng.uniform() < 0.5 else -1)
    if cause == "slip_jump":
        size = jos
    kc, ti = _simc(proc, g("lambda_ratio"), ts)
    u0 = g("u0")
    p = _loop_params(d, proc, ts, valve, S, jos, kc=kc, ti=ti, u0=u0, S_end=S_end, curv=curv)
    warm = _warmup(proc, ts, rng)
    sp_dev = None
    if rng.uniform() < g("sp_step_share"):
        sp_dev = _steps(n, rng, g("sp_amp") * abs(proc["simc"][1]) if not proc["integrating"] else g("sp_amp"),
                        g("sp_every"))
    noise_sd, color, pole = g("noise_sd"), g("noise_color"), d("ar1_pole")
    if valve == "choudhury":
        noise_sd *= d.R["common"]["choudhury_noise_factor"]
    state = rng.bit_generator.state
    sp, pv, op, mv = _simulate(rng, p, n, warm, sp_dev=sp_dev, noise_sd=noise_sd, color=color, pole=pole)
    extra: dict = {}
    if cause == "external_disturbance":
        period_lc, amp_lc = _loop_period_amp(sp - pv)
        size = g("amp_ratio")
        while True:
            pr = g("period_ratio")
            lo_ex, hi_ex = C["period_ratio_excluded"]
            if not lo_ex <= pr <= hi_ex:
                break
        period = min(max(pr * period_lc, 8.0), n / 4)
        shape = g("shape")
        amp = size * amp_lc
        m = n
        if shape == "sinusoid":
            lo = amp * np.sin(2 * np.pi * np.arange(m) / period + rng.uniform(0, 2 * np.pi))
        else:
            lo = _narrowband(m, rng, amp, period, g("rel_bw"))
        after = rng.bit_generator.state
        rng.bit_generator.state = state   # the same noise as the loop without the load
        sp, pv, op, mv = _simulate(rng, p, n, warm, sp_dev=sp_dev, load_out=lo, noise_sd=noise_sd,
                                   color=color, pole=pole)
        rng.bit_generator.state = after
        extra = dict(load_period=period, loop_period=period_lc, shape=shape, amp=amp)
    if cause == "quantization":
        size = g("q_over_sd")
        q = size * float(np.std(pv))
        pv = q * np.round(pv / q)
        extra = dict(q=q)
    if cause == "historian_compression":
        size = g("E_over_range")
        method, how = g("method"), g("replay")
        E = size * float(np.ptp(pv))
        idx = swinging_door(pv, E) if method == "swinging_door" else deadband(pv, E)
        pv = replay(pv, idx, how)
        extra = dict(method=method, replay=how, E=E, kept=int(idx.size))
    pv0 = g("pv0")
    name = f"{cls}/{seed}"
    loop = _make_loop(name, sp + pv0, pv + pv0, op, mv, ts, False, "other")
    quant_ok = cause not in ("stiction_drift",)
    truth = dict(label="sticky", S=p["truth_S"] if quant_ok else float("nan"),
                 J=p["truth_J"] if quant_ok else float("nan"), valve=valve, process=family_name,
                 effect=cause, size=size, n=n, ts=ts, kc=kc, ti=ti, noise_sd=noise_sd,
                 with_mv=False, loop_type="other", sp_steps=sp_dev is not None, S_start=S,
                 S_end=p["S_end"], **extra)
    return Case(name, cls, seed, loop, truth, mv_true=mv)


_GENERATORS = {"standard": _gen_standard, "level_p": _gen_level_p, "stuck": _gen_stuck,
               "model_check": _gen_model_check}


def class_names() -> list[str]:
    """The classes of the frozen family, in file order."""
    return list(ranges()["classes"])


def family(classes: list[str] | None = None, per_class: int | None = None,
           seed_offset: int = 0) -> list[Case]:
    """The family: ``per_class`` loops of each class (default: the class's
    ``default_count`` in ranges.json) on seeds ``seeds[0] + seed_offset + i``."""
    R = ranges()
    out = []
    for cls in classes or list(R["classes"]):
        spec = R["classes"][cls]
        count = per_class if per_class is not None else spec["default_count"]
        for i in range(count):
            out.append(generate(cls, spec["seeds"][0] + seed_offset + i))
    return out
