"""The per-loop report of CONTRACT section 3, from a LoopDiagnosis, JSON-safe."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from engine.bicoherence import BicoherenceResult
from engine.diagnose import LoopDiagnosis
from engine.model_check import Finding, ModelCheck, ModelStep
from engine.stickslip import StickSlipResult

__all__ = ["report_from_diagnosis", "plots_from_diagnosis", "json_safe"]

MAX_POINTS = 2000
MAP_SIZE = 64
COMPENSATORS = ("none", "backlash_inverse", "knocker", "adaptive_inverse")


def json_safe(x: Any) -> Any:
    """numpy -> python, NaN/inf -> None, tuples -> lists, recursively."""
    if x is None or isinstance(x, (bool, str)):
        return x
    if isinstance(x, (np.bool_,)):
        return bool(x)
    if isinstance(x, (int, np.integer)):
        return int(x)
    if isinstance(x, (float, np.floating)):
        v = float(x)
        return v if math.isfinite(v) else None
    if isinstance(x, np.ndarray):
        if x.dtype.kind == "f":
            return _float_list(x)
        return json_safe(x.tolist())
    if isinstance(x, dict):
        return {str(k): json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple, set, frozenset)):
        return [json_safe(v) for v in x]
    return str(x)


def _float_list(a: np.ndarray) -> list:
    """A float array as nested lists with NaN/inf as None, without a per-element walk
    where everything is finite."""
    bad = ~np.isfinite(a)
    if not bad.any():
        return a.tolist()
    obj = a.astype(object)
    obj[bad] = None
    return obj.tolist()


def _down(a: np.ndarray | None, n: int = MAX_POINTS) -> list:
    if a is None:
        return []
    a = np.asarray(a, dtype=float).ravel()
    if a.size > n:
        a = a[np.linspace(0, a.size - 1, n).astype(int)]
    return _float_list(a)


def _compensation(d: LoopDiagnosis, half: float | None) -> dict:
    """The contract's compensation section; without advice the inverse from S alone.

    ``measured`` / ``simulated`` are engine.advise.CycleStats (var PV of the control error and
    var OP about their means, cycle amplitudes and period: the basis of the simulated rows),
    ``withheld`` why nothing is predicted (or null), ``controller_source`` the tuning's origin.
    """
    comp = d.compensation
    if comp is None:
        withheld = None
        if "compensation" in d.failures:
            withheld = f"no prediction: the compensation advice could not run ({d.failures['compensation']})"
        return {"backlash_inverse": {"d_plus": json_safe(half),
                                     "d_minus": json_safe(-half if half is not None else None)},
                "knocker": {"a": None, "tau": None, "hk": None}, "predicted": {}, "measured": None,
                "simulated": None, "withheld": withheld, "controller_source": None, "loop_model": None}
    bl, kn = comp.backlash_inverse, comp.knocker
    op_point = _operating_point(d)
    withheld = comp.withheld
    if withheld and comp.loop_model.controller_source == "identified":
        withheld += (f"; with POST /api/v1/loops/{d.loop.name}/tuning {{Kc, Ti, action}} or the what-if "
                     "panel's tuning fields")
    return {"backlash_inverse": {"d_plus": json_safe(bl.d_plus), "d_minus": json_safe(bl.d_minus)},
            "knocker": {"a": json_safe(kn.a), "tau": json_safe(kn.tau), "hk": json_safe(kn.hk)},
            "predicted": {k: {f: json_safe(v) for f, v in comp.predicted[k].as_dict().items()}
                          for k in COMPENSATORS if k in comp.predicted},
            "measured": json_safe(comp.measured.as_dict()), "simulated": json_safe(comp.simulated.as_dict()),
            "withheld": withheld, "controller_source": comp.loop_model.controller_source,
            # the loop model runs about PV = 0: this puts its PV back in the plant's units
            "operating_point": op_point,
            # the loop model the prediction simulated, for the what-if route (engine.advise.LoopModel)
            "loop_model": json_safe(comp.loop_model.to_dict()) if comp.loop_model is not None else None}


def _operating_point(d: LoopDiagnosis) -> dict:
    """The measured loop's operating point {pv: mean SP (mean PV without SP), op: mean OP}."""
    loop = d.loop
    ref = loop.sp if loop.sp is not None and np.isfinite(loop.sp).any() else loop.pv
    ref_arr, op_arr = np.asarray(ref, float), np.asarray(loop.op, float)
    return {"pv": json_safe(np.nanmean(ref_arr)) if np.isfinite(ref_arr).any() else None,
            "op": json_safe(np.nanmean(op_arr)) if np.isfinite(op_arr).any() else None}


