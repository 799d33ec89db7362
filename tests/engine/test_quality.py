"""engine.quality: each data fault hidden in generated data must be found, and clean data left alone."""

from __future__ import annotations

import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from engine.quality import BLOCKING_FLAGS, QualityConfig, assess_quality
from engine.types import IngestFlags, Loop

N = 2000


def _clean(seed: int = 0, n: int = N):
    """A PI-controlled first-order loop with measurement noise (no fault)."""
    rng = np.random.default_rng(seed)
    pv = np.zeros(n)
    op = np.zeros(n)
    x = 0.0
    d = 0.0
    sp = 1.0
    kc, ti = 0.8, 10.0
    for k in range(1, n):
        d = 0.95 * d + rng.normal(0, 0.05)
        x = 0.9 * x + 0.1 * op[k - 1] + d
        pv[k] = x + rng.normal(0, 0.02)
        e, e1 = sp - pv[k], sp - pv[k - 1]
        op[k] = op[k - 1] + kc * (e - e1) + kc / ti * e
    return 40 + 10 * pv, 50 + 5 * op, np.full(n, 50.0)


def _loop(pv, op, sp=None, mv=None, notes=(), ts=1.0):
    return Loop(pv=pv, op=op, sp=sp, mv=mv, ts=ts, name="L", notes=tuple(notes))


def test_clean_loop_has_no_flags():
    pv, op, sp = _clean()
    q = assess_quality(_loop(pv, op, sp))
    assert q.flags == frozenset() and q.warnings == () and q.usable
    assert q.n_usable == N and q.gap_share == 0.0


def test_notes_open_the_warnings_and_resampling_flag():
    pv, op, sp = _clean()
    note = "irregular sampling (steps from 0.5 to 3 s): resampled"
    flagged = Loop(pv=pv, op=op, sp=sp, notes=(note,), ingest=IngestFlags(resampled_from_irregular=True))
    q = assess_quality(flagged)
    assert q.warnings[0].startswith("irregular sampling")
    assert "resampled" in q.flags
    # the engine reads the flag, never the sentence
    assert "resampled" not in assess_quality(_loop(pv, op, sp, notes=[note])).flags


@pytest.mark.parametrize("scale", [1.0, 1e-60])
def test_flat_pv_while_op_moves(scale):
    pv, op, sp = _clean()
    q = assess_quality(_loop(np.full(N, 3.0) * scale + (np.arange(N) % 2) * 1e-70, op))
    assert {"pv_flat", "pv_frozen_op_moving"} <= q.flags and not q.usable
    assert any("stuck valve or a dead instrument" in w for w in q.warnings)


def test_constant_signals():
    q = assess_quality(_loop(np.full(N, 2.0), np.full(N, 50.0)))
    assert {"pv_flat", "op_flat"} <= q.flags and not q.usable


def test_frozen_segment():
    pv, op, sp = _clean()
    pv = pv.copy()
    pv[500:1100] = pv[500]  # a held value for 30 % of the record
    q = assess_quality(_loop(pv, op, sp))
    assert "pv_frozen" in q.flags and q.usable
    assert any("frozen" in w and "600 samples" in w for w in q.warnings)


def test_saturation():
    pv, op, sp = _clean()
    op = np.clip(op, None, np.quantile(op, 0.85))  # clamped for 15 % of the record
    q = assess_quality(_loop(pv, op, sp))
    assert "op_saturated" in q.flags
    assert q.saturation_share == pytest.approx(0.15, abs=0.02)


def test_gaps():
    pv, op, sp = _clean()
    pv = pv.copy()
    pv[100:180] = np.nan
    pv[900] = np.nan
    q = assess_quality(_loop(pv, op, sp, ts=2.0))
    assert "gaps" in q.flags and q.usable
    assert any("81 missing samples" in w and "longest gap 80 samples (160 s)" in w for w in q.warnings)
    assert q.n_usable == N - 81


def test_too_few_samples():
    pv, op, sp = _clean(n=120)
    q = assess_quality(_loop(pv, op, sp))
    assert "too_few_samples" in q.flags and not q.usable
    # NaN-riddled long records count only their usable samples
    pv2, op2, _ = _clean()
    pv2 = pv2.copy()
    pv2[200:] = np.nan
    assert "too_few_samples" in assess_quality(_loop(pv2, op2)).flags


@pytest.mark.parametrize("step_sigma", [0.3, 1.0])
def test_coarse_quantization(step_sigma):
    pv, op, sp = _clean()
    q_step = step_sigma * pv.std()
    q = assess_quality(_loop(np.round(pv / q_step) * q_step, op, sp))
    assert "pv_quantized" in q.flags
    assert q.pv_step == pytest.approx(q_step, rel=1e-6)


def test_fine_quantization_is_not_flagged():
    pv, op, sp = _clean()
    q_step = 0.01 * pv.std()
    q = assess_quality(_loop(np.round(pv / q_step) * q_step, op, sp))
    assert "pv_quantized" not in q.flags


