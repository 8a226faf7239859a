/* The mass and V_S maps (thesis 3.2.3): colour ramps, the grid's polygons in the tilt plane,
 * the cursors and the hover tooltip. */
import { scheduleDraw } from "./app.js";
import { commandGoto } from "./controls.js";
import { $, S, TRAIL_MS, el, fmt, isNum } from "./state.js";
import { gotoOutcome } from "./status.js";

// ------------------------------------------------------------------ colours
// Two different sequential ramps so the mass map and the V_S map cannot be mistaken for
// each other at a glance; in both, lighter means more (as in the thesis, Fig 3.4).
export const RAMPS = {
  mass: [[0, "#141a38"], [0.22, "#243f86"], [0.48, "#1b8c8c"], [0.74, "#6dc35a"], [1, "#f3ea4d"]],
  v_s: [[0, "#1a0e2e"], [0.3, "#5b1a70"], [0.6, "#c8404c"], [0.84, "#f69a3b"], [1, "#fcf4ad"]],
};
export function hexToRgb(h) {
  const n = parseInt(h.slice(1), 16);
  return [(n >> 16) & 255, (n >> 8) & 255, n & 255];
}
export const RAMP_RGB = Object.fromEntries(
  Object.entries(RAMPS).map(([k, stops]) => [k, stops.map(([t, c]) => [t, hexToRgb(c)])])
);
export function rampColor(key, t) {
  const stops = RAMP_RGB[key];
  if (!isNum(t)) t = 0;
  t = Math.min(1, Math.max(0, t));
  for (let i = 1; i < stops.length; i++) {
    const [t1, c1] = stops[i];
    if (t <= t1) {
      const [t0, c0] = stops[i - 1];
      const f = (t - t0) / (t1 - t0 || 1);
      const c = c0.map((v, j) => Math.round(v + (c1[j] - v) * f));
      return `rgb(${c[0]},${c[1]},${c[2]})`;
    }
  }
  const c = stops[stops.length - 1][1];
  return `rgb(${c[0]},${c[1]},${c[2]})`;
}
// Where a value sits on its map's colour ramp. Mass: relative to the largest mass on a
// square-root scale, since a few resting postures hold most of it and a linear scale would
// paint every other visited state as dark as an unvisited one (mass 0). V_S: linear over
// its current range.
export function rampPosition(key, v, lo, hi) {
  const t = (v - lo) / (hi - lo);
  return key === "mass" ? Math.sqrt(Math.max(0, t)) : t;
}
export function valueRange(key, values) {
  const finite = (values || []).filter(isNum);
  if (!finite.length) return [0, 1];
  let lo = Math.min(...finite);
  let hi = Math.max(...finite);
  if (key === "mass") lo = Math.min(0, lo);
  if (hi - lo < 1e-12) hi = lo + 1;
  return [lo, hi];
}

// ------------------------------------------------------------------ canvas helpers
// Size a canvas's backing store to its CSS box times devicePixelRatio, so lines stay crisp.
export function fitCanvas(canvas) {
  const dpr = window.devicePixelRatio || 1;
  const w = Math.max(1, Math.round(canvas.clientWidth));
  const h = Math.max(1, Math.round(canvas.clientHeight));
  if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  return { ctx, w, h };
}
let hatch = null;
export function hatchPattern(ctx) {
  if (!hatch) {
    const c = document.createElement("canvas");
    c.width = c.height = 8;
    const g = c.getContext("2d");
    g.fillStyle = "#22262f";
    g.fillRect(0, 0, 8, 8);
    g.strokeStyle = "#4a5060";
    g.lineWidth = 1.5;
    g.beginPath();
    g.moveTo(-2, 10); g.lineTo(10, -2);
    g.moveTo(-2, 2); g.lineTo(2, -2);
    g.moveTo(6, 10); g.lineTo(10, 6);
    g.stroke();
    hatch = c;
  }
  return ctx.createPattern(hatch, "repeat");
}