def _finding(f: Finding) -> dict:
    return {"cause": f.cause, "evidence": f.evidence, "extension": f.extension,
            "nrmse_before": json_safe(f.nrmse_before), "nrmse_after": json_safe(f.nrmse_after),
            "gain": json_safe(f.gain)}


def _model(m: ModelStep | None) -> dict:
    if m is None:
        return {"model": None, "nrmse": None}
    return {"model": m.model, "nrmse": json_safe(m.nrmse)}


def _phase_plot(d: LoopDiagnosis) -> dict:
    loop, q, S = d.loop, d.quantification, reported_S(d)
    ellipse = None
    if q is not None and q.ellipse is not None:
        ell = q.ellipse
        ellipse = {"xc": json_safe(ell.xc), "yc": json_safe(ell.yc), "a": json_safe(ell.a),
                   "b": json_safe(ell.b), "alpha": json_safe(ell.alpha)}
    op_seg, pv_seg = (q.op_f, q.pv_f) if q is not None else (None, None)
    if op_seg is None or pv_seg is None or np.size(op_seg) == 0:
        op_seg, pv_seg = loop.op, loop.pv
    clusters = np.empty(0) if q is None or q.cluster_centres is None else np.asarray(q.cluster_centres, float)
    op_arr = np.asarray(op_seg, dtype=float)
    centre = float(np.nanmean(op_arr)) if np.isfinite(op_arr).any() else float("nan")
    return {"op": _down(op_seg), "pv": _down(pv_seg), "ellipse": ellipse,
            "clusters": json_safe(clusters.reshape(-1, 2)) if len(clusters) else [],
            # the band is the reported S about the mean OP; its source named (it may be wider
            # than the ellipse, which measures only the fundamental: issue 18)
            "S_band": json_safe([centre - S / 2, centre + S / 2]) if math.isfinite(S) else None,
            "S_band_S": json_safe(S) if math.isfinite(S) else None,
            "S_band_source": (d.S_source or None) if math.isfinite(S) else None}


def _bicoherence_plot(b: BicoherenceResult | None) -> dict | None:
    if b is None:
        return None
    m = np.asarray(b.bicoherence, dtype=float)
    fr = np.asarray(b.freqs, dtype=float)
    if m.ndim == 2 and m.shape[0] > MAP_SIZE:
        step = int(math.ceil(m.shape[0] / MAP_SIZE))
        m, fr = m[::step, ::step], fr[::step]
    return {"freqs": json_safe(fr), "map": json_safe(m),
            "peak": {"f1": json_safe(b.f1), "f2": json_safe(b.f2)},
            "ngi_threshold": json_safe(b.ngi_threshold), "nli_threshold": json_safe(b.nli_threshold)}


def _model_check_plot(mc: ModelCheck | None) -> dict | None:
    if mc is None:
        return None
    return {"t": _down(mc.t), "pv": _down(mc.pv), "baseline": _down(mc.baseline_sim),
            "final": _down(mc.final_sim), "residual": _down(mc.residual), "op": _down(mc.op),
            "spectrum": {"period_s": _down(mc.period_s), "power": _down(mc.power),
                         "peaks_s": json_safe(list(mc.peaks_s))},
            "steps": [{"model": s_.model, "nrmse": json_safe(s_.nrmse), "pv_sim": _down(s_.pv_sim)}
                      for s_ in mc.steps],
            "t_split": json_safe(mc.t_split)}


