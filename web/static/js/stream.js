// The live link: one WebSocket carrying telemetry and events (JSON text) and tactile frames
// (binary JPEG). It reconnects by itself with exponential backoff, drops a socket that has gone
// silent, and while it is down polls /state once a second so the buttons still reflect what the
// finger is doing.

import { API, api } from "./api.js";

const SILENT_SOCKET_MS = 3000;    // telemetry comes ~25/s; silence means a dead link
const BACKOFF_MIN_MS = 500;
const BACKOFF_MAX_MS = 5000;
const POLL_MS = 1000;

const stream = {
  ws: null, backoff: BACKOFF_MIN_MS, retryTimer: null, pollTimer: null, polling: false,
  lastMessageAt: 0, fps: 25, leaving: false,
  status: null,                   // "connecting", "live" or "reconnecting"
  on: null,                       // the handlers given to startStream
};

/**
 * Opens the link. Handlers: `telemetry(t)` (also for polled state), `event(e)`, `frame(blob)`,
 * `open()` when a socket opens, and `status(s)` when the status changes.
 */
export function startStream({ fps, ...handlers }) {
  stream.fps = fps;
  stream.on = handlers;
  // Close the socket on navigation so the server stops streaming. Reopen it if the page returns from the back/forward cache.
  window.addEventListener("pagehide", () => { stream.leaving = true; stream.ws?.close(); });
  window.addEventListener("pageshow", (ev) => { if (ev.persisted) { stream.leaving = false; connect(); } });
  setStatus("connecting");
  connect();
}

export function streamStatus() {
  return stream.status;
}

function socketOpen() {
  return stream.ws != null && stream.ws.readyState === WebSocket.OPEN;
}

/** Live means data is flowing, not merely that the socket is open. */
export function isLive() {
  return stream.status === "live" && socketOpen();
}

/** Asks the server for another image rate (0: no images) on this socket and on the next ones. */
export function setStreamFps(fps) {
  stream.fps = fps;
  if (socketOpen()) stream.ws.send(JSON.stringify({ fps }));
}

/** Called 4×/s: a half-open socket may take minutes to fire "close", so drop a silent one and dial again now. */
export function checkSilence() {
  if (socketOpen() && performance.now() - stream.lastMessageAt > SILENT_SOCKET_MS) {
    const ws = stream.ws;
    stream.ws = null;
    try { ws.close(); } catch { /* already closing */ }
    scheduleReconnect();
  }
}

function setStatus(status) {
  if (stream.status === status) return; // each retry sets it too; say it once
  stream.status = status;
  stream.on.status(status);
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
  ws.addEventListener("open", () => {
    stream.lastMessageAt = performance.now();
    stream.on.open();
  });
  ws.addEventListener("message", (ev) => {
    stream.lastMessageAt = performance.now();
    if (stream.status !== "live") {
      // Call it live only once data flows: a socket can open and then say nothing.
      stream.backoff = BACKOFF_MIN_MS;
      setStatus("live");
      stopPolling();
    }
    if (typeof ev.data === "string") onTextMessage(ev.data);
    else stream.on.frame(ev.data);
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
  setStatus("reconnecting");
  startPolling();
  clearTimeout(stream.retryTimer);
  stream.retryTimer = setTimeout(connect, delay);
}

function onTextMessage(text) {
  let msg;
  try { msg = JSON.parse(text); } catch { return; }
  if (msg.type === "telemetry") stream.on.telemetry(msg);
  else if (msg.type === "event") stream.on.event(msg.event);
}

// Fallback while the socket is down: state is polled once a second so buttons stay correct.
function startPolling() {
  if (stream.pollTimer) return;
  stream.pollTimer = setInterval(pollState, POLL_MS);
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
    if (!isLive() && t) stream.on.telemetry(t);
  } catch { /* the connection status already says "reconnecting…" */ }
  finally { stream.polling = false; }
}
