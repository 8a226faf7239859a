/* The researcher's panels: the event log (and the charts' markers from it), the skills the brain
 * believes in (/api/skills), the run history
 * overlay, the comparison with an experiment (curiosom run --compare DIR), and the downloads (each chart as PNG and CSV; the whole run from the daemon's
 * /api/export/metrics, which streams it page by page). */
import { redrawCharts } from "./app.js";
import { HIST_BINS, markColor, pfailHistogram } from "./charts.js";
import { api } from "./connection.js";
import { $, S, el, isNum, toast } from "./state.js";

const EVENTS_LIMIT = 200;
const EVENTS_PERIOD_MS = 5000;
const OVERLAY_PAGE = 10000;
const OVERLAY_MAX_PAGES = 30;

function download(name, blobOrUrl) {
  const a = el("a", { download: name });
  a.href = typeof blobOrUrl === "string" ? blobOrUrl : URL.createObjectURL(blobOrUrl);
  document.body.appendChild(a);
  a.click();
  a.remove();
  if (typeof blobOrUrl !== "string") setTimeout(() => URL.revokeObjectURL(a.href), 10000);
}
const stamp = () => `it${S.status.iteration ?? 0}`;

// ------------------------------------------------------------------ chart tools
function toolButton(label, title, onClick) {
  const b = el("button", { type: "button", class: "mini", title }, label);
  b.addEventListener("click", (ev) => { onClick(); ev.currentTarget.blur(); });
  return b;
}
function histogramCsv() {
  const now = S.maps ? pfailHistogram(S.maps.p_fail) : new Array(HIST_BINS).fill(0);
  const shown = S.snapshots.slice(-4);
  const head = ["p_fail_from", "p_fail_to", `now_it${S.mapsIteration ?? ""}`, ...shown.map((s) => `it${s.iteration}`)];
  const lines = [head.join(",")];
  for (let i = 0; i < HIST_BINS; i++) {
    lines.push([i / HIST_BINS, (i + 1) / HIST_BINS, now[i], ...shown.map((s) => s.hist[i])].join(","));
  }
  return lines.join("\n") + "\n";
}

export function wirePanels(charts) {
  const byName = { "unvisited-s": charts[0], "unvisited-sa": charts[1], pfail: charts[2], kl: charts[3] };
  for (const fig of document.querySelectorAll(".chart[data-chart]")) {
    const name = fig.dataset.chart;
    const tools = $(".chart-tools", fig);
    const title = $("figcaption > span", fig).textContent.trim();
    const chart = byName[name];
    if (chart) {
      tools.appendChild(toolButton("PNG", "Download this chart as a PNG image", () => {
        if (!chart.u) return;
        chart.png(title).toBlob((b) => download(`curiosom-${name}-${stamp()}.png`, b));
      }));
      tools.appendChild(toolButton("CSV", "Download the data of this chart (as drawn) as CSV", () => {
        if (chart.u) download(`curiosom-${name}-${stamp()}.csv`, new Blob([chart.csv()], { type: "text/csv" }));
      }));
    } else if (name === "hist") {
      tools.appendChild(toolButton("PNG", "Download this chart as a PNG image", () => {
        $("#chart-hist").toBlob((b) => download(`curiosom-hist-${stamp()}.png`, b));
      }));
      tools.appendChild(toolButton("CSV", "Download the histogram's bins as CSV", () => {
        download(`curiosom-hist-${stamp()}.csv`, new Blob([histogramCsv()], { type: "text/csv" }));
      }));
    }
  }
  const kl = byName.kl;
  const logBtn = $("#kl-log");
  logBtn.addEventListener("click", () => {
    kl.toggleLog();
    logBtn.setAttribute("aria-pressed", String(kl.log));
    logBtn.blur();
  });
  $("#overlay-run").addEventListener("change", (ev) => setOverlay(ev.target.value));
  $("#compare-exp").addEventListener("change", (ev) => setCompare(ev.target.value));
  loadEvents();
  loadSkills();
  setInterval(() => { if (S.connected) { loadEvents(); loadSkills(); } }, EVENTS_PERIOD_MS);
}