def plots_from_diagnosis(d: LoopDiagnosis) -> dict:
    """The dashboard's plot data of one diagnosed loop (``report["plots"]``): downsampled
    phase plot, bicoherence map, Yamashita counts, model-check series, evidence, episodes.

    Not in the report unless asked: it is 98 % of a full report's bytes, and only the
    dashboard and the HTML export draw it.
    """
    y = d.yamashita
    yam = None
    if y is not None:
        yam = {"counts": json_safe(y.counts), "rho1": json_safe(y.rho1), "rho3": json_safe(y.rho3),
               "threshold": json_safe(y.threshold)}
    evidence = [{"test": e.test, "value": json_safe(e.value), "threshold": json_safe(e.threshold),
                 "says": e.says, "agrees": bool(e.agrees), "reason": e.reason} for e in d.evidence]
    eps = []
    for ss in (d.stickslip_mv, d.stickslip):
        if ss is not None and ss.count:
            eps = [{"start": ep.start, "stop": ep.stop, "op_travel": json_safe(ep.op_travel),
                    "pv_jump": json_safe(ep.pv_jump)} for ep in ss.episodes]
            break
    return {"phase": _phase_plot(d), "bicoherence": _bicoherence_plot(d.bicoherence), "yamashita": yam,
            "model_check": _model_check_plot(d.model_check), "evidence": evidence,
            "stickslip": {"episodes": eps}}


def _stickslip_reason(d: LoopDiagnosis, ss: StickSlipResult | None) -> str | None:
    """The episodes' sentence as the verdict weighed it (the evidence row's
    reason carries why episodes did not count, e.g. chance holds)."""
    if ss is None:
        return None
    test = "stickslip_mv" if ss is d.stickslip_mv else "stickslip"
    rows = [e.reason for e in d.evidence if e.test == test]
    if rows and test == "stickslip_mv" and rows[0].startswith("valve position: "):
        return rows[0][len("valve position: "):]
    return rows[0] if rows else ss.reason


def reported_S(d: LoopDiagnosis) -> float:
    """The report's one S: NaN (null) on a loop judged free of stiction, where no stick band
    applies (the ellipse's width there is S_ellipse, reported as such)."""
    return d.S if d.verdict != "no_stiction" and math.isfinite(d.S) else float("nan")


def _S_unit(d: LoopDiagnosis) -> str:
    """The unit of S and J from the data: % of span only where OP is in 0-100 %."""
    flags = d.quality.flags if d.quality is not None else frozenset()
    return "op_units" if "op_not_percent" in flags else "%"


def _J(d: LoopDiagnosis) -> tuple[float, str | None]:
    """The report's one J and where it comes from (``LoopDiagnosis.J_source``); null on a
    loop judged free of stiction."""
    if d.verdict == "no_stiction" or not math.isfinite(d.J):
        return float("nan"), None
    return d.J, d.J_source or None


def _nonlinearity(bic: BicoherenceResult | None) -> dict:
    """NGI/NLI and the decision, with the test that made it: the quadratic test (NGI > 0
    and NLI > 0) or the 3 f0 (cubic) coupling (engine.bicoherence)."""
    if bic is None:
        return {"ngi": None, "nli": None, "nonlinear": None, "quadratic": None, "cubic": None,
                "tricoherence": None, "tricoherence_threshold": None, "decided_by": None}
    by = ("quadratic+cubic" if bic.quadratic and bic.cubic else "quadratic" if bic.quadratic
          else "cubic" if bic.cubic else None)
    return {"ngi": json_safe(bic.ngi), "nli": json_safe(bic.nli), "nonlinear": bool(bic.nonlinear),
            "quadratic": bool(bic.quadratic),
            "cubic": bool(bic.cubic) if bic.cubic_applicable else None,
            "tricoherence": json_safe(bic.harmonic_coupling) if bic.cubic_applicable else None,
            "tricoherence_threshold": json_safe(bic.harmonic_threshold) if bic.cubic_applicable else None,
            "decided_by": by}


