// The wrench commissioning console: registry, live twin session, diagnosis and evaluation of recordings.
// Talks to the service's /v1 routes (registry, writes with the token) and /ui/api (its own jobs).
"use strict";

const AXES = ["f_x", "f_y", "f_z", "m_x", "m_y", "m_z"];
const UNITS = ["N", "N", "N", "N·m", "N·m", "N·m"];
const POLL_MS = 250;     // the page asks for new decimated samples at 4 Hz (the server keeps 25 per second)
const WINDOW_S = 10;     // seconds of the session shown
const $ = (id) => document.getElementById(id);

function el(tag, attrs, ...children) {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs || {})) {
    if (k === "class") e.className = v; else if (k.startsWith("on")) e.addEventListener(k.slice(2), v);
    else if (v !== null && v !== undefined && v !== false) e.setAttribute(k, v === true ? "" : v);
  }
  for (const c of children) if (c !== null && c !== undefined) e.append(c.nodeType ? c : String(c));
  return e;
}

function notice(text, error) {
  const n = $("notice");
  n.textContent = text || "";
  n.className = error ? "error" : "";
}

function token() { return $("token").value.trim(); }

async function api(path, opts) {
  opts = Object.assign({method: "GET", headers: {}}, opts || {});
  if (token()) opts.headers["Authorization"] = "Bearer " + token();
  const res = await fetch(path, opts);
  const text = await res.text();
  let body = null;
  try { body = text ? JSON.parse(text) : null; } catch (e) { body = {detail: text}; }
  if (!res.ok) {
    const err = new Error((body && (body.detail || body.error)) || `${res.status} ${res.statusText}`);
    err.status = res.status;
    throw err;
  }
  return body;
}

const fmt = (v, digits) => (v === null || v === undefined || !isFinite(v)) ? "—" : (+v).toFixed(digits ?? 2);
// a table figure: integers as they are, others to 3 significant digits
const fig = (v) => (v === null || v === undefined || !isFinite(v)) ? "—"
  : Number.isInteger(v) ? String(v) : Math.abs(v) >= 1e5 || (v !== 0 && Math.abs(v) < 1e-3) ? v.toExponential(2)
  : String(+v.toPrecision(3));

// --- tabs (WAI-ARIA tabs: arrow keys, Home, End move between them) -----------------------------------------------
function setupTabs() {
  const tabs = [...document.querySelectorAll("[role=tab]")];
  const show = (tab, focus) => {
    for (const t of tabs) {
      const on = t === tab;
      t.setAttribute("aria-selected", on ? "true" : "false");
      t.tabIndex = on ? 0 : -1;
      $(t.getAttribute("aria-controls")).hidden = !on;
    }
    if (focus) tab.focus();
    history.replaceState(null, "", "#" + tab.id.slice(4));
    if (tab.id === "tab-live") redrawCharts();
  };
  tabs.forEach((t, i) => {
    t.addEventListener("click", () => show(t, false));
    t.addEventListener("keydown", (ev) => {
      const k = {ArrowRight: i + 1, ArrowLeft: i - 1, Home: 0, End: tabs.length - 1}[ev.key];
      if (k === undefined) return;
      ev.preventDefault();
      show(tabs[(k + tabs.length) % tabs.length], true);
    });
  });
  const initial = tabs.find((t) => "#" + t.id.slice(4) === location.hash) || tabs[0];
  show(initial, false);
}

// --- registry ------------------------------------------------------------------------------------------------------
let robots = [];
let selectedRobot = null;

