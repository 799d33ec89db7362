// Upload: drag and drop CSVs, preview loops and column roles (header parsed here,
// the server re-reads everything), an editable mapping, then the job's progress.
import { ApiError, api, loopPath } from "./api.js";
import { el, say } from "./common.js";

const ROLES = ["t", "sp", "pv", "op", "mv"];
const ROLE_LABEL = { t: "time", sp: "SP", pv: "PV", op: "OP", mv: "MV / position" };
const TIME_NAMES = ["t", "timestamp", "time"];
const HEAD_BYTES = 256 * 1024;

/** Split one CSV line, honouring double quotes. */
export function splitCsvLine(line) {
  const out = [];
  let cur = "";
  let quoted = false;
  for (let i = 0; i < line.length; i++) {
    const c = line[i];
    if (quoted) {
      if (c === '"' && line[i + 1] === '"') {
        cur += '"';
        i++;
      } else if (c === '"') quoted = false;
      else cur += c;
    } else if (c === '"') quoted = true;
    else if (c === ",") {
      out.push(cur.trim());
      cur = "";
    } else cur += c;
  }
  out.push(cur.trim());
  return out;
}

const stem = (name) => name.replace(/\.[^.]*$/, "");

/** What the header says: format, loops and the default role of each column. */
export function inspectHead(fileName, text, whole) {
  const lines = text.replace(/^\uFEFF/, "").split(/\r?\n/);
  if (!whole) lines.pop(); // the last line of a slice may be cut
  const header = splitCsvLine(lines[0] || "");
  const lower = header.map((h) => h.toLowerCase());
  const find = (names) => {
    const i = lower.findIndex((h) => names.includes(h));
    return i >= 0 ? header[i] : "";
  };
  const timeCol = find(TIME_NAMES);
  const res = { file: fileName, columns: header, format: "wide", loops: [], notes: [] };
  if (header.length < 2) {
    res.notes.push("no CSV header with several columns found");
    return res;
  }
  if (lower.includes("tag") && lower.includes("value")) {
    res.format = "long";
    const ti = lower.indexOf("tag");
    const tags = new Map();
    for (const line of lines.slice(1)) {
      if (!line.trim()) continue;
      const tag = splitCsvLine(line)[ti] || "";
      const m = tag.match(/^(.*)\.(sp|pv|op|mv|pos)$/i);
      if (!m) continue;
      if (!tags.has(m[1])) tags.set(m[1], {});
      const role = m[2].toLowerCase() === "pos" ? "mv" : m[2].toLowerCase();
      tags.get(m[1])[role] = tag;
    }
    for (const [loop, roles] of tags) res.loops.push({ loop, roles: { t: timeCol, ...roles }, editable: false });
    if (!tags.size) res.notes.push("no TAG.PV / TAG.OP tags in the first rows");
    return res;
  }
  const groups = new Map();
  header.forEach((h) => {
    const m = h.match(/^(.*)\.(sp|pv|op|mv|pos)$/i);
    if (!m) return;
    if (!groups.has(m[1])) groups.set(m[1], {});
    const role = m[2].toLowerCase() === "pos" ? "mv" : m[2].toLowerCase();
    groups.get(m[1])[role] = h;
  });
  if (groups.size) {
    res.format = "wide, several loops";
    for (const [loop, roles] of groups) res.loops.push({ loop, roles: { t: timeCol, ...roles }, editable: true });
  } else {
    const roles = { t: timeCol, sp: find(["sp"]), pv: find(["pv"]), op: find(["op"]), mv: find(["mv", "pos"]) };
    res.loops.push({ loop: stem(fileName), roles, editable: true });
  }
  for (const lp of res.loops) {
    lp.defaults = { ...lp.roles };
    if (!lp.roles.pv || !lp.roles.op) res.notes.push(`${lp.loop}: no ${!lp.roles.pv ? "PV" : "OP"} column recognised; choose it below or the server will reject the file`);
  }
  if (!timeCol) res.notes.push("no t / timestamp column: give the sampling time below");
  return res;
}

function mb(n) {
  return n >= 1e6 ? (n / 1e6).toFixed(1) + " MB" : Math.max(1, Math.round(n / 1e3)) + " kB";
}

/** Say in the preview which loops exist already: the upload replaces their data. */
async function noteExisting(info) {
  for (const lp of info.loops.filter((x) => x.loop && x.loop.length <= 200)) {
    try {
      const res = await api("/loops?" + new URLSearchParams({ q: lp.loop, limit: "1000", offset: "0" }).toString());
      if (((res && res.loops) || []).some((r) => r.loop === lp.loop)) {
        lp.exists = true;
        info.notes.push(`${lp.loop} exists already: uploading replaces its data (its earlier analyses stay in its history)`);
      }
    } catch {
      // the preview works without it; the upload's reply says it too
    }
  }
}

