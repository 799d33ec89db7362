"""Valve stiction models (engine.valves): properties, patterns, kernels, bad input."""

from __future__ import annotations

import numba
import numpy as np
import pytest
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from engine.errors import InputError
from engine.valves import (
    MODEL_NAMES,
    Choudhury,
    Kano,
    Karnopp,
    Linear,
    Stenman,
    TwoLayerBinaryTree,
    model_from_name,
    valve_init,
    valve_step,
)
from tests.engine.strategies import (
    SJ_FAMILIES,
    op_series,
    ramp_then_wander,
    sinusoid,
    sj_model,
    stiction_SJ,
    valve_models,
)

FAST = settings(max_examples=25, deadline=None,
                suppress_health_check=[HealthCheck.too_slow, HealthCheck.data_too_large])
#: Data-driven models land exactly; the physical model lags by its viscous term.
TOL = {"choudhury": 1e-9, "kano": 1e-9, "tlbt": 1e-9, "karnopp": 0.05}


# --- properties on every model ------------------------------------------------


@FAST
@given(model=valve_models(), op=op_series())
def test_output_stays_in_span(model, op):
    mv = model.response(op)
    assert mv.shape == op.shape
    assert np.all(np.isfinite(mv))
    assert mv.min() >= 0.0 and mv.max() <= 100.0


@FAST
@given(family=st.sampled_from(("stenman",) + SJ_FAMILIES), SJ=stiction_SJ(S_lo=1.0, S_hi=15.0),
       u_rev=st.floats(55.0, 75.0), data=st.data())
def test_stuck_valve_does_not_move_inside_the_band(family, SJ, u_rev, data):
    # the valve rises with the input, then the input reverses and wanders strictly
    # inside (u_rev - S, u_rev) without pausing: the valve must not move.
    S, J = SJ
    if family == "karnopp":
        J = min(J, S)
    model = Stenman(d=S) if family == "stenman" else sj_model(family, S, J)
    k = data.draw(st.integers(5, 40))
    frac = data.draw(st.lists(st.floats(0.02, 0.98), min_size=k, max_size=k, unique=True))
    wander = u_rev - S * np.asarray(frac)
    # no two equal consecutive samples (a pause is a different case for Choudhury)
    wander = wander[np.concatenate([[True], np.diff(wander) != 0])]
    wander = wander[wander != u_rev]
    op = ramp_then_wander(20.0, u_rev, 200, wander)
    mv = model.response(op)
    r = 199  # the reversal sample
    start = r + (2 if family == "karnopp" else 1)  # the physical stem needs a sample to stop
    held = mv[start:]
    assert held.max() - held.min() <= 1e-9
    if family != "stenman":
        # it was moving just before the reversal (the ramp overcame static friction)
        assert mv[r] - mv[r - 20] > 0


@FAST
@given(family=st.sampled_from(("stenman",) + SJ_FAMILIES), S=st.floats(0.5, 12.0),
       amp=st.floats(15.0, 40.0), period=st.floats(30.0, 200.0))
def test_J_equal_S_leaves_no_offset_once_the_valve_slips(family, S, amp, period):
    model = Stenman(d=S) if family == "stenman" else sj_model(family, S, S)
    op = sinusoid(n=500, period=period, amp=amp)
    mv = model.response(op)
    moved = np.flatnonzero(np.abs(np.diff(mv)) > 1e-6) + 1
    if family == "karnopp":
        # the physical stem may be in mid-jump at the sample it breaks away: judge it
        # from the next sample on, while it keeps moving the same way
        dmv = np.diff(mv, prepend=mv[0])
        moved = moved[np.isin(moved - 1, moved)]
        moved = moved[np.sign(dmv[moved]) == np.sign(dmv[moved - 1])]
    assert moved.size > 0
    tol = TOL.get(family, 1e-9)
    if family == "karnopp":
        # a moving stem lags by its viscous time constant Fv / k times its speed
        # (plus what is left of the slip transient one sample on)
        tol = 0.05 + 2.0 * (model.Fv / model.k) * np.max(np.abs(np.diff(op))) / model.ts
    assert np.max(np.abs(mv[moved] - op[moved])) <= tol


