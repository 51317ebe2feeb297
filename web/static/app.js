// sixthfinger dashboard: a plain ES module with no build step and no dependencies.
//
// The page runs on a clinic PC, and colleagues on slow links also watch it, so
// every network path has to fail gently: REST errors show up as dismissable
// notices, the WebSocket reconnects by itself, and while the socket is down
// we poll /state so the buttons still reflect what the finger is doing.
// There are deliberately NO keyboard shortcuts. A stray key must never move
// the finger.

const API = "/api/v1";
const CHART_WINDOW_MS = 10_000;
const MAX_EVENTS = 50;
const STALE_AFTER_MS = 1000;      // "stale" overlay when no frame came for this long
const SILENT_SOCKET_MS = 3000;    // telemetry comes ~25/s; silence means a dead link
const BACKOFF_MIN_MS = 500;
const BACKOFF_MAX_MS = 5000;
const REQUEST_TIMEOUT_MS = 8000;
const STATES = new Set(["idle", "closing", "touching", "holding", "regrip", "releasing", "fault"]);
const EVENT_KINDS = new Set(["state", "touch", "slip", "force_step", "fault", "grasp_saved", "info", "alarm"]);
const SETTINGS_FIELDS = ["approach_current_ma", "initial_current_ma", "force_step_ma",
  "max_current_ma", "refractory_ms", "touch_threshold", "slip_threshold"];

// Automated browser tests read this.
window.sixthfinger = { framesReceived: 0, telemetryReceived: 0, lastState: null };

const $ = (id) => document.getElementById(id);

const ui = {
  telemetry: null,
  telemetryAt: 0,                 // performance.now() of the last telemetry, from socket or poll
  prevState: null,
  serverOffsetMs: null,           // Date.now() - server t_ms, to show event clock times
  lastGrasp: { id: null, objectId: null, peak: 0, slips: 0 },
  pendingTrialGraspId: null,
  loggedGrasps: new Set(),        // so a late "grasp_saved" does not re-offer a logged grasp
  startPending: false,
  settings: null,                 // the values currently loaded into the settings form
  settingsDirty: false,
  settingsSaving: false,
  eventKeys: new Set(),
};

// ---------------------------------------------------------------- utilities

/** Sets textContent only when it changes: telemetry arrives at 25 Hz, and this skips needless layout work. */
function setText(el, text) {
  if (el && el.textContent !== text) el.textContent = text;
}

function toIdOrNull(value) {
  return value === "" || value == null ? null : Number(value);
}

const clock = new Intl.DateTimeFormat(undefined,
  { hour: "2-digit", minute: "2-digit", second: "2-digit", fractionalSecondDigits: 1, hourCycle: "h23" });
const dateTime = new Intl.DateTimeFormat(undefined,
  { month: "short", day: "numeric", hour: "2-digit", minute: "2-digit", hourCycle: "h23" });
const timeOnly = new Intl.DateTimeFormat(undefined, { hour: "2-digit", minute: "2-digit", hourCycle: "h23" });

/** Server event times are ms since server start. Once telemetry shows the offset we can convert them to clock time. */
function formatServerTime(tMs) {
  if (ui.serverOffsetMs == null) return `${(tMs / 1000).toFixed(1)} s`;
  return clock.format(new Date(ui.serverOffsetMs + tMs));
}

function formatWallTime(ms) {
  const d = new Date(ms);
  return d.toDateString() === new Date().toDateString() ? timeOnly.format(d) : dateTime.format(d);
}

// ------------------------------------------------------- notices & feedback

/**
 * Shows a message that stays until someone dismisses it. Repeats of the same message are counted rather than stacked.
 * Notices tagged "network" clear themselves once the link is back, since they no longer apply.
 */
function showNotice(message, kind = "error", tag = "") {
  const box = $("notices");
  for (const n of box.children) {
    if (n.dataset.message === message) {
      n.dataset.count = String(Number(n.dataset.count) + 1);
      setText(n.querySelector(".notice-count"), `×${n.dataset.count}`);
      box.prepend(n);
      return;
    }
  }
  const n = document.createElement("div");
  n.className = `notice notice-${kind}`;
  n.setAttribute("role", kind === "error" ? "alert" : "status");
  n.dataset.message = message;
  n.dataset.count = "1";
  n.dataset.tag = tag;
  const text = document.createElement("span");
  text.className = "notice-text";
  text.textContent = message;
  const count = document.createElement("span");
  count.className = "notice-count";
  const close = document.createElement("button");
  close.type = "button";
  close.className = "notice-close";
  close.textContent = "Dismiss";
  close.addEventListener("click", () => n.remove());
  n.append(text, count, close);
  box.prepend(n);
  while (box.children.length > 5) box.lastElementChild.remove();
}