async function loadRobots() {
  const body = await api("/v1/robots");
  robots = body.robots;
  const tbody = $("robots").querySelector("tbody");
  tbody.replaceChildren(...robots.map((r) => el("tr", {"data-robot": r.id, class: r.id === selectedRobot ? "selected" : ""},
    el("th", {scope: "row"}, r.id), el("td", {}, r.name || ""), el("td", {class: "num"}, r.dof ?? ""),
    el("td", {}, r.sensing || ""), el("td", {class: "active-version"}, r.version || el("span", {class: "badge bad"}, r.problem || "no model")),
    el("td", {}, r.kind || ""),
    el("td", {}, el("button", {type: "button", onclick: () => showRobot(r.id)}, "Versions")))));
  for (const sel of [$("twin-robot"), $("diag-robot")]) {
    const keep = sel.value;
    sel.replaceChildren(...robots.map((r) => el("option", {value: r.id}, `${r.id} (${r.name || r.id})`)));
    if (keep) sel.value = keep;
  }
  await loadModels();
  if (!selectedRobot && robots.length) await showRobot(robots[0].id);
}

async function loadModels() {
  // every valid version of every robot: the active one first (ROBOT), then the others (ROBOT/VERSION)
  const sel = $("eval-model");
  const keep = sel.value;
  const groups = [];
  for (const r of robots) {
    if (!r.version) continue;
    const d = await api(`/ui/api/registry/${encodeURIComponent(r.id)}`);
    const others = d.versions.filter((v) => v.valid && !v.active).map((v) =>
      el("option", {value: `${r.id}/${v.version}`}, `${r.id}/${v.version} (${v.kind})`));
    groups.push(el("optgroup", {label: r.id}, el("option", {value: r.id}, `${r.id}: active (${r.version})`), ...others));
  }
  sel.replaceChildren(...groups);
  if (keep) sel.value = keep;
}

function benchText(b) {
  if (!b.length) return "none in its manifest";
  return b.map((x) => `${x.name}: ${fig(x.rmse)}` + (x.n ? ` (n ${x.n})` : "")).join("\n");
}

function benchAxes(b) {
  return b.map((x) => `${x.name}: ` + AXES.filter((a) => a in x.rmse_axes).map((a) =>
    `${a} ${fig(x.rmse_axes[a])} ${UNITS[AXES.indexOf(a)]}`).join(", ")).join("\n");
}

async function showRobot(robot) {
  selectedRobot = robot;
  for (const tr of $("robots").querySelectorAll("tbody tr")) tr.classList.toggle("selected", tr.dataset.robot === robot);
  const d = await api(`/ui/api/registry/${encodeURIComponent(robot)}`);
  $("robot-detail").hidden = false;
  $("detail-title").textContent = `${robot}: model versions` + (d.writable ? "" : " (registry writes disabled on this service)");
  $("rollback").disabled = !d.writable;
  const tbody = $("versions").querySelector("tbody");
  tbody.replaceChildren(...d.versions.map((v) => {
    const state = v.active ? el("span", {class: "badge ok"}, "ACTIVE")
      : v.valid ? el("span", {class: "badge"}, "valid") : el("span", {class: "badge bad", title: v.problem || ""}, "invalid");
    const prov = v.provenance || {};
    const provText = [prov.command && `command: ${prov.command}`, prov.created && `created: ${prov.created}`,
      prov.git_commit && `commit: ${prov.git_commit}`, ...(prov.data || []).map((x) => `data: ${x}`),
      prov.notes && `notes: ${prov.notes}`].filter(Boolean).join("\n");
    return el("tr", {"data-version": v.version},
      el("th", {scope: "row"}, v.version), el("td", {}, v.kind || ""), el("td", {}, v.created || ""), el("td", {}, state),
      el("td", {title: benchAxes(v.benchmarks)}, el("pre", {class: "bench"}, benchText(v.benchmarks))),
      el("td", {}, provText ? el("details", {}, el("summary", {}, "provenance"), el("pre", {}, provText)) : "—"),
      el("td", {}, el("button", {type: "button", disabled: v.active || !v.valid || !d.writable,
        "aria-label": `activate ${robot} ${v.version}`, onclick: () => activate(robot, v.version)}, "Activate")));
  }));
  $("history").replaceChildren(...(d.history.length ? d.history.map((e) => el("li", {}, `${e.time} ${e.action} → ${e.version}`))
    : [el("li", {}, "no activation recorded")]));
}

