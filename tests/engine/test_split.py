"""Tests of engine.split and of the split's use: the test part is read for the reported scores only.

The perturbation tests replace the test part of a simulated loop (the
closed-loop generator of tests/engine/test_model_check.py, independent of
the code under test) by noise and require every fitted parameter and every
chosen cause to stay exactly as it was, and the reported NRMSE to move.
"""

from __future__ import annotations

import dataclasses

import numpy as np
import pytest

from engine.errors import InputError, InsufficientData
from engine.evidence import DiagnoseConfig, model_slip_evidence
from engine.identify import identify_hammerstein
from engine.model_check import Finding, ModelCheck, check_model
from engine.split import Split, make_split
from engine.types import Loop
from tests.engine.test_model_check import HIDDEN, N, _loop, closed_loop, setpoint_steps

# --------------------------------------------------------------------------- Split itself


def test_the_rule_is_70_percent_fit_and_validation_then_30_percent_test():
    s = make_split(1000)
    assert (s.fit_stop, s.validation_stop, s.n) == (525, 700, 1000)
    x = np.arange(1000)
    assert s.fit_of(x).tolist() == list(range(525))
    assert s.validation_of(x).tolist() == list(range(525, 700))
    assert s.test_of(x).tolist() == list(range(700, 1000))
    assert s.train_of(x).tolist() == list(range(700))
    # the parts tile the record in time order, whatever its length
    for n in (40, 333, 4001, 86400):
        s = make_split(n)
        parts = np.r_[s.fit_of(np.arange(n)), s.validation_of(np.arange(n)), s.test_of(np.arange(n))]
        assert parts.tolist() == list(range(n))
        assert abs(s.validation_stop - 0.7 * n) <= 1
        assert abs(s.fit_stop - 0.525 * n) <= 1


def test_slicing_works_on_the_last_axis():
    s = make_split(100)
    X = np.arange(300).reshape(3, 100)
    assert s.test_of(X).shape == (3, 30)
    assert (s.test_of(X)[1] == X[1, 70:]).all()


def test_decimation_keeps_every_sample_in_its_part():
    for n in (997, 1000, 4003):
        s = make_split(n)
        for q in range(1, 9):
            d = s.decimated(q)
            assert d.n == len(range(0, n, q))
            full = np.arange(n)[::q]
            for part in ("fit", "validation", "test"):
                lo, hi = getattr(s, part).start, getattr(s, part).stop
                got = getattr(d, part + "_of")(full)
                assert ((got >= lo) & (got < hi)).all()
            assert d.fit_of(full).size + d.validation_of(full).size + d.test_of(full).size == d.n


def test_invalid_splits_name_the_problem():
    with pytest.raises(InsufficientData, match="too short"):
        make_split(3)
    with pytest.raises(InputError, match="train_fraction"):
        make_split(1000, train_fraction=1.2)
    with pytest.raises(InputError, match="validation_fraction"):
        make_split(1000, validation_fraction=0.0)
    with pytest.raises(InputError, match="fit_stop < validation_stop"):
        Split(n=100, fit_stop=80, validation_stop=60)
    with pytest.raises(InputError, match="over 100 samples"):
        make_split(100).fit_of(np.zeros(99))
    with pytest.raises(InputError, match="decimation"):
        make_split(100).decimated(0)
    with pytest.raises(InputError, match="split is over"):
        check_model(_loop(process="fopdt", seed=0), 4.0, split=make_split(999))


# --------------------------------------------------------------------------- the perturbation


def _perturbed(loop: Loop, split: Split, seed: int) -> Loop:
    """The loop with its test part replaced by noise (PV and OP)."""
    rng = np.random.default_rng(seed)
    pv, op = loop.pv.copy(), loop.op.copy()
    m = split.test_of(pv).size
    pv[split.test] = np.nanmean(pv) + 3.0 * np.nanstd(pv) * rng.standard_normal(m)
    op[split.test] = np.clip(50.0 + 20.0 * rng.standard_normal(m), 0.0, 100.0)
    mv = None if loop.mv is None else loop.mv.copy()
    if mv is not None:
        mv[split.test] = np.clip(50.0 + 20.0 * rng.standard_normal(m), 0.0, 100.0)
    return Loop(pv=pv, op=op, mv=mv, ts=loop.ts, name=loop.name)


def _fitted(mc: ModelCheck) -> dict:
    """Everything the model check estimated or chose (not the test scores)."""
    return dict(S=mc.S, J=mc.J, K=mc.K, tau=mc.tau, theta=mc.theta, process=mc.process,
                decimation=mc.decimation, limit_cycle_s=mc.limit_cycle_s,
                causes=[f.cause for f in sorted(mc.findings, key=lambda f: -f.gain_validation)],
                # findings are listed by test gain (the reported order): compare by the chosen one
                gain_validation=sorted((f.gain_validation for f in mc.findings), reverse=True),
                models=[s.model for s in mc.steps],
                nrmse_validation=[s.nrmse_validation for s in mc.steps],
                fit_part_sim=[s.pv_sim[: mc.t.searchsorted(mc.t_validation)] for s in mc.steps])


#: a slip jump, a load, a lattice, a dead-band and a swinging-door archive, a drifting band
PERTURBED = [HIDDEN[i] for i in (0, 4, 7, 13, 16, 18, 20)]