// ------------------------------------------------------------------ skills (thesis 5.3.3)
// The thesis's table, one row per pair of directions, from the brain's belief (GET /api/skills).
export const SKILL_ROWS = [
  ["back ↔ right side", "back->right", "right->back"],
  ["back ↔ left side", "back->left", "left->back"],
  ["back ↔ belly", "back->belly", "belly->back"],
  ["rotate cw ↔ ccw", "roll cw", "roll ccw"],
  ["back → sitting", "back->sitting", null],
];
export const SKILL_WORKS = 0.5; // as curiosom evaluate's default --threshold
export function skillCell(a, b, rotation) {
  const ok = (t) => !!t && isNum(t.p) && t.p >= SKILL_WORKS;
  const x = ok(a), y = ok(b);
  if (b === undefined) return x ? "yes" : "–";
  if (rotation) return x && y ? "yes" : x ? "cw" : y ? "ccw" : "–";
  return x && y ? "yes" : x ? "→" : y ? "←" : "–";
}
function skillPart(t) {
  const td = el("td");
  if (!t) return td;
  const pct = `${Math.round(100 * t.p)}%`;
  const span = el("span", { class: `p${t.p >= SKILL_WORKS ? " works" : ""}${t.visited ? "" : " unvisited"}`,
    title: `${t.route.join(" → ")}: ${t.legs.map((l) => `${Math.round(100 * l)}%`).join(" × ")}`
      + (t.visited ? "" : " (a posture on the way was never visited)") });
  const bar = el("span", { class: "bar" });
  const fill = el("i");
  fill.style.width = `${Math.max(0, Math.min(100, 100 * t.p))}%`;
  bar.appendChild(fill);
  span.appendChild(bar);
  span.appendChild(el("span", { class: "v" }, pct));
  td.appendChild(span);
  if (t.recorded === true) td.appendChild(recordedMark(t));
  return td;
}
// G6 (the extended learner): every leg of the test has a route of moves learning recorded, which
// its go-to follows before it plans on P_SA; the bar is still P_SA's cautious belief.
const RECORDED_NOTE = "on learner-goto-landings' 5x5 brains of seeds 0–9 a go-to that started on a recorded route "
  + "arrived 0.89 of the time (630 go-tos), one with none never (70), whatever P_SA believed";
function recordedMark(t) {
  const legs = (t.hops || []).map((h, i) => `${t.route[i]} → ${t.route[i + 1]}: `
    + (Array.isArray(h) && h.length ? `state ${h.join(" → ")}` : "already there"));
  return el("span", { class: "rec", title: `recorded route (G6) · ${legs.join("; ")} · ${RECORDED_NOTE}` }, "recorded");
}
export function renderSkills(res) {
  const body = $("#skills tbody");
  if (!body) return;
  const by = Object.fromEntries(((res && res.tests) || []).map((t) => [t.name, t]));
  body.innerHTML = "";
  for (const [label, a, b] of SKILL_ROWS) {
    const tr = el("tr", { "data-test": a });
    tr.appendChild(el("td", {}, label));
    tr.appendChild(skillPart(by[a]));
    tr.appendChild(b ? skillPart(by[b]) : el("td", { class: "muted" }, ""));
    tr.appendChild(el("td", { class: "cell" }, by[a] ? skillCell(by[a], b ? by[b] : undefined, a === "roll cw") : "—"));
    body.appendChild(tr);
  }
  $("#skills-note").textContent = res && isNum(res.iteration)
    ? `as of iteration ${res.iteration} · within ${res.max_steps} steps` : "";
}
export async function loadSkills() {
  let res;
  try { res = await api("GET", "api/skills"); } catch (_) { return; }
  S.skills = res;
  renderSkills(res);
}

// ------------------------------------------------------------------ event log
const when = (t) => (isNum(t) ? new Date(t * 1000).toLocaleTimeString([], { hour12: false }) : "—");
export async function loadEvents() {
  let res;
  try { res = await api("GET", `api/events?limit=${EVENTS_LIMIT}`); } catch (_) { return; }
  const events = res && Array.isArray(res.events) ? res.events : [];
  S.marks = events.filter((e) => isNum(e.iteration)).map((e) => ({ iteration: e.iteration, kind: e.kind, detail: e.detail }));
  const ol = $("#event-log");
  const key = events.map((e) => e.id).join(",");
  if (ol.dataset.key === key) return;
  ol.dataset.key = key;
  ol.innerHTML = "";
  if (!events.length) ol.appendChild(el("li", { class: "muted" }, "nothing yet"));
  for (const e of events) {
    const li = el("li", { "data-kind": e.kind });
    li.appendChild(el("span", { class: "t" }, when(e.time)));
    li.appendChild(el("span", { class: "it" }, isNum(e.iteration) ? `it ${e.iteration}` : ""));
    const k = el("span", { class: "kind" }, e.kind);
    k.style.color = markColor(e.kind);
    li.appendChild(k);
    li.appendChild(el("span", { class: "detail", title: e.detail || "" }, e.detail || ""));
    ol.appendChild(li);
  }
  redrawCharts();
}

