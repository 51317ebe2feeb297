// Trials: the form that logs a grasp's outcome (offered when a grasp ends) and the table of
// recent trials.

import { api } from "./api.js";
import { $, idOrNull, setText } from "./dom.js";
import { formatWallTime } from "./format.js";
import { announce, flash } from "./notices.js";
import { clearInvalid, clearOnEdit, markInvalid, reportError } from "./validation.js";

const RECENT_TRIALS = 20;

const trials = {
  pendingGraspId: null,   // the grasp the form is offered for
  logged: new Set(),      // so a late "grasp_saved" does not re-offer a logged grasp
};

export function initTrials() {
  const form = $("trial-form");
  form.addEventListener("submit", logTrial);
  clearOnEdit(form, "change");
}

/**
 * Draws attention to the trial form once a grasp has ended, so outcomes get logged while still fresh.
 * `last` is what the telemetry showed of the latest grasp (see grasp.js): its summary if it is this one.
 */
export function offerTrial(graspId, last) {
  if (trials.pendingGraspId === graspId || trials.logged.has(graspId)) return;
  trials.pendingGraspId = graspId;
  const form = $("trial-form");
  setText($("trial-title"), `Log the outcome of grasp #${graspId}`);
  const g = last ?? {};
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
  const graspId = trials.pendingGraspId;
  try {
    const trial = await api("POST", "/trials", {
      grasp_id: graspId, object_id: idOrNull(fd.get("object_id")), patient_id: null,
      outcome, notes: String(fd.get("notes") ?? "").trim(),
    });
    if (trial?.grasp_id != null) trials.logged.add(trial.grasp_id);
    if (graspId != null) trials.logged.add(graspId);
    trials.pendingGraspId = null;
    form.reset();
    form.classList.remove("attention");
    setText($("trial-title"), "Log a trial");
    setText($("trial-summary"), "Log the outcome once a grasp is finished.");
    flash($("trial-status"), `Logged: ${outcome}${trial?.object_name ? ` for ${trial.object_name}` : ""}`);
    announce(`Trial logged as ${outcome}`);
    await loadTrials();
  } catch (e) { reportError(e, form); }
}

export async function loadTrials() {
  renderTrials(await api("GET", `/trials?limit=${RECENT_TRIALS}`));
}

function renderTrials(list) {
  const tbody = $("trials").tBodies[0];
  if (!list || !list.length) {
    const row = tbody.insertRow();
    tbody.replaceChildren(row);
    const td = row.insertCell();
    td.colSpan = 7;
    td.className = "muted";
    td.textContent = "No trials logged yet.";
    return;
  }
  tbody.replaceChildren(...list.map(trialRow));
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
