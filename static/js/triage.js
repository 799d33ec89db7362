// The triage list at `/`: fleet view, sortable/filterable paged table, upload.
import { api, download, loopPath } from "./api.js";
import { SEVERITIES, SEVERITY_COLOR, el, fmt, fmtTime, initSession, plotlyText, say, severityOf, verdictBadge, word } from "./common.js";
import { initUpload } from "./upload.js";

// The server sorts; "-key" is descending. "severity" (the default) puts stiction first,
// larger S first, then inconclusive, then the rest.
const state = { sort: "severity", desc: false, verdict: "", cause: "", q: "", limit: 50, offset: 0, total: 0 };
const VERDICTS = ["stiction", "inconclusive", "no_stiction"];
const STUCK = "stuck_valve_or_dead_instrument";
const PLOT_CONFIG = { displaylogo: false, responsive: true, modeBarButtonsToRemove: ["lasso2d", "select2d"] };

function readUrlState() {
  const p = new URLSearchParams(window.location.search);
  if (p.has("verdict")) state.verdict = p.get("verdict");
  if (p.has("cause")) state.cause = p.get("cause");
  if (p.has("q")) state.q = p.get("q");
  if (p.has("sort")) {
    const s = p.get("sort");
    const key = s.replace(/^-/, "");
    if (TWO_WAY.has(key) || key === "severity" || key === "verdict") {
      state.desc = s.startsWith("-");
      state.sort = key;
    }
  }
  if (p.has("offset")) state.offset = Math.max(0, parseInt(p.get("offset"), 10) || 0);
  if (p.has("limit")) state.limit = Math.max(1, parseInt(p.get("limit"), 10) || 50);
}

function writeUrlState() {
  const p = new URLSearchParams();
  if (state.verdict) p.set("verdict", state.verdict);
  if (state.cause) p.set("cause", state.cause);
  if (state.q) p.set("q", state.q);
  if (state.sort !== "severity") p.set("sort", sortParam());
  if (state.offset) p.set("offset", state.offset);
  if (state.limit !== 50) p.set("limit", state.limit);
  const qs = p.toString();
  window.history.replaceState(null, "", "/" + (qs ? "?" + qs : ""));
}

// Sort keys the API knows, and which can run both ways.
const TWO_WAY = new Set(["loop", "S", "period", "analysed_at", "severity", "verdict"]);
const sortParam = () => (state.desc && TWO_WAY.has(state.sort) ? "-" : "") + state.sort;

function queryString({ limit = state.limit, offset = state.offset, verdict = state.verdict, cause = state.cause, q = state.q } = {}) {
  const p = new URLSearchParams();
  p.set("sort", sortParam());
  if (verdict) p.set("verdict", verdict);
  if (cause) p.set("cause", cause);
  if (q) p.set("q", q);
  p.set("limit", limit);
  p.set("offset", offset);
  return p.toString();
}

function row(r) {
  const sev = severityOf(r);
  const warnings = Array.isArray(r.warnings) ? r.warnings : [];
  const link = el("a", { href: loopPath(r.loop), class: "loop-link" }, r.loop);
  return el(
    "tr",
    { class: `sev-row sev-${sev}`, "data-loop": r.loop, "data-severity": sev },
    el("th", { scope: "row" }, el("span", { class: "swatch", style: `background:${SEVERITY_COLOR[sev]}`, "aria-hidden": "true" }), link),
    el("td", {}, verdictBadge(r.verdict, sev),
      Number.isFinite(r.probability) ? el("span", { class: "muted small prob", title: "P(stiction), calibrated" }, ` P ${fmt(r.probability, 2)}`) : "",
      r.marginal
        ? el("span", { class: "marginal", title: `marginal: ${(r.marginal_reasons || []).join("; ")}` }, " marginal") : null),
    el("td", {}, word(r.cause)),
    el("td", { class: "num" }, fmt(r.S, 2)),
    el("td", { class: "num" }, fmt(r.period, 0)),
    el(
      "td",
      { class: "warn-cell" },
      warnings.length
        ? el("details", {}, el("summary", {}, `${warnings.length} warning${warnings.length > 1 ? "s" : ""}`), el("ul", {}, warnings.map((w) => el("li", {}, w))))
        : el("span", { class: "muted" }, "ok"),
    ),
    el("td", {}, fmtTime(r.analysed_at)),
  );
}