/** Speaks a short status line through the polite live region for screen-reader users. */
function announce(text) {
  const el = $("announce");
  el.textContent = "";
  requestAnimationFrame(() => { el.textContent = text; });
}

/** Shows a short confirmation next to a control, then fades it out. */
function flash(el, text, ok = true) {
  clearTimeout(el._flashTimer);
  el.textContent = text;
  el.classList.toggle("confirm-bad", !ok);
  el.classList.add("show");
  el._flashTimer = setTimeout(() => el.classList.remove("show"), 3500);
}

// ---------------------------------------------------------------- REST API

class ApiError extends Error {
  constructor(code, message, field, status) {
    super(message);
    this.code = code;
    this.field = field;
    this.status = status;
  }
}

/** fetch wrapper. It always resolves to parsed JSON or throws an ApiError whose message can be shown to the user. */
async function api(method, path, body) {
  const ctrl = new AbortController();
  const timer = setTimeout(() => ctrl.abort(), REQUEST_TIMEOUT_MS);
  const opts = { method, headers: { Accept: "application/json" }, signal: ctrl.signal };
  if (body !== undefined) {
    opts.headers["Content-Type"] = "application/json";
    opts.body = JSON.stringify(body);
  }
  let res;
  try {
    res = await fetch(API + path, opts);
  } catch (e) {
    throw new ApiError("network", e.name === "AbortError"
      ? "The server did not answer in time. Check the connection and try again."
      : "Cannot reach the sixthfinger server. Check that it is running and that this computer is on its network.", null, 0);
  } finally {
    clearTimeout(timer);
  }
  const text = await res.text().catch(() => "");
  let data = null;
  try { data = text ? JSON.parse(text) : null; } catch { data = null; }
  if (!res.ok) {
    const err = data && data.error;
    throw new ApiError(err?.code ?? `http_${res.status}`,
      err?.message ?? `The server answered ${res.status} ${res.statusText}. Try again, or restart the server if it persists.`,
      err?.field ?? null, res.status);
  }
  return data;
}

/** Shows an API error as a notice, and also beside the field it names if that field is in `form`. */
function reportError(err, form) {
  if (form && err.field) markInvalid(form, err.field, err.message);
  showNotice(err.message || String(err), "error", err.code === "network" ? "network" : "");
}

function markInvalid(form, field, message) {
  const ctl = form.elements.namedItem(field);
  const target = ctl instanceof RadioNodeList ? ctl[0]?.closest("fieldset") : ctl;
  if (target) {
    // Focus only the first bad field, so several client-side errors don't fight over focus.
    const first = !form.querySelector(".invalid");
    target.classList.add("invalid");
    if (!(ctl instanceof RadioNodeList)) {
      target.setAttribute("aria-invalid", "true");
      if (first) target.focus();
    }
  }
  for (const span of form.querySelectorAll("[data-error-for]")) {
    if (span.dataset.errorFor === field) span.textContent = message;
  }
}

function clearInvalid(form, field = null) {
  for (const el of form.querySelectorAll(".invalid")) {
    if (field && el.name !== field && !el.querySelector?.(`[name="${field}"]`)) continue;
    el.classList.remove("invalid");
    el.removeAttribute("aria-invalid");
  }
  for (const span of form.querySelectorAll("[data-error-for]")) {
    if (!field || span.dataset.errorFor === field) span.textContent = "";
  }
}

// ------------------------------------------------------------- telemetry UI

function onTelemetry(t) {
  window.sixthfinger.telemetryReceived++;
  if (ui.telemetry && t.t_ms < ui.telemetry.t_ms) resetChart(); // server restarted
  ui.telemetry = t;
  ui.telemetryAt = performance.now();
  ui.serverOffsetMs = Date.now() - t.t_ms;
  trackGrasp(t);
  renderState(t);
  renderCurrent(t);
  renderProbabilities(t);
  renderFooter(t);
  syncSettingsFromTelemetry(t.settings);
  pushSample(t);
}

