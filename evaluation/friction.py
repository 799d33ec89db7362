"""Valve friction models of the test family, written apart from engine.valves.

All models map the controller output ``u`` (OP, % of span) to the valve
position ``x`` (MV, % of span), one sample at a time, with their state in a
small float array so that the closed loop (evaluation.family) can run them in
one compiled kernel. The data-driven models use the band S and the slip jump J
in % of span:

* Kano et al. (2004), "Modelling of control valves with stiction" (Kano, Maruta,
  Kugemoto, Shimizu): a stopped valve resumes in its last direction once OP has
  moved J past the stop, and reverses once OP has moved S the other way; while
  moving, x = u - d (S - J) / 2.
* Choudhury, Thornhill and Shah (2005), "Modelling valve stiction": the valve
  sticks whenever OP's velocity changes sign or halts and slips once OP has left
  the stick point by more than S, whatever the direction.
* He, Wang, Pottmann and Qin (2007), "A curve fitting method for detecting valve
  stiction in oscillating control loops": a static friction fs and a dynamic
  friction fd act on the accumulated force u_r + du; it slips when |u_r + du| >
  fs, moving by u_r + du - sign(.) fd and keeping the residual sign(.) fd. With
  fs = (S + J) / 2 and fd = (S - J) / 2 the band is S and the jump J; under a
  ramp of OP it sticks and slips again every J of travel (J > S, fd < 0: the
  valve overshoots, as Kano's does).
* A physical valve: Newton's law for the stem, M dv/dt = A P - k x - F_f (thesis
  eq. 3.1), with Karnopp's (1985) friction: within the zero-velocity band |v| <=
  dv the stem sticks while the net force |A P - k x| <= Fs, else friction is the
  Stribeck curve F_f = (Fc + (Fs - Fc) exp(-(v / vs)^2)) sgn(v) + Fv v
  (Armstrong-Helouvry 1994); the actuator pressure follows the command as a first
  order lag P' = (P_cmd - P) / tau_a. Masses, spring, diaphragm and friction
  forces lie around thesis Table 3.1; the stem span sets the band in % of span.
"""

from __future__ import annotations

import math

import numpy as np
from numba import njit

__all__ = ["LINEAR", "KANO", "CHOUDHURY", "HE", "KARNOPP", "STUCK", "MODEL_CODES", "N_STATE",
           "valve_init", "valve_step", "karnopp_params", "run_valve", "measure_band"]

LINEAR, KANO, CHOUDHURY, HE, KARNOPP, STUCK = 0, 1, 2, 3, 4, 5
MODEL_CODES = {"linear": LINEAR, "kano": KANO, "choudhury": CHOUDHURY, "he": HE,
               "karnopp": KARNOPP, "stuck": STUCK}
N_STATE = 6

# Karnopp parameter vector layout
_M, _K, _A, _FS, _FC, _FV, _VS, _TAU, _SPAN, _DV, _TS = range(11)


def karnopp_params(*, M: float, k: float, A: float, Fs: float, Fc: float, Fv: float,
                   vs_ratio: float, tau_a: float, S_nominal: float, ts: float) -> np.ndarray:
    """Parameter vector of the physical valve.

    The stem span is chosen so that the quasi-static band (Fs + Fc) / k (the
    force change on a reversal, over the spring) is ``S_nominal`` % of span.
    The Stribeck velocity is ``vs_ratio`` times the slip's velocity scale
    (Fs - Fc) / Fv: small, so that friction drops from Fs towards Fc as soon as
    the stem moves (the classical model of thesis eq. 3.2 in the limit). At
    breakaway the stem enters the sliding regime at |v| = vs; it sticks again
    once |v| <= dv = vs / 10 (Karnopp's zero-velocity band) with |A P - k x| <= Fs.
    """
    span = (Fs + Fc) / (k * S_nominal / 100.0)
    vs = vs_ratio * (Fs - Fc) / Fv
    dv = vs / 10.0
    return np.array([M, k, A, Fs, Fc, Fv, vs, tau_a, span, dv, ts], dtype=float)


@njit(cache=True)
def valve_init(code, p, st, u0):
    """Valve at rest at position u0 (% of span)."""
    for i in range(st.shape[0]):
        st[i] = 0.0
    st[0] = u0
    st[3] = u0
    st[4] = u0
    if code == KARNOPP:
        span, k, A = p[_SPAN], p[_K], p[_A]
        st[0] = u0 / 100.0 * span        # stem position, m
        st[1] = 0.0                       # velocity, m/s
        st[2] = k * st[0] / A             # pressure at equilibrium, Pa
        st[5] = 1.0                       # stuck


