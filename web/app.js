/* curiosom dashboard: plain ES modules, no build step, nothing fetched from the internet (the
 * one library, uPlot, is vendored in web/vendor/), so the daemon serves this directory as it is
 * and it works offline next to the robot.
 *
 * Data flow: one websocket (/ws) brings `hello` (status, geometry, maps), `iteration` (after
 * every learning iteration), `live` (g(t) at >= 10 Hz) and `status` (mode changes). Mutating
 * commands go over REST with a bearer token. After a reconnect the charts catch up from
 * /api/metrics?since=<last iteration seen>. The protocol is docs/interfaces.md.
 *
 * Modules: state.js (shared state, helpers), connection.js (REST, auth, websocket), maps.js,
 * charts.js, status.js (top bar, strip, robot card, 3D view), controls.js, panels.js (event
 * log, run history, export, help) and this file (message handling, drawing loop, start-up).
 */
import { LineChart, drawHistogram, pfailHistogram } from "./charts.js";
import { api, catchUp, connect, historyHead, readToken, resetCatchUp, updateConnText } from "./connection.js";
import { wire } from "./controls.js";
import { wirePanels } from "./panels.js";
import { MapView, liveLayer, prepareGeometry, tiltPoint } from "./maps.js";
import { $, MAX_METRICS, S, SNAPSHOT_AT, TRAIL_MS, el, isNum, toast } from "./state.js";
import { addEvent, loadAttempts, loadConfig, noteIteration, pollStatus, refreshSide, renderStatus, renderStrip, setMode } from "./status.js";

// ------------------------------------------------------------------ rendering loop
let maps = [];
let charts = [];
export function redrawCharts() {
  S.chartsDirty = true;
  scheduleDraw();
}
let drawPending = false;
export function scheduleDraw() {
  if (drawPending) return;
  drawPending = true;
  requestAnimationFrame(() => {
    drawPending = false;
    drawAll();
  });
}
export const CHART_PERIOD_MS = 250; // charts are O(rows) to draw; maps follow every message
let chartsDrawnAt = -Infinity;
let chartTimer = null;
export function drawAll() {
  for (const m of maps) m.draw();
  const now = performance.now();
  if (S.chartsDirty) {
    if (now - chartsDrawnAt >= CHART_PERIOD_MS) {
      S.chartsDirty = false;
      chartsDrawnAt = now;
      for (const c of charts) c.draw(S.metrics);
      drawHistogram($("#chart-hist"));
    } else if (!chartTimer) {
      chartTimer = setTimeout(() => { chartTimer = null; scheduleDraw(); }, CHART_PERIOD_MS - (now - chartsDrawnAt));
    }
  }
  // Keep animating while the g(t) trail fades out.
  if (S.trail.length && performance.now() - S.trail[S.trail.length - 1].at < TRAIL_MS) scheduleDraw();
}

