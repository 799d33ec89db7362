"""Stuck-then-slip episodes: hidden in generated and simulated loops, found with their OP travel."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.errors import InputError
from engine.simulate import PI, Sinusoid, fopdt, simulate_loop
from engine.stickslip import StickSlipConfig, find_stickslip
from engine.valves import Kano, Linear


def single_slip_window(S, noise_var, seed, n=750):
    """A slow loop whose valve sticks once (Kano model: Choudhury's resets its stick point on
    every noisy reversal and never slips): OP ramps S while PV holds, then PV jumps."""
    sim = simulate_loop(fopdt(1.0, 20.0, 5.0), PI(0.5, 60.0), Kano(S, S), n, noise_var=noise_var, rng=seed)
    return sim


@settings(max_examples=8, deadline=None)
@given(S=st.floats(2.0, 6.0), noise_var=st.sampled_from([0.0, 0.001, 0.01]), seed=st.integers(0, 100))
def test_single_episode_in_750_samples(S, noise_var, seed):
    sim = single_slip_window(S, noise_var, seed)
    res = find_stickslip(sim.op, sim.pv)
    assert res.count >= 1
    # The stuck phase at a reversal: OP travels about S (thesis 3.4.2: the valve
    # moves once the cumulative OP change exceeds S) before the jump; later
    # re-sticks in the same direction need less.
    biggest = max(res.episodes, key=lambda ep: abs(ep.op_travel))
    assert abs(abs(biggest.op_travel) - S) < 0.35 * S
    assert all(np.sign(ep.pv_jump) == np.sign(ep.op_travel) for ep in res.episodes)


def test_no_episode_with_healthy_valve():
    for seed in range(3):
        sim = simulate_loop(fopdt(1.0, 20.0, 5.0), PI(0.5, 60.0), Linear(), 1500, noise_var=0.01, rng=seed)
        assert find_stickslip(sim.op, sim.pv).count == 0


def test_parallelogram_exact():
    op = np.concatenate([np.linspace(50, 53, 300), np.full(200, 53.0)])
    pv = np.where(np.arange(500) < 300, 10.0, 13.0)
    res = find_stickslip(op, pv)
    assert res.count == 1 and abs(res.S - 3.0) < 0.1


@pytest.mark.parametrize("scale", [0.0, 1e-60, 1e-30])
def test_pv_frozen_while_op_travels(scale):
    rng = np.random.default_rng(0)
    op = 40 + np.cumsum(np.full(1000, 0.02)) + 0.01 * rng.standard_normal(1000)
    pv = scale * rng.standard_normal(1000)
    res = find_stickslip(op, pv)
    assert res.pv_frozen and "stuck valve or dead instrument" in res.reason


def test_both_constant_not_frozen():
    res = find_stickslip(np.full(500, 50.0), np.full(500, 1.0))
    assert not res.pv_frozen and res.count == 0


def test_invalid_input():
    with pytest.raises(InputError, match="same length"):
        find_stickslip(np.arange(100.0), np.arange(90.0))


def test_crests_of_an_external_sinusoid_are_no_stuck_phases():
    # A slow sinusoidal load makes PV linger at its crests within the noise band
    # while OP ramps (integral action on a near-constant error), then leave them
    # the way OP pushed: hold, ramp and move, as a stuck valve. But PV rises and
    # falls inside such a hold; a frozen PV does not. 48 healthy FOPDT loops:
    # without the crest check 20 chance episodes in 15 loops (measured).
    proc = fopdt(1.0, 20.0, 5.0, 1.0)
    total, loops = 0, 0
    for period in (250.0, 300.0, 350.0, 400.0):
        for seed in range(12):
            sim = simulate_loop(proc, PI(1.0, 20.0), Linear(), 1300, noise_var=0.01,
                                disturbances=(Sinusoid(2.5, period),), rng=seed)
            r = find_stickslip(sim.op[300:], sim.pv[300:])
            total += r.count
            loops += r.count > 0
    assert total <= 8 and loops <= 6, (total, loops)


@pytest.mark.parametrize("seed", [0, 1, 2])
def test_stuck_phase_after_monotone_settling_is_kept(seed):
    # PV settles (first order) after the last move, then holds while OP ramps,
    # then jumps: the settling tail is monotone, not a crest.
    rng = np.random.default_rng(seed)
    t = np.arange(600, dtype=float)
    pv = np.where(t < 300, 2.0 * (1 - np.exp(-t / 15.0)), 2.0 + 3.0 * (1 - np.exp(-(t - 300) / 10.0)))
    pv = pv + 0.03 * rng.standard_normal(t.size)
    op = np.where(t < 300, 50.0 + 0.01 * t, 53.0 + 0.002 * (t - 300)) + 0.01 * rng.standard_normal(t.size)
    r = find_stickslip(op, pv)
    assert r.count >= 1, r.reason


def test_small_slip_under_noise_is_found_on_block_means():
    # A Kano valve with a small slip (J = 0.5 %) on a slow FOPDT loop: PV holds for
    # hundreds of samples while OP ramps, then moves by ~0.5 -- less than the
    # sample noise band lets a jump be; on block means the noise shrinks. The
    # valve's own episodes (on MV) are the truth each found one must match.
    found = base = 0
    for seed in range(6):
        sim = simulate_loop(fopdt(1.0, 20.0, 5.0), PI(1.0, 20.0), Kano(5.0, 0.5), 4300, noise_var=0.01, rng=seed)
        op, pv, mv = sim.op[300:], sim.pv[300:], sim.mv[300:]
        base += find_stickslip(op, pv, StickSlipConfig(scales=(1,))).count
        r = find_stickslip(op, pv)
        true_slips = [ep.stop for ep in find_stickslip(op, mv).episodes]
        for ep in r.episodes:
            assert r.scale > 1
            assert min(abs(ep.stop - t) for t in true_slips) <= 3 * r.scale, (seed, ep, true_slips)
            assert 1.0 <= abs(ep.op_travel) <= 8.0  # OP travelled about the band S = 5 before the slip
        found += r.count
    assert base == 0
    assert found >= 10, found
