/* What the top bar, the status strip, the robot card and the 3D view frame show. */
import { api } from "./connection.js";
import { loadExperiments, renderRuns } from "./panels.js";
import { $, MAX_EVENTS, S, el, fmt, isNum } from "./state.js";

// ------------------------------------------------------------------ status display
export const MODE_ALIASES = { learn: "learning" };
export const MODES = new Set(["learning", "paused", "goto", "resting", "connecting", "fault", "stopped"]);
export function setMode(mode) {
  mode = MODE_ALIASES[mode] || mode;
  if (!MODES.has(mode)) return;
  S.status.mode = mode;
}
// Offline: the socket is lost. Then nothing the page shows is current, so the badge says
// so, a banner explains, and every control is off until the daemon is back.
export function isOffline() {
  return !S.connected && S.lostAt !== null;
}
export const CONTROLS = ["#btn-pause", "#btn-resume", "#btn-goto", "#btn-cancel-goto", "#btn-checkpoint", "#btn-stop", "#posture", "#speed-set"];
export function renderOffline() {
  const off = isOffline();
  document.body.classList.toggle("offline", off);
  $("#offline-banner").hidden = !off;
  if (off) {
    document.body.dataset.mode = "offline";
    $("#mode").textContent = "offline";
    for (const sel of CONTROLS) $(sel).disabled = true;
  }
}
// How a go-to ended (or that it runs), for the top bar's text and colour.
export function gotoOutcome(g) {
  if (!g || !isNum(g.target)) return null;
  if (g.reached) return "reached";
  if (g.cancelled) return "cancelled";
  if (g.done) return "failed";
  return "running";
}
export function renderStatus() {
  const st = S.status;
  const mode = st.mode || "unknown";
  document.body.dataset.mode = mode;
  $("#mode").textContent = st.mode || "—";
  $("#iteration").textContent = isNum(st.iteration) ? String(st.iteration) : "—";
  document.body.dataset.iteration = isNum(st.iteration) ? String(st.iteration) : "";
  $("#cur-state").textContent = isNum(st.state) ? String(st.state) : "—";
  // Paused, stopped or faulted, nothing is aimed at: an old goal would only mislead.
  const aiming = mode === "learning" || mode === "goto" || mode === "resting";
  const goal = isNum(S.nextGoal) ? S.nextGoal : st.goal;
  S.aimShown = aiming && isNum(goal);
  $("#cur-goal").textContent = S.aimShown ? String(goal) : "—";
  const live = S.connected;
  $("#btn-pause").disabled = !live || mode === "paused" || mode === "stopped";
  $("#btn-resume").disabled = !live || mode === "learning" || mode === "goto";
  for (const sel of ["#btn-goto", "#btn-checkpoint", "#btn-stop", "#posture", "#speed-set"]) $(sel).disabled = !live;
  $("#btn-cancel-goto").disabled = !live || mode !== "goto";
  const gi = $("#goto-info");
  const g = st.goto;
  const outcome = gotoOutcome(g);
  if (outcome) {
    let t = `go-to → ${g.posture ? g.posture + " = " : ""}state ${g.target}`;
    if (isNum(g.steps)) t += ` · ${g.steps}${isNum(g.max_steps) ? "/" + g.max_steps : ""} steps`;
    if (outcome === "running" && isNum(g.p_reach)) t += ` · p(reach) ${Math.round(100 * g.p_reach)}%`;
    if (outcome === "running" && Array.isArray(g.hops) && g.hops.length) {
      // G6: the moves learning recorded, followed before any plan on P_SA
      t += ` · recorded hops ${isNum(st.state) ? st.state : "here"}` + g.hops.map((b) => ` → ${b}`).join("");
    } else if (outcome === "running" && Array.isArray(g.route) && g.route.length) {
      // the plan from here, each attempt with its P_SA (the arrows on the maps)
      t += ` · plan ${g.route[0][0]}` + g.route.map(([, b, p]) => ` → ${b} (${Math.round(100 * p)}%)`).join("");
    }
    if (outcome === "running" && g.reachable === false) t += " · not known to be reachable";
    if (outcome === "reached") t += " · ✓ reached";
    else if (outcome === "failed") t += " · ✗ step limit";
    else if (outcome === "cancelled") t += " · cancelled";
    if (outcome !== "running" && mode === "paused") t += " · paused after go-to: Resume to keep learning";
    gi.textContent = t;
    gi.title = t;
    gi.dataset.outcome = outcome;
    gi.hidden = false;
  } else {
    gi.hidden = true;
    gi.dataset.outcome = "";
  }
  const banner = $("#fault-banner");
  if (mode === "fault" || mode === "stopped") {
    const detail = st.fault || (st.robot && (st.robot.fault || st.robot.error));
    banner.textContent = mode === "fault" ? `Robot fault${detail ? ": " + detail : ""}. Learning is halted.` : "Stopped (E-stop). Resume to continue.";
    banner.hidden = false;
  } else banner.hidden = true;
  renderRobot(st.robot);
  renderOffline();
}
// The robot card: what a person watching the robot needs, in words, not a dump of health().
// Sim: connection, torque, simulated time and speed, divergences. Hardware: connection of the
// bus and the accelerometer, torque, the hottest servo against its limit, the thermal guard's
// state (ok / cooldown / rest, and when it may move again), faults.
export function robotCard(robot, status) {
  const rows = [];
  if (!robot || typeof robot !== "object") return rows;
  const h = robot.health && typeof robot.health === "object" ? robot.health : {};
  const yes = (v, on = "yes", off = "no") => (v === true ? on : v === false ? off : "—");
  const name = [robot.name, robot.kind].filter(Boolean).join(" · ");
  if (name) rows.push(["robot", name, ""]);
  const servos = Array.isArray(robot.servos) ? robot.servos.length : null;
  if (servos !== null || isNum(robot.tilt_axes)) {
    rows.push(["body", `${servos ?? "?"} servos · ${robot.tilt_axes ?? "?"}-axis tilt`, ""]);
  }
  rows.push(["connection", yes(robot.connected ?? h.connected, "connected", "not connected"), robot.connected === false ? "bad" : "ok"]);
  if ("torque" in h) rows.push(["torque", yes(h.torque, "on", "off"), h.torque === false ? "warn" : ""]);
  if (h.kind === "sim") {
    if (isNum(h.sim_time)) rows.push(["simulated", duration(h.sim_time), ""]);
    const f = h.real_time_factor;
    rows.push(["pace", h.paced === false ? "fast (unpaced)" : `×${fmt(h.t_scale ?? 1, 3)} set${isNum(f) ? `, ×${fmt(f, 3)} measured` : ""}`, ""]);
    if (isNum(h.divergences)) rows.push(["divergences", String(h.divergences), h.divergences ? "warn" : ""]);
  }
  const bus = h.bus && typeof h.bus === "object" ? h.bus : null;
  if (bus) {
    rows.push(["servo bus", bus.lost ? `lost${bus.lost_reason ? ": " + bus.lost_reason : ""}` : yes(bus.connected, "connected", "not connected"),
      bus.lost ? "bad" : ""]);
    const temps = (bus.servos || []).filter((s) => isNum(s.temperature));
    if (temps.length) {
      const hot = temps.reduce((a, b) => (b.temperature > a.temperature ? b : a));
      const limit = isNum(hot.temperature_limit) ? hot.temperature_limit : h.thermal && h.thermal.limit_c;
      rows.push(["hottest servo", `${hot.name || "id " + hot.id}: ${fmt(hot.temperature, 3)} °C${isNum(limit) ? ` (limit ${fmt(limit, 3)})` : ""}`,
        isNum(limit) && hot.temperature >= limit - 5 ? "warn" : ""]);
    }
  }
  if (h.accelerometer && typeof h.accelerometer === "object") {
    rows.push(["accelerometer", yes(h.accelerometer.connected, "connected", "not connected"), h.accelerometer.connected === false ? "bad" : ""]);
  }
  const th = h.thermal && typeof h.thermal === "object" ? h.thermal : null;
  if (th) {
    let t = th.action || "—";
    if (th.action && th.action !== "ok") t += `${th.reason ? ": " + th.reason : ""}${isNum(th.resume_in_s) ? ` · moves again in ${duration(th.resume_in_s)}` : ""}`;
    rows.push(["thermal", t, th.action && th.action !== "ok" ? "warn" : ""]);
    if (!th.action || th.action === "ok") rows.push(["next rest", nextRest(th), isNum(th.next_rest_in_s) && th.next_rest_in_s < 60 ? "warn" : ""]);
  } else if (h.kind === "sim") rows.push(["next rest", "no rest due (sim)", ""]);
  const fault = (status && status.fault) || h.fault || h.error;
  rows.push(["faults", fault ? String(fault) : "none", fault ? "bad" : ""]);
  return rows;
}
// The thermal guard's forecast (hardware/thermal.py): the scheduled rest or the hottest servo
// reaching its limit at its recent rate of warming, whichever comes first.
function nextRest(th) {
  if (!th.next_rest_why) return "no rest due";
  const its = isNum(th.next_rest_in_iterations) ? `${th.next_rest_in_iterations} it` : "";
  const why = th.next_rest_why === "temperature"
    ? `hottest servo reaches ${isNum(th.limit_c) ? fmt(th.limit_c, 3) + " °C" : "its limit"}`
    : `scheduled${its ? ", " + its : ""}`;
  return isNum(th.next_rest_in_s) ? `in ${duration(th.next_rest_in_s)} (${why})` : `after ${its || "?"} (${why})`;
}
export function renderRobot(robot) {
  const dl = $("#robot-info");
  const rows = robotCard(robot, S.status);
  const key = JSON.stringify(rows);
  if (dl.dataset.key === key) return;
  dl.dataset.key = key;
  dl.innerHTML = "";
  for (const [k, v, cls] of rows) {
    dl.appendChild(el("dt", {}, k));
    dl.appendChild(el("dd", { title: v, class: cls }, v));
  }
}
export function addEvent(msg, older = false) {
  const ol = $("#events");
  const li = el("li");
  li.dataset.it = String(msg.iteration);
  li.appendChild(el("span", { class: "it" }, String(msg.iteration)));
  li.appendChild(el("span", {}, `${msg.prev_state ?? "?"} → ${msg.goal ?? "?"}`));
  // success is null for a move that was no attempt (the first one, or L1's settle step)
  const res = msg.success === true ? ["ok", "✓ reached"] : msg.success === false
    ? ["fail", `✗ at ${msg.state ?? "?"}`] : ["md", `at ${msg.state ?? "?"}`];
  li.appendChild(el("span", { class: res[0] }, res[1]));
  // The brain's mode of that attempt (learn/goto) when the daemon sends it.
  const md = msg.attempt_mode || msg.mode;
  if (md) li.appendChild(el("span", { class: "md" }, String(md)));
  if (older) ol.appendChild(li);
  else ol.insertBefore(li, ol.firstChild);
  while (ol.children.length > MAX_EVENTS) ol.removeChild(ol.lastChild);
}
// After a (re)load the list would be empty until the next iteration, and stay so while the
// daemon is paused; after a reconnect it would miss what happened meanwhile. So each hello
// rebuilds it from the run's log (GET /api/attempts), keeping live ones newer than the log.
export async function loadAttempts() {
  let res;
  try {
    res = await api("GET", `api/attempts?limit=${MAX_EVENTS}`);
  } catch (e) {
    return; // the live ones still come; the history is a convenience
  }
  const rows = ((res && res.attempts) || []).filter((a) => a && isNum(a.iteration));
  if (!rows.length) return;
  const ol = $("#events");
  const newest = rows[0].iteration;
  for (const li of [...ol.children]) if (!(Number(li.dataset.it) > newest)) li.remove();
  for (const a of rows) {
    if (ol.children.length >= MAX_EVENTS) break;
    addEvent(a, true);
  }
}