@FAST
@given(family=st.sampled_from(("choudhury", "kano", "tlbt")), SJ=stiction_SJ("overshoot", S_hi=8.0),
       amp=st.floats(20.0, 30.0), period=st.floats(40.0, 200.0), phase=st.floats(0.0, 6.28))
def test_J_above_S_overshoots(family, SJ, amp, period, phase):
    S, J = SJ
    op = sinusoid(n=600, period=period, amp=amp, phase=phase)
    mv = sj_model(family, S, J).response(op)
    settled = slice(int(period) + 1, None)  # after the first cycle
    over = (J - S) / 2.0
    # the valve travels beyond the input at both ends of its stroke
    assert mv[settled].max() >= op[settled].max() + over - 1e-9
    assert mv[settled].min() <= op[settled].min() - over + 1e-9


# --- the four patterns (thesis 3.3, Choudhury et al. 2005) --------------------


def _pattern_figures(model, amp=20.0, period=601.0):
    op = sinusoid(n=1500, period=period, amp=amp)
    mv = model.response(op)
    cut = int(period) + 1  # drop the first cycle
    op, mv = op[cut:], mv[cut:]
    offset_top = mv.max() - op.max()  # < 0 undershoot, 0 no offset, > 0 overshoot
    # slip jump beyond the input step; the slip comes up to one input step after
    # the threshold is crossed, so it may read short by up to that step
    jump = np.max(np.abs(np.diff(mv)) - np.abs(np.diff(op)))
    return offset_top, jump, np.max(np.abs(np.diff(op)))


@settings(max_examples=10, deadline=None)
@given(family=st.sampled_from(SJ_FAMILIES), pattern=st.sampled_from(
    ("deadband", "undershoot", "no_offset", "overshoot")), data=st.data())
def test_four_patterns_appear(family, pattern, data):
    if family == "karnopp" and pattern == "overshoot":
        return  # J > S needs Fc < 0: not a physical valve (documented)
    S, J = data.draw(stiction_SJ(pattern, S_lo=2.0, S_hi=8.0))
    offset, jump, du = _pattern_figures(sj_model(family, S, J))
    tol = TOL[family] + 0.01
    if pattern == "deadband":
        assert offset == pytest.approx(-S / 2, abs=tol)
        assert jump <= tol  # no slip jump
        return
    assert J - du - tol <= jump <= J + tol
    if pattern == "undershoot":
        assert offset == pytest.approx(-(S - J) / 2, abs=tol) and offset < 0
    elif pattern == "no_offset":
        assert offset == pytest.approx(0.0, abs=tol)
    else:
        assert offset == pytest.approx((J - S) / 2, abs=tol) and offset > 0


@settings(max_examples=15, deadline=None)
@given(family=st.sampled_from(SJ_FAMILIES), SJ=stiction_SJ(S_lo=1.0, S_hi=10.0))
def test_band_and_jump_measured_on_a_slow_triangle_equal_S_and_J(family, SJ):
    # hidden (S, J): a slow triangle wave reveals them as the input travel after
    # the reversal before the valve moves (S) and the jump it then makes (J)
    S, J = SJ
    if family == "karnopp":
        J = min(J, S)
    step = 0.02
    up = np.arange(30.0, 70.0 + step / 2, step)
    op = np.concatenate([up, up[::-1][1:]])
    mv = sj_model(family, S, J).response(op)
    r = up.shape[0] - 1
    moved = np.flatnonzero(np.abs(np.diff(mv[r:])) > 1e-6)
    m = r + moved[0] + 1  # first sample the valve moves after the reversal
    band_measured = op[r] - op[m]
    jump_measured = abs(mv[m] - mv[m - 1]) - step
    tol = step + TOL[family] + 0.02
    assert band_measured == pytest.approx(S, abs=tol)
    assert jump_measured == pytest.approx(J, abs=tol)


