"""P(stiction) (engine.probability) and the verdict that follows it (engine.diagnose.decide)."""

from __future__ import annotations

import math

import numpy as np

from engine.diagnose import LoopState, decide, diagnose
from engine.evidence import DiagnoseConfig, Evidence
from engine.probability import (
    FEATURES,
    STICTION_MODEL,
    ProbabilityModel,
    features,
    stiction_probability,
)
from engine.simulate import PI, simulate_loop, thesis_process
from engine.types import Loop
from engine.valves import Choudhury, Linear

CFG = DiagnoseConfig(model_check=False, compensation=False)


def row(test: str, says: str, reason: str = "") -> Evidence:
    return Evidence(test, 1.0, 0.0, says, 1.0, reason)


def test_features_are_indicators_of_the_votes():
    f = features([row("yamashita", "stiction", "rho3 on op-mv"), row("horch_xcorr", "no_stiction")],
                 oscillating=True, swing=True)
    assert set(f) == set(FEATURES)
    assert f["yamashita_mv:stiction"] == 1 and f["yamashita_pv:stiction"] == 0
    assert f["horch_xcorr:no_stiction"] == 1 and f["oscillating"] == 1
    assert f["swing"] == 0  # a slow swing only counts without a regular oscillation


def test_the_calibrated_model_is_documented_and_sane():
    assert STICTION_MODEL.coef and set(STICTION_MODEL.coef) <= set(FEATURES)
    assert 0 < STICTION_MODEL.p_lo < 0.5 < STICTION_MODEL.p_hi < 1
    assert "development" in STICTION_MODEL.fitted_on
    # a direct observation of the valve raises P; a witness against lowers it
    base = stiction_probability([], oscillating=True, swing=False)
    assert stiction_probability([row("stickslip_mv", "stiction")], oscillating=True, swing=False) > base
    assert stiction_probability([row("linear_relation", "no_stiction")], oscillating=True, swing=False) < base


def test_verdict_follows_the_probability_thresholds():
    model = ProbabilityModel(intercept=0.0, coef={"area_ratio:stiction": 3.0, "area_ratio:no_stiction": -3.0},
                             p_lo=0.3, p_hi=0.7, fitted_on="test")
    state = LoopState(oscillating=True)
    for says, want in (("stiction", "stiction"), ("no_stiction", "no_stiction"), ("n/a", "inconclusive")):
        dec = decide((row("area_ratio", says),), CFG, state, model)
        assert dec.verdict == want and 0 <= dec.probability <= 1, dec
        assert f"{dec.probability:.2f}" in dec.reason
    # PV frozen: no probability, inconclusive whatever the votes
    dec = decide((row("area_ratio", "stiction"),), CFG, LoopState(oscillating=True, pv_frozen=True), model)
    assert dec.verdict == "inconclusive" and math.isnan(dec.probability)


def test_diagnose_reports_a_higher_probability_for_the_sticky_loop():
    def loop(valve, seed):
        sim = simulate_loop(thesis_process(), PI(0.15, 1.0), valve, 2000, noise_var=0.05, rng=seed)
        return Loop(pv=sim.pv, op=sim.op, sp=sim.sp, ts=1.0)

    sticky = [diagnose(loop(Choudhury(6.0, 4.0), s), CFG) for s in (0, 1)]
    healthy = [diagnose(loop(Linear(), s), CFG) for s in (0, 1)]
    assert min(d.probability for d in sticky) > max(d.probability for d in healthy)
    assert all(d.verdict == "stiction" and d.probability >= STICTION_MODEL.p_hi for d in sticky)


def test_no_probability_where_pv_is_frozen():
    op = 30 + np.linspace(0, 20, 1500)
    d = diagnose(Loop(pv=np.full(1500, 5.0), op=op, ts=1.0), CFG)
    assert d.verdict == "inconclusive" and math.isnan(d.probability)