// ------------------------------------------------------------------ polygon geometry
export function pointInPolygon(x, y, poly) {
  let inside = false;
  for (let i = 0, j = poly.length - 1; i < poly.length; j = i++) {
    const [xi, yi] = poly[i];
    const [xj, yj] = poly[j];
    if ((yi > y) !== (yj > y) && x < ((xj - xi) * (y - yi)) / (yj - yi) + xi) inside = !inside;
  }
  return inside;
}
export function distToSegment(px, py, [ax, ay], [bx, by]) {
  const dx = bx - ax, dy = by - ay;
  const L = dx * dx + dy * dy;
  const t = L ? Math.max(0, Math.min(1, ((px - ax) * dx + (py - ay) * dy) / L)) : 0;
  return Math.hypot(px - (ax + t * dx), py - (ay + t * dy));
}
// A point well inside the cell for labels and cursor anchors. The centroid will not do:
// a ring sector of the spherical grid can be so curved that its centroid lies outside it.
export function interiorPoint(poly) {
  let x0 = Infinity, y0 = Infinity, x1 = -Infinity, y1 = -Infinity;
  for (const [x, y] of poly) {
    x0 = Math.min(x0, x); y0 = Math.min(y0, y); x1 = Math.max(x1, x); y1 = Math.max(y1, y);
  }
  let best = [(x0 + x1) / 2, (y0 + y1) / 2];
  let bestD = -1;
  const n = 14;
  for (let i = 0; i <= n; i++) {
    for (let j = 0; j <= n; j++) {
      const x = x0 + ((x1 - x0) * i) / n;
      const y = y0 + ((y1 - y0) * j) / n;
      if (!pointInPolygon(x, y, poly)) continue;
      let d = Infinity;
      for (let k = 0, m = poly.length - 1; k < poly.length; m = k++) d = Math.min(d, distToSegment(x, y, poly[m], poly[k]));
      if (d > bestD) { bestD = d; best = [x, y]; }
    }
  }
  return { point: best, radius: Math.max(0, bestD) };
}

// Layers: for dim_g 3 grids every g3 slice gets its own small map.
export function layerOf(item) {
  if (isNum(item.layer)) return item.layer;
  if (Array.isArray(item.k) && item.k.length >= 3) return item.k[2] - 1;
  return 0;
}
export function prepareGeometry(geo) {
  const states = (geo.states || []).map((s) => ({ ...s, layer: layerOf(s), ...interiorPoint(s.polygon) }));
  const unreachable = (geo.unreachable || []).map((u) => ({ ...u, layer: layerOf(u) }));
  const nLayers = Math.max(1, ...states.map((s) => s.layer + 1), ...unreachable.map((u) => u.layer + 1));
  // The g3 value each layer stands for, to put the live cursor on the right one.
  const layerG3 = [];
  for (let l = 0; l < nLayers; l++) {
    const g3 = states.filter((s) => s.layer === l && Array.isArray(s.g) && s.g.length >= 3).map((s) => s.g[2]);
    layerG3.push(g3.length ? g3.reduce((a, b) => a + b, 0) / g3.length : null);
  }
  const byIndex = new Map(states.map((s) => [s.index, s]));
  return { ...geo, states, unreachable, nLayers, layerG3, byIndex };
}
export function liveLayer(geo, g) {
  if (!geo || geo.nLayers <= 1 || !Array.isArray(g) || g.length < 3) return 0;
  let best = 0, bestD = Infinity;
  geo.layerG3.forEach((v, l) => {
    if (v !== null && Math.abs(v - g[2]) < bestD) { bestD = Math.abs(v - g[2]); best = l; }
  });
  return best;
}

// ------------------------------------------------------------------ maps
export class MapView {
  constructor(figure) {
    this.figure = figure;
    this.key = figure.dataset.key;
    this.container = $(".layers", figure);
    this.canvases = [];
    this.hover = null; // {layer, state|unreachable}
    this.draws = 0;
  }