/** Remembers the running grasp's object, peak and slips, so that the trial form can offer them after it ends. */
function trackGrasp(t) {
  if (t.grasp_id != null) {
    const g = ui.lastGrasp;
    if (g.id !== t.grasp_id) ui.lastGrasp = { id: t.grasp_id, objectId: t.object_id, peak: 0, slips: 0 };
    ui.lastGrasp.objectId = t.object_id ?? ui.lastGrasp.objectId;
    ui.lastGrasp.peak = Math.max(ui.lastGrasp.peak, t.peak_current_ma || 0);
    ui.lastGrasp.slips = Math.max(ui.lastGrasp.slips, t.slip_count || 0);
  }
  const prev = ui.prevState;
  if (prev && prev !== "idle" && t.state === "idle" && ui.lastGrasp.id != null) offerTrial(ui.lastGrasp.id);
  if (prev !== t.state) announce(`Grasp state: ${t.state}`);
  ui.prevState = t.state;
  window.sixthfinger.lastState = t.state;
}

function renderState(t) {
  const badge = $("state");
  setText(badge, t.state);
  const cls = `state-badge state-${STATES.has(t.state) ? t.state : "unknown"}`;
  if (badge.className !== cls) badge.className = cls;
  const fault = $("fault");
  setText(fault, t.fault ?? "");
  fault.hidden = !t.fault;
  const alarm = $("sensor-alarm");
  setText(alarm, t.sensor_alarm ?? "");
  alarm.hidden = !t.sensor_alarm;
  setText($("grasp-id"), t.grasp_id != null ? `#${t.grasp_id}` : "—");
  setText($("closure"), `${Math.round((t.closure ?? 0) * 100)} %`);
  setText($("contact"), t.in_contact ? "yes" : "no");
  setText($("slips"), String(t.slip_count ?? 0));
  setText($("peak"), `${t.peak_current_ma ?? 0} mA`);
  updateButtons();
}

/**
 * Start only when idle. Release is disabled only when we *know* the finger is idle (it also resets a fault).
 * If telemetry is over 2 s old, the state counts as unknown: we don't offer Start on a guess.
 */
function updateButtons() {
  const s = performance.now() - ui.telemetryAt < 2000 ? window.sixthfinger.lastState : null;
  const start = $("start");
  const release = $("release");
  start.disabled = s !== "idle" || ui.startPending;
  const hint = start.disabled ? "Available when the finger is idle" : "";
  if (start.title !== hint) start.title = hint;
  release.disabled = s === "idle";
  setText(release, s === "fault" ? "Reset & open" : "Release");
}

function renderCurrent(t) {
  setText($("current"), String(t.present_current_ma));
  setText($("goal"), String(t.goal_current_ma));
  setText($("cap"), t.settings ? String(t.settings.max_current_ma) : "–");
}

function renderProbabilities(t) {
  const s = t.settings ?? ui.settings ?? {};
  renderBar("touch", t.touch, s.touch_threshold);
  renderBar("slip", t.slip, s.slip_threshold);
  setText($("touch-detector"), t.touch_detector ?? "–");
  setText($("slip-detector"), t.slip_detector ?? "–");
}

function renderBar(name, p, threshold) {
  const value = Math.min(1, Math.max(0, Number(p) || 0));
  const bar = $(`${name}-bar`);
  const rounded = value.toFixed(2);
  if (bar.getAttribute("aria-valuenow") !== rounded) {
    bar.style.setProperty("--value", rounded);
    bar.setAttribute("aria-valuenow", rounded);
  }
  if (threshold != null) bar.style.setProperty("--threshold", String(threshold));
  bar.classList.toggle("over", threshold != null && value >= threshold);
  setText($(`${name}-value`), rounded);
}

function renderFooter(t) {
  const ts = t.tick_stats;
  if (ts) {
    setText($("tick-period"), `${ts.period_ms_median.toFixed(1)} / ${ts.period_ms_p99.toFixed(1)} / ${ts.period_ms_max.toFixed(1)} ms (median/p99/max)`);
    setText($("tick-busy"), `${ts.busy_ms_median.toFixed(2)} / ${ts.busy_ms_p99.toFixed(2)} ms`);
    setText($("tick-overruns"), String(ts.overruns));
    $("tick-overruns").classList.toggle("warn", ts.overruns > 0);
  }
  const l = t.latency;
  if (l && l.frames > 0) {
    const ms = (m, p) => `${m.toFixed(1)} / ${p.toFixed(1)} ms`;
    const servo = l.servo_ms_median == null ? "–" : ms(l.servo_ms_median, l.servo_ms_p99);
    // The true slip → raised grip reflex, where the sensor knows the truth (the simulator).
    const reflex = l.slip_reaction_ms_median == null ? "" : ` · slip → grip ${ms(l.slip_reaction_ms_median, l.slip_reaction_ms_p99)}`;
    setText($("latency"), `decision ${ms(l.decision_ms_median, l.decision_ms_p99)} · servo ${servo}${reflex}`);
  }
  setText($("hw-sensor"), t.sensor ?? "–");
  setText($("hw-servo"), t.servo ?? "–");
}

