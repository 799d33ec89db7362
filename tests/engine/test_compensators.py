"""Stiction compensators (issue 5): the kernels, thesis chapter 5 results, construction."""

from __future__ import annotations

import numpy as np
import pytest

from engine.compensators import AdaptiveInverse, BacklashInverse, Knocker, compensator_from_name
from engine.errors import InputError
from engine.simulate import (
    PI,
    fopdt,
    setpoint_sequence,
    simulate_batch,
    simulate_loop,
    thesis_process,
)
from engine.valves import Kano, Linear

THESIS_PI = PI(0.15, 1.0, 1.0)


# ----------------------------------------------------------------------------- the compensators


def test_backlash_inverse_is_eq_5_1():
    S = 6.0
    sim = simulate_loop(thesis_process(), THESIS_PI, Linear(), 600, noise_var=0.05, rng=2,
                        compensator=BacklashInverse.from_S(S))
    d = np.diff(sim.op)
    u = sim.u_valve[1:]
    op = sim.op[1:]
    assert np.allclose(u[d > 0], op[d > 0] + S / 2)
    assert np.allclose(u[d < 0], op[d < 0] - S / 2)
    still = np.flatnonzero(d == 0)
    assert np.allclose(u[still], sim.u_valve[still])


def test_knocker_adds_pulses_in_the_direction_of_op():
    a, ts = 3.0, 1.0
    k = Knocker(a, tau=2 * ts, hk=5 * ts)
    sim = simulate_loop(fopdt(2.0, 10.0, 2.0), PI(0.3, 10.0, ts), Linear(), 400,
                        sp=setpoint_sequence(400, [(10, 5.0), (200, -5.0)]), compensator=k)
    pulse = sim.u_valve - sim.op
    t = np.arange(400)
    on = (t % 5) < 2
    assert np.all(pulse[~on] == 0)
    starts = np.flatnonzero(t % 5 == 0)[1:]
    sign = np.sign(sim.op[starts] - sim.op[starts - 5])
    assert np.allclose(pulse[starts], a * sign)
    assert np.allclose(pulse[starts + 1], a * sign)