  build(geo) {
    this.container.innerHTML = "";
    this.container.classList.toggle("n3", geo.nLayers > 1);
    this.canvases = [];
    for (let l = 0; l < geo.nLayers; l++) {
      const wrap = el("div", { class: "layer" });
      const c = el("canvas", { "data-layer": String(l), "data-map": this.key });
      wrap.appendChild(c);
      if (geo.nLayers > 1) {
        const g3 = geo.layerG3[l];
        wrap.appendChild(el("div", { class: "layer-label" }, `layer ${l + 1}` + (g3 !== null ? ` · g₃ ≈ ${fmt(g3, 2)}` : "")));
      }
      this.container.appendChild(wrap);
      c.addEventListener("mousemove", (ev) => this.onMove(ev, l, c));
      c.addEventListener("mouseleave", () => { this.hover = null; hideTooltip(); scheduleDraw(); });
      c.addEventListener("click", (ev) => this.onClick(ev, l, c));
      this.canvases.push(c);
    }
  }

  // Tilt plane [-1, 1]^2 -> canvas pixels; y (forward, belly) points up.
  frame(w) {
    const pad = Math.max(14, Math.round(w * 0.06));
    const s = (w - 2 * pad) / 2;
    return {
      pad, s,
      X: (x) => pad + (x + 1) * s,
      Y: (y) => pad + (1 - y) * s,
      inv: (px, py) => [(px - pad) / s - 1, 1 - (py - pad) / s],
    };
  }

  pick(ev, layer, canvas) {
    const geo = S.geometry;
    if (!geo) return null;
    const r = canvas.getBoundingClientRect();
    const [x, y] = this.frame(r.width).inv(ev.clientX - r.left, ev.clientY - r.top);
    for (const s of geo.states) if (s.layer === layer && pointInPolygon(x, y, s.polygon)) return { state: s };
    for (const u of geo.unreachable) if (u.layer === layer && pointInPolygon(x, y, u.polygon)) return { unreachable: u };
    return null;
  }

  onMove(ev, layer, canvas) {
    const hit = this.pick(ev, layer, canvas);
    const prev = this.hover && (this.hover.state || this.hover.unreachable);
    this.hover = hit ? { layer, ...hit } : null;
    if ((hit && (hit.state || hit.unreachable)) !== prev) scheduleDraw();
    if (hit) showTooltip(ev, tooltipHtml(hit)); else hideTooltip();
  }

  onClick(ev, layer, canvas) {
    const hit = this.pick(ev, layer, canvas);
    if (hit && hit.state) commandGoto({ state: hit.state.index }, `state ${hit.state.index}`);
  }

