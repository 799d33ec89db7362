"""Tests of engine.identify: the Hammerstein identification finds S, J and the process.

Loops from the closed-loop generator of test_model_check (PI + process in
plain Python, independent of the code under test, with the project's one
Choudhury valve, engine.valves).
The slip jump J is what the ellipse fit cannot see (thesis 4.5.2); here it
must come back within 40 % of the truth for J >= 1.
"""

from __future__ import annotations

import numpy as np
import pytest

from engine.errors import InputError, InsufficientData
from engine.identify import HammersteinFit, identify_hammerstein
from engine.valves import Choudhury
from tests.engine.test_model_check import closed_loop, setpoint_steps

N = 4000

CASES = [
    # process, tuning, S, J, setpoint range, setpoint period, seed
    ("thesis", 0, 5.0, 1.0, (-2.0, 2.0), 200, 2),
    ("fopdt", 0, 5.0, 1.0, (-2.0, 2.0), 200, 2),
    ("fopdt", 1, 6.0, 4.0, (0.0, 0.5), 1000, 2),
    ("fopdt", 1, 3.0, 3.0, (0.0, 0.5), 1000, 2),
    ("fopdt_slow", 0, 4.0, 2.0, (0.0, 0.5), 1000, 2),
    ("fopdt_slow", 0, 5.0, 1.0, (-2.0, 2.0), 200, 2),
]


@pytest.mark.parametrize("case", CASES, ids=[f"{c[0]}-S{c[2]}-J{c[3]}" for c in CASES])
def test_slip_jump_within_40_percent(case):
    process, tuning, S, J, spr, every, seed = case
    sp = setpoint_steps(N, spr[0], spr[1], every, seed)
    op, pv, _ = closed_loop(N, process=process, tuning=tuning, S=S, J=J, sp=sp, seed=seed)
    # the prior band as an ellipse fit would give it: a few per cent high
    fit = identify_hammerstein(op, pv, 1.0, S0=1.05 * S)
    assert abs(fit.J - J) <= 0.4 * J, (fit.S, fit.J)
    assert abs(fit.S - S) <= 0.25 * S
    assert fit.K > 0


def test_open_loop_case_recovers_valve_and_process():
    # exact small case: a slow sinusoid through a known valve and FOPDT
    rng = np.random.default_rng(0)
    n = 3000
    op = 50 + 6 * np.sin(2 * np.pi * np.arange(n) / 150) + 2 * np.sin(2 * np.pi * np.arange(n) / 41)
    S, J, K, a, d = 3.0, 1.5, 2.0, 0.8, 3
    # the project's one Choudhury valve (engine.valves, thesis 3.4.2)
    mv = Choudhury(S, J).response(op)
    pv = np.zeros(n)
    for t in range(1, n):
        pv[t] = a * pv[t - 1] + K * (1 - a) * (mv[t - d] - 50 if t >= d else 0.0)
    fit = identify_hammerstein(op, pv + 0.01 * rng.standard_normal(n), 1.0, S0=3.3)
    assert isinstance(fit, HammersteinFit)
    # a smooth OP leaves the split of S - J into band and jump poorly
    # conditioned; the process must be right
    assert fit.S == pytest.approx(S, rel=0.2)
    assert fit.J == pytest.approx(J, rel=0.4)
    assert fit.K == pytest.approx(K, rel=0.1)
    assert fit.tau == pytest.approx(-1.0 / np.log(a), rel=0.25)
    assert fit.nrmse < 0.1
    assert fit.cost.shape == (fit.S_grid.size, fit.J_grid.size)
    assert fit.pv_sim.shape == (n,)


def test_process_is_a_discrete_process():
    simulate = pytest.importorskip("engine.simulate")
    sp = setpoint_steps(N, -2, 2, 200, 1)
    op, pv, _ = closed_loop(N, process="fopdt", S=4.0, J=1.0, sp=sp, seed=1)
    fit = identify_hammerstein(op, pv, 1.0, S0=4.0)
    proc = simulate.DiscreteProcess(*fit.process)
    assert proc.gain == pytest.approx(fit.K, rel=1e-6)


def test_long_record_is_decimated():
    n = 20000
    sp = setpoint_steps(n, -2, 2, 1000, 3)
    op, pv, _ = closed_loop(n, process="fopdt_slow", S=4.0, J=2.0, sp=sp, seed=3)
    fit = identify_hammerstein(op, pv, 0.2, S0=4.0)
    assert fit.decimation > 1
    assert np.isfinite(fit.S) and np.isfinite(fit.J)


def test_invalid_input_names_the_problem():
    op = np.linspace(40, 60, 500)
    with pytest.raises(InputError, match="equal length"):
        identify_hammerstein(op, op[:-1], 1.0)
    with pytest.raises(InputError, match="ts must be"):
        identify_hammerstein(op, op, 0.0)
    with pytest.raises(InsufficientData, match="samples"):
        identify_hammerstein(op[:100], op[:100], 1.0)
    with pytest.raises(InputError, match="S0"):
        identify_hammerstein(op, op, 1.0, S0=-1.0)
    with pytest.raises(InputError, match="op is constant"):
        identify_hammerstein(np.full(500, 3.0), op, 1.0)


SIM_CASES = [
    # engine.simulate loops: process, PI (Kc, Ti), S, J
    ("thesis", (0.15, 1.0), 6.0, 4.0),
    ("thesis", (0.15, 1.0), 5.0, 1.0),
    ("fopdt", (0.4, 10.0), 4.0, 1.0),
    ("fopdt_slow", (0.5, 20.0), 6.0, 4.0),
    ("fopdt2", (0.3, 15.0), 3.0, 3.0),
]


