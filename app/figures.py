"""Plotly figure JSON for the self-contained HTML export of a loop's report.

The only place in Python that builds plotly figures. The dashboard draws the
same figures in the browser from the same ``report["plots"]`` blocks
(static/js/plots.js); this module draws them for the file a user mails: one
HTML page with the report's figures, its tables and plotly.js inlined, so it
opens on an air-gapped machine without the service.

Every block of ``report["plots"]`` may be missing or null (a loop without a
regular oscillation has no phase plot, for instance); the matching figure is
then ``None`` and the page says "not available".
"""

from __future__ import annotations

import datetime as dt
import functools
import html
import importlib.resources
import json
import math
from collections.abc import Mapping, Sequence
from typing import Any

__all__ = [
    "ellipse_points",
    "phase_figure",
    "bicoherence_figure",
    "yamashita_figure",
    "model_check_figure",
    "spectrum_figure",
    "trend_figure",
    "history_figure",
    "report_figures",
    "export_html",
    "plotly_js",
]

Figure = dict[str, Any]

_C = {"pv": "#0b57d0", "sp": "#1d2127", "op": "#e8710a", "mv": "#6a1b9a", "sim": "#2e7d32",
      "base": "#9e9e9e", "band": "rgba(179,38,30,0.12)", "mark": "#b3261e"}
# the legend above the plot area (below it, it sat on the x-axis title: issue 18)
_BASE = {"margin": {"l": 55, "r": 15, "t": 20, "b": 45},
         "legend": {"orientation": "h", "x": 0, "y": 1.02, "xanchor": "left", "yanchor": "bottom"},
         "hovermode": "closest"}
#: Where a reported S or J comes from (report keys quantification.S_source, J_source).
SOURCES = {"identification": "Hammerstein fit", "ellipse_cluster": "ellipse + cluster",
           "stickslip_mv": "valve position episodes", "stickslip": "stuck-then-slip episodes",
           "model_check": "model check", "mv_reversals": "OP travel at the valve position's reversals",
           "pv_reversals": "OP travel to PV's reversals"}


def _finite(x: Any) -> bool:
    return isinstance(x, (int, float)) and not isinstance(x, bool) and math.isfinite(x)


def _seq(x: Any) -> list:
    return list(x) if isinstance(x, (list, tuple)) else []


def _layout(title: str, **kw: Any) -> dict:
    # The title travels as meta (for a reader of the JSON); the page's heading names the figure.
    return {**_BASE, "meta": {"title": title}, **kw}


def ellipse_points(xc: float, yc: float, a: float, b: float, alpha: float,
                   n: int = 181) -> tuple[list[float], list[float]]:
    """Points of the ellipse with centre (xc, yc), semi-axes a, b, ``a`` rotated by ``alpha`` rad.

    The parametrisation of the fitted PV-OP ellipse (thesis section 4.3.1,
    Choudhury et al. 2006): x = xc + a cos t cos alpha - b sin t sin alpha,
    y = yc + a cos t sin alpha + b sin t cos alpha.
    """
    ca, sa = math.cos(alpha), math.sin(alpha)
    xs, ys = [], []
    for i in range(n):
        t = 2.0 * math.pi * i / (n - 1)
        u, v = a * math.cos(t), b * math.sin(t)
        xs.append(xc + u * ca - v * sa)
        ys.append(yc + u * sa + v * ca)
    return xs, ys


