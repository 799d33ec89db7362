"""Tests of engine.quantify.reversal_travel: S without MV on a lagging loop.

A sticky valve (Choudhury model, band S, slip J) in a PI loop on a
first-order-plus-dead-time process whose lag is long against the dead time:
the valve sticks at OP's reversal and slips after OP has travelled S; PV turns
after the slip. The fundamental's chord at mean PV (the ellipse, thesis eq.
4.11) reads such a loop far short of S; the OP travel from OP's turn to PV's
must read S (high by the OP travel over the dead time). No MV is used.
"""

from __future__ import annotations

import numpy as np
import pytest

from engine.diagnose import DiagnoseConfig, diagnose
from engine.errors import InputError
from engine.oscillation import detect_oscillation
from engine.quantify import quantify, reversal_travel
from engine.simulate import PI, fopdt, simulate_loop
from engine.types import Loop
from engine.valves import Choudhury


def lagging_loop(tau: float, theta: float, S: float, J: float, seed: int = 1, n: int = 5000,
                 noise_sd: float = 0.01) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """(op, pv, sp) of a SIMC-tuned PI loop (Skogestad 2003, tau_c = theta) on
    K = 1, tau, theta with a sticky valve, after 1000 samples of start-up."""
    kc = tau / (2.0 * theta)
    ti = min(tau, 8.0 * theta)
    sim = simulate_loop(fopdt(1.0, tau, theta), PI(kc, ti, 1.0), Choudhury(S, J), n,
                        noise_var=noise_sd**2, rng=seed)
    s = slice(1000, None)
    return sim.op[s], sim.pv[s], sim.sp[s]


CASES = [(20.0, 3.0, 6.0, 3.0), (20.0, 3.0, 4.0, 1.0), (60.0, 5.0, 6.0, 3.0), (60.0, 5.0, 4.0, 1.0),
         (10.0, 2.0, 6.0, 3.0), (10.0, 2.0, 4.0, 1.0)]


@pytest.mark.parametrize("tau,theta,S,J", CASES)
def test_travel_reads_the_band_where_the_ellipse_reads_it_short(tau, theta, S, J):
    op, pv, sp = lagging_loop(tau, theta, S, J)
    osc = detect_oscillation(sp - pv)
    assert osc.detected
    travel = reversal_travel(op, pv, osc.period_samples)
    # S, and high by the OP travel over the dead time (PV turns after it)
    assert 0.95 * S <= travel <= 1.2 * S
    # the cause of the ellipse's low bias: PV's lag moves its mean crossing
    ellipse = quantify(op, pv, 1.0, osc.period_samples).S
    assert ellipse < 0.7 * S


def test_travel_scales_with_op_and_ignores_pv_units():
    op, pv, sp = lagging_loop(20.0, 3.0, 6.0, 3.0)
    T = detect_oscillation(sp - pv).period_samples
    base = reversal_travel(op, pv, T)
    assert reversal_travel(2.0 * op, pv, T) == pytest.approx(2.0 * base, rel=1e-9)
    assert reversal_travel(op, 50.0 + 7.0 * pv, T) == pytest.approx(base, rel=1e-9)


def test_too_few_half_cycles_read_nothing_and_bad_periods_are_rejected():
    op, pv, sp = lagging_loop(20.0, 3.0, 6.0, 3.0)
    T = detect_oscillation(sp - pv).period_samples
    assert np.isnan(reversal_travel(op[: int(1.5 * T)], pv[: int(1.5 * T)], T))
    with pytest.raises(InputError, match="period_samples"):
        reversal_travel(op, pv, float("nan"))
    with pytest.raises(InputError, match="same length"):
        reversal_travel(op, pv[:-1], T)


@pytest.mark.parametrize("tau,theta,S,J", [CASES[0], CASES[2]])
def test_report_S_without_mv_on_a_lagging_loop(tau, theta, S, J):
    op, pv, sp = lagging_loop(tau, theta, S, J, n=6000)
    d = diagnose(Loop(pv=pv, op=op, sp=sp, ts=1.0, name="lagging"), DiagnoseConfig(compensation=False))
    assert d.S_source in ("identification", "pv_reversals")
    assert d.S == pytest.approx(S, rel=0.15)
