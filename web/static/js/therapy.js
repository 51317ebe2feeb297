// The therapy session card: which session is open (patient, side, therapist, since when, its
// grasps and trials), opening one for a patient and closing it. Grasps started and trials
// logged while one is open belong to it (the server attaches them).

import { api } from "./api.js";
import { $ } from "./dom.js";
import { announce } from "./notices.js";
import { clearInvalid, clearOnEdit, markInvalid, reportError } from "./validation.js";

const REFRESH_MS = 10000;

/** Whether this caller may open and close sessions (observers only read). */
let mayChange = false;

export function initTherapy({ canChange }) {
  mayChange = canChange;
  const form = $("therapy-form");
  form.addEventListener("submit", openSession);
  clearOnEdit(form);
  $("therapy-close").addEventListener("click", closeSession);
  setInterval(() => loadTherapy().catch(() => {}), REFRESH_MS);
}

/** Fetches the open session and shows it, or the form to open one. */
export async function loadTherapy() {
  render(await api("GET", "/sessions/current"));
}

/** Refills the patient picker, keeping the choice. */
export function fillTherapyPatients(patients) {
  const select = $("therapy-patient");
  const keep = select.value;
  const none = select.options[0].cloneNode(true);
  select.replaceChildren(none, ...patients.map((p) => new Option(p.code, String(p.id))));
  select.value = patients.some((p) => String(p.id) === keep) ? keep : "";
}

function render(session) {
  const open = session != null;
  $("therapy-open").hidden = !open;
  $("therapy-form").hidden = open || !mayChange;
  $("therapy-none").hidden = open || mayChange;
  if (!open) return;
  const since = new Date(session.started_at_ms).toLocaleTimeString([], { hour: "2-digit", minute: "2-digit" });
  const held = session.trials ? `, ${session.successes} held` : "";
  $("therapy-summary").textContent =
    `${session.patient_code} · ${session.affected_side} hand · since ${since} · ${session.therapist} — ` +
    `${session.grasps} grasp${session.grasps === 1 ? "" : "s"}, ${session.trials} trial${session.trials === 1 ? "" : "s"}${held}`;
}

async function openSession(ev) {
  ev.preventDefault();
  const form = ev.currentTarget;
  clearInvalid(form);
  const patient = form.elements.patient_id.value;
  const side = form.elements.affected_side.value;
  if (!patient) return markInvalid(form, "patient_id", "Choose the patient (add one under Grasp › Patient).");
  if (!side) return markInvalid(form, "affected_side", "Choose the hand the finger is worn on.");
  try {
    const s = await api("POST", "/sessions", {
      patient_id: Number(patient), affected_side: side, notes: form.elements.notes.value,
    });
    form.reset();
    render(s);
    announce(`Session opened for ${s.patient_code}`);
  } catch (e) { reportError(e, form); }
}

async function closeSession() {
  const summary = $("therapy-summary").textContent;
  try {
    const current = await api("GET", "/sessions/current");
    if (!current) return render(null);
    await api("POST", `/sessions/${current.id}/close`);
    render(null);
    announce(`Session closed: ${summary}`);
  } catch (e) { reportError(e); }
}