def phase_figure(ph: Mapping | None) -> Figure | None:
    """PV against OP over the most regular segment, the fitted ellipse, its axes,
    the cluster centres and the apparent stiction band (``plots.phase``)."""
    if not ph or not _seq(ph.get("op")) or not _seq(ph.get("pv")):
        return None
    pv = [v for v in ph["pv"] if _finite(v)]
    data: list[dict] = []
    band = _seq(ph.get("S_band"))
    if len(band) == 2 and all(_finite(v) for v in band) and pv:
        lo, hi = min(pv), max(pv)
        S_band = ph.get("S_band_S") if _finite(ph.get("S_band_S")) else band[1] - band[0]
        src = SOURCES.get(str(ph.get("S_band_source")))
        data.append({"type": "scatter", "mode": "lines", "fill": "toself",
                     "name": f"apparent stiction band: S {S_band:.2f}" + (f" ({src})" if src else ""),
                     "fillcolor": _C["band"], "line": {"width": 0},
                     "x": [band[0], band[1], band[1], band[0], band[0]], "y": [lo, lo, hi, hi, lo]})
    data.append({"type": "scatter", "mode": "lines", "name": "PV vs OP", "x": ph["op"], "y": ph["pv"],
                 "line": {"color": _C["pv"], "width": 1}})
    e = ph.get("ellipse")
    if isinstance(e, Mapping) and all(_finite(e.get(k)) for k in ("xc", "yc", "a", "b")):
        alpha = float(e.get("alpha") or 0.0)
        xc, yc, a, b = (float(e[k]) for k in ("xc", "yc", "a", "b"))
        xs, ys = ellipse_points(xc, yc, a, b, alpha)
        ca, sa = math.cos(alpha), math.sin(alpha)
        data.append({"type": "scatter", "mode": "lines", "name": "fitted ellipse", "x": xs, "y": ys,
                     "line": {"color": _C["op"], "width": 2.5}, "meta": dict(e)})
        data.append({"type": "scatter", "mode": "lines", "name": "major axis",
                     "x": [xc - a * ca, xc + a * ca], "y": [yc - a * sa, yc + a * sa],
                     "line": {"color": _C["op"], "dash": "dash", "width": 1}})
        data.append({"type": "scatter", "mode": "lines", "name": "minor axis",
                     "x": [xc + b * sa, xc - b * sa], "y": [yc - b * ca, yc + b * ca],
                     "line": {"color": _C["op"], "dash": "dot", "width": 1}})
    cl = [c for c in _seq(ph.get("clusters")) if isinstance(c, (list, tuple)) and len(c) >= 2
          and _finite(c[0]) and _finite(c[1])]
    if cl:
        data.append({"type": "scatter", "mode": "markers", "name": "cluster centres",
                     "x": [c[0] for c in cl], "y": [c[1] for c in cl],
                     "marker": {"symbol": "x", "size": 12, "color": _C["mark"]}})
    return {"data": data, "layout": _layout("PV–OP phase plot", xaxis={"title": {"text": "OP (%)"}},
                                            yaxis={"title": {"text": "PV"}})}


def bicoherence_figure(b: Mapping | None) -> Figure | None:
    """The squared bicoherence map with its peak (``plots.bicoherence``).

    ``map[i][j]`` is at ``(f1, f2) = (freqs[i], freqs[j])`` over the principal
    domain f2 <= f1 (engine.bicoherence); plotly draws ``z[row]`` along y, so the
    map is transposed to put f1 on x, and the peak is drawn at (max, min).
    """
    m = _seq(b.get("map")) if b else []
    if not m or not all(isinstance(r, (list, tuple)) for r in m):
        return None
    z = [list(col) for col in zip(*m, strict=False)]
    f = _seq(b.get("freqs")) or None
    data: list[dict] = [{"type": "heatmap", "z": z, "x": f, "y": f, "colorscale": "Viridis",
                         "zmin": 0, "zmax": 1, "name": "squared bicoherence",
                         "colorbar": {"title": {"text": "bic²"}}}]
    peak = b.get("peak")
    if isinstance(peak, Mapping) and _finite(peak.get("f1")) and _finite(peak.get("f2")):
        hi, lo = max(peak["f1"], peak["f2"]), min(peak["f1"], peak["f2"])
        data.append({"type": "scatter", "mode": "markers", "name": "peak", "x": [hi], "y": [lo],
                     "marker": {"symbol": "circle-open", "size": 16, "color": "#ff5252"}})
    return {"data": data, "layout": _layout("Bicoherence", showlegend=False,
                                            xaxis={"title": {"text": "f1 (cycles/sample)"}},
                                            yaxis={"title": {"text": "f2 (cycles/sample)"}})}