let listSeq = 0;
async function loadList() {
  const seq = ++listSeq;
  const body = document.getElementById("loops-body");
  const msg = document.getElementById("list-msg");
  writeUrlState();
  for (const b of document.querySelectorAll("th button[data-sort]")) {
    const on = b.dataset.sort === state.sort;
    const dir = state.sort === "severity" ? "descending" : state.desc ? "descending" : "ascending";
    b.closest("th").setAttribute("aria-sort", on ? dir : "none");
  }
  try {
    const res = await api("/loops?" + queryString());
    if (seq !== listSeq) return;
    const loops = (res && res.loops) || [];
    state.total = Number.isFinite(res && res.total) ? res.total : loops.length;
    body.replaceChildren(...loops.map(row));
    if (!loops.length) {
      body.append(el("tr", {}, el("td", { colspan: 7, class: "muted empty" }, state.q || state.verdict || state.cause ? "No loop matches the filter." : "No loops yet: upload CSV files above.")));
    }
    const first = loops.length ? state.offset + 1 : 0;
    document.getElementById("pg-info").textContent = `${first}–${state.offset + loops.length} of ${state.total}`;
    document.getElementById("pg-prev").disabled = state.offset <= 0;
    document.getElementById("pg-next").disabled = state.offset + loops.length >= state.total;
    say(msg, "");
  } catch (err) {
    if (seq !== listSeq) return;
    say(msg, `Could not load the loop list: ${err.message}`, "error");
  }
}

/** Fleet view: counts per verdict from `total` (limit=1 requests) and a treemap of the worst loops. */
async function loadFleet() {
  const node = document.getElementById("fleet-plot");
  if (!window.Plotly) return;
  try {
    const q = state.q;
    const totals = await Promise.all(
      ["", ...VERDICTS].map((v) => api("/loops?" + queryString({ limit: 1, offset: 0, verdict: v, cause: "", q })).then((r) => (r && Number.isFinite(r.total) ? r.total : 0))),
    );
    // The stuck valves / dead transmitters are a finding to act on: counted on their filter option.
    const stuck = await api("/loops?" + queryString({ limit: 1, offset: 0, verdict: "", cause: STUCK, q }));
    const opt = document.querySelector(`#f-cause option[value="${STUCK}"]`);
    if (opt) opt.textContent = `stuck valve or dead transmitter (${stuck && Number.isFinite(stuck.total) ? stuck.total : 0})`;
    const [all, ...per] = totals;
    const pending = Math.max(0, all - per.reduce((a, b) => a + b, 0));
    document.getElementById("fleet-total").textContent = `${all} loop${all === 1 ? "" : "s"}`;
    const labels = ["stiction", "inconclusive", "no stiction", "not analysed"];
    const colors = [SEVERITY_COLOR.severe, SEVERITY_COLOR.inconclusive, SEVERITY_COLOR.ok, SEVERITY_COLOR.pending];
    const counts = [...per, pending];
    // The worst loops (by S, server-sorted) as a treemap, one page only so it stays fast.
    const worst = await api("/loops?" + new URLSearchParams({ sort: "-S", verdict: "stiction", limit: "200", offset: "0", ...(q ? { q } : {}) }).toString());
    const wl = ((worst && worst.loops) || []).filter((r) => Number(r.S) > 0);
    const data = [
      {
        type: "bar",
        orientation: "h",
        x: counts,
        y: labels,
        marker: { color: colors },
        text: counts.map(String),
        textposition: "auto",
        hovertemplate: "%{y}: %{x} loops<extra></extra>",
        customdata: ["stiction", "inconclusive", "no_stiction", ""],
        xaxis: "x",
        yaxis: "y",
        name: "loops by verdict",
        showlegend: false,
      },
    ];
    if (wl.length) {
      data.push({
        type: "treemap",
        name: "worst loops",
        labels: wl.map((r) => plotlyText(r.loop)),
        customdata: wl.map((r) => r.loop),
        parents: wl.map(() => ""),
        values: wl.map((r) => Number(r.S)),
        marker: { colors: wl.map((r) => SEVERITY_COLOR[severityOf(r)]) },
        texttemplate: "%{label}<br>S %{value:.1f} %",
        textfont: { color: "#fff" },
        pathbar: { visible: false },
        hovertemplate: "%{label}: S = %{value:.2f} %<extra></extra>",
        domain: { x: [0.52, 1], y: [0, 1] },
      });
    }
    const layout = {
      margin: { l: 90, r: 10, t: 10, b: 30 },
      xaxis: { domain: wl.length ? [0, 0.46] : [0, 1], title: { text: "loops" }, rangemode: "tozero", tickformat: ",d", range: all ? undefined : [0, 1], dtick: all <= 10 ? 1 : undefined },
      yaxis: { autorange: "reversed" },
      height: 220,
    };
    await Plotly.react(node, data, layout, { ...PLOT_CONFIG, displayModeBar: false });
    if (!node.dataset.wired) {
      node.dataset.wired = "1";
      node.on("plotly_click", (ev) => {
        const p = ev && ev.points && ev.points[0];
        if (!p) return;
        if (p.data.type === "treemap") {
          if (typeof p.customdata === "string") window.location.href = loopPath(p.customdata);
          return;
        }
        const v = p.customdata;
        if (v === undefined) return;
        state.verdict = v;
        state.offset = 0;
        document.getElementById("f-verdict").value = v;
        loadList();
      });
    }
  } catch (err) {
    say(document.getElementById("list-msg"), `Could not load the fleet view: ${err.message}`, "error");
  }
}