// ------------------------------------------------------------ current chart

const chart = { samples: [], slips: [], cap: 0, pending: false, colors: null };

function pushSample(t) {
  chart.samples.push({ t: t.t_ms, p: t.present_current_ma, g: t.goal_current_ma });
  if (t.settings) chart.cap = t.settings.max_current_ma;
  const cutoff = t.t_ms - CHART_WINDOW_MS;
  while (chart.samples.length && chart.samples[0].t < cutoff) chart.samples.shift();
  while (chart.slips.length && chart.slips[0] < cutoff) chart.slips.shift();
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
  const canvas = $("current-chart");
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

// --------------------------------------------------------------- event log

function onEvent(e) {
  if (!e) return;
  const kind = EVENT_KINDS.has(e.kind) ? e.kind : "info";
  // The server may replay recent events after a reconnect, so skip events already shown.
  const key = `${e.t_ms}|${kind}|${e.message}`;
  if (ui.eventKeys.has(key)) return;
  addEventRow(e, kind, key);
  if (kind === "slip") { chart.slips.push(e.t_ms); scheduleChart(); }
  if (kind === "grasp_saved" && e.grasp_id != null) offerTrial(e.grasp_id);
}

function addEventRow(e, kind, key) {
  const list = $("events");
  list.querySelector(".ev-empty")?.remove();
  const li = document.createElement("li");
  li.className = `ev ev-${kind}`;
  li.dataset.key = key;
  const time = document.createElement("time");
  time.textContent = formatServerTime(e.t_ms);
  const tag = document.createElement("span");
  tag.className = "ev-kind";
  tag.textContent = kind.replace("_", " ");
  const msg = document.createElement("span");
  msg.className = "ev-msg";
  msg.textContent = e.message ?? "";
  li.append(time, tag, msg);
  if (e.current_ma != null) {
    const cur = document.createElement("span");
    cur.className = "ev-current num";
    cur.textContent = `${e.current_ma} mA`;
    li.append(cur);
  }
  list.prepend(li);
  ui.eventKeys.add(key);
  while (list.children.length > MAX_EVENTS) {
    ui.eventKeys.delete(list.lastElementChild.dataset.key);
    list.lastElementChild.remove();
  }
}

// --------------------------------------------------------------- WebSocket

const stream = {
  ws: null, backoff: BACKOFF_MIN_MS, retryTimer: null, pollTimer: null, polling: false,
  lastMessageAt: 0, lastFrameAt: 0, frameUrl: null, frameTimes: [], fps: readFpsPref(), leaving: false,
  status: null,
};
const CONN_TEXT = { live: "live", reconnecting: "reconnecting…", connecting: "connecting…" };

/** The chosen image rate is remembered per browser: a colleague on a slow link shouldn't have to pick it every time. */
function readFpsPref() {
  try {
    const raw = localStorage.getItem("sixthfinger.fps");
    if (raw !== null && [25, 10, 5, 0].includes(Number(raw))) return Number(raw);
  } catch { /* storage disabled */ }
  return 25;
}

function socketOpen() {
  return stream.ws != null && stream.ws.readyState === WebSocket.OPEN;
}

/** Live means data is flowing, not merely that the socket is open. */
function isLive() {
  return stream.status === "live" && socketOpen();
}

function connect() {
  clearTimeout(stream.retryTimer);
  if (stream.leaving) return;
  const proto = location.protocol === "https:" ? "wss:" : "ws:";
  let ws;
  try {
    ws = new WebSocket(`${proto}//${location.host}${API}/stream?fps=${stream.fps}`);
  } catch {
    scheduleReconnect();
    return;
  }
  ws.binaryType = "blob";
  stream.ws = ws;
  ws.addEventListener("open", () => { stream.lastMessageAt = stream.lastFrameAt = performance.now(); });
  ws.addEventListener("message", (ev) => {
    stream.lastMessageAt = performance.now();
    if (stream.status !== "live") {
      // Call it live only once data flows: a socket can open and then say nothing.
      stream.backoff = BACKOFF_MIN_MS;
      setConn("live");
      stopPolling();
    }
    if (typeof ev.data === "string") onTextMessage(ev.data);
    else onFrame(ev.data);
  });
  ws.addEventListener("close", () => {
    if (stream.ws !== ws) return; // an old socket that we already replaced
    stream.ws = null;
    scheduleReconnect();
  });
}

function scheduleReconnect() {
  if (stream.leaving) return;
  const delay = stream.backoff;
  stream.backoff = Math.min(delay * 2, BACKOFF_MAX_MS);
  setConn("reconnecting");
  startPolling();
  clearTimeout(stream.retryTimer);
  stream.retryTimer = setTimeout(connect, delay);
}

function onTextMessage(text) {
  let msg;
  try { msg = JSON.parse(text); } catch { return; }
  if (msg.type === "telemetry") onTelemetry(msg);
  else if (msg.type === "event") onEvent(msg.event);
}

/** Shows one JPEG frame. The previous object URL is revoked right away: the <img> keeps its decoded pixels, so nothing leaks. */
function onFrame(data) {
  window.sixthfinger.framesReceived++;
  const now = performance.now();
  stream.lastFrameAt = now;
  stream.frameTimes.push(now);
  const url = URL.createObjectURL(new Blob([data], { type: "image/jpeg" }));
  const old = stream.frameUrl;
  $("tactile").src = url;
  stream.frameUrl = url;
  if (old) URL.revokeObjectURL(old);
}

function setConn(status) {
  if (stream.status === status) return; // each retry calls this too; say it once
  stream.status = status;
  const text = CONN_TEXT[status];
  for (const el of [$("conn"), $("link")]) {
    setText(el, text);
    el.classList.remove("conn-live", "conn-reconnecting", "conn-connecting");
    el.classList.add(`conn-${status}`);
  }
  document.body.classList.toggle("offline", status !== "live");
  if (status === "live") for (const n of document.querySelectorAll('#notices [data-tag="network"]')) n.remove();
  announce(`Connection ${text}`);
}

/** Runs 4×/s: notices dead sockets, updates the fps readout and the stale overlay. */
function watchdog() {
  const now = performance.now();
  if (socketOpen() && now - stream.lastMessageAt > SILENT_SOCKET_MS) {
    // A half-open socket may take minutes to fire "close". Drop it and dial again now.
    const ws = stream.ws;
    stream.ws = null;
    try { ws.close(); } catch { /* already closing */ }
    scheduleReconnect();
  }
  while (stream.frameTimes.length && now - stream.frameTimes[0] > 1000) stream.frameTimes.shift();
  const age = ui.telemetry?.frame_age_ms;
  setText($("fps"), stream.fps === 0
    ? `image stream off · ${window.sixthfinger.framesReceived} frames`
    : `${stream.frameTimes.length} fps · ${window.sixthfinger.framesReceived} frames` +
      (age != null ? ` · sensor age ${Math.round(age)} ms` : ""));
  let overlay = "";
  if (!isLive()) overlay = CONN_TEXT[stream.status] ?? "";
  else if (stream.fps === 0) overlay = "image stream off";
  else if (now - stream.lastFrameAt > STALE_AFTER_MS) overlay = "stale";
  const el = $("tactile-overlay");
  setText(el, overlay);
  el.hidden = overlay === "";
  el.classList.toggle("is-stale", overlay === "stale");
  updateButtons();
}

function onFpsChange(ev) {
  stream.fps = Number(ev.target.value);
  try { localStorage.setItem("sixthfinger.fps", String(stream.fps)); } catch { /* private mode */ }
  stream.lastFrameAt = performance.now(); // give the new rate a second before calling it stale
  if (socketOpen()) stream.ws.send(JSON.stringify({ fps: stream.fps }));
}

// Fallback while the socket is down: state is polled once a second so buttons stay correct.
function startPolling() {
  if (stream.pollTimer) return;
  stream.pollTimer = setInterval(pollState, 1000);
}

function stopPolling() {
  clearInterval(stream.pollTimer);
  stream.pollTimer = null;
}

async function pollState() {
  if (stream.polling) return;
  stream.polling = true;
  try {
    const t = await api("GET", "/state");
    if (!isLive() && t) onTelemetry(t);
  } catch { /* the connection status already says "reconnecting…" */ }
  finally { stream.polling = false; }
}

// ----------------------------------------------------------- grasp control

async function startGrasp() {
  const objectId = toIdOrNull($("object").value);
  ui.startPending = true;
  updateButtons();
  try {
    const r = await api("POST", "/grasp/start", { object_id: objectId, patient_id: toIdOrNull($("patient").value) });
    ui.lastGrasp = { id: r.grasp_id, objectId, peak: 0, slips: 0 };
    flash($("control-status"), `Grasp #${r.grasp_id} started`);
    announce(`Grasp number ${r.grasp_id} started`);
  } catch (e) {
    reportError(e);
  } finally {
    ui.startPending = false;
    updateButtons();
  }
}

async function releaseGrasp() {
  const wasFault = window.sixthfinger.lastState === "fault";
  try {
    await api("POST", "/grasp/release");
    flash($("control-status"), wasFault ? "Reset sent, opening" : "Release sent");
  } catch (e) { reportError(e); }
}

async function emergencyStop() {
  try {
    await api("POST", "/estop");
    flash($("control-status"), "E-STOP sent");
    announce("Emergency stop sent");
  } catch (e) {
    showNotice(`E-STOP request failed: ${e.message}`, "error", e.code === "network" ? "network" : "");
  }
}

// -------------------------------------------------------- objects/patients

async function loadObjects(selectId = null) {
  const objects = await api("GET", "/objects");
  const label = (o) => (o.mass_g != null ? `${o.name} (${o.mass_g} g)` : o.name);
  fillSelect($("object"), objects, label, selectId);
  fillSelect($("trial-object"), objects, label);
}

async function loadPatients(selectId = null) {
  const patients = await api("GET", "/patients");
  fillSelect($("patient"), patients, (p) => p.code, selectId);
}

/** Refills a select and keeps the current choice, unless `selectId` says which one to pick. */
function fillSelect(select, items, label, selectId = null) {
  const keep = selectId != null ? String(selectId) : select.value;
  const none = select.options[0].cloneNode(true);
  select.replaceChildren(none, ...items.map((i) => new Option(label(i), String(i.id))));
  select.value = items.some((i) => String(i.id) === keep) ? keep : "";
}

/**
 * Handles both inline "add" forms: check the one required field, POST, then reload the list and select the new entry.
 * A 409 (name already exists) comes back with `field`, so it is shown beside the input.
 */
function addEntity({ path, required, hint, body, reload, label }) {
  return async (ev) => {
    ev.preventDefault();
    const form = ev.currentTarget;
    clearInvalid(form);
    if (!form.elements[required].value.trim()) return markInvalid(form, required, hint);
    const payload = body(form);
    if (!payload) return;
    try {
      const created = await api("POST", path, payload);
      await reload(created.id);
      form.reset();
      form.closest("details").open = false;
      announce(`${label(created)} added and selected`);
    } catch (e) { reportError(e, form); }
  };
}

const addObject = addEntity({
  path: "/objects", required: "name", hint: "Enter a name for the object.", reload: loadObjects,
  label: (o) => `Object ${o.name}`,
  body: (form) => {
    const mass = form.elements.mass_g.value.trim();
    if (mass !== "" && !(Number(mass) >= 0)) return markInvalid(form, "mass_g", "Mass must be a number of grams, or empty.");
    return { name: form.elements.name.value.trim(), mass_g: mass === "" ? null : Number(mass), notes: "" };
  },
});

const addPatient = addEntity({
  path: "/patients", required: "code", hint: "Enter the patient code, e.g. P-014.", reload: loadPatients,
  label: (p) => `Patient ${p.code}`,
  body: (form) => ({ code: form.elements.code.value.trim(), notes: "" }),
});

// ------------------------------------------------------------------ trials

/** Draws attention to the trial form once a grasp has ended, so outcomes get logged while still fresh. */
function offerTrial(graspId) {
  if (ui.pendingTrialGraspId === graspId || ui.loggedGrasps.has(graspId)) return;
  ui.pendingTrialGraspId = graspId;
  const form = $("trial-form");
  setText($("trial-title"), `Log the outcome of grasp #${graspId}`);
  const g = ui.lastGrasp;
  setText($("trial-summary"), g.id === graspId
    ? `Grasp #${graspId}: peak ${g.peak} mA, ${g.slips} slip${g.slips === 1 ? "" : "s"}.`
    : `Grasp #${graspId} has finished.`);
  if (g.id === graspId && g.objectId != null) {
    const sel = $("trial-object");
    if ([...sel.options].some((o) => o.value === String(g.objectId))) sel.value = String(g.objectId);
  }
  form.classList.remove("attention");
  void form.offsetWidth; // restart the highlight animation
  form.classList.add("attention");
  announce(`Grasp ${graspId} finished. Log its outcome.`);
}

async function logTrial(ev) {
  ev.preventDefault();
  const form = ev.currentTarget;
  clearInvalid(form);
  const fd = new FormData(form);
  const outcome = fd.get("outcome");
  if (!outcome) return markInvalid(form, "outcome", "Choose success or failure.");
  const graspId = ui.pendingTrialGraspId;
  try {
    const trial = await api("POST", "/trials", {
      grasp_id: graspId, object_id: toIdOrNull(fd.get("object_id")), patient_id: null,
      outcome, notes: String(fd.get("notes") ?? "").trim(),
    });
    if (trial?.grasp_id != null) ui.loggedGrasps.add(trial.grasp_id);
    if (graspId != null) ui.loggedGrasps.add(graspId);
    ui.pendingTrialGraspId = null;
    form.reset();
    form.classList.remove("attention");
    setText($("trial-title"), "Log a trial");
    setText($("trial-summary"), "Log the outcome once a grasp is finished.");
    flash($("trial-status"), `Logged: ${outcome}${trial?.object_name ? ` for ${trial.object_name}` : ""}`);
    announce(`Trial logged as ${outcome}`);
    await loadTrials();
  } catch (e) { reportError(e, form); }
}

async function loadTrials() {
  renderTrials(await api("GET", "/trials?limit=20"));
}

function renderTrials(trials) {
  const tbody = $("trials").tBodies[0];
  if (!trials || !trials.length) {
    const row = tbody.insertRow();
    tbody.replaceChildren(row);
    const td = row.insertCell();
    td.colSpan = 7;
    td.className = "muted";
    td.textContent = "No trials logged yet.";
    return;
  }
  tbody.replaceChildren(...trials.map(trialRow));
}

function trialRow(tr) {
  const row = document.createElement("tr");
  const cell = (text, cls = "") => {
    const td = row.insertCell();
    td.textContent = text;
    if (cls) td.className = cls;
    return td;
  };
  cell(formatWallTime(tr.created_at_ms ?? tr.ended_at_ms));
  cell(tr.object_name ?? "—");
  cell(tr.patient_code ?? "—");
  const outcome = cell("");
  const pill = document.createElement("span");
  pill.className = `outcome-pill outcome-${tr.outcome === "success" ? "success" : "failure"}`;
  pill.textContent = tr.outcome;
  outcome.append(pill);
  cell(tr.duration_ms != null ? (tr.duration_ms / 1000).toFixed(1) : "—", "num");
  cell(String(tr.peak_current_ma ?? "—"), "num");
  cell(String(tr.slip_count ?? "—"), "num");
  if (tr.notes) row.title = tr.notes;
  return row;
}

// ---------------------------------------------------------------- settings

function fillSettings(s) {
  const form = $("settings-form");
  for (const f of SETTINGS_FIELDS) if (s[f] != null) form.elements[f].value = String(s[f]);
  ui.settings = { ...s };
  ui.settingsDirty = false;
}

/** Follows changes made elsewhere (another colleague's browser), but never overwrites what someone is typing. */
function syncSettingsFromTelemetry(s) {
  if (!s || !ui.settings || ui.settingsDirty || ui.settingsSaving) return;
  if (SETTINGS_FIELDS.some((f) => s[f] !== ui.settings[f])) fillSettings(s);
}

/** Collects only the fields that changed, so we don't overwrite a colleague's concurrent edit to other fields. */
function readSettingsChanges(form) {
  const changes = {};
  const errors = [];
  for (const f of SETTINGS_FIELDS) {
    const raw = form.elements[f].value.trim();
    const v = Number(raw);
    const isThreshold = f.endsWith("_threshold");
    if (raw === "" || !Number.isFinite(v)) errors.push([f, "Enter a number."]);
    else if (!isThreshold && (!Number.isInteger(v) || v < 0)) errors.push([f, "Enter a whole number, 0 or more."]);
    else if (isThreshold && (v < 0 || v > 1)) errors.push([f, "Enter a value between 0 and 1."]);
    else if (!ui.settings || v !== ui.settings[f]) changes[f] = v;
  }
  return { changes, errors };
}

async function saveSettings(ev) {
  ev.preventDefault();
  const form = ev.currentTarget;
  const status = $("settings-status");
  clearInvalid(form);
  const { changes, errors } = readSettingsChanges(form);
  if (errors.length) {
    errors.forEach(([f, m]) => markInvalid(form, f, m));
    return flash(status, "Fix the highlighted fields", false);
  }
  if (!Object.keys(changes).length) {
    ui.settingsDirty = false; // typed back to the saved values: follow remote changes again
    return flash(status, "No changes to save");
  }
  ui.settingsSaving = true;
  try {
    fillSettings(await api("PUT", "/settings", changes));
    flash(status, "Saved ✓");
    announce("Settings saved");
  } catch (e) {
    reportError(e, form);
    flash(status, "Not saved", false);
  } finally {
    ui.settingsSaving = false;
  }
}

// --------------------------------------------------------------- simulator

function initSimPanel() {
  if (!$("sim-panel")) return;
  const show = (r) => {
    setText($("sim-result"), `Simulated object: ${r.object_mass_g} g, friction ${Number(r.friction).toFixed(2)}`);
    const f = $("sim-object-form");
    f.elements.mass_g.value = String(r.object_mass_g);
    f.elements.friction.value = String(r.friction);
  };
  $("sim-pour-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const grams = Number(ev.currentTarget.elements.grams.value);
    if (!(grams > 0)) return showNotice("Enter how many grams of water to pour (more than 0).");
    try { show(await api("POST", "/sim/pour", { grams })); } catch (e) { reportError(e, ev.currentTarget); }
  });
  $("sim-object-form").addEventListener("submit", async (ev) => {
    ev.preventDefault();
    const f = ev.currentTarget;
    clearInvalid(f);
    const body = { mass_g: Number(f.elements.mass_g.value), friction: Number(f.elements.friction.value) };
    try { show(await api("PUT", "/sim/object", body)); } catch (e) { reportError(e, f); }
  });
}