@njit(cache=True)
def _karnopp_step(p, st, u):
    M, k, A, Fs, Fc, Fv = p[_M], p[_K], p[_A], p[_FS], p[_FC], p[_FV]
    vs, ta, span, dv, T = p[_VS], p[_TAU], p[_SPAN], p[_DV], p[_TS]
    Pc = k * span / A * u / 100.0          # commanded pressure (OP over the spring's full travel)
    x, v, P, stuck = st[0], st[1], st[2], st[5]
    h = 0.2 * min(M / max(Fv, 1e-9), math.sqrt(M / k))  # inside the explicit spring's stability
    t = 0.0
    it = 0
    while t < T and it < 2_000_000:
        it += 1
        if stuck > 0.5:
            # Stuck: the pressure relaxes exponentially, so the net force is monotone
            # in time and the breakaway instant is solved for directly.
            P_end = Pc + (P - Pc) * math.exp(-(T - t) / ta)
            F_end = A * P_end - k * x
            if abs(F_end) <= Fs:
                P = P_end
                break
            sgn = 1.0 if F_end > 0 else -1.0
            P_star = (sgn * Fs + k * x) / A
            if abs(A * P - k * x) > Fs or abs(P - Pc) < 1e-12:
                dt = 0.0
            else:
                r = (P_star - Pc) / (P - Pc)
                dt = -ta * math.log(min(max(r, 1e-300), 1.0))
            P = P_star if dt > 0.0 else P
            t += dt
            stuck = 0.0
            v = sgn * vs                  # breakaway into the sliding regime
            continue
        step = min(h, T - t)
        P = Pc + (P - Pc) * math.exp(-step / ta)
        F = A * P - k * x
        if abs(v) <= dv:
            if abs(F) <= Fs:
                stuck = 1.0
                v = 0.0
                continue
            v = vs if F > 0 else -vs       # pushed past Fs: breaks away again
        sg = 1.0 if v > 0 else -1.0
        f_coul = (Fc + (Fs - Fc) * math.exp(-(v / vs) ** 2)) * sg
        # semi-implicit in the viscous term
        v_new = (v + step * (F - f_coul) / M) / (1.0 + step * Fv / M)
        if v_new * v < 0.0:
            v_new = 0.0                   # velocity crossed zero: test for sticking next
        v = v_new
        x += v * step
        if x < 0.0:
            x, v = 0.0, 0.0
        elif x > span:
            x, v = span, 0.0
        t += step
    st[0], st[1], st[2], st[5] = x, v, P, stuck
    return 100.0 * x / span


@njit(cache=True)
def valve_step(code, p, S, J, st, u):
    """One sample: OP ``u`` -> valve position (% of span); S, J in % (data-driven models)."""
    if code == LINEAR:
        return u
    if code == STUCK:
        return st[0]
    if code == KARNOPP:
        return _karnopp_step(p, st, u)
    x = st[0]
    u_prev = st[4]
    du = u - u_prev
    if code == KANO:
        moving, dm, us = st[1], st[2], st[3]
        if moving > 0.5:
            if du * dm > 0.0:
                x = u - dm * (S - J) / 2.0
            else:
                moving = 0.0
                us = u_prev
        if moving < 0.5:
            dev = u - us
            slip = False
            if dm == 0.0:
                if abs(dev) > S:
                    dm = 1.0 if dev > 0 else -1.0
                    slip = True
            elif dev * dm < 0.0 and abs(dev) > S:
                dm = -dm
                slip = True
            elif dev * dm > 0.0 and abs(dev) > J:
                slip = True
            if slip:
                moving = 1.0
                x = u - dm * (S - J) / 2.0
        st[1], st[2], st[3] = moving, dm, us
    elif code == CHOUDHURY:
        moving, dm, us = st[1], st[2], st[3]
        if moving > 0.5 and du * dm <= 0.0:
            moving = 0.0                   # velocity changed sign or halted: stick
            us = u_prev
        if moving < 0.5:
            dev = u - us
            if abs(dev) > S:
                moving = 1.0
                dm = 1.0 if dev > 0 else -1.0
                x = u - dm * (S - J) / 2.0
        else:
            x = u - dm * (S - J) / 2.0
        st[1], st[2], st[3] = moving, dm, us
    elif code == HE:
        fs, fd = (S + J) / 2.0, (S - J) / 2.0
        ucum = st[1] + du
        if abs(ucum) > fs:
            sg = 1.0 if ucum > 0 else -1.0
            x = x + ucum - sg * fd
            st[1] = sg * fd
        else:
            st[1] = ucum
    st[0] = x
    st[4] = u
    return x


@njit(cache=True)
def run_valve(code, p, S, J, u):
    """Open-loop response of a valve (at rest at u[0]) to an OP sequence."""
    st = np.zeros(N_STATE)
    valve_init(code, p, st, u[0])
    x = np.empty(u.shape[0])
    for i in range(u.shape[0]):
        x[i] = valve_step(code, p, S, J, st, u[i])
    return x


def measure_band(code: int, p: np.ndarray, S: float = 0.0, J: float = 0.0,
                 amplitude: float = 25.0, steps: int = 4000) -> tuple[float, float]:
    """Apparent (S, J) of a valve from an open-loop triangle of OP (thesis 3.4 definitions).

    S is the OP travel after the reversal at the top before the valve moves; J
    the valve's first jump after it breaks away (minus the ramp's own travel).
    Used as the truth of the physical valve, whose S and J are not parameters.
    """
    up = np.linspace(50.0 - amplitude, 50.0 + amplitude, steps)
    u = np.concatenate([np.full(50, up[0]), up, up[::-1], up])
    x = run_valve(code, p, S, J, u)
    rate = up[1] - up[0]
    k0 = 50 + steps                      # first sample of the down ramp
    seg = x[k0:k0 + steps]
    # the first move down (an actuator lag lets the stem creep on a little first)
    moved = np.nonzero(seg < np.max(seg[:5]) - 1e-9)[0]
    if moved.size == 0:
        return float("nan"), float("nan")
    i = int(moved[0])
    S_app = float(u[k0 - 1] - u[k0 + i])
    J_app = float(abs(seg[i] - seg[max(i - 1, 0)]) - rate)
    return S_app, max(J_app, 0.0)
