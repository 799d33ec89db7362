"""Tests of engine.yamashita (Yamashita 2006, thesis 4.4.1, Table 4.4)."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.errors import InputError, InsufficientData
from engine.oscillation import detect_oscillation
from engine.simulate import Sinusoid
from engine.valves import Choudhury, Kano, Linear
from engine.yamashita import SYMBOLS, primitives, yamashita
from tests.engine import strategies


def thesis_loop(valve, n=2500, **kw):
    return strategies.thesis_loop(valve, n=n, **kw)


# ----------------------------------------------------------------------------- exact cases
def test_symbols_are_table_4_3():
    assert set(SYMBOLS) == {a + b for a in "IDS" for b in "IDS"}


def test_primitives_of_a_small_series():
    assert primitives([0, 1, 2, 2, 2, 1, 0], threshold=0.5, min_run=1).tolist() == [
        1.0,
        1.0,
        0.0,
        0.0,
        -1.0,
        -1.0,
    ]


def test_single_sample_blip_is_merged():
    assert primitives([0, 0, 0, 1, 1, 1], threshold=0.5, min_run=2).tolist() == [0.0] * 5


def test_stuck_then_slip_counted_by_hand():
    # op ramps up 8 samples; y stuck 3 samples, then jumps and follows:
    # symbols IS IS IS II II II II II  -> rho1 = 3/8, the IS episode is followed by II
    op = np.arange(9.0)
    y = np.array([0, 0, 0, 0, 4, 5, 6, 7, 8], float)
    r = yamashita(op, y, align=False, min_run=1, min_moving=1)
    assert r.counts["IS"] == 3 and r.counts["II"] == 5
    assert r.rho1 == pytest.approx(3 / 8)
    assert r.rho2 == pytest.approx(3 / 8)
    assert r.rho3 == pytest.approx(3 / 8)


def test_unmatched_stuck_episode_is_removed_by_rho3():
    # IS followed by DD (not a stiction fragment): rho1 counts it, rho3 does not
    op = np.array([0, 1, 2, 3, 2, 1, 0], float)
    y = np.array([0, 0, 0, 0, -1, -2, -3], float)
    r = yamashita(op, y, align=False, min_run=1, min_moving=1)
    assert r.rho1 == pytest.approx(3 / 6)
    assert r.rho2 == 0.0
    assert r.rho3 == pytest.approx(0.0)


def test_ideal_valve_has_no_stuck_patterns():
    op = 50 + 5 * np.sin(2 * np.pi * np.arange(1000) / 50)
    r = yamashita(op, op.copy())
    assert r.rho1 == 0.0 and r.rho3 == 0.0 and not r.stiction


# Thesis Table 4.4 (2500 samples): every sticky case has rho3 > 0.25, every case
# without stiction < 0.25. Noisy sticky cases use Kano's model: the Choudhury
# flowchart re-sticks at every noise-driven reversal of OP and never slips.
TABLE_4_4_STICKY = [
    (6, 4, 0.05),
    (6, 4, 0.1),
    (6, 4, 0.2),
    (6, 4, 0.4),
    (6, 4, 0.5),
    (10, 2, 0),
    (10, 5, 0),
    (10, 8, 0),
    (12, 4, 0),
    (1, 1, 0),
    (4, 2, 0),
    (6, 4, 0),
    (8, 10, 0),
    (8, 8, 0),
    (1, 0, 0),
]


@pytest.mark.parametrize("S,J,noise_var", TABLE_4_4_STICKY)
def test_table_4_4_sticky_cases_op_mv(S, J, noise_var):
    valve = Kano(float(S), float(J)) if noise_var else Choudhury(float(S), float(J))
    op, pv, mv, sp = thesis_loop(valve, noise_var=noise_var, seed=3)
    r = yamashita(op, mv)
    assert r.stiction and r.rho3 > 0.25 and r.pair == "op-mv"


@pytest.mark.parametrize("noise_var", [0.0, 0.05, 0.1, 0.2, 0.4, 0.5])
def test_table_4_4_no_stiction_cases(noise_var):
    for seed in range(3):
        op, pv, mv, sp = thesis_loop(Linear(), noise_var=noise_var, seed=seed)
        mv_meas = mv + 0.05 * np.random.default_rng(seed).standard_normal(mv.size)
        assert not yamashita(op, mv_meas).stiction


def test_sticky_valve_found_from_1000_samples():
    op, pv, mv, sp = thesis_loop(Kano(6.0, 4.0), n=1000, noise_var=0.1, seed=1)
    assert yamashita(op, mv).stiction


def test_mv_delayed_one_sample_is_not_stiction():
    """Pitfall: MV = OP one sample late scores rho3 ~ 0.27 in the plain method."""
    for seed in range(5):
        op, pv, mv, sp = thesis_loop(
            Linear(), noise_var=0.2, seed=seed, disturbances=(Sinusoid(1.0, 60.0),)
        )
        r = yamashita(op[1:], op[:-1])
        assert r.lag == 1 and r.rho3 < 0.25 and not r.stiction


def test_external_sinusoid_is_not_stiction():
    op, pv, mv, sp = thesis_loop(
        Linear(), noise_var=0.1, seed=4, disturbances=(Sinusoid(2.0, 50.0),)
    )
    osc = detect_oscillation(sp - pv)
    assert not yamashita(op, mv).stiction
    assert not yamashita(op, pv, pair="op-pv", period_samples=osc.period_samples).stiction


def test_op_pv_on_a_lagging_process_reports_low_trust():
    op, pv, mv, sp = thesis_loop(Choudhury(6.0, 4.0))
    osc = detect_oscillation(sp - pv)
    r = yamashita(op, pv, pair="op-pv", period_samples=osc.period_samples)
    assert r.pair == "op-pv" and r.lag >= 3  # the thesis process has 3 samples of delay
    assert r.trust < 0.5


def test_op_pv_on_a_fast_process_finds_stiction():
    """PV a fast first-order response (pole 0.3, no delay) of the sticky valve."""
    from scipy import signal

    op, pv, mv, sp = thesis_loop(Choudhury(6.0, 4.0))
    pv_fast = signal.lfilter([0.7], [1.0, -0.3], mv - mv[0]) + mv[0]
    osc = detect_oscillation(sp - pv)
    r = yamashita(op, pv_fast, pair="op-pv", period_samples=osc.period_samples)
    assert r.stiction and r.trust > 0.5


# ----------------------------------------------------------------------------- properties
@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1), k=st.floats(0.01, 100.0), c=st.floats(-100.0, 100.0))
def test_indices_invariant_to_positive_gain_and_offset_of_y(seed, k, c):
    rng = np.random.default_rng(seed)
    op = np.cumsum(rng.standard_normal(400))
    y = np.where(rng.random(400) < 0.3, 0.0, 1.0) * op
    a = yamashita(op, y, pair="op-pv", period_samples=40.0)
    b = yamashita(op, k * y + c, pair="op-pv", period_samples=40.0)
    assert (a.rho1, a.rho3, a.lag) == pytest.approx((b.rho1, b.rho3, b.lag))


@settings(max_examples=25, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_indices_are_fractions_and_rho3_never_exceeds_rho1(seed):
    rng = np.random.default_rng(seed)
    op = np.cumsum(rng.standard_normal(300))
    y = np.round(op / 3.0) * 3.0 + 0.01 * rng.standard_normal(300)
    r = yamashita(op, y)
    assert 0.0 <= r.rho2 <= r.rho3 + 1e-12 <= r.rho1 + 2e-12 <= 1.0 + 2e-12
    assert sum(r.counts.values()) <= op.size - 1


@settings(max_examples=15, deadline=None)
@given(seed=st.integers(0, 2**31 - 1))
def test_mirroring_both_signals_keeps_the_indices(seed):
    rng = np.random.default_rng(seed)
    op = np.cumsum(rng.standard_normal(300))
    y = np.round(op / 2.0) * 2.0
    a, b = yamashita(op, y), yamashita(-op, -y)
    assert a.rho1 == pytest.approx(b.rho1) and a.rho3 == pytest.approx(b.rho3)


# ----------------------------------------------------------------------------- invalid input
@pytest.mark.parametrize(
    "op,y,kw,err",
    [
        (np.zeros(100), np.zeros(99), {}, InputError),
        (np.zeros((10, 10)), np.zeros((10, 10)), {}, InputError),
        (np.zeros(3), np.zeros(3), {}, InsufficientData),
        (np.full(100, np.nan), np.zeros(100), {}, InsufficientData),
        (np.arange(100.0), np.arange(100.0), {"pair": "pv-op"}, InputError),
        (np.arange(100.0), np.arange(100.0), {"threshold": 1.5}, InputError),
        (np.arange(100.0), np.arange(100.0), {"lowpass": "fast"}, InputError),
        (np.arange(100.0), np.arange(100.0), {"rel": -1.0}, InputError),
        ("abc", np.arange(100.0), {}, InputError),
    ],
)
def test_invalid_input_is_rejected(op, y, kw, err):
    with pytest.raises(err):
        yamashita(op, y, **kw)


def test_invalid_primitives_input():
    with pytest.raises(InputError):
        primitives([1.0, 2.0])
    with pytest.raises(InputError):
        primitives([1.0, 2.0, 3.0, 4.0], threshold=-1.0)


def _sticky_mv(op_clean: np.ndarray, S: float) -> np.ndarray:
    """A valve that holds until OP has moved S from where it stuck, then jumps to OP in one sample."""
    mv = np.empty_like(op_clean)
    mv[0] = op_clean[0]
    for i in range(1, op_clean.size):
        mv[i] = op_clean[i] if abs(op_clean[i] - mv[i - 1]) > S else mv[i - 1]
    return mv


def _triangle(n: int, period: int, amp: float) -> np.ndarray:
    ph = (np.arange(n) % period) / period
    return 50 + amp * (4 * np.abs(ph - 0.5) - 1)


def test_one_sample_slips_of_the_valve_position_are_not_merged_away():
    # the position jumps in one sample at each slip: merged as a blip, every stuck
    # phase looked followed by the other direction's and rho3 came out ~0
    op = _triangle(3000, 80, 5.0)
    mv = _sticky_mv(op, 1.5)
    r = yamashita(op, mv)
    assert r.stiction and r.rho3 > 0.5


def test_noisy_op_is_low_passed_for_op_mv_and_the_stuck_valve_found():
    # the controller passes PV's noise to OP: at one-sample resolution OP never
    # clears its threshold, so the stuck phases were invisible
    rng = np.random.default_rng(3)
    clean = _triangle(4000, 100, 4.0)
    op = clean + rng.normal(0, 0.6, clean.size)
    mv = _sticky_mv(clean, 1.5)
    r = yamashita(op, mv, period_samples=100)
    assert r.stiction and r.rho3 > 0.25


def test_noisy_op_healthy_valve_is_not_called_sticky():
    rng = np.random.default_rng(4)
    clean = _triangle(4000, 100, 4.0)
    op = clean + rng.normal(0, 0.6, clean.size)
    mv = np.concatenate([[op[0]], op[:-1]]) + rng.normal(0, 0.05, op.size)
    r = yamashita(op, mv, period_samples=100)
    assert not r.stiction and r.rho3 < 0.25


def test_nothing_moving_above_the_thresholds_decides_nothing():
    rng = np.random.default_rng(5)
    op = 50 + rng.normal(0, 1.0, 500)
    mv = np.full(500, 50.0)
    r = yamashita(op, mv)
    assert r.n_moving < 30 and r.trust == 0.0 and not r.stiction


def test_noisy_op_with_an_equally_noisy_position_is_not_filtered_into_stuck_patterns():
    # a healthy valve's MV is OP: a low-passed OP against the raw MV reads MV's
    # noise around a slow ramp as "OP moves, MV steady"
    rng = np.random.default_rng(6)
    t = np.arange(6000)
    op = 50 + 0.002 * t + np.where(t % 1000 < 500, 0.0, 3.0) * np.exp(-(t % 500) / 150) + rng.normal(0, 0.1, t.size)
    r = yamashita(op, op.copy(), period_samples=400)
    assert not r.stiction and r.rho3 < 0.25


def test_a_position_held_almost_all_the_time_still_counts_as_clean():
    # a large S: the valve holds in > 95 % of the samples, so MV's difference scale is 0
    rng = np.random.default_rng(7)
    clean = _triangle(6000, 400, 4.0)
    op = clean + rng.normal(0, 0.5, clean.size)
    mv = _sticky_mv(clean, 2.5)
    assert np.mean(np.diff(mv) == 0) > 0.95
    r = yamashita(op, mv, period_samples=400)
    assert r.stiction and r.rho3 > 0.25
