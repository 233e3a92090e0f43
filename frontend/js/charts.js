// Trends and plots on uPlot (vendored). Two kinds:
//  * LiveTrend — a rolling window of stream frames (default 2 min, up to 10 min at 25–50 Hz), redrawn
//    at most once per animation frame however fast frames come;
//  * StaticPlot — a recorded window (run telemetry, Bode plots), zoomable, linkable to its siblings.
// ISA-101: dark lines on a light-grey field, the set point black and dashed, bands as faint fills;
// colour is never the only cue (every series has a legend label and its own dash pattern).

import uPlot from "../vendor/uplot/uPlot.esm.js";

/** Counters the performance test reads (window.r2rHmi.stats). */
export const stats = { chartDraws: 0, liveDraws: 0, framesIn: 0, byTitle: {}, liveDrawMs: 0, liveDrawMaxMs: 0 };

export const INK = {
  meas: "#1f3a5f",
  est: "#6b6b6b",
  ref: "#111111",
  band: "rgba(31, 58, 95, 0.13)",
  bandLine: "rgba(31, 58, 95, 0.45)",
  envelope: "rgba(31, 58, 95, 0.25)",
  u: "#1f3a5f",
  r: "#5b4a1f",
  trip: "#c00000",
};

const AXIS = { stroke: "#333", grid: { stroke: "#c4c4c4", width: 1 }, ticks: { stroke: "#aaa", width: 1 } };

/** Tick labels with as many decimals as the tick spacing needs (uPlot's default drops them for small values). */
export function tickValues(u, splits) {
  const step = splits.length > 1 ? Math.abs(splits[1] - splits[0]) : 1;
  let digits = 0; // the fewest decimals that write the tick spacing exactly (0.25 → 2, 2 → 0, 0.001 → 3)
  while (digits < 6 && Math.abs(Math.round(step * 10 ** digits) - step * 10 ** digits) > 1e-6) digits += 1;
  return splits.map((v) => (v === null ? "" : v.toFixed(digits)));
}
const Y_AXIS = { ...AXIS, values: tickValues };
const pad2 = (n) => String(n).padStart(2, "0");
/** Clock-time tick labels (HH:MM:SS, local time) for the live trends. */
function clockValues(u, splits) {
  return splits.map((t) => {
    const d = new Date(t * 1000);
    return `${pad2(d.getHours())}:${pad2(d.getMinutes())}:${pad2(d.getSeconds())}`;
  });
}

function sizeOf(el, height) {
  const w = Math.max(240, Math.floor(el.clientWidth || el.getBoundingClientRect().width || 600));
  return { width: w, height };
}

function countDraw(u) {
  stats.chartDraws += 1;
  if (u._live && u._trend && u._trend.drawStart !== null) {
    // from setData to the end of uPlot's (microtask-deferred) draw
    const ms = performance.now() - u._trend.drawStart;
    u._trend.drawStart = null;
    stats.liveDraws += 1;
    stats.liveDrawMs += ms;
    if (ms > stats.liveDrawMaxMs) stats.liveDrawMaxMs = ms;
  }
  if (u._title) stats.byTitle[u._title] = (stats.byTitle[u._title] || 0) + 1;
}

/** Draws vertical markers (e.g. the trip) at x positions, on top of the series. */
function markerPlugin(getMarkers) {
  return {
    hooks: {
      draw: [
        (u) => {
          const ctx = u.ctx;
          for (const m of getMarkers()) {
            const x = u.valToPos(m.x, "x", true);
            if (!Number.isFinite(x) || x < u.bbox.left || x > u.bbox.left + u.bbox.width) continue;
            ctx.save();
            ctx.strokeStyle = m.color || INK.trip;
            ctx.lineWidth = 2 * devicePixelRatio;
            ctx.setLineDash([6 * devicePixelRatio, 4 * devicePixelRatio]);
            ctx.beginPath();
            ctx.moveTo(x, u.bbox.top);
            ctx.lineTo(x, u.bbox.top + u.bbox.height);
            ctx.stroke();
            ctx.restore();
          }
        },
      ],
    },
  };
}

/**
 * A live trend of stream frames.
 *   series: [{label, stroke, dash, width, fill, value: (frame) => number|null}]
 *   bands:  [[upperIndex, lowerIndex, fill]] — 1-based series indices, as uPlot counts them
 */
