"""Closed-loop simulator (issue 2 item 4): process, PI, valve, noise, loads, limit cycles."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.errors import InputError
from engine.simulate import (
    PI,
    DiscreteProcess,
    FilteredNoise,
    Sinusoid,
    Step,
    fopdt,
    integrating,
    setpoint_sequence,
    simulate_batch,
    simulate_loop,
    thesis_process,
)
from engine.types import Loop
from engine.valves import Choudhury, Kano, Linear

THESIS_PI = PI(0.15, 1.0, 1.0)  # thesis section 4.3

# thesis Tables 4.1/4.2: the stiction cases of the thesis loop (S, J in % of span)
THESIS_CASES = [(1, 0), (1, 1), (4, 2), (6, 4), (8, 8), (8, 10), (10, 2), (10, 5), (10, 8), (12, 4)]


def _cycle(x: np.ndarray) -> tuple[float, float, int]:
    """Period (samples) at the spectral peak, amplitude sqrt(2) std, mean crossings."""
    x = x - x.mean()
    neg = np.signbit(x)
    zc = np.flatnonzero(neg[1:] != neg[:-1])
    power = np.abs(np.fft.rfft(x * np.hanning(x.size))) ** 2
    f = np.fft.rfftfreq(x.size)
    i = int(np.argmax(power[1:])) + 1
    # parabolic interpolation of the peak for a sub-bin period
    if 1 <= i < power.size - 1:
        a, b, c = np.log(power[i - 1 : i + 2] + 1e-300)
        shift = 0.5 * (a - c) / (a - 2 * b + c) if (a - 2 * b + c) != 0 else 0.0
    else:
        shift = 0.0
    period = 1.0 / ((i + shift) * (f[1] - f[0]))
    return float(period), float(np.sqrt(2) * x.std()), int(zc.size)


# ----------------------------------------------------------------------------- process


@settings(max_examples=25, deadline=None)
@given(K=st.floats(0.2, 5.0), tau=st.floats(0.5, 30.0), theta=st.floats(0.0, 8.0), ts=st.sampled_from([0.5, 1.0, 2.0]))
def test_fopdt_step_matches_continuous_response_at_samples(K, tau, theta, ts):
    p = fopdt(K, tau, theta, ts)
    n = 200
    y = p.response(np.ones(n))
    # input steps at t = 0 and is held; the output at sample t (seconds t*ts)
    t = ts * np.arange(n)
    expect = np.where(t > theta, K * (1 - np.exp(-(t - theta) / tau)), 0.0)
    assert np.allclose(y, expect, atol=1e-9 * K + 1e-12)
    assert p.gain == pytest.approx(K)


def test_thesis_process_is_eq_4_6():
    p = thesis_process()
    # G(z) = (1.45 z - 1)/(z^4 - 0.8 z^3): impulse response by long division
    imp = p.response(np.r_[1.0, np.zeros(9)])
    h = np.zeros(10)
    h[3] = 1.45
    for k in range(4, 10):
        h[k] = 0.8 * h[k - 1] + (-1.0 if k == 4 else 0.0)
    assert np.allclose(imp, h)
    assert p.gain == pytest.approx(0.45 / 0.2)


def test_closed_loop_kernel_uses_the_process_exactly():
    # a linear valve: the measured pv must equal the process driven by mv
    p = fopdt(1.7, 6.0, 2.4, 1.0)
    sim = simulate_loop(p, PI(0.8, 8.0, 1.0), Linear(), 400,
                        sp=setpoint_sequence(400, [(5, 3.0), (200, -2.0)]), rng=3)
    expect = p.response(sim.mv - sim.mv[0] * 0 - 50.0)
    assert np.allclose(sim.pv, expect, atol=1e-10)


def test_integrating_process_reaches_setpoint():
    p = integrating(0.05, theta=2.0, ts=1.0)
    assert p.integrating and np.isinf(p.gain)
    sim = simulate_loop(p, PI(2.0, 30.0, 1.0), Linear(), 1500, sp=setpoint_sequence(1500, [(10, 5.0)]))
    assert abs(sim.pv[-100:].mean() - 5.0) < 0.05


# ----------------------------------------------------------------------------- controller


def test_pi_velocity_form_increments():
    p = fopdt(2.0, 10.0, 3.0)
    c = PI(0.4, 12.0, 1.0)
    sim = simulate_loop(p, c, Linear(), 300, sp=setpoint_sequence(300, [(5, 2.0)]), noise_var=0.01, rng=1)
    e = sim.sp - sim.pv
    dop = np.diff(sim.op)
    expect = c.Kc * (np.diff(e) + c.ts / c.Ti * e[1:])
    inside = (sim.op[1:] > 0) & (sim.op[1:] < 100)
    assert np.allclose(dop[inside], expect[inside], atol=1e-12)


def test_anti_windup_releases_at_once():
    p = fopdt(1.0, 5.0, 1.0)
    n = 600
    # an unreachable setpoint drives op into its upper limit for 300 samples
    sp = setpoint_sequence(n, [(10, 80.0), (310, 0.0)])
    sim = simulate_loop(p, PI(0.5, 5.0, 1.0), Linear(), n, sp=sp)
    assert sim.op.max() <= 100 and sim.op.min() >= 0
    assert np.all(sim.op[200:310] == 100.0)
    # velocity form: op leaves the limit on the first sample the error changes sign
    assert np.flatnonzero(sim.op[310:] < 100.0)[0] <= p.delay + 3


# ----------------------------------------------------------------------------- thesis loop


@pytest.mark.parametrize("model", [Choudhury, Kano])
@pytest.mark.parametrize("S,J", [c for c in THESIS_CASES if c[1] > 0])
def test_thesis_loop_sustains_limit_cycles(S, J, model):
    sim = simulate_loop(thesis_process(), THESIS_PI, model(float(S), float(J)), 3000, rng=0)
    mid, late = sim.op[1000:2000], sim.op[2000:]
    p_mid, a_mid, _ = _cycle(mid)
    p_late, a_late, crossings = _cycle(late)
    assert crossings >= 20, f"no sustained cycle for S={S}, J={J}"
    # sustained: neither decaying nor growing
    assert a_late == pytest.approx(a_mid, rel=0.05)
    assert p_late == pytest.approx(p_mid, rel=0.05)
    # the valve must leave its stick band every half cycle
    assert 2 * a_late > 0.5 * S
    assert np.ptp(sim.mv[2000:]) > 0


@pytest.mark.parametrize("model", [Choudhury, Kano])
def test_thesis_loop_pure_deadband_settles(model):
    # S = 1, J = 0 (Table 4.1) is a pure deadband: Choudhury et al. (2005) note
    # it gives no limit cycle in a self-regulating loop under PI; the loop settles
    sim = simulate_loop(thesis_process(), THESIS_PI, model(1.0, 0.0), 3000, rng=0)
    assert np.ptp(sim.mv[2000:]) < 0.05
    assert abs(sim.pv[2000:].mean() - sim.sp[-1]) < 1.0


@pytest.mark.parametrize("noise_var", [0.05, 0.1, 0.2, 0.4, 0.5])  # thesis Table 4.2
def test_limit_cycle_s6_j4_stable_across_noise_seeds(noise_var):
    # Kano's model copes with a noisy input (thesis 3.4.3); the cycle of the
    # thesis loop keeps its period and amplitude whatever the noise realisation
    periods, amps, pv_amps = [], [], []
    for seed in range(5):
        sim = simulate_loop(thesis_process(), THESIS_PI, Kano(6.0, 4.0), 4000, noise_var=noise_var, rng=seed)
        p, a, _ = _cycle(sim.op[1000:])
        periods.append(p)
        amps.append(a)
        pv_amps.append(_cycle(sim.pv[1000:])[1])
    periods, amps, pv_amps = np.array(periods), np.array(amps), np.array(pv_amps)
    assert periods.std() / periods.mean() < 0.02
    assert amps.std() / amps.mean() < 0.03
    assert pv_amps.std() / pv_amps.mean() < 0.03
    clean = simulate_loop(thesis_process(), THESIS_PI, Kano(6.0, 4.0), 4000)
    p0, a0, _ = _cycle(clean.op[1000:])
    assert periods.mean() == pytest.approx(p0, rel=0.03)
    assert amps.mean() == pytest.approx(a0, rel=0.05)


# ----------------------------------------------------------------------------- noise, loads, characteristic


def test_noise_variance_and_snr():
    p, c, v = thesis_process(), THESIS_PI, Choudhury(6.0, 4.0)
    n = 3000
    noisy = simulate_loop(p, c, v, n, noise_var=0.2, rng=7)
    assert noisy.noise_var == pytest.approx(0.2)
    # measurement noise: what the process does not explain in the measured pv
    resid = noisy.pv - p.response(noisy.mv - noisy.mv[0])
    assert np.var(resid) == pytest.approx(0.2, rel=0.1)
    assert abs(np.corrcoef(resid[1:], resid[:-1])[0, 1]) < 0.1
    ref = simulate_batch(p, c, v, n)
    snr = simulate_loop(p, c, v, n, snr=25.0, rng=7)
    assert snr.noise_var == pytest.approx(ref.var_pv[0] / 25.0, rel=1e-9)


def test_seeded_randomness_is_reproducible():
    args = (thesis_process(), THESIS_PI, Choudhury(6.0, 4.0), 800)
    a = simulate_loop(*args, noise_var=0.1, disturbances=[FilteredNoise(0.5, 20.0)], rng=11)
    b = simulate_loop(*args, noise_var=0.1, disturbances=[FilteredNoise(0.5, 20.0)], rng=11)
    c = simulate_loop(*args, noise_var=0.1, disturbances=[FilteredNoise(0.5, 20.0)], rng=12)
    assert np.array_equal(a.pv, b.pv) and np.array_equal(a.op, b.op)
    assert not np.array_equal(a.pv, c.pv)


def test_step_load_is_rejected_by_integral_action():
    p = fopdt(2.0, 10.0, 2.0)
    sim = simulate_loop(p, PI(0.3, 10.0, 1.0), Linear(), 1500, sp=0.0, disturbances=[Step(4.0, at=300.0)])
    assert abs(sim.pv[295]) < 1e-6
    assert np.max(np.abs(sim.pv[300:400])) > 1.0
    assert np.max(np.abs(sim.pv[-200:])) < 0.01
    # op moved by -load/gain to cancel it
    assert sim.op[-1] - 50.0 == pytest.approx(-4.0 / 2.0, abs=0.01)


def test_sinusoidal_load_shows_at_its_period():
    p = fopdt(2.0, 5.0, 1.0)
    n = 4096
    sim = simulate_loop(p, PI(0.2, 20.0, 1.0), Linear(), n, sp=0.0, disturbances=[Sinusoid(1.0, 64.0)])
    spec = np.abs(np.fft.rfft(sim.pv - sim.pv.mean()))
    f = np.fft.rfftfreq(n, 1.0)
    assert f[np.argmax(spec[1:]) + 1] == pytest.approx(1 / 64.0, rel=0.02)


@pytest.mark.parametrize("characteristic", ["linear", "equal_percentage", "quick_opening"])
def test_installed_characteristic_sets_steady_valve_position(characteristic):
    p = fopdt(0.5, 5.0, 1.0)
    sp = 4.0
    sim = simulate_loop(p, PI(0.5, 5.0, 1.0), Linear(), 2000, sp=sp, characteristic=characteristic,
                        rangeability=50.0)
    # flow f(mv) must rise by sp/K over its initial value f(50)
    R = 50.0
    flow = {"linear": lambda m: m, "equal_percentage": lambda m: 100 * R ** (m / 100 - 1),
            "quick_opening": lambda m: 100 * np.sqrt(m / 100)}[characteristic]
    target = flow(50.0) + sp / 0.5
    mv_expect = {"linear": target, "equal_percentage": 100 * (1 + np.log(target / 100) / np.log(R)),
                 "quick_opening": 100 * (target / 100) ** 2}[characteristic]
    assert sim.mv[-1] == pytest.approx(mv_expect, abs=1e-3)


# ----------------------------------------------------------------------------- batch, records, errors


def test_batch_rows_equal_single_runs():
    p, c = thesis_process(), THESIS_PI
    S = np.array([4.0, 6.0, 10.0])
    J = np.array([2.0, 4.0, 5.0])
    batch = simulate_batch(p, c, Choudhury(S, J), 1500, noise_var=0.05, keep_series=True, rng=5)
    for i in range(3):
        one = simulate_loop(p, c, Choudhury(S[i], J[i]), 1500, noise_var=0.05, rng=5)
        assert np.array_equal(batch.pv[i], one.pv)
        assert np.array_equal(batch.op[i], one.op)
        w = slice(batch.skip, None)
        assert batch.var_op[i] == pytest.approx(np.var(one.op[w]), rel=1e-9)
        assert batch.var_pv[i] == pytest.approx(np.var(one.pv[w]), rel=1e-9)
        assert batch.iae[i] == pytest.approx(np.sum(np.abs(one.sp - one.pv)[w]), rel=1e-9)


def test_to_loop_gives_an_engine_loop():
    sim = simulate_loop(thesis_process(), THESIS_PI, Choudhury(6.0, 4.0), 500, noise_var=0.05, rng=0)
    loop = sim.to_loop(name="sim", loop_type="flow")
    assert isinstance(loop, Loop) and loop.n == 500 and loop.ts == 1.0
    assert np.array_equal(loop.mv, sim.mv) and loop.name == "sim"
    assert sim.to_loop(with_mv=False).mv is None


def test_invalid_inputs_raise_named_errors():
    with pytest.raises(InputError, match="strictly proper"):
        DiscreteProcess((1.0, 0.5), (1.0, -0.5), 0)
    with pytest.raises(InputError, match="den"):
        DiscreteProcess((0.0, 1.0), (0.0, 1.0))
    with pytest.raises(InputError, match="Ti"):
        PI(0.1, 0.0)
    with pytest.raises(InputError, match="not both"):
        simulate_loop(thesis_process(), THESIS_PI, Linear(), 100, noise_var=0.1, snr=10)
    with pytest.raises(InputError, match="characteristic"):
        simulate_loop(thesis_process(), THESIS_PI, Linear(), 100, characteristic="butterfly")
    with pytest.raises(InputError, match="row counts"):
        simulate_batch(thesis_process(), [THESIS_PI, THESIS_PI], Choudhury(np.ones(3), np.ones(3)), 100)
    with pytest.raises(InputError, match="sp"):
        simulate_loop(thesis_process(), THESIS_PI, Linear(), 100, sp=np.zeros(7))
    with pytest.raises(InputError, match="fopdt"):
        fopdt(1.0, -1.0, 0.0)


@settings(max_examples=20, deadline=None)
@given(S=st.floats(0.0, 15.0), Jr=st.floats(0.0, 1.5), noise=st.floats(0.0, 0.5),
       comp=st.sampled_from(["none", "inverse", "knocker", "nlms", "rls"]), seed=st.integers(0, 99))
def test_signals_stay_in_span_whatever_the_valve_and_compensator(S, Jr, noise, comp, seed):
    from engine.compensators import AdaptiveInverse, BacklashInverse, Knocker

    c = {"none": None, "inverse": BacklashInverse.from_S(S), "knocker": Knocker(3.0, 1.0, 3.0),
         "nlms": AdaptiveInverse(), "rls": AdaptiveInverse("rls")}[comp]
    sim = simulate_loop(thesis_process(), THESIS_PI, Kano(S, Jr * S), 600, noise_var=noise or None,
                        compensator=c, rng=seed)
    for x in (sim.op, sim.mv) + ((sim.u_valve,) if c is not None else ()):
        assert np.all(np.isfinite(x)) and x.min() >= 0.0 and x.max() <= 100.0
    assert np.all(np.isfinite(sim.pv))