// ------------------------------------------------------------------ data intake
export function setGeometry(geo) {
  if (!geo || !Array.isArray(geo.states)) return;
  S.geometry = prepareGeometry(geo);
  const shape = Array.isArray(geo.shape) ? geo.shape.join("×") : "";
  $("#grid-desc").textContent = `${geo.kind || "grid"} ${shape} · ${geo.n ?? S.geometry.states.length} states`;
  for (const m of maps) m.build(S.geometry);
  // Layered grids: the two maps one above the other, so each layer gets a third of the width.
  $(".maps").classList.toggle("layered", S.geometry.nLayers > 1);
  if (!S.geometry.states.length) {
    // A graph space (the maze) has states but no place in the tilt plane.
    for (const m of maps) m.container.appendChild(el("p", { class: "muted placeholder" }, `A ${geo.kind || "state"} space has no map to draw.`));
  }
}
export function setMaps(m, iteration) {
  if (!m) return;
  S.maps = { mass: m.mass || [], v_s: m.v_s || [], p_fail: m.p_fail || [] };
  S.chartsDirty = true; // the histogram is drawn from the maps
  if (isNum(iteration)) S.mapsIteration = iteration;
}
// Only what the charts draw is kept: a long run has hundreds of thousands of rows.
export const CHART_KEYS = ["iteration", "unvisited_states", "unvisited_sa", "mean_p_fail", "reward_s", "reward_sa"];
export function addMetrics(list) {
  const fresh = (list || []).filter((m) => m && isNum(m.iteration))
    .map((m) => Object.fromEntries(CHART_KEYS.map((k) => [k, m[k]])));
  S.chartsDirty = true;
  if (!fresh.length) return;
  const last = S.metrics.length ? S.metrics[S.metrics.length - 1].iteration : -Infinity;
  if (fresh.every((m) => m.iteration > last)) {
    fresh.sort((a, b) => a.iteration - b.iteration);
    for (const m of fresh) if (!S.metrics.length || m.iteration > S.metrics[S.metrics.length - 1].iteration) S.metrics.push(m);
  } else {
    // Catch-up after a reconnect can overlap what the socket already delivered: merge.
    const byIt = new Map(S.metrics.map((m) => [m.iteration, m]));
    for (const m of fresh) byIt.set(m.iteration, m);
    S.metrics = [...byIt.values()].sort((a, b) => a.iteration - b.iteration);
  }
  if (S.metrics.length > MAX_METRICS) S.metrics.splice(0, S.metrics.length - MAX_METRICS);
  const first = S.metrics[0].iteration, lastIt = S.metrics[S.metrics.length - 1].iteration;
  $("#chart-range").textContent = `iterations ${first}–${lastIt}`;
}
export function lastMetricIteration() {
  return S.metrics.length ? S.metrics[S.metrics.length - 1].iteration : -1;
}
export function maybeSnapshot(iteration) {
  if (!S.maps || !isNum(iteration)) return;
  const lastSnap = S.snapshots.length ? S.snapshots[S.snapshots.length - 1].iteration : -Infinity;
  const due = SNAPSHOT_AT.filter((t) => t <= iteration && t > lastSnap);
  if (due.length && S.mapsIteration !== null) S.snapshots.push({ iteration, hist: pfailHistogram(S.maps.p_fail) });
}

export function applyStatus(st) {
  if (!st) return;
  for (const k of ["iteration", "state", "goal", "g", "robot", "goto", "fault", "phase"]) if (k in st) S.status[k] = st[k];
  if ("mode" in st) setMode(st.mode);
  if ("next_goal" in st) S.nextGoal = st.next_goal;
}

export function handleMessage(msg) {
  S.lastMessageAt = performance.now();
  if (msg.type !== "live") S.messages++;
  switch (msg.type) {
    case "hello":
      // A daemon that counts from lower than we have seen runs a new run (--fresh): forget
      // the old one, or its charts would mix with the new run's.
      if (msg.status && isNum(msg.status.iteration) && msg.status.iteration < lastMetricIteration()) {
        S.metrics = [];
        S.snapshots = [];
        $("#events").innerHTML = "";
        toast("The daemon started a new run.");
      }
      S.liveFrom = null;
      setGeometry(msg.geometry);
      applyStatus(msg.status);
      setMaps(msg.maps, msg.status ? msg.status.iteration : null);
      resetCatchUp();
      catchUp();
      loadAttempts();
      break;
    case "iteration":
      if (S.liveFrom === null) {
        S.liveFrom = msg.iteration;
        // The hello's catch-up may have found the log behind the socket: fill the gap.
        if (Math.max(historyHead(), 0) < S.liveFrom - 1) catchUp();
      }
      S.status.iteration = msg.iteration;
      S.status.state = msg.state;
      S.status.goal = msg.goal;
      S.nextGoal = isNum(msg.next_goal) ? msg.next_goal : null;
      if (msg.mode) setMode(msg.mode);
      if ("goto" in msg) S.status.goto = msg.goto;
      setMaps(msg.maps, msg.iteration);
      if (msg.metrics) addMetrics([{ iteration: msg.iteration, ...msg.metrics }]);
      maybeSnapshot(msg.iteration);
      noteIteration(msg.iteration);
      if ((!S.run || !isNum(S.run.started)) && performance.now() - (S.runAskedAt ?? -1e9) > 10000) {
        S.runAskedAt = performance.now(); // the run's start time, once it has one
        refreshSide();
      }
      addEvent(msg);
      break;
    case "live": {
      S.live = { g: msg.g, tilt: msg.tilt, t: msg.t };
      if (Array.isArray(msg.tilt) && S.geometry) {
        const [x, y] = tiltPoint(S.geometry, msg.tilt);
        S.trail.push({ x, y, layer: liveLayer(S.geometry, msg.g), at: performance.now() });
        const cut = performance.now() - TRAIL_MS;
        while (S.trail.length && S.trail[0].at < cut) S.trail.shift();
      }
      break;
    }
    case "status": {
      const { type, ...rest } = msg;
      applyStatus(rest.status || rest);
      break;
    }
    case "ack":
      break;
    case "error":
      toast(`Daemon: ${msg.detail || "error"}`, "error");
      break;
    default:
      return;
  }
  renderStatus();
  scheduleDraw();
}

