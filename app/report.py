"""The per-loop report of CONTRACT section 3, from a LoopDiagnosis, JSON-safe."""

from __future__ import annotations

import math
from typing import Any

import numpy as np

from engine.diagnose import LoopDiagnosis

__all__ = ["report_from_diagnosis", "json_safe"]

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


def _g(obj: Any, name: str, default: Any = None) -> Any:
    if obj is None:
        return default
    if isinstance(obj, dict):
        return obj.get(name, default)
    return getattr(obj, name, default)


def _down(a: Any, n: int = MAX_POINTS) -> list:
    if a is None:
        return []
    a = np.asarray(a, dtype=float).ravel()
    if a.size > n:
        a = a[np.linspace(0, a.size - 1, n).astype(int)]
    return _float_list(a)


def _predicted(comp: Any) -> dict:
    pred = _g(comp, "predicted", None) or {}
    out = {}
    for k in COMPENSATORS:
        p = _g(pred, k)
        if p is None:
            continue
        out[k] = {f: json_safe(_g(p, f)) for f in ("var_pv", "var_op", "var_mv", "iae")}
    return out


def _measured(d: LoopDiagnosis, comp: Any) -> dict:
    """``compensation.measured`` / ``.simulated`` (engine.advise.CycleStats: var PV of the control
    error and var OP about their means, cycle amplitudes and period, the basis of the simulated rows),
    ``.withheld`` (why nothing is predicted, or null) and the tuning's source."""
    stats = {k: (json_safe(c.as_dict()) if (c := _g(comp, k)) is not None else None)
             for k in ("measured", "simulated")}
    withheld = _g(comp, "withheld")
    if comp is None and "compensation" in d.failures:
        withheld = f"no prediction: the compensation advice could not run ({d.failures['compensation']})"
    if withheld and _g(_g(comp, "loop_model"), "controller_source") == "identified":
        withheld += ("; with POST /api/v1/loops/{loop}/tuning {Kc, Ti, action} or the what-if panel's "
                     "tuning field").replace("{loop}", str(d.loop.name))
    source = _g(_g(comp, "loop_model"), "controller_source")
    return {**stats, "withheld": withheld, "controller_source": source}


def _finding(f: Any) -> dict:
    return {k: json_safe(_g(f, k)) for k in
            ("cause", "evidence", "extension", "nrmse_before", "nrmse_after", "gain")}


def _model(m: Any) -> dict:
    return {"model": json_safe(_g(m, "model")), "nrmse": json_safe(_g(m, "nrmse"))}


def _plots(d: LoopDiagnosis) -> dict:
    loop = d.loop
    q = d.quantification
    ell = _g(q, "ellipse")
    ellipse = None
    if ell is not None:
        ellipse = {k: json_safe(_g(ell, k)) for k in ("xc", "yc", "a", "b", "alpha")}
    op_seg = _g(q, "op_f")
    pv_seg = _g(q, "pv_f")
    if op_seg is None or pv_seg is None or np.size(op_seg) == 0:
        op_seg, pv_seg = loop.op, loop.pv
    clusters = _g(q, "cluster_centres")
    clusters = [] if clusters is None else np.asarray(clusters, dtype=float)
    S = d.S
    op_arr = np.asarray(op_seg, dtype=float)
    centre = float(np.nanmean(op_arr)) if np.isfinite(op_arr).any() else float("nan")
    phase = {"op": _down(op_seg), "pv": _down(pv_seg), "ellipse": ellipse,
             "clusters": json_safe(np.asarray(clusters, dtype=float).reshape(-1, 2)) if len(clusters) else [],
             "S_band": json_safe([centre - S / 2, centre + S / 2]) if math.isfinite(S) else None}
    b = d.bicoherence
    bic = None
    if b is not None:
        m = np.asarray(_g(b, "bicoherence", np.empty((0, 0))), dtype=float)
        fr = np.asarray(_g(b, "freqs", np.empty(0)), dtype=float)
        if m.ndim == 2 and m.shape[0] > MAP_SIZE:
            step = int(math.ceil(m.shape[0] / MAP_SIZE))
            m, fr = m[::step, ::step], fr[::step]
        bic = {"freqs": json_safe(fr), "map": json_safe(m), "peak": {"f1": json_safe(_g(b, "f1")),
               "f2": json_safe(_g(b, "f2"))}, "ngi_threshold": json_safe(_g(b, "ngi_threshold", 0.0)),
               "nli_threshold": json_safe(_g(b, "nli_threshold", 0.0))}
    y = d.yamashita
    yam = None
    if y is not None:
        yam = {"counts": json_safe(_g(y, "counts", {})), "rho1": json_safe(_g(y, "rho1")),
               "rho3": json_safe(_g(y, "rho3")), "threshold": json_safe(_g(y, "threshold", 0.25))}
    mc = d.model_check
    mcp = None
    if mc is not None:
        mcp = {"t": _down(_g(mc, "t")), "pv": _down(_g(mc, "pv")), "baseline": _down(_g(mc, "baseline_sim")),
               "final": _down(_g(mc, "final_sim")), "residual": _down(_g(mc, "residual")),
               "op": _down(_g(mc, "op")),
               "spectrum": {"period_s": _down(_g(mc, "period_s")), "power": _down(_g(mc, "power")),
                            "peaks_s": json_safe(list(_g(mc, "peaks_s", ()) or ()))},
               "steps": [{"model": json_safe(_g(s_, "model")), "nrmse": json_safe(_g(s_, "nrmse")),
                          "pv_sim": _down(_g(s_, "pv_sim"))} for s_ in (_g(mc, "steps") or ())],
               "t_split": json_safe(_g(mc, "t_split"))}
    evidence = [{"test": e.test, "value": json_safe(e.value), "threshold": json_safe(e.threshold),
                 "says": e.says, "agrees": bool(e.agrees)} for e in d.evidence]
    eps = []
    for ss in (d.stickslip_mv, d.stickslip):
        if ss is not None and ss.count:
            eps = [{"start": ep.start, "stop": ep.stop, "op_travel": json_safe(ep.op_travel),
                    "pv_jump": json_safe(ep.pv_jump)} for ep in ss.episodes]
            break
    return {"phase": phase, "bicoherence": bic, "yamashita": yam, "model_check": mcp,
            "evidence": evidence, "stickslip": {"episodes": eps}}


