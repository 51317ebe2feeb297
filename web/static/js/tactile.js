// The tactile sensor image: each JPEG frame from the stream, the frame-rate readout, the
// overlay that says when the image is not live, and the image-rate picker.

import { $, setText } from "./dom.js";
import { CONN_TEXT } from "./connection.js";

const STALE_AFTER_MS = 1000;      // "stale" overlay when no frame came for this long
const FPS_CHOICES = [25, 10, 5, 0];
const FPS_KEY = "sixthfinger.fps";

const tactile = {
  fps: readFpsPref(),
  frameUrl: null,
  frameTimes: [],                 // performance.now() of the frames in the last second
  lastFrameAt: 0,
  sensorAgeMs: null,              // the latest telemetry's frame age
};

/** Binds the image-rate picker; `onFpsChange(fps)` asks the stream for the new rate. Returns the rate to start with. */
export function initTactile({ onFpsChange }) {
  const select = $("fps-select");
  select.value = String(tactile.fps);
  select.addEventListener("change", () => {
    tactile.fps = Number(select.value);
    try { localStorage.setItem(FPS_KEY, String(tactile.fps)); } catch { /* private mode */ }
    expectFrames(); // give the new rate a second before calling it stale
    onFpsChange(tactile.fps);
  });
  return tactile.fps;
}

/** The chosen image rate is remembered per browser: a colleague on a slow link shouldn't have to pick it every time. */
function readFpsPref() {
  try {
    const raw = localStorage.getItem(FPS_KEY);
    if (raw !== null && FPS_CHOICES.includes(Number(raw))) return Number(raw);
  } catch { /* storage disabled */ }
  return 25;
}

/** Starts the stale clock afresh: a socket just opened, or the rate changed. */
export function expectFrames() {
  tactile.lastFrameAt = performance.now();
}

/** Shows one JPEG frame. The previous object URL is revoked right away: the <img> keeps its decoded pixels, so nothing leaks. */
export function showFrame(data) {
  const now = performance.now();
  tactile.lastFrameAt = now;
  tactile.frameTimes.push(now);
  const url = URL.createObjectURL(new Blob([data], { type: "image/jpeg" }));
  const old = tactile.frameUrl;
  $("tactile").src = url;
  tactile.frameUrl = url;
  if (old) URL.revokeObjectURL(old);
}

export function noteSensorAge(ageMs) {
  tactile.sensorAgeMs = ageMs ?? null;
}

/**
 * Runs 4×/s: updates the fps readout and the overlay. `live` says whether stream data flows,
 * `status` is the link's status, `framesReceived` the frames since the page loaded.
 */
export function refreshTactile({ live, status, framesReceived }) {
  const now = performance.now();
  while (tactile.frameTimes.length && now - tactile.frameTimes[0] > 1000) tactile.frameTimes.shift();
  const age = tactile.sensorAgeMs;
  setText($("fps"), tactile.fps === 0
    ? `image stream off · ${framesReceived} frames`
    : `${tactile.frameTimes.length} fps · ${framesReceived} frames` +
      (age != null ? ` · sensor age ${Math.round(age)} ms` : ""));
  let overlay = "";
  if (!live) overlay = CONN_TEXT[status] ?? "";
  else if (tactile.fps === 0) overlay = "image stream off";
  else if (now - tactile.lastFrameAt > STALE_AFTER_MS) overlay = "stale";
  const el = $("tactile-overlay");
  setText(el, overlay);
  el.hidden = overlay === "";
  el.classList.toggle("is-stale", overlay === "stale");
}
