/* The learning-progress charts (thesis 3.2.4, Figs 5.4 and 5.5). */
import { redrawCharts } from "./app.js";
import { fitCanvas } from "./maps.js";
import { S, fmt, isNum } from "./state.js";

// ------------------------------------------------------------------ charts
// Round tick values over [lo, hi]. With cover, the ticks reach past both ends (a value axis
// must show its largest value under a tick); without, they stay inside (the iteration axis).
export function niceTicks(lo, hi, n, cover = false, integer = false) {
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
export function tickLabel(ctx, text, x, y, left, right) {
  const w = ctx.measureText(text).width;
  ctx.textAlign = "left";
  ctx.fillText(text, Math.max(left, Math.min(right - w, x - w / 2)), y);
}

// A line chart over iterations, drawn by uPlot (web/vendor/uplot, loaded before the modules).
// uPlot thins a long series to what the pixels can show, gives the legend with live values,
// drag-to-zoom and double-click-to-reset; this class adds the wheel (zoom around the cursor,
// shift or a sideways wheel pans), a log scale, the event markers, overlays of another run or of an
// experiment's setting (mean and band over its seeds), and
// PNG/CSV downloads. Noisy series (KL rewards) are drawn twice: raw, faint (the spikes: the
// band between the minima and maxima a pixel column holds) and as a running mean over ~1% of
// the run.
const uPlot = window.uPlot;
const AXIS = { stroke: "#8791a5", font: "11px system-ui, sans-serif", labelFont: "11px system-ui, sans-serif",
  grid: { stroke: "#2a3040", width: 1 }, ticks: { stroke: "#2a3040", width: 1 } };
const MARK_COLORS = { start: "#5fb3f9", resume: "#3ecf8e", stop: "#ff5d5d", fault: "#ff5d5d", recover: "#f5b942",
  diverged: "#f5b942", rest: "#7fa8ff", goto: "#ff4fd8", speed: "#b0b7c6" };
export const markColor = (kind) => MARK_COLORS[kind] || "#b0b7c6";
function decadesIn(min, max) {
  // A scale that is not (yet) positive and finite has no decades; never loop on it.
  if (!(min > 0 && max > 0 && Number.isFinite(min) && Number.isFinite(max))) return [];
  const out = [];
  const k1 = Math.floor(Math.log10(max) + 1e-9);
  for (let k = Math.max(Math.ceil(Math.log10(min) - 1e-9), k1 - 40); k <= k1; k++) out.push(Math.pow(10, k));
  return out;
}
const decade = (v) => (v >= 0.01 && v <= 1000 ? String(Number(v.toPrecision(1))) : v.toExponential(0).replace("e+", "e"));

export class LineChart {
  constructor(host, series, opts = {}) {
    this.host = host;
    this.series = series; // [{key, color, width, label}]
    this.opts = opts; // {yMin, yMax, percent, smooth, log, title, yLabel}
    this.log = !!opts.log;
    this.zoom = null; // [min, max] of the iteration axis while the user zooms, else null
    this.u = null;
    this.layout = "";
    host.addEventListener("wheel", (ev) => this.onWheel(ev), { passive: false });
  }

  // uPlot's data: [iterations, ...one array per drawn series]; overlays are joined in.
  columns(rows) {
    const x = rows.map((m) => m.iteration);
    const cols = [x];
    const names = [];
    const pos = (v) => (isNum(v) && (!this.log || v > 0) ? v : null);
    for (const s of this.series) {
      const raw = rows.map((m) => pos(m[s.key]));
      if (this.opts.smooth) {
        const w = Math.max(1, Math.round(rows.length / 100));
        cols.push(raw, runningMean(rows, s.key, w).map(pos));
        names.push({ ...s, raw: true }, { ...s, mean: w });
      } else {
        cols.push(raw);
        names.push(s);
      }
    }
    // Overlays: an archived run (S.overlay, dashed) and an experiment's setting (S.compare:
    // its mean over seeds, dotted, and the band between the smallest and the largest seed).
    const tables = [cols];
    const ov = S.overlay;
    if (ov && Array.isArray(ov.rows) && ov.rows.length) {
      tables.push([ov.rows.map((m) => m.iteration), ...this.series.map((s) => ov.rows.map((m) => pos(m[s.key])))]);
      for (const s of this.series) names.push({ ...s, overlay: ov.name });
    }
    // The experiment is drawn up to a little past the live run's iteration, so that the two
    // share the axis (a 2,000-iteration experiment would squash a young run into its corner).
    const cmp = S.compare;
    const keys = this.series.filter((s) => cmp && cmp.rows.length && isNum(cmp.rows[0][s.key]));
    if (keys.length) {
      const upto = x.length ? x[x.length - 1] * 1.1 + 5 : Infinity;
      const crow = cmp.rows.filter((m) => m.iteration <= upto);
      const t = [crow.map((m) => m.iteration)];
      for (const s of keys) {
        for (const part of ["", "_lo", "_hi"]) t.push(crow.map((m) => pos(m[s.key + part])));
        names.push({ ...s, compare: cmp.label, part: "mean" }, { ...s, compare: cmp.label, part: "lo" },
          { ...s, compare: cmp.label, part: "hi" });
      }
      tables.push(t);
    }
    return { data: tables.length > 1 ? uPlot.join(tables) : cols, names };
  }

  // uPlot's bands (fill between the largest and the smallest seed) for the compare series.
  bandsOpts(names) {
    const bands = [];
    names.forEach((n, i) => {
      if (n.compare && n.part === "hi") bands.push({ series: [i + 1, i], fill: "rgba(120, 220, 200, 0.13)" });
    });
    return bands;
  }

  seriesOpts(names) {
    return names.map((n) => {
      if (n.overlay) return { label: `${n.label} · run ${n.overlay}`, stroke: "#c9ced8", width: 1.2, dash: [5, 4], spanGaps: true, points: { show: false } };
      if (n.compare) {
        const fmtv = (u, v) => (v == null ? "—" : this.opts.percent ? `${(100 * v).toFixed(1)}%` : fmt(v, 3));
        if (n.part === "mean") return { label: `${n.label} · ${n.compare}, mean (band: smallest to largest seed)`, stroke: "#78dcc8", width: 1.6, dash: [2, 3], spanGaps: true, points: { show: false }, value: fmtv };
        return { label: `${n.compare}, ${n.part === "lo" ? "smallest" : "largest"} seed`, stroke: "rgba(120, 220, 200, 0.35)", width: 0.8, spanGaps: true, points: { show: false }, value: fmtv };
      }
      if (n.raw) return { label: `${n.label}, raw (band)`, stroke: n.color + "66", width: 1, points: { show: false } };
      const label = n.mean ? `${n.label}, mean of ${n.mean}` : n.label;
      return { label, stroke: n.color, width: n.width || 1.5, points: { show: false },
        value: (u, v) => (v == null ? "—" : this.opts.percent ? `${(100 * v).toFixed(1)}%` : fmt(v, 4)) };
    });
  }

  build(names, width) {
    if (this.u) this.u.destroy();
    const o = this.opts;
    const yRange = (u, lo, hi) => {
      if (this.log) return uPlot.rangeLog(Math.max(lo ?? 1e-6, 1e-12), Math.max(hi ?? 1, 1e-11), 10, true);
      lo = Math.min(isNum(lo) ? lo : 0, isNum(o.yMin) ? o.yMin : Infinity);
      hi = Math.max(isNum(hi) ? hi : 1, isNum(o.yMax) ? o.yMax : -Infinity);
      if (!(hi > lo)) hi = lo + 1;
      const pad = o.yMax === hi ? 0 : (hi - lo) * 0.08; // headroom over the largest value
      const [a, b] = [lo, hi + pad];
      const t = niceTicks(a, b, 4, true);
      return [Math.min(a, t[0]), Math.max(b, t[t.length - 1])];
    };
    const opts = {
      width, height: 170,
      legend: { show: true, live: true },
      cursor: { drag: { x: true, y: false, setScale: true }, sync: { key: "curiosom-it", setSeries: false } },
      scales: { x: { time: false }, y: { distr: this.log ? 3 : 1, log: 10, range: yRange } },
      axes: [
        { ...AXIS, label: "iteration", labelSize: 14, size: 30,
          values: (u, vals) => vals.map((v) => (Number.isInteger(v) ? fmt(v) : "")) },
        { ...AXIS, label: o.yLabel || "", labelSize: 14, size: 50,
          // On the log scale only the decades get a grid line and a label.
          splits: this.log ? (u, i, min, max) => decadesIn(min, max) : undefined,
          values: (u, vals) => vals.map((v) => (v == null ? "" : this.log ? decade(v)
            : o.percent ? `${Math.round(v * 100)}%` : fmt(v, 3))) },
      ],
      series: [{ label: "iteration", value: (u, v) => (v == null ? "—" : String(v)) }, ...this.seriesOpts(names)],
      bands: this.bandsOpts(names),
      hooks: {
        draw: [(u) => this.drawMarks(u)],
        setScale: [(u, key) => { if (key === "x") this.noteZoom(u); }],
      },
    };
    this.u = new uPlot(opts, [[]], this.host);
    // The band's two edges stay out of the legend (the mean's entry names the band).
    const rows = this.u.root.querySelectorAll(".u-legend .u-series");
    names.forEach((n, i) => { if (n.compare && n.part !== "mean" && rows[i + 1]) rows[i + 1].style.display = "none"; });
    this.u.root.querySelector(".u-over").addEventListener("dblclick", () => { this.zoom = null; redrawCharts(); });
  }

  noteZoom(u) {
    if (this.settingScale) return;
    const x = u.data[0];
    if (!x || !x.length) return;
    const { min, max } = u.scales.x;
    this.zoom = min > x[0] + 1e-9 || max < x[x.length - 1] - 1e-9 ? [min, max] : null;
  }

  // Wheel: zoom the iteration axis around the cursor; shift+wheel or a sideways wheel pans.
  onWheel(ev) {
    const u = this.u;
    const x = u && u.data[0];
    if (!x || x.length < 2) return;
    ev.preventDefault();
    const lo0 = x[0], hi0 = x[x.length - 1];
    let [lo, hi] = this.zoom || [lo0, hi0];
    const span = hi - lo;
    if (ev.shiftKey || Math.abs(ev.deltaX) > Math.abs(ev.deltaY)) {
      const d = (span * (ev.deltaX || ev.deltaY)) / 800;
      lo += d; hi += d;
    } else {
      const r = u.over.getBoundingClientRect();
      const at = u.posToVal(ev.clientX - r.left, "x");
      const f = Math.exp(ev.deltaY / 400);
      lo = at - (at - lo) * f; hi = at + (hi - at) * f;
    }
    if (hi - lo < 5) return;
    if (lo <= lo0 && hi >= hi0) this.zoom = null;
    else {
      const w = Math.min(hi - lo, hi0 - lo0);
      if (lo < lo0) { lo = lo0; hi = lo0 + w; }
      if (hi > hi0) { hi = hi0; lo = hi0 - w; }
      this.zoom = [lo, hi];
    }
    this.applyZoom();
  }

  applyZoom() {
    const u = this.u;
    const x = u && u.data[0];
    if (!x || !x.length) return;
    this.settingScale = true;
    u.setScale("x", this.zoom ? { min: this.zoom[0], max: this.zoom[1] } : { min: x[0], max: Math.max(x[x.length - 1], x[0] + 1) });
    this.settingScale = false;
  }

  // Restarts, faults, rests, E-stops and go-tos from the event log, on the iteration axis.
  drawMarks(u) {
    const marks = S.marks || [];
    if (!marks.length) return;
    const { ctx } = u;
    const { left, top, width, height } = u.bbox;
    ctx.save();
    for (const m of marks) {
      if (!isNum(m.iteration)) continue;
      const px = u.valToPos(m.iteration, "x", true);
      if (px < left || px > left + width) continue;
      ctx.strokeStyle = markColor(m.kind);
      ctx.globalAlpha = 0.75;
      ctx.lineWidth = Math.max(1, devicePixelRatio);
      ctx.setLineDash([3 * devicePixelRatio, 3 * devicePixelRatio]);
      ctx.beginPath(); ctx.moveTo(px, top); ctx.lineTo(px, top + height); ctx.stroke();
    }
    ctx.restore();
  }

  toggleLog() {
    this.log = !this.log;
    this.layout = ""; // the y scale's kind changes: build anew
    redrawCharts();
  }

  draw(data) {
    const rows = data.filter((m) => isNum(m.iteration));
    // Exposed for tests and for anyone debugging a gap in a chart.
    this.host.dataset.points = String(rows.length);
    this.host.dataset.first = rows.length ? String(rows[0].iteration) : "";
    this.host.dataset.last = rows.length ? String(rows[rows.length - 1].iteration) : "";
    this.host.dataset.scale = this.log ? "log" : "linear";
    const width = Math.max(120, Math.floor(this.host.clientWidth));
    const { data: cols, names } = this.columns(rows);
    const layout = `${this.log}|${names.map((n) => n.label + (n.raw ? "r" : n.mean ? "m" + n.mean : n.overlay || (n.compare ? n.compare + n.part : ""))).join(",")}`;
    if (layout !== this.layout || !this.u) {
      this.build(names, width);
      this.layout = layout;
    } else if (Math.abs(this.u.width - width) > 1) this.u.setSize({ width, height: 170 });
    this.settingScale = true;
    this.u.setData(cols, !this.zoom);
    this.settingScale = false;
    if (this.zoom) this.applyZoom();
  }

  // The chart as a PNG (its canvas with a title band) and its data as CSV.
  png(title) {
    const src = this.u.ctx.canvas;
    const c = document.createElement("canvas");
    const pad = Math.round(22 * devicePixelRatio);
    c.width = src.width; c.height = src.height + pad;
    const g = c.getContext("2d");
    g.fillStyle = "#1e2330"; g.fillRect(0, 0, c.width, c.height);
    g.fillStyle = "#dde3ee"; g.font = `${Math.round(12 * devicePixelRatio)}px system-ui, sans-serif`;
    g.textBaseline = "middle"; g.fillText(title, 8 * devicePixelRatio, pad / 2);
    g.drawImage(src, 0, pad);
    return c;
  }
  csv() {
    const u = this.u;
    const head = u.series.map((s) => JSON.stringify(s.label));
    const lines = [head.join(",")];
    for (let i = 0; i < u.data[0].length; i++) lines.push(u.data.map((col) => (col[i] == null ? "" : col[i])).join(","));
    return lines.join("\n") + "\n";
  }
}
// Mean of the last w values at every row, from prefix sums (O(rows), any w).
export function runningMean(rows, key, w) {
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

// Histogram of p_fail over the states (thesis Fig 5.5): bars now, outlines for earlier points.
export const HIST_BINS = 10;
export function pfailHistogram(pf) {
  const hist = new Array(HIST_BINS).fill(0);
  for (const v of pf || []) if (isNum(v)) hist[Math.min(HIST_BINS - 1, Math.max(0, Math.floor(v * HIST_BINS)))]++;
  return hist;
}
export function drawHistogram(canvas) {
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