# --- vectorised == scalar, closed-loop kernels -------------------------------


@settings(max_examples=15, deadline=None)
@given(family=st.sampled_from(("stenman",) + SJ_FAMILIES), k=st.integers(2, 6), op=op_series(),
       data=st.data())
def test_vectorised_response_equals_k_scalar_runs(family, k, op, data):
    pairs = [data.draw(stiction_SJ(S_lo=0.0)) for _ in range(k)]
    S = np.array([p[0] for p in pairs])
    J = np.array([p[1] for p in pairs])
    if family == "karnopp":
        J = np.minimum(J, S)
    many = model_from_name(family, S, J)
    out = many.response(op)
    assert out.shape == (k, op.shape[0])
    for i in range(k):
        one = model_from_name(family, float(S[i]), float(J[i]))
        np.testing.assert_array_equal(out[i], one.response(op))
    # one input row per candidate, and initial positions per candidate
    rows = np.stack([op[::-1]] * k)
    mv0 = np.linspace(10.0, 90.0, k)
    out2 = many.response(rows, mv0=mv0)
    for i in range(k):
        one = model_from_name(family, float(S[i]), float(J[i]))
        np.testing.assert_array_equal(out2[i], one.response(op[::-1], mv0=mv0[i]))


@settings(max_examples=10, deadline=None)
@given(model=valve_models(), op=op_series(n_max=120))
def test_valve_step_reproduces_response(model, op):
    # the scalar kernels the closed-loop simulator calls, one sample at a time
    p = model.packed_params()[0]
    state = np.zeros(model.n_state)
    y = [valve_init(model.kernel_id, p, state, op[0])]
    for u in op[1:]:
        y.append(valve_step(model.kernel_id, p, state, u))
    np.testing.assert_array_equal(np.array(y), model.response(op))
    assert state[0] == y[-1]


@numba.njit(cache=False)
def _loop_in_numba(kid, params, n_state, op):
    state = np.zeros(n_state)
    out = np.empty(op.shape[0])
    out[0] = valve_init(kid, params, state, op[0])
    for j in range(1, op.shape[0]):
        out[j] = valve_step(kid, params, state, op[j])
    return out


def test_valve_step_is_callable_from_compiled_code():
    op = sinusoid(n=300)
    for model in (Choudhury(S=4.0, J=2.0), Kano(S=3.0, J=5.0), Karnopp.from_SJ(3.0, 1.0)):
        got = _loop_in_numba(model.kernel_id, model.packed_params()[0], model.n_state, op)
        np.testing.assert_array_equal(got, model.response(op))


def test_shapes_and_scalar_outputs():
    op = sinusoid(n=50)
    assert Choudhury(S=2.0, J=1.0).response(op).shape == (50,)
    assert Choudhury(S=np.array([1.0, 2.0, 3.0]), J=1.0).response(op).shape == (3, 50)
    assert Choudhury(S=2.0, J=1.0).response(np.stack([op, op])).shape == (2, 50)
    assert Linear().packed_params().shape == (1, 1)
    assert Kano(S=np.array([1.0, 2.0]), J=np.array([0.5, 0.5])).packed_params().tolist() == [
        [1.0, 0.5], [2.0, 0.5]]
    assert Choudhury(S=2.0, J=1.0).n_candidates is None
    assert Choudhury(S=np.arange(4.0), J=1.0).n_candidates == 4


def test_mv0_starts_the_valve_stuck_there():
    op = np.full(30, 50.0)
    for model in (Choudhury(S=4.0, J=2.0), Kano(S=4.0, J=2.0), TwoLayerBinaryTree(3.0, 1.0),
                  Stenman(d=4.0), Karnopp.from_SJ(4.0, 2.0)):
        mv = model.response(op, mv0=48.5)
        np.testing.assert_allclose(mv, 48.5)