// ---------------------------------------------------------------- start-up

function bindControls() {
  $("start").addEventListener("click", startGrasp);
  $("release").addEventListener("click", releaseGrasp);
  $("estop").addEventListener("click", emergencyStop);
  $("object-add-form").addEventListener("submit", addObject);
  $("patient-add-form").addEventListener("submit", addPatient);
  $("trial-form").addEventListener("submit", logTrial);
  $("trial-form").addEventListener("change", (ev) => clearInvalid(ev.currentTarget, ev.target.name));
  const settings = $("settings-form");
  settings.addEventListener("submit", saveSettings);
  settings.addEventListener("input", (ev) => { ui.settingsDirty = true; clearInvalid(settings, ev.target.name); });
  $("settings-revert").addEventListener("click", () => { clearInvalid(settings); if (ui.settings) fillSettings(ui.settings); });
  for (const id of ["object-add-form", "patient-add-form"]) {
    $(id).addEventListener("input", (ev) => clearInvalid(ev.currentTarget, ev.target.name));
  }
  const fpsSelect = $("fps-select");
  fpsSelect.value = String(stream.fps);
  fpsSelect.addEventListener("change", onFpsChange);
  // Re-read chart colours when the OS switches between light and dark.
  matchMedia("(prefers-color-scheme: dark)").addEventListener?.("change", () => { chart.colors = null; scheduleChart(); });
  window.addEventListener("resize", scheduleChart);
  // Close the socket on navigation so the server stops streaming. Reopen it if the page returns from the back/forward cache.
  window.addEventListener("pagehide", () => { stream.leaving = true; stream.ws?.close(); });
  window.addEventListener("pageshow", (ev) => { if (ev.persisted) { stream.leaving = false; connect(); } });
}

/** Loads each panel independently, so one failing endpoint doesn't blank the whole page. */
function loadInitialData() {
  const tasks = [
    api("GET", "/settings").then(fillSettings),
    loadObjects(),
    loadPatients(),
    loadTrials(),
    api("GET", "/state").then((t) => { if (t && !isLive()) onTelemetry(t); }),
  ];
  for (const t of tasks) t.catch((e) => reportError(e));
}

bindControls();
initSimPanel();
setConn("connecting");
updateButtons();
loadInitialData();
connect();
setInterval(watchdog, 250);