def test_periodic_noise_free_signal_is_not_quantized():
    k = np.arange(N)
    pv = 40 + 5 * np.sin(2 * np.pi * k / 16 + 0.3)  # 16 distinct values, irregularly spaced
    op = 50 + 5 * np.sin(2 * np.pi * (k - 2) / 16)
    q = assess_quality(_loop(pv, op))
    assert not ({"pv_quantized", "op_quantized"} & q.flags)


def test_swinging_door_like_straight_segments():
    pv, op, sp = _clean()
    k = np.arange(N)
    keep = k[::15]
    replay = np.interp(k, keep, pv[keep])  # archive stores every 15th point, replayed by interpolation
    q = assess_quality(_loop(replay, op, sp))
    assert "compressed" in q.flags and q.straight_share > 0.5


def test_deadband_held_values():
    pv, op, sp = _clean()
    held = pv.copy()
    band = 0.5 * pv.std()
    last = held[0]
    for i in range(N):  # exception reporting: store only moves larger than the deadband
        if abs(pv[i] - last) > band:
            last = pv[i]
        held[i] = last
    q = assess_quality(_loop(held, op, sp))
    assert "compressed" in q.flags or "pv_quantized" in q.flags
    assert q.hold_share > 0.5


def test_mv_copy_of_op():
    pv, op, sp = _clean()
    q = assess_quality(_loop(pv, op, sp, mv=op.copy()))
    assert "mv_copies_op" in q.flags
    q2 = assess_quality(_loop(pv, op, sp, mv=op + 3.0))  # offset copy: no lag, no stick either
    assert "mv_copies_op" in q2.flags


def test_mv_that_is_a_pi_output():
    pv, op, sp = _clean()
    rng = np.random.default_rng(1)
    other = np.roll(op, 5) + rng.normal(0, 0.5, N)  # the 'op' column is something else
    q = assess_quality(_loop(pv, other, sp, mv=op))
    assert "mv_like_output" in q.flags and q.mv_pi_r2 > 0.97
    assert any("Yokogawa" in w for w in q.warnings)


@pytest.mark.parametrize("lag", [0.2, 0.5, 0.8])
@pytest.mark.parametrize("noise", [0.0, 0.05])
def test_healthy_lagged_position_is_not_an_output(lag, noise):
    pv, op, sp = _clean()
    rng = np.random.default_rng(2)
    mv = np.empty(N)
    mv[0] = op[0]
    for i in range(1, N):  # a positioner with first-order lag, no friction
        mv[i] = lag * mv[i - 1] + (1 - lag) * op[i]
    mv = mv + rng.normal(0, noise, N)
    q = assess_quality(_loop(pv, op, sp, mv=mv))
    assert "mv_like_output" not in q.flags


def test_sticky_valve_position_is_not_an_output():
    pv, op, sp = _clean()
    mv = np.empty(N)
    mv[0] = op[0]
    band = 1.5
    for i in range(1, N):  # stick-slip: holds until OP has moved by the band, then jumps
        mv[i] = op[i] if abs(op[i] - mv[i - 1]) > band else mv[i - 1]
    q = assess_quality(_loop(pv, op, sp, mv=mv))
    assert not ({"mv_like_output", "mv_copies_op"} & q.flags)


def test_config_thresholds_are_used():
    pv, op, sp = _clean(n=400)
    assert "too_few_samples" not in assess_quality(_loop(pv, op, sp)).flags
    assert "too_few_samples" in assess_quality(_loop(pv, op, sp), QualityConfig(min_samples=500)).flags
    assert BLOCKING_FLAGS == {"too_few_samples", "pv_flat", "op_flat"}


@settings(max_examples=30, deadline=None)
@given(seed=st.integers(0, 2**31), n=st.integers(50, 600), nan_share=st.floats(0, 1),
       scale=st.sampled_from([1e-60, 1e-3, 1.0, 1e6]))
def test_never_raises_on_finite_or_nan_input(seed, n, nan_share, scale):
    rng = np.random.default_rng(seed)
    pv = scale * rng.normal(size=n)
    op = rng.choice([0.0, 100.0, 50.0], size=n) if seed % 3 == 0 else rng.normal(size=n)
    pv[rng.random(n) < nan_share] = np.nan
    mv = op.copy() if seed % 2 else None
    q = assess_quality(_loop(pv, op, mv=mv))
    assert all(isinstance(w, str) and w for w in q.warnings)
    assert 0.0 <= q.gap_share <= 1.0 and 0.0 <= q.saturation_share <= 1.0


@pytest.mark.parametrize("seed", [0, 1])
def test_mean_removed_op_is_flagged(seed):
    # an archive that stored OP with its mean removed (as in ISDB CHEM11): within -2..102,
    # yet centred on zero
    pv, op, sp = _clean(seed)
    q = assess_quality(_loop(pv, op - op.mean(), sp))
    assert "op_not_percent" in q.flags
    assert any("centred on 0" in w for w in q.warnings)
    assert "op_not_percent" not in assess_quality(_loop(pv, op, sp)).flags