export class LiveTrend {
  constructor(el, { title, yLabel, series, bands = [], windowS = 120, height = 240, maxWindowS = 600, history = [] }) {
    this.el = el;
    this.series = series;
    this.windowS = windowS;
    this.maxWindowS = maxWindowS;
    this.data = [[], ...series.map(() => [])];
    this.dirty = false;
    this.raf = 0;
    this.offset = null; // wall-clock − worker time [s], so the x axis reads as clock time
    this.lastT = null;
    const opts = {
      title,
      ...sizeOf(el, height),
      pxAlign: false,
      cursor: { drag: { x: false, y: false } },
      // Series marked `scale: "aux"` (bands, envelopes) are drawn on the value axis of the main
      // series but do not stretch it: a monitor band that opens wide after a trip stays off-scale.
      scales: { x: { time: true, range: (u, min, max) => [max - this.windowS, max] }, y: {},
        aux: { range: (u) => [u.scales.y.min, u.scales.y.max] } },
      axes: [{ ...AXIS, values: clockValues }, { ...Y_AXIS, label: yLabel, size: 60 }],
      legend: { live: false }, // static legend: no DOM writes per redraw (the numbers are in "Live values")
      series: [
        { label: "time" },
        ...series.map((s) => ({ label: s.label, stroke: s.stroke, width: s.width ?? 1.5, dash: s.dash, fill: s.fill, scale: s.scale || "y", paths: s.paths,
          points: { show: false }, spanGaps: false, value: (u, v) => (v === null || v === undefined ? "—" : v.toFixed(s.digits ?? 3)) })),
      ],
      bands: bands.map(([a, b, fill]) => ({ series: [a, b], fill })),
      hooks: { draw: [countDraw] },
    };
    for (const frame of history) this.add(frame, frame.wall);
    this.trim();
    this.plot = new uPlot(opts, this.data, el);
    this.plot._live = true;
    this.plot._title = title;
    this.plot._trend = this;
    this.drawStart = null;
    this.resizer = new ResizeObserver(() => this.plot.setSize(sizeOf(el, height)));
    this.resizer.observe(el);
  }

  setWindow(seconds) {
    this.windowS = Math.min(this.maxWindowS, seconds);
    this.trim();
    this.schedule();
  }

  /** Add one frame (frames without data, n = 0, are skipped) and redraw at the next animation frame. */
  push(frame) {
    if (this.add(frame, Date.now() / 1000)) {
      this.trim();
      this.schedule();
    }
  }

  add(frame, now) {
    if (!frame.n || !frame.t_s) return false;
    const t = frame.t_s[1];
    if (this.offset === null || this.lastT === null || t < this.lastT) this.offset = now - t; // new worker: re-anchor
    this.lastT = t;
    this.data[0].push(t + this.offset);
    for (let i = 0; i < this.series.length; i += 1) {
      const v = this.series[i].value(frame);
      this.data[i + 1].push(v === undefined || !Number.isFinite(v) ? null : v);
    }
    stats.framesIn += 1;
    return true;
  }

  trim() {
    const x = this.data[0];
    if (!x.length) return;
    const cut = x[x.length - 1] - this.windowS;
    let n = 0;
    while (n < x.length && x[n] < cut) n += 1;
    if (n > 64 || (n > 0 && x.length > 4)) for (const col of this.data) col.splice(0, n);
  }

  schedule() {
    if (this.raf) return;
    this.raf = requestAnimationFrame(() => {
      this.raf = 0;
      this.drawStart = performance.now();
      this.plot.setData(this.data);
    });
  }

  /** The value of series `i` (0-based, as given) at the newest point. */
  last(i) {
    const col = this.data[i + 1];
    return col.length ? col[col.length - 1] : null;
  }

  destroy() {
    cancelAnimationFrame(this.raf);
    this.resizer.disconnect();
    this.plot.destroy();
  }
}

/**
 * A plot of recorded columns: data = [x[], y1[], ...]; series as uPlot wants them.
 * `sync` links the cursor and the x zoom of every plot built with the same key.
 */
export class StaticPlot {
  constructor(el, { title, xLabel = "run time [s]", yLabel, series, data, height = 200, sync = null,
    markers = () => [], xTime = false, xLog = false, yRange = null, points = false }) {
    this.el = el;
    this.sync = sync;
    const opts = {
      title,
      ...sizeOf(el, height),
      cursor: sync ? { sync: { key: sync, setSeries: false, scales: ["x", null] }, drag: { x: true, y: false } } : { drag: { x: true, y: false } },
      scales: { x: { time: xTime, distr: xLog ? 3 : 1 }, y: yRange ? { range: yRange } : {} },
      axes: [{ ...AXIS, label: xLabel }, { ...Y_AXIS, label: yLabel, size: 60 }],
      series: [{ label: xLabel }, ...series.map((s) => ({ points: { show: points || s.points === true, size: 4, fill: s.stroke }, width: 1.4, ...s }))],
      bands: [],
      plugins: [markerPlugin(markers)],
      hooks: {
        draw: [countDraw],
        setScale: [(u, key) => { if (key === "x" && sync) StaticPlot.follow(u, sync); }],
      },
    };
    this.plot = new uPlot(opts, data, el);
    this.plot._syncKey = sync;
    StaticPlot.members(sync).add(this.plot);
    this.resizer = new ResizeObserver(() => this.plot.setSize(sizeOf(el, height)));
    this.resizer.observe(el);
  }

  static groups = new Map();

  static members(key) {
    if (!StaticPlot.groups.has(key)) StaticPlot.groups.set(key, new Set());
    return StaticPlot.groups.get(key);
  }

  /** Zoom every plot of the group to `u`'s x range (linked panels). */
  static follow(u, key) {
    if (StaticPlot.following) return;
    StaticPlot.following = true;
    const { min, max } = u.scales.x;
    for (const other of StaticPlot.members(key)) if (other !== u) other.setScale("x", { min, max });
    StaticPlot.following = false;
  }

  /** Reset the zoom of the whole group to the data. */
  static resetZoom(key) {
    for (const p of StaticPlot.members(key)) {
      const x = p.data[0];
      if (x.length) p.setScale("x", { min: x[0], max: x[x.length - 1] });
    }
  }

  destroy() {
    StaticPlot.members(this.sync).delete(this.plot);
    this.resizer.disconnect();
    this.plot.destroy();
  }
}