function refresh() {
  loadList();
  loadFleet();
}

function wire() {
  readUrlState();
  const qIn = document.getElementById("f-q");
  const vSel = document.getElementById("f-verdict");
  const cSel = document.getElementById("f-cause");
  const lSel = document.getElementById("f-limit");
  qIn.value = state.q;
  vSel.value = state.verdict;
  cSel.value = state.cause;
  if ([...lSel.options].some((o) => o.value === String(state.limit))) lSel.value = String(state.limit);
  let timer = null;
  qIn.addEventListener("input", () => {
    clearTimeout(timer);
    timer = setTimeout(() => {
      state.q = qIn.value.trim();
      state.offset = 0;
      refresh();
    }, 250);
  });
  vSel.addEventListener("change", () => {
    state.verdict = vSel.value;
    state.offset = 0;
    loadList();
  });
  cSel.addEventListener("change", () => {
    state.cause = cSel.value;
    state.offset = 0;
    loadList();
  });
  lSel.addEventListener("change", () => {
    state.limit = parseInt(lSel.value, 10);
    state.offset = 0;
    loadList();
  });
  for (const b of document.querySelectorAll("th button[data-sort]")) {
    b.addEventListener("click", () => {
      const key = b.dataset.sort;
      if (!TWO_WAY.has(key)) state.desc = false;
      else if (state.sort === key) state.desc = !state.desc;
      else {
        state.sort = key;
        state.desc = key === "S" || key === "analysed_at" || key === "period";
      }
      state.offset = 0;
      loadList();
    });
  }
  document.getElementById("pg-prev").addEventListener("click", () => {
    state.offset = Math.max(0, state.offset - state.limit);
    loadList();
  });
  document.getElementById("pg-next").addEventListener("click", () => {
    state.offset += state.limit;
    loadList();
  });
  document.getElementById("export-csv").addEventListener("click", async () => {
    try {
      const p = new URLSearchParams(queryString({ limit: 100000, offset: 0 }));
      p.delete("limit");
      p.delete("offset");
      await download("/loops.csv?" + p.toString(), "loopscope-triage.csv");
    } catch (err) {
      say(document.getElementById("list-msg"), `CSV export failed: ${err.message}`, "error");
    }
  });
  initUpload({ onDone: refresh });
}

let wired = false;
initSession(() => {
  if (!wired) {
    wire();
    wired = true;
  }
  refresh();
});
