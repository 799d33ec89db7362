// Plotly figure builders for the loop page, from report.plots (app/report.py) and
// the series / what-if / history routes. Each returns {data, layout} or null
// when its block is missing, so the page can say "not available".
import { SEVERITY_COLOR, severityOf } from "./common.js";

const C = { pv: "#0b57d0", sp: "#1d2127", op: "#e8710a", mv: "#6a1b9a", sim: "#2e7d32", base: "#9e9e9e", band: "rgba(179,38,30,0.12)" };
// The legend above the plot area: below it, it sat on the x-axis title (issue 18 finding 9).
const BASE = { margin: { l: 55, r: 15, t: 10, b: 45 }, legend: { orientation: "h", x: 0, y: 1.02, xanchor: "left", yanchor: "bottom" }, hovermode: "closest" };
const SOURCE = { identification: "Hammerstein fit", ellipse_cluster: "ellipse + cluster", stickslip_mv: "valve position episodes", stickslip: "stuck-then-slip episodes", model_check: "model check" };
const arr = (x) => (Array.isArray(x) ? x : []);
const finite = (x) => typeof x === "number" && Number.isFinite(x);
const short = (text, n = 48) => (text.length > n ? text.slice(0, n - 1) + "…" : text);

/** Points of the ellipse (xc, yc, a, b, alpha): a along the axis rotated by alpha (rad). */
export function ellipsePoints(e, n = 181) {
  const x = [];
  const y = [];
  const ca = Math.cos(e.alpha || 0);
  const sa = Math.sin(e.alpha || 0);
  for (let i = 0; i < n; i++) {
    const th = (2 * Math.PI * i) / (n - 1);
    const u = e.a * Math.cos(th);
    const v = e.b * Math.sin(th);
    x.push(e.xc + u * ca - v * sa);
    y.push(e.yc + u * sa + v * ca);
  }
  return { x, y };
}

export function phaseFigure(ph) {
  if (!ph || !arr(ph.op).length || !arr(ph.pv).length) return null;
  const data = [{ type: "scatter", mode: "lines", x: ph.op, y: ph.pv, name: "PV vs OP", line: { color: C.pv, width: 1 } }];
  const pvs = ph.pv.filter(finite);
  const ylo = Math.min(...pvs);
  const yhi = Math.max(...pvs);
  const band = arr(ph.S_band);
  if (band.length === 2 && finite(band[0]) && finite(band[1])) {
    data.unshift({
      type: "scatter", mode: "lines", name: `apparent stiction band: S ${finite(ph.S_band_S) ? ph.S_band_S.toFixed(2) : (band[1] - band[0]).toFixed(2)}${SOURCE[ph.S_band_source] ? ` (${SOURCE[ph.S_band_source]})` : ""}`, fill: "toself", fillcolor: C.band, line: { width: 0 },
      x: [band[0], band[1], band[1], band[0], band[0]], y: [ylo, ylo, yhi, yhi, ylo],
      hovertemplate: `apparent stiction band ${band[0].toFixed(2)} – ${band[1].toFixed(2)} % OP<extra></extra>`,
    });
  }
  const e = ph.ellipse;
  if (e && [e.xc, e.yc, e.a, e.b].every(finite)) {
    const pts = ellipsePoints(e);
    const ca = Math.cos(e.alpha || 0);
    const sa = Math.sin(e.alpha || 0);
    data.push({ type: "scatter", mode: "lines", name: "fitted ellipse", x: pts.x, y: pts.y, line: { color: C.op, width: 2.5 }, meta: e, hoverinfo: "skip" });
    data.push({ type: "scatter", mode: "lines", name: "major axis", x: [e.xc - e.a * ca, e.xc + e.a * ca], y: [e.yc - e.a * sa, e.yc + e.a * sa], line: { color: C.op, dash: "dash", width: 1 } });
    data.push({ type: "scatter", mode: "lines", name: "minor axis", x: [e.xc + e.b * sa, e.xc - e.b * sa], y: [e.yc - e.b * ca, e.yc + e.b * ca], line: { color: C.op, dash: "dot", width: 1 } });
  }
  const cl = arr(ph.clusters).filter((c) => Array.isArray(c) && finite(c[0]) && finite(c[1]));
  if (cl.length) {
    data.push({ type: "scatter", mode: "markers", name: "cluster centres", x: cl.map((c) => c[0]), y: cl.map((c) => c[1]), marker: { symbol: "x", size: 12, color: "#b3261e", line: { width: 2 } } });
  }
  return { data, layout: { ...BASE, xaxis: { title: { text: "OP (%)" } }, yaxis: { title: { text: "PV" } } } };
}