export function initUpload({ onDone }) {
  const zone = document.getElementById("dropzone");
  const input = document.getElementById("file-input");
  const preview = document.getElementById("preview");
  const filesBox = document.getElementById("preview-files");
  const msg = document.getElementById("up-msg");
  const bar = document.getElementById("up-bar");
  const pct = document.getElementById("up-pct");
  const barBox = document.getElementById("up-progress");
  const barLabel = document.getElementById("up-bar-label");
  const send = document.getElementById("up-send");
  let items = []; // {file, info}

  const render = () => {
    filesBox.replaceChildren(
      ...items.map((it, fi) => {
        const info = it.info;
        const box = el(
          "div",
          { class: "pfile", "data-file": it.file.name },
          el("div", { class: "row" }, el("strong", {}, it.file.name), el("span", { class: "muted" }, ` ${mb(it.file.size)} · ${info.format} · ${info.loops.length} loop${info.loops.length === 1 ? "" : "s"}`), el("span", { class: "spacer" }), el("button", { type: "button", class: "link", "aria-label": `remove ${it.file.name}`, onclick: () => { items.splice(fi, 1); render(); } }, "remove")),
          info.notes.length ? el("ul", { class: "notes" }, info.notes.map((n) => el("li", {}, n))) : null,
        );
        if (info.loops.length) {
          const table = el(
            "table",
            { class: "roles" },
            el("thead", {}, el("tr", {}, el("th", { scope: "col" }, "loop"), ROLES.map((r) => el("th", { scope: "col" }, ROLE_LABEL[r])))),
            el(
              "tbody",
              {},
              info.loops.map((lp) =>
                el(
                  "tr",
                  { "data-loop": lp.loop },
                  el("th", { scope: "row" }, lp.loop),
                  ROLES.map((r) => {
                    if (!lp.editable) return el("td", {}, lp.roles[r] || "–");
                    const sel = el("select", { "aria-label": `${lp.loop} ${ROLE_LABEL[r]} column`, "data-role": r }, el("option", { value: "" }, "(none)"), info.columns.map((c) => el("option", { value: c }, c)));
                    sel.value = lp.roles[r] || "";
                    sel.addEventListener("change", () => {
                      lp.roles[r] = sel.value;
                    });
                    return el("td", {}, sel);
                  }),
                ),
              ),
            ),
          );
          box.append(el("div", { class: "table-wrap" }, table));
        }
        return box;
      }),
    );
    preview.hidden = items.length === 0;
  };

  const addFiles = async (fileList) => {
    say(msg, "");
    for (const file of fileList) {
      if (!/\.csv$/i.test(file.name) && file.type !== "text/csv") {
        say(msg, `${file.name}: not a CSV file, left out.`, "error");
        continue;
      }
      const whole = file.size <= HEAD_BYTES;
      const text = await file.slice(0, HEAD_BYTES).text();
      const info = inspectHead(file.name, text, whole);
      await noteExisting(info);
      items.push({ file, info });
    }
    render();
  };

  zone.addEventListener("click", () => input.click());
  zone.addEventListener("keydown", (ev) => {
    if (ev.key === "Enter" || ev.key === " ") {
      ev.preventDefault();
      input.click();
    }
  });
  input.addEventListener("change", () => {
    addFiles([...input.files]);
    input.value = "";
  });
  for (const t of ["dragenter", "dragover"]) {
    zone.addEventListener(t, (ev) => {
      ev.preventDefault();
      zone.classList.add("over");
    });
  }
  for (const t of ["dragleave", "drop"]) zone.addEventListener(t, () => zone.classList.remove("over"));
  zone.addEventListener("drop", (ev) => {
    ev.preventDefault();
    addFiles([...(ev.dataTransfer ? ev.dataTransfer.files : [])]);
  });
  document.getElementById("up-cancel").addEventListener("click", () => {
    items = [];
    render();
    say(msg, "");
  });

  /** The mapping of one file when the user changed a default role, else null. */
  const mappingOf = (info) => {
    const edited = info.loops.filter((lp) => lp.editable && ROLES.some((r) => (lp.roles[r] || "") !== (lp.defaults[r] || "")));
    if (!edited.length) return null;
    const clean = (roles) => Object.fromEntries(ROLES.filter((r) => roles[r]).map((r) => [r, roles[r]]));
    if (info.loops.length === 1) return clean(info.loops[0].roles);
    // Several loops: {t: column, TAG: {role: column}} (app.ingest.parse_mapping).
    const out = {};
    const t = info.loops.find((lp) => lp.roles.t);
    if (t) out.t = t.roles.t;
    for (const lp of info.loops) out[lp.loop] = clean({ ...lp.roles, t: "" });
    return out;
  };

  const rejectText = (file, err) => {
    if (err instanceof ApiError && err.status === 413) return `${file}: rejected, larger than the server's upload limit (413). Split the file or ask for a higher LOOPSCOPE_MAX_UPLOAD_BYTES.`;
    if (err instanceof ApiError && err.status === 422) return `${file}: rejected, ${err.message}`;
    if (err instanceof ApiError && err.status === 403) return `${file}: this token is read-only; uploads need an admin token.`;
    return `${file}: upload failed, ${err.message}`;
  };

  const pollJobs = async (jobs) => {
    barBox.hidden = false;
    const errors = [];
    const done = new Set();
    for (;;) {
      const states = await Promise.all(
        jobs.map((j) =>
          done.has(j.job_id)
            ? Promise.resolve(j.last)
            : api("/jobs/" + encodeURIComponent(j.job_id)).catch((err) => ({ state: "failed", progress: 1, error: err.message })),
        ),
      );
      states.forEach((s, i) => {
        jobs[i].last = s;
        if (s && (s.state === "done" || s.state === "failed") && !done.has(jobs[i].job_id)) {
          done.add(jobs[i].job_id);
          if (s.state === "failed") errors.push(`${jobs[i].label}: analysis failed, ${s.error || "no reason given"}`);
          for (const lp of (s && s.loops) || []) {
            if (lp && lp.state === "failed") errors.push(`${lp.loop}: analysis failed, ${lp.error || "no reason given"}`);
          }
        }
      });
      const p = states.reduce((a, s) => a + (s && s.state === "done" ? 1 : Math.min(1, Math.max(0, Number(s && s.progress) || 0))), 0) / jobs.length;
      bar.value = p;
      pct.textContent = Math.round(p * 100) + " %";
      const running = states.filter((s) => s && s.state === "running").length;
      barLabel.textContent = done.size === jobs.length ? "Analysis finished" : running ? "Analysing…" : "Queued…";
      if (done.size === jobs.length) break;
      await new Promise((r) => setTimeout(r, 400));
    }
    return errors;
  };

  send.addEventListener("click", async () => {
    if (!items.length) return;
    send.disabled = true;
    say(msg, "Uploading…");
    const ts = document.getElementById("up-ts").value;
    const loopType = document.getElementById("up-type").value;
    // Files with an edited mapping go one per request (a mapping is per request).
    const plain = items.filter((it) => !mappingOf(it.info));
    const batches = (plain.length ? [{ items: plain, mapping: null }] : []).concat(items.filter((it) => mappingOf(it.info)).map((it) => ({ items: [it], mapping: mappingOf(it.info) })));
    const jobs = [];
    const errors = [];
    const accepted = [];
    const notes = [];
    for (const b of batches) {
      const form = new FormData();
      for (const it of b.items) form.append("files", it.file, it.file.name);
      if (b.mapping) form.append("mapping", JSON.stringify(b.mapping));
      if (ts) form.append("ts", ts);
      if (loopType) form.append("loop_type", loopType);
      const label = b.items.map((it) => it.file.name).join(", ");
      try {
        const res = await api("/datasets", { method: "POST", form });
        for (const lp of (res && res.loops) || []) accepted.push(typeof lp === "string" ? lp : lp.loop || lp.name || JSON.stringify(lp));
        for (const f of (res && res.files) || []) {
          if (f && f.error) errors.push(`${f.file}: rejected, ${f.error}`);
          for (const n of (f && f.notes) || []) notes.push(`${f.file}: ${n}`);
        }
        if (res && res.job_id) jobs.push({ job_id: res.job_id, label });
      } catch (err) {
        errors.push(rejectText(label, err));
      }
    }
    items = [];
    render();
    if (jobs.length) {
      say(msg, `Accepted ${accepted.length} loop${accepted.length === 1 ? "" : "s"}: ${accepted.join(", ")}. Analysing…`);
      bar.value = 0;
      errors.push(...(await pollJobs(jobs)));
    }
    send.disabled = false;
    const region = msg;
    region.replaceChildren();
    if (accepted.length) {
      region.append(
        el("div", { class: "msg msg-ok", role: "status" }, `Analysed ${accepted.length} loop${accepted.length === 1 ? "" : "s"}: `, accepted.flatMap((l, i) => [i ? ", " : "", el("a", { href: loopPath(l) }, l)])),
      );
    }
    for (const n of notes) region.append(el("div", { class: "msg msg-info" }, n));
    for (const e of errors) region.append(el("div", { class: "msg msg-error", role: "alert" }, e));
    onDone();
  });
}
