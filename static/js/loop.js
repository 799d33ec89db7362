// The loop page at `/loops/{loop}`: every figure of the report, trends refined on zoom,
// what-if of a compensator, history, exports.
import { api, download } from "./api.js";
import { SEVERITIES, el, fmt, initSession, say, severityOf, verdictBadge, word } from "./common.js";
import * as P from "./plots.js";

// Every plot of the page: each says "not available" when the loop or its report is missing.
const PLOT_IDS = ["trend-plot", "phase-plot", "bic-plot", "yam-plot", "mc-plot", "mc-spectrum", "mc-residual", "mc-phase", "hist-plot"];

const CONFIG = { displaylogo: false, responsive: true, modeBarButtonsToRemove: ["lasso2d", "select2d"] };
const MAX_POINTS = 2000;
const loop = decodeURIComponent(window.location.pathname.replace(/^\/loops\//, "").replace(/\/$/, ""));
const base = "/loops/" + encodeURIComponent(loop);
const safeName = loop.replace(/[^A-Za-z0-9._-]+/g, "_");

function na(id, text = "not available for this loop") {
  const node = document.getElementById(id);
  if (window.Plotly && node.classList.contains("js-plotly-plot")) Plotly.purge(node);
  node.replaceChildren(el("p", { class: "na" }, text));
  node.classList.add("is-na");
}

/** A plot emptied while its figure is being made (not "not available": that is a result). */
function busy(id, text) {
  const node = document.getElementById(id);
  if (window.Plotly && node.classList.contains("js-plotly-plot")) Plotly.purge(node);
  node.replaceChildren(el("p", { class: "muted busy" }, text));
}

async function plot(id, fig, naText) {
  if (!fig) return na(id, naText);
  const node = document.getElementById(id);
  node.classList.remove("is-na");
  if (node.querySelector(".na, .busy")) node.replaceChildren();
  await Plotly.react(node, fig.data, fig.layout, CONFIG);
}

function table(headers, rows) {
  return el(
    "table",
    {},
    el("thead", {}, el("tr", {}, headers.map((h) => el("th", { scope: "col" }, h)))),
    el("tbody", {}, rows.map((r) => el("tr", {}, r.map((c, i) => (i === 0 ? el("th", { scope: "row" }, c) : el("td", { class: typeof c === "string" && /^[-\d.–]/.test(c) ? "num" : "" }, c)))))),
  );
}

const get = (o, path) => path.split(".").reduce((a, k) => (a && typeof a === "object" ? a[k] : undefined), o);

/** "above" when x clears the threshold (stiction side), for figures vs thresholds. */
function vsThreshold(x, thr) {
  if (typeof x !== "number" || typeof thr !== "number") return el("span", { class: "muted" }, "–");
  return x > thr ? el("span", { class: "pass" }, `> ${fmt(thr, 3)}`) : el("span", { class: "fail" }, `≤ ${fmt(thr, 3)}`);
}

const figBox = (k, v, extra) => el("div", { class: "fact" }, el("div", { class: "k" }, k), el("div", { class: "v" }, v, extra ? " " : "", extra ? el("span", { class: "src" }, extra) : ""));

/** The unit of S and J as the report gives it (quantification.unit): % only where OP is in %. */
const sUnit = (q) => (q && q.unit === "op_units" ? "OP units (OP not in %)" : "% of OP span");

function renderSummary(r) {
  document.title = `LoopScope · ${loop}`;
  document.getElementById("loop-title").textContent = r.loop || loop;
  const row = { verdict: r.verdict, cause: r.cause, S: get(r, "quantification.S") };
  document.getElementById("loop-badge").replaceChildren(verdictBadge(r.verdict, severityOf(row)));
  const q = r.quantification || {};
  const period = get(r, "oscillation.period");
  const swing = get(r, "oscillation.swing_period");
  // A swing too slow for the record to confirm is shown as such, never as a period.
  // in the unit read at a glance (45 s, 12.5 min, 3.2 h), as the trend and the episodes
  const periodText = period == null && swing != null ? `~${P.duration(swing)} (slow swing, unconfirmed)` : P.duration(period);
  document.getElementById("facts").replaceChildren(
    figBox("verdict", word(r.verdict)),
    figBox("cause", word(r.cause)),
    figBox("P(stiction)", Number.isFinite(r.probability) ? fmt(r.probability, 2) : "–"),
    figBox(`S (${sUnit(q)})`, fmt(q.S, 2), q.S == null ? "" : S_FROM[q.S_source]),
    figBox(`J (${sUnit(q)})`, fmt(q.J, 2), q.J == null ? "" : J_FROM[q.J_source]),
    figBox("period", period == null && swing == null ? "none" : periodText, period == null && swing == null ? "(no regular oscillation)" : ""),
    figBox("samples × ts", `${r.n ?? "–"} × ${fmt(r.ts, 2)} s`),
  );
  // why the verdict is what it is, in the engine's words (e.g. what an inconclusive loop needs)
  document.getElementById("verdict-reason").textContent = r.reason ? `Why: ${r.reason}` : "";
  // a verdict that one threshold's 10 % move flips (report keys marginal, marginal_reasons)
  const marg = document.getElementById("verdict-marginal");
  marg.hidden = !r.marginal;
  marg.textContent = r.marginal ? `marginal: ${(r.marginal_reasons || []).join("; ")}` : "";
  const w = get(r, "data_quality.warnings") || [];
  document.getElementById("warnings").replaceChildren(...w.map((x) => el("li", {}, x)));
}

// Where the reported S comes from (report key quantification.S_source).
const S_FROM = {
  identification: "(Hammerstein fit)",
  ellipse_cluster: "(ellipse + cluster)",
  stickslip_mv: "(valve position episodes)",
  stickslip: "(stuck-then-slip episodes)",
  model_check: "(model check)",
};
// Where the reported J comes from (report key quantification.J_source).
const J_FROM = { identification: "(Hammerstein fit)", model_check: "(model check refit)" };

function renderPhase(r) {
  const q = r.quantification || {};
  const ph = get(r, "plots.phase");
  const e = ph && ph.ellipse;
  document.getElementById("phase-figs").replaceChildren(
    figBox("S ellipse", fmt(q.S_ellipse, 2)),
    figBox("S cluster", fmt(q.S_cluster, 2)),
    figBox(`S (${sUnit(q)})`, fmt(q.S, 2), q.S == null ? "" : S_FROM[q.S_source]),
    ...(ph && ph.S_band ? [figBox("band drawn", `S ${fmt(ph.S_band_S ?? q.S, 2)}`, S_FROM[ph.S_band_source ?? q.S_source] || "")] : []),
    ...(e ? [figBox("ellipse a, b", `${fmt(e.a, 2)}, ${fmt(e.b, 2)}`), figBox("angle α (°)", fmt(((e.alpha || 0) * 180) / Math.PI, 1))] : []),
  );
  return plot("phase-plot", P.phaseFigure(ph), "phase plot not available (no regular oscillation segment)");
}

function renderBicoherence(r) {
  const nl = r.nonlinearity || {};
  const b = get(r, "plots.bicoherence");
  // Each figure beside the test it belongs to, and the decision named by the test that made it:
  // the quadratic test (NGI > 0 and NLI > 0) or the 3 f0 (cubic) coupling (issue 18).
  const quad = typeof nl.quadratic === "boolean" ? nl.quadratic : null;
  const decided = { quadratic: "quadratic coupling (NGI and NLI > 0)", cubic: "3 f0 coupling (tricoherence)", "quadratic+cubic": "quadratic and 3 f0 coupling" }[nl.decided_by];
  const cubicText = nl.cubic == null ? "not applicable" : `${fmt(nl.tricoherence, 3)}`;
  document.getElementById("bic-figs").replaceChildren(
    figBox("NGI", fmt(nl.ngi, 3), vsThreshold(nl.ngi, b && b.ngi_threshold)),
    figBox("NLI", fmt(nl.nli, 3), vsThreshold(nl.nli, b && b.nli_threshold)),
    ...(quad === null ? [] : [figBox("quadratic test", quad ? "nonlinear" : "linear")]),
    ...(nl.cubic === undefined ? [] : [figBox("3 f0 coupling", cubicText, nl.cubic == null ? "" : vsThreshold(nl.tricoherence, nl.tricoherence_threshold))]),
    el("div", { class: "fact", id: "bic-decision" }, el("div", { class: "k" }, "nonlinear"), el("div", { class: "v" }, fmt(nl.nonlinear), nl.nonlinear && decided ? el("span", { class: "src" }, `by ${decided}`) : "")),
    ...(b && b.peak ? [figBox("peak (f1, f2)", `${fmt(b.peak.f1, 3)}, ${fmt(b.peak.f2, 3)}`)] : []),
  );
  return plot("bic-plot", P.bicoherenceFigure(b), "bicoherence map not available");
}

function renderYamashita(r) {
  const y = r.yamashita || {};
  const py = get(r, "plots.yamashita") || {};
  const thr = typeof py.threshold === "number" ? py.threshold : 0.25;
  document.getElementById("yam-figs").replaceChildren(
    figBox("ρ1", fmt(y.rho1 ?? py.rho1, 3), vsThreshold(y.rho1 ?? py.rho1, thr)),
    figBox("ρ3", fmt(y.rho3 ?? py.rho3, 3), vsThreshold(y.rho3 ?? py.rho3, thr)),
    figBox("pair", y.pair || "–"),
  );
  return plot("yam-plot", P.yamashitaFigure(py), "pattern counts not available");
}

/** The sentence on how the verdict was reached from the table: P(stiction) decides. */
function verdictRule(r) {
  if (!Number.isFinite(r.probability)) return r.reason ? `The verdict: ${r.reason}` : "";
  return `The verdict follows from P(stiction) = ${fmt(r.probability, 2)}, calibrated from the weighted votes below (score ${fmt(r.score, 2)}); rows saying n/a do not vote.`;
}

function renderEvidence(r) {
  // the report's own rows carry the reasons; the plots' copy is the fallback of older reports
  const ev = Array.isArray(r.evidence) && r.evidence.length ? r.evidence : get(r, "plots.evidence");
  const box = document.getElementById("evidence-table");
  if (!Array.isArray(ev) || !ev.length) box.replaceChildren(el("p", { class: "na" }, "evidence table not available"));
  else
    box.replaceChildren(
      el("p", { class: "small", id: "evidence-rule" }, verdictRule(r)),
      table(
        ["test", "value", "threshold", "says", "agrees", "why"],
        ev.map((x) => [x.test, fmt(x.value, 3), fmt(x.threshold, 3), word(x.says), el("span", { class: x.agrees ? "agree-yes" : "agree-no" }, x.says === "n/a" ? "–" : x.agrees ? "yes" : "no"), el("span", { class: "reason" }, x.reason || "–")]),
      ),
    );
  const ss = get(r, "plots.stickslip.episodes");
  const sbox = document.getElementById("stickslip-table");
  const why = get(r, "stickslip.reason");
  const note = why ? el("p", { class: "small muted", id: "stickslip-reason" }, why) : "";
  if (!Array.isArray(ss)) sbox.replaceChildren(el("p", { class: "na" }, "stick-slip episodes not available"), note);
  else if (!ss.length) sbox.replaceChildren(el("p", { class: "muted" }, "no stick-slip episode found"), note);
  else {
    // plant time (ISO stamps) or the time on the trend's axis; "show" zooms the trend onto it
    const plant = ss.some((x) => x.start_at);
    const when = (x, k) => (x[k + "_at"] ? x[k + "_at"].replace("T", " ").replace(/(\.\d+)?Z$/, "") : Number.isFinite(x["t_" + k]) ? P.duration(x["t_" + k]) : `sample ${fmt(x[k], 0)}`);
    const show = (x) => (Number.isFinite(x.t_start) ? el("button", { type: "button", class: "link", "data-episode": String(x.t_start), onclick: () => showOnTrend(x.t_start, x.t_stop) }, "show on trend") : "");
    sbox.replaceChildren(note, table([plant ? "start (UTC)" : "start", plant ? "stop (UTC)" : "stop", "lasted", "OP travel (%)", "PV jump", ""], ss.slice(0, 50).map((x) => [when(x, "start"), when(x, "stop"), x.lasted ?? "–", fmt(x.op_travel, 2), fmt(x.pv_jump, 3), show(x)])));
  }
}

function renderModelCheck(r) {
  const mc = r.model_check || {};
  const pmc = get(r, "plots.model_check");
  const bl = mc.baseline || {};
  const fi = mc.final || {};
  const f = Array.isArray(mc.findings) ? mc.findings : [];
  const nr = (m) => el("div", { class: "small muted" }, `held-out NRMSE ${fmt(m.nrmse, 3)}`);
  document.getElementById("mc-summary").replaceChildren(
    bl.model || fi.model
      ? el("div", { class: "grid2" }, el("div", { class: "fact" }, el("div", { class: "k" }, "baseline"), el("div", { class: "v long" }, bl.model || "–"), nr(bl)), el("div", { class: "fact" }, el("div", { class: "k" }, "final"), el("div", { class: "v long" }, fi.model || "–"), nr(fi)))
      : el("p", { class: "na" }, "model check not available for this loop"),
  );
  // A large disagreement no extension explains is said plainly, never as "the baseline explains".
  const unexplained = mc.unexplained ? el("p", { class: "mc-unexplained" }, mc.unexplained) : "";
  const q = r.quantification || {};
  const refit = bl.model || fi.model
    ? el("p", { class: "small muted", id: "mc-note" }, `The S and J inside the model texts are the model check's own refit on the fit part; the report's S ${fmt(q.S, 2)} and J ${fmt(q.J, 2)} ${J_FROM[q.J_source] || S_FROM[q.S_source] || ""} are in the summary.`)
    : "";
  document.getElementById("mc-summary").append(refit);
  document.getElementById("mc-findings").replaceChildren(
    f.length
      ? table(["cause", "evidence", "extension", "NRMSE before", "NRMSE after", "gain"], f.map((x) => [word(x.cause), x.evidence ?? "–", x.extension ?? "–", fmt(x.nrmse_before, 3), fmt(x.nrmse_after, 3), fmt(x.gain, 3)]))
      : bl.model && !mc.unexplained
        ? el("p", { class: "muted" }, "no finding: the baseline explains the data")
        : "",
    unexplained,
  );
  return Promise.all([
    plot("mc-plot", P.modelCheckFigure(pmc), "simulated PV not available"),
    plot("mc-spectrum", P.spectrumFigure(pmc), "residual spectrum not available"),
    plot("mc-residual", P.residualFigure(pmc), "residual against the operating point not available"),
    plot("mc-phase", P.modelPhaseFigure(pmc), "simulated phase plot not available"),
  ]);
}

function renderCompensation(r) {
  const c = r.compensation || {};
  // The what-if route needs a stiction estimate S > 0 (it answers 409 otherwise).
  const S = get(r, "quantification.S");
  const canSim = typeof S === "number" && S > 0;
  document.getElementById("wi-controls").hidden = !canSim;
  if (!canSim) na("wi-plot", "no stiction estimate: nothing to compensate");
  else renderWhatifSettings();
  const bi = c.backlash_inverse || {};
  const kn = c.knocker || {};
  document.getElementById("comp-settings").replaceChildren(
    el("h3", {}, "Suggested settings"),
    table(["compensator", "setting", "value"], [
      ["backlash inverse", "d+ (%)", fmt(bi.d_plus, 2)],
      ["backlash inverse", "d− (%)", fmt(bi.d_minus, 2)],
      ["knocker", "amplitude a (%)", fmt(kn.a, 2)],
      ["knocker", "pulse width τ (s)", fmt(kn.tau, 2)],
      ["knocker", "period hk (s)", fmt(kn.hk, 2)],
    ]),
  );
  const pr = c.predicted && typeof c.predicted === "object" ? c.predicted : null;
  const m = c.measured && typeof c.measured === "object" ? c.measured : null;
  const sim = c.simulated && typeof c.simulated === "object" ? c.simulated : null;
  // The measured loop beside the model's own run: a prediction is given only where they agree.
  const cycle = m
    ? table(["", "var PV", "var OP", "PV amplitude", "period (s)"], [
        ["measured", fmt(m.var_pv, 3), fmt(m.var_op, 3), fmt(m.pv_amplitude, 3), fmt(m.period, 0)],
        ...(sim ? [["model, no compensation", fmt(sim.var_pv, 3), fmt(sim.var_op, 3), fmt(sim.pv_amplitude, 3), fmt(sim.period, 0)]] : []),
      ])
    : "";
  document.getElementById("comp-predicted").replaceChildren(
    el("h3", {}, "Predicted on the identified model"),
    cycle,
    c.withheld
      ? el("p", { class: "warnings", id: "comp-withheld" }, c.withheld)
      : pr && Object.keys(pr).length
        ? table(["compensator", "var PV", "var OP", "var MV", "IAE"], Object.entries(pr).map(([k, v]) => [word(k).replace(/_/g, " "), fmt(v && v.var_pv, 3), fmt(v && v.var_op, 3), fmt(v && v.var_mv, 3), fmt(v && v.iae, 1)]))
        : el("p", { class: "na" }, "predictions not available"),
    c.controller_source ? el("p", { class: "small muted" }, `controller tuning: ${c.controller_source === "supplied" ? "supplied" : "identified from the data"}`) : "",
  );
  if (canSim) loadTuning(c);
}

// --- the controller tuning: tried in the what-if, stored with the loop for its analysis ---
async function loadTuning(c) {
  const ctrl = get(c, "loop_model.controller") || {};
  const note = document.getElementById("wi-tuning-note");
  const kc = document.getElementById("wi-kc");
  const ti = document.getElementById("wi-ti");
  // The model's PI as placeholders: empty fields simulate the model as it is.
  kc.placeholder = typeof ctrl.Kc === "number" ? fmt(Math.abs(ctrl.Kc), 3) : "model's";
  ti.placeholder = typeof ctrl.Ti === "number" ? fmt(ctrl.Ti, 3) : "none";
  if (typeof ctrl.Kc === "number") document.getElementById("wi-action").value = ctrl.Kc < 0 ? "direct" : "reverse";
  try {
    const st = await api(base + "/tuning");
    const t = st && st.tuning;
    if (t) {
      kc.value = String(t.Kc);
      ti.value = t.Ti == null ? "" : String(t.Ti);
      document.getElementById("wi-action").value = t.action;
    }
    say(note, t ? "Stored tuning (the analysis uses it)." : "No tuning stored: the analysis identifies the PI from the data.");
  } catch (err) {
    say(note, `Could not read the stored tuning: ${err.message}`, "error");
  }
}

/** {Kc, Ti, action} from the fields, null when Kc is empty; throws on a value the route refuses. */
function tuningFromFields() {
  const kc = document.getElementById("wi-kc").value.trim();
  const ti = document.getElementById("wi-ti").value.trim();
  if (kc === "") return null;
  const Kc = Number(kc);
  const Ti = ti === "" ? null : Number(ti);
  if (!(Kc > 0)) throw new Error("Kc must be a number > 0 (the sign is the action)");
  if (Ti !== null && !(Ti > 0)) throw new Error("Ti must be > 0 seconds, or empty for P only");
  return { Kc, Ti, action: document.getElementById("wi-action").value };
}

async function storeTuning() {
  const note = document.getElementById("wi-tuning-note");
  let tuning;
  try {
    tuning = tuningFromFields();
  } catch (err) {
    return say(note, err.message, "error");
  }
  if (!tuning) return say(note, "Enter Kc (and Ti) to store a tuning.", "error");
  try {
    const res = await api(base + "/tuning", { method: "POST", json: tuning });
    say(note, "Tuning stored; the loop is analysed again with it…");
    const id = res && res.job_id;
    for (let i = 0; id && i < 200; i++) {
      await new Promise((ok) => setTimeout(ok, 1500));
      const job = await api("/jobs/" + encodeURIComponent(id));
      if (job.state === "done" || job.state === "failed") break;
    }
    await load();
  } catch (err) {
    say(note, err.status === 403 ? "Storing a tuning needs an admin token." : `Could not store the tuning: ${err.message}`, "error");
  }
}

// Settings the what-if route takes per compensator, prefilled from the report's suggestion.
const WI_SETTINGS = {
  none: [],
  backlash_inverse: [["d_plus", "d+ (%)", "compensation.backlash_inverse.d_plus"], ["d_minus", "d− (%)", "compensation.backlash_inverse.d_minus"]],
  knocker: [["a", "a (%)", "compensation.knocker.a"], ["tau", "τ (s)", "compensation.knocker.tau"], ["hk", "hk (s)", "compensation.knocker.hk"]],
  adaptive_inverse: [],
};

function renderWhatifSettings() {
  const comp = document.getElementById("wi-comp").value;
  const box = document.getElementById("wi-settings");
  box.replaceChildren(
    ...(WI_SETTINGS[comp] || []).map(([key, label, path]) => {
      const v = report ? get(report, path) : null;
      const input = el("input", { type: "number", step: "any", "data-key": key, value: typeof v === "number" ? String(Number(v.toPrecision(6))) : "", placeholder: "default", size: 6 });
      return el("label", {}, label, input);
    }),
  );
}

async function runWhatif() {
  const msg = document.getElementById("wi-msg");
  const btn = document.getElementById("wi-run");
  const comp = document.getElementById("wi-comp").value;
  const settings = {};
  for (const input of document.querySelectorAll("#wi-settings input[data-key]")) {
    if (input.value !== "" && Number.isFinite(Number(input.value))) settings[input.dataset.key] = Number(input.value);
  }
  // whatever happens now, the previous run's result is not this run's
  document.getElementById("wi-result").replaceChildren();
  busy("wi-plot", "what-if running…");
  let tuning;
  try {
    tuning = tuningFromFields();
  } catch (err) {
    na("wi-plot", "what-if not run");
    return say(msg, err.message, "error");
  }
  btn.disabled = true;
  say(msg, "Simulating the identified loop without and with the compensator…");
  try {
    const res = await api(base + "/whatif", { method: "POST", json: { compensator: comp, ...(Object.keys(settings).length ? { settings } : {}), ...(tuning ? { tuning } : {}) } });
    await plot("wi-plot", P.whatifFigure(res, get(report, "compensation.operating_point")), "the what-if route returned no series");
    const pr = res && res.predicted && typeof res.predicted === "object" ? res.predicted : {};
    const used = res && res.settings && typeof res.settings === "object" ? Object.entries(res.settings).filter(([, v]) => typeof v === "number" || typeof v === "string") : [];
    document.getElementById("wi-result").replaceChildren(
      Object.keys(pr).length ? table(["run", "var PV", "var OP", "var MV", "IAE"], Object.entries(pr).map(([k, v]) => [k === "with" ? `with ${word(comp).replace(/_/g, " ")}` : "without", fmt(v && v.var_pv, 3), fmt(v && v.var_op, 3), fmt(v && v.var_mv, 3), fmt(v && v.iae, 1)])) : "",
      used.length ? el("p", { class: "small muted" }, "settings used: " + used.map(([k, v]) => `${k} = ${typeof v === "number" ? fmt(v, 3) : v}`).join(", ")) : "",
      res && res.controller ? el("p", { class: "small muted", id: "wi-controller" }, `PI simulated: Kc ${fmt(res.controller.Kc, 3)}, Ti ${res.controller.Ti == null ? "none" : fmt(res.controller.Ti, 3) + " s"} (${res.controller.source})`) : "",
      res && res.withheld
        ? el("p", { class: "warnings", id: "wi-withheld" }, res.withheld)
        : tuning
          ? el("p", { class: "small", id: "wi-withheld" }, "With this tuning the model reproduces the measured loop: store it so that the analysis predicts with it.")
          : "",
      ...((res && res.warnings) || []).map((w) => el("p", { class: "warnings" }, w)),
    );
    say(msg, "");
  } catch (err) {
    document.getElementById("wi-result").replaceChildren();
    na("wi-plot", "what-if not available");
    say(msg, err.status === 403 ? "What-if needs an admin token." : `What-if failed: ${err.message}`, "error");
  } finally {
    btn.disabled = false;
  }
}

// --- trends: overview once, the zoomed window refined from /series ---
let overview = null;
let fullRange = null;
let refineSeq = 0;
let axis = null; // P.timeAxis of the loop: plant time or readable durations

/** Zoom the trend onto [a, b] (s on the loop's axis) with some context either side. */
function showOnTrend(a, b) {
  const node = document.getElementById("trend-plot");
  if (!axis || !node.layout) return;
  const pad = Math.max(b - a, 1) * 2;
  node.scrollIntoView({ block: "center" });
  return Plotly.relayout(node, { "xaxis.range": [axis.toX(a - pad), axis.toX(b + pad)] });
}

function merge(ov, det, lo, hi) {
  // Overview outside [lo, hi], full detail inside: the range slider keeps the whole record.
  const out = { t: [], sp: [], pv: [], op: [], mv: [] };
  const keys = ["sp", "pv", "op", "mv"];
  const push = (s, i) => {
    out.t.push(s.t[i]);
    for (const k of keys) out[k].push(s[k].length ? s[k][i] : null);
  };
  ov.t.forEach((t, i) => t < lo && push(ov, i));
  det.t.forEach((_, i) => push(det, i));
  ov.t.forEach((t, i) => t > hi && push(ov, i));
  return out;
}

async function loadTrends() {
  try {
    const res = await api(`${base}/series?max_points=${MAX_POINTS}`);
    const raw = P.normSeries(res);
    if (!raw) return na("trend-plot", "no trend data stored for this loop");
    axis = P.timeAxis(raw.clock, raw.t[raw.t.length - 1] - raw.t[0]);
    overview = P.normSeries(res, axis);
    const nums = overview.t.filter((x) => typeof x === "number");
    fullRange = nums.length ? [nums[0], nums[nums.length - 1]] : undefined;
    const node = document.getElementById("trend-plot");
    await Plotly.react(node, P.trendTraces(overview), P.trendLayout(fullRange, axis), CONFIG);
    let timer = null;
    node.on("plotly_relayout", (ev) => {
      const lo = ev["xaxis.range[0]"] ?? (ev["xaxis.range"] && ev["xaxis.range"][0]);
      const hi = ev["xaxis.range[1]"] ?? (ev["xaxis.range"] && ev["xaxis.range"][1]);
      const reset = ev["xaxis.autorange"] === true;
      if (lo === undefined && !reset) return;
      clearTimeout(timer);
      timer = setTimeout(() => refine(reset ? null : [lo, hi]), 200);
    });
  } catch (err) {
    na("trend-plot", `trends not available: ${err.message}`);
  }
}

/** Keyboard route to the same zoom: move or scale the visible window, then refine it. */
function zoomBy(kind) {
  const node = document.getElementById("trend-plot");
  if (!fullRange || !node.layout || !node.layout.xaxis) return;
  const [f0, f1] = fullRange;
  const [r0, r1] = (node.layout.xaxis.range || fullRange).map((v) => axis.toX(axis.toS(v)));
  const w = r1 - r0;
  let lo = r0;
  let hi = r1;
  if (kind === "all") return Plotly.relayout(node, { "xaxis.autorange": true });
  if (kind === "in") [lo, hi] = [r0 + w / 4, r1 - w / 4];
  if (kind === "out") [lo, hi] = [r0 - w / 2, r1 + w / 2];
  if (kind === "earlier") [lo, hi] = [r0 - w / 2, r1 - w / 2];
  if (kind === "later") [lo, hi] = [r0 + w / 2, r1 + w / 2];
  const span = Math.min(hi - lo, f1 - f0);
  lo = Math.max(f0, Math.min(lo, f1 - span));
  return Plotly.relayout(node, { "xaxis.range": [lo, lo + span] });
}

async function refine(range) {
  const seq = ++refineSeq;
  const node = document.getElementById("trend-plot");
  const layout = P.trendLayout(fullRange, axis);
  if (!range) {
    await Plotly.react(node, P.trendTraces(overview), layout, CONFIG);
    return;
  }
  // axis values (Plotly's date strings on a plant clock) -> seconds; plant time is asked in ISO 8601
  const [s0, s1] = range.map(axis.toS);
  const [lo, hi] = [axis.toX(s0), axis.toX(s1)];
  const q = (t) => encodeURIComponent(axis.type === "date" ? new Date(t * 1000).toISOString() : String(t));
  try {
    const det = P.normSeries(await api(`${base}/series?start=${q(s0)}&end=${q(s1)}&max_points=${MAX_POINTS}`), axis);
    if (seq !== refineSeq || !det) return;
    layout.xaxis = { ...layout.xaxis, autorange: false, range: [lo, hi] };
    node.dataset.refined = `${lo},${hi},${det.t.length}`;
    await Plotly.react(node, P.trendTraces(merge(overview, det, lo, hi)), layout, CONFIG);
  } catch (err) {
    say(document.getElementById("loop-msg"), `Could not refine the trend: ${err.message}`, "error");
  }
}

/** What the history markers' colours mean (common.js SEVERITIES, the triage list's too). */
function renderLegend() {
  document.getElementById("hist-legend").replaceChildren(
    ...SEVERITIES.filter((x) => x.key !== "pending").map((x) => el("li", {}, el("span", { class: `swatch sev-${x.key}`, "aria-hidden": "true" }), x.label)),
  );
}

async function loadHistory() {
  renderLegend();
  try {
    await plot("hist-plot", P.historyFigure(await api(base + "/history")), "no earlier analyses");
  } catch (err) {
    na("hist-plot", err.status === 404 ? "history not available" : `history not available: ${err.message}`);
  }
}

/**
 * The loop's triage row (exact name), so a loop not analysed yet is told apart
 * from an unknown one without asking /report for what it cannot have (409/404).
 */
async function triageRow() {
  const res = await api("/loops?" + new URLSearchParams({ q: loop, limit: "1000", offset: "0" }).toString());
  return ((res && res.loops) || []).find((r) => r.loop === loop) || null;
}

/** An unknown loop: one clear card, not every empty figure of a loop page. */
function noSuchLoop(msg) {
  for (const node of document.querySelectorAll("#main > .card, #main > .grid2")) if (node.id !== "summary") node.hidden = true;
  for (const sel of ["#facts", ".toc", ".loop-head button", "#loop-badge"]) for (const node of document.querySelectorAll(sel)) node.hidden = true;
  document.getElementById("loop-title").textContent = "No such loop";
  document.body.dataset.state = "unknown";
  say(msg, `No loop named “${loop}”. Open the triage list to find it, or upload its data there.`, "error");
  document.body.dataset.ready = "1";
}

let report = null;
let waited = 0;
async function load() {
  const msg = document.getElementById("loop-msg");
  document.getElementById("loop-title").textContent = loop;
  let row = null;
  try {
    row = await triageRow();
  } catch (err) {
    say(msg, `Could not load the loop: ${err.message}`, "error");
    return;
  }
  if (!row) {
    noSuchLoop(msg);
    return;
  }
  if (!row.verdict) {
    // Queued or running: look again shortly (for up to 10 minutes).
    say(msg, "This loop is not analysed yet; the page fills in when its analysis is done…");
    if (waited++ < 200) setTimeout(load, 3000);
    return;
  }
  try {
    // The report is a few KB; its plot arrays come from their own route, for the analysis just read.
    const resp = await api(base + "/report", { raw: true });
    report = await resp.json();
    const id = resp.headers.get("X-Analysis-Id");
    // without plots the figures say "not available"; the summary still shows
    report.plots = await api(`${base}/plots` + (id ? `?analysis_id=${encodeURIComponent(id)}` : "")).catch(() => null);
  } catch (err) {
    if (err.status === 404) return noSuchLoop(msg);
    say(msg, `Could not load the report: ${err.message}`, "error");
    for (const id of PLOT_IDS) na(id, "not available");
    return;
  }
  document.body.dataset.loop = loop;
  renderSummary(report);
  renderEvidence(report);
  renderCompensation(report);
  const jobs = [renderPhase(report), renderBicoherence(report), renderYamashita(report), renderModelCheck(report), loadTrends(), loadHistory()];
  const results = await Promise.allSettled(jobs);
  const bad = results.filter((x) => x.status === "rejected");
  if (bad.length) say(msg, `Some figures could not be drawn: ${bad.map((b) => b.reason && b.reason.message).join("; ")}`, "error");
  document.body.dataset.ready = "1";
}

let wired = false;
initSession(() => {
  if (!wired) {
    wired = true;
    document.getElementById("wi-run").addEventListener("click", runWhatif);
    document.getElementById("wi-comp").addEventListener("change", renderWhatifSettings);
    document.getElementById("wi-store").addEventListener("click", storeTuning);
    for (const b of document.querySelectorAll("[data-zoom]")) b.addEventListener("click", () => zoomBy(b.dataset.zoom));
    document.getElementById("exp-json").addEventListener("click", () => {
      if (!report) return;
      const a = el("a", { href: URL.createObjectURL(new Blob([JSON.stringify(report, null, 2)], { type: "application/json" })), download: `${safeName}.json` });
      document.body.append(a);
      a.click();
      a.remove();
    });
    document.getElementById("delete-loop").addEventListener("click", async () => {
      // DELETE /api/v1/loops/{loop} (admin): the loop, its data and every report; asked first.
      if (!window.confirm(`Delete loop “${loop}”, its stored data and all its reports? This cannot be undone.`)) return;
      try {
        await api(base, { method: "DELETE" });
        window.location.href = "/";
      } catch (err) {
        say(document.getElementById("loop-msg"), `Could not delete the loop: ${err.message}`, "error");
      }
    });
    document.getElementById("exp-html").addEventListener("click", async () => {
      try {
        await download(base + "/export.html", `${safeName}.html`);
      } catch (err) {
        say(document.getElementById("loop-msg"), `HTML export failed: ${err.message}`, "error");
      }
    });
  }
  load();
});
