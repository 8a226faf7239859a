/* curiosom dashboard: plain JS, no build step and no third-party code, so the daemon can
 * serve this directory as it is and it works offline next to the robot.
 *
 * Data flow: one websocket (/ws) brings `hello` (status, geometry, maps), `iteration` (after
 * every learning iteration), `live` (g(t) at >= 10 Hz) and `status` (mode changes). Mutating
 * commands go over REST with a bearer token. After a reconnect the charts catch up from
 * /api/metrics?since=<last iteration seen>. The protocol is docs/interfaces.md.
 */
(function () {
  "use strict";

  // ------------------------------------------------------------------ state
  const TOKEN_KEY = "curiosom.token";
  const MAX_EVENTS = 80;
  const MAX_METRICS = 200000; // a long run; charts bin to pixel columns so drawing stays cheap
  const TRAIL_MS = 1500; // how long the live g(t) cursor leaves a fading trail
  // Iterations at which the failure-probability histogram is remembered (thesis Fig 5.5
  // compares the distribution at several points of a run).
  const SNAPSHOT_AT = [50, 100, 200, 500, 1000, 2000, 5000, 10000, 20000, 50000, 100000];

  const S = {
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
    lostAt: null, // performance.now() when the socket was lost, null while live
    token: null,
    tokenConfirmed: false,
    aimShown: false, // the aimed-at goal is drawn (not while paused: nothing is aimed at)
    config: null, // GET /api/config
    chartsDirty: true,
  };

  const $ = (sel, root = document) => root.querySelector(sel);
  const el = (tag, attrs = {}, text) => {
    const e = document.createElement(tag);
    for (const [k, v] of Object.entries(attrs)) e.setAttribute(k, v);
    if (text !== undefined) e.textContent = text;
    return e;
  };
  const isNum = (v) => typeof v === "number" && Number.isFinite(v);
  const fmt = (v, digits = 3) => {
    if (!isNum(v)) return "—";
    if (v === 0) return "0";
    const a = Math.abs(v);
    if (Number.isInteger(v) && a < 1e7) return String(v); // iterations, counts
    if (a >= 1e4 || a < 1e-3) return v.toExponential(2);
    return Number(v.toPrecision(digits)).toString();
  };

  // ------------------------------------------------------------------ colours
  // Two different sequential ramps so the mass map and the V_S map cannot be mistaken for
  // each other at a glance; in both, lighter means more (as in the thesis, Fig 3.4).
  const RAMPS = {
    mass: [[0, "#141a38"], [0.22, "#243f86"], [0.48, "#1b8c8c"], [0.74, "#6dc35a"], [1, "#f3ea4d"]],
    v_s: [[0, "#1a0e2e"], [0.3, "#5b1a70"], [0.6, "#c8404c"], [0.84, "#f69a3b"], [1, "#fcf4ad"]],
  };
  function hexToRgb(h) {
    const n = parseInt(h.slice(1), 16);
    return [(n >> 16) & 255, (n >> 8) & 255, n & 255];
  }
  const RAMP_RGB = Object.fromEntries(
    Object.entries(RAMPS).map(([k, stops]) => [k, stops.map(([t, c]) => [t, hexToRgb(c)])])
  );
  function rampColor(key, t) {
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
  function rampPosition(key, v, lo, hi) {
    const t = (v - lo) / (hi - lo);
    return key === "mass" ? Math.sqrt(Math.max(0, t)) : t;
  }
  function valueRange(key, values) {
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
  function fitCanvas(canvas) {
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
  function hatchPattern(ctx) {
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
  function pointInPolygon(x, y, poly) {
    let inside = false;
    for (let i = 0, j = poly.length - 1; i < poly.length; j = i++) {
      const [xi, yi] = poly[i];
      const [xj, yj] = poly[j];
      if ((yi > y) !== (yj > y) && x < ((xj - xi) * (y - yi)) / (yj - yi) + xi) inside = !inside;
    }
    return inside;
  }
  function distToSegment(px, py, [ax, ay], [bx, by]) {
    const dx = bx - ax, dy = by - ay;
    const L = dx * dx + dy * dy;
    const t = L ? Math.max(0, Math.min(1, ((px - ax) * dx + (py - ay) * dy) / L)) : 0;
    return Math.hypot(px - (ax + t * dx), py - (ay + t * dy));
  }
  // A point well inside the cell for labels and cursor anchors. The centroid will not do:
  // a ring sector of the spherical grid can be so curved that its centroid lies outside it.
  function interiorPoint(poly) {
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
  function layerOf(item) {
    if (isNum(item.layer)) return item.layer;
    if (Array.isArray(item.k) && item.k.length >= 3) return item.k[2] - 1;
    return 0;
  }
  function prepareGeometry(geo) {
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
  function liveLayer(geo, g) {
    if (!geo || geo.nLayers <= 1 || !Array.isArray(g) || g.length < 3) return 0;
    let best = 0, bestD = Infinity;
    geo.layerG3.forEach((v, l) => {
      if (v !== null && Math.abs(v - g[2]) < bestD) { bestD = Math.abs(v - g[2]); best = l; }
    });
    return best;
  }

  // ------------------------------------------------------------------ maps
  class MapView {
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
      this.canvases.forEach((canvas, layer) => {
        const { ctx, w } = fitCanvas(canvas);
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
  const clamp1 = (v) => Math.max(-1, Math.min(1, Number(v) || 0));
  // A tilt reading as a point of the maps' plane. The "tilt" projection is the reading itself
  // (x, y); the full-sphere grid (3-axis sensor) is drawn azimuthally, r = theta / pi.
  function tiltPoint(geo, tilt) {
    const x = clamp1(tilt[0]), y = clamp1(tilt[1]);
    if (!geo || geo.projection !== "azimuthal" || tilt.length < 3) return [x, y];
    const z = clamp1(tilt[2]);
    const n = Math.hypot(x, y, z) || 1;
    const theta = Math.acos(Math.max(-1, Math.min(1, z / n)));
    const rxy = Math.hypot(x, y);
    if (rxy < 1e-12) return [0, 0];
    return [(theta / Math.PI) * (x / rxy), (theta / Math.PI) * (y / rxy)];
  }

  function arrow(ctx, x0, y0, x1, y1, color) {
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

  function tooltipHtml(hit) {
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
  const tooltip = $("#tooltip");
  function showTooltip(ev, html) {
    tooltip.innerHTML = html;
    tooltip.hidden = false;
    const r = tooltip.getBoundingClientRect();
    let x = ev.clientX + 14, y = ev.clientY + 14;
    if (x + r.width > window.innerWidth - 6) x = ev.clientX - r.width - 14;
    if (y + r.height > window.innerHeight - 6) y = ev.clientY - r.height - 14;
    tooltip.style.left = `${x}px`;
    tooltip.style.top = `${y}px`;
  }
  function hideTooltip() { tooltip.hidden = true; }

  // ------------------------------------------------------------------ charts
  // Round tick values over [lo, hi]. With cover, the ticks reach past both ends (a value axis
  // must show its largest value under a tick); without, they stay inside (the iteration axis).
  function niceTicks(lo, hi, n, cover = false, integer = false) {
    if (!(hi > lo)) hi = lo + 1;
    const step0 = (hi - lo) / Math.max(1, n);
    const mag = Math.pow(10, Math.floor(Math.log10(step0)));
    let step = [1, 2, 2.5, 5, 10].map((f) => f * mag).find((s) => s >= step0) || 10 * mag;
    if (integer) step = Math.max(1, Math.round(step));
    const first = (cover ? Math.floor(lo / step) : Math.ceil(lo / step)) * step;
    const last = cover ? Math.ceil(hi / step - 1e-9) * step : hi;
    const ticks = [];
    for (let v = first; v <= last + step * 1e-9; v += step) ticks.push(Math.abs(v) < step * 1e-9 ? 0 : v);
    return ticks;
  }
  // A tick label centred on x but kept inside [left, right] (the last one used to be clipped).
  function tickLabel(ctx, text, x, y, left, right) {
    const w = ctx.measureText(text).width;
    ctx.textAlign = "left";
    ctx.fillText(text, Math.max(left, Math.min(right - w, x - w / 2)), y);
  }

  // A line chart over iterations. Points are binned per pixel column: the mean is drawn as the
  // line and the min..max of the bin as a faint band, so hours of noisy KL rewards stay legible.
  class LineChart {
    constructor(canvas, series, opts = {}) {
      this.canvas = canvas;
      this.series = series; // [{key, color, width, label}]
      this.opts = opts; // {yMin, yMax, percent}
      this.hoverX = null;
      canvas.addEventListener("mousemove", (ev) => { this.hoverX = ev.clientX - canvas.getBoundingClientRect().left; redrawCharts(); });
      canvas.addEventListener("mouseleave", () => { this.hoverX = null; redrawCharts(); });
    }

    draw(data) {
      const { ctx, w, h } = fitCanvas(this.canvas);
      ctx.clearRect(0, 0, w, h);
      const L = 46, R = 10, T = 8, B = 20;
      const pw = w - L - R, ph = h - T - B;
      ctx.font = "11px system-ui, sans-serif";
      const rows = data.filter((m) => isNum(m.iteration));
      // Exposed for tests and for anyone debugging a gap in a chart.
      this.canvas.dataset.points = String(rows.length);
      this.canvas.dataset.first = rows.length ? String(rows[0].iteration) : "";
      this.canvas.dataset.last = rows.length ? String(rows[rows.length - 1].iteration) : "";
      if (!rows.length || pw < 10) {
        ctx.fillStyle = "#8791a5";
        ctx.textAlign = "center";
        ctx.fillText("waiting for iterations…", w / 2, h / 2);
        return;
      }
      const x0 = rows[0].iteration, x1 = Math.max(rows[rows.length - 1].iteration, x0 + 1);
      let y0 = Infinity, y1 = -Infinity;
      for (const m of rows) for (const s of this.series) {
        const v = m[s.key];
        if (isNum(v)) { y0 = Math.min(y0, v); y1 = Math.max(y1, v); }
      }
      if (!isFinite(y0)) { y0 = 0; y1 = 1; }
      if (isNum(this.opts.yMin)) y0 = Math.min(y0, this.opts.yMin);
      if (isNum(this.opts.yMax)) y1 = Math.max(y1, this.opts.yMax);
      if (y1 - y0 < 1e-12) { y1 = y0 + 1; }
      const yt = niceTicks(y0, y1, 4, true);
      y0 = Math.min(y0, yt[0]); y1 = Math.max(y1, yt[yt.length - 1]);
      const X = (i) => L + ((i - x0) / (x1 - x0)) * pw;
      const Y = (v) => T + (1 - (v - y0) / (y1 - y0)) * ph;

      // Grid and axes.
      ctx.strokeStyle = "#2a3040";
      ctx.lineWidth = 1;
      ctx.fillStyle = "#8791a5";
      ctx.textAlign = "right";
      ctx.textBaseline = "middle";
      for (const v of yt) {
        const y = Math.round(Y(v)) + 0.5;
        ctx.beginPath(); ctx.moveTo(L, y); ctx.lineTo(L + pw, y); ctx.stroke();
        ctx.fillText(this.opts.percent ? `${Math.round(v * 100)}%` : fmt(v), L - 5, y);
      }
      ctx.textAlign = "center";
      ctx.textBaseline = "top";
      for (const v of niceTicks(x0, x1, Math.max(3, Math.floor(pw / 60)), false, true)) {
        const x = Math.round(X(v)) + 0.5;
        ctx.beginPath(); ctx.moveTo(x, T + ph); ctx.lineTo(x, T + ph + 4); ctx.stroke();
        tickLabel(ctx, fmt(v, 4), x, T + ph + 6, 0, w);
      }

      // Binned series.
      const nb = Math.max(1, Math.floor(pw));
      for (const s of this.series) {
        const sum = new Float64Array(nb), cnt = new Uint32Array(nb);
        const mn = new Float64Array(nb).fill(Infinity), mx = new Float64Array(nb).fill(-Infinity);
        // Noisy series (KL rewards) draw a running mean over ~1% of the run as the line; the
        // band keeps the raw minimum and maximum.
        const line = this.opts.smooth ? runningMean(rows, s.key, Math.max(1, Math.round(rows.length / 100))) : null;
        const lsum = new Float64Array(nb), lcnt = new Uint32Array(nb);
        rows.forEach((m, i) => {
          if (!line || !isNum(line[i])) return;
          const b = Math.min(nb - 1, Math.floor(((m.iteration - x0) / (x1 - x0)) * nb));
          lsum[b] += line[i]; lcnt[b]++;
        });
        for (const m of rows) {
          const v = m[s.key];
          if (!isNum(v)) continue;
          const b = Math.min(nb - 1, Math.floor(((m.iteration - x0) / (x1 - x0)) * nb));
          sum[b] += v; cnt[b]++;
          if (v < mn[b]) mn[b] = v;
          if (v > mx[b]) mx[b] = v;
        }
        const bx = (b) => L + ((b + 0.5) / nb) * pw;
        ctx.fillStyle = s.color + "2e";
        for (let b = 0; b < nb; b++) {
          if (cnt[b] > 1 && mx[b] > mn[b]) ctx.fillRect(L + b * (pw / nb), Y(mx[b]), Math.max(1, pw / nb), Math.max(1, Y(mn[b]) - Y(mx[b])));
        }
        ctx.strokeStyle = s.color;
        ctx.lineWidth = s.width || 1.5;
        ctx.lineJoin = "round";
        ctx.beginPath();
        let started = false;
        for (let b = 0; b < nb; b++) {
          const c = line ? lcnt[b] : cnt[b];
          if (!c) continue;
          const x = bx(b), y = Y((line ? lsum[b] : sum[b]) / c);
          if (started) ctx.lineTo(x, y); else { ctx.moveTo(x, y); started = true; }
        }
        ctx.stroke();
      }

      // Hover readout at the nearest iteration.
      if (this.hoverX !== null && this.hoverX >= L && this.hoverX <= L + pw) {
        const it = x0 + ((this.hoverX - L) / pw) * (x1 - x0);
        const m = nearestRow(rows, it);
        const x = X(m.iteration);
        ctx.strokeStyle = "#ffffff55"; ctx.lineWidth = 1;
        ctx.beginPath(); ctx.moveTo(x, T); ctx.lineTo(x, T + ph); ctx.stroke();
        const lines = [`it ${m.iteration}`, ...this.series.map((s) => `${s.label}: ${this.opts.percent && isNum(m[s.key]) ? (100 * m[s.key]).toFixed(1) + "%" : fmt(m[s.key], 4)}`)];
        ctx.font = "11px ui-monospace, monospace";
        const bw = Math.max(...lines.map((t) => ctx.measureText(t).width)) + 12, bh = lines.length * 14 + 6;
        const bxp = x + 8 + bw > L + pw ? x - 8 - bw : x + 8;
        ctx.fillStyle = "#0b0d12e8"; ctx.fillRect(bxp, T + 4, bw, bh);
        ctx.fillStyle = "#dde3ee"; ctx.textAlign = "left"; ctx.textBaseline = "top";
        lines.forEach((t, i) => ctx.fillText(t, bxp + 6, T + 7 + i * 14));
      }
    }
  }
  // Mean of the last w values at every row, from prefix sums (O(rows), any w).
  function runningMean(rows, key, w) {
    const n = rows.length;
    const sum = new Float64Array(n + 1), cnt = new Uint32Array(n + 1);
    for (let i = 0; i < n; i++) {
      const v = rows[i][key];
      sum[i + 1] = sum[i] + (isNum(v) ? v : 0);
      cnt[i + 1] = cnt[i] + (isNum(v) ? 1 : 0);
    }
    const out = new Array(n);
    for (let i = 0; i < n; i++) {
      const j = Math.max(0, i + 1 - w);
      const c = cnt[i + 1] - cnt[j];
      out[i] = c ? (sum[i + 1] - sum[j]) / c : null;
    }
    return out;
  }
  function nearestRow(rows, it) {
    let lo = 0, hi = rows.length - 1;
    while (hi - lo > 1) {
      const mid = (lo + hi) >> 1;
      if (rows[mid].iteration < it) lo = mid; else hi = mid;
    }
    return Math.abs(rows[lo].iteration - it) <= Math.abs(rows[hi].iteration - it) ? rows[lo] : rows[hi];
  }

  // Histogram of p_fail over the states (thesis Fig 5.5): bars now, outlines for earlier points.
  const HIST_BINS = 10;
  function pfailHistogram(pf) {
    const hist = new Array(HIST_BINS).fill(0);
    for (const v of pf || []) if (isNum(v)) hist[Math.min(HIST_BINS - 1, Math.max(0, Math.floor(v * HIST_BINS)))]++;
    return hist;
  }
  function drawHistogram(canvas) {
    const { ctx, w, h } = fitCanvas(canvas);
    ctx.clearRect(0, 0, w, h);
    const L = 34, R = 18, T = 8, B = 20;
    const pw = w - L - R, ph = h - T - B;
    ctx.font = "11px system-ui, sans-serif";
    const now = S.maps ? pfailHistogram(S.maps.p_fail) : null;
    if (!now) {
      ctx.fillStyle = "#8791a5"; ctx.textAlign = "center"; ctx.fillText("waiting for maps…", w / 2, h / 2);
      return;
    }
    const shown = S.snapshots.slice(-4);
    const ymax = Math.max(1, ...now, ...shown.flatMap((s) => s.hist));
    // Headroom over the tallest bar for the legend, and ticks that cover it.
    const yt = niceTicks(0, ymax * 1.15, 4, true, true);
    const top = yt[yt.length - 1];
    canvas.dataset.yticks = yt.join(",");
    const Y = (v) => T + (1 - v / top) * ph;
    const bw = pw / HIST_BINS;
    ctx.strokeStyle = "#2a3040"; ctx.fillStyle = "#8791a5"; ctx.textAlign = "right"; ctx.textBaseline = "middle";
    for (const v of yt) {
      const y = Math.round(Y(v)) + 0.5;
      ctx.beginPath(); ctx.moveTo(L, y); ctx.lineTo(L + pw, y); ctx.stroke();
      ctx.fillText(String(v), L - 5, y);
    }
    ctx.textAlign = "center"; ctx.textBaseline = "top";
    for (let i = 0; i <= HIST_BINS; i += 2) tickLabel(ctx, `${i * 10}%`, L + i * bw, T + ph + 6, 0, w);
    ctx.fillStyle = "#5fb3f9aa";
    now.forEach((c, i) => { if (c) ctx.fillRect(L + i * bw + 2, Y(c), bw - 4, T + ph - Y(c)); });
    const greys = ["#6b7385", "#8c94a6", "#b0b7c6", "#d6dbe4"];
    shown.forEach((s, k) => {
      const col = greys[greys.length - shown.length + k];
      ctx.strokeStyle = col; ctx.lineWidth = 1.5;
      ctx.beginPath();
      s.hist.forEach((c, i) => {
        const y = Y(c);
        if (i === 0) ctx.moveTo(L, y); else ctx.lineTo(L + i * bw, y);
        ctx.lineTo(L + (i + 1) * bw, y);
      });
      ctx.stroke();
    });
    // Legend of the snapshots, in the upper corner where the bars are lower.
    const tallest = (bins) => Math.max(...[now, ...shown.map((s) => s.hist)].map((h) => Math.max(...bins.map((i) => h[i]))));
    const right = tallest([7, 8, 9]) <= tallest([0, 1, 2]);
    ctx.textAlign = right ? "right" : "left"; ctx.textBaseline = "middle";
    const lx = right ? L + pw - 4 : L + 6;
    let ly = T + 8;
    ctx.fillStyle = "#5fb3f9"; ctx.fillText(`now (it ${S.mapsIteration ?? "—"})`, lx, ly);
    shown.slice().reverse().forEach((s, k) => {
      ly += 14;
      ctx.fillStyle = greys[greys.length - 1 - k];
      ctx.fillText(`it ${s.iteration}`, lx, ly);
    });
    canvas.dataset.bins = now.join(",");
  }

  // ------------------------------------------------------------------ rendering loop
  let maps = [];
  let charts = [];
  function redrawCharts() {
    S.chartsDirty = true;
    scheduleDraw();
  }
  let drawPending = false;
  function scheduleDraw() {
    if (drawPending) return;
    drawPending = true;
    requestAnimationFrame(() => {
      drawPending = false;
      drawAll();
    });
  }
  const CHART_PERIOD_MS = 250; // charts are O(rows) to draw; maps follow every message
  let chartsDrawnAt = -Infinity;
  let chartTimer = null;
  function drawAll() {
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

  // ------------------------------------------------------------------ status display
  const MODE_ALIASES = { learn: "learning" };
  const MODES = new Set(["learning", "paused", "goto", "resting", "fault", "stopped"]);
  function setMode(mode) {
    mode = MODE_ALIASES[mode] || mode;
    if (!MODES.has(mode)) return;
    S.status.mode = mode;
  }
  // Offline: the socket is lost. Then nothing the page shows is current, so the badge says
  // so, a banner explains, and every control is off until the daemon is back.
  function isOffline() {
    return !S.connected && S.lostAt !== null;
  }
  const CONTROLS = ["#btn-pause", "#btn-resume", "#btn-goto", "#btn-cancel-goto", "#btn-checkpoint", "#btn-stop", "#posture"];
  function renderOffline() {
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
  function gotoOutcome(g) {
    if (!g || !isNum(g.target)) return null;
    if (g.reached) return "reached";
    if (g.cancelled) return "cancelled";
    if (g.done) return "failed";
    return "running";
  }
  function renderStatus() {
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
    for (const sel of ["#btn-goto", "#btn-checkpoint", "#btn-stop", "#posture"]) $(sel).disabled = !live;
    $("#btn-cancel-goto").disabled = !live || mode !== "goto";
    const gi = $("#goto-info");
    const g = st.goto;
    const outcome = gotoOutcome(g);
    if (outcome) {
      let t = `go-to → ${g.posture ? g.posture + " = " : ""}state ${g.target}`;
      if (isNum(g.steps)) t += ` · ${g.steps}${isNum(g.max_steps) ? "/" + g.max_steps : ""} steps`;
      if (outcome === "running" && isNum(g.p_reach)) t += ` · p(reach) ${Math.round(100 * g.p_reach)}%`;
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
  function renderRobot(robot) {
    const dl = $("#robot-info");
    dl.innerHTML = "";
    if (!robot || typeof robot !== "object") return;
    const show = (k, v) => {
      let t;
      if (isNum(v)) t = fmt(v, 4);
      else if (Array.isArray(v)) t = v.length > 6 ? `${v.length} values` : `[${v.map((x) => (isNum(x) ? fmt(x, 3) : String(x))).join(", ")}]`;
      else if (v && typeof v === "object") t = JSON.stringify(v);
      else t = String(v);
      dl.appendChild(el("dt", {}, k.replace(/_/g, " ")));
      dl.appendChild(el("dd", { title: t }, t));
    };
    // One level of nesting is spread out (health: {...}); deeper stays JSON in a tooltip.
    for (const [k, v] of Object.entries(robot)) {
      if (v && typeof v === "object" && !Array.isArray(v)) for (const [k2, v2] of Object.entries(v)) show(`${k} ${k2}`, v2);
      else show(k, v);
    }
  }
  function addEvent(msg) {
    const ol = $("#events");
    const li = el("li");
    li.appendChild(el("span", { class: "it" }, String(msg.iteration)));
    li.appendChild(el("span", {}, `${msg.prev_state ?? "?"} → ${msg.goal ?? "?"}`));
    li.appendChild(el("span", { class: msg.success ? "ok" : "fail" }, msg.success ? "✓ reached" : `✗ at ${msg.state ?? "?"}`));
    // The brain's mode of that attempt (learn/goto) when the daemon sends it.
    const md = msg.attempt_mode || msg.mode;
    if (md) li.appendChild(el("span", { class: "md" }, String(md)));
    ol.insertBefore(li, ol.firstChild);
    while (ol.children.length > MAX_EVENTS) ol.removeChild(ol.lastChild);
  }

  // ------------------------------------------------------------------ data intake
  function setGeometry(geo) {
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
  function setMaps(m, iteration) {
    if (!m) return;
    S.maps = { mass: m.mass || [], v_s: m.v_s || [], p_fail: m.p_fail || [] };
    S.chartsDirty = true; // the histogram is drawn from the maps
    if (isNum(iteration)) S.mapsIteration = iteration;
  }
  // Only what the charts draw is kept: a long run has hundreds of thousands of rows.
  const CHART_KEYS = ["iteration", "unvisited_states", "unvisited_sa", "mean_p_fail", "reward_s", "reward_sa"];
  function addMetrics(list) {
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
  function lastMetricIteration() {
    return S.metrics.length ? S.metrics[S.metrics.length - 1].iteration : -1;
  }
  function maybeSnapshot(iteration) {
    if (!S.maps || !isNum(iteration)) return;
    const lastSnap = S.snapshots.length ? S.snapshots[S.snapshots.length - 1].iteration : -Infinity;
    const due = SNAPSHOT_AT.filter((t) => t <= iteration && t > lastSnap);
    if (due.length && S.mapsIteration !== null) S.snapshots.push({ iteration, hist: pfailHistogram(S.maps.p_fail) });
  }

  function applyStatus(st) {
    if (!st) return;
    for (const k of ["iteration", "state", "goal", "g", "robot", "goto", "fault", "phase"]) if (k in st) S.status[k] = st[k];
    if ("mode" in st) setMode(st.mode);
    if ("next_goal" in st) S.nextGoal = st.next_goal;
  }

  function handleMessage(msg) {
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
        catchUp();
        break;
      case "iteration":
        if (S.liveFrom === null) S.liveFrom = msg.iteration;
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

  // ------------------------------------------------------------------ REST + auth
  // The token is only ever *stored* once the daemon has accepted it (a command answered 2xx,
  // or a socket opened with it said hello). A token from the link or the dialog is a
  // candidate until then; a refused one is dropped, so a reload never brings it back.
  function readToken() {
    const url = new URL(location.href);
    const fromUrl = url.searchParams.get("token");
    if (fromUrl) {
      // Strip it so it does not linger in the address bar, history or screenshots.
      url.searchParams.delete("token");
      history.replaceState(null, "", url.pathname + (url.search || "") + url.hash);
    }
    S.token = fromUrl || sessionStorage.getItem(TOKEN_KEY);
    S.tokenConfirmed = !fromUrl && !!S.token;
  }
  function confirmToken(tok) {
    if (!tok || tok !== S.token) return;
    S.tokenConfirmed = true;
    sessionStorage.setItem(TOKEN_KEY, tok);
  }
  function dropToken() {
    S.token = null;
    S.tokenConfirmed = false;
    sessionStorage.removeItem(TOKEN_KEY);
  }

  let loginWaiters = [];
  function loginOpen() { return $("#login").open; }
  function askToken(reason) {
    const dlg = $("#login");
    const err = $("#login-error");
    err.textContent = reason || "";
    err.hidden = !reason;
    if (!dlg.open) {
      // Opened fresh: whatever was refused stays there, selected, so typing replaces it.
      dlg.showModal();
      $("#token-input").select();
    }
    $("#token-input").focus();
    return new Promise((resolve) => loginWaiters.push(resolve));
  }
  function finishLogin(ok) {
    const dlg = $("#login");
    if (ok) {
      S.token = $("#token-input").value.trim();
      S.tokenConfirmed = false; // stored once the daemon accepts it
    }
    if (dlg.open) dlg.close();
    const w = loginWaiters;
    loginWaiters = [];
    w.forEach((r) => r(ok));
    if (!ws && reconnectPending) reconnectSoon(); // retries wait while the dialog is up
  }

  async function api(method, path, body) {
    const headers = { Accept: "application/json" };
    if (body !== undefined) headers["Content-Type"] = "application/json";
    const tok = S.token;
    if (tok) headers.Authorization = `Bearer ${tok}`;
    const r = await fetch(path, { method, headers, body: body === undefined ? undefined : JSON.stringify(body) });
    if (r.status === 401 || r.status === 403) {
      if (tok && tok === S.token) dropToken();
      const ok = await askToken(tok ? "The daemon refused that token." : "");
      if (!ok) throw new Error("no token given");
      return api(method, path, body);
    }
    let data = null;
    try { data = await r.json(); } catch (_) { /* empty or non-JSON body */ }
    if (!r.ok) throw new Error((data && (data.detail || data.error)) || `${r.status} ${r.statusText}`);
    if (tok && method !== "GET" && !S.tokenConfirmed) {
      confirmToken(tok);
      reconnectSoon(); // the socket may want the token too
    }
    return data;
  }

  async function command(path, body, label) {
    try {
      const seq = S.messages;
      const res = await api("POST", path, body);
      // The answer's mode is news only if the socket has said nothing since: an iteration
      // that arrived meanwhile (a go-to that already ended, say) is newer than the answer.
      const fresh = S.messages === seq || !S.connected;
      if (fresh && res && typeof res === "object" && res.mode) setMode(res.mode);
      if (fresh && res && res.status) applyStatus(res.status);
      toast(label + (res && res.path ? ` → ${res.path}` : ""), "ok");
      renderStatus();
      return res;
    } catch (e) {
      toast(`${label} failed: ${e.message}`, "error");
      return null;
    }
  }
  // Before a go-to starts, ask the daemon how likely it is to arrive (GET /api/goto/preview);
  // at p(reach) 0 the brain knows no way there, so ask the user first.
  async function commandGoto(body, what) {
    let pv = null;
    const q = isNum(body.state) ? `state=${body.state}` : body.posture ? `posture=${encodeURIComponent(body.posture)}` : null;
    if (q) {
      try { pv = await api("GET", `api/goto/preview?${q}`); } catch (_) { pv = null; } // an older daemon: just go
    }
    if (pv && isNum(pv.p_reach) && pv.p_reach < 0.005) {
      const from = isNum(pv.from) ? `state ${pv.from}` : "here";
      const ok = await confirmDialog(
        `p(reach) 0% — from ${from}, the brain knows no way to ${what}${pv.target !== body.state ? ` (state ${pv.target})` : ""}`
        + ` within ${pv.max_steps ?? "its"} steps${pv.visited === false ? "; it has never been there" : ""}.`
        + " The go-to will most likely end at the step limit and leave learning paused.");
      if (!ok) { toast(`Go-to ${what} not started`); return null; }
    }
    return command("api/goto", body, `Go-to ${what}`);
  }
  function confirmDialog(text) {
    const dlg = $("#confirm");
    $("#confirm-text").textContent = text;
    return new Promise((resolve) => {
      const done = (v) => {
        dlg.removeEventListener("close", onClose);
        if (dlg.open) dlg.close();
        resolve(v);
      };
      const onClose = () => done(dlg.returnValue === "ok");
      $("#confirm-ok").onclick = (ev) => { ev.preventDefault(); done(true); };
      $("#confirm-cancel").onclick = () => done(false);
      dlg.addEventListener("close", onClose);
      dlg.returnValue = "";
      dlg.showModal();
      $("#confirm-cancel").focus();
    });
  }

  function toast(text, kind = "") {
    const t = el("div", { class: `toast ${kind}` }, text);
    $("#toasts").appendChild(t);
    setTimeout(() => t.remove(), kind === "error" ? 7000 : 3500);
  }

  // ------------------------------------------------------------------ websocket
  let ws = null;
  let attempt = 0;
  let reconnectTimer = null;
  let reconnectAt = 0;
  let reconnectPending = false; // a retry is due but waits for the token dialog to close
  function wsUrl(tok) {
    const u = new URL("ws", location.href);
    u.protocol = location.protocol === "https:" ? "wss:" : "ws:";
    u.search = tok ? `?token=${encodeURIComponent(tok)}` : "";
    u.hash = "";
    return u.toString();
  }
  function connect() {
    clearTimeout(reconnectTimer);
    reconnectTimer = null;
    reconnectPending = false;
    if (loginOpen()) { reconnectPending = true; return; } // never while the user types a token
    if (!S.connected && document.body.dataset.conn !== "offline") setConn("connecting", "connecting…");
    const tok = S.token;
    let sock;
    try { sock = new WebSocket(wsUrl(tok)); } catch (_) { scheduleReconnect(); return; }
    ws = sock;
    sock.tok = tok;
    sock.onmessage = (ev) => {
      let msg;
      try { msg = JSON.parse(ev.data); } catch (_) { return; }
      if (msg.type === "hello") {
        // Only a socket the daemon accepted says hello: this is "live", and its token is good.
        attempt = 0;
        if (sock.tok) confirmToken(sock.tok);
        const wasLost = S.everLive && S.lostAt !== null;
        S.everLive = true;
        S.lostAt = null;
        S.connected = true;
        S.lastMessageAt = performance.now();
        setConn("live", "live");
        if (wasLost) onDaemonBack();
      }
      handleMessage(msg);
    };
    sock.onclose = (ev) => {
      if (ws !== sock) return; // replaced on purpose
      S.connected = false;
      ws = null;
      if (S.lostAt === null) S.lostAt = performance.now();
      // The server refused the socket's token. 1008 alone is not enough: the daemon also
      // uses it for a client that fell behind, which only needs to reconnect.
      const refused = [4001, 4401, 4403].includes(ev.code) || (ev.code === 1008 && /token/i.test(ev.reason || ""));
      if (refused && sock.tok) {
        // Reading needs no token: go on read-only at once, and ask only when a command needs it.
        if (sock.tok === S.token) dropToken();
        toast("The daemon refused the access token; the page is read-only until a command asks for it.", "error");
        attempt = 0;
      }
      renderStatus();
      scheduleReconnect(refused ? 50 : null);
    };
    sock.onerror = () => { /* onclose follows and schedules the retry */ };
  }
  function scheduleReconnect(fixed) {
    // Exponential backoff with jitter so a restarted daemon is not hit by every tab at once.
    const delay = fixed ?? Math.min(10000, 500 * Math.pow(2, attempt)) * (0.8 + 0.4 * Math.random());
    attempt++;
    reconnectAt = performance.now() + delay;
    clearTimeout(reconnectTimer);
    reconnectTimer = setTimeout(connect, delay);
    updateConnText();
  }
  function reconnectSoon() {
    if (ws) { const old = ws; ws = null; old.close(); }
    attempt = 0;
    clearTimeout(reconnectTimer);
    reconnectTimer = setTimeout(connect, 50);
  }
  function setConn(state, text) {
    document.body.dataset.conn = state;
    $("#conn").textContent = text;
  }
  function updateConnText() {
    if (S.connected) {
      const quiet = (performance.now() - S.lastMessageAt) / 1000;
      if (quiet > 5) setConn("stale", `live, silent ${Math.round(quiet)} s`);
      else setConn("live", "live");
    } else if (S.lostAt !== null && (reconnectTimer || reconnectPending)) {
      const s = Math.max(0, Math.ceil((reconnectAt - performance.now()) / 1000));
      setConn("offline", reconnectPending ? "offline · waiting for the token" : `offline · retry in ${s} s`);
      const down = Math.round((performance.now() - S.lostAt) / 1000);
      $("#offline-banner").textContent = `The daemon is not answering (for ${down} s). Controls are off; `
        + `the page retries${reconnectPending ? " once the token dialog is closed" : ` in ${s} s`} and catches up when it is back.`;
    }
    renderOffline();
  }
  // The socket is back after a loss (a daemon restart, a network blip): catch up on what the
  // page missed besides the metrics (hello's catchUp does those).
  function onDaemonBack() {
    reloadViser();
    refreshSide();
  }
  // The daemon answers at most `limit` rows per request (it may cap that lower): page through
  // a long history until a request brings nothing new.
  const METRICS_PAGE = 10000;
  let catchingUp = false;
  // It stops where the socket's own rows begin (S.liveFrom, the first iteration message since
  // the hello): walking on through rows the page already has would chase the live head.
  let catchUpAgain = false;
  async function catchUp() {
    if (catchingUp) { catchUpAgain = true; return; } // a reconnect meanwhile: once more after
    catchingUp = true;
    catchUpAgain = false;
    try {
      let since = lastMetricIteration();
      for (let page = 0; page < 100; page++) {
        if (isNum(S.liveFrom) && since >= S.liveFrom - 1) break;
        const res = await api("GET", `api/metrics?since=${since}&limit=${METRICS_PAGE}`);
        const rows = res && Array.isArray(res.metrics) ? res.metrics.filter((m) => m && isNum(m.iteration)) : [];
        if (!rows.length) break;
        addMetrics(rows);
        redrawCharts();
        since = rows.reduce((a, m) => Math.max(a, m.iteration), since);
      }
    } catch (e) {
      toast(`Could not load the metrics history: ${e.message}`, "error");
    } finally {
      catchingUp = false;
      if (catchUpAgain) catchUp();
    }
  }

  // ------------------------------------------------------------------ 3D view
  function viserSrc(raw) {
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
  async function loadConfig() {
    try {
      const cfg = await api("GET", "api/config");
      S.config = cfg;
      setViser(cfg && cfg.viser_url);
      renderLearner();
    } catch (e) {
      $("#viser-none").textContent = `Could not read the daemon's config: ${e.message}`;
    }
  }
  function setViser(raw) {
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
    const frame = el("iframe", { id: "viser-frame", src, title: "3D view of the robot and the maps" });
    $("#viser-none").hidden = true;
    host.appendChild(frame);
    link.href = src;
    link.hidden = false;
    S.viserLoadedAt = performance.now();
  }
  function reloadViser() {
    loadConfig();
  }

  // ------------------------------------------------------------------ status strip
  // Rate over the last 10 s of iteration messages; elapsed since the run's first iteration
  // (GET /api/runs); speed = the simulator's simulated/real seconds; phase from /api/status,
  // which the page polls every 2 s while live (status messages only come on mode changes).
  const RATE_WINDOW_MS = 10000;
  const rateSamples = []; // [performance.now(), iteration]
  function noteIteration(it) {
    const now = performance.now();
    rateSamples.push([now, it]);
    while (rateSamples.length > 2 && now - rateSamples[0][0] > RATE_WINDOW_MS) rateSamples.shift();
  }
  function iterationRate() {
    if (rateSamples.length < 2) return null;
    const [t0, i0] = rateSamples[0], [t1, i1] = rateSamples[rateSamples.length - 1];
    if (performance.now() - t1 > RATE_WINDOW_MS) return 0;
    return t1 > t0 ? ((i1 - i0) * 1000) / (t1 - t0) : null;
  }
  function duration(sec) {
    if (!isNum(sec) || sec < 0) return "—";
    sec = Math.round(sec);
    const h = Math.floor(sec / 3600), m = Math.floor((sec % 3600) / 60), s2 = sec % 60;
    return h ? `${h} h ${String(m).padStart(2, "0")} min` : m ? `${m} min ${String(s2).padStart(2, "0")} s` : `${s2} s`;
  }
  function renderStrip() {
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
    const target = S.config && S.config.settings && S.config.settings.iterations;
    const leftItem = $("#st-left-item");
    leftItem.hidden = !isNum(target);
    if (isNum(target)) {
      const left = target - (S.status.iteration || 0);
      $("#st-left").textContent = left <= 0 ? "done" : isNum(r) && r > 0 ? `${duration(left / r)} (${left} it)` : `${left} it`;
    }
    $("#st-phase").textContent = S.status.phase || "—";
  }
  function renderLearner() {
    const l = S.config && S.config.learner;
    $("#st-learner-item").hidden = !l;
    if (l) $("#st-learner").textContent = typeof l === "string" ? l : (l.name || l.kind || JSON.stringify(l));
  }
  async function pollStatus() {
    if (!S.connected) return;
    try {
      const st = await api("GET", "api/status");
      if (st) {
        for (const k of ["phase", "robot"]) if (k in st) S.status[k] = st[k];
        renderRobot(S.status.robot);
      }
    } catch (_) { /* the socket decides what is offline */ }
  }
  async function refreshSide() {
    try {
      const res = await api("GET", "api/runs");
      S.runs = res && Array.isArray(res.runs) ? res.runs : [];
      S.run = S.runs.find((r) => r.name === "current") || null;
    } catch (_) { S.runs = []; }
    renderStrip();
  }

  // ------------------------------------------------------------------ start
  function wire() {
    $("#btn-pause").addEventListener("click", () => command("api/pause", undefined, "Pause"));
    $("#btn-resume").addEventListener("click", () => command("api/resume", undefined, "Resume"));
    $("#btn-stop").addEventListener("click", () => command("api/stop", undefined, "E-stop"));
    $("#btn-checkpoint").addEventListener("click", () => command("api/checkpoint", undefined, "Checkpoint"));
    $("#btn-goto").addEventListener("click", () => {
      const p = $("#posture").value;
      commandGoto({ posture: p }, p);
    });
    $("#btn-cancel-goto").addEventListener("click", () => command("api/goto", { cancel: true }, "Cancel go-to"));
    $("#login-form").addEventListener("submit", (ev) => { ev.preventDefault(); finishLogin(true); });
    $("#login-cancel").addEventListener("click", () => finishLogin(false));
    $("#login").addEventListener("cancel", () => finishLogin(false));
    // Space toggles pause/resume, unless the user is typing or operating a control.
    // Space only ever toggles pause: on a focused button it must not press that button again
    // (the browser's default), which could repeat an E-stop, a go-to or a checkpoint.
    const typing = (t) => t && (["INPUT", "SELECT", "TEXTAREA"].includes(t.tagName) || t.closest("dialog"));
    document.addEventListener("keyup", (ev) => {
      if (ev.code === "Space" && !typing(ev.target)) ev.preventDefault();
    });
    document.addEventListener("keydown", (ev) => {
      if (ev.code !== "Space") return;
      const t = ev.target;
      if (typing(t)) return;
      ev.preventDefault();
      if (ev.repeat) return;
      if (!S.connected) { toast("offline: the daemon is not answering"); return; }
      const mode = S.status.mode;
      // Never leave an E-stop or a fault by a stray key press: that takes the Resume button.
      if (mode === "stopped" || mode === "fault") toast(`${mode}: use the Resume button to continue`);
      else if (mode === "paused") command("api/resume", undefined, "Resume");
      else command("api/pause", undefined, "Pause");
    });
    window.addEventListener("resize", redrawCharts);
    if (window.ResizeObserver) new ResizeObserver(redrawCharts).observe($(".layout"));
  }

  async function initialLoad() {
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
    new LineChart($("#chart-unvisited-s"), [{ key: "unvisited_states", color: "#5fb3f9", width: 2, label: "states" }], { yMin: 0 }),
    new LineChart($("#chart-unvisited-sa"), [{ key: "unvisited_sa", color: "#b48cff", width: 2, label: "state-actions" }], { yMin: 0 }),
    new LineChart($("#chart-pfail"), [{ key: "mean_p_fail", color: "#ff7a7a", width: 2, label: "mean p(fail)" }], { yMin: 0, yMax: 1, percent: true }),
    // Thin state-action first so the thick state line stays on top (thesis Fig 5.4's convention).
    new LineChart($("#chart-kl"), [
      { key: "reward_sa", color: "#f5b942", width: 1.1, label: "state-action" },
      { key: "reward_s", color: "#3ecf8e", width: 2.6, label: "state" },
    ], { yMin: 0, smooth: true }),
  ];
  wire();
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
})();