export function bicoherenceFigure(b) {
  if (!b || !arr(b.map).length) return null;
  const f = arr(b.freqs);
  // map[i][j] is at (f1, f2) = (freqs[i], freqs[j]) with f2 <= f1 (the principal domain);
  // plotly draws z[row] along y, so transpose to put f1 on x.
  const m = b.map;
  const z = arr(m[0]).map((_, j) => m.map((row) => (Array.isArray(row) ? row[j] : null)));
  const data = [{ type: "heatmap", z, x: f.length ? f : undefined, y: f.length ? f : undefined, colorscale: "Viridis", zmin: 0, zmax: 1, name: "squared bicoherence", colorbar: { title: { text: "bic²" } }, hovertemplate: "f1 %{x:.3f}, f2 %{y:.3f}: %{z:.3f}<extra></extra>" }];
  if (b.peak && finite(b.peak.f1) && finite(b.peak.f2)) {
    const hi = Math.max(b.peak.f1, b.peak.f2);
    const lo = Math.min(b.peak.f1, b.peak.f2);
    data.push({ type: "scatter", mode: "markers", name: "peak", x: [hi], y: [lo], marker: { symbol: "circle-open", size: 16, color: "#ff5252", line: { width: 3 } }, hovertemplate: `peak (${lo.toFixed(3)}, ${hi.toFixed(3)})<extra></extra>` });
  }
  return { data, layout: { ...BASE, xaxis: { title: { text: "f1 (cycles/sample)" } }, yaxis: { title: { text: "f2 (cycles/sample)" } }, showlegend: false } };
}

export function yamashitaFigure(y) {
  const counts = y && y.counts;
  if (!counts || !Object.keys(counts).length) return null;
  const keys = Object.keys(counts);
  return {
    data: [{ type: "bar", x: keys, y: keys.map((k) => counts[k]), marker: { color: C.pv }, name: "pattern counts", hovertemplate: "%{x}: %{y}<extra></extra>" }],
    layout: { ...BASE, xaxis: { title: { text: "pattern (OP, PV/MV movement)" }, type: "category" }, yaxis: { title: { text: "count" } }, showlegend: false },
  };
}

export function modelCheckFigure(mc) {
  if (!mc || !arr(mc.t).length || !arr(mc.pv).length) return null;
  const data = [{ type: "scatter", mode: "lines", name: "measured PV", x: mc.t, y: mc.pv, line: { color: C.sp, width: 1 } }];
  if (arr(mc.baseline).length) data.push({ type: "scatter", mode: "lines", name: "baseline", x: mc.t, y: mc.baseline, line: { color: C.base, width: 1.2 } });
  for (const s of arr(mc.steps)) {
    if (!s || !arr(s.pv_sim).length) continue;
    const full = `${s.model}${finite(s.nrmse) ? ` (NRMSE ${s.nrmse.toFixed(3)})` : ""}`;
    data.push({ type: "scatter", mode: "lines", name: short(full), x: mc.t, y: s.pv_sim, line: { width: 1, dash: "dot" }, visible: "legendonly", hovertemplate: `${full}<br>%{y:.3f}<extra></extra>` });
  }
  if (arr(mc.final).length) data.push({ type: "scatter", mode: "lines", name: "final model", x: mc.t, y: mc.final, line: { color: C.sim, width: 1.5 } });
  const shapes = [];
  const annotations = [];
  if (finite(mc.t_split)) {
    shapes.push({ type: "line", x0: mc.t_split, x1: mc.t_split, yref: "paper", y0: 0, y1: 1, line: { color: "#b3261e", dash: "dash" } });
    // inside the plot area: above it is the legend's
    annotations.push({ x: mc.t_split, yref: "paper", y: 0.98, yanchor: "top", text: "held-out →", showarrow: false, xanchor: "left", font: { color: "#b3261e" } });
  }
  // Open on the held-out part (the last 30 %), where the NRMSE figures are measured.
  const tEnd = mc.t[mc.t.length - 1];
  const xaxis = { title: { text: "t (s)" }, ...(finite(mc.t_split) && finite(tEnd) && tEnd > mc.t_split ? { range: [mc.t_split - 0.02 * (tEnd - mc.t[0]), tEnd] } : {}) };
  return { data, layout: { ...BASE, shapes, annotations, xaxis, yaxis: { title: { text: "PV" } } } };
}