async function registryWrite(path, what) {
  if (!token()) { notice(`${what}: enter the registry token first`, true); $("token").focus(); return; }
  try {
    const r = await api(path, {method: "POST"});
    notice(`${what}: ${r.robot} now answers with ${r.active}`);
    await loadRobots();
    await showRobot(r.robot);
  } catch (e) { notice(`${what} refused: ${e.message}`, true); }
}

function activate(robot, version) { return registryWrite(`/v1/robots/${robot}/models/${version}/activate`, `activate ${robot} ${version}`); }

// --- live session --------------------------------------------------------------------------------------------------
let charts = [];
let watched = null;      // job id
let since = -1;
let samples = [];
let pollTimer = null;
let lastState = null;

function buildCharts(frame, info) {
  const where = frame ? `${frame} frame` : "frame of the session";
  const model = info && info.contact && info.contact.model ? `${info.contact.model} model` : "wrench";
  $("charts").replaceChildren();
  charts = AXES.map((a, i) => {
    const c = el("canvas", {"data-axis": a});
    $("charts").append(c);
    return new WrenchPlot.StripChart(c, {title: `${a}, ${where} (${model})`, yLabel: `${a} (${UNITS[i]})`,
      windowS: WINDOW_S, minSpan: i < 3 ? 2 : 0.2,
      series: [{name: "estimate, band ±2σ", color: "--est"}, {name: "twin truth", color: "--truth", dash: [5, 3]}]});
  });
  const lat = el("canvas", {class: "wide", "data-axis": "latency"});
  $("charts").append(lat);
  charts.push(new WrenchPlot.StripChart(lat, {title: "round trip, controller → service → controller", yLabel: "latency (ms)",
    windowS: WINDOW_S, minSpan: 0.5, series: [{name: "round trip", color: "--lat"}]}));
}

function redrawCharts() {
  if (!charts.length) return;
  const t = samples.map((s) => s.t);
  AXES.forEach((a, i) => {
    const est = samples.map((s) => s.wrench[i]);
    const sig = samples.map((s) => s.sigma[i]);
    const lo = est.map((v, k) => (v === null || sig[k] === null) ? null : v - 2 * sig[k]);
    const hi = est.map((v, k) => (v === null || sig[k] === null) ? null : v + 2 * sig[k]);
    charts[i].setData(t, [est, samples.map((s) => s.truth[i])], lo, hi);
  });
  charts[6].setData(t, [samples.map((s) => s.latency_us === null ? null : s.latency_us / 1000)]);
}

function renderLive(job) {
  const info = job.info || {};
  const last = samples.length ? samples[samples.length - 1] : null;
  const parts = [`${job.params.robot}: ${job.state}`];
  if (job.stage && job.stage !== job.state) parts.push(job.stage);
  if (info.version) parts.push(`model ${info.version} (${info.kind})`);
  if (info.frame) parts.push(`frame ${info.frame}`);
  if (info.rate_hz) parts.push(`${info.rate_hz} Hz, drawn at ${info.plot_hz} Hz`);
  if (last) parts.push(`t ${fmt(last.t, 1)} s`, `status ${last.status}`, `contact ${last.contact}`);
  if (job.detail) parts.push(job.detail);
  $("live-status").textContent = parts.join(" · ");
  const c = last ? last.counts : {};
  const rows = [["cycles", c.cycles], ["fresh", c.fresh], ["late (stale)", c.stale], ["invalid", c.invalid],
    ["skipped by the service", c.skipped], ["dropped", c.dropped],
    ["round trip", last ? `${fmt(last.latency_us / 1000, 2)} ms` : "—"],
    ["answer age", last ? `${fmt(last.age_us / 1000, 2)} ms` : "—"]];
  if (job.result && job.result.summary) {
    const s = job.result.summary;
    rows.push(["RMSE vs truth", AXES.map((a, i) => `${a} ${fmt(s.rmse[i], 2)} ${UNITS[i]}`).join(", ")]);
  }
  $("live-counts").replaceChildren(...rows.map(([k, v]) => el("div", {}, el("dt", {}, k), el("dd", {"data-count": k}, v ?? "—"))));
  $("observability").replaceChildren(el("span", {}, "observable: "), ...AXES.map((a, i) => {
    const ok = last && last.observable ? last.observable[i] : null;
    return el("span", {class: "badge " + (ok === null ? "" : ok ? "ok" : "bad"), "data-axis": a},
      `${a} ${ok === null ? "?" : ok ? "yes" : "no"}`);
  }));
  const fc = last ? last.flag_counts : {};
  const now = new Set(last ? last.flags : []);
  const names = Object.keys(fc);
  $("flags").replaceChildren(el("span", {}, "flags: "), ...(names.length ? names.map((f) =>
    el("span", {class: "badge " + (now.has(f) ? "warn" : "")}, `${f} ${fc[f]}${now.has(f) ? " (now)" : ""}`))
    : [el("span", {class: "badge ok"}, "none")]));
  $("twin-stop").disabled = !(job.state === "running" || job.state === "starting");
}

