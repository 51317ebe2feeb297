// Grasp control: Start, Release (which also resets a fault) and E-STOP, and what the telemetry
// says about the running grasp (its object, peak current and slips) for the trial form.

import { api } from "./api.js";
import { $, idOrNull, setText } from "./dom.js";
import { announce, flash, showNotice } from "./notices.js";
import { reportError } from "./validation.js";

/** Telemetry older than this leaves the state unknown: the buttons don't act on a guess. */
const STATE_FRESH_MS = 2000;

const grasp = {
  state: null,          // the state the last telemetry showed
  at: -Infinity,        // performance.now() of that telemetry, from socket or poll
  startPending: false,
  heldBy: null,         // who holds the control lease, when it is another
  last: { id: null, objectId: null, peak: 0, slips: 0 },
  onEnded: () => {},
};

/** Binds the buttons. `onEnded(summary)` is called when a grasp has ended (the state went back to idle). */
export function initGrasp({ onEnded }) {
  grasp.onEnded = onEnded;
  $("start").addEventListener("click", startGrasp);
  $("release").addEventListener("click", releaseGrasp);
  $("estop").addEventListener("click", emergencyStop);
  updateButtons();
}

/** The running or last grasp: id, object id, peak current and slip count seen so far. */
export function lastGrasp() {
  return grasp.last;
}

/** Follows the state and remembers the running grasp's object, peak and slips, so that the trial form can offer them after it ends. */
export function trackTelemetry(t) {
  grasp.at = performance.now();
  if (t.grasp_id != null) {
    if (grasp.last.id !== t.grasp_id) grasp.last = { id: t.grasp_id, objectId: t.object_id, peak: 0, slips: 0 };
    const g = grasp.last;
    g.objectId = t.object_id ?? g.objectId;
    g.peak = Math.max(g.peak, t.peak_current_ma || 0);
    g.slips = Math.max(g.slips, t.slip_count || 0);
  }
  const prev = grasp.state;
  grasp.state = t.state;
  if (prev && prev !== "idle" && t.state === "idle" && grasp.last.id != null) grasp.onEnded(grasp.last);
  if (prev !== t.state) announce(`Grasp state: ${t.state}`);
  updateButtons();
}

/** Locks Start and Release while `heldBy` (a name) holds the control lease; null unlocks them. */
export function lockControl(heldBy) {
  grasp.heldBy = heldBy;
  updateButtons();
}

/**
 * Start only when idle, and not while another holds the control lease. Release is disabled only when we *know* the finger is idle (it also resets a fault).
 * If telemetry is over 2 s old, the state counts as unknown: we don't offer Start on a guess.
 */
export function updateButtons() {
  const s = performance.now() - grasp.at < STATE_FRESH_MS ? grasp.state : null;
  const start = $("start");
  const release = $("release");
  const locked = grasp.heldBy != null;
  start.disabled = locked || s !== "idle" || grasp.startPending;
  const hint = locked ? `Controlled by ${grasp.heldBy}` : start.disabled ? "Available when the finger is idle" : "";
  if (start.title !== hint) start.title = hint;
  release.disabled = locked || s === "idle";
  const releaseHint = locked ? hint : "";
  if (release.title !== releaseHint) release.title = releaseHint;
  setText(release, s === "fault" ? "Reset & open" : "Release");
}

async function startGrasp() {
  const objectId = idOrNull($("object").value);
  grasp.startPending = true;
  updateButtons();
  try {
    const r = await api("POST", "/grasp/start", { object_id: objectId, patient_id: idOrNull($("patient").value) });
    grasp.last = { id: r.grasp_id, objectId, peak: 0, slips: 0 };
    flash($("control-status"), `Grasp #${r.grasp_id} started`);
    announce(`Grasp number ${r.grasp_id} started`);
  } catch (e) {
    reportError(e);
  } finally {
    grasp.startPending = false;
    updateButtons();
  }
}

async function releaseGrasp() {
  const wasFault = grasp.state === "fault";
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