export function spectrumFigure(mc) {
  const s = mc && mc.spectrum;
  if (!s || !arr(s.period_s).length || !arr(s.power).length) return null;
  const data = [{ type: "scatter", mode: "lines", name: "residual spectrum", x: s.period_s, y: s.power, line: { color: C.pv } }];
  const peaks = arr(s.peaks_s).filter(finite);
  if (peaks.length) {
    // Mark each peak at the spectrum's value nearest to it.
    const ys = peaks.map((p) => {
      let best = 0;
      s.period_s.forEach((q, i) => {
        if (Math.abs(q - p) < Math.abs(s.period_s[best] - p)) best = i;
      });
      return s.power[best];
    });
    data.push({ type: "scatter", mode: "markers+text", name: "peaks", x: peaks, y: ys, text: peakLabels(peaks, s.period_s), textposition: "top center", hovertemplate: "peak at %{x:.0f} s<extra></extra>", marker: { color: "#b3261e", size: 9 } });
  }
  return { data, layout: { ...BASE, xaxis: { title: { text: "period (s)" }, type: "log" }, yaxis: { title: { text: "residual power" } } } };
}

/**
 * Labels of the residual spectrum's peaks: a peak closer on the log axis to one already
 * labelled than a label is wide gets its marker and hover only (labels sat on each other).
 */
export function peakLabels(peaks, periods, plotPx = 520, labelPx = 56) {
  const xs = arr(periods).filter((v) => finite(v) && v > 0);
  const decades = xs.length ? Math.log10(Math.max(...xs) / Math.min(...xs)) || 1 : 1;
  const minGap = (labelPx / plotPx) * decades;
  const order = peaks.map((p, i) => i).sort((a, b) => peaks[a] - peaks[b]);
  const text = peaks.map(() => "");
  let last = -Infinity;
  for (const i of order) {
    const lx = Math.log10(peaks[i]);
    if (lx - last < minGap) continue;
    text[i] = `${peaks[i].toFixed(0)} s`;
    last = lx;
  }
  return text;
}

/** Normalise a /series answer: {t, sp, pv, op, mv} (also nested under `series`). */
/** Medians of y in `bins` equal-width bins of x (bins with fewer than 5 points left out). */
function binnedMedians(x, y, bins = 12) {
  const xs = [];
  const ys = [];
  const pts = x.map((v, i) => [v, y[i]]).filter(([a, b]) => finite(a) && finite(b));
  if (pts.length < 10) return { x: xs, y: ys };
  const lo = Math.min(...pts.map((q) => q[0]));
  const hi = Math.max(...pts.map((q) => q[0]));
  if (!(hi > lo)) return { x: xs, y: ys };
  const w = (hi - lo) / bins;
  for (let k = 0; k < bins; k++) {
    const v = pts.filter(([a]) => a >= lo + k * w && (k === bins - 1 ? a <= hi : a < lo + (k + 1) * w)).map((q) => q[1]).sort((a, b) => a - b);
    if (v.length < 5) continue;
    xs.push(lo + (k + 0.5) * w);
    ys.push(v.length % 2 ? v[(v.length - 1) / 2] : 0.5 * (v[v.length / 2 - 1] + v[v.length / 2]));
  }
  return { x: xs, y: ys };
}

/** The baseline's residual (measured - simulated PV) against the operating point (OP): a
 * trend with OP points at the valve's characteristic, a spread at one OP at a load. */
export function residualFigure(mc) {
  if (!mc || !arr(mc.op).length || !arr(mc.residual).length || mc.op.length !== mc.residual.length) return null;
  const t = arr(mc.t);
  const held = (i) => finite(mc.t_split) && t.length === mc.op.length && t[i] >= mc.t_split;
  const fitIdx = mc.op.map((_, i) => i).filter((i) => !held(i));
  const heldIdx = mc.op.map((_, i) => i).filter((i) => held(i));
  const data = [
    { type: "scatter", mode: "markers", name: "fit part", x: fitIdx.map((i) => mc.op[i]), y: fitIdx.map((i) => mc.residual[i]), marker: { color: C.base, size: 3, opacity: 0.6 } },
  ];
  if (heldIdx.length) data.push({ type: "scatter", mode: "markers", name: "held-out part", x: heldIdx.map((i) => mc.op[i]), y: heldIdx.map((i) => mc.residual[i]), marker: { color: C.pv, size: 3, opacity: 0.6 } });
  const m = binnedMedians(mc.op, mc.residual);
  if (m.x.length) data.push({ type: "scatter", mode: "lines+markers", name: "median per OP bin", x: m.x, y: m.y, line: { color: "#b3261e", width: 2 } });
  return { data, layout: { ...BASE, xaxis: { title: { text: "operating point: OP (%)" } }, yaxis: { title: { text: "residual: PV - baseline" }, zeroline: true } } };
}