def _stickslip_reason(d: LoopDiagnosis, ss: Any) -> str | None:
    """The episodes' sentence as the verdict weighed it (the evidence row's
    reason carries why episodes did not count, e.g. chance holds)."""
    if ss is None:
        return None
    test = "stickslip_mv" if ss is d.stickslip_mv else "stickslip"
    rows = [e.reason for e in d.evidence if e.test == test]
    if rows and test == "stickslip_mv" and rows[0].startswith("valve position: "):
        return rows[0][len("valve position: "):]
    return rows[0] if rows else ss.reason


def report_from_diagnosis(d: LoopDiagnosis) -> dict:
    """The CONTRACT section 3 report of one diagnosed loop.

    Parameters
    ----------
    d : LoopDiagnosis
        From :func:`engine.diagnose.diagnose`.

    Returns
    -------
    dict
        JSON-serialisable (NaN and inf as None, numpy as python) with every key
        of the contract, ``plots`` for the dashboard, and ``evidence``,
        ``stickslip``, ``reason``, ``score``, ``failures`` beside them.
    """
    loop = d.loop
    osc, bic, yam, q, mc, comp = (d.oscillation, d.bicoherence, d.yamashita, d.quantification,
                                  d.model_check, d.compensation)
    bl = _g(comp, "backlash_inverse")
    kn = _g(comp, "knocker")
    S = d.S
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
        "data_quality": {"warnings": [str(w) for w in d.warnings]},
        "oscillation": {"detected": bool(_g(osc, "detected", False)), "period": json_safe(_g(osc, "period")),
                        # a swing too slow for the record to confirm (s), else null
                        "swing_period": json_safe(_g(osc, "swing_period_samples", float("nan")) * loop.ts)},
        "nonlinearity": {"ngi": json_safe(_g(bic, "ngi")), "nli": json_safe(_g(bic, "nli")),
                         "nonlinear": None if bic is None else bool(_g(bic, "nonlinear"))},
        "yamashita": {"rho1": json_safe(_g(yam, "rho1")), "rho3": json_safe(_g(yam, "rho3")),
                      "pair": _g(yam, "pair", "op-mv" if loop.mv is not None else "op-pv")},
        "quantification": {"S_ellipse": json_safe(_g(q, "S_ellipse")), "S_cluster": json_safe(_g(q, "S_cluster")),
                           "S": json_safe(S), "J": json_safe(d.J), "S_source": d.S_source or None},
        "compensation": {
            "backlash_inverse": {"d_plus": json_safe(_g(bl, "d_plus", half)),
                                 "d_minus": json_safe(_g(bl, "d_minus", -half if half is not None else None))},
            "knocker": {"a": json_safe(_g(kn, "a")), "tau": json_safe(_g(kn, "tau")), "hk": json_safe(_g(kn, "hk"))},
            "predicted": _predicted(comp),
            **_measured(d, comp),
            # the loop model the prediction simulated, for the what-if route (engine.advise.LoopModel)
            "loop_model": json_safe(lm.to_dict()) if (lm := _g(comp, "loop_model")) is not None else None,
        },
        "model_check": {"baseline": _model(_g(mc, "baseline")),
                        "findings": [_finding(f) for f in (_g(mc, "findings") or [])],
                        "final": _model(_g(mc, "final"))},
        "reason": d.reason,
        "score": json_safe(d.score),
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
    report["plots"] = _plots(d)
    # Every value above went through json_safe / _float_list already.
    return report
