"""The test family's generator (evaluation/): its physics, its archive effects,
its determinism and its frozen ranges. Nothing here runs the engine."""

from __future__ import annotations

import hashlib

import numpy as np
import pytest

from evaluation.family import (
    RANGES_PATH,
    closed_loop,
    deadband,
    family,
    generate,
    ranges,
    replay,
    swinging_door,
)
from evaluation.friction import HE, KANO, KARNOPP, karnopp_params, measure_band, run_valve

#: sha256 of evaluation/ranges.json as frozen in commit "test family: ranges frozen".
#: A change means the family changed: move the measured cases to development and
#: give the new family a new seed range (issue 15).
RANGES_SHA256 = "2cc6a511ae261adb8baafabce30b161d8b349184c78e4903822ed9fcc93548a4"

THESIS_VALVE = dict(M=1.36, k=52500.0, A=0.0645, Fs=1750.0, Fc=1250.0, Fv=612.0)  # thesis Table 3.1


def test_ranges_are_frozen():
    assert hashlib.sha256(RANGES_PATH.read_bytes()).hexdigest() == RANGES_SHA256


def test_seed_ranges_are_disjoint_and_from_one_million():
    spans = sorted(tuple(c["seeds"]) for c in ranges()["classes"].values())
    assert spans[0][0] >= 1_000_000
    for (a0, a1), (b0, b1) in zip(spans, spans[1:], strict=False):
        assert a0 <= a1 < b0 <= b1


def test_he_valve_sticks_and_slips_again_and_again_under_a_ramp():
    # He et al. (2007): fs = (S + J) / 2, fd = (S - J) / 2; on a ramp the
    # accumulated force climbs from fd to fs between slips: one slip of J per J of OP.
    S, J = 4.0, 1.0
    u = np.linspace(50.0, 70.0, 4001)
    x = run_valve(HE, np.zeros(11), S, J, u)
    dx = np.diff(x)
    slips = np.nonzero(dx > 1e-9)[0]
    assert np.count_nonzero(np.abs(dx) > 1e-9) == slips.size    # it only ever moves forward
    assert slips.size >= 15                                      # ~ (20 - fs) / J slips
    assert np.allclose(dx[slips[1:]], J, atol=0.01)              # each slip a jump of J
    # between slips it is stuck for about J / (ramp step) samples
    gaps = np.diff(slips[1:])
    assert np.allclose(gaps, J / (u[1] - u[0]), atol=1.5)


def test_kano_valve_moves_smoothly_under_the_same_ramp():
    # the contrast that makes He's model a different valve: Kano's keeps moving
    u = np.linspace(50.0, 70.0, 4001)
    x = run_valve(KANO, np.zeros(11), 4.0, 1.0, u)
    assert np.count_nonzero(np.diff(x)[-3000:] > 0) == 3000


def test_karnopp_valve_does_not_move_below_breakaway_force():
    p = karnopp_params(**THESIS_VALVE, vs_ratio=0.003, tau_a=1.0, S_nominal=4.0, ts=1.0)
    span, k, A = p[8], p[1], p[2]
    # OP change whose steady actuator force change A dP = k span dOP / 100 stays below Fs
    du_break = 100.0 * THESIS_VALVE["Fs"] / (k * span)
    u = np.r_[np.full(10, 50.0), np.full(200, 50.0 + 0.95 * du_break)]
    x = run_valve(KARNOPP, p, 0.0, 0.0, u)
    assert np.all(x == 50.0)
    u2 = np.r_[np.full(10, 50.0), np.full(200, 50.0 + 1.05 * du_break)]
    x2 = run_valve(KARNOPP, p, 0.0, 0.0, u2)
    assert x2[-1] > 50.0 + 0.2 * du_break
    assert A > 0


def test_karnopp_band_is_the_reversal_force_over_the_spring():
    p = karnopp_params(**THESIS_VALVE, vs_ratio=0.003, tau_a=0.5, S_nominal=4.0, ts=1.0)
    S, J = measure_band(KARNOPP, p)
    # (Fs + Fc) / k of span is 4 %; the slip is about (Fs - Fc) / k = 0.67 % of span
    assert S == pytest.approx(4.0, rel=0.2)
    assert 0.3 < J < 1.5


def _level_p_params(kc: float) -> dict:
    return dict(ts=1.0, p_only=True, kc=kc, ti=1.0, bias=50.0, integrating=True, K=0.01, a1=0.5,
                a2=0.0, delay=2, code=0, vpar=np.zeros(11), S=0.0, S_end=0.0, J_over_S=0.0,
                curv=0.0, u0=50.0, x0=50.0, freeze=False)