// ------------------------------------------------------------------ status strip
// Rate over the last 10 s of iteration messages; elapsed since the run's first iteration
// (GET /api/runs); speed = the simulator's simulated/real seconds; phase from /api/status,
// which the page polls every 2 s while live (status messages only come on mode changes).
export const RATE_WINDOW_MS = 10000;
export const rateSamples = []; // [performance.now(), iteration]
export function noteIteration(it) {
  const now = performance.now();
  rateSamples.push([now, it]);
  while (rateSamples.length > 2 && now - rateSamples[0][0] > RATE_WINDOW_MS) rateSamples.shift();
}
export function iterationRate() {
  if (rateSamples.length < 2) return null;
  const [t0, i0] = rateSamples[0], [t1, i1] = rateSamples[rateSamples.length - 1];
  if (performance.now() - t1 > RATE_WINDOW_MS) return 0;
  return t1 > t0 ? ((i1 - i0) * 1000) / (t1 - t0) : null;
}
export function duration(sec) {
  if (!isNum(sec) || sec < 0) return "—";
  sec = Math.round(sec);
  const h = Math.floor(sec / 3600), m = Math.floor((sec % 3600) / 60), s2 = sec % 60;
  return h ? `${h} h ${String(m).padStart(2, "0")} min` : m ? `${m} min ${String(s2).padStart(2, "0")} s` : `${s2} s`;
}
export function renderStrip() {
  const r = iterationRate();
  $("#st-rate").textContent = isNum(r) ? `${r < 10 ? r.toFixed(2) : r.toFixed(1)} it/s` : "—";
  const started = S.run && S.run.started;
  $("#st-elapsed").textContent = isNum(started) ? duration(Date.now() / 1000 - started) : "—";
  const h = S.status.robot && S.status.robot.health;
  let speed = "—";
  if (h && h.kind === "sim") {
    const f = h.real_time_factor;
    speed = h.paced === false ? `fast${isNum(f) ? ` (×${fmt(f, 3)})` : ""}` : isNum(f) ? `×${fmt(f, 3)}` : "real time";
  } else if (S.status.robot && S.status.robot.kind) speed = "real robot";
  $("#st-speed").textContent = speed;
  // The simulator's pace can be set from here; the select shows the setting, the text the measure.
  const sel = $("#speed-set");
  sel.hidden = !(h && h.kind === "sim");
  if (!sel.hidden && document.activeElement !== sel) {
    const v = h.paced === false ? "fast" : String(h.t_scale ?? 1);
    if (![...sel.options].some((o) => o.value === v)) sel.appendChild(el("option", { value: v }, `×${v}`));
    sel.value = v;
  }
  const target = S.config && S.config.settings && S.config.settings.iterations;
  const leftItem = $("#st-left-item");
  leftItem.hidden = !isNum(target);
  if (isNum(target)) {
    const left = target - (S.status.iteration || 0);
    $("#st-left").textContent = left <= 0 ? "done" : isNum(r) && r > 0 ? `${duration(left / r)} (${left} it)` : `${left} it`;
  }
  $("#st-phase").textContent = S.status.phase || "—";
}
export function renderLearner() {
  const l = S.config && S.config.learner;
  $("#st-learner-item").hidden = !l;
  if (!l) return;
  const name = typeof l === "string" ? l : (l.name || l.kind || JSON.stringify(l));
  // The strip names the learner and what this run changes beyond it: a preset (thesis,
  // extended) plus learner_beyond, or a custom learner with all it changes from the thesis's.
  // The title always says how it differs from the thesis's learner (learner_differs).
  const words = (d) => Object.entries(d || {}).map(([k, v]) => `${k} ${typeof v === "object" ? JSON.stringify(v) : v}`);
  const all = words(S.config && S.config.learner_differs);
  const beyond = S.config && S.config.learner_beyond ? words(S.config.learner_beyond) : all;
  $("#st-learner").textContent = beyond.length ? `${name}: ${beyond.join(", ")}` : name;
  $("#st-learner-item").title = all.length ? `differs from the thesis's learner in ${all.join(", ")}` : "the thesis's learner and parameters";
}
export async function pollStatus() {
  if (!S.connected) return;
  try {
    const st = await api("GET", "api/status");
    if (st) {
      for (const k of ["phase", "robot"]) if (k in st) S.status[k] = st[k];
      renderRobot(S.status.robot);
    }
  } catch (_) { /* the socket decides what is offline */ }
}
export async function refreshSide() {
  try {
    const res = await api("GET", "api/runs");
    S.runs = res && Array.isArray(res.runs) ? res.runs : [];
    S.run = S.runs.find((r) => r.name === "current") || null;
  } catch (_) { S.runs = []; }
  renderStrip();
  renderRuns();
  loadExperiments();
}