  draw() {
    const geo = S.geometry;
    if (!geo) return;
    const values = S.maps ? S.maps[this.key] : null;
    const [lo, hi] = valueRange(this.key, values);
    const stateIdx = S.status.state;
    const goalIdx = isNum(S.nextGoal) ? S.nextGoal : S.status.goal;
    const target = gotoOutcome(S.status.goto) === "running" ? S.status.goto.target : null;
    // the go-to's plan from here ([state, goal, P_SA] per attempt; /api/status goto.route), or,
    // with G6, the recorded hops it follows first (goto.hops, the states after the current one),
    // drawn as arrows at full strength: a recorded hop has no P_SA
    const hops = isNum(target) && isNum(stateIdx) && Array.isArray(S.status.goto.hops) ? S.status.goto.hops : [];
    const route = hops.length ? hops.map((b, i) => [i ? hops[i - 1] : stateIdx, b, 1])
      : isNum(target) && Array.isArray(S.status.goto.route) ? S.status.goto.route : [];
    this.canvases.forEach((canvas, layer) => {
      const { ctx, w } = fitCanvas(canvas);
      if (w < 40) return; // not laid out yet
      const F = this.frame(w);
      const path = (poly) => {
        ctx.beginPath();
        poly.forEach(([x, y], i) => (i ? ctx.lineTo(F.X(x), F.Y(y)) : ctx.moveTo(F.X(x), F.Y(y))));
        ctx.closePath();
      };
      ctx.clearRect(0, 0, w, w);
      ctx.fillStyle = "#12151c";
      ctx.fillRect(0, 0, w, w);
      // The unit disk: every tilt a 2-axis accelerometer can report lies inside it.
      ctx.strokeStyle = "#2c3344";
      ctx.lineWidth = 1;
      ctx.setLineDash([3, 4]);
      ctx.beginPath();
      ctx.arc(F.X(0), F.Y(0), F.s, 0, 2 * Math.PI);
      ctx.stroke();
      ctx.setLineDash([]);

      ctx.fillStyle = hatchPattern(ctx);
      for (const u of geo.unreachable) {
        if (u.layer !== layer) continue;
        path(u.polygon);
        ctx.fill();
        ctx.strokeStyle = "#12151c";
        ctx.stroke();
      }
      const fontPx = Math.max(9, Math.min(13, Math.round(w / 34)));
      ctx.font = `${fontPx}px ui-monospace, "DejaVu Sans Mono", monospace`;
      ctx.textAlign = "center";
      ctx.textBaseline = "middle";
      for (const s of geo.states) {
        if (s.layer !== layer) continue;
        const v = values ? values[s.index] : null;
        ctx.fillStyle = isNum(v) ? rampColor(this.key, rampPosition(this.key, v, lo, hi)) : "#262b36";
        path(s.polygon);
        ctx.fill();
        ctx.strokeStyle = "#12151c";
        ctx.lineWidth = 1.2;
        ctx.stroke();
        // Index labels only where they fit; the tooltip has them everywhere.
        if (s.radius * F.s > fontPx * 1.1) {
          const t = isNum(v) ? rampPosition(this.key, v, lo, hi) : 0;
          ctx.fillStyle = t > 0.62 ? "#0008" : "#fff8";
          ctx.fillText(String(s.index), F.X(s.point[0]), F.Y(s.point[1]));
        }
      }
      // Hovered cell.
      const h = this.hover && this.hover.layer === layer ? this.hover.state || this.hover.unreachable : null;
      if (h) {
        path(h.polygon);
        ctx.strokeStyle = "#ffffffcc";
        ctx.lineWidth = 1.5;
        ctx.stroke();
      }
      // Cursors: goal (dashed), go-to target (dotted), last state (solid), then g(t) on top.
      const outline = (idx, color, dash, width) => {
        const s = geo.byIndex.get(idx);
        if (!s || s.layer !== layer) return null;
        ctx.save();
        path(s.polygon);
        ctx.strokeStyle = "#000a";
        ctx.lineWidth = width + 2.5;
        ctx.stroke();
        ctx.setLineDash(dash);
        ctx.strokeStyle = color;
        ctx.lineWidth = width;
        ctx.stroke();
        ctx.restore();
        return s;
      };
      const css = getComputedStyle(document.documentElement);
      const cState = css.getPropertyValue("--state").trim() || "#34e0ff";
      const cGoal = css.getPropertyValue("--goal").trim() || "#ff9f1c";
      const cTarget = css.getPropertyValue("--target").trim() || "#ff4fd8";
      const sGoal = S.aimShown && isNum(goalIdx) && goalIdx !== stateIdx ? outline(goalIdx, cGoal, [6, 4], 2.5) : null;
      if (isNum(target)) outline(target, cTarget, [2, 3], 2.5);
      const sState = isNum(stateIdx) ? outline(stateIdx, cState, [], 3) : null;
      // A running go-to's plan if every attempt succeeds: one arrow per attempt, fainter where
      // the attempt is less likely to succeed (P_SA); G6's recorded hops at full strength.
      for (const [a, b, p] of route) {
        const sa = geo.byIndex.get(a), sb = geo.byIndex.get(b);
        if (!sa || !sb || sa.layer !== layer || sb.layer !== layer) continue;
        ctx.save();
        ctx.globalAlpha = 0.35 + 0.65 * Math.max(0, Math.min(1, isNum(p) ? p : 0));
        arrow(ctx, F.X(sa.point[0]), F.Y(sa.point[1]), F.X(sb.point[0]), F.Y(sb.point[1]), cTarget);
        ctx.restore();
      }
      if (sState && sGoal) arrow(ctx, F.X(sState.point[0]), F.Y(sState.point[1]), F.X(sGoal.point[0]), F.Y(sGoal.point[1]), cGoal);

      const now = performance.now();
      const trail = S.trail.filter((p) => p.layer === layer && now - p.at < TRAIL_MS);
      for (let i = 1; i < trail.length; i++) {
        // A jump (a dropped sample, a reconnect) is not a movement: do not draw it as one.
        if (Math.hypot(trail[i].x - trail[i - 1].x, trail[i].y - trail[i - 1].y) > 0.5) continue;
        ctx.strokeStyle = `rgba(255,255,255,${0.55 * (1 - (now - trail[i].at) / TRAIL_MS)})`;
        ctx.lineWidth = 2;
        ctx.beginPath();
        ctx.moveTo(F.X(trail[i - 1].x), F.Y(trail[i - 1].y));
        ctx.lineTo(F.X(trail[i].x), F.Y(trail[i].y));
        ctx.stroke();
      }
      const live = S.live && Array.isArray(S.live.tilt) ? S.live : null;
      if (live && liveLayer(geo, live.g) === layer) {
        const [tx, ty] = tiltPoint(geo, live.tilt);
        const x = F.X(tx), y = F.Y(ty);
        ctx.beginPath();
        ctx.arc(x, y, 6, 0, 2 * Math.PI);
        ctx.fillStyle = "#fff";
        ctx.fill();
        ctx.lineWidth = 2.5;
        ctx.strokeStyle = "#000";
        ctx.stroke();
        ctx.beginPath();
        ctx.moveTo(x - 11, y); ctx.lineTo(x - 7, y); ctx.moveTo(x + 7, y); ctx.lineTo(x + 11, y);
        ctx.moveTo(x, y - 11); ctx.lineTo(x, y - 7); ctx.moveTo(x, y + 7); ctx.lineTo(x, y + 11);
        ctx.strokeStyle = "#fff";
        ctx.lineWidth = 1.5;
        ctx.stroke();
      }
      // Which way is which: the tilt plane's named directions (thesis Fig 3.5).
      ctx.fillStyle = "#8791a5";
      ctx.font = `${Math.max(9, Math.round(fontPx * 0.9))}px system-ui, sans-serif`;
      ctx.fillText("belly", F.X(0), F.pad / 2);
      ctx.fillText("back", F.X(0), w - F.pad / 2);
      ctx.save();
      ctx.translate(F.pad / 2, F.Y(0)); ctx.rotate(-Math.PI / 2); ctx.fillText("left", 0, 0);
      ctx.restore();
      ctx.save();
      ctx.translate(w - F.pad / 2, F.Y(0)); ctx.rotate(Math.PI / 2); ctx.fillText("right", 0, 0);
      ctx.restore();

      canvas.dataset.iteration = String(S.mapsIteration ?? "");
      canvas.dataset.state = String(stateIdx ?? "");
      canvas.dataset.goal = S.aimShown ? String(goalIdx ?? "") : "";
    });
    this.draws++;
    this.figure.dataset.draws = String(this.draws);
    this.figure.dataset.iteration = String(S.mapsIteration ?? "");
    this.figure.dataset.route = route.map(([a, b]) => `${a}>${b}`).join(" ");
    this.drawScale(lo, hi);
  }