@pytest.mark.parametrize("case", SIM_CASES, ids=[f"{c[0]}-S{c[2]}-J{c[3]}" for c in SIM_CASES])
def test_slip_jump_within_40_percent_on_engine_simulated_loops(case):
    simulate = pytest.importorskip("engine.simulate")
    name, (Kc, Ti), S, J = case
    process = {
        "thesis": simulate.thesis_process(),
        "fopdt": simulate.fopdt(1.5, 8.0, 3.0),
        "fopdt_slow": simulate.fopdt(0.8, 20.0, 5.0),
        "fopdt2": simulate.fopdt(2.0, 15.0, 4.0),
    }[name]
    sim = simulate.simulate_loop(process, simulate.PI(Kc, Ti, 1.0), Choudhury(S, J), N,
                                 sp=setpoint_steps(N, -2.0, 2.0, 200, 2), noise_var=1e-3, rng=1)
    fit = identify_hammerstein(sim.op, sim.pv, 1.0, S0=1.05 * S)
    assert abs(fit.J - J) <= 0.4 * J, (fit.S, fit.J)
    assert abs(fit.S - S) <= 0.25 * S
    assert fit.K == pytest.approx(process.gain, rel=0.25)


@pytest.mark.parametrize("seed", [0, 1])
def test_noisy_closed_loop_gives_a_process_not_a_differentiator(seed):
    # a heavily noisy FOPDT loop with a Kano valve: unconstrained two-tap
    # numerators fit it with a near-cancelling differentiator (gain ~ 0)
    simulate = pytest.importorskip("engine.simulate")
    from engine.valves import Kano

    sim = simulate.simulate_loop(simulate.fopdt(1.5, 20.0, 4.0), simulate.PI(0.3, 20.0, 1.0),
                                 Kano(6.0, 3.0), N, noise_var=0.05, rng=seed)
    fit = identify_hammerstein(sim.op, sim.pv, 1.0, S0=6.0)
    b = np.asarray(fit.num)
    assert np.all(b >= 0) or np.all(b <= 0), fit.num
    assert fit.K == pytest.approx(1.5, rel=0.6)
    assert abs(fit.K) >= 0.5 * np.abs(b).sum() / (1 - abs(fit.den[1]))


CONST_SP_CASES = [
    # engine.simulate loops at a constant setpoint: the limit cycle is all the
    # record has (no setpoint step moves the valve through its band)
    ("thesis", (0.15, 1.0), "choudhury", 7.0, 4.0),
    ("thesis", (0.15, 1.0), "kano", 6.0, 3.0),
    ("fopdt", (0.4, 12.0), "choudhury", 6.0, 3.0),
    ("fopdt", (0.4, 12.0), "kano", 8.0, 5.0),
    ("second_order", (0.5, 8.0), "choudhury", 5.0, 2.5),
    ("second_order", (0.5, 8.0), "kano", 7.0, 7.0),
]


@pytest.mark.parametrize("case", CONST_SP_CASES, ids=[f"{c[0]}-{c[2]}-S{c[3]}-J{c[4]}" for c in CONST_SP_CASES])
def test_slip_jump_within_40_percent_on_constant_setpoint_limit_cycles(case):
    simulate = pytest.importorskip("engine.simulate")
    from engine.valves import model_from_name

    name, (Kc, Ti), valve, S, J = case
    process = {
        "thesis": simulate.thesis_process(),
        "fopdt": simulate.fopdt(1.2, 12.0, 3.0),
        "second_order": simulate.DiscreteProcess((0.03, 0.02), (1.0, -1.5, 0.56), 1, 1.0),
    }[name]
    sim = simulate.simulate_loop(process, simulate.PI(Kc, Ti, 1.0), model_from_name(valve, S, J), N,
                                 sp=1.0, noise_var=1e-3, rng=7)
    assert np.std(sim.op) > 0.5 * S / 2  # the loop limit-cycles through the band
    fit = identify_hammerstein(sim.op, sim.pv, 1.0, S0=1.05 * S)
    assert abs(fit.J - J) <= 0.4 * J, (fit.S, fit.J)
    assert abs(fit.S - S) <= 0.25 * S


SHORT_PRIOR_CASES = [
    # process, PI (Kc, Ti), valve, S, J: lag-dominant loops, where PV keeps
    # moving while the valve sticks and an ellipse reads the band a third short
    # (an integrating loop, which the FOPDT linear part only approximates,
    # still reads ~20 % short: not asserted)
    ("lag_dominant", (1.0, 60.0), "kano", 6.0, 4.0),
    ("lag_dominant", (1.0, 60.0), "choudhury", 5.0, 3.0),
]


@pytest.mark.parametrize("case", SHORT_PRIOR_CASES,
                         ids=[f"{c[0]}-{c[2]}-S{c[3]}-J{c[4]}" for c in SHORT_PRIOR_CASES])
def test_band_found_beyond_a_short_prior(case):
    simulate = pytest.importorskip("engine.simulate")
    from engine.valves import model_from_name

    name, (Kc, Ti), valve, S, J = case
    process = {"lag_dominant": simulate.fopdt(1.0, 120.0, 8.0)}[name]
    sim = simulate.simulate_loop(process, simulate.PI(Kc, Ti, 1.0), model_from_name(valve, S, J), N,
                                 sp=1.0, noise_var=1e-4, rng=11)
    assert np.std(sim.op) > 0.25 * S  # the loop limit-cycles through the band
    fit = identify_hammerstein(sim.op, sim.pv, 1.0, S0=0.35 * S)
    assert abs(fit.S - S) <= 0.15 * S, (fit.S, fit.J)