// ------------------------------------------------------------------ 3D view
export function viserSrc(raw) {
  const u = new URL(raw, location.href);
  // The daemon may report the address it bound to (0.0.0.0) or localhost; a browser on
  // another machine must use the host it reached the dashboard on.
  const local = ["0.0.0.0", "::", "[::]", "localhost", "127.0.0.1"];
  if (u.hostname === "0.0.0.0" || u.hostname === "[::]" || (local.includes(u.hostname) && !local.includes(location.hostname))) {
    u.hostname = location.hostname;
  }
  return u.toString();
}
// The frame's address always comes from /api/config (the daemon may move the 3D view, or
// put it behind its own port); a reload re-reads it and builds a fresh frame, since viser's
// client does not reconnect by itself after a daemon restart.
export async function loadConfig() {
  try {
    const cfg = await api("GET", "api/config");
    S.config = cfg;
    setViser(cfg && cfg.viser_url);
    renderLearner();
    renderPostures(cfg);
  } catch (e) {
    $("#viser-none").textContent = `Could not read the daemon's config: ${e.message}`;
  }
}
// A 3-axis body's full-sphere grid can also aim at standing on the head (docs/algorithm.md
// L7); a 2-axis daemon refuses it, so the choice is offered only where it means something.
export function renderPostures(cfg) {
  const sel = $("#posture");
  const sphere = !!(cfg && cfg.robot && cfg.robot.tilt_axes === 3);
  const have = sel.querySelector("option[value='head']");
  if (sphere && !have) sel.appendChild(el("option", { value: "head" }, "head (upside down)"));
  if (!sphere && have) have.remove();
}
export function setViser(raw) {
  const host = $("#view3d");
  const old = $("#viser-frame");
  if (old) old.remove();
  const link = $("#viser-link");
  if (!raw) {
    $("#viser-none").hidden = false;
    link.hidden = true;
    return;
  }
  const src = viserSrc(raw);
  // The daemon's own /view/ proxy lets the view's buttons act only for a client that proved
  // the token (it turns ?token= into a cookie); never send the token to another origin.
  const u = new URL(src);
  if (S.token && u.origin === location.origin) u.searchParams.set("token", S.token);
  const frame = el("iframe", { id: "viser-frame", src: u.toString(), title: "3D view of the robot and the maps" });
  $("#viser-none").hidden = true;
  host.appendChild(frame);
  fitViser();
  if (!S.viserResize && typeof ResizeObserver === "function") {
    S.viserResize = new ResizeObserver(() => fitViser());
    S.viserResize.observe(host);
  }
  link.href = src;
  link.hidden = false;
  S.viserLoadedAt = performance.now();
}
// viser lays a narrow page (under 576 px) out as a phone: its control panel becomes a
// bottom sheet that opens over the view and ignores the daemon's "start minimised". A
// dashboard box of 400-600 px (the desktop layout's) therefore gets a 600-px-wide frame,
// scaled down to fit, so viser keeps its desktop layout with the panel folded. Below 400 px
// (a phone) the scaled text would be too small to read, and the frame is left as it is.
export const VIEW_MIN_WIDTH = 600;
export function fitViser() {
  const frame = $("#viser-frame");
  if (!frame) return;
  const host = $("#view3d");
  const w = host.clientWidth, h = host.clientHeight;
  const k = w >= 400 && w < VIEW_MIN_WIDTH ? w / VIEW_MIN_WIDTH : 1;
  if (k === 1) {
    frame.classList.remove("scaled");
    frame.style.width = frame.style.height = frame.style.transform = "";
    delete frame.dataset.scale;
    return;
  }
  frame.classList.add("scaled");
  frame.style.width = `${VIEW_MIN_WIDTH}px`;
  frame.style.height = `${h / k}px`;
  frame.style.transform = `scale(${k})`;
  frame.dataset.scale = k.toFixed(3);
}
export function reloadViser() {
  loadConfig();
}