def test_zero_stiction_models_follow_the_input():
    op = np.clip(sinusoid(n=300, amp=60.0), 0, 100)
    for model in (Linear(), Stenman(0.0), Kano(0.0, 0.0), TwoLayerBinaryTree(0.0, 0.0)):
        np.testing.assert_allclose(model.response(op), op, atol=1e-12)
    np.testing.assert_allclose(Karnopp(Fs=0.0, Fc=0.0).response(op), op, atol=0.1)


def test_kano_and_two_layer_binary_tree_agree():
    # thesis eq. 3.6, 3.7 map one onto the other; for deterministic input they coincide
    rng = np.random.default_rng(7)
    op = 50 + np.cumsum(rng.normal(0, 1.0, 2000))
    for S, J in ((4.0, 0.0), (4.0, 2.0), (3.0, 3.0), (2.0, 5.0)):
        np.testing.assert_array_equal(Kano(S, J).response(op),
                                      model_from_name("tlbt", S, J).response(op))


def test_table_3_1_physical_valve_relates_forces_to_S_and_J():
    v = Karnopp()
    assert (v.M, v.Fs, v.Fc, v.Fv, v.k, v.A, v.p_span) == (1.36, 1750.0, 1250.0, 612.0,
                                                           52500.0, 0.0645, 68950.0)
    # k / A is the thesis's calibration factor 807692 Pa/m (Table 3.1 rounds A:
    # 52500 / 0.0645 = 813953, 52500 / 0.065 = 807692)
    assert v.k / v.A == pytest.approx(807692, rel=0.01)
    assert v.S == pytest.approx(100 * 3000 / (0.0645 * 68950))
    assert v.J == pytest.approx(100 * 500 / (0.0645 * 68950))
    back = Karnopp.from_SJ(v.S, v.J)
    assert back.Fs == pytest.approx(1750.0) and back.Fc == pytest.approx(1250.0)


def test_karnopp_is_stable_for_coarse_and_fine_substeps():
    op = sinusoid(n=400, amp=45.0)
    one = Karnopp.from_SJ(6.0, 2.0, substeps=1).response(op)
    default = Karnopp.from_SJ(6.0, 2.0).response(op)
    fine = Karnopp.from_SJ(6.0, 2.0, substeps=400).response(op)
    # implicit spring and viscous terms: even one sub-step per sample stays bounded
    for mv in (one, default, fine):
        assert np.all(np.isfinite(mv)) and mv.min() >= 0 and mv.max() <= 100
    # a single sub-step may finish a slip jump one sample late; otherwise they agree
    assert np.median(np.abs(one - fine)) < 0.05
    assert np.max(np.abs(default - fine)) < 0.5


def test_model_from_name_mappings():
    assert isinstance(model_from_name("stenman", 3.0, 1.0), Stenman)
    assert model_from_name("stenman", 3.0, 1.0).d == 3.0
    t = model_from_name("TLBT", 6.0, 4.0)
    assert (t.fS, t.fD, t.S, t.J) == (5.0, 1.0, 6.0, 4.0)
    c = model_from_name("choudhury", 6.0, 4.0)
    assert isinstance(c, Choudhury) and (c.S, c.J) == (6.0, 4.0)
    assert isinstance(model_from_name("kano", 6.0, 4.0), Kano)
    kp = model_from_name("karnopp", 6.0, 4.0)
    assert kp.S == pytest.approx(6.0) and kp.J == pytest.approx(4.0)
    arr = model_from_name("tlbt", np.array([2.0, 4.0]), 1.0)
    assert arr.n_candidates == 2
    assert set(MODEL_NAMES) == {"stenman", "choudhury", "kano", "tlbt", "karnopp"}


# --- bad input ------------------------------------------------------------------