@pytest.mark.parametrize("algorithm", ["nlms", "rls"])
def test_adaptive_inverse_learns_the_delayed_inverse_of_an_ideal_valve(algorithm):
    # with an ideal valve mv = u, the delayed inverse trained on op(t - 1)
    # converges to u(t) = op(t - 1) (Widrow & Walach's delayed scheme)
    n = 3000
    rng = np.random.default_rng(8)
    steps = [(float(t), float(v)) for t, v in zip(range(10, n, 40), rng.uniform(-8, 8, n // 40), strict=False)]
    sim = simulate_loop(fopdt(1.0, 8.0, 1.0), PI(0.6, 8.0, 1.0), Linear(), n, noise_var=0.5,
                        sp=setpoint_sequence(n, steps), rng=4,
                        compensator=AdaptiveInverse(algorithm, length=4, mu=0.1, delay=1))
    late = slice(n // 2, None)
    err = sim.u_valve[late] - np.roll(sim.op, 1)[late]
    assert np.sqrt(np.mean(err**2)) < 0.05 * np.std(sim.op[late])


def test_adaptive_inverse_without_delay_stays_the_identity():
    n = 2000
    sim = simulate_loop(fopdt(1.0, 8.0, 1.0), PI(0.3, 8.0, 1.0), Linear(), n, noise_var=0.5, rng=4,
                        compensator=AdaptiveInverse(delay=0))
    assert np.allclose(sim.u_valve, np.clip(sim.op, 0, 100), atol=1e-6)


# ----------------------------------------------------------------------------- thesis chapter 5


@pytest.mark.parametrize("S,J", [(10.0, 7.0), (12.0, 5.0)])
def test_inverse_cuts_op_variance_and_beats_default_knocker(S, J, capsys):
    # thesis 5.3 and 5.5 (Table 5.1, Fig. 5.11-5.17): the thesis loop with a
    # two-parameter sticky valve; inverse d+- = +-S/2, knocker a = 2 %, tau = h, hk = 2h
    res = simulate_batch(thesis_process(), THESIS_PI, Kano(S, J), 4000, noise_var=0.05, skip=1000, rng=1,
                         compensators=[None, BacklashInverse.from_S(S), Knocker(2.0, 1.0, 2.0)])
    none, inv, knock = 0, 1, 2
    cut = res.var_op[none] / res.var_op[inv]
    vs_knocker = res.var_op[knock] / res.var_op[inv]
    with capsys.disabled():
        print(f"\n  S={S:g} J={J:g}: var OP none {res.var_op[none]:.2f}, inverse {res.var_op[inv]:.2f} "
              f"({cut:.1f}x less), default knocker {res.var_op[knock]:.2f} ({vs_knocker:.1f}x the inverse); "
              f"var PV {res.var_pv[none]:.1f} / {res.var_pv[inv]:.1f} / {res.var_pv[knock]:.1f}")
    assert cut > 5.0
    assert vs_knocker > 3.0
    # the PV gets better too, not worse
    assert res.var_pv[inv] < res.var_pv[none]
    assert res.frac_sat[inv] == 0


def test_inverse_beats_default_knocker_on_pv_for_s12_j5():
    res = simulate_batch(thesis_process(), THESIS_PI, Kano(12.0, 5.0), 4000, noise_var=0.05, skip=1000,
                         rng=1, compensators=[BacklashInverse.from_S(12.0), Knocker(2.0, 1.0, 2.0)])
    assert res.var_pv[0] < res.var_pv[1]
    assert res.iae[0] < res.iae[1]


# ----------------------------------------------------------------------------- construction and errors


def test_compensator_from_name():
    assert compensator_from_name("none") is None
    assert compensator_from_name("backlash_inverse", S=8.0) == BacklashInverse(4.0, -4.0)
    assert compensator_from_name("backlash_inverse", d_plus=3.0) == BacklashInverse(3.0, -3.0)
    assert compensator_from_name("knocker", ts=2.0) == Knocker(2.0, 2.0, 4.0)
    assert compensator_from_name("adaptive_inverse", mu=0.05, algorithm="rls").mu == 0.05
    # the API's settings arrive as floats and strings
    assert compensator_from_name("adaptive_inverse", length=3.0, delay=2.0, target="op", lam=0.99) == \
        AdaptiveInverse(length=3, delay=2, target="op", lam=0.99)
    with pytest.raises(InputError, match="compensator must be one of"):
        compensator_from_name("magic")
    with pytest.raises(InputError, match="takes settings"):
        compensator_from_name("knocker", d_plus=1.0)
    with pytest.raises(InputError, match="needs d_plus"):
        compensator_from_name("backlash_inverse")


def test_invalid_settings_raise_named_errors():
    with pytest.raises(InputError, match="d_plus"):
        BacklashInverse(-1.0, -1.0)
    with pytest.raises(InputError, match="hk must exceed tau"):
        Knocker(2.0, 2.0, 2.0).packed_params(1.0)
    with pytest.raises(InputError, match="algorithm"):
        AdaptiveInverse("kalman")
    with pytest.raises(InputError, match="length"):
        AdaptiveInverse(length=20)


# ----------------------------------------------------------------------------- the compiled cache


def test_the_closed_loops_cache_is_keyed_on_the_kernels_it_inlines():
    # numba stamps a cache entry with the kernel's own file only; an edit to the
    # compensator or valve kernels must still recompile the closed loop
    import os

    import numba

    from engine import compensators, simulate, valves
    from engine._jit import cache_depends_on

    stamp = simulate._closed_loop._cache._cache_file._source_stamp
    for module in (valves, compensators):
        st = os.stat(module.__file__)
        assert (st.st_mtime, st.st_size) in stamp[1:]

    @numba.njit
    def uncached(x):
        return x + 1

    cache_depends_on(uncached, valves)  # no cache file to key: nothing to do, no error
    assert uncached(1) == 2