def yamashita_figure(y: Mapping | None) -> Figure | None:
    """Counts of the qualitative OP / PV (or MV) movement patterns (``plots.yamashita``)."""
    counts = y.get("counts") if y else None
    if not isinstance(counts, Mapping) or not counts:
        return None
    keys = list(counts)
    return {"data": [{"type": "bar", "x": keys, "y": [counts[k] for k in keys], "name": "pattern counts",
                      "marker": {"color": _C["pv"]}}],
            "layout": _layout("Yamashita pattern counts", showlegend=False,
                              xaxis={"type": "category", "title": {"text": "pattern"}},
                              yaxis={"title": {"text": "count"}})}


def model_check_figure(mc: Mapping | None) -> Figure | None:
    """Measured against simulated PV: baseline, each kept step, final (``plots.model_check``)."""
    if not mc or not _seq(mc.get("t")) or not _seq(mc.get("pv")):
        return None
    t = mc["t"]
    data: list[dict] = [{"type": "scatter", "mode": "lines", "name": "measured PV", "x": t, "y": mc["pv"],
                         "line": {"color": _C["sp"], "width": 1}}]
    if _seq(mc.get("baseline")):
        data.append({"type": "scatter", "mode": "lines", "name": "baseline", "x": t, "y": mc["baseline"],
                     "line": {"color": _C["base"], "width": 1.2}})
    for s in _seq(mc.get("steps")):
        if isinstance(s, Mapping) and _seq(s.get("pv_sim")):
            nr = s.get("nrmse")
            data.append({"type": "scatter", "mode": "lines", "x": t, "y": s["pv_sim"], "visible": "legendonly",
                         "name": f"{s.get('model', 'step')}" + (f" (NRMSE {nr:.3f})" if _finite(nr) else ""),
                         "line": {"width": 1, "dash": "dot"}})
    if _seq(mc.get("final")):
        data.append({"type": "scatter", "mode": "lines", "name": "final model", "x": t, "y": mc["final"],
                     "line": {"color": _C["sim"], "width": 1.5}})
    shapes = []
    if _finite(mc.get("t_split")):
        shapes.append({"type": "line", "x0": mc["t_split"], "x1": mc["t_split"], "yref": "paper", "y0": 0,
                       "y1": 1, "line": {"color": _C["mark"], "dash": "dash"}})
    return {"data": data, "layout": _layout("Model check: measured vs simulated PV", shapes=shapes,
                                            xaxis={"title": {"text": "t (s)"}}, yaxis={"title": {"text": "PV"}})}


def spectrum_figure(mc: Mapping | None) -> Figure | None:
    """The residual's power against period, with its peaks (``plots.model_check.spectrum``)."""
    s = mc.get("spectrum") if mc else None
    if not isinstance(s, Mapping) or not _seq(s.get("period_s")) or not _seq(s.get("power")):
        return None
    data: list[dict] = [{"type": "scatter", "mode": "lines", "name": "residual spectrum", "x": s["period_s"],
                         "y": s["power"], "line": {"color": _C["pv"]}}]
    peaks = [p for p in _seq(s.get("peaks_s")) if _finite(p)]
    if peaks:
        per, pw = s["period_s"], s["power"]
        near = [min(range(len(per)), key=lambda i, p=p: abs(per[i] - p) if _finite(per[i]) else math.inf)
                for p in peaks]
        data.append({"type": "scatter", "mode": "markers", "name": "peaks", "x": peaks, "y": [pw[i] for i in near],
                     "marker": {"color": _C["mark"], "size": 9}})
    return {"data": data, "layout": _layout("Residual spectrum", xaxis={"type": "log", "title": {"text": "period (s)"}},
                                            yaxis={"title": {"text": "power"}})}