/** The simulated phase plot (PV against OP) over the measured one. */
export function modelPhaseFigure(mc) {
  if (!mc || !arr(mc.op).length || !arr(mc.pv).length || mc.op.length !== mc.pv.length) return null;
  const data = [{ type: "scatter", mode: "lines", name: "measured PV vs OP", x: mc.op, y: mc.pv, line: { color: C.sp, width: 1 } }];
  if (arr(mc.baseline).length === mc.op.length) data.push({ type: "scatter", mode: "lines", name: "baseline", x: mc.op, y: mc.baseline, line: { color: C.op, width: 1, dash: "dot" }, visible: "legendonly" });
  if (arr(mc.final).length === mc.op.length) data.push({ type: "scatter", mode: "lines", name: "final model", x: mc.op, y: mc.final, line: { color: C.sim, width: 1.2 }, opacity: 0.7 });
  return { data, layout: { ...BASE, xaxis: { title: { text: "OP (%)" } }, yaxis: { title: { text: "PV" } } } };
}

/** A /series answer's t (s) on `axis` (see timeAxis; none: as sent), with its clock. */
export function normSeries(res, axis = null) {
  const s = res && (res.series || res);
  if (!s) return null;
  const t = arr(s.t || s.time || s.timestamp);
  if (!t.length) return null;
  return { t: axis ? t.map(axis.toX) : t, clock: s.clock || "relative", sp: arr(s.sp), pv: arr(s.pv), op: arr(s.op), mv: arr(s.mv) };
}

const UNITS = [["d", 86400, 2 * 86400], ["h", 3600, 2 * 3600], ["min", 60, 600]];

/** Parse a Plotly date-axis value ("2026-01-01 08:00:00.5", zone-less = UTC, or ms) to ms. */
function dateMs(x) {
  if (typeof x === "number") return x;
  const text = String(x).trim().replace(" ", "T");
  return Date.parse(/[zZ]$|[+-]\d\d:?\d\d$/.test(text) ? text : text + "Z");
}

/**
 * The trend's time axis. A plant clock (the loop's stamps were ISO / PI / epoch; /series
 * `clock: "plant"`) is a date axis in UTC, as the stamps were read; otherwise the time from the
 * record's start in s, min, h or d by the record's span. toX: seconds -> axis value;
 * toS: an axis value (also Plotly's date strings) -> seconds; label: seconds -> text as the ticks say.
 */
export function timeAxis(clock, spanS) {
  if (clock === "plant") {
    return {
      type: "date", title: "time (UTC)", toX: (t) => t * 1000, toS: (x) => dateMs(x) / 1000,
      label: (t) => (Number.isFinite(t) ? new Date(t * 1000).toISOString().replace("T", " ").replace(/\.\d+Z$/, "").replace(/Z$/, "") : "–"),
    };
  }
  const [unit, size] = UNITS.find(([, , above]) => spanS >= above) || ["s", 1];
  const digits = unit === "s" ? 0 : 2;
  return { type: "linear", title: `t (${unit})`, toX: (t) => t / size, toS: (x) => Number(x) * size, label: (t) => (Number.isFinite(t) ? `${(t / size).toFixed(digits)} ${unit}` : "–") };
}

/** A duration in the unit read at a glance: 45 s, 12.5 min, 3.2 h, 5.0 d (as app.schemas.duration). */
export function duration(s) {
  if (!finite(s)) return "–";
  const a = Math.abs(s);
  if (a >= 2 * 86400) return `${(s / 86400).toFixed(1)} d`;
  if (a >= 7200) return `${(s / 3600).toFixed(1)} h`;
  if (a >= 120) return `${(s / 60).toFixed(1)} min`;
  return `${Number(s.toPrecision(3))} s`;
}

export function trendTraces(s) {
  const tr = [];
  const add = (key, name, color, yaxis) => {
    if (arr(s[key]).some((v) => v !== null && v !== undefined)) tr.push({ type: "scatter", mode: "lines", name, x: s.t, y: s[key], line: { color, width: 1.2 }, yaxis, meta: key });
  };
  add("sp", "SP", C.sp, "y");
  add("pv", "PV", C.pv, "y");
  add("op", "OP", C.op, "y2");
  add("mv", "MV", C.mv, "y2");
  return tr;
}

