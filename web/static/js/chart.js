// The grip-current chart: present and goal current over the last 10 s, the current cap as a
// dashed line and slips as markers. Drawn by uPlot (vendored in ../vendor/uplot, see
// web/vendor.sh) on its own canvas, sized to its container.

import uPlot from "../vendor/uplot/uPlot.esm.js";

const WINDOW_MS = 10_000;
const FONT = "11px system-ui, sans-serif";

const chart = {
  plot: null,
  el: null,
  // Samples, oldest first, as uPlot wants them: one array per series.
  t: [], present: [], goal: [],
  slips: [],          // server times of the slips in the window
  cap: 0,             // max_current_ma, from the telemetry's settings
  top: 110,           // the y scale's top
  pending: false,
  colors: null,
};

/** Reads colours from CSS custom properties so the chart follows light/dark mode. */
function colors() {
  if (!chart.colors) {
    const cs = getComputedStyle(document.documentElement);
    const v = (n) => cs.getPropertyValue(n).trim();
    chart.colors = { present: v("--chart-present"), goal: v("--chart-goal"), cap: v("--danger"),
      slip: v("--warn"), grid: v("--border"), text: v("--muted") };
  }
  return chart.colors;
}

/** Builds the chart in `el` (an empty block whose CSS gives its size). */
export function initChart(el) {
  chart.el = el;
  const opts = {
    width: el.clientWidth,
    height: el.clientHeight,
    padding: [8, 14, 0, 0], // room above for the slip markers, right for the "now" label
    legend: { show: false }, // the card has its own legend
    // A live chart has nothing to hover or zoom: every frame moves it.
    cursor: { show: false, drag: { x: false, y: false } },
    select: { show: false },
    scales: {
      // drawChart sets the window explicitly; this is for before the first sample.
      x: { time: false, range: (u, min, max) => (min == null ? [-WINDOW_MS, 0] : [min, max]) },
      y: { range: () => [0, chart.top] },
    },
    axes: [
      {
        font: FONT, size: 18, gap: 4, stroke: () => colors().text,
        ticks: { show: false }, grid: { show: false },
        splits: (u, i, min, max) => [min, (min + max) / 2, max],
        values: (u, splits) => splits.map((v) => {
          const ago = Math.round((u.scales.x.max - v) / 1000);
          return ago === 0 ? "now" : `−${ago} s`;
        }),
      },
      {
        font: FONT, size: 44, gap: 6, stroke: () => colors().text,
        ticks: { show: false }, grid: { stroke: () => colors().grid, width: 1 },
        splits: () => (chart.cap > 0 ? [0, chart.cap / 2, chart.cap] : [0]),
        values: (u, splits) => splits.map((v) => String(Math.round(v))),
      },
    ],
    series: [
      {},
      // Goal current is a step function: drawn stepped so that force steps read as steps.
      { label: "goal", stroke: () => colors().goal, width: 1.5, paths: uPlot.paths.stepped({ align: 1 }), points: { show: false } },
      { label: "present", stroke: () => colors().present, width: 2, points: { show: false } },
    ],
    // Under the series, as before: the cap and the slips.
    hooks: { drawAxes: [drawCapAndSlips] },
  };
  chart.plot = new uPlot(opts, data(), el);
  new ResizeObserver(() => {
    const width = el.clientWidth, height = el.clientHeight;
    if (width && height && (width !== chart.plot.width || height !== chart.plot.height)) chart.plot.setSize({ width, height });
  }).observe(el);
  // Re-read chart colours when the OS switches between light and dark.
  matchMedia("(prefers-color-scheme: dark)").addEventListener?.("change", () => { chart.colors = null; chart.plot.redraw(false, false); });
  scheduleChart();
}

function data() {
  return [chart.t, chart.goal, chart.present];
}

/** Adds a telemetry sample and forgets what fell out of the window. */
export function pushSample(t) {
  const n = chart.t.length;
  if (n && t.t_ms < chart.t[n - 1]) resetChart(); // server restarted
  chart.t.push(t.t_ms);
  chart.present.push(t.present_current_ma);
  chart.goal.push(t.goal_current_ma);
  if (t.settings) chart.cap = t.settings.max_current_ma;
  const cutoff = t.t_ms - WINDOW_MS;
  let old = 0;
  while (old < chart.t.length && chart.t[old] < cutoff) old++;
  if (old) for (const a of data()) a.splice(0, old);
  while (chart.slips.length && chart.slips[0] < cutoff) chart.slips.shift();
  scheduleChart();
}

/** Marks a slip at this server time. */
export function markSlip(tMs) {
  chart.slips.push(tMs);
  scheduleChart();
}

function resetChart() {
  for (const a of data()) a.length = 0;
  chart.slips.length = 0;
}

/** Draws at most once per animation frame. Background tabs then cost nothing. */
function scheduleChart() {
  if (chart.pending || !chart.plot) return;
  chart.pending = true;
  requestAnimationFrame(drawChart);
}

function drawChart() {
  chart.pending = false;
  let top = chart.cap || 100;
  for (let i = 0; i < chart.t.length; i++) top = Math.max(top, chart.present[i], chart.goal[i]);
  chart.top = top * 1.1;
  const now = chart.t.at(-1) ?? 0;
  chart.plot.batch(() => {
    chart.plot.setData(data(), false);
    chart.plot.setScale("x", { min: now - WINDOW_MS, max: now });
  });
}

/** The cap as a dashed line, and each slip as a vertical marker with a small triangle at the top. */
function drawCapAndSlips(u) {
  const c = colors();
  const ctx = u.ctx;
  const r = uPlot.pxRatio;
  const { left, top, width, height } = u.bbox;
  ctx.save();
  ctx.beginPath();
  ctx.rect(left, top, width, height);
  ctx.clip();
  ctx.lineWidth = r;
  if (chart.cap) {
    const y = Math.round(u.valToPos(chart.cap, "y", true));
    ctx.setLineDash([6 * r, 4 * r]);
    ctx.strokeStyle = c.cap;
    ctx.beginPath(); ctx.moveTo(left, y); ctx.lineTo(left + width, y); ctx.stroke();
    ctx.setLineDash([]);
  }
  ctx.strokeStyle = c.slip;
  ctx.fillStyle = c.slip;
  for (const ts of chart.slips) {
    const x = Math.round(u.valToPos(ts, "x", true)) + 0.5;
    ctx.beginPath(); ctx.moveTo(x, top); ctx.lineTo(x, top + height); ctx.stroke();
    ctx.beginPath(); ctx.moveTo(x - 4 * r, top); ctx.lineTo(x + 4 * r, top); ctx.lineTo(x, top + 6 * r); ctx.fill();
  }
  ctx.restore();
}
