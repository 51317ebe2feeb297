// The object and patient pickers and their inline "add" forms.

import { api } from "./api.js";
import { $ } from "./dom.js";
import { announce } from "./notices.js";
import { fillTherapyPatients } from "./therapy.js";
import { clearInvalid, clearOnEdit, markInvalid, reportError } from "./validation.js";

export function initRecords() {
  const objectForm = $("object-add-form");
  const patientForm = $("patient-add-form");
  objectForm.addEventListener("submit", addObject);
  patientForm.addEventListener("submit", addPatient);
  clearOnEdit(objectForm);
  clearOnEdit(patientForm);
}

/** Reloads the objects into the grasp's and the trial form's pickers; `selectId` picks one in the grasp's. */
export async function loadObjects(selectId = null) {
  const objects = await api("GET", "/objects");
  const label = (o) => (o.mass_g != null ? `${o.name} (${o.mass_g} g)` : o.name);
  fillSelect($("object"), objects, label, selectId);
  fillSelect($("trial-object"), objects, label);
}

export async function loadPatients(selectId = null) {
  const patients = await api("GET", "/patients");
  fillSelect($("patient"), patients, (p) => p.code, selectId);
  fillTherapyPatients(patients);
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