  drawScale(lo, hi) {
    const host = $(`.scale[data-scale="${this.key}"]`);
    if (!host.firstChild) {
      host.appendChild(el("span", { class: "lo" }));
      host.appendChild(el("canvas"));
      host.appendChild(el("span", { class: "hi" }));
    }
    const c = $("canvas", host);
    const { ctx, w, h } = fitCanvas(c);
    for (let i = 0; i < w; i++) {
      ctx.fillStyle = rampColor(this.key, i / (w - 1));
      ctx.fillRect(i, 0, 1, h);
    }
    $(".lo", host).textContent = fmt(lo);
    $(".hi", host).textContent = fmt(hi);
  }
}
export const clamp1 = (v) => Math.max(-1, Math.min(1, Number(v) || 0));
// A tilt reading as a point of the maps' plane. The "tilt" projection is the reading itself
// (x, y); the full-sphere grid (3-axis sensor) is drawn azimuthally, r = theta / pi.
export function tiltPoint(geo, tilt) {
  const x = clamp1(tilt[0]), y = clamp1(tilt[1]);
  if (!geo || geo.projection !== "azimuthal" || tilt.length < 3) return [x, y];
  const z = clamp1(tilt[2]);
  const n = Math.hypot(x, y, z) || 1;
  const theta = Math.acos(Math.max(-1, Math.min(1, z / n)));
  const rxy = Math.hypot(x, y);
  if (rxy < 1e-12) return [0, 0];
  return [(theta / Math.PI) * (x / rxy), (theta / Math.PI) * (y / rxy)];
}