def report_from_diagnosis(d: LoopDiagnosis, *, plots: bool = False) -> dict:
    """The CONTRACT section 3 report of one diagnosed loop.

    Parameters
    ----------
    d : LoopDiagnosis
        From :func:`engine.diagnose.diagnose`.
    plots : bool
        Add ``plots`` (:func:`plots_from_diagnosis`); without them the report is a few KB.

    Returns
    -------
    dict
        JSON-serialisable (NaN and inf as None, numpy as python) with every key
        of the contract, ``plots`` if asked, and ``evidence``,
        ``stickslip``, ``reason``, ``score``, ``failures`` beside them.
    """
    loop = d.loop
    osc, bic, yam, q, mc = d.oscillation, d.bicoherence, d.yamashita, d.quantification, d.model_check
    S = reported_S(d)
    J, J_source = _J(d)
    detected = bool(osc is not None and osc.detected)
    # A compensator is suggested only for a valve found sticky: on a healthy or
    # undecided loop a backlash inverse would add OP kicks to a valve that does
    # not need them (S there is the ellipse's apparent width, not a stick band).
    half = S / 2 if math.isfinite(S) and d.verdict == "stiction" else None
    ss = d.stickslip_mv if (d.stickslip_mv is not None and d.stickslip_mv.count) else d.stickslip
    report = {
        "loop": loop.name,
        "n": int(loop.n),
        "ts": json_safe(loop.ts),
        "verdict": d.verdict,
        "cause": d.cause,
        # P(stiction), calibrated (engine.probability); null where no evidence was weighed
        "probability": json_safe(getattr(d, "probability", None)),
        "data_quality": {"warnings": [str(w) for w in d.warnings]},
        # no period without a regular oscillation (issue 18: PAP7's 30.1 s beside "no regular oscillation")
        "oscillation": {"detected": detected,
                        "period": json_safe(osc.period) if detected and osc is not None else None,
                        # a swing too slow for the record to confirm (s), else null
                        "swing_period": json_safe((osc.swing_period_samples if osc is not None
                                                   else float("nan")) * loop.ts)},
        "nonlinearity": _nonlinearity(bic),
        "yamashita": {"rho1": json_safe(yam.rho1) if yam is not None else None,
                      "rho3": json_safe(yam.rho3) if yam is not None else None,
                      "pair": yam.pair if yam is not None else ("op-mv" if loop.mv is not None else "op-pv")},
        "quantification": {"S_ellipse": json_safe(q.S_ellipse) if q is not None else None,
                           "S_cluster": json_safe(q.S_cluster) if q is not None else None,
                           "S": json_safe(S), "J": json_safe(J),
                           "S_source": (d.S_source or None) if math.isfinite(S) else None,
                           "J_source": J_source,
                           # "%": of OP span; "op_units": OP is not 0-100 % (data_quality says so)
                           "unit": _S_unit(d)},
        "compensation": _compensation(d, half),
        "model_check": {"baseline": _model(mc.baseline if mc is not None else None),
                        "findings": [_finding(f) for f in mc.findings] if mc is not None else [],
                        "final": _model(mc.final if mc is not None else None),
                        # where the searched model still misses (test NRMSE > 0.5): why, else null
                        "unexplained": (mc.unexplained or None) if mc is not None else None},
        "reason": d.reason,
        "score": json_safe(d.score),
        # the verdict flips when one threshold moves by 10 % (engine.diagnose.marginal)
        "marginal": bool(d.marginal), "marginal_reasons": [str(r) for r in d.marginal_reasons],
        "evidence": [{"test": e.test, "value": json_safe(e.value), "threshold": json_safe(e.threshold),
                      "says": e.says, "weight": json_safe(e.weight), "agrees": bool(e.agrees),
                      "reason": e.reason} for e in d.evidence],
        "stickslip": {"count": int(ss.count) if ss is not None else 0,
                      "S": json_safe(ss.S) if ss is not None else None,
                      "pv_frozen": bool(d.stickslip is not None and d.stickslip.pv_frozen),
                      "on": "op-mv" if ss is d.stickslip_mv and ss is not None else "op-pv",
                      "reason": _stickslip_reason(d, ss)},
        "failures": {k: str(v) for k, v in d.failures.items()},
    }
    if plots:
        report["plots"] = plots_from_diagnosis(d)
    # Every value above went through json_safe / _float_list already.
    return report
