"""report_from_diagnosis: exactly the CONTRACT section 3 keys, JSON-safe."""

from __future__ import annotations

import json

import numpy as np
import pytest

from app.report import json_safe, plots_from_diagnosis, report_from_diagnosis
from engine.diagnose import DiagnoseConfig, diagnose
from engine.simulate import PI, simulate_loop, thesis_process
from engine.types import Loop
from engine.valves import Choudhury

CONTRACT = {
    "loop": None, "n": None, "ts": None, "verdict": None, "cause": None,
    "data_quality": ["warnings"], "oscillation": ["detected", "period"],
    "nonlinearity": ["ngi", "nli", "nonlinear"], "yamashita": ["rho1", "rho3", "pair"],
    "quantification": ["S_ellipse", "S_cluster", "S", "J"],
    "compensation": ["backlash_inverse", "knocker", "predicted"],
    "model_check": ["baseline", "findings", "final"],
}


def _report(with_mv=True, n=1500, full=True, plots=False):
    s = simulate_loop(thesis_process(), PI(0.15, 1.0), Choudhury(6.0, 4.0), n + 200, rng=0)
    loop = Loop(pv=s.pv[200:], op=s.op[200:], sp=s.sp[200:], mv=s.mv[200:] if with_mv else None, ts=1.0,
                name="TIC101")
    cfg = None if full else DiagnoseConfig(model_check=False, compensation=False)
    return report_from_diagnosis(diagnose(loop, cfg), plots=plots)


def test_contract_keys_and_json():
    r = _report()
    for k, sub in CONTRACT.items():
        assert k in r
        for s in sub or ():
            assert s in r[k], (k, s)
    assert set(r["compensation"]["backlash_inverse"]) == {"d_plus", "d_minus"}
    assert set(r["compensation"]["knocker"]) == {"a", "tau", "hk"}
    assert set(r["model_check"]["baseline"]) == {"model", "nrmse"}
    assert r["loop"] == "TIC101" and r["n"] == 1500
    assert r["verdict"] in ("stiction", "no_stiction", "inconclusive")
    # beside the contract: where S comes from
    assert r["quantification"]["S_source"] in ("identification", "ellipse_cluster", "stickslip_mv", "stickslip",
                                               "model_check", "mv_reversals", "pv_reversals")
    assert r["oscillation"]["swing_period"] is None  # a regular cycle, not an unconfirmed swing
    json.dumps(r, allow_nan=False)


def test_slow_swing_in_seconds():
    # 1.5 cycles of a 600-sample swing sampled at 2 s: no oscillation, a 1200 s swing. OP is the
    # integral of the error (a quarter cycle behind it), as a PI's integral action gives a slow
    # swing; OP in phase with the error would be averaging control, which linear_relation clears.
    t = np.arange(900)
    rng = np.random.default_rng(0)
    pv = 50 + 3 * np.sin(2 * np.pi * t / 600) + 0.1 * rng.standard_normal(t.size)
    op = 40 + 2 * np.cos(2 * np.pi * t / 600) + 0.1 * rng.standard_normal(t.size)
    r = report_from_diagnosis(diagnose(Loop(pv=pv, op=op, sp=np.full(t.size, 50.0), ts=2.0, name="LIC7"),
                                       DiagnoseConfig(model_check=False, compensation=False)))
    assert r["oscillation"]["detected"] is False
    assert r["oscillation"]["swing_period"] == pytest.approx(1200.0, rel=0.15)
    assert r["verdict"] == "inconclusive" and "at least 3 cycles" in r["reason"]
    # the same swing with OP in phase with the error (proportional action dominating): averaging
    # control, cleared by the linear relation whatever the swing's length
    op_p = 40 - 2 * np.sin(2 * np.pi * (t - 40) / 600) + 0.1 * rng.standard_normal(t.size)
    r = report_from_diagnosis(diagnose(Loop(pv=pv, op=op_p, sp=np.full(t.size, 50.0), ts=2.0, name="LIC7"),
                                       DiagnoseConfig(model_check=False, compensation=False)))
    assert r["verdict"] == "no_stiction" and "linear_relation" in r["reason"], r["reason"]


def test_plots_only_on_request():
    """The plot arrays are 98 % of a full report: without ``plots=True`` they are never built,
    and what is left is a few KB with every other key unchanged."""
    s = simulate_loop(thesis_process(), PI(0.15, 1.0), Choudhury(6.0, 4.0), 4000, rng=0)
    d = diagnose(s.to_loop(name="FIC9", with_mv=False))
    lean, full = report_from_diagnosis(d), report_from_diagnosis(d, plots=True)
    assert "plots" not in lean and set(full) - set(lean) == {"plots"}
    assert {k: v for k, v in full.items() if k != "plots"} == lean
    assert full["plots"] == plots_from_diagnosis(d)
    size = len(json.dumps(lean, allow_nan=False))
    assert size < 16_000 and 5 * size < len(json.dumps(full, allow_nan=False))