@pytest.mark.parametrize("make", [
    lambda: Choudhury(S=-1.0, J=0.0),
    lambda: Kano(S=1.0, J=float("nan")),
    lambda: Choudhury(S=np.ones((2, 2)), J=0.0),
    lambda: Choudhury(S=np.ones(3), J=np.ones(4)),
    lambda: Stenman(d=-0.1),
    lambda: TwoLayerBinaryTree(fS=1.0, fD=2.0),
    lambda: Karnopp(Fs=100.0, Fc=200.0),
    lambda: Karnopp(M=0.0),
    lambda: Karnopp(substeps=0),
    lambda: model_from_name("karnopp", 2.0, 3.0),
    lambda: model_from_name("lugre", 2.0, 1.0),
])
def test_bad_parameters_raise_input_error(make):
    with pytest.raises(InputError):
        make()


@pytest.mark.parametrize("op, mv0", [
    (np.ones((2, 2, 2)), None),
    (np.array([1.0, np.nan, 2.0]), None),
    (np.array([]), None),
    (np.ones(10), np.ones(3)),
])
def test_bad_input_series_raise_input_error(op, mv0):
    with pytest.raises(InputError):
        Choudhury(S=np.ones(2), J=0.5).response(op, mv0=mv0)


def test_mismatched_candidate_rows_raise_input_error():
    with pytest.raises(InputError, match="rows"):
        Choudhury(S=np.ones(3), J=0.5).response(np.ones((2, 10)))


@pytest.mark.parametrize("seed", range(6))
def test_choudhury_paths_equal_one_valve_step_per_sample(seed):
    # the register-held run of the Choudhury kernel (Choudhury.response, the identification's
    # valve paths) must give engine.valves.valve_step's positions exactly, sample by sample,
    # on noisy OP that sticks and slips, saturates at the span and repeats values
    from engine.identify import _valve_paths
    from engine.valves import KERNEL_CHOUDHURY, valve_init, valve_step

    rng = np.random.default_rng(seed)
    n = 3000
    op = 50 + np.cumsum(rng.normal(0, 0.6, n)) + 8 * np.sin(np.arange(n) / 40)
    op = np.round(op, 1) if seed % 2 else op
    op[200:260] = op[199]  # OP at rest: the slope's sign 0
    S, J = 1.0 + seed, 0.4 * seed
    ref = np.empty(n)
    p, st = np.array([S, J]), np.zeros(8)
    ref[0] = valve_init(KERNEL_CHOUDHURY, p, st, op[0])
    for t in range(1, n):
        ref[t] = valve_step(KERNEL_CHOUDHURY, p, st, op[t])
    assert np.ptp(ref) > 0 and np.mean(np.diff(ref) == 0) > 0.2  # it moves and it sticks
    assert np.array_equal(np.asarray(Choudhury(S, J).response(op)).ravel(), ref)
    paths = _valve_paths(op, np.array([S]), np.array([J]), np.zeros(1), float(n - 1), 0, KERNEL_CHOUDHURY)
    assert np.array_equal(paths[0], ref)


@pytest.mark.parametrize("seed", range(4))
def test_valve_burn_in_is_where_other_start_states_stop_mattering(seed):
    # valves stuck just after moving up / down at the record's start follow the reference
    # path exactly from the burn-in sample on (the exact-merge property of the burn-in);
    # a sizeable band on a slow noisy OP keeps them apart for a while first
    from engine.identify import _valve_paths, valve_burn_in
    from engine.valves import KERNEL_CHOUDHURY

    rng = np.random.default_rng(10 + seed)
    n = 4000
    op = 50 + 10 * np.sin(np.arange(n) / 60.0) + np.cumsum(rng.normal(0, 0.2, n))
    S, J = 3.0 + seed, 0.5 * seed
    ref, lo = valve_burn_in(op, S, J, cap=n // 2)
    assert 0 < lo < n // 2
    for init in (1, -1):
        alt = _valve_paths(op, np.array([S]), np.array([J]), np.zeros(1), float(n - 1), init, KERNEL_CHOUDHURY)[0]
        assert np.array_equal(alt[lo:], ref[lo:])
    assert np.array_equal(ref, _valve_paths(op, np.array([S]), np.array([J]), np.zeros(1), float(n - 1), 0,
                                            KERNEL_CHOUDHURY)[0])