// ------------------------------------------------------------------ run history
export function renderRuns() {
  const sel = $("#overlay-run");
  const runs = (S.runs || []).filter((r) => r.name !== "current" && r.iterations > 0);
  const key = runs.map((r) => r.name).join(",");
  if (sel.dataset.key === key) return;
  sel.dataset.key = key;
  const keep = sel.value;
  sel.innerHTML = "";
  sel.appendChild(el("option", { value: "" }, runs.length ? "none" : "no archived runs"));
  for (const r of runs) {
    const started = isNum(r.started) ? new Date(r.started * 1000).toLocaleString([], { hour12: false }) : r.name;
    sel.appendChild(el("option", { value: r.name }, `${started} · ${r.iterations} it${r.grid ? " · " + r.grid : ""}`));
  }
  sel.value = runs.some((r) => r.name === keep) ? keep : "";
}

async function setOverlay(name) {
  if (!name) {
    S.overlay = null;
    redrawCharts();
    return;
  }
  const rows = [];
  try {
    let since = -1;
    for (let page = 0; page < OVERLAY_MAX_PAGES; page++) {
      const res = await api("GET", `api/runs/${encodeURIComponent(name)}/metrics?since=${since}&limit=${OVERLAY_PAGE}`);
      const got = res && Array.isArray(res.metrics) ? res.metrics.filter((m) => m && isNum(m.iteration)) : [];
      if (!got.length) break;
      rows.push(...got);
      since = got[got.length - 1].iteration;
    }
  } catch (e) {
    toast(`Could not load run ${name}: ${e.message}`, "error");
    return;
  }
  S.overlay = { name, rows };
  toast(`Overlay: run ${name}, ${rows.length} iterations`);
  redrawCharts();
}

// ------------------------------------------------------------------ experiment comparison
// The experiments given with `curiosom run --compare DIR` (GET /api/experiments, fixed while
// the daemon runs): one option per training setting; the choice is drawn as its mean over the
// seeds with the band between the smallest and the largest seed.
export async function loadExperiments() {
  let res;
  try { res = await api("GET", "api/experiments"); } catch (_) { return; }
  S.experiments = res && Array.isArray(res.experiments) ? res.experiments : [];
  const sel = $("#compare-exp");
  const key = JSON.stringify(S.experiments.map((e) => [e.id, e.name, (e.settings || []).map((s) => [s.name, s.seeds])]));
  if (sel.dataset.key === key) return;
  sel.dataset.key = key;
  const keep = sel.value;
  sel.innerHTML = "";
  sel.appendChild(el("option", { value: "" }, "none"));
  for (const e of S.experiments) {
    if (!e.settings || !e.settings.length) continue;
    const group = el("optgroup", { label: `${e.name}${e.section ? " (thesis " + e.section + ")" : ""}` });
    for (const s of e.settings) {
      group.appendChild(el("option", { value: `${e.id}/${s.name}` }, `${e.name} · ${s.name} · ${s.seeds} seeds`));
    }
    sel.appendChild(group);
  }
  $("#compare-pick").hidden = !S.experiments.some((e) => e.settings && e.settings.length);
  sel.value = [...sel.options].some((o) => o.value === keep) ? keep : "";
}

async function setCompare(value) {
  if (!value) {
    S.compare = null;
    redrawCharts();
    return;
  }
  const cut = value.indexOf("/");
  const id = value.slice(0, cut), setting = value.slice(cut + 1);
  const exp = S.experiments.find((e) => String(e.id) === id);
  const rows = [];
  let seeds = null;
  try {
    let since = -1;
    for (let page = 0; page < OVERLAY_MAX_PAGES; page++) {
      const res = await api("GET", `api/experiments/${id}/curves?setting=${encodeURIComponent(setting)}&since=${since}&limit=${OVERLAY_PAGE}`);
      const got = res && Array.isArray(res.curves) ? res.curves.filter((m) => m && isNum(m.iteration)) : [];
      seeds = res ? res.seeds : seeds;
      rows.push(...got);
      if (!got.length || res.next == null) break;
      since = res.next;
    }
  } catch (e) {
    toast(`Could not load ${setting}: ${e.message}`, "error");
    return;
  }
  const label = `${exp ? exp.name : "experiment"} ${setting}`;
  S.compare = { id, setting, label, seeds, rows };
  toast(`Compare: ${label}, mean of ${seeds} seeds, ${rows.length} iterations`);
  redrawCharts();
}