export function arrow(ctx, x0, y0, x1, y1, color) {
  const d = Math.hypot(x1 - x0, y1 - y0);
  if (d < 12) return;
  const ux = (x1 - x0) / d, uy = (y1 - y0) / d;
  const ax = x0 + ux * 6, ay = y0 + uy * 6, bx = x1 - ux * 6, by = y1 - uy * 6;
  ctx.save();
  ctx.strokeStyle = "#000a";
  ctx.lineWidth = 4;
  ctx.beginPath(); ctx.moveTo(ax, ay); ctx.lineTo(bx, by); ctx.stroke();
  ctx.strokeStyle = color;
  ctx.fillStyle = color;
  ctx.lineWidth = 2;
  ctx.beginPath(); ctx.moveTo(ax, ay); ctx.lineTo(bx, by); ctx.stroke();
  ctx.beginPath();
  ctx.moveTo(bx, by);
  ctx.lineTo(bx - ux * 9 - uy * 5, by - uy * 9 + ux * 5);
  ctx.lineTo(bx - ux * 9 + uy * 5, by - uy * 9 - ux * 5);
  ctx.closePath();
  ctx.fill();
  ctx.restore();
}

export function tooltipHtml(hit) {
  if (hit.unreachable) return `<b>unreachable</b><br><span class="k">k</span>${JSON.stringify(hit.unreachable.k)}`;
  const s = hit.state;
  const m = S.maps || {};
  const pf = m.p_fail ? m.p_fail[s.index] : null;
  const rows = [
    `<b>state ${s.index}</b>${Array.isArray(s.k) ? ` <span class="muted">k ${JSON.stringify(s.k)}</span>` : ""}`,
    `<span class="k">mass</span>${fmt(m.mass ? m.mass[s.index] : null, 4)}`,
    `<span class="k">V<sub>S</sub></span>${fmt(m.v_s ? m.v_s[s.index] : null, 4)}`,
    `<span class="k">p(fail)</span>${isNum(pf) ? (100 * pf).toFixed(1) + " %" : "—"}`,
  ];
  if (Array.isArray(s.g)) rows.push(`<span class="k">g</span>[${s.g.map((v) => fmt(v, 2)).join(", ")}]`);
  rows.push(`<span class="muted">click: go to this state</span>`);
  return rows.join("<br>");
}
export const tooltip = $("#tooltip");
export function showTooltip(ev, html) {
  tooltip.innerHTML = html;
  tooltip.hidden = false;
  const r = tooltip.getBoundingClientRect();
  let x = ev.clientX + 14, y = ev.clientY + 14;
  if (x + r.width > window.innerWidth - 6) x = ev.clientX - r.width - 14;
  if (y + r.height > window.innerHeight - 6) y = ev.clientY - r.height - 14;
  tooltip.style.left = `${x}px`;
  tooltip.style.top = `${y}px`;
}
export function hideTooltip() { tooltip.hidden = true; }