def test_p_only_level_loop_pv_op_is_a_line():
    rng = np.random.default_rng(3)
    n = 3000
    load = np.repeat(rng.uniform(-5, 5, n // 300 + 1), 300)[:n]
    noise = 0.05 * rng.standard_normal(n)
    op, mv, pv = closed_loop(_level_p_params(2.0), n, np.zeros(n), load, np.zeros(n), noise)
    assert np.ptp(pv) > 1.0 and np.ptp(op) > 2.0
    slope, icpt = np.polyfit(pv, op, 1)
    assert slope == pytest.approx(-2.0, rel=1e-9)
    assert np.max(np.abs(op - (slope * pv + icpt))) < 1e-9


def test_stuck_valve_pv_does_not_move_while_op_travels():
    case = generate("f_stuck", _first_seed_with("f_stuck", "stuck_valve"))
    loop = case.loop
    assert case.truth["label"] == "stuck_valve_or_dead_instrument"
    assert np.ptp(loop.op) > 5.0
    # PV is its noise only: no trend, no step with the setpoint
    assert np.std(loop.pv) < 1.5 * case.truth["noise_sd"] + 1e-9


def test_dead_transmitter_pv_is_frozen():
    case = generate("f_stuck", _first_seed_with("f_stuck", "dead_transmitter"))
    assert np.ptp(case.loop.op) > 5.0
    assert np.std(case.loop.pv) <= 0.25 * case.truth["noise_sd"] + 1e-12


def _first_seed_with(cls: str, effect: str) -> int:
    lo = ranges()["classes"][cls]["seeds"][0]
    for s in range(lo, lo + 50):
        if generate(cls, s).truth["effect"] == effect:
            return s
    raise AssertionError(f"no {effect} in the first 50 seeds of {cls}")


def test_compression_replay_held_is_piecewise_constant_and_interpolated_piecewise_linear():
    t = np.arange(2000)
    x = np.sin(2 * np.pi * t / 300) + 0.05 * np.random.default_rng(0).standard_normal(t.size)
    for compress in (swinging_door, deadband):
        idx = compress(x, 0.2)
        assert 2 < idx.size < t.size / 5
        held = replay(x, idx, "held")
        for a, b in zip(idx, idx[1:], strict=False):
            assert np.all(held[a:b] == x[a])
        lin = replay(x, idx, "interpolated")
        assert np.all(lin[idx] == x[idx])
        for a, b in zip(idx[:20], idx[1:21], strict=True):
            seg = lin[a:b + 1]
            assert np.allclose(np.diff(seg, 2), 0.0, atol=1e-9)
    # swinging door: the interpolation stays near the samples (the door bounds each
    # sample's slope from the stored point, so the error is of order E, not exactly E)
    idx = swinging_door(x, 0.2)
    err = np.abs(replay(x, idx, "interpolated") - x)
    assert np.mean(err) < 0.2 and np.max(err) <= 0.4
    # dead band: every sample lies within E of the held value
    idx = deadband(x, 0.2)
    assert np.max(np.abs(replay(x, idx, "held") - x)) <= 0.2 + 1e-9


def test_same_seed_same_loop_and_seeds_differ():
    a = family(["a_limit_cycle", "h_model_check"], per_class=2)
    b = family(["a_limit_cycle", "h_model_check"], per_class=2)
    for ca, cb in zip(a, b, strict=True):
        assert ca.name == cb.name
        np.testing.assert_array_equal(ca.loop.pv, cb.loop.pv)
        np.testing.assert_array_equal(ca.loop.op, cb.loop.op)
    assert not np.array_equal(a[0].loop.pv[:500], a[1].loop.pv[:500])


def test_seed_outside_the_frozen_range_is_refused():
    with pytest.raises(ValueError, match="seed range"):
        generate("a_limit_cycle", 42)


def test_every_class_generates_loops_with_their_truth():
    for case in family(per_class=2):
        tr = case.truth
        assert tr["label"] in ("sticky", "healthy", "stuck_valve_or_dead_instrument")
        assert 750 <= case.loop.n <= 86400 and 1.0 <= case.loop.ts <= 60.0
        assert np.all(np.isfinite(case.loop.pv)) and np.all((case.loop.op >= 0) & (case.loop.op <= 100))
        if tr["label"] == "sticky":
            assert tr["valve"] in ("kano", "choudhury", "he", "karnopp")