def time_axis(t: Sequence[float], clock: str | None) -> tuple[list, str]:
    """The trend's x values and title: ISO 8601 UTC stamps on a plant clock (plotly draws a date
    axis), else the time from the record's start in s, min, h or d, whichever reads at a glance."""
    if clock == "plant":
        return [dt.datetime.fromtimestamp(v, tz=dt.UTC).strftime("%Y-%m-%d %H:%M:%S.%f")[:-3] for v in t], "time (UTC)"
    span = (t[-1] - t[0]) if t else 0.0
    unit, size = next(((u, z) for u, z, above in (("d", 86400.0, 2 * 86400.0), ("h", 3600.0, 2 * 3600.0),
                                                   ("min", 60.0, 600.0)) if span >= above), ("s", 1.0))
    return [v / size for v in t], f"t ({unit})"


def trend_figure(series: Mapping | None) -> Figure | None:
    """SP/PV above, OP/MV below, over one time axis (``series`` as from the /series route)."""
    if not series or not _seq(series.get("t")):
        return None
    t, t_title = time_axis(series["t"], series.get("clock"))
    data = []
    for key, name, axis in (("sp", "SP", "y"), ("pv", "PV", "y"), ("op", "OP", "y2"), ("mv", "MV", "y2")):
        ys = _seq(series.get(key))
        if any(v is not None for v in ys):
            data.append({"type": "scatter", "mode": "lines", "name": name, "x": t, "y": ys, "yaxis": axis,
                         "line": {"color": _C[key], "width": 1.2}})
    if not data:
        return None
    return {"data": data, "layout": _layout("Trends", hovermode="x unified",
                                            xaxis={"title": {"text": t_title}, "anchor": "y2"},
                                            yaxis={"domain": [0.56, 1], "title": {"text": "SP / PV"}},
                                            yaxis2={"domain": [0, 0.44], "title": {"text": "OP / MV (%)"}})}


def history_figure(history: Sequence[Mapping] | None) -> Figure | None:
    """S over the loop's analyses, one marker per analysis coloured by verdict."""
    pts = [h for h in (history or []) if isinstance(h, Mapping) and h.get("analysed_at")]
    if not pts:
        return None
    colour = {"stiction": _C["mark"], "inconclusive": "#7a7f87", "no_stiction": "#2e7d32"}
    xaxis: dict[str, Any] = {"type": "date"}
    try:
        ts = [dt.datetime.fromisoformat(str(h["analysed_at"]).replace("Z", "+00:00")) for h in pts]
    except ValueError:
        ts = []
    if ts and (max(ts) - min(ts)).total_seconds() < 60:
        # One analysis (or a burst): a day-wide axis instead of millisecond ticks.
        mid = min(ts) + (max(ts) - min(ts)) / 2
        xaxis["range"] = [(mid - dt.timedelta(hours=12)).isoformat(), (mid + dt.timedelta(hours=12)).isoformat()]
    return {"data": [{"type": "scatter", "mode": "lines+markers", "name": "S",
                      "x": [h["analysed_at"] for h in pts], "y": [h.get("S") for h in pts],
                      "text": [h.get("verdict") or "" for h in pts],
                      "marker": {"size": 10, "color": [colour.get(h.get("verdict"), "#b0b4ba") for h in pts]},
                      "line": {"color": "#9e9e9e"}}],
            "layout": _layout("History of S", showlegend=False, xaxis=xaxis,
                              yaxis={"title": {"text": "S (%)"}, "rangemode": "tozero"})}


def report_figures(report: Mapping, series: Mapping | None = None,
                   history: Sequence[Mapping] | None = None) -> dict[str, Figure | None]:
    """Every figure of one report, keyed by section; ``None`` where the block is missing."""
    plots = report.get("plots") if isinstance(report.get("plots"), Mapping) else {}
    mc = plots.get("model_check") if isinstance(plots.get("model_check"), Mapping) else None
    return {
        "trends": trend_figure(series),
        "phase": phase_figure(plots.get("phase") if isinstance(plots.get("phase"), Mapping) else None),
        "bicoherence": bicoherence_figure(plots.get("bicoherence") if isinstance(plots.get("bicoherence"), Mapping) else None),
        "yamashita": yamashita_figure(plots.get("yamashita") if isinstance(plots.get("yamashita"), Mapping) else None),
        "model_check": model_check_figure(mc),
        "spectrum": spectrum_figure(mc),
        "history": history_figure(history),
    }