async function refreshJobs() {
  const body = await api("/ui/api/jobs");
  const sel = $("twin-jobs");
  const twins = body.jobs.filter((j) => j.kind === "twin");
  sel.replaceChildren(el("option", {value: ""}, twins.length ? "choose a session" : "no session"),
    ...twins.map((j) => el("option", {value: j.id}, `${j.id}: ${j.params.robot} (${j.state})`)));
  if (watched) sel.value = watched;
}

function watch(jobId) {
  watched = jobId || null;
  since = -1;
  lastState = null;
  samples = [];
  charts = [];
  $("charts").replaceChildren();
  if (pollTimer) clearTimeout(pollTimer);
  if (watched) poll();
}

async function poll() {
  const id = watched;
  try {
    const job = await api(`/ui/api/jobs/${id}?since=${since}`);
    if (id !== watched) return;
    if (!charts.length && job.info && job.info.frame !== undefined) buildCharts(job.info.frame, job.info);
    for (const s of job.samples) { samples.push(s); since = s.i; }
    const tEnd = samples.length ? samples[samples.length - 1].t : 0;
    while (samples.length && samples[0].t < tEnd - WINDOW_S - 1) samples.shift();
    renderLive(job);
    if (job.state !== lastState) { lastState = job.state; refreshJobs(); }
    if (!$("view-live").hidden) redrawCharts();
    if (job.state === "running" || job.state === "starting") pollTimer = setTimeout(poll, POLL_MS);
    else refreshJobs();
  } catch (e) { notice(`live session: ${e.message}`, true); }
}

async function startTwin(ev) {
  ev.preventDefault();
  try {
    const job = await api("/ui/api/twin", {method: "POST", headers: {"Content-Type": "application/json"},
      body: JSON.stringify({robot: $("twin-robot").value, duration_s: +$("twin-duration").value})});
    notice(`twin session ${job.id} of ${job.params.robot} started`);
    await refreshJobs();
    $("twin-jobs").value = job.id;
    watch(job.id);
  } catch (e) { notice(`twin refused: ${e.message}`, true); }
}

async function stopTwin() {
  if (!watched) return;
  try { await api(`/ui/api/jobs/${watched}`, {method: "DELETE"}); } catch (e) { notice(e.message, true); }
}

// --- recordings: diagnose and eval --------------------------------------------------------------------------------
async function upload(kind, query) {
  const f = $("rec-file").files[0];
  if (!f) { notice("choose a recording file first (.parquet or .csv)", true); $("rec-file").focus(); return null; }
  return api(`/ui/api/${kind}?${new URLSearchParams(Object.assign({name: f.name}, query))}`,
    {method: "POST", headers: {"Content-Type": "application/octet-stream"}, body: f});
}

