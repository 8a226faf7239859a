/* curiosom dashboard: the page's state, shared by every module, and small DOM helpers. */
// ------------------------------------------------------------------ state
export const TOKEN_KEY = "curiosom.token";
export const MAX_EVENTS = 80;
export const MAX_METRICS = 200000; // a long run; charts bin to pixel columns so drawing stays cheap
export const TRAIL_MS = 1500; // how long the live g(t) cursor leaves a fading trail
// Iterations at which the failure-probability histogram is remembered (thesis Fig 5.5
// compares the distribution at several points of a run).
export const SNAPSHOT_AT = [50, 100, 200, 500, 1000, 2000, 5000, 10000, 20000, 50000, 100000];

export const S = {
  geometry: null,
  maps: null, // {mass, v_s, p_fail}
  mapsIteration: null,
  status: { mode: null, iteration: null, state: null, goal: null, goto: null, robot: null },
  nextGoal: null,
  metrics: [], // sorted by iteration
  live: null, // {g, tilt, t}
  trail: [], // [{x, y, layer, at}]
  snapshots: [], // [{iteration, hist}]
  lastMessageAt: 0,
  connected: false,
  messages: 0, // websocket messages handled (but live samples)
  liveFrom: null, // the first iteration the current socket delivered
  everLive: false, // a socket has said hello since the page was opened
  boot: null, // the daemon process's id from its last hello
  lostAt: null, // performance.now() when the socket was lost, null while live
  token: null,
  tokenConfirmed: false,
  aimShown: false, // the aimed-at goal is drawn (not while paused: nothing is aimed at)
  config: null, // GET /api/config
  overlay: null, // an archived run drawn over the charts: {name, rows}
  experiments: [], // GET /api/experiments (curiosom run --compare DIR)
  compare: null, // an experiment's setting drawn over the charts: {id, setting, label, seeds, rows}
  chartsDirty: true,
};

export const $ = (sel, root = document) => root.querySelector(sel);
export const el = (tag, attrs = {}, text) => {
  const e = document.createElement(tag);
  for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
  if (text !== undefined) e.textContent = text;
  return e;
};
export const isNum = (v) => typeof v === "number" && Number.isFinite(v);
export const fmt = (v, digits = 3) => {
  if (!isNum(v)) return "—";
  if (v === 0) return "0";
  const a = Math.abs(v);
  if (Number.isInteger(v) && a < 1e7) return String(v); // iterations, counts
  if (a >= 1e4 || a < 1e-3) return v.toExponential(2);
  return Number(v.toPrecision(digits)).toString();
};

export function toast(text, kind = "") {
  const t = el("div", { class: `toast ${kind}` }, text);
  $("#toasts").appendChild(t);
  setTimeout(() => t.remove(), kind === "error" ? 7000 : 3500);
}
