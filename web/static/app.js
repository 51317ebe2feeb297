// sixthfinger dashboard: native ES modules with no build step; the one library, uPlot, is
// vendored under vendor/ (see web/vendor.sh and web/README.md).
//
// The page runs on a clinic PC, and colleagues on slow links also watch it, so
// every network path has to fail gently: REST errors show up as dismissable
// notices, the WebSocket reconnects by itself, and while the socket is down
// we poll /state so the buttons still reflect what the finger is doing.
// There are deliberately NO keyboard shortcuts. A stray key must never move
// the finger. (No module here listens for keys, and uPlot has no keyboard
// handling; its mouse cursor is off too, as a live chart has nothing to point at.)
//
// This module only wires the others together: each panel's module owns its own state, and
// what one needs from another is passed to it here.

import { api } from "./js/api.js";
import { initButton, renderButton } from "./js/button.js";
import { initChart, markSlip, pushSample } from "./js/chart.js";
import { showConnection } from "./js/connection.js";
import { $ } from "./js/dom.js";
import { addEvent, syncClock } from "./js/events.js";
import { initGrasp, lastGrasp, lockControl, trackTelemetry, updateButtons } from "./js/grasp.js";
import { initLease } from "./js/lease.js";
import { renderTelemetry } from "./js/readouts.js";
import { initRecords, loadObjects, loadPatients } from "./js/records.js";
import { signedIn } from "./js/session.js";
import { initSettings, loadedSettings, loadSettings, syncSettings } from "./js/settings.js";
import { initSimPanel } from "./js/sim.js";
import { initTherapy, loadTherapy } from "./js/therapy.js";
import { checkSilence, isLive, setStreamFps, startStream, streamStatus } from "./js/stream.js";
import { expectFrames, initTactile, noteSensorAge, refreshTactile, showFrame } from "./js/tactile.js";
import { initTrials, loadTrials, offerTrial } from "./js/trials.js";
import { reportError } from "./js/validation.js";

const WATCHDOG_MS = 250;

// Automated browser tests read this.
window.sixthfinger = { framesReceived: 0, telemetryReceived: 0, lastState: null, lease: null };

function onTelemetry(t) {
  window.sixthfinger.telemetryReceived++;
  syncClock(t.t_ms);
  window.sixthfinger.lastState = t.state;
  trackTelemetry(t);
  renderTelemetry(t, loadedSettings());
  renderButton(t);
  noteSensorAge(t.frame_age_ms);
  syncSettings(t.settings);
  pushSample(t);
}

function onEvent(e) {
  const kind = addEvent(e);
  if (kind === "slip") markSlip(e.t_ms);
  if (kind === "grasp_saved" && e.grasp_id != null) {
    offerTrial(e.grasp_id, lastGrasp());
    loadTherapy().catch(() => {});
  }
}

function onFrame(data) {
  window.sixthfinger.framesReceived++;
  showFrame(data);
}

/** Runs 4×/s: drops a dead socket, updates the fps readout and the stale overlay, and stops offering Start on old state. */
function watchdog() {
  checkSilence();
  refreshTactile({ live: isLive(), status: streamStatus(), framesReceived: window.sixthfinger.framesReceived });
  updateButtons();
}

/** Loads each panel independently, so one failing endpoint doesn't blank the whole page. */
function loadInitialData() {
  const tasks = [
    loadSettings(),
    loadObjects(),
    loadPatients(),
    loadTrials(),
    loadTherapy(),
    api("GET", "/state").then((t) => { if (t && !isLive()) onTelemetry(t); }),
  ];
  for (const t of tasks) t.catch((e) => reportError(e));
}

/** What the signed-in role may do: an observer watches (and has the E-STOP); the others control, one at a time. */
function applyRole(role) {
  if (role === "observer") {
    for (const el of document.querySelectorAll("[data-needs-therapist]")) el.hidden = true;
    $("observer-note").hidden = false;
    return;
  }
  initLease({
    onChange: (answer, heldBy) => {
      window.sixthfinger.lease = answer;
      lockControl(heldBy);
    },
  });
}

applyRole(signedIn().role);
initTherapy({ canChange: signedIn().role !== "observer" });
initGrasp({ onEnded: (g) => offerTrial(g.id, g) });
initRecords();
initTrials();
initSettings();
initSimPanel();
initButton();
initChart($("current-chart"));
const fps = initTactile({ onFpsChange: setStreamFps });
startStream({ fps, telemetry: onTelemetry, event: onEvent, frame: onFrame, open: expectFrames, status: showConnection });
loadInitialData();
setInterval(watchdog, WATCHDOG_MS);
