// The grip-current chart: present and goal current over the last 10 s, the current cap as a
// dashed line and slips as markers, drawn on a canvas.

const CHART_WINDOW_MS = 10_000;

const chart = { canvas: null, samples: [], slips: [], cap: 0, pending: false, colors: null };

/** Draws the chart into `canvas`, following window size and light/dark mode. */
export function initChart(canvas) {
  chart.canvas = canvas;
  // Re-read chart colours when the OS switches between light and dark.
  matchMedia("(prefers-color-scheme: dark)").addEventListener?.("change", () => { chart.colors = null; scheduleChart(); });
  window.addEventListener("resize", scheduleChart);
}

/** Adds a telemetry sample and forgets what fell out of the window. */
export function pushSample(t) {
  const last = chart.samples.at(-1);
  if (last && t.t_ms < last.t) resetChart(); // server restarted
  chart.samples.push({ t: t.t_ms, p: t.present_current_ma, g: t.goal_current_ma });
  if (t.settings) chart.cap = t.settings.max_current_ma;
  const cutoff = t.t_ms - CHART_WINDOW_MS;
  while (chart.samples.length && chart.samples[0].t < cutoff) chart.samples.shift();
  while (chart.slips.length && chart.slips[0] < cutoff) chart.slips.shift();
  scheduleChart();
}

/** Marks a slip at this server time. */
export function markSlip(tMs) {
  chart.slips.push(tMs);
  scheduleChart();
}

function resetChart() {
  chart.samples.length = 0;
  chart.slips.length = 0;
}

/** Draws at most once per animation frame. Background tabs then cost nothing. */
function scheduleChart() {
  if (chart.pending) return;
  chart.pending = true;
  requestAnimationFrame(drawChart);
}

/** Reads colours from CSS custom properties so the chart follows light/dark mode. */
function chartColors() {
  if (!chart.colors) {
    const cs = getComputedStyle(document.documentElement);
    const v = (n) => cs.getPropertyValue(n).trim();
    chart.colors = { present: v("--chart-present"), goal: v("--chart-goal"), cap: v("--danger"),
      slip: v("--warn"), grid: v("--border"), text: v("--muted") };
  }
  return chart.colors;
}

function drawChart() {
  chart.pending = false;
  const canvas = chart.canvas;
  const w = canvas.clientWidth, h = canvas.clientHeight;
  if (!w || !h) return;
  const dpr = window.devicePixelRatio || 1;
  if (canvas.width !== Math.round(w * dpr) || canvas.height !== Math.round(h * dpr)) {
    canvas.width = Math.round(w * dpr);
    canvas.height = Math.round(h * dpr);
  }
  const ctx = canvas.getContext("2d");
  ctx.setTransform(dpr, 0, 0, dpr, 0, 0);
  ctx.clearRect(0, 0, w, h);
  const c = chartColors();
  const pts = chart.samples;
  const now = pts.length ? pts[pts.length - 1].t : 0;
  const t0 = now - CHART_WINDOW_MS;
  let top = chart.cap || 100;
  for (const s of pts) top = Math.max(top, s.p, s.g);
  top *= 1.1;
  const L = 44, R = 6, T = 8, B = 18;
  const x = (t) => L + ((t - t0) / CHART_WINDOW_MS) * (w - L - R);
  const y = (v) => h - B - (v / top) * (h - T - B);

  // Axes and labels.
  ctx.font = "11px system-ui, sans-serif";
  ctx.fillStyle = c.text;
  ctx.strokeStyle = c.grid;
  ctx.lineWidth = 1;
  ctx.textBaseline = "middle";
  ctx.textAlign = "right";
  for (const v of [0, chart.cap / 2, chart.cap].filter((v, i) => i === 0 || v > 0)) {
    ctx.beginPath(); ctx.moveTo(L, y(v) + 0.5); ctx.lineTo(w - R, y(v) + 0.5); ctx.stroke();
    ctx.fillText(String(Math.round(v)), L - 6, y(v));
  }
  ctx.textAlign = "center";
  ctx.textBaseline = "alphabetic";
  ctx.fillText("−10 s", L + 14, h - 4);
  ctx.fillText("−5 s", x(now - 5000), h - 4);
  ctx.textAlign = "right";
  ctx.fillText("now", w - R, h - 4);

  // Cap as a dashed line.
  if (chart.cap) {
    ctx.save();
    ctx.setLineDash([6, 4]);
    ctx.strokeStyle = c.cap;
    ctx.beginPath(); ctx.moveTo(L, y(chart.cap)); ctx.lineTo(w - R, y(chart.cap)); ctx.stroke();
    ctx.restore();
  }

  // Slip events as vertical markers with a small triangle at the top.
  ctx.strokeStyle = c.slip;
  ctx.fillStyle = c.slip;
  for (const ts of chart.slips) {
    if (ts < t0) continue;
    const sx = Math.round(x(ts)) + 0.5;
    ctx.beginPath(); ctx.moveTo(sx, T); ctx.lineTo(sx, h - B); ctx.stroke();
    ctx.beginPath(); ctx.moveTo(sx - 4, T); ctx.lineTo(sx + 4, T); ctx.lineTo(sx, T + 6); ctx.fill();
  }

  if (pts.length < 2) return;
  // Goal current is a step function: draw it stepped so that force steps read as steps.
  ctx.strokeStyle = c.goal;
  ctx.lineWidth = 1.5;
  ctx.beginPath();
  ctx.moveTo(x(pts[0].t), y(pts[0].g));
  for (let i = 1; i < pts.length; i++) {
    ctx.lineTo(x(pts[i].t), y(pts[i - 1].g));
    ctx.lineTo(x(pts[i].t), y(pts[i].g));
  }
  ctx.stroke();
  ctx.strokeStyle = c.present;
  ctx.lineWidth = 2;
  ctx.lineJoin = "round";
  ctx.beginPath();
  pts.forEach((s, i) => (i ? ctx.lineTo(x(s.t), y(s.p)) : ctx.moveTo(x(s.t), y(s.p))));
  ctx.stroke();
}