@pytest.mark.parametrize("case", PERTURBED, ids=[f"{c}-{k['process']}-{k.get('seed', 0)}" for c, k in PERTURBED])
def test_replacing_the_test_part_moves_the_reported_scores_only(case):
    cause, kw = case
    kw = dict(kw)
    S_given = kw.pop("S_given", kw.get("S", 4.0))
    loop = _loop(**kw)
    split = make_split(loop.n)
    a = check_model(loop, S_given, split=split)
    b = check_model(_perturbed(loop, split, seed=1), S_given, split=split)
    assert a.findings, "the hidden effect must be found for the test to mean anything"
    fa, fb = _fitted(a), _fitted(b)
    for k in fa:
        if k == "fit_part_sim":
            for x, y in zip(fa[k], fb[k], strict=True):
                np.testing.assert_array_equal(x, y)
        else:
            assert fa[k] == fb[k], k
    # the reported scores read the test part: they move
    assert a.baseline.nrmse != b.baseline.nrmse
    assert [f.gain for f in a.findings] != [f.gain for f in b.findings]


def test_identification_reads_the_test_part_for_its_score_only():
    cause, kw = HIDDEN[0]  # a slip jump on the thesis process
    loop = _loop(**kw)
    split = make_split(loop.n)
    other = _perturbed(loop, split, seed=2)
    a = identify_hammerstein(loop.op, loop.pv, 1.0, S0=5.0, split=split)
    b = identify_hammerstein(other.op, other.pv, 1.0, S0=5.0, split=split)
    for k in ("S", "J", "K", "tau", "theta", "num", "den", "delay", "bias", "decimation"):
        assert getattr(a, k) == getattr(b, k), k
    np.testing.assert_array_equal(a.cost, b.cost)
    assert a.nrmse != b.nrmse
    # and the slip is still found from the fit part alone (hidden J = 3, S = 5)
    assert a.J > 1.0


def test_identification_without_a_split_still_reads_the_whole_record():
    cause, kw = HIDDEN[0]
    loop = _loop(**kw)
    other = _perturbed(loop, make_split(loop.n), seed=2)
    a = identify_hammerstein(loop.op, loop.pv, 1.0, S0=5.0)
    b = identify_hammerstein(other.op, other.pv, 1.0, S0=5.0)
    assert (a.S, a.J, a.K) != (b.S, b.J, b.K)


def test_the_slip_vote_reads_the_validation_gain():
    cfg = DiagnoseConfig()
    mc = check_model(_loop(process="fopdt", seed=0), 4.0)
    g = cfg.model_slip_min_gain

    def with_slip(gain: float, gain_validation: float) -> ModelCheck:
        f = Finding("slip_jump", "a jump", "J freed", 0.5, 0.5 * (1 - gain), gain, gain_validation)
        return dataclasses.replace(mc, findings=(f,))

    assert model_slip_evidence(with_slip(0.0, g + 0.2), ctrl_phase=-70.0, cfg=cfg) is not None
    assert model_slip_evidence(with_slip(g + 0.5, g - 0.05), ctrl_phase=-70.0, cfg=cfg) is None


# --------------------------------------------------------------------------- the perturbation through diagnose


def _diagnosed(d) -> dict:
    """What diagnose fitted for the model check and the identification: S and J,
    where S came from, and the model check's own estimates and choices."""
    assert d.model_check is not None, "the model check must run for the test to mean anything"
    return dict(S=d.S, J=d.J, S_source=d.S_source,
                **{f"model_check.{k}": v for k, v in _fitted(d.model_check).items()})


#: loops diagnose sends through the seed quantification, the identification and the
#: model check: sticky valves with and without a slip on three processes, a sticky
#: valve under a load; and a sticky valve under setpoint steps without a regular
#: cycle, whose S comes from the stuck-then-slip episodes of PV, or, with the valve
#: position given, from MV's reversals (engine.identify.identify_valve)
STEPS = dict(process="thesis", tuning=1, S=3.0, sp_range=(-5, 5), every=500, seed=5)
DIAGNOSED = ([(c, k, False) for c, k in (HIDDEN[i] for i in (0, 1, 3, 4))]
             + [("stickslip", STEPS, False), ("stickslip_mv", STEPS, True)])


def _diagnosed_loop(kw: dict, with_mv: bool) -> Loop:
    if not with_mv:
        return _loop(**kw)
    kw = dict(kw)
    sp = setpoint_steps(N, *kw.pop("sp_range"), kw.pop("every"), kw["seed"])
    op, pv, mv = closed_loop(sp=sp, **kw)
    return Loop(pv=pv, op=op, mv=mv, ts=1.0, name="sim")


@pytest.mark.parametrize("case", DIAGNOSED, ids=[f"{c}-{k['process']}-{k.get('seed', 0)}" + ("-mv" if m else "")
                                                 for c, k, m in DIAGNOSED])
def test_diagnose_fits_nothing_on_the_test_part(case):
    """The seed S (ellipse/cluster, its period and filter band), the stick-slip
    fallback, the identification and the model check all read the fit part:
    noise in the test part moves the reported NRMSE and gains only."""
    from engine.diagnose import diagnose

    cause, kw, with_mv = case
    kw = {k: v for k, v in kw.items() if k != "S_given"}
    loop = _diagnosed_loop(kw, with_mv)
    split = make_split(loop.n)
    a = diagnose(loop)
    b = diagnose(_perturbed(loop, split, seed=3))
    fa, fb = _diagnosed(a), _diagnosed(b)
    for k in fa:
        if k.endswith("fit_part_sim"):
            for x, y in zip(fa[k], fb[k], strict=True):
                np.testing.assert_array_equal(x, y)
        else:
            assert fa[k] == fb[k], k
    # the path the case is for was taken
    # (with the valve position given, S is read off OP and MV at its reversals;
    # without it the stuck phases seed the identification, which measures the band)
    expected = {"stickslip": ("identification",), "stickslip_mv": ("mv_reversals",)}
    assert np.isfinite(a.S) and a.S_source in expected.get(cause, ("ellipse_cluster", "identification"))
    assert a.model_check.baseline.nrmse != b.model_check.baseline.nrmse