def test_plots_block():
    r = _report(with_mv=False, full=False, plots=True)
    p = r["plots"]
    assert {"phase", "bicoherence", "yamashita", "model_check", "evidence", "stickslip"} <= set(p)
    assert len(p["phase"]["op"]) <= 2000
    for e in p["evidence"]:
        assert set(e) == {"test", "value", "threshold", "says", "agrees", "reason"}
    if p["bicoherence"] is not None:
        m = p["bicoherence"]["map"]
        assert len(m) <= 64
    assert r["yamashita"]["pair"] == "op-pv"


def test_model_check_plots_align_op_residual_and_phase():
    """The dashboard's residual-against-OP and simulated phase plots need OP, PV, the
    baseline and the residual on one time grid: residual = measured - baseline PV, and
    OP is the loop's own OP on that grid."""
    s = simulate_loop(thesis_process(), PI(0.15, 1.0), Choudhury(6.0, 4.0), 1700, rng=0)
    loop = Loop(pv=s.pv[200:], op=s.op[200:], sp=s.sp[200:], ts=1.0, name="FIC7")
    mc = report_from_diagnosis(diagnose(loop), plots=True)["plots"]["model_check"]
    n = len(mc["t"])
    assert n > 100 and all(len(mc[k]) == n for k in ("op", "pv", "baseline", "final", "residual"))
    pv, base, res = (np.asarray(mc[k], float) for k in ("pv", "baseline", "residual"))
    assert np.allclose(res, pv - base, atol=1e-9)
    # OP on the check's grid is the loop's OP at the check's time stamps
    t = np.asarray(mc["t"], float)
    idx = np.rint((t - t[0]) / loop.ts).astype(int)
    assert np.allclose(mc["op"], loop.op[idx])


def test_json_safe_converts():
    out = json_safe({"a": np.float64("nan"), "b": np.arange(3), "c": (np.int64(2), np.inf), "d": np.bool_(True)})
    assert out == {"a": None, "b": [0, 1, 2], "c": [2, None], "d": True}


def test_degraded_loop_report_is_json():
    rng = np.random.default_rng(0)
    pv = rng.standard_normal(400)
    pv[::5] = np.nan
    d = diagnose(Loop(pv=pv, op=np.full(400, 50.0), ts=2.0, name="bad"))
    r = report_from_diagnosis(d)
    json.dumps(r, allow_nan=False)
    assert r["verdict"] in ("no_stiction", "inconclusive")
    assert r["quantification"]["S"] is None or isinstance(r["quantification"]["S"], float)


def _garbage(kind, n=800):
    rng = np.random.default_rng(1)
    if kind == "constant":
        return np.full(n, 5.0), np.full(n, 50.0)
    if kind == "absurd_scale":
        return 1e-60 * rng.standard_normal(n), 50 + np.cumsum(rng.standard_normal(n)) * 0.1
    if kind == "inf_sample":
        return np.r_[rng.standard_normal(n - 1), np.inf], rng.standard_normal(n)
    if kind == "mostly_nan":
        x = rng.standard_normal(n)
        x[rng.random(n) < 0.6] = np.nan
        return x, rng.standard_normal(n)
    return rng.standard_normal(n), np.full(n, np.nan)  # op all missing


@pytest.mark.parametrize("kind", ["constant", "absurd_scale", "inf_sample", "mostly_nan", "op_missing"])
def test_bad_inputs_give_a_report_never_a_crash(kind):
    pv, op = _garbage(kind)
    d = diagnose(Loop(pv=pv, op=op, ts=1.0, name=kind), DiagnoseConfig(model_check=False, compensation=False))
    r = report_from_diagnosis(d)
    json.dumps(r, allow_nan=False)
    assert r["verdict"] in ("no_stiction", "inconclusive")
    if kind == "absurd_scale":
        assert r["verdict"] == "inconclusive" and r["stickslip"]["pv_frozen"]


def test_no_compensator_suggested_for_a_loop_not_found_sticky():
    # A linear valve under an external sinusoidal load: the ellipse still has an
    # apparent width S, but no stiction verdict, so no backlash inverse from it.
    from engine.simulate import Sinusoid, fopdt
    from engine.valves import Linear

    s = simulate_loop(fopdt(1.0, 20.0, 5.0, 1.0), PI(1.0, 20.0, 1.0), Linear(), 2300, noise_var=0.01,
                      disturbances=(Sinusoid(1.0, 150.0),), rng=3)
    loop = Loop(pv=s.pv[300:], op=s.op[300:], sp=s.sp[300:], ts=1.0, name="FIC7")
    d = diagnose(loop, DiagnoseConfig(model_check=False, compensation=False))
    r = report_from_diagnosis(d)
    assert r["verdict"] != "stiction"
    assert r["compensation"]["backlash_inverse"] == {"d_plus": None, "d_minus": None}


def test_sticky_loop_gets_a_backlash_inverse_from_S():
    r = _report(with_mv=False, full=False)
    assert r["verdict"] == "stiction"
    S = r["quantification"]["S"]
    assert r["compensation"]["backlash_inverse"]["d_plus"] == pytest.approx(S / 2)
