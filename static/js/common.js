// Shared page furniture: sign-in, role, formatting, severity colours.
import { api, captureTokenFromUrl, clearToken, getRole, getToken, setRole, setToken } from "./api.js";

/** Create an element: el("td", {class: "x", text: "y"}, child, ...). */
export function el(tag, attrs = {}, ...children) {
  const node = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (v === null || v === undefined || v === false) continue;
    if (k === "text") node.textContent = v;
    else if (k === "class") node.className = v;
    // through the CSSOM: a style attribute would be inline style, which the page's CSP refuses
    else if (k === "style") node.style.cssText = v;
    else if (k.startsWith("on") && typeof v === "function") node.addEventListener(k.slice(2), v);
    else node.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children.flat()) {
    if (c === null || c === undefined || c === false) continue;
    node.append(c instanceof Node ? c : document.createTextNode(String(c)));
  }
  return node;
}

/**
 * Text for a Plotly label, title or hover: Plotly renders <b>, <a href>, <br> and friends in
 * its strings, so names from the data are entity-escaped (Plotly turns the entities back into
 * the literal characters).
 */
export function plotlyText(s) {
  return String(s).replace(/&/g, "&amp;").replace(/</g, "&lt;").replace(/>/g, "&gt;");
}

export function fmt(x, digits = 2) {
  if (x === null || x === undefined || (typeof x === "number" && !Number.isFinite(x))) return "–";
  if (typeof x === "boolean") return x ? "yes" : "no";
  if (typeof x !== "number") return String(x);
  if (x !== 0 && (Math.abs(x) >= 1e5 || Math.abs(x) < 1e-3)) return x.toExponential(digits);
  return x.toFixed(digits);
}

export function fmtTime(iso) {
  if (!iso) return "–";
  const d = new Date(iso);
  if (Number.isNaN(d.getTime())) return String(iso);
  return d.toLocaleString(undefined, { year: "numeric", month: "short", day: "2-digit", hour: "2-digit", minute: "2-digit" });
}

/** Human words for the CONTRACT vocabularies. */
export const WORDS = {
  stiction: "stiction",
  no_stiction: "no stiction",
  inconclusive: "inconclusive",
  external_disturbance: "external disturbance",
  tuning: "tuning",
  none: "none",
  unknown: "unknown",
  stuck_valve_or_dead_instrument: "stuck valve or dead transmitter",
  slip_jump: "slip jump",
  integrating_process: "integrating process",
  valve_nonlinearity: "valve nonlinearity",
  quantization: "quantization",
  historian_compression: "historian compression",
  stiction_drift: "stiction drift",
};
export const word = (k) => (k === null || k === undefined ? "–" : WORDS[k] || String(k));

/**
 * Severity of a triage row: what an engineer should look at first.
 * Sticky valves with a large band first, then sticky ones, then loops that
 * oscillate for another reason, then undecided, then healthy.
 */
export const SEVERITIES = [
  { key: "severe", label: "stiction, S ≥ 2 %", color: "#b3261e" },
  { key: "stiction", label: "stiction, S < 2 %", color: "#e8710a" },
  { key: "oscillating", label: "oscillating, other cause", color: "#c9a100" },
  { key: "inconclusive", label: "inconclusive", color: "#7a7f87" },
  { key: "ok", label: "no stiction", color: "#2e7d32" },
  { key: "pending", label: "not analysed", color: "#b0b4ba" },
];
export const SEVERITY_COLOR = Object.fromEntries(SEVERITIES.map((s) => [s.key, s.color]));

export function severityOf(row) {
  const v = row && row.verdict;
  if (v === "stiction") return Number(row.S) >= 2 ? "severe" : "stiction";
  if (v === "inconclusive") return "inconclusive";
  if (v === "no_stiction") return row.cause && row.cause !== "none" && row.cause !== "unknown" ? "oscillating" : "ok";
  return "pending";
}

export function verdictBadge(verdict, severity) {
  return el("span", { class: `badge sev-${severity || "pending"}` }, word(verdict || "pending"));
}

/** Show a message in a live region; kind is info|ok|error. */
export function say(region, text, kind = "info") {
  region.replaceChildren();
  if (!text) return;
  region.append(el("div", { class: `msg msg-${kind}`, role: kind === "error" ? "alert" : "status" }, text));
}

function applyRole() {
  const ro = getRole() === "read_only";
  document.body.classList.toggle("read-only", ro);
  const note = document.getElementById("role-msg");
  if (note) note.hidden = !ro;
  const who = document.getElementById("whoami");
  if (who) who.textContent = getToken() ? (ro ? "signed in · read-only" : getRole() === "admin" ? "signed in · admin" : "signed in") : "";
}

/**
 * Ask the service who we are, when it says (role endpoints are optional);
 * otherwise the first 403 on a write marks the session read-only.
 */
// A route that tells the token's role, if the service has one (looked up in its OpenAPI
// document, so no probe ever answers 404); else the first 403 on a write tells.
const ROLE_ROUTES = ["/api/v1/auth/me", "/api/v1/me", "/api/v1/whoami", "/api/v1/tokens/me"];

async function roleEndpoint() {
  const cached = sessionStorage.getItem("loopscope.roleEndpoint");
  if (cached !== null) return cached;
  let found = "";
  try {
    const resp = await fetch("/openapi.json");
    if (resp.ok) {
      const paths = Object.keys((await resp.json()).paths || {});
      found = ROLE_ROUTES.find((r) => paths.includes(r)) || "";
    }
  } catch {
    /* no OpenAPI document: no role route */
  }
  sessionStorage.setItem("loopscope.roleEndpoint", found);
  return found;
}

async function detectRole() {
  if (getRole()) return;
  const path = await roleEndpoint();
  if (!path) return;
  try {
    const me = await api(path.replace(/^\/api\/v1/, ""));
    const role = String((me && (me.role || me.scope)) || "").toLowerCase();
    if (me && (me.read_only === true || me.can_write === false || /read/.test(role))) setRole("read_only");
    else if (me && (me.can_write === true || role === "admin")) setRole("admin");
  } catch {
    /* keep unknown */
  }
}

/**
 * Wire the header's sign-in form. Resolves once a token is present, then
 * `onReady()` runs (and runs again after a re-sign-in).
 */
export function initSession(onReady) {
  captureTokenFromUrl();
  const dialog = document.getElementById("signin");
  const form = document.getElementById("signin-form");
  const input = document.getElementById("signin-token");
  const msg = document.getElementById("signin-msg");
  const out = document.getElementById("signout");

  const start = async () => {
    dialog.hidden = true;
    document.getElementById("main").hidden = false;
    out.hidden = false;
    await detectRole();
    applyRole();
    onReady();
  };
  const ask = (text) => {
    document.getElementById("main").hidden = true;
    out.hidden = true;
    dialog.hidden = false;
    say(msg, text, text ? "error" : "info");
    applyRole();
    input.focus();
  };

  form.addEventListener("submit", (ev) => {
    ev.preventDefault();
    if (!input.value.trim()) return say(msg, "Paste the token `make run` printed.", "error");
    setToken(input.value);
    input.value = "";
    start();
  });
  out.addEventListener("click", () => {
    clearToken();
    ask("");
  });
  document.addEventListener("loopscope:unauthorised", () => {
    clearToken();
    ask("The token was not accepted (401). Sign in again.");
  });
  document.addEventListener("loopscope:role", applyRole);
  if (getToken()) start();
  else ask("");
}