async function follow(id, progress, status, onDone) {
  const job = await api(`/ui/api/jobs/${id}`);
  progress.value = job.done;
  status.textContent = `${job.state}${job.stage ? ": " + job.stage : ""} (${Math.round(100 * job.done)} %)` +
    (job.detail ? ` — ${job.detail}` : "");
  if (job.state === "done") onDone(job);
  else if (job.state === "error" || job.state === "stopped") status.classList.add("error");
  else setTimeout(() => follow(id, progress, status, onDone).catch((e) => notice(e.message, true)), 300);
}

async function startDiagnose(ev) {
  ev.preventDefault();
  $("diag-report").hidden = true;
  try {
    const job = await upload("diagnose", {robot: $("diag-robot").value});
    if (!job) return;
    $("diag-status").textContent = "uploaded; diagnosing";
    await follow(job.id, $("diag-progress"), $("diag-status"), (j) => {
      const v = j.result.verdict || {};
      $("diag-status").textContent = `done: ${v.status || ""}${v.text ? " — " + v.text : ""}`;
      const a = $("diag-report");
      a.href = `/ui/jobs/${j.id}/report.html`;
      a.textContent = `Open the report of ${j.params.recording}`;
      a.hidden = false;
      a.focus();
    });
  } catch (e) { notice(`diagnosis refused: ${e.message}`, true); }
}

async function startEval(ev) {
  ev.preventDefault();
  $("eval-scores").hidden = true; $("eval-plot").hidden = true;
  try {
    const job = await upload("eval", {model: $("eval-model").value});
    if (!job) return;
    $("eval-status").textContent = "uploaded; evaluating";
    await follow(job.id, $("eval-progress"), $("eval-status"), (j) => {
      const r = j.result;
      $("eval-status").textContent = `done: ${r.title}`;
      const t = $("eval-scores");
      const cols = Object.keys(r.scores[0] || {});
      t.querySelector("caption").textContent = `${r.model}, ${r.frame} frame: scores per component`;
      t.querySelector("thead").replaceChildren(el("tr", {}, ...cols.map((c) => el("th", {scope: "col"}, c))));
      t.querySelector("tbody").replaceChildren(...r.scores.map((s) => el("tr", {}, ...cols.map((c) =>
        el("td", {class: typeof s[c] === "number" ? "num" : ""}, typeof s[c] === "number" ? fig(s[c]) : String(s[c]))))));
      t.hidden = false;
      const img = $("eval-plot");
      img.src = `/ui/jobs/${j.id}/eval.png`;
      img.alt = `estimate vs recorded over time: ${r.title}`;
      img.hidden = false;
    });
  } catch (e) { notice(`evaluation refused: ${e.message}`, true); }
}

// --- start -----------------------------------------------------------------------------------------------------------
window.addEventListener("DOMContentLoaded", async () => {
  $("token").value = sessionStorage.getItem("wrench-token") || "";
  $("token").addEventListener("change", () => sessionStorage.setItem("wrench-token", token()));
  setupTabs();
  $("rollback").addEventListener("click", () => selectedRobot && registryWrite(`/v1/robots/${selectedRobot}/rollback`, `roll back ${selectedRobot}`));
  $("twin-form").addEventListener("submit", startTwin);
  $("twin-jobs").addEventListener("change", (ev) => watch(ev.target.value));
  $("twin-stop").addEventListener("click", stopTwin);
  $("diag-form").addEventListener("submit", startDiagnose);
  $("eval-form").addEventListener("submit", startEval);
  window.addEventListener("resize", redrawCharts);
  matchMedia("(prefers-color-scheme: dark)").addEventListener("change", redrawCharts);
  try {
    await loadRobots();
    await refreshJobs();
    document.body.dataset.ready = "1";
  } catch (e) { notice(`the service did not answer: ${e.message}`, true); }
});