@functools.cache
def plotly_js() -> str:
    """plotly.min.js from the installed plotly package (nothing from the internet)."""
    return (importlib.resources.files("plotly") / "package_data" / "plotly.min.js").read_text(encoding="utf-8")


def _clean(x: Any) -> Any:
    """NaN and infinities to None, so the JSON is strict."""
    if isinstance(x, float):
        return x if math.isfinite(x) else None
    if isinstance(x, Mapping):
        return {str(k): _clean(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_clean(v) for v in x]
    return x


def _script_json(x: Any) -> str:
    # No "<" at all inside a <script> element ("</script>" or "<!--" would end or confuse it).
    return json.dumps(_clean(x), separators=(",", ":"), allow_nan=False).replace("<", "\\u003c")


def _fmt(x: Any, digits: int = 3) -> str:
    if x is None:
        return "–"
    if isinstance(x, bool):
        return "yes" if x else "no"
    if _finite(x):
        return f"{x:.{digits}g}" if abs(x) >= 1e4 or (x != 0 and abs(x) < 1e-3) else f"{x:.{digits}f}".rstrip("0").rstrip(".") or "0"
    return html.escape(str(x))


def _get(d: Any, path: str) -> Any:
    for k in path.split("."):
        d = d.get(k) if isinstance(d, Mapping) else None
    return d


def _sourced(x: Any, source: Any) -> Any:
    """A figure with where it comes from: "4.98 (Hammerstein fit)"; the figure alone without one."""
    src = SOURCES.get(str(source))
    return f"{_fmt(x, 2)} ({src})" if _finite(x) and src else x


def _table(headers: Sequence[str], rows: Sequence[Sequence[Any]]) -> str:
    head = "".join(f"<th>{html.escape(h)}</th>" for h in headers)
    body = "".join("<tr>" + "".join(f"<td>{_fmt(c) if not isinstance(c, str) else html.escape(c)}</td>"
                                    for c in r) + "</tr>" for r in rows)
    return f"<table><thead><tr>{head}</tr></thead><tbody>{body}</tbody></table>"


_CSS = """
body{font-family:"DejaVu Sans",system-ui,sans-serif;margin:0;background:#f4f5f7;color:#1d2127}
header{background:#152238;color:#fff;padding:.7em 1.2em}header h1{margin:0;font-size:1.3em}
main{max-width:1200px;margin:0 auto;padding:1em}section{background:#fff;border:1px solid #d9dce1;
border-radius:8px;padding:1em 1.2em;margin-bottom:1em}h2{font-size:1.1em;margin:0 0 .5em}
table{border-collapse:collapse;width:100%;margin:.4em 0}th,td{border-bottom:1px solid #d9dce1;
padding:.3em .5em;text-align:left}th{color:#5f6670;font-size:.85em}.fig{width:100%;height:420px}
.na{color:#5f6670;font-style:italic}.warn{color:#b85c00}.badge{padding:.1em .6em;border-radius:1em;
color:#fff;background:#7a7f87}.badge.stiction{background:#b3261e}.badge.no_stiction{background:#2e7d32}
"""


def export_html(report: Mapping, *, series: Mapping | None = None, history: Sequence[Mapping] | None = None,
                analysed_at: str | None = None) -> str:
    """One self-contained HTML page of a loop's report: tables, figures, plotly.js inlined.

    Parameters
    ----------
    report : mapping
        The report of CONTRACT section 3 with ``plots`` (``app.report.report_from_diagnosis``).
    series : mapping, optional
        Downsampled trend data ``{t, sp, pv, op, mv}`` for the trend figure.
    history : sequence of mapping, optional
        Earlier analyses ``{analysed_at, S, verdict}`` for the history figure.
    analysed_at : str, optional
        When the report was made (shown in the header).

    Returns
    -------
    str
        The HTML document; it loads nothing from the network.
    """
    figs = report_figures(report, series, history)
    loop = str(report.get("loop", "loop"))
    e = html.escape
    verdict = str(report.get("verdict") or "")
    q = report.get("quantification") or {}
    unit = "OP units (OP not in %)" if q.get("unit") == "op_units" else "% of OP span"
    nl = report.get("nonlinearity") or {}
    decided = {"quadratic": "quadratic coupling (NGI and NLI > 0)", "cubic": "3 f0 coupling (tricoherence)",
               "quadratic+cubic": "quadratic and 3 f0 coupling"}.get(str(nl.get("decided_by")))
    period = _get(report, "oscillation.period")
    no_cycle = period is None and _get(report, "oscillation.swing_period") is None
    facts = [("verdict", verdict.replace("_", " ")), ("cause", str(report.get("cause") or "–").replace("_", " ")),
             ("P(stiction)", report.get("probability")),
             (f"S ({unit})", _sourced(q.get("S"), q.get("S_source"))),
             ("S ellipse", q.get("S_ellipse")), ("S cluster", q.get("S_cluster")),
             (f"J ({unit})", _sourced(q.get("J"), q.get("J_source"))),
             ("period (s)", "none (no regular oscillation)" if no_cycle else period),
             ("slow swing, unconfirmed (s)", _get(report, "oscillation.swing_period")),
             ("NGI", _get(report, "nonlinearity.ngi")), ("NLI", _get(report, "nonlinearity.nli")),
             ("nonlinear", ("yes, by " + decided if decided else "yes") if nl.get("nonlinear")
              else nl.get("nonlinear")),
             ("rho1", _get(report, "yamashita.rho1")), ("rho3", _get(report, "yamashita.rho3")),
             ("samples", report.get("n")), ("ts (s)", report.get("ts"))]
    parts = [f"<section><h2>Summary</h2><p class='reason'>{e(str(report.get('reason') or ''))}</p>"
             f"{_table(['figure', 'value'], facts)}"]
    warnings = _get(report, "data_quality.warnings") or []
    if warnings:
        parts.append("<ul class='warn'>" + "".join(f"<li>{e(str(w))}</li>" for w in warnings) + "</ul>")
    parts.append("</section>")

    def fig_section(key: str, title: str, extra: str = "") -> None:
        body = (f"<div class='fig' id='fig-{key}'></div>" if figs[key] is not None
                else "<p class='na'>not available</p>")
        parts.append(f"<section><h2>{e(title)}</h2>{extra}{body}</section>")

    fig_section("trends", "Trends")
    fig_section("phase", "PV–OP phase plot")
    fig_section("bicoherence", "Bicoherence")
    fig_section("yamashita", "Yamashita")
    ev = report.get("evidence") if isinstance(report.get("evidence"), list) and report.get("evidence") \
        else _get(report, "plots.evidence")
    if isinstance(ev, list) and ev:
        rows = [[str(x.get("test", "")), x.get("value"), x.get("threshold"), str(x.get("says", "")),
                 "–" if x.get("says") == "n/a" else "yes" if x.get("agrees") else "no", str(x.get("reason") or "–")]
                for x in ev if isinstance(x, Mapping)]
        p = report.get("probability")
        rule = (f"<p>The verdict follows from P(stiction) = {_fmt(p, 2)}, calibrated from the weighted votes "
                f"below (score {_fmt(report.get('score'), 2)}); rows saying n/a do not vote.</p>" if _finite(p) else "")
        ss_why = _get(report, "stickslip.reason")
        ss_note = f"<p class='na'>stick-slip: {e(str(ss_why))}</p>" if ss_why else ""
        parts.append(f"<section><h2>Evidence</h2>{rule}"
                     f"{_table(['test', 'value', 'threshold', 'says', 'agrees', 'why'], rows)}{ss_note}</section>")
    else:
        parts.append("<section><h2>Evidence</h2><p class='na'>not available</p></section>")
    eps = _get(report, "plots.stickslip.episodes")
    if isinstance(eps, list) and eps:
        # plant time where the loop has it (app.schemas.with_plant_time), else s from the record's start
        plant = any(isinstance(x, Mapping) and x.get("start_at") for x in eps)
        when = ("start_at", "stop_at") if plant else ("t_start", "t_stop")
        rows = [[x.get(when[0], x.get("start")), x.get(when[1], x.get("stop")), x.get("lasted", "–"),
                 x.get("op_travel"), x.get("pv_jump")] for x in eps[:50] if isinstance(x, Mapping)]
        head = ["start (UTC)", "stop (UTC)"] if plant else ["start (s)", "stop (s)"]
        parts.append("<section><h2>Stick-slip episodes</h2>"
                     f"{_table([*head, 'lasted', 'OP travel (%)', 'PV jump'], rows)}</section>")
    mc = report.get("model_check") or {}
    findings = [f for f in (mc.get("findings") or []) if isinstance(f, Mapping)]
    mc_rows = [["baseline", str(_get(mc, "baseline.model") or "–"), _get(mc, "baseline.nrmse")],
               ["final", str(_get(mc, "final.model") or "–"), _get(mc, "final.nrmse")]]
    mc_tab = _table(["", "model", "NRMSE (held-out)"], mc_rows)
    if _get(mc, "baseline.model") or _get(mc, "final.model"):
        mc_tab += ("<p class='na'>The S and J inside the model texts are the model check's own refit on the fit "
                   "part; the report's one S and J, with their sources, are in the summary.</p>")
    if findings:
        mc_tab += _table(["cause", "evidence", "extension", "NRMSE before", "NRMSE after", "gain"],
                         [[str(f.get("cause", "")), str(f.get("evidence") or "–"), str(f.get("extension") or "–"),
                           f.get("nrmse_before"), f.get("nrmse_after"), f.get("gain")] for f in findings])
    fig_section("model_check", "Model check", mc_tab)
    fig_section("spectrum", "Residual spectrum")
    c = report.get("compensation") or {}
    comp = [["backlash inverse", "d+ (%)", _get(c, "backlash_inverse.d_plus")],
            ["backlash inverse", "d− (%)", _get(c, "backlash_inverse.d_minus")],
            ["knocker", "a (%)", _get(c, "knocker.a")], ["knocker", "τ (s)", _get(c, "knocker.tau")],
            ["knocker", "hk (s)", _get(c, "knocker.hk")]]
    pred = c.get("predicted") if isinstance(c.get("predicted"), Mapping) else {}
    pred_tab = _table(["compensator", "var PV", "var OP", "var MV", "IAE"],
                      [[str(k).replace("_", " "), _get(v, "var_pv"), _get(v, "var_op"), _get(v, "var_mv"),
                        _get(v, "iae")] for k, v in pred.items()]) if pred else ""
    parts.append(f"<section><h2>Compensation</h2>{_table(['compensator', 'setting', 'value'], comp)}{pred_tab}</section>")
    fig_section("history", "History")

    present = {k: v for k, v in figs.items() if v is not None}
    return f"""<!doctype html>
<html lang="en"><head><meta charset="utf-8"><meta name="viewport" content="width=device-width, initial-scale=1">
<title>LoopScope report · {e(loop)}</title><style>{_CSS}</style>
<script>{plotly_js()}</script></head>
<body><header><h1>LoopScope report · {e(loop)} <span class="badge {e(verdict)}">{e(verdict.replace('_', ' ') or 'not analysed')}</span></h1>
<div>{e(analysed_at or '')}</div></header><main>{''.join(parts)}</main>
<script id="loopscope-report" type="application/json">{_script_json(report)}</script>
<script>
const FIGS = {_script_json(present)};
for (const [k, f] of Object.entries(FIGS)) {{
  Plotly.newPlot("fig-" + k, f.data, f.layout, {{displaylogo: false, responsive: true}});
}}
</script></body></html>
"""