// ------------------------------------------------------------------ start

export async function initialLoad() {
  // The socket's hello brings the same, but this paints the page even if it is slow.
  try {
    const [m, st] = await Promise.all([api("GET", "api/maps"), api("GET", "api/status")]);
    if (!S.geometry && m && m.geometry) setGeometry(m.geometry);
    if (!S.maps && m) setMaps(m, st ? st.iteration : null);
    if (st && S.status.iteration === null) applyStatus(st);
    renderStatus();
    scheduleDraw();
  } catch (_) { /* the socket will deliver it */ }
}

readToken();
maps = [new MapView($("#map-mass")), new MapView($("#map-vs"))];
charts = [
  new LineChart($("#chart-unvisited-s"), [{ key: "unvisited_states", color: "#5fb3f9", width: 2, label: "unvisited states" }],
    { yMin: 0, yLabel: "states" }),
  new LineChart($("#chart-unvisited-sa"), [{ key: "unvisited_sa", color: "#b48cff", width: 2, label: "unvisited state-actions" }],
    { yMin: 0, yLabel: "state-action pairs" }),
  new LineChart($("#chart-pfail"), [{ key: "mean_p_fail", color: "#ff7a7a", width: 2, label: "mean p(fail)" }],
    { yMin: 0, yMax: 1, percent: true, yLabel: "p(fail), mean over states" }),
  // Thin state-action first so the thick state line stays on top (thesis Fig 5.4's convention).
  // Log scale by default: after a few hundred iterations a linear axis is a flat line under spikes.
  new LineChart($("#chart-kl"), [
    { key: "reward_sa", color: "#f5b942", width: 1.1, label: "state-action" },
    { key: "reward_s", color: "#3ecf8e", width: 2.6, label: "state" },
  ], { yMin: 0, smooth: true, log: true, yLabel: "KL reward (nats)" }),
];
wire();
wirePanels(charts);
renderStatus();
loadConfig();
initialLoad();
connect();
refreshSide();
setInterval(() => { updateConnText(); renderStrip(); }, 1000);
setInterval(pollStatus, 2000);

// A small handle for the browser console and the tests: the live state, and where a point
// of the tilt plane lands on screen in a given map layer.
window.curiosom = {
  state: S,
  charts,
  tiltPoint,
  project(key, layer, x, y) {
    const m = maps.find((v) => v.key === key);
    const c = m && m.canvases[layer];
    if (!c) return null;
    const r = c.getBoundingClientRect();
    const F = m.frame(r.width);
    return [r.left + F.X(x), r.top + F.Y(y)];
  },
};