export function trendLayout(full, axis = null) {
  return {
    ...BASE,
    margin: { l: 55, r: 15, t: 10, b: 30 },
    legend: { orientation: "h", y: 1.08 },
    hovermode: "x unified",
    xaxis: { title: { text: axis ? axis.title : "t (s)" }, type: axis ? axis.type : "linear", anchor: "y2", rangeslider: { visible: true, thickness: 0.1, ...(full ? { range: full, autorange: false } : {}) }, autorange: true },
    yaxis: { domain: [0.56, 1], title: { text: "SP / PV" } },
    yaxis2: { domain: [0, 0.44], title: { text: "OP / MV (%)" } },
  };
}

/**
 * Without/with series from the what-if route, accepting a few shapes. The loop model runs
 * about PV = 0 (the setpoint's step from 0): with the report's operating point
 * (compensation.operating_point) PV and SP are drawn in the plant's units about the measured SP.
 */
export function whatifFigure(res, op) {
  if (!res) return null;
  const pv0 = op && finite(op.pv) ? op.pv : 0;
  const shift = (y) => (pv0 ? arr(y).map((v) => (finite(v) ? v + pv0 : v)) : y);
  const t = arr(res.t);
  const pick = (o) => (o && typeof o === "object" ? o : null);
  const wo = pick(res.without) || pick(res.none) || pick(res.baseline);
  const wi = pick(res.with) || pick(res.compensated);
  const data = [];
  const line = (x, y, name, color, dash, yaxis) => arr(y).length && data.push({ type: "scatter", mode: "lines", x: arr(x).length ? x : t, y, name, line: { color, dash, width: 1.2 }, yaxis });
  if (wo || wi) {
    line(t, shift(res.sp), "SP", C.sp, "dash", "y");
    line(wo && wo.t, shift(wo && wo.pv), "PV without", C.base, "solid", "y");
    line(wi && wi.t, shift(wi && wi.pv), "PV with", C.pv, "solid", "y");
    line(wo && wo.t, wo && wo.op, "OP without", C.base, "dot", "y2");
    line(wi && wi.t, wi && wi.op, "OP with", C.op, "solid", "y2");
  } else {
    line(t, shift(res.pv_without), "PV without", C.base, "solid", "y");
    line(t, shift(res.pv_with), "PV with", C.pv, "solid", "y");
    line(t, res.op_without, "OP without", C.base, "dot", "y2");
    line(t, res.op_with, "OP with", C.op, "solid", "y2");
  }
  if (!data.length) return null;
  const pvTitle = pv0 ? "PV (plant units)" : "PV (deviation from the operating point)";
  return {
    data,
    layout: { ...BASE, xaxis: { title: { text: "t (s)" }, anchor: "y2" }, yaxis: { domain: [0.55, 1], title: { text: pvTitle } }, yaxis2: { domain: [0, 0.45], title: { text: "OP (%)" } }, meta: { pv0 } },
  };
}

/** A single analysis (or several within a minute) gets a day-wide axis, not milliseconds. */
function oneDay(x) {
  const ms = x.map((v) => new Date(v).getTime()).filter(Number.isFinite);
  if (!ms.length || Math.max(...ms) - Math.min(...ms) > 60_000) return {};
  const mid = (Math.max(...ms) + Math.min(...ms)) / 2;
  return { range: [new Date(mid - 43_200_000).toISOString(), new Date(mid + 43_200_000).toISOString()] };
}

export function historyFigure(res) {
  const h = arr(Array.isArray(res) ? res : res && (res.history || res.items || res.analyses));
  const pts = h.filter((r) => r && (r.analysed_at || r.at || r.time));
  if (!pts.length) return null;
  const x = pts.map((r) => r.analysed_at || r.at || r.time);
  return {
    data: [{
      type: "scatter", mode: "lines+markers", name: "S", x, y: pts.map((r) => (finite(r.S) ? r.S : null)),
      text: pts.map((r) => r.verdict || ""), marker: { size: 10, color: pts.map((r) => SEVERITY_COLOR[severityOf(r)]) },
      line: { color: "#9e9e9e" }, hovertemplate: "%{x}<br>S = %{y:.2f} %<br>%{text}<extra></extra>",
    }],
    layout: { ...BASE, margin: { l: 55, r: 15, t: 10, b: 40 }, xaxis: { type: "date", title: { text: "analysed" }, ...(oneDay(x)) }, yaxis: { title: { text: "S (%)" }, rangemode: "tozero" }, showlegend: false },
  };
}
